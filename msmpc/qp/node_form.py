r"""The tree QP on its tree's nodes: every variable once, for Riccati-based solvers.

The assembled tree QP (:func:`msmpc.qp.assemble`) stores each scenario's states and inputs
and ties them by non-anticipativity rows.  Its *node form* stores each of them once, on
the node of the scenario tree where it is decided:

* **states**: scenarios :math:`s, t` share the state :math:`x_k` when they shared
  :math:`x_{k-1}` and the input :math:`u_{k-1}` and their dynamics rows at stage
  :math:`k-1` are equal (matrices and offsets; at stage 0: the same initial state).
  Each class of such scenarios at stage :math:`k` is a node :math:`n`; its parent is the
  class at :math:`k-1`.  A stagewise tree gives do-mpc's tree, a delayed one a root with
  one chain per scenario.
* **inputs**: a tie group of :math:`u_k` (the scenarios of one tree node) belongs to the
  deepest node whose subtree holds all its scenarios' state nodes — the node itself, or
  (a delayed tree with robust horizon :math:`r \ge 2`, whose scenarios' states differ from
  stage 1 on) the root, which then decides :math:`u_0, \dots, u_{r-1}` at once.
* **slacks and the epigraph** belong to the deepest node that holds every row they enter.

A node's vector is :math:`v_n = (\tilde x_n, w_n)`: its *augmented state*
:math:`\tilde x_n` — the variables decided above it that its rows, costs or children's
dynamics need (carried down, e.g. :math:`u_{k-1}` of an input-rate term, the epigraph),
then its own states — and the variables it decides, :math:`w_n`.  The QP becomes

.. math::
    \min_v \sum_n \tfrac12 v_n^\top H_n v_n + g_n^\top v_n \quad\text{s.t.}\quad
    \tilde x_c = E_c v_{p(c)} + e_c \;(\text{every non-root } c),\quad
    \tilde x_r = e_r \;(\text{roots}),\quad C_n v_n \le d_n,\quad
    \sigma_j v_{n,i_j} \le \beta_j,

with :math:`H_n` the sum of the Hessian entries of the node's variables (a product of two
variables sits on the deeper one's node), each row of :math:`G` on the node of its
deepest variable and the bounds as single-entry rows.  The minimisers are the tree QP's
(every merged equality is implied by its constraints); :func:`node_form` returns ``None``
with the reason when a QP has couplings no tree can hold (move blocking, a trapezoidal
:math:`B_1 u_{k+1}` term, a row across two branches).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .assembly import TreeQP

__all__ = ["NodeForm", "NodeQP", "NodeVectors", "node_form", "node_form_reason"]


@dataclass(frozen=True, eq=False)
class NodeVectors:
    """The per-solve data of a :class:`NodeForm`: all arrays flat in the node layout.

    ``g`` and ``e`` have one entry per node-vector entry (``e`` only on augmented states),
    ``d`` one per row (nodes in order), ``beta`` one per bound.
    """

    g: np.ndarray
    e: np.ndarray
    d: np.ndarray
    beta: np.ndarray


@dataclass(frozen=True, eq=False)
class NodeQP:
    """A node form with one solve's vectors: what :meth:`NodeForm.forward` hands a solver."""

    form: NodeForm
    vectors: NodeVectors


