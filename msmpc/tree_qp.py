r"""Assembly of the sparse tree QP and its inverse map.

The problem of :mod:`msmpc.problem` becomes

.. math::
    \min_z \tfrac12 z^\top P z + q^\top z \quad\text{s.t.}\quad A z = b,\;
    G z \le h,\; lb \le z \le ub,

with the variables of scenario :math:`s` stored stage-interleaved,
:math:`(x^s_0, u^s_0, x^s_1, u^s_1, \dots, x^s_N[, u^s_N])`, followed by the slacks of soft
constraints and, for ``objective="worst"``, the epigraph variable :math:`t`.
Equality rows are, in order: initial states :math:`x^s_0 = x_0`; dynamics
:math:`x^s_{k+1} - A^s_k x^s_k - B^s_k u^s_k - B^{+,s}_k u^s_{k+1} = 0`; and one
non-anticipativity block :math:`u^{s}_k - u^{s_0}_k = 0` per pair the tree implies.  Simple
bounds go to ``lb``/``ub``; only soft constraints and the epigraph produce rows of ``G``.

Every block is written with its full dense pattern (explicit zeros kept), so two problems
with the same dimensions, tree and cost/constraint *structure* produce matrices with the same
sparsity pattern — the condition for updating a factorised solver in place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .problem import MultiStageProblem

__all__ = ["QPIndex", "TreeQP", "assemble"]


@dataclass(frozen=True, eq=False)
class QPIndex:
    """Where each problem quantity lives in the QP (the inverse map of assembly).

    Attributes
    ----------
    x : ndarray of int, shape (S, N+1, nx)
        Variable index of :math:`x^s_k[i]`.
    u : ndarray of int, shape (S, n_controls, nu)
        Variable index of :math:`u^s_k[i]`.
    slack : ndarray of int, shape (n_slack,)
        Variable indices of the slacks.
    slack_owner : ndarray of int, shape (n_slack, 4)
        For each slack: scenario, stage, state component and side (+1 upper, -1 lower).
    epigraph : int or None
        Index of the epigraph variable for ``objective="worst"``.
    initial_rows : ndarray of int, shape (S, nx)
        Rows of ``A``/``b`` holding :math:`x^s_0 = x_0`.
    dynamics_rows : ndarray of int, shape (S, N, nx)
    nonanticipativity_rows : ndarray of int, shape (n_pairs, nu)
    nonanticipativity_pairs : ndarray of int, shape (n_pairs, 3)
        ``(stage, s, s0)`` for each block of rows.
    """

    x: np.ndarray
    u: np.ndarray
    slack: np.ndarray
    slack_owner: np.ndarray
    epigraph: int | None
    initial_rows: np.ndarray
    dynamics_rows: np.ndarray
    nonanticipativity_rows: np.ndarray
    nonanticipativity_pairs: np.ndarray


@dataclass(frozen=True, eq=False)
class TreeQP:
    r"""Sparse QP :math:`\min \tfrac12 z^\top P z + q^\top z`, :math:`Az=b`, :math:`Gz\le h`, box.

    ``P`` is the full symmetric matrix (CSC); ``G`` may have zero rows.
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    G: sp.csc_matrix
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    index: QPIndex
    csc_maps: dict[str, _CSCMap | None] | None = None

    @property
    def n_variables(self) -> int:
        """Number of QP variables."""
        return self.q.size

    @property
    def n_equalities(self) -> int:
        """Number of equality rows."""
        return self.b.size

    @property
    def n_inequalities(self) -> int:
        """Number of inequality rows of ``G`` (bounds not counted)."""
        return self.h.size

    def with_initial_state(self, x0: np.ndarray) -> np.ndarray:
        """Return the right-hand side ``b`` for ``x0`` of shape (nx,) or per scenario (S, nx)."""
        b = self.b.copy()
        b[self.index.initial_rows] = x0
        return b

    def objective(self, z: np.ndarray) -> float:
        r"""Evaluate :math:`\tfrac12 z^\top P z + q^\top z`."""
        return float(0.5 * z @ (self.P @ z) + self.q @ z)


