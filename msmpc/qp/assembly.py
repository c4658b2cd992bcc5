r"""Assembly of the sparse tree QP, its inverse map, and its per-step data.

The problem of :mod:`msmpc.problem` becomes

.. math::
    \min_z \tfrac12 z^\top P z + q^\top z + c_0 \quad\text{s.t.}\quad A z = b,\;
    G z \le h,\; lb \le z \le ub,

with the variables of scenario :math:`s` stored stage-interleaved,
:math:`(x^s_0, u^s_0, x^s_1, u^s_1, \dots, x^s_N[, u^s_N])`, followed by the slacks of soft
constraints and, for ``objective="worst"``, the epigraph variable :math:`t`.

Equality rows, in order: initial states :math:`x^s_0 = x_0`; dynamics
:math:`x^s_{k+1} - A^s_k x^s_k - B^s_k u^s_k - B^{+,s}_k u^s_{k+1} = c^s_k` (affine term and
disturbance vertex); non-anticipativity :math:`u^{s_i}_k - u^{s_{i-1}}_k = 0` along the chain
of each tree node's scenarios; move blocking :math:`u^s_k - u^s_{k-1} = 0` at held stages
(only for the scenario that represents its tree node, the others follow by
non-anticipativity).  Inequality rows:
soft bounds, general constraints :math:`F x + G u`, terminal polytopes, input rates
:math:`u_k - u_{k-1}` and the epigraph.  Simple bounds go to ``lb``/``ub``.

Structure and data are separate.  :func:`assemble` fixes the sparsity pattern (every block
with its full dense pattern, explicit zeros kept) and holds the default data (x0 = 0, no
previous input, zero references); :func:`msmpc.qp.step_qp` writes the data of one solve
into the vectors, so a factorised solver can be updated in place.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import ValidationError
from ..problem.multistage import MultiStageProblem
from ._template import INACTIVE_RHS, StepTemplate, default_data, linear_term, soft_rhs

__all__ = [
    "CSCMap",
    "QPIndex",
    "TreeQP",
    "assemble",
]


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
        Variable indices of the slacks (slack i belongs to inequality row i).
    slack_owner : ndarray of int, shape (n_slack, 4)
        For each slack: scenario, stage, component (state index or constraint row) and side
        (+1 upper, -1 lower).
    slack_family : ndarray of str, shape (n_slack,)
        ``"state"``, ``"terminal"``, ``"terminal_set"`` or the constraint's name.
    epigraph : int or None
        Index of the epigraph variable for ``objective="worst"``.
    initial_rows : ndarray of int, shape (S, nx)
        Rows of ``A``/``b`` holding :math:`x^s_0 = x_0`.
    dynamics_rows : ndarray of int, shape (S, N, nx)
    nonanticipativity_rows : ndarray of int, shape (n_pairs, nu)
    nonanticipativity_pairs : ndarray of int, shape (n_pairs, 3)
        ``(stage, s, t)`` for each block of rows :math:`u^s_k - u^t_k = 0` (a chain per node).
    row_family : ndarray of str, shape (n_ineq,)
        Family of each inequality row (as ``slack_family``, plus ``"rate"``, ``"epigraph"``).
    row_owner : ndarray of int, shape (n_ineq, 2)
        Scenario and stage of each inequality row (-1 for the epigraph's stage).
    equality_owner : ndarray of int, shape (n_eq,)
        Scenario of each equality row (-1 for non-anticipativity rows, which couple).
    coupling : {"chain", "star"}
        How the non-anticipativity rows tie a node's scenarios (see :func:`assemble`).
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
    slack_family: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    row_family: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=str))
    row_owner: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=int))
    equality_owner: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    coupling: str = "chain"


@dataclass(frozen=True, eq=False)
class TreeQP:
    r"""Sparse QP :math:`\min \tfrac12 z^\top P z + q^\top z + c_0`, :math:`Az=b`, :math:`Gz\le h`.

    ``P`` is the full symmetric matrix (CSC); ``G`` may have zero rows; ``offset`` is the
    constant :math:`c_0` of the stated cost (reference terms), so :meth:`objective` is the
    value of the problem's own cost.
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
    csc_maps: dict[str, CSCMap | None] | None = None
    offset: float = 0.0
    template: StepTemplate | None = field(default=None, repr=False)

    def __repr__(self) -> str:
        return (
            f"TreeQP(n_variables={self.n_variables}, n_equalities={self.n_equalities}, "
            f"n_inequalities={self.n_inequalities}, nnz_P={self.P.nnz}, nnz_A={self.A.nnz}, "
            f"nnz_G={self.G.nnz})"
        )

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
        r"""Evaluate :math:`\tfrac12 z^\top P z + q^\top z + c_0`."""
        return float(0.5 * z @ (self.P @ z) + self.q @ z + self.offset)