@dataclass(frozen=True, eq=False)
class NodeForm:
    r"""One tree QP's node form (module docstring); matrices flat, nodes in stage order.

    Attributes
    ----------
    parent, stage : ndarray of int, shape (n_nodes,)
        Parent node (-1 at a root) and stage of each node (parents before children).
    nxt, nv : ndarray of int, shape (n_nodes,)
        Sizes of each node's augmented state :math:`\tilde x_n` and of its vector
        :math:`v_n = (\tilde x_n, w_n)`.
    off_v, off_H, off_E, off_C, off_r, off_b : ndarray of int, shape (n_nodes + 1,)
        Offsets of each node's vector, Hessian (``nv**2``), dynamics map
        (``nxt * nv[parent]``), row block (``m * nv``), rows and bounds.
    H, E, C : ndarray
        The dense blocks, flat and row-major.
    bpos, bsgn : ndarray, shape (n_bounds,)
        Flat vector position and sign :math:`\sigma` of each bound.
    zpos : ndarray of int, shape (n,)
        Flat vector position of every QP variable (copies share one).
    row_of : ndarray of int, shape (n_rows,)
        Row of ``G`` of each node row.
    bvar : ndarray of int, shape (n_bounds,)
        QP variable of each bound.

    Notes
    -----
    A member of the transform family (:mod:`msmpc.qp.transforms`).  A point of the node
    form is ``(v, -, lam_r, lam_b)``: the flat node vector, the multipliers of the node
    rows and those of the single-entry bound rows :math:`\sigma_j v_{i_j} \le \beta_j`.
    """

    #: The name of this transform in :data:`msmpc.qp.transforms.TRANSFORMS`.
    name: ClassVar[str] = "node_form"

    parent: np.ndarray
    stage: np.ndarray
    nxt: np.ndarray
    nv: np.ndarray
    off_v: np.ndarray
    off_H: np.ndarray
    off_E: np.ndarray
    off_C: np.ndarray
    off_r: np.ndarray
    off_b: np.ndarray
    H: np.ndarray
    E: np.ndarray
    C: np.ndarray
    bpos: np.ndarray
    bsgn: np.ndarray
    zpos: np.ndarray
    row_of: np.ndarray
    bvar: np.ndarray
    matrix_ids: tuple[int, int, int]
    _maps: dict[str, Any] = field(repr=False)

    @property
    def n_nodes(self) -> int:
        """Number of tree nodes."""
        return int(self.parent.size)

    @property
    def n_entries(self) -> int:
        """Length of the flat node vector (every QP variable once, plus carried copies)."""
        return int(self.off_v[-1])

    def __repr__(self) -> str:
        return (
            f"NodeForm(n_nodes={self.n_nodes}, n_entries={self.n_entries}, "
            f"max_nv={int(self.nv.max(initial=0))}, n_rows={self.row_of.size}, "
            f"n_bounds={self.bvar.size})"
        )

    def applies_to(self, qp: TreeQP, b: np.ndarray) -> bool:
        """Whether this node form is ``qp``'s with right-hand side ``b``.

        The matrices must be the ones it was built from, the bounds finite where they
        were, and the merged scenarios' initial states and dynamics offsets equal.
        """
        m = self._maps
        if (id(qp.P), id(qp.A), id(qp.G)) != self.matrix_ids:
            return False
        if not (np.array_equal(np.isfinite(qp.lb), m["lb_finite"])
                and np.array_equal(np.isfinite(qp.ub), m["ub_finite"])):  # fmt: skip
            return False
        pa, pb = m["merged_rows"]
        return bool(np.array_equal(b[pa] * m["merged_scale"][0], b[pb] * m["merged_scale"][1]))

    def vectors(self, qp: TreeQP, b: np.ndarray) -> NodeVectors:
        """Scatter ``qp``'s vectors and ``b`` into the node layout."""
        m = self._maps
        n = self.n_entries
        g = np.bincount(self.zpos, weights=qp.q, minlength=n)
        e = np.zeros(n)
        e[m["e_pos"]] = b[m["e_row"]] * m["e_scale"]
        d = qp.h[self.row_of] if self.row_of.size else np.zeros(0)
        beta = np.where(self.bsgn > 0, qp.ub[self.bvar], -qp.lb[self.bvar])
        return NodeVectors(g, e, d, beta)

    def primal(self, v: np.ndarray) -> np.ndarray:
        """QP variables ``z`` of a node-form point ``v``."""
        return v[self.zpos]

    def bound_multipliers(self, lam_b: np.ndarray, n: int) -> np.ndarray:
        """Bound multipliers ``mu`` of the QP (positive on upper bounds) from ``lam_b``."""
        return np.bincount(self.bvar, weights=self.bsgn * lam_b, minlength=n)

    def forward(self, qp: TreeQP, b: np.ndarray) -> tuple[NodeQP, np.ndarray]:
        """Return this form with ``qp``'s vectors and ``b`` scattered into it (:meth:`vectors`)."""
        return NodeQP(self, self.vectors(qp, b)), b

    def inverse(self, qp: TreeQP, b: np.ndarray, point: Any) -> Any:
        """Map a node-form point ``(v, -, lam_r, lam_b)`` to ``qp``: primal and multipliers.

        ``z`` copies the node vector, ``lam`` and ``mu`` scatter the rows' and bounds'
        multipliers, and ``y`` solves the stationarity of the eliminated variables
        (:func:`~msmpc.qp.condensed.equality_multipliers`).
        """
        from ._standard import with_point
        from .condensed import dependent_factor, equality_multipliers, free_variables

        z = self.primal(point.z)
        lam = np.zeros(qp.n_inequalities)
        lam[self.row_of] = point.lam
        mu = self.bound_multipliers(point.mu, qp.n_variables)
        factor = self._maps.get("dependent")
        if factor is None:  # the form's matrices are fixed (matrix_ids): one factor
            factor = self._maps["dependent"] = dependent_factor(qp, free_variables(qp)[0])
        return with_point(point, z, equality_multipliers(qp, z, lam, mu, factor), lam, mu)


