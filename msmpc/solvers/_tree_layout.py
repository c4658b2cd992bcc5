r"""The batched layout of a node form: the nodes of one stage and shape side by side.

The tree interior point's kernels (:mod:`msmpc.solvers._tree_kernels`) work on *batches*:
runs of consecutive nodes (:class:`~msmpc.qp.NodeForm` orders them by stage) with the same
stage, vector size :math:`n_v`, augmented-state size :math:`n_{\tilde x}` and parent size.
A batch of :math:`s` nodes stores entry :math:`(i, j)` of its nodes' blocks side by side,
at ``offset + (i * cols + j) * s + t`` for the node in lane :math:`t`, and its vectors
likewise (entry :math:`i` of lane :math:`t` at ``offset + i * s + t``).  Every per-node
operation of the Riccati sweeps then runs over the lanes of a batch in an innermost loop
of :math:`s` contiguous entries — the 81 nodes of a stage of do-mpc's 81-scenario tree at
once — instead of over the 10–12 entries of one node's rows.

A batch's *masks* mark the entries of ``H`` and ``E`` that are nonzero in some lane, so a
sweep skips what is zero in every node (most of ``H``; the copies and zero columns of the
dynamics maps).  A batch is *direct* when its lanes' parents are the lanes of one batch
in the same order (a chain stage of the tree): its pushes to the parents are then
contiguous too.  The layout is built once per node form and kept for as long as the form
lives.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import numpy as np

from ..qp.node_form import NodeForm

__all__ = ["TreeLayout", "tree_layout"]


@dataclass(frozen=True, eq=False)
class TreeLayout:
    """One node form's batches (module docstring).

    Attributes
    ----------
    perm : ndarray of int, shape (n_entries,)
        Batched position of every entry of the node form's flat vector.
    kernel : tuple
        The arrays the kernels take, in the order :mod:`msmpc.solvers._tree_kernels`
        names them.
    n_batches : int
        Number of batches.
    max_lanes, max_nv : int
        The largest batch and node vector (the size of the kernels' scratch).
    hessian_scale : float
        The largest ``|H|`` entry (at least 1): the unit of the static regularisation.
    """

    perm: np.ndarray
    kernel: tuple
    n_batches: int
    max_lanes: int
    max_nv: int
    hessian_scale: float

    def to_batched(self, flat: np.ndarray) -> np.ndarray:
        """Return a flat node vector in the batched layout."""
        out = np.empty(self.perm.size)
        out[self.perm] = flat
        return out

    def to_flat(self, batched: np.ndarray) -> np.ndarray:
        """Return a batched vector in the node form's flat layout."""
        return batched[self.perm]


_LAYOUTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_LOCK = threading.Lock()


def tree_layout(form: NodeForm) -> TreeLayout:
    """Return the batched layout of ``form`` (built on first use, kept while it lives)."""
    if not isinstance(form, NodeForm):
        from ..errors import ValidationError

        raise ValidationError(f"form must be a NodeForm (msmpc.qp.node_form), got "
                              f"{type(form).__name__}")  # fmt: skip
    with _LOCK:
        hit = _LAYOUTS.get(form)
    if hit is None:
        hit = _build(form)
        with _LOCK:
            _LAYOUTS[form] = hit
    return hit


def _offsets(sizes: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def _batches(form: NodeForm) -> np.ndarray:
    """Return the first node of every batch, then the node count (runs of equal keys)."""
    parent, nv, nn = form.parent, form.nv, form.n_nodes
    kp = np.where(parent >= 0, nv[np.maximum(parent, 0)], -1)
    key = np.stack([form.stage, nv, form.nxt, kp], axis=1)
    new = np.ones(nn, dtype=bool)
    new[1:] = np.any(key[1:] != key[:-1], axis=1)
    return np.append(np.flatnonzero(new), nn).astype(np.int64)


def _build(form: NodeForm) -> TreeLayout:
    start = _batches(form)
    first, ns = start[:-1], np.diff(start)
    nb, nn = ns.size, form.n_nodes
    parent = form.parent
    bk, bnx = form.nv[first].astype(np.int64), form.nxt[first].astype(np.int64)
    has_parent = parent[first] >= 0
    bkp = np.where(has_parent, form.nv[np.maximum(parent[first], 0)], 0).astype(np.int64)
    batch = np.repeat(np.arange(nb), ns)
    lane = np.arange(nn) - start[batch]
    off_M, off_P = _offsets(bk * bk * ns), _offsets(bnx * bnx * ns)
    off_E, off_vb = _offsets(bnx * bkp * ns), _offsets(bk * ns)
    off_hm, off_em = _offsets(bk * bk), _offsets(bnx * bkp)
    pb = np.where(parent >= 0, batch[np.maximum(parent, 0)], -1).astype(np.int64)
    pl = np.where(parent >= 0, lane[np.maximum(parent, 0)], -1).astype(np.int64)
    perm = np.empty(form.n_entries, dtype=np.int64)
    Hb, Eb = np.empty(off_M[-1]), np.empty(off_E[-1])
    Hm, Em = np.empty(off_hm[-1], dtype=np.int8), np.empty(off_em[-1], dtype=np.int8)
    direct = np.zeros(nb, dtype=np.int8)
    for b in range(nb):
        n0, s, k, nx, kp = int(first[b]), int(ns[b]), int(bk[b]), int(bnx[b]), int(bkp[b])
        lanes = np.arange(s)
        v0 = int(form.off_v[n0])
        perm[v0 : v0 + k * s] = off_vb[b] + (np.arange(k)[None, :] * s + lanes[:, None]).ravel()
        h0 = int(form.off_H[n0])
        H = form.H[h0 : h0 + k * k * s].reshape(s, k * k)
        Hb[off_M[b] : off_M[b + 1]] = H.T.ravel()
        Hm[off_hm[b] : off_hm[b + 1]] = np.any(H != 0, axis=0)
        if kp:
            e0 = int(form.off_E[n0])
            E = form.E[e0 : e0 + nx * kp * s].reshape(s, nx * kp)
            Eb[off_E[b] : off_E[b + 1]] = E.T.ravel()
            Em[off_em[b] : off_em[b + 1]] = np.any(E != 0, axis=0)
            p = pb[n0 : n0 + s]
            direct[b] = bool(np.all(p == p[0]) and ns[p[0]] == s
                             and np.array_equal(pl[n0 : n0 + s], lanes))  # fmt: skip
    bnode = np.searchsorted(form.off_v, form.bpos, side="right") - 1
    li = form.bpos - form.off_v[bnode]
    bb = batch[bnode]
    bM = (off_M[bb] + (li * form.nv[bnode] + li) * ns[bb] + lane[bnode]).astype(np.int64)
    kernel = (start, ns, bk, bnx, bkp, off_M, off_P, off_E, off_vb, off_hm, off_em, pb, pl,
              direct, Hb, Hm, Eb, Em, bM, perm[form.bpos], form.bsgn.astype(float),
              form.off_C.astype(np.int64), form.off_r.astype(np.int64), form.C,
              batch.astype(np.int64), lane.astype(np.int64))  # fmt: skip
    return TreeLayout(perm=perm, kernel=kernel, n_batches=nb, max_lanes=int(ns.max(initial=1)),
                      max_nv=int(form.nv.max(initial=1)),
                      hessian_scale=max(float(np.abs(form.H).max(initial=0.0)), 1.0))  # fmt: skip