@dataclass(frozen=True, eq=False)
class CSCMap:
    """How the COO triplets of one matrix map to its CSC arrays (reused across assemblies)."""

    rows: np.ndarray
    cols: np.ndarray
    order: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray
    shape: tuple[int, int]


def _csc(rows, cols, data, shape, previous: CSCMap | None = None):
    """CSC matrix from COO triplets (summing duplicates); reuses ``previous`` when it fits.

    Returns the matrix and its :class:`CSCMap` (``None`` if the triplets had duplicates).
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
        m = CSCMap(rows.copy(), cols.copy(), order, r_sorted.astype(np.int32), indptr, shape)
    mat = sp.csc_matrix((data[m.order].astype(float), m.indices, m.indptr), shape=shape)
    return mat, m


def _block_entries(idx_a: np.ndarray, idx_b: np.ndarray, mat: np.ndarray, weight: np.ndarray):
    """COO triplets of ``weight[s] * mat`` placed at rows idx_a[..., i], cols idx_b[..., j]."""
    rows = idx_a[..., :, None]
    cols = idx_b[..., None, :]
    data = weight.reshape((-1,) + (1,) * (idx_a.ndim)) * mat
    return np.broadcast_arrays(rows, cols, data)


class _Triplets:
    """Accumulates COO triplets of one matrix."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.data: list[np.ndarray] = []

    def add(self, rows, cols, data) -> None:
        r, c, d = np.broadcast_arrays(rows, cols, data)
        self.rows.append(r.ravel())
        self.cols.append(c.ravel())
        self.data.append(d.ravel().astype(float))

    def build(self, shape, previous):
        if not self.rows:
            return sp.csc_matrix(shape), None
        cat = np.concatenate
        return _csc(cat(self.rows), cat(self.cols), cat(self.data), shape, previous)


def _layout(problem: MultiStageProblem):
    S, N, nx, nu = problem.n_scenarios, problem.horizon, problem.nx, problem.nu
    n_ctrl = problem.n_controls
    stage_w = nx + nu
    n_per = N * stage_w + nx + (nu if n_ctrl == N + 1 else 0)
    base = (np.arange(S) * n_per)[:, None, None]
    x_idx = base + (np.arange(N + 1) * stage_w)[None, :, None] + np.arange(nx)[None, None, :]
    u_idx = base + (np.arange(n_ctrl) * stage_w + nx)[None, :, None] + np.arange(nu)[None, None, :]
    return x_idx, u_idx, S * n_per


def _representatives(problem: MultiStageProblem) -> np.ndarray:
    """Boolean (n_controls, S): scenario s represents its tree node at stage k.

    A non-representative's rows at stage k follow from its representative's rows and the
    non-anticipativity equalities (tree nodes nest), so only representatives get rate and
    blocking rows — no linearly dependent equalities reach the solver.
    """
    return problem.tree.representatives[: problem.n_controls]