@dataclass(frozen=True, eq=False)
class _CSCMap:
    """How the COO triplets of one matrix map to its CSC arrays (reused across assemblies)."""

    rows: np.ndarray
    cols: np.ndarray
    order: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray
    shape: tuple[int, int]


def _csc(rows, cols, data, shape, previous: _CSCMap | None = None):
    """CSC matrix from COO triplets (summing duplicates); reuses ``previous`` when it fits.

    Returns the matrix and its :class:`_CSCMap` (``None`` if the triplets had duplicates).
    """
    rows, cols, data = (np.ravel(a) for a in np.broadcast_arrays(rows, cols, data))
    m = previous
    if not (
        m is not None
        and m.shape == shape
        and m.rows.size == rows.size
        and np.array_equal(m.rows, rows)
        and np.array_equal(m.cols, cols)
    ):
        order = np.lexsort((rows, cols))  # column-major, rows ascending within a column
        r_sorted, c_sorted = rows[order], cols[order]
        dup = np.any((r_sorted[1:] == r_sorted[:-1]) & (c_sorted[1:] == c_sorted[:-1]))
        if dup:
            return sp.csc_matrix((data.astype(float), (rows, cols)), shape=shape), None
        indptr = np.zeros(shape[1] + 1, dtype=np.int32)
        np.cumsum(np.bincount(cols, minlength=shape[1]), out=indptr[1:])
        m = _CSCMap(rows.copy(), cols.copy(), order, r_sorted.astype(np.int32), indptr, shape)
    mat = sp.csc_matrix((data[m.order].astype(float), m.indices, m.indptr), shape=shape)
    return mat, m


def _block_entries(idx_a: np.ndarray, idx_b: np.ndarray, mat: np.ndarray, weight: np.ndarray):
    """COO triplets of ``weight[s] * mat`` placed at rows idx_a[..., i], cols idx_b[..., j]."""
    rows = idx_a[..., :, None]
    cols = idx_b[..., None, :]
    data = weight.reshape((-1,) + (1,) * (idx_a.ndim)) * mat
    return np.broadcast_arrays(rows, cols, data)