def node_form_reason(qp: TreeQP, b: np.ndarray | None = None) -> str | None:
    """Why ``qp`` has no node form (None: it has one); ``b`` defaults to ``qp.b``."""
    try:
        _Builder(qp, qp.b if b is None else b)
    except _NotATree as exc:
        return str(exc)
    return None


def node_form(qp: TreeQP, b: np.ndarray | None = None) -> NodeForm | None:
    """Return the node form of ``qp`` with right-hand side ``b`` (None: no tree holds it)."""
    if not isinstance(qp, TreeQP):
        from ..errors import ValidationError

        raise ValidationError(f"qp must be a TreeQP (msmpc.qp.assemble), got {type(qp).__name__}")
    try:
        return _Builder(qp, qp.b if b is None else np.asarray(b, dtype=float)).result
    except _NotATree:
        return None


def _unique_pairs(v: np.ndarray, n: np.ndarray, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the distinct ``(v, n)`` pairs (``0 <= n < n_nodes``), by ``v`` then ``n``.

    ``np.unique(..., axis=0)`` of the stacked pairs, by one integer key per pair.
    """
    key = np.unique(np.asarray(v, dtype=np.int64) * n_nodes + np.asarray(n, dtype=np.int64))
    return key // n_nodes, key % n_nodes


class _NotATree(Exception):
    """A coupling the node form cannot hold (its message says which)."""


def _coo(mat: sp.spmatrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = sp.coo_matrix(mat)
    return c.row.astype(np.int64), c.col.astype(np.int64), c.data


class _Builder:
    """The steps of :func:`node_form`, one method each (module docstring)."""

    def __init__(self, qp: TreeQP, b: np.ndarray) -> None:
        self.qp, self.b = qp, b
        idx = qp.index
        self.S, n1, self.nx = idx.x.shape
        self.N = n1 - 1
        self.nu = idx.u.shape[2]
        if idx.u.shape[1] != self.N:
            raise _NotATree("a control at stage N (trapezoidal discretisation)")
        self._dynamics()
        self._input_classes()
        self._state_classes()
        self._owners()
        self._carry()
        self._layout()
        self.result = self._assemble()

    # -- dynamics blocks -------------------------------------------------------------
    def _dynamics(self) -> None:
        qp, idx, S, N, nx, nu = self.qp, self.qp.index, self.S, self.N, self.nx, self.nu
        n = qp.n_variables
        n_init, n_dyn = idx.initial_rows.size, idx.dynamics_rows.size
        n_tie = idx.nonanticipativity_rows.size
        if qp.n_equalities != n_init + n_dyn + n_tie:
            raise _NotATree("equality rows beyond dynamics and non-anticipativity (blocking)")
        kind = np.full(n, 2)
        vs, vk, vj = np.full(n, -1), np.full(n, -1), np.full(n, -1)
        grid = np.indices(idx.x.shape).reshape(3, -1)
        kind[idx.x.ravel()] = 0
        vs[idx.x.ravel()], vk[idx.x.ravel()], vj[idx.x.ravel()] = grid
        grid = np.indices(idx.u.shape).reshape(3, -1)
        kind[idx.u.ravel()] = 1
        vs[idx.u.ravel()], vk[idx.u.ravel()], vj[idx.u.ravel()] = grid
        self.kind, self.vs, self.vk, self.vj = kind, vs, vk, vj
        m = qp.n_equalities
        rkind = np.full(m, 2)
        rs, rk, ri = np.full(m, -1), np.full(m, -1), np.full(m, -1)
        grid = np.indices(idx.dynamics_rows.shape).reshape(3, -1)
        rkind[idx.dynamics_rows.ravel()] = 1
        rs[idx.dynamics_rows.ravel()], rk[idx.dynamics_rows.ravel()] = grid[0], grid[1]
        ri[idx.dynamics_rows.ravel()] = grid[2]
        grid = np.indices(idx.initial_rows.shape).reshape(2, -1)
        rkind[idx.initial_rows.ravel()] = 0
        rs[idx.initial_rows.ravel()], ri[idx.initial_rows.ravel()] = grid
        r, c, v = _coo(qp.A)
        keep = rkind[r] < 2
        r, c, v = r[keep], c[keep], v[keep]
        s_r, k_r, i_r, init = rs[r], rk[r], ri[r], rkind[r] == 0
        same = vs[c] == s_r
        is_next = same & (kind[c] == 0) & np.where(init, vk[c] == 0, vk[c] == k_r + 1)
        diag = is_next & (vj[c] == i_r)
        a = np.zeros(m)
        a[r[diag]] = v[diag]
        is_x = same & ~init & (kind[c] == 0) & (vk[c] == k_r)
        is_u = same & ~init & (kind[c] == 1) & (vk[c] == k_r)
        other = ~(diag | is_x | is_u)
        if np.any(v[other] != 0):
            raise _NotATree("dynamics rows that couple other variables (a B1 u_{k+1} term)")
        if np.any(a[idx.initial_rows] == 0) or np.any(a[idx.dynamics_rows] == 0):
            raise _NotATree("a state without its own coefficient in its dynamics row")
        Ad, Bd = np.zeros((S, N, nx, nx)), np.zeros((S, N, nx, nu))
        scale = -1.0 / a[r]
        np.add.at(Ad, (s_r[is_x], k_r[is_x], i_r[is_x], vj[c[is_x]]), v[is_x] * scale[is_x])
        np.add.at(Bd, (s_r[is_u], k_r[is_u], i_r[is_u], vj[c[is_u]]), v[is_u] * scale[is_u])
        self.a, self.Ad, self.Bd = a, Ad, Bd
        self.row_kind = rkind

    # -- classes -----------------------------------------------------------------------
    def _input_classes(self) -> None:
        idx, S, N = self.qp.index, self.S, self.N
        pairs = idx.nonanticipativity_pairs
        n = N * S
        if pairs.size:
            k, s, t = pairs.T
            adj = sp.coo_matrix((np.ones(k.size), (k * S + s, k * S + t)), shape=(n, n))
        else:
            adj = sp.coo_matrix((n, n))
        _, label = connected_components(adj, directed=False)
        self.u_class = label.reshape(N, S)  # global input-class ids

    def _state_classes(self) -> None:
        idx, S, N, b, a = self.qp.index, self.S, self.N, self.b, self.a
        x0 = b[idx.initial_rows] / a[idx.initial_rows]
        label = np.zeros((N + 1, S), dtype=np.int64)
        label[0] = np.unique(x0, axis=0, return_inverse=True)[1].ravel()
        c = b[idx.dynamics_rows] / a[idx.dynamics_rows]
        for k in range(N):
            if np.unique(label[k]).size == S:
                label[k + 1] = label[k]
                continue
            key = np.column_stack([label[k], self.u_class[k], self.Ad[:, k].reshape(S, -1),
                                   self.Bd[:, k].reshape(S, -1), c[:, k]])  # fmt: skip
            label[k + 1] = np.unique(key, axis=0, return_inverse=True)[1].ravel()
        counts = np.array([np.unique(lk).size for lk in label])
        first = np.concatenate([[0], np.cumsum(counts)])
        relabel = np.empty_like(label)
        for k in range(N + 1):
            relabel[k] = np.unique(label[k], return_inverse=True)[1].ravel() + first[k]
        self.node_of = relabel  # (N+1, S) node of each scenario's state
        nn = int(first[-1])
        self.stage = np.repeat(np.arange(N + 1), counts)
        self.parent = np.full(nn, -1)
        self.parent[relabel[1:].ravel()] = relabel[:-1].ravel()
        rep = np.full(nn, S)
        np.minimum.at(rep, relabel.ravel(), np.tile(np.arange(S), N + 1))
        self.rep = rep  # smallest scenario of each node
        self._merged_rows(x0, c)

    def _merged_rows(self, x0: np.ndarray, c: np.ndarray) -> None:
        """Pairs of equality rows the merges assume equal (checked at every solve)."""
        idx, a = self.qp.index, self.a
        s = np.arange(self.S)
        pa, pb = [], []
        for k in range(self.N + 1):
            rep = self.rep[self.node_of[k]]
            other = rep != s
            rows = idx.initial_rows if k == 0 else idx.dynamics_rows[:, k - 1]
            pa.append(rows[rep[other]].ravel())
            pb.append(rows[s[other]].ravel())
        pa_arr, pb_arr = np.concatenate(pa), np.concatenate(pb)
        self.merged = (pa_arr, pb_arr, 1.0 / a[pa_arr], 1.0 / a[pb_arr])

    # -- owners of variables -----------------------------------------------------------
    def _lca(self, group: np.ndarray, nodes: np.ndarray, n_groups: int) -> np.ndarray:
        """Deepest common ancestor of each group's nodes (-1: in different trees)."""
        cur = nodes.copy()
        while True:
            depth = self.stage[cur]
            low = np.full(n_groups, np.iinfo(np.int64).max)
            np.minimum.at(low, group, depth)
            deep = depth > low[group]
            if deep.any():
                cur[deep] = self.parent[cur[deep]]
                continue
            lo = np.full(n_groups, np.iinfo(np.int64).max)
            hi = np.full(n_groups, -1)
            np.minimum.at(lo, group, cur)
            np.maximum.at(hi, group, cur)
            split = lo[group] != hi[group]
            if not split.any():
                out = np.full(n_groups, -1)
                out[group] = cur
                return out
            if np.any(self.stage[cur[split]] == 0):
                raise _NotATree("variables shared across two trees (different initial states)")
            cur[split] = self.parent[cur[split]]

    def _owners(self) -> None:
        qp, S, N, nx, nu = self.qp, self.S, self.N, self.nx, self.nu
        idx = qp.index
        n, nn = qp.n_variables, self.parent.size
        red = np.full(n, -1)
        xs = idx.x  # (S, N+1, nx)
        red[xs] = self.node_of.T[:, :, None] * nx + np.arange(nx)
        ucls_ids, ucls = np.unique(self.u_class, return_inverse=True)
        ucls = ucls.reshape(N, S)
        n_ucls = ucls_ids.size
        red[idx.u] = nn * nx + ucls.T[:, :, None] * nu + np.arange(nu)
        others = np.flatnonzero(red < 0)
        base = nn * nx + n_ucls * nu
        red[others] = base + np.arange(others.size)
        nred = base + others.size
        owner = np.full(nred, -1)
        owner[: nn * nx] = np.repeat(np.arange(nn), nx)
        u_owner = self._lca(ucls.ravel(), self.node_of[:N].ravel(), n_ucls)
        owner[nn * nx : base] = np.repeat(u_owner, nu)
        self.red, self.owner, self.nred, self.n_state_red = red, owner, nred, nn * nx
        self._rows(others, base)

    def _rows(self, others: np.ndarray, base: int) -> None:
        """Node of each row of ``G`` (deepest variable), then owners of slacks and epigraph."""
        qp = self.qp
        r, c, _ = _coo(qp.G)
        m = qp.n_inequalities
        v = self.red[c]
        known = self.owner[v] >= 0
        row_node = np.full(m, -1)
        depth = np.where(known, self.stage[np.maximum(self.owner[v], 0)], -1)
        order = np.lexsort((depth, r))
        last = np.concatenate([r[order][1:] != r[order][:-1], [True]]) if r.size else order
        pick = order[last]
        row_node[r[pick]] = np.where(depth[pick] >= 0, self.owner[v[pick]], -1)
        rest_red = self.red[others]  # reduced ids of slacks and the epigraph
        in_row = ~known & (row_node[r] >= 0)
        g_var = v[in_row] - base
        if rest_red.size:
            owner = self._lca_or_root(g_var, row_node[r[in_row]], rest_red.size)
            self.owner[rest_red] = owner
        if np.any(self.owner < 0):  # pragma: no cover - every variable has a node by now
            raise _NotATree("a variable in no row of a node")
        v_owner = self.owner[v]
        depth = self.stage[v_owner]
        order = np.lexsort((depth, r))
        if r.size:
            last = np.concatenate([r[order][1:] != r[order][:-1], [True]])
            row_node[r[order[last]]] = v_owner[order[last]]
        if np.any(row_node < 0) and m:
            raise _NotATree("an inequality row without variables")
        self.row_node = row_node
        self.g_entries = (r, v)

    def _lca_or_root(self, group: np.ndarray, nodes: np.ndarray, n_groups: int) -> np.ndarray:
        out = np.zeros(n_groups, dtype=np.int64)  # unused by any row: the first root
        present = np.unique(group)
        if present.size:
            out[present] = self._lca(group, nodes, n_groups)[present]
        return out

    # -- carried variables -------------------------------------------------------------
    def _usage(self) -> tuple[np.ndarray, np.ndarray]:
        """(reduced variable, node) pairs: each variable where a block or row needs it."""
        qp = self.qp
        r, v = self.g_entries
        uses_v, uses_n = [v], [self.row_node[r]]
        pr, pc, _ = _coo(qp.P)
        a, b = self.red[pr], self.red[pc]
        deeper = np.where(self.stage[self.owner[a]] >= self.stage[self.owner[b]], a, b)
        node = self.owner[deeper]
        uses_v += [a, b]
        uses_n += [node, node]
        # dynamics of each non-root node use its representative's u_{k-1} at the parent
        child = np.flatnonzero(self.parent >= 0)
        s, k = self.rep[child], self.stage[child] - 1
        u_red = self.red[qp.index.u[s, k]]  # (n_child, nu)
        uses_v.append(u_red.ravel())
        uses_n.append(np.repeat(self.parent[child], self.nu))
        self.P_entries = (a, b, node)
        return np.concatenate(uses_v), np.concatenate(uses_n)

    def _carry(self) -> None:
        v, n = _unique_pairs(*self._usage(), self.parent.size)
        carried_v, carried_n = [], []
        pending = self.owner[v] != n
        v, n = v[pending], n[pending]
        while v.size:
            carried_v.append(v)
            carried_n.append(n)
            n = self.parent[n]
            if np.any(n < 0):
                raise _NotATree("a row or cost term across two branches of the tree")
            go_on = self.owner[v] != n
            v, n = v[go_on], n[go_on]
        if carried_v:
            cv, cn = _unique_pairs(np.concatenate(carried_v), np.concatenate(carried_n),
                                   self.parent.size)  # fmt: skip
            cp = np.column_stack([cv, cn])
        else:
            cp = np.zeros((0, 2), dtype=np.int64)
        self.carried = cp  # (variable, node)

    # -- layout ------------------------------------------------------------------------
    def _layout(self) -> None:
        """Each node's vector: carried (by id), own states, owned decisions (by id)."""
        nn, nx = self.parent.size, self.nx
        own_state = np.arange(self.n_state_red)
        decided = np.arange(self.n_state_red, self.nred)
        node = np.concatenate([self.carried[:, 1], own_state // nx, self.owner[decided]])
        cat = np.concatenate([np.zeros(len(self.carried), int),
                              np.ones(own_state.size, int), np.full(decided.size, 2)])  # fmt: skip
        var = np.concatenate([self.carried[:, 0], own_state, decided])
        order = np.lexsort((var, cat, node))
        node, cat, var = node[order], cat[order], var[order]
        counts = np.bincount(node, minlength=nn)
        self.nv = counts
        self.nxt = np.bincount(node, weights=(cat < 2), minlength=nn).astype(np.int64)
        self.off_v = np.concatenate([[0], np.cumsum(counts)])
        key = node * self.nred + var
        self.key_order = np.argsort(key, kind="stable")
        self.key = key[self.key_order]

    def pos(self, var: np.ndarray, node: np.ndarray) -> np.ndarray:
        """Flat position of reduced variables ``var`` in the vectors of ``node``."""
        key = np.asarray(node, dtype=np.int64) * self.nred + var
        at = np.searchsorted(self.key, key)
        at = np.minimum(at, self.key.size - 1)
        if np.any(self.key[at] != key):  # pragma: no cover - the carry step guarantees it
            raise _NotATree("internal: a variable missing from its node")
        return self.key_order[at]

    # -- the node QP ---------------------------------------------------------------------
    def _assemble(self) -> NodeForm:
        qp = self.qp
        nv, nxt, off_v = self.nv, self.nxt, self.off_v
        off_H = np.concatenate([[0], np.cumsum(nv * nv)])
        zpos = self.pos(self.red, self.owner[self.red])
        a, b, node = self.P_entries
        _, _, pdata = _coo(qp.P)
        H_dst = (off_H[node] + (self.pos(a, node) - off_v[node]) * nv[node]
                 + self.pos(b, node) - off_v[node])  # fmt: skip
        H = np.bincount(H_dst, weights=pdata, minlength=int(off_H[-1]))
        E, off_E, e_maps = self._dynamics_map()
        C, off_C, off_r, row_of, C_dst = self._row_blocks()
        bpos, bsgn, bvar, off_b = self._bounds(zpos)
        pa, pb, sa, sb = self.merged
        maps = {
            "H_dst": H_dst, "C_dst": C_dst, **e_maps,
            "lb_finite": np.isfinite(qp.lb), "ub_finite": np.isfinite(qp.ub),
            "merged_rows": (pa, pb), "merged_scale": (sa, sb),
        }  # fmt: skip
        return NodeForm(
            parent=self.parent, stage=self.stage, nxt=nxt, nv=nv, off_v=off_v, off_H=off_H,
            off_E=off_E, off_C=off_C, off_r=off_r, off_b=off_b, H=H, E=E, C=C, bpos=bpos,
            bsgn=bsgn, zpos=zpos, row_of=row_of, bvar=bvar,
            matrix_ids=(id(qp.P), id(qp.A), id(qp.G)), _maps=maps,
        )  # fmt: skip

    def _dynamics_map(self) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """``E`` (own states from the representative's dynamics, carried ones copied)."""
        idx, nx = self.qp.index, self.nx
        parent, nv, nxt, off_v = self.parent, self.nv, self.nxt, self.off_v
        nn = parent.size
        size = np.where(parent >= 0, nxt * nv[np.maximum(parent, 0)], 0)
        off_E = np.concatenate([[0], np.cumsum(size)])
        E = np.zeros(int(off_E[-1]))
        child = np.flatnonzero(parent >= 0)
        p, s, k = parent[child], self.rep[child], self.stage[child] - 1
        own_row = self.pos(np.arange(self.n_state_red).reshape(nn, nx)[child],
                           child[:, None]) - off_v[child][:, None]  # fmt: skip
        x_col = self.pos(self.red[idx.x[s, k]], p[:, None]) - off_v[p][:, None]
        u_col = self.pos(self.red[idx.u[s, k]], p[:, None]) - off_v[p][:, None]
        base = off_E[child][:, None, None] + own_row[:, :, None] * nv[p][:, None, None]
        E[(base + x_col[:, None, :]).ravel()] = self.Ad[s, k].ravel()
        np.add.at(E, (base + u_col[:, None, :]).ravel(), self.Bd[s, k].ravel())
        cv, cn = self.carried[:, 0], self.carried[:, 1]
        if cv.size:
            row = self.pos(cv, cn) - off_v[cn]
            col = self.pos(cv, parent[cn]) - off_v[parent[cn]]
            E[off_E[cn] + row * nv[parent[cn]] + col] = 1.0
        roots = np.flatnonzero(parent < 0)
        rows = np.concatenate([idx.dynamics_rows[s, k], idx.initial_rows[self.rep[roots]]])
        pos = np.concatenate([(own_row + off_v[child][:, None]),
                              self.pos(np.arange(self.n_state_red).reshape(nn, nx)[roots],
                                       roots[:, None])])  # fmt: skip
        maps = {"e_pos": pos.ravel(), "e_row": rows.ravel(), "e_scale": 1.0 / self.a[rows.ravel()]}
        return E, off_E, maps

    def _row_blocks(self) -> tuple[np.ndarray, ...]:
        qp, nv, off_v = self.qp, self.nv, self.off_v
        m = qp.n_inequalities
        nn = nv.size
        row_of = np.argsort(self.row_node, kind="stable") if m else np.zeros(0, int)
        counts = np.bincount(self.row_node, minlength=nn) if m else np.zeros(nn, int)
        off_r = np.concatenate([[0], np.cumsum(counts)])
        off_C = np.concatenate([[0], np.cumsum(counts * nv)])
        local = np.empty(m, dtype=np.int64)
        local[row_of] = np.arange(m) - off_r[self.row_node[row_of]] if m else local
        r, v = self.g_entries
        node = self.row_node[r]
        C_dst = off_C[node] + local[r] * nv[node] + self.pos(v, node) - off_v[node]
        _, _, gdata = _coo(qp.G)
        C = np.bincount(C_dst, weights=gdata, minlength=int(off_C[-1]))
        return C, off_C, off_r, row_of, C_dst

    def _bounds(self, zpos: np.ndarray) -> tuple[np.ndarray, ...]:
        qp = self.qp
        lo, up = np.flatnonzero(np.isfinite(qp.lb)), np.flatnonzero(np.isfinite(qp.ub))
        bvar = np.concatenate([lo, up])
        bsgn = np.concatenate([-np.ones(lo.size), np.ones(up.size)])
        bnode = self.owner[self.red[bvar]]
        order = np.lexsort((bvar, bnode))
        bvar, bsgn, bnode = bvar[order], bsgn[order], bnode[order]
        counts = np.bincount(bnode, minlength=self.nv.size)
        off_b = np.concatenate([[0], np.cumsum(counts)])
        return zpos[bvar], bsgn, bvar, off_b