class _Ineq:
    """Inequality rows ``G z <= h`` with their owners, plus soft slacks."""

    def __init__(self) -> None:
        self.g = _Triplets()
        self.h: list[np.ndarray] = []
        self.family: list[np.ndarray] = []
        self.owner: list[np.ndarray] = []
        self.n = 0
        self.slack_rows: list[np.ndarray] = []
        self.slack_owner: list[np.ndarray] = []
        self.slack_family: list[np.ndarray] = []

    def add_rows(self, n_rows, family, owner, h) -> np.ndarray:
        rows = self.n + np.arange(n_rows)
        self.n += n_rows
        self.h.append(np.broadcast_to(np.asarray(h, dtype=float), (n_rows,)).copy())
        self.family.append(np.full(n_rows, family, dtype=object))
        self.owner.append(np.asarray(owner, dtype=int).reshape(n_rows, 2))
        return rows

    def soften(self, rows, owner4, family) -> None:
        self.slack_rows.append(rows)
        self.slack_owner.append(np.asarray(owner4, dtype=int).reshape(-1, 4))
        self.slack_family.append(np.full(rows.size, family, dtype=object))


def _soft_variable_rows(ineq, var, sign, bound, owner3, family):
    """Soft rows ``sign * z[var] - slack <= sign * bound`` for the finite bounds."""
    var, bound = var.ravel(), bound.ravel()
    finite = np.isfinite(bound)
    owner3 = owner3.reshape(-1, 3)[finite]
    rows = ineq.add_rows(finite.sum(), family, owner3[:, :2], sign * bound[finite])
    ineq.g.add(rows, var[finite], sign)
    ineq.soften(rows, np.column_stack([owner3, np.full(rows.size, int(sign))]), family)
    return rows, np.flatnonzero(finite)


def _soft_bound_rows(problem, x_idx, ineq) -> tuple:
    """Rows of soft state / terminal bounds (their right-hand sides are written per solve)."""
    S, N, nx = problem.n_scenarios, problem.horizon, problem.nx
    x_lo, x_up = problem.state_bounds
    t_lo, t_up = problem.terminal_bounds
    own = np.stack(
        np.broadcast_arrays(
            np.arange(S)[:, None, None], np.arange(1, N + 1)[None, :, None], np.arange(nx)
        ),
        axis=-1,
    )
    soft_rows = []
    for key, var, lo, up, owner, soft, family in (
        ("x", x_idx[:, 1:], x_lo, x_up, own, problem.soft_state, "state"),
        ("t", x_idx[:, N], t_lo, t_up, own[:, -1], problem.soft_terminal, "terminal"),
    ):
        if not soft:
            continue
        for side, bound, sign in (("max", up, 1.0), ("min", lo, -1.0)):
            rows, pos = _soft_variable_rows(ineq, var, sign, bound, owner, family)
            soft_rows.append((rows, sign, key + side, pos))
    return tuple(soft_rows)


def _simple_bounds(problem, x_idx, u_idx, n_var, data: Any):
    """``lb, ub``: input bounds, and hard state / terminal bounds (intersected at N)."""
    N = problem.horizon
    lb, ub = np.full(n_var, -np.inf), np.full(n_var, np.inf)
    lb[u_idx], ub[u_idx] = data.u_min, data.u_max
    if not problem.soft_state:
        lb[x_idx[:, 1:]], ub[x_idx[:, 1:]] = data.x_min, data.x_max
    if not problem.soft_terminal:
        t_lo, t_up = problem.terminal_bounds
        lb[x_idx[:, N]] = np.maximum(lb[x_idx[:, N]], t_lo)
        ub[x_idx[:, N]] = np.minimum(ub[x_idx[:, N]], t_up)
    n_main = x_idx.size + u_idx.size
    lb[n_main:], ub[n_main:] = -np.inf, np.inf
    return lb, ub


