r"""A node form in scaled units: the change of variables the tree interior point solves in.

With diagonal factors of the tree QP (the certificate's balanced units,
:func:`msmpc.qp.certificate.qp_frame`, or its equilibration: a factor :math:`d_j` per
variable, shared by a state or input component, :math:`f_r` per row of :math:`G`,
:math:`c` for the cost), the node form's flat vector is
:math:`v = S \hat v` with :math:`S = \operatorname{diag}(s)`, :math:`s_p = d_j` at the
position :math:`p` of variable :math:`j` (a carried copy takes its source's factor), and

.. math::
    \hat H_n = c\,S_n H_n S_n,\quad \hat g = c\,S g,\quad
    \hat E_c = S_c^{-1} E_c S_{p(c)},\quad \hat e = S^{-1} e,\quad
    \hat C_n = F_n C_n S_n,\quad \hat d = F d,\quad \hat\beta_j = \beta_j / s_{i_j}.

The minimisers map back by :math:`v = S\hat v`, the multipliers of the rows by
:math:`\lambda = F\hat\lambda / c`, of the bounds by :math:`\lambda_{b,j} = \hat\lambda_{b,j}
/ (c\, s_{i_j})` and of the dynamics rows by :math:`\pi = \hat\pi / (c\, s)`.  All factors
are powers of two, so the transform is exact in floating point.  The interior point's
stopping rule then measures its residuals in those units: a problem stated in other units
(states × 1e6, a cost × 1e-8) is the same problem to it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..qp.node_form import NodeForm, NodeQP, NodeVectors

__all__ = ["NodeScaling", "node_scaling"]


@dataclass(frozen=True, eq=False)
class NodeScaling:
    """The scaled node form of one set of matrices and its maps (module docstring).

    Attributes
    ----------
    form : NodeForm
        The node form in scaled units (``H``, ``E``, ``C`` scaled; the layout unchanged).
    s : ndarray (n_entries,)
        Factor of each flat node-vector entry.
    f : ndarray (n_rows,)
        Factor of each node row.
    cost : float
        Factor of the cost.
    """

    form: NodeForm
    s: np.ndarray
    f: np.ndarray
    cost: float

    def forward(self, node_qp: NodeQP) -> NodeQP:
        """Return ``node_qp``'s vectors in scaled units on :attr:`form`."""
        vec, s = node_qp.vectors, self.s
        return NodeQP(self.form, NodeVectors(g=self.cost * s * vec.g, e=vec.e / s,
                                             d=self.f * vec.d,
                                             beta=vec.beta / s[self.form.bpos]))  # fmt: skip

    def inverse(self, point: Any) -> Any:
        """Map a point ``(v, pi, lam_r, lam_b)`` of the scaled form back to the node form."""
        s, c = self.s, self.cost
        return replace(point, z=s * point.z, y=point.y / (c * s), lam=self.f * point.lam / c,
                       mu=point.mu / (c * s[self.form.bpos]))  # fmt: skip


def node_scaling(form: NodeForm, d: np.ndarray, f: np.ndarray, cost: float) -> NodeScaling:
    """Return the scaled form of ``form`` for variable, row and cost factors ``d, f, cost``.

    Parameters
    ----------
    form : NodeForm
        A tree QP's node form.
    d : ndarray (n,)
        Factor of each tree-QP variable.
    f : ndarray (m,)
        Factor of each row of the tree QP's ``G``.
    cost : float
        Factor of the cost.
    """
    f_rows = np.asarray(f, dtype=float)[form.row_of] if form.row_of.size else np.zeros(0)
    base = form.off_v[:-1]
    row_h, col_h = _block_entries(base, base, form.nv, form.nv)
    kp = np.where(form.parent >= 0, form.nv[np.maximum(form.parent, 0)], 0)
    row_e, col_e = _block_entries(base, form.off_v[np.maximum(form.parent, 0)], form.nxt, kp)
    s = _entry_factors(form, np.asarray(d, dtype=float), row_e, col_e)
    row_c, col_c = _block_entries(form.off_r[:-1], base, np.diff(form.off_r), form.nv)
    scaled = replace(
        form,
        H=cost * s[row_h] * form.H * s[col_h],
        E=form.E * s[col_e] / s[row_e],
        C=f_rows[row_c] * form.C * s[col_c] if form.C.size else form.C,
    )
    return NodeScaling(scaled, s, f_rows, float(cost))


def _block_entries(row_base, col_base, rows, cols) -> tuple[np.ndarray, np.ndarray]:
    """Row and column index of every entry of the nodes' row-major (rows x cols) blocks."""
    sizes = rows * cols
    node = np.repeat(np.arange(sizes.size), sizes)
    local = np.arange(node.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    width = np.maximum(cols, 1)[node]
    return row_base[node] + local // width, col_base[node] + local % width


def _entry_factors(form: NodeForm, d: np.ndarray, row_e: np.ndarray, col_e: np.ndarray):
    """Factor of each flat entry: its variable's, or a carried copy's source's (else 1).

    ``row_e``, ``col_e``: the child and parent entry of every entry of ``form.E``; an
    augmented-state entry whose dynamics row has one nonzero copies that parent entry.
    """
    n = form.n_entries
    s = np.full(n, np.nan)
    s[form.zpos] = d
    nz = np.flatnonzero(form.E)
    single = np.bincount(row_e[nz], minlength=n)[row_e[nz]] == 1
    source = np.full(n, -1)
    source[row_e[nz[single]]] = col_e[nz[single]]
    for _ in range(form.n_nodes):  # chains of copies: parents' factors first
        todo = np.flatnonzero(np.isnan(s) & (source >= 0) & ~np.isnan(s[np.maximum(source, 0)]))
        if not todo.size:
            break
        s[todo] = s[source[todo]]
    s[np.isnan(s)] = 1.0
    return s