def assemble(problem: MultiStageProblem, like: TreeQP | None = None) -> TreeQP:
    """Assemble the tree QP of ``problem`` (vectorised; the initial state is set to 0).

    Use :meth:`TreeQP.with_initial_state` to obtain ``b`` for a given :math:`x_0`.  Given
    ``like`` — a QP assembled before from a problem of the same structure (for instance at
    another design parameter) — its CSC orderings are reused and only values are written;
    the structure is compared first, so a different one is assembled from scratch.

    Returns
    -------
    TreeQP
        With its :class:`QPIndex`, from which :class:`~msmpc.plan.Plan` is built.
    """
    S, N, nx, nu = problem.n_scenarios, problem.horizon, problem.nx, problem.nu
    n_ctrl = problem.n_controls
    trapezoidal = n_ctrl == N + 1
    stage_w = nx + nu
    n_per = N * stage_w + nx + (nu if trapezoidal else 0)
    base = (np.arange(S) * n_per)[:, None, None]
    x_idx = base + (np.arange(N + 1) * stage_w)[None, :, None] + np.arange(nx)[None, None, :]
    u_idx = base + (np.arange(n_ctrl) * stage_w + nx)[None, :, None] + np.arange(nu)[None, None, :]
    n_main = S * n_per

    # --- simple bounds and soft constraints ---------------------------------------------
    lb_main = np.full(n_main, -np.inf)
    ub_main = np.full(n_main, np.inf)
    u_lo, u_up = problem.input_bounds
    lb_main[u_idx] = u_lo
    ub_main[u_idx] = u_up
    x_lo, x_up = problem.state_bounds
    t_lo, t_up = problem.terminal_bounds
    soft: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    stages = np.broadcast_to(np.arange(1, N + 1)[None, :, None], (S, N, nx))
    scen = np.broadcast_to(np.arange(S)[:, None, None], (S, N, nx))
    comp = np.broadcast_to(np.arange(nx)[None, None, :], (S, N, nx))
    st_lo = np.broadcast_to(x_lo[:, None, :], (S, N, nx))
    st_up = np.broadcast_to(x_up[:, None, :], (S, N, nx))
    owners_state = np.stack([scen, stages, comp], axis=-1)
    if problem.soft_state:
        soft.append((x_idx[:, 1:], st_lo, st_up, owners_state))
    else:
        lb_main[x_idx[:, 1:]] = np.maximum(lb_main[x_idx[:, 1:]], st_lo)
        ub_main[x_idx[:, 1:]] = np.minimum(ub_main[x_idx[:, 1:]], st_up)
    if problem.soft_terminal:
        soft.append((x_idx[:, N], t_lo, t_up, owners_state[:, -1]))
    else:
        lb_main[x_idx[:, N]] = np.maximum(lb_main[x_idx[:, N]], t_lo)
        ub_main[x_idx[:, N]] = np.minimum(ub_main[x_idx[:, N]], t_up)

    g_var, g_sign, g_rhs, g_owner = [], [], [], []
    for idx, lo, up, owner in soft:
        idx, lo, up = idx.ravel(), lo.ravel(), up.ravel()
        owner = owner.reshape(-1, 3)
        for bound, sign in ((up, 1.0), (lo, -1.0)):
            finite = np.isfinite(bound)
            g_var.append(idx[finite])
            g_sign.append(np.full(finite.sum(), sign))
            g_rhs.append(sign * bound[finite])
            g_owner.append(np.column_stack([owner[finite], np.full(finite.sum(), int(sign))]))
    g_var_a = np.concatenate(g_var) if g_var else np.zeros(0, dtype=int)
    n_slack = g_var_a.size
    slack_idx = n_main + np.arange(n_slack)
    worst = problem.objective == "worst"
    epi = n_main + n_slack if worst else None
    n_var = n_main + n_slack + (1 if worst else 0)

    # --- cost --------------------------------------------------------------------------
    weights = problem.tree.weights if not worst else np.ones(S)
    p_rows, p_cols, p_data = [], [], []
    q = np.zeros(n_var)
    sc, tc = problem.stage_cost, problem.terminal_cost
    lin_rows, lin_cols, lin_data = [], [], []  # epigraph rows for "worst"

    def add_quad(mat, idx):
        if mat is None:
            return
        r_, c_, d_ = _block_entries(idx, idx, mat, weights)
        p_rows.append(r_.ravel())
        p_cols.append(c_.ravel())
        p_data.append(d_.ravel())

    def add_lin(vec, idx):
        if vec is None:
            return
        wv = weights.reshape((-1,) + (1,) * (idx.ndim - 1)) * vec
        if worst:
            lin_rows.append(
                np.broadcast_to(
                    np.arange(S).reshape((-1,) + (1,) * (idx.ndim - 1)), idx.shape
                ).ravel()
            )
            lin_cols.append(idx.ravel())
            lin_data.append(np.broadcast_to(vec, idx.shape).ravel())
        else:
            np.add.at(q, idx.ravel(), np.broadcast_to(wv, idx.shape).ravel())

    if sc is not None:
        add_quad(sc.Q, x_idx[:, :N])
        add_quad(sc.R, u_idx[:, :N])
        add_lin(sc.q, x_idx[:, :N])
        add_lin(sc.r, u_idx[:, :N])
    if tc is not None:
        add_quad(tc.Q, x_idx[:, N])
        add_lin(tc.q, x_idx[:, N])
    q[slack_idx] = problem.soft_penalty
    if worst:
        q[epi] = 1.0
    prev = like.csc_maps if like is not None and like.csc_maps is not None else {}
    maps: dict[str, _CSCMap | None] = {}
    if p_rows:
        P, maps["P"] = _csc(
            np.concatenate(p_rows),
            np.concatenate(p_cols),
            np.concatenate(p_data),
            (n_var, n_var),
            prev.get("P"),
        )
    else:
        P = sp.csc_matrix((n_var, n_var))

    # --- equality constraints ------------------------------------------------------------
    init_rows = np.arange(S * nx).reshape(S, nx)
    dyn_rows = S * nx + np.arange(S * N * nx).reshape(S, N, nx)
    pairs = problem.tree.nonanticipativity_pairs()
    pairs = pairs[pairs[:, 0] < n_ctrl]
    n_pairs = pairs.shape[0]
    na_rows = S * nx + S * N * nx + np.arange(n_pairs * nu).reshape(n_pairs, nu)
    n_eq = S * nx + S * N * nx + n_pairs * nu
    ones = np.ones(1)
    a_parts = [
        (init_rows, x_idx[:, 0], ones),
        (dyn_rows, x_idx[:, 1:], ones),
    ]
    trip = [np.broadcast_arrays(r, c, d) for r, c, d in a_parts]
    unit = np.ones(S)
    trip.append(_block_entries(dyn_rows, x_idx[:, :N], -problem.A, unit))
    trip.append(_block_entries(dyn_rows, u_idx[:, :N], -problem.B, unit))
    if trapezoidal:
        trip.append(_block_entries(dyn_rows, u_idx[:, 1 : N + 1], -problem.B_next, unit))
    if n_pairs:
        k, s, s0 = pairs.T
        trip.append(np.broadcast_arrays(na_rows, u_idx[s, k], ones))
        trip.append(np.broadcast_arrays(na_rows, u_idx[s0, k], -ones))
    A, maps["A"] = _csc(
        np.concatenate([t[0].ravel() for t in trip]),
        np.concatenate([t[1].ravel() for t in trip]),
        np.concatenate([t[2].ravel() for t in trip]),
        (n_eq, n_var),
        prev.get("A"),
    )
    b = np.zeros(n_eq)

    # --- inequality rows (soft constraints, epigraph) --------------------------------------
    g_r, g_c, g_d = [], [], []
    h_parts = []
    if n_slack:
        rows = np.arange(n_slack)
        g_r += [rows, rows]
        g_c += [g_var_a, slack_idx]
        g_d += [np.concatenate(g_sign), -np.ones(n_slack)]
        h_parts.append(np.concatenate(g_rhs))
    n_ineq = n_slack
    if worst:
        rows0 = n_ineq
        if lin_rows:
            g_r.append(rows0 + np.concatenate(lin_rows))
            g_c.append(np.concatenate(lin_cols))
            g_d.append(np.concatenate(lin_data))
        g_r.append(rows0 + np.arange(S))
        g_c.append(np.full(S, epi))
        g_d.append(-np.ones(S))
        h_parts.append(np.zeros(S))
        n_ineq += S
    if g_r:
        G, maps["G"] = _csc(
            np.concatenate(g_r),
            np.concatenate(g_c),
            np.concatenate(g_d),
            (n_ineq, n_var),
            prev.get("G"),
        )
    else:
        G = sp.csc_matrix((0, n_var))
    h = np.concatenate(h_parts) if h_parts else np.zeros(0)

    lb = np.concatenate([lb_main, np.zeros(n_slack), [-np.inf] if worst else []])
    ub = np.concatenate([ub_main, np.full(n_slack, np.inf), [np.inf] if worst else []])
    index = QPIndex(
        x=x_idx,
        u=u_idx,
        slack=slack_idx,
        slack_owner=(np.concatenate(g_owner).astype(int) if g_owner else np.zeros((0, 4), int)),
        epigraph=epi,
        initial_rows=init_rows,
        dynamics_rows=dyn_rows,
        nonanticipativity_rows=na_rows,
        nonanticipativity_pairs=pairs,
    )
    return TreeQP(P=P, q=q, A=A, b=b, G=G, h=h, lb=lb, ub=ub, index=index, csc_maps=maps)