def _constraint_blocks(problem, x_idx, u_idx, ineq) -> None:
    """Rows of the general constraints and the terminal polytopes."""
    S, N, nx, nu = problem.n_scenarios, problem.horizon, problem.nx, problem.nu
    for con in problem.linear_constraints:
        F, G, stages, scen = con.resolve(nx, nu, S, N)
        ss, kk = (a.ravel() for a in np.meshgrid(scen, stages, indexing="ij"))
        for bound, sign in ((con.upper, 1.0), (con.lower, -1.0)):
            fin = np.flatnonzero(np.isfinite(bound))
            if not fin.size:
                continue
            n_rows = ss.size * fin.size
            owner = np.column_stack([np.repeat(ss, fin.size), np.repeat(kk, fin.size)])
            rows = ineq.add_rows(n_rows, con.name, owner, np.tile(sign * bound[fin], ss.size))
            rows2 = rows.reshape(ss.size, fin.size)
            ineq.g.add(rows2[:, :, None], x_idx[ss, kk][:, None, :], sign * F[fin][None])
            if con.has_input:
                ineq.g.add(rows2[:, :, None], u_idx[ss, kk][:, None, :], sign * G[fin][None])
            if con.soft:
                comp = np.tile(fin, ss.size)
                ineq.soften(
                    rows, np.column_stack([owner, comp, np.full(n_rows, int(sign))]), con.name
                )
    for s, poly in enumerate(problem.terminal_sets):
        m = poly.H.shape[0]
        rows = ineq.add_rows(m, "terminal_set", np.tile([s, N], (m, 1)), poly.h)
        ineq.g.add(rows[:, None], x_idx[s, N][None, :], poly.H)
        if problem.soft_terminal:
            owner = np.column_stack([np.tile([s, N], (m, 1)), np.arange(m), np.ones(m, int)])
            ineq.soften(rows, owner, "terminal_set")


def _rate_blocks(problem, u_idx, rep, ineq):
    """Rows of the input-rate limits; returns the k = 0 rows (written per solve)."""
    lo, up = problem.rate_bounds
    hold = problem.held_controls
    ks, ss = np.nonzero(rep & ~hold[:, None])
    first = ks == 0
    ks1, ss1, s0 = ks[~first], ss[~first], ss[first]
    out: dict[str, list[np.ndarray]] = {"rows": [], "cols": [], "sign": [], "bound": [], "comp": []}
    for bound, sign in ((up, 1.0), (lo, -1.0)):
        for j in np.flatnonzero(np.isfinite(bound)):
            rows = ineq.add_rows(ks1.size, "rate", np.column_stack([ss1, ks1]), sign * bound[j])
            ineq.g.add(rows, u_idx[ss1, ks1, j], sign)
            ineq.g.add(rows, u_idx[ss1, ks1 - 1, j], -sign)
            rows0 = ineq.add_rows(s0.size, "rate", np.column_stack([s0, 0 * s0]), INACTIVE_RHS)
            ineq.g.add(rows0, u_idx[s0, 0, j], 0.0)  # coefficient written per solve
            for key, val in (
                ("rows", rows0),
                ("cols", u_idx[s0, 0, j]),
                ("sign", np.full(s0.size, sign)),
                ("bound", np.full(s0.size, bound[j])),
                ("comp", np.full(s0.size, j)),
            ):
                out[key].append(val)
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}


