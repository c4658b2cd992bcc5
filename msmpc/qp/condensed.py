r"""The tree QP with its states eliminated: a small dense QP in the independent inputs.

The sparse tree QP of :func:`msmpc.qp.assemble`,
:math:`\min \tfrac12 z^\top P z + q^\top z` s.t. :math:`Az = b,\ Gz \le h,\ lb \le z \le ub`,
has three kinds of equality rows: initial states and dynamics (one row per state entry),
and *ties* :math:`u_a - u_b = 0` (non-anticipativity and move blocking).  The ties partition
the inputs into groups that take one value; the first input of each group is *free*, the
others are copies.  With the free inputs, the slacks and the epigraph variable stacked in
:math:`w`, every variable is an affine function of :math:`w` and the right-hand side,

.. math::  z = T\,w + Z\,b, \qquad
           x = -A_x^{-1} A_{xu} E\,w + A_x^{-1} b_x ,

(:math:`A_x` the lower block-bidiagonal state block of the initial and dynamics rows,
:math:`E` copying each free input to its group).  The condensed QP is

.. math::  \min_w \tfrac12 w^\top H w + f^\top w \quad\text{s.t.}\quad
           \ell_w \le w \le \upsilon_w,\qquad \ell_C \le C w \le \upsilon_C,

with :math:`H = T^\top P T`, :math:`f = T^\top (q + P Z b)`; the simple bounds are the
intersection of the bounds of each group (input bounds, slack signs); the rows :math:`C` are
the rows of :math:`G T` (right-hand side :math:`h - G Z b`) followed by the bounded state
entries, :math:`T_i w \in [lb_i - (Zb)_i,\ ub_i - (Zb)_i]`.  Non-anticipativity is thereby
exact (shared variables, no equality rows).

Only :math:`f` and the bounds depend on the solve's data; :math:`H` and :math:`C` are built
once per set of QP matrices.  Multipliers map back exactly: row and bound multipliers are
the condensed ones (a group's bound multiplier goes to the member whose bound is tight), and
the equality multipliers solve the stationarity of the eliminated variables,
:math:`A_D^\top y = -(Pz + q + G^\top\lambda + \mu)_D` — so a condensed answer is a full
:class:`~msmpc.solvers.QPSolution` with the sparse QP's KKT residuals.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import ValidationError
from ._csc import csc_entries
from .assembly import TreeQP

__all__ = [
    "CondensedQP",
    "LazyMultipliers",
    "StateRecursion",
    "condense_qp",
    "condensed_size",
    "condenses_positive_definite",
    "constraint_keys",
    "equality_multipliers",
    "shift_map",
    "singular_by_count",
    "state_recursion",
]

#: Largest memory (bytes) the dense condensed matrices may take; beyond it condensing is
#: refused (the sparse path, ``solver="piqp"``, is the one for such trees).
MEMORY_LIMIT = 512 * 2**20

#: Entries of the dense ``T`` and ``Z`` (``n (n_w + n_x)``) up to which they are built dense:
#: fewer sparse constructors for small QPs (measured: dense 2x faster at 1.3e4 entries,
#: sparse 1.8x faster at 1.1e6 and 2.5x at 3.5e6).
DENSE_MAPS_LIMIT = 2**18

#: A Hessian whose Cholesky factor has a diagonal ratio below this (squared: a condition
#: number above 1e12) counts as rank-deficient.
RANK_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class CondensedQP:
    r"""The condensed form of one set of tree-QP matrices (module docstring).

    Attributes
    ----------
    H : ndarray, shape (nw, nw)
        :math:`T^\top P T`.
    C : ndarray, shape (m, nw)
        Rows :math:`G T` then the bounded state entries of :math:`T`.
    T : ndarray or scipy.sparse.csr_matrix, shape (n, nw)
        Every QP variable as a function of ``w``; sparse beyond :data:`DENSE_MAPS_LIMIT`
        entries (a scenario's states depend on its own inputs only).
    Z : ndarray or scipy.sparse.csr_matrix, shape (n, n_x)
        Map of the state rows of ``b`` (initial and dynamics rows, the first ``n_x``).
    free : ndarray of int, shape (nw,)
        QP variable of each condensed variable.
    group : ndarray of int, shape (n,)
        Condensed variable each QP variable copies (-1 for states).
    state_rows : ndarray of int
        QP variables whose bounds are rows of ``C`` (after the ``G`` rows).
    n_g : int
        Number of ``G`` rows at the top of ``C``.
    positive_definite : bool
        Whether ``H`` is positive definite (Cholesky diagonal ratio above :data:`RANK_TOL`).

    Notes
    -----
    A member of the transform family (:mod:`msmpc.qp.transforms`).
    """

    #: The name of this transform in :data:`msmpc.qp.transforms.TRANSFORMS`.
    name: ClassVar[str] = "condense"

    H: np.ndarray
    C: np.ndarray
    T: Any  # ndarray or csr_matrix
    Z: Any
    free: np.ndarray
    group: np.ndarray
    state_rows: np.ndarray
    n_g: int
    positive_definite: bool
    K: Any  # [T^T P Z; 0; G Z; Z_bounded], shape (2 nw + m, n_x), as T
    K_init: np.ndarray  # K's columns of the initial rows, dense, (2 nw + m, n_init)
    K_x0: np.ndarray  # K summed over the scenarios' initial rows, (2 nw + m, nx)
    n_init: int  # S * nx initial rows at the top of b
    nx: int
    qp: TreeQP = field(repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    @cached_property
    def D(self) -> np.ndarray:
        """``[I; C]``: every condensed constraint's value is ``D @ w`` (the certificate's)."""
        return np.vstack([np.eye(self.n_variables), self.C])

    @cached_property
    def first_input(self) -> np.ndarray:
        """Positions in ``w`` of the applied control :math:`u^0_0` (shared by the scenarios)."""
        return self.group[self.qp.index.u[0, 0]]

    @property
    def n_variables(self) -> int:
        """Number of condensed variables ``nw``."""
        return self.free.size

    @property
    def n_rows(self) -> int:
        """Number of general rows ``m`` of ``C``."""
        return self.C.shape[0]

    def __repr__(self) -> str:
        return (
            f"CondensedQP(n_variables={self.n_variables}, n_rows={self.n_rows}, "
            f"positive_definite={self.positive_definite})"
        )

    # ---- per-solve data ------------------------------------------------------------------
    def step_vectors(self, qp: TreeQP, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r"""Linear term and bounds of the condensed QP for the data of ``qp`` and ``b``.

        Returns ``(f, lower, upper)``: :math:`f = T^\top q + T^\top P Z b`, and the simple
        bounds of ``w`` followed by the row bounds of ``C`` (shifted by :math:`-C_b b`).
        The vectors of ``qp`` are cached by identity and ``b`` by its difference to the
        last one, so a new initial state costs two small matrix-vector products.
        """
        key = (qp.q, qp.lb, qp.ub, qp.h)
        base = self._cache.get("base")
        if base is None or any(a is not c for a, c in zip(base[0], key, strict=True)):
            base = (key, self.T.T @ qp.q, *self._base_bounds(qp))
            self._cache["base"] = base
            self._cache.pop("b", None)
        _, f_q, lower0, upper0 = base
        out = self._b_term(b)
        nw = self.n_variables
        shift = out[nw:]
        return f_q + out[:nw], lower0 - shift, upper0 - shift

    def _base_bounds(self, qp: TreeQP) -> tuple[np.ndarray, np.ndarray]:
        """Intersected group bounds and row bounds before the ``b`` shift (stacked)."""
        w_lo, w_up = group_bounds(qp, self.group, self.n_variables)
        st = self.state_rows
        lower = np.concatenate([w_lo, np.full(self.n_g, -np.inf), qp.lb[st]])
        upper = np.concatenate([w_up, qp.h, qp.ub[st]])
        return lower, upper

    def _b_term(self, b: np.ndarray) -> np.ndarray:
        """``K @ b[:n_x]`` with ``K = [T^T P Z; 0; C_b]``, by the difference to the last ``b``."""
        n_x, nx, n_init = self.Z.shape[1], self.nx, self.n_init
        last = self._cache.get("b")
        x0 = b[:nx]
        shared = n_init == nx or bool((b[:n_init].reshape(-1, nx) == x0).all())
        if last is None or not np.array_equal(b[n_init:n_x], last[0][n_init:]):
            out = self.K @ b[:n_x]
        elif shared and last[2]:  # one x0 for every scenario, now and last time
            out = last[1] + self.K_x0 @ (x0 - last[0][:nx])
        else:
            out = last[1] + self.K_init @ (b[:n_init] - last[0][:n_init])
        self._cache["b"] = (b[:n_x].copy(), out, shared)
        return out

    # ---- the transform family ------------------------------------------------------------
    def applies_to(self, qp: TreeQP, b: Any = None) -> bool:
        """Whether ``qp`` has this condensation's matrices (the same objects, or equal)."""
        own = self.qp
        return all(
            a is c or (a.shape == c.shape and (a != c).nnz == 0)
            for a, c in ((qp.P, own.P), (qp.A, own.A), (qp.G, own.G))
        )

    def forward(self, qp: TreeQP, b: np.ndarray) -> tuple[Any, np.ndarray]:
        """Return the condensed QP (a dense :class:`~msmpc.qp.transforms.StandardQP`)."""
        from ._standard import StandardQP

        f, lower, upper = self.step_vectors(qp, b)
        nw = self.n_variables
        empty = np.zeros(0)
        condensed = StandardQP(
            P=self.H, q=f, A=np.zeros((0, nw)), b=empty, G=self.C, h_l=lower[nw:],
            h_u=upper[nw:], lb=lower[:nw], ub=upper[:nw],
        )  # fmt: skip
        return condensed, empty

    def inverse(self, qp: TreeQP, b: np.ndarray, point: Any) -> Any:
        """Map a point ``(w, -, lam, mu)`` of the condensed QP to ``qp``: primal and multipliers."""
        from ._standard import with_point

        z = self.primal(point.z, b)
        y, lam, mu = self.multipliers(qp, z, point.mu, point.lam)
        return with_point(point, z, y, lam, mu)

    # ---- recovery ------------------------------------------------------------------------
    def primal(self, w: np.ndarray, b: np.ndarray) -> np.ndarray:
        """QP variables :math:`z = T w + Z b` of a condensed solution ``w``."""
        return self.T @ w + self.Z @ b[: self.Z.shape[1]]

    def multipliers(
        self, qp: TreeQP, z: np.ndarray, lam_w: np.ndarray, lam_c: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r"""``(y, lam, mu)`` of the sparse QP ``qp`` from the condensed multipliers (module doc).

        ``qp`` has this condensation's matrices and the solve's vectors; ``lam_w`` are the
        multipliers of the simple bounds of ``w`` (positive at an upper bound), ``lam_c``
        those of the rows of ``C``.
        """
        return map_multipliers(
            qp, self.group, self.state_rows, self.n_g, self._dependent_factor, z, lam_w, lam_c
        )

    @cached_property
    def _dependent_factor(self):
        """LU factor of the equality block of the eliminated variables (square, nonsingular)."""
        return dependent_factor(self.qp, self.free)


class LazyMultipliers:
    """``y, lam, mu`` of the tree QP from a ``_multipliers`` triple computed on first use.

    Shared by the answers of the eliminated forms (condensed, reduced), which map their own
    multipliers back only when a plan or a certificate asks for them.
    """

    _multipliers: tuple[np.ndarray, np.ndarray, np.ndarray]

    @property
    def y(self) -> np.ndarray:
        """Equality multipliers of the tree QP."""
        return self._multipliers[0]

    @property
    def lam(self) -> np.ndarray:
        """Inequality-row multipliers of the tree QP."""
        return self._multipliers[1]

    @property
    def mu(self) -> np.ndarray:
        """Bound multipliers of the tree QP (positive at an upper bound)."""
        return self._multipliers[2]


def group_bounds(qp: TreeQP, group: np.ndarray, n_w: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of each free variable: the intersection of its group members' bounds."""
    copies = np.flatnonzero(group >= 0)
    w_lo, w_up = np.full(n_w, -np.inf), np.full(n_w, np.inf)
    np.maximum.at(w_lo, group[copies], qp.lb[copies])
    np.minimum.at(w_up, group[copies], qp.ub[copies])
    return w_lo, w_up


def dependent_factor(qp: TreeQP, free: np.ndarray) -> tuple[Any, np.ndarray]:
    """LU of :math:`A_D` (the equality columns of the states and copies) and ``D``."""
    is_free = np.zeros(qp.n_variables, dtype=bool)
    is_free[free] = True
    dep = np.flatnonzero(~is_free)
    return spla.splu(qp.A[:, dep].tocsc()), dep


def equality_multipliers(
    qp: TreeQP, z: np.ndarray, lam: np.ndarray, mu: np.ndarray, factor: tuple[Any, np.ndarray]
) -> np.ndarray:
    r"""Equality multipliers from the stationarity of the dependent variables.

    :math:`A_D^\top y = -(Pz + q + G^\top\lambda + \mu)_D` with ``factor`` the
    :func:`dependent_factor` ``(LU of A_D, D)`` of ``qp`` (states and copies).
    """
    lu, dep = factor
    grad = qp.P @ z + qp.q + mu
    if lam.size:
        grad += qp.G.T @ lam
    y = np.zeros(qp.n_equalities)
    if dep.size:
        y[:] = lu.solve(-grad[dep], trans="T")
    return y


def map_multipliers(
    qp: TreeQP, group, state_rows, n_g: int, factor, z: np.ndarray, lam_w, lam_c
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""``(y, lam, mu)`` of the tree QP from multipliers of eliminated forms (module doc).

    ``lam_w``: of the free variables' simple bounds (positive at an upper bound); ``lam_c``:
    of the ``n_g`` rows of ``G`` then of the bounded states ``state_rows``; ``factor``:
    :func:`dependent_factor`.  The equality multipliers solve
    :math:`A_D^	op y = -(Pz + q + G^	op\lambda + \mu)_D`.
    """
    lam = lam_c[:n_g].copy()
    mu = np.zeros(qp.n_variables)
    mu[state_rows] = lam_c[n_g:]
    mu += _group_bound_multipliers(qp, group, lam_w)
    grad = qp.P @ z + qp.q + mu
    if lam.size:
        grad += qp.G.T @ lam
    lu, dep = factor
    y = np.zeros(qp.n_equalities)
    if dep.size:
        y[:] = lu.solve(-grad[dep], trans="T")
    return y, lam, mu


def _group_bound_multipliers(qp: TreeQP, group: np.ndarray, lam_w: np.ndarray) -> np.ndarray:
    """Each group's bound multiplier, placed on a member whose own bound is tight.

    The member is the one with the tightest bound on the multiplier's side (the smallest
    upper bound for a positive multiplier, the largest lower bound for a negative one), the
    lowest index among equals.
    """
    mu = np.zeros(qp.n_variables)
    members = np.flatnonzero(group >= 0)
    g = group[members]
    sign = lam_w[g]
    on = sign != 0
    members, g, sign = members[on], g[on], sign[on]
    if not members.size:
        return mu
    key = np.where(sign > 0, qp.ub[members], -qp.lb[members])
    order = np.lexsort((members, key, g))  # by group, then tightness, then index
    g_sorted = g[order]
    first = order[np.concatenate([[True], g_sorted[1:] != g_sorted[:-1]])]
    mu[members[first]] = lam_w[g[first]]
    return mu


def _tie_groups(qp: TreeQP, n_x_rows: int) -> np.ndarray:
    r"""Component label of each input variable under the tie rows (rows past ``n_x_rows``).

    A tie row is :math:`c\,(u_a - u_b) = 0` for any :math:`c \ne 0` (an equilibrated QP
    scales it), so its two variables are copies.  A component's label is its smallest
    variable index (:func:`_components`).
    """
    n = qp.n_variables
    A = qp.A.tocsc()
    _, col = csc_entries(A)
    tie = A.indices >= n_x_rows
    if not tie.any():
        return np.arange(n)
    rows = A.indices[tie]
    order = np.argsort(rows, kind="stable")  # by row; within a row by column (CSC order)
    rows, cols, data = rows[order], col[tie][order], A.data[tie][order]
    two_each = rows.size % 2 == 0 and np.array_equal(rows[0::2], rows[1::2]) \
        and np.unique(rows[0::2]).size == rows.size // 2  # fmt: skip
    if not two_each or rows.size // 2 != A.shape[0] - n_x_rows:
        raise ValidationError("internal: tie rows must be c (u_a - u_b) = 0")  # pragma: no cover
    pairs, cols = data.reshape(-1, 2), cols.reshape(-1, 2)
    if not (np.all(pairs[:, 0] != 0)
            and np.allclose(pairs[:, 0], -pairs[:, 1], rtol=1e-12, atol=0.0)):  # fmt: skip
        raise ValidationError("internal: tie rows must be c (u_a - u_b) = 0")  # pragma: no cover
    return _components(n, cols[:, 0], cols[:, 1])


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return each node's smallest fellow member of its component (``n`` nodes, edges ``a-b``).

    Union by hooking every edge's larger root onto its smaller one, then pointer jumping
    until every node points at its root; rounds until no edge joins two roots.
    """
    parent = np.arange(n)
    while True:
        ra, rb = parent[a], parent[b]  # roots: parent is fully compressed
        lo, hi = np.minimum(ra, rb), np.maximum(ra, rb)
        if np.array_equal(lo, hi):
            return parent
        np.minimum.at(parent, hi, lo)
        while True:
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped


def free_variables(qp: TreeQP) -> tuple[np.ndarray, np.ndarray]:
    """Free variables (first input of each tie group, slacks, epigraph) and group of each."""
    idx = qp.index
    n = qp.n_variables
    n_x_rows = idx.initial_rows.size + idx.dynamics_rows.size
    label = _tie_groups(qp, n_x_rows)
    u_vars = np.sort(idx.u.ravel())
    # the first member of each group is its smallest index (u_vars ascending)
    labels, first_at = np.unique(label[u_vars], return_index=True)
    reps_of_label = u_vars[first_at]
    reps = np.sort(reps_of_label)
    others = [idx.slack.astype(int)]
    if idx.epigraph is not None:
        others.append(np.array([idx.epigraph]))
    free = np.concatenate([reps, *others])
    position = np.full(n, -1)
    position[free] = np.arange(free.size)
    group = np.full(n, -1)
    group[u_vars] = position[reps_of_label[np.searchsorted(labels, label[u_vars])]]
    group[free[reps.size :]] = np.arange(reps.size, free.size)
    return free, group


@dataclass(frozen=True, eq=False)
class StateRecursion:
    r"""The state block :math:`A_x` as the recursion it is.

    :math:`x_{s,0} = r`, :math:`x_{s,k+1} = M_{s,k} x_{s,k} + r` (``M``: shape (S, N, nx, nx)).

    ``position`` maps every initial or dynamics row to the position (in ``idx.x.ravel()``
    order, scenario-major) of the state it defines.
    """

    M: np.ndarray
    position: np.ndarray

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """:math:`A_x^{-1}` ``rhs`` (rows: the initial and dynamics rows), by forward sweeps."""
        S, N, nx, _ = self.M.shape
        flat = np.empty((rhs.shape[0], rhs.shape[1]))
        flat[self.position] = rhs
        r = flat.reshape(S, N + 1, nx, -1)
        for k in range(N):  # one batched (S, nx, nx) @ (S, nx, m) product per stage
            r[:, k + 1] += self.M[:, k] @ r[:, k]
        return flat

    def inverse_blocks(self) -> np.ndarray:
        r"""Return :math:`A_x^{-1}` per scenario, shape (S, L, L), :math:`L = (N+1)\,n_x`.

        Rows: the states of the scenario; columns: its rows in ``position`` order
        (block-lower-triangular).
        """
        S, N, nx, _ = self.M.shape
        L = (N + 1) * nx
        out = np.zeros((S, N + 1, nx, L))
        out[:, np.arange(N + 1).repeat(nx), np.tile(np.arange(nx), N + 1), np.arange(L)] = 1.0
        for k in range(N):
            out[:, k + 1, :, : (k + 1) * nx] = self.M[:, k] @ out[:, k, :, : (k + 1) * nx]
        return out.reshape(S, L, L)


def state_recursion(qp: TreeQP) -> StateRecursion | None:
    """Return the recursion of ``qp``'s initial and dynamics rows (None if they are not one).

    They are when every such row defines one state with coefficient 1 and otherwise touches
    only the previous stage's states of its scenario (as :func:`~msmpc.qp.assemble` writes
    them: :math:`x_{k+1} - A_k x_k - B_k u_k = c_k`).
    """
    if not isinstance(qp, TreeQP):
        raise ValidationError(f"qp must be a TreeQP (msmpc.qp.assemble), got {type(qp).__name__}")
    idx = qp.index
    S, N1, nx = idx.x.shape
    n_x_rows = idx.initial_rows.size + idx.dynamics_rows.size
    position = np.empty(n_x_rows, dtype=np.intp)
    stage_pos = np.arange(S * N1 * nx).reshape(S, N1, nx)
    position[idx.initial_rows] = stage_pos[:, 0]
    position[idx.dynamics_rows] = stage_pos[:, 1:]
    A_x = qp.A[:n_x_rows][:, idx.x.ravel()].tocoo()
    A_x.sum_duplicates()
    r, c, v = position[A_x.row], A_x.col, A_x.data
    diag = r == c
    sub = (c // nx == r // nx - 1) & (r // (N1 * nx) == c // (N1 * nx))
    if not np.all(diag | sub) or np.count_nonzero(diag) != n_x_rows or np.any(v[diag] != 1.0):
        return None
    M = np.zeros((S, N1 - 1, nx, nx))
    rs = r[sub]
    M[rs // (N1 * nx), (rs // nx) % N1 - 1, rs % nx, c[sub] % nx] = -v[sub]
    return StateRecursion(M=M, position=position)


def _state_map(qp: TreeQP, free: np.ndarray, group: np.ndarray):
    r"""``T`` and ``Z`` (sparse): states from :math:`A_x x = b_x - A_{xu} E w`; ``Z``'s blocks.

    :math:`A_x^{-1}` by the forward recursion of the dynamics (:func:`state_recursion`;
    per scenario, so ``Z``'s state rows are block-diagonal: ``blocks[s]`` holds scenario
    ``s``'s), or by one sparse LU where the rows are not a recursion (``blocks`` None).
    Neither map is formed dense: most of their entries are zeros (other scenarios' inputs
    and rows), and writing them costs more than the products that use them.
    """
    n, x_vars, A_rows, E = _elimination_parts(qp, free, group)
    n_x_rows = A_rows.shape[0]
    A_w = (A_rows @ E).tocsr()  # the free and copied inputs' columns, summed per group
    rec = state_recursion(qp)
    if rec is None:
        lu = spla.splu(A_rows[:, x_vars].tocsc())
        Z_x, blocks = sp.csr_matrix(lu.solve(np.eye(n_x_rows))), None
    else:  # A_x^{-1} row s L + i: state i of scenario s (x_vars order)
        inv = rec.inverse_blocks()
        S, L = inv.shape[0], inv.shape[1]
        rows_of = np.argsort(rec.position).reshape(S, L)  # scenario s's rows, position order
        s_, i_, j_ = np.nonzero(inv)
        Z_x = sp.csr_matrix(
            (inv[s_, i_, j_], (s_ * L + i_, rows_of[s_, j_])), shape=(n_x_rows, n_x_rows)
        )
        blocks = (inv, rows_of)
    T = (E - _rows_placed(Z_x @ A_w, x_vars, n)).tocsr()
    return T, _rows_placed(Z_x, x_vars, n), blocks


def _dense_state_map(qp: TreeQP, free: np.ndarray, group: np.ndarray):
    """:func:`_state_map` with dense ``T`` and ``Z`` (small QPs: no sparse constructors)."""
    n, x_vars, A_rows, E = _elimination_parts(qp, free, group)
    n_x_rows, nw = A_rows.shape[0], free.size
    A_w = (A_rows @ E).toarray()
    T, Z = E.toarray(), np.zeros((n, n_x_rows))
    rec = state_recursion(qp)
    if rec is None:
        sol = spla.splu(A_rows[:, x_vars].tocsc()).solve(np.hstack([-A_w, np.eye(n_x_rows)]))
        T[x_vars], Z[x_vars] = sol[:, :nw], sol[:, nw:]
        return T, Z, None
    T[x_vars] = rec.solve(-A_w)
    inv = rec.inverse_blocks()
    S, L = inv.shape[0], inv.shape[1]
    rows_of = np.argsort(rec.position).reshape(S, L)
    Z[x_vars.reshape(S, L, 1), rows_of[:, None, :]] = inv
    return T, Z, (inv, rows_of)


def _elimination_parts(qp: TreeQP, free: np.ndarray, group: np.ndarray) -> tuple:
    """``n``, the state variables, the initial and dynamics rows and ``E`` (input copies)."""
    idx = qp.index
    n = qp.n_variables
    A_rows = qp.A[: idx.initial_rows.size + idx.dynamics_rows.size]
    members = np.flatnonzero(group >= 0)
    E = sp.csr_matrix((np.ones(members.size), (members, group[members])), shape=(n, free.size))
    return n, idx.x.ravel(), A_rows, E


def _rows_placed(M: sp.csr_matrix, rows: np.ndarray, n: int) -> sp.csr_matrix:
    """Return the (n, M.shape[1]) matrix whose row ``rows[i]`` is row i of ``M`` (others 0)."""
    coo = M.tocoo()
    return sp.csr_matrix((coo.data, (rows[coo.row], coo.col)), shape=(n, M.shape[1]))


def _frozen(arr: Any) -> None:
    """Make an array, or a sparse matrix's arrays, read-only."""
    for a in (arr.data, arr.indices, arr.indptr) if sp.issparse(arr) else (arr,):
        a.setflags(write=False)


_ELIMINATIONS: dict[int, tuple] = {}
_ELIMINATIONS_LOCK = threading.Lock()


def _forget(key: int) -> None:
    with _ELIMINATIONS_LOCK:
        _ELIMINATIONS.pop(key, None)


def _elimination(qp: TreeQP) -> tuple:
    """``free, group, T, Z, blocks`` of ``qp``, computed once per equality matrix ``A``.

    They depend on ``A`` and the index alone, so the QPs of one controller that differ in
    ``P``, ``G`` or the vectors (with and without ``u_prev``, softened variants of one
    pattern) share them; the arrays are read-only.  Entries live as long as their ``A``.
    """
    key = id(qp.A)
    hit = _ELIMINATIONS.get(key)
    if hit is not None and hit[0]() is qp.A and hit[1] is qp.index:
        return hit[2]
    free, group = free_variables(qp)
    n_x = qp.index.initial_rows.size + qp.index.dynamics_rows.size
    small = qp.n_variables * (free.size + n_x) <= DENSE_MAPS_LIMIT
    T, Z, blocks = (_dense_state_map if small else _state_map)(qp, free, group)
    for arr in (free, group, T, Z, *(blocks or ())):
        _frozen(arr)
    value = (free, group, T, Z, blocks)
    with _ELIMINATIONS_LOCK:
        _ELIMINATIONS[key] = (weakref.ref(qp.A), qp.index, value)
    weakref.finalize(qp.A, _forget, key)
    return value


def _dense(M: Any) -> np.ndarray:
    return M.toarray() if sp.issparse(M) else np.asarray(M)


def condensed_bytes(qp: TreeQP) -> int:
    """Memory of the dense matrices of ``qp``'s condensed form (``T, Z, C, K, H``)."""
    n_w, m = condensed_size(qp)
    n, n_x = qp.n_variables, qp.index.initial_rows.size + qp.index.dynamics_rows.size
    return 8 * (n * (n_w + n_x) + m * n_w + (2 * n_w + m) * n_x + n_w * n_w)


def _check_memory(qp: TreeQP) -> None:
    need = condensed_bytes(qp)
    if need > MEMORY_LIMIT:
        n_w, m = condensed_size(qp)
        raise ValidationError(
            f"the condensed QP of this tree ({n_w} inputs, {m} rows, {qp.n_variables} QP "
            f"variables) needs {need / 2**30:.1f} GiB of dense matrices (limit "
            f"{MEMORY_LIMIT / 2**30:.1f} GiB); solve it on the sparse path, solver='piqp' "
            "(or 'auto', which picks it)"
        )


def _is_positive_definite(H: np.ndarray) -> bool:
    if H.size == 0:
        return True
    try:
        d = np.abs(np.diag(np.linalg.cholesky(H)))
    except np.linalg.LinAlgError:
        return False
    return bool(d.min() > RANK_TOL * max(d.max(), 1e-300))


def condense_qp(qp: TreeQP) -> CondensedQP:
    """Eliminate the states and the tied inputs of ``qp`` (module docstring).

    Parameters
    ----------
    qp : TreeQP
        An assembled tree QP (:func:`msmpc.qp.assemble`, :func:`msmpc.qp.step_qp`); only its
        matrices and the structure of its index are used — the vectors are data of each
        solve (:meth:`CondensedQP.step_vectors`).

    Returns
    -------
    CondensedQP
        Its arrays are read-only and shared with every other condensation of the same
        matrices (``P``, ``A``, ``G`` by identity, for as long as they live) — the
        controllers of one problem condense once — while its per-solve caches are its own.
    """
    if not isinstance(qp, TreeQP):
        raise ValidationError(f"qp must be a TreeQP, got {type(qp).__name__}")
    key = (id(qp.P), id(qp.A), id(qp.G))
    hit = _CONDENSED.get(key)
    if hit is not None and all(r() is m for r, m in zip(hit[0], (qp.P, qp.A, qp.G), strict=True)):
        return replace(hit[1], qp=qp, _cache={})  # the shared arrays, this use's own caches
    cqp = _condense(qp)
    for arr in (cqp.H, cqp.C, cqp.K, cqp.K_init, cqp.K_x0, cqp.state_rows):
        _frozen(arr)
    refs = tuple(weakref.ref(m) for m in (qp.P, qp.A, qp.G))
    with _ELIMINATIONS_LOCK:  # kept without its QP, which would keep P alive
        _CONDENSED[key] = (refs, replace(cqp, qp=None, _cache={}))
    weakref.finalize(qp.P, _forget_condensed, key)
    return cqp


_CONDENSED: dict[tuple[int, int, int], tuple] = {}


def _forget_condensed(key: tuple[int, int, int]) -> None:
    with _ELIMINATIONS_LOCK:
        _CONDENSED.pop(key, None)


def _condense(qp: TreeQP) -> CondensedQP:
    idx = qp.index
    S, _, nx = idx.x.shape
    _check_memory(qp)
    free, group, T, Z, _ = _elimination(qp)
    stack = sp.vstack if sp.issparse(T) else np.vstack  # (module: DENSE_MAPS_LIMIT)
    PT = qp.P @ T
    H = _dense(T.T @ PT)
    H = 0.5 * (H + H.T)
    x_vars = idx.x.ravel()
    bounded = np.isfinite(qp.lb[x_vars]) | np.isfinite(qp.ub[x_vars])
    state_rows = x_vars[bounded]
    C = _dense(stack([qp.G @ T, T[state_rows]]))
    n_init = S * nx
    zeros = sp.csr_matrix if sp.issparse(T) else np.zeros
    K = stack([PT.T @ Z, zeros((free.size, Z.shape[1])), qp.G @ Z, Z[state_rows]])
    K = K.tocsr() if sp.issparse(K) else K
    K_init = _dense(K[:, :n_init])

    return CondensedQP(
        H=H,
        C=C,
        T=T,
        Z=Z,
        free=free,
        group=group,
        state_rows=state_rows,
        n_g=qp.n_inequalities,
        positive_definite=_is_positive_definite(H),
        K=K,
        K_init=K_init,
        K_x0=K_init.reshape(K.shape[0], S, nx).sum(axis=1),
        n_init=n_init,
        nx=nx,
        qp=qp,
    )


def constraint_keys(cqp: CondensedQP) -> list[tuple[Any, ...]]:
    """Name each condensed constraint (simple bounds, then rows) with a key holding its stage.

    Keys are ``(kind, scenario, stage, component)``; the warm start of a receding or
    shrinking step maps the constraint of stage k to the last step's constraint of stage
    k + 1 with the same other entries (:func:`shift_map`).
    """
    qp = cqp.qp
    idx = qp.index
    where: dict[int, tuple[Any, ...]] = {}
    for name, arr in (("x", idx.x), ("u", idx.u)):
        si, ki, ji = np.indices(arr.shape)
        for v, ss, kk, jj in zip(arr.ravel(), si.ravel(), ki.ravel(), ji.ravel(), strict=True):
            where[int(v)] = (name, int(ss), int(kk), int(jj))
    for i, v in enumerate(idx.slack):
        s, k, c, side = (int(a) for a in idx.slack_owner[i])
        where[int(v)] = ("slack", s, k, (str(idx.slack_family[i]), c, side))
    if idx.epigraph is not None:
        where[int(idx.epigraph)] = ("epigraph", -1, -1, 0)
    keys = [where[int(v)] for v in cqp.free]
    ordinal: dict[tuple, int] = {}
    for r in range(cqp.n_g):
        s, k = (int(a) for a in idx.row_owner[r])
        base = (str(idx.row_family[r]), s, k)
        o = ordinal.get(base, 0)
        ordinal[base] = o + 1
        keys.append(("row", s, k, (base[0], o)))
    keys += [("bound", *where[int(v)][1:3], where[int(v)][3]) for v in cqp.state_rows]
    return keys


def shift_map(new: CondensedQP, old: CondensedQP) -> np.ndarray:
    """For each constraint of ``new``, the constraint of ``old`` one stage later (or -1)."""
    cache = new._cache.setdefault("shift", {})
    hit = cache.get(id(old))
    if hit is not None and hit[0] is old:
        return hit[1]
    old_keys = {key: i for i, key in enumerate(constraint_keys(old))}
    u = old.qp.index.u
    for s_, k_, j_ in np.ndindex(u.shape):  # every input's location names its group's bound
        old_keys.setdefault(("u", s_, k_, j_), int(old.group[u[s_, k_, j_]]))
    src = np.full(new.n_variables + new.n_rows, -1, dtype=np.int64)
    for i, (kind, s, k, comp) in enumerate(constraint_keys(new)):
        if kind == "epigraph":
            src[i] = old_keys.get((kind, s, k, comp), -1)
        else:
            src[i] = old_keys.get((kind, s, k + 1, comp), -1)
    cache[id(old)] = (old, src)
    return src


def singular_by_count(qp: TreeQP) -> bool:
    r"""Whether the condensed Hessian of ``qp`` is singular by a count, without condensing.

    :math:`H = T^\top P T` has rank at most :math:`\operatorname{rank} P`, which is at most
    the number of columns of :math:`P` with a stored entry; more condensed variables than
    that (a terminal-only cost over a long horizon) leave :math:`H` singular, so the
    condensed path (which needs it positive definite) is out.  ``False`` says nothing.
    """
    n_w, _ = condensed_size(qp)
    P = qp.P if getattr(qp.P, "format", None) == "csc" else sp.csc_matrix(qp.P)
    return n_w > int(np.count_nonzero(np.diff(P.indptr)))


def condenses_positive_definite(qp: TreeQP, condense: Any = None) -> bool:
    """Whether the condensed Hessian of ``qp`` is positive definite (the condensed path's need).

    :func:`singular_by_count` first, so a QP singular by its count is never condensed;
    otherwise ``condense(qp)`` (default :func:`condense_qp`; a workspace passes its own
    cached condensation) decides by its Cholesky test.
    """
    if condense is not None and not callable(condense):
        raise ValidationError(f"condense must be callable or None, got {type(condense).__name__}")
    if singular_by_count(qp):
        return False
    return bool((condense or condense_qp)(qp).positive_definite)


def condensed_size(qp: TreeQP) -> tuple[int, int]:
    """``(n_w, m)`` of the condensed form of ``qp``, counted without condensing."""
    if not isinstance(qp, TreeQP):
        raise ValidationError(f"qp must be a TreeQP (msmpc.qp.assemble), got {type(qp).__name__}")
    idx = qp.index
    n_x_rows = idx.initial_rows.size + idx.dynamics_rows.size
    n_ties = qp.n_equalities - n_x_rows
    n_w = idx.u.size - n_ties + idx.slack.size + (idx.epigraph is not None)
    x = idx.x.ravel()
    bounded = int(np.count_nonzero(np.isfinite(qp.lb[x]) | np.isfinite(qp.ub[x])))
    return int(n_w), int(qp.n_inequalities + bounded)