def _equality_blocks(problem, x_idx, u_idx, rep, coupling):
    """Equality triplets and row indices: initial, dynamics, coupling, blocking."""
    S, N, nx, nu = problem.n_scenarios, problem.horizon, problem.nx, problem.nu
    n_ctrl = problem.n_controls
    eq = _Triplets()
    init_rows = np.arange(S * nx).reshape(S, nx)
    dyn_rows = S * nx + np.arange(S * N * nx).reshape(S, N, nx)
    pairs = problem.tree.nonanticipativity_pairs(coupling)
    pairs = pairs[pairs[:, 0] < n_ctrl]
    n0 = S * nx + S * N * nx
    na_rows = n0 + np.arange(pairs.shape[0] * nu).reshape(-1, nu)
    ks, ss = np.nonzero(rep & problem.held_controls[:, None])
    hold_rows = n0 + na_rows.size + np.arange(ks.size * nu).reshape(-1, nu)
    unit = np.ones(S)
    eq.add(init_rows, x_idx[:, 0], 1.0)
    eq.add(dyn_rows, x_idx[:, 1:], 1.0)
    eq.add(*_block_entries(dyn_rows, x_idx[:, :N], -problem.A, unit))
    eq.add(*_block_entries(dyn_rows, u_idx[:, :N], -problem.B, unit))
    if n_ctrl == N + 1:
        eq.add(*_block_entries(dyn_rows, u_idx[:, 1 : N + 1], -problem.B_next, unit))
    if pairs.shape[0]:
        k, s, s0 = pairs.T
        eq.add(na_rows, u_idx[s, k], 1.0)
        eq.add(na_rows, u_idx[s0, k], -1.0)
    if ks.size:
        eq.add(hold_rows, u_idx[ss, ks], 1.0)
        eq.add(hold_rows, u_idx[ss, ks - 1], -1.0)
    n_eq = n0 + na_rows.size + hold_rows.size
    owner = np.full(n_eq, -1)
    owner[init_rows] = np.arange(S)[:, None]
    owner[dyn_rows] = np.arange(S)[:, None, None]
    owner[hold_rows] = ss[:, None]
    return eq, n_eq, init_rows, dyn_rows, na_rows, pairs, owner


def _cost_blocks(problem, x_idx, u_idx, weights, n_var):
    """Hessian triplets and the constant linear term; the k = 0 rate positions."""
    N = problem.horizon
    sc, tc = problem.stage_cost, problem.terminal_cost
    se = sc.expanded(problem.nx, problem.nu) if sc is not None else None  # output terms folded in
    te = tc.expanded(problem.nx, None) if tc is not None else None
    p = _Triplets()
    q = np.zeros(n_var)
    xs, us = x_idx[:, :N], u_idx[:, :N]
    if sc is not None:
        if se["Q"] is not None:
            p.add(*_block_entries(xs, xs, se["Q"], weights))
        rd = sc.R_delta
        if se["R"] is not None or rd is not None:
            nu = problem.nu
            R = np.zeros((nu, nu)) if se["R"] is None else se["R"]
            # R_delta once per rate term (u_k - u_{k-1}), k = 1..N-1, touching u_j; the
            # k = 0 term against u_prev is added per solve (values only, same pattern)
            j = np.arange(N)
            count = (j >= 1).astype(float) + (j <= N - 2)
            diag = R[None] + (0.0 if rd is None else count[:, None, None] * rd[None])
            r_, c_, d_ = _block_entries(us, us, diag, weights)
            p.add(r_, c_, d_)
            if rd is not None and N > 1:
                p.add(*_block_entries(us[:, 1:], us[:, :-1], -rd, weights))
                p.add(*_block_entries(us[:, :-1], us[:, 1:], -rd, weights))
        if se["S"] is not None:
            p.add(*_block_entries(xs, us, se["S"], weights))
            p.add(*_block_entries(us, xs, se["S"].T, weights))
        if se["q"] is not None:
            q[xs] += weights[:, None, None] * se["q"]
        if se["r"] is not None:
            q[us] += weights[:, None, None] * se["r"]
    if tc is not None:
        if te["Q"] is not None:
            p.add(*_block_entries(x_idx[:, N], x_idx[:, N], te["Q"], weights))
        if te["q"] is not None:
            q[x_idx[:, N]] += weights[:, None] * te["q"]
    return p, q


def assemble(
    problem: MultiStageProblem, like: TreeQP | None = None, *, coupling: str = "chain"
) -> TreeQP:
    """Assemble the tree QP of ``problem`` with default data (x0 = 0, no u_prev, zero refs).

    Use :func:`step_qp` (or :meth:`TreeQP.with_initial_state` for ``b`` alone) to write a
    solve's data.  Given ``like`` — a QP assembled before (for instance at another design
    parameter): when its problem has the same
    :attr:`~msmpc.problem.MultiStageProblem.structure_key`, only the values that can differ
    (dynamics in ``A``, bounds, offsets in ``b``) are rewritten and everything else is
    reused; otherwise its CSC orderings are reused where the structure matches.  Both give
    bitwise the arrays of a fresh assembly (tested).

    Parameters
    ----------
    problem : MultiStageProblem
        The problem to assemble.
    like : TreeQP, optional
        A QP assembled before whose structure (or CSC orderings) may be reused.
    coupling : {"chain", "star"}
        Non-anticipativity rows along a chain of each node's scenarios (default) or from
        each to the node's first scenario.  Both state the same QP; the star is kept for
        comparison only — its set-up stalls PIQP on large trees
        (:meth:`~msmpc.problem.ScenarioTree.nonanticipativity_pairs`).

    Returns
    -------
    TreeQP
        With its :class:`QPIndex`, from which :class:`~msmpc.control.Plan` is built.
    """
    if coupling not in ("chain", "star"):
        raise ValidationError(f"coupling must be 'chain' or 'star', got {coupling!r}")
    if _same_structure(like, problem, coupling):
        return _reassemble_values(problem, like)
    S = problem.n_scenarios
    x_idx, u_idx, n_main = _layout(problem)
    rep = _representatives(problem)
    worst = problem.objective == "worst"
    ineq, soft_rows, rate0, slack_idx = _inequalities(problem, x_idx, u_idx, rep, n_main)
    n_slack = slack_idx.size
    epi = n_main + n_slack if worst else None
    n_var = n_main + n_slack + (1 if worst else 0)
    weights = problem.tree.weights if not worst else np.ones(S)
    p_trip, q = _cost_blocks(problem, x_idx, u_idx, weights, n_var)
    if worst:
        q[:] = 0.0  # linear costs live in the epigraph rows J_s - t <= 0
    q[slack_idx] = problem.soft_penalty
    if worst:
        _epigraph_rows(problem, x_idx, u_idx, ineq, q, epi)
    prev = like.csc_maps if like is not None and like.csc_maps is not None else {}
    maps: dict[str, CSCMap | None] = {}
    P, maps["P"] = p_trip.build((n_var, n_var), prev.get("P"))
    eq, n_eq, init_rows, dyn_rows, na_rows, pairs, eq_owner = _equality_blocks(
        problem, x_idx, u_idx, rep, coupling
    )
    A, maps["A"] = eq.build((n_eq, n_var), prev.get("A"))
    G, maps["G"] = ineq.g.build((ineq.n, n_var), prev.get("G"))
    h = np.concatenate(ineq.h) if ineq.h else np.zeros(0)

    lb, ub = _simple_bounds(problem, x_idx, u_idx, n_var, default_data(problem))
    lb[n_main : n_main + n_slack] = 0.0  # slacks are non-negative
    index = _build_index(
        x_idx, u_idx, slack_idx, epi, ineq, (init_rows, dyn_rows, na_rows, pairs, eq_owner)
    )
    if coupling != "chain":
        index = replace(index, coupling=coupling)
    rate0["g_pos"] = _csc_positions(G, rate0["rows"], rate0["cols"])
    p_pos, p_val = _rate0_hessian(problem, P, u_idx, weights)
    template = StepTemplate(
        q_base=q, h_base=h, lb_base=lb, ub_base=ub, soft_rows=soft_rows, rate0=rate0,
        g_data=G.data.copy(), p_data=P.data.copy(), p_pos=p_pos, p_val=p_val, x_idx=x_idx,
        u_idx=u_idx, n_main=n_main, weights=weights, problem=problem,
    )  # fmt: skip
    qp = TreeQP(
        P=P, q=q, A=A, b=np.zeros(n_eq), G=G, h=h, lb=lb, ub=ub, index=index,
        csc_maps=maps, template=template,
    )  # fmt: skip
    template.variants[False] = (P, G)  # as built: the k = 0 rate terms off (no u_prev)
    qp.b[dyn_rows] = problem.c  # default data: x0 = 0, no u_prev, the problem's references
    return _with_own_references(qp)


def _with_own_references(qp: TreeQP) -> TreeQP:
    """``qp`` with the problem's own references folded into ``q`` and ``offset`` (once)."""
    t = qp.template
    assert t is not None
    if all(ref is None for ref in t.problem.references):
        return qp
    q, offset = linear_term(t, default_data(t.problem))
    return replace(qp, q=q, offset=offset)


def _same_structure(like: TreeQP | None, problem: MultiStageProblem, coupling: str) -> bool:
    """Whether ``like`` was assembled from a problem of ``problem``'s structure key."""
    return (
        like is not None
        and like.index.coupling == coupling
        and like.template is not None
        and like.csc_maps is not None
        and like.csc_maps.get("A") is not None
        and like.template.problem.structure_key == problem.structure_key
    )


def _inequalities(problem, x_idx, u_idx, rep, n_main: int) -> tuple:
    """Build the inequality rows first: they decide the number of slacks.

    Returns the rows (:class:`_Ineq`, the slacks' columns added), the soft bound rows, the
    k = 0 rate rows and the slack variables' indices (after the ``n_main`` variables).
    """
    ineq = _Ineq()
    soft_rows = _soft_bound_rows(problem, x_idx, ineq)
    _constraint_blocks(problem, x_idx, u_idx, ineq)
    rate0 = _rate_blocks(problem, u_idx, rep, ineq)
    slack_rows = np.concatenate(ineq.slack_rows) if ineq.slack_rows else np.zeros(0, int)
    slack_idx = n_main + np.arange(slack_rows.size)
    if slack_rows.size:
        ineq.g.add(slack_rows, slack_idx, -1.0)
    return ineq, soft_rows, rate0, slack_idx


def _build_index(x_idx, u_idx, slack_idx, epi, ineq: _Ineq, equality_rows: tuple) -> QPIndex:
    """Build the inverse map of assembly from the layout, inequality records and rows."""
    init_rows, dyn_rows, na_rows, pairs, eq_owner = equality_rows

    def joined(parts, empty_shape, dtype=int):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(empty_shape, dtype)

    return QPIndex(
        x=x_idx,
        u=u_idx,
        slack=slack_idx,
        slack_owner=joined(ineq.slack_owner, (0, 4)),
        epigraph=epi,
        initial_rows=init_rows,
        dynamics_rows=dyn_rows,
        nonanticipativity_rows=na_rows,
        nonanticipativity_pairs=pairs,
        slack_family=joined(ineq.slack_family, 0, str),
        row_family=joined(ineq.family, 0, str),
        row_owner=joined(ineq.owner, (0, 2)),
        equality_owner=eq_owner,
    )


def _reassemble_values(problem: MultiStageProblem, like: TreeQP) -> TreeQP:
    """``assemble(problem)`` for a problem of ``like``'s structure: new values only.

    The dynamics entries of ``A`` are written in the order :func:`_equality_blocks` adds its
    triplets (initial ones, state ones, −A, −B, −B⁺, coupling ±1, blocking ±1) and permuted by
    the stored CSC map; ``P``, ``q``, ``G`` and the index are the template's (equal costs,
    constraints and pattern by the structure key); bounds and soft right-hand sides come from
    the new problem.
    """
    t, maps = like.template, like.csc_maps
    assert t is not None and maps is not None  # checked by _same_structure
    S, N, nx = problem.n_scenarios, problem.horizon, problem.nx
    a_map = maps["A"]
    assert a_map is not None
    dyn = [-problem.A.ravel(), -problem.B.ravel()]
    if problem.n_controls == N + 1:
        dyn.append(-problem.B_next.ravel())
    n_fixed = S * nx + S * N * nx
    n_rest = a_map.rows.size - n_fixed - sum(d.size for d in dyn)
    n_na = like.index.nonanticipativity_rows.size
    n_hold = (n_rest - 2 * n_na) // 2
    ones = np.ones
    data = np.concatenate(
        [ones(n_fixed), *dyn, ones(n_na), -ones(n_na), ones(n_hold), -ones(n_hold)]
    )
    A = sp.csc_matrix((data[a_map.order], a_map.indices, a_map.indptr), shape=a_map.shape)
    P, G = t.variants[False]
    default = default_data(problem)
    h = t.h_base
    if t.soft_rows:
        h = t.h_base.copy()
        soft_rhs(problem, t.soft_rows, default, h)
    lb, ub = _simple_bounds(problem, t.x_idx, t.u_idx, like.n_variables, default)
    lb[t.n_main :], ub[t.n_main :] = t.lb_base[t.n_main :], t.ub_base[t.n_main :]
    b = np.zeros(like.n_equalities)
    b[like.index.dynamics_rows] = problem.c
    template = replace(
        t, problem=problem, h_base=h, lb_base=lb, ub_base=ub, variants={False: (P, G)}
    )
    return _with_own_references(TreeQP(
        P=P, q=t.q_base, A=A, b=b, G=G, h=h, lb=lb, ub=ub, index=like.index,
        csc_maps=like.csc_maps, template=template,
    ))  # fmt: skip


def _csc_positions(mat: sp.csc_matrix, rows: Any, cols: Any) -> np.ndarray:
    """Positions in ``mat.data`` of the stored entries (rows[i], cols[i])."""
    rows = np.asarray(rows, dtype=np.int64).ravel()
    cols = np.asarray(cols, dtype=np.int64).ravel()
    if not rows.size:
        return np.zeros(0, dtype=np.int64)
    if not mat.has_sorted_indices:
        mat.sort_indices()
    n_rows = mat.shape[0]
    col_of = np.repeat(np.arange(mat.shape[1], dtype=np.int64), np.diff(mat.indptr))
    keys = col_of * n_rows + mat.indices
    pos = np.searchsorted(keys, cols * n_rows + rows)
    if np.any(pos >= keys.size) or np.any(
        keys[np.minimum(pos, keys.size - 1)] != cols * n_rows + rows
    ):
        raise AssertionError("internal: entry not in the sparsity pattern")  # pragma: no cover
    return pos


def _rate0_hessian(problem, P, u_idx, weights):
    r"""Positions and values of :math:`\tfrac12 (u_0 - u_{-1})^\top R_\Delta (u_0 - u_{-1})`."""
    sc = problem.stage_cost
    if sc is None or sc.R_delta is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    r_, c_, d_ = _block_entries(u_idx[:, 0], u_idx[:, 0], sc.R_delta, weights)
    return _csc_positions(P, r_, c_), d_.ravel()


def _epigraph_rows(problem, x_idx, u_idx, ineq, q, epi) -> None:
    r"""Rows :math:`J_s(z) - t \le 0` of the worst-case objective (linear costs only)."""
    S, N = problem.n_scenarios, problem.horizon
    rows = ineq.add_rows(S, "epigraph", np.column_stack([np.arange(S), np.full(S, -1)]), 0.0)
    sc, tc = problem.stage_cost, problem.terminal_cost
    se = sc.expanded(problem.nx, problem.nu) if sc else {"q": None, "r": None}
    te = tc.expanded(problem.nx, None) if tc else {"q": None}
    for cost, idx in (
        (se["q"], x_idx[:, :N]),
        (se["r"], u_idx[:, :N]),
        (te["q"], x_idx[:, N]),
    ):
        if cost is None:
            continue
        r_ = np.broadcast_to(rows.reshape((-1,) + (1,) * (idx.ndim - 1)), idx.shape)
        ineq.g.add(r_, idx, np.broadcast_to(cost, idx.shape))
    ineq.g.add(rows, np.full(S, epi), -1.0)
    q[epi] = 1.0
