r"""The tree QP without its unobserved states: a smaller sparse QP for PIQP.

Many tree problems look at few of their states: the paper's MSC problem has no stage cost,
no state bounds and a terminal cost and bound only, so of its :math:`S N n_x` states only
the :math:`S n_x` terminal ones enter the cost or a constraint.  A state that appears in no
cost term (no entry of :math:`P` or :math:`q`), no bound and no row of :math:`G` is
*unobserved*; eliminating it changes nothing but the size of the QP.

With the free inputs, slacks and epigraph stacked in :math:`w` (the tie groups of
:mod:`msmpc.qp.condensed`) and the observed states in :math:`s`, every state is
:math:`x = A_x^{-1}(b_x - A_w w)`, so the observed ones satisfy
:math:`s = T_s w + Z_s b_x` with :math:`T_s = -S^\top A_x^{-1} A_w` and
:math:`Z_s = S^\top A_x^{-1}` (:math:`S` selecting the observed states; one sparse LU of
:math:`A_x` and one transposed solve per observed state).  The *reduced QP* in
:math:`v = (w, s)`,

.. math::  \min_v \tfrac12 v^\top M^\top P M v + (M^\top q)^\top v \quad\text{s.t.}\quad
           s - T_s w = Z_s b_x,\quad G M v \le h,\quad \ell_v \le v \le \upsilon_v,

(:math:`M` placing :math:`v` into :math:`z`: each free variable onto its group, each observed
state onto itself; :math:`\ell_v, \upsilon_v` the groups' intersected bounds and the observed
states' bounds) has the same minimisers as the tree QP, and its KKT system is a few dense
rows instead of :math:`S N` dynamics blocks: on the paper's MSC problem (N = 99) 8 equality
rows in 401 variables instead of 792 in 1188, and PIQP's solve takes a third of the time.

Answers map back exactly: the states by one solve with the LU of :math:`A_x`, row and bound
multipliers as they are (a group's bound multiplier on the member whose bound is tight), the
equality multipliers from the stationarity of the eliminated variables
(:meth:`msmpc.qp.CondensedQP.multipliers`' rule) — so a reduced answer is a full
:class:`~msmpc.solvers.QPSolution` of the tree QP, certified like any other.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import ValidationError
from ._csc import csc_entries, symmetric_from_upper
from .assembly import TreeQP
from .condensed import (
    LazyMultipliers,
    dependent_factor,
    free_variables,
    group_bounds,
    map_multipliers,
)

__all__ = ["ReducedQP", "ReducedSolution", "observed_states", "reduce_qp"]


def observed_states(qp: TreeQP) -> np.ndarray:
    """QP indices of the states that enter the cost, a bound or a row of ``G`` (sorted)."""
    if not isinstance(qp, TreeQP):
        raise ValidationError(f"qp must be a TreeQP (msmpc.qp.assemble), got {type(qp).__name__}")
    x_vars = qp.index.x.ravel()
    seen = np.zeros(qp.n_variables, dtype=bool)
    row, _, data = _entries(qp.P)
    seen[row[data != 0]] = True
    seen |= qp.q != 0
    seen |= np.isfinite(qp.lb) | np.isfinite(qp.ub)
    if qp.n_inequalities:
        _, col, data = _entries(qp.G)
        seen[col[data != 0]] = True
    return np.sort(x_vars[seen[x_vars]])


@dataclass(frozen=True, eq=False)
class ReducedQP:
    r"""The reduced form of one set of tree-QP matrices (module docstring).

    Attributes
    ----------
    P, A, G : scipy.sparse.csc_matrix
        Reduced Hessian :math:`M^\top P M` (upper triangle), equality rows
        :math:`[-T_s,\ I]` and inequality rows :math:`G M`.
    vindex : ndarray of int, shape (n,)
        Reduced variable of each QP variable (-1 for an eliminated state): :math:`M`.
    Z_s : ndarray, shape (n_s, n_x)
        Map of the state rows of ``b`` onto the equality right-hand side.
    free, group : ndarray of int
        As in :class:`~msmpc.qp.CondensedQP`.
    observed : ndarray of int
        QP indices of the observed states (the last ``n_s`` reduced variables).
    eliminated : ndarray of int
        QP indices of the eliminated states.
    state_rows : ndarray of int
        The bounded states (a subset of ``observed``).

    Notes
    -----
    A member of the transform family (:mod:`msmpc.qp.transforms`).
    """

    #: The name of this transform in :data:`msmpc.qp.transforms.TRANSFORMS`.
    name: ClassVar[str] = "reduce"

    P: sp.csc_matrix
    A: sp.csc_matrix
    G: sp.csc_matrix
    vindex: np.ndarray
    Z_s: np.ndarray
    free: np.ndarray
    group: np.ndarray
    observed: np.ndarray
    eliminated: np.ndarray
    state_rows: np.ndarray
    n_g: int
    qp: TreeQP = field(repr=False)
    _x_factor: Any = field(repr=False)
    _A_w: sp.csr_matrix = field(repr=False)
    _coupling: np.ndarray = field(repr=False)  # S^T A_x^-1 A_w: observed = Z_s b - this @ w
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_variables(self) -> int:
        """Number of reduced variables, :math:`n_w + n_s`."""
        return self.free.size + self.observed.size

    @property
    def n_w(self) -> int:
        """Number of free variables (inputs of the tie groups, slacks, epigraph)."""
        return self.free.size

    def __repr__(self) -> str:
        return (
            f"ReducedQP(n_w={self.n_w}, observed={self.observed.size}, "
            f"eliminated={self.eliminated.size}, nnz={self.nnz})"
        )

    @property
    def nnz(self) -> int:
        """Nonzeros of the reduced QP's matrices (``P`` upper triangle, ``A``, ``G``)."""
        return int(self.P.nnz + self.A.nnz + self.G.nnz)

    def applies_to(self, qp: TreeQP, b: Any = None) -> bool:
        """Whether ``qp``'s vectors keep the eliminated states unobserved (``q`` zero there).

        ``qp`` must have the matrices this reduction was built from (or equal ones).
        """
        hit = self._cache.get("applies")
        if hit is None or not (hit[0] is qp.q or np.array_equal(hit[0], qp.q)):
            hit = self._cache["applies"] = (qp.q, not np.any(qp.q[self.eliminated]))
        return hit[1]

    def vectors(self, qp: TreeQP, b: np.ndarray) -> dict[str, np.ndarray | None]:
        """PIQP's vectors of the reduced QP for the data of ``qp`` and right-hand side ``b``."""
        key = (qp.q, qp.lb, qp.ub, qp.h)
        base = self._cache.get("base")
        if base is None or not _same_vectors(base[0], key):
            base = (key, self._base_vectors(qp))
            self._cache["base"] = base
        out = dict(base[1])
        out["b"] = self.Z_s @ b[: self.Z_s.shape[1]]
        return out

    def _base_vectors(self, qp: TreeQP) -> dict[str, np.ndarray | None]:
        w_lo, w_up = group_bounds(qp, self.group, self.n_w)
        m = self.n_g
        return {
            "c": self._gathered(qp.q),
            "h_l": np.full(m, -np.inf) if m else None,
            "h_u": qp.h.copy() if m else None,
            "x_l": np.concatenate([w_lo, qp.lb[self.observed]]),
            "x_u": np.concatenate([w_up, qp.ub[self.observed]]),
        }

    def forward(self, qp: TreeQP, b: np.ndarray) -> tuple[Any, np.ndarray]:
        """Return the reduced QP as a :class:`~msmpc.qp.transforms.StandardQP` and its ``b``."""
        from ._standard import StandardQP

        vec = self.vectors(qp, b)
        m = self.n_g
        reduced = StandardQP(
            P=self.full_hessian(), q=vec["c"], A=self.A, b=np.asarray(vec["b"]), G=self.G,
            h_l=vec["h_l"] if m else np.zeros(0), h_u=vec["h_u"] if m else np.zeros(0),
            lb=vec["x_l"], ub=vec["x_u"],
        )  # fmt: skip
        return reduced, reduced.b

    def inverse(self, qp: TreeQP, b: np.ndarray, point: Any) -> Any:
        """Map a point ``(v, y, lam, mu)`` of the reduced QP to ``qp``: primal and multipliers."""
        from ._standard import with_point

        z = self.primal(point.z, b)
        y, lam, mu = self.multipliers(qp, z, point.lam, point.mu)
        return with_point(point, z, y, lam, mu)

    def full_hessian(self) -> sp.csc_matrix:
        """Return the reduced Hessian in full (``P`` holds its upper triangle, PIQP's form)."""
        P = self._cache.get("P_full")
        if P is None:
            P = self._cache["P_full"] = symmetric_from_upper(self.P)
        return P

    def _gathered(self, q: np.ndarray) -> np.ndarray:
        r"""Return :math:`M^\top q`: each reduced variable's sum of its QP variables' entries."""
        on = self.vindex >= 0
        return np.bincount(self.vindex[on], weights=q[on], minlength=self.n_variables)

    def primal(self, v: np.ndarray, b: np.ndarray) -> np.ndarray:
        """QP variables of a reduced solution: the states by one solve with ``A_x``."""
        qp = self.qp
        w = v[: self.n_w]
        z = np.empty(qp.n_variables)
        members = self.group >= 0
        z[members] = w[self.group[members]]
        n_x = self.Z_s.shape[1]
        z[qp.index.x.ravel()] = self._x_factor.solve(b[:n_x] - self._A_w @ w)
        return z

    def multipliers(self, qp: TreeQP, z: np.ndarray, lam_g, mu_v) -> tuple[np.ndarray, ...]:
        """``(y, lam, mu)`` of the tree QP from the reduced multipliers (module docstring)."""
        # bounded states are observed; the other observed states have infinite bounds
        position = np.searchsorted(self.observed, self.state_rows)
        lam_c = np.concatenate([lam_g, mu_v[self.n_w :][position]])
        return map_multipliers(
            qp, self.group, self.state_rows, self.n_g, self._dependent, z, mu_v[: self.n_w],
            lam_c,
        )  # fmt: skip

    @property
    def _dependent(self):
        hit = self._cache.get("dependent")
        if hit is None:
            hit = self._cache["dependent"] = dependent_factor(self.qp, self.free)
        return hit


@dataclass(eq=False)
class ReducedSolution(LazyMultipliers):
    r"""A reduced answer as a solution of the tree QP (``z, y, lam, mu`` on first use).

    Treat it as immutable (not frozen, like :class:`~msmpc.solvers.CondensedSolution`,
    to keep a controller step cheap).  :meth:`certified` judges it on the reduced rows,
    with the observed states as the tree QP's states are recovered
    (:math:`s = Z_s b_x - S^\top A_x^{-1} A_w w`, not the solver's own ``s``).
    """

    v: np.ndarray
    lam_g: np.ndarray
    mu_v: np.ndarray
    reduced: ReducedQP = field(repr=False)
    qp: TreeQP = field(repr=False)
    b: np.ndarray = field(repr=False)
    b_eq: np.ndarray = field(repr=False)
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    h: np.ndarray | None = field(repr=False)
    c: np.ndarray = field(repr=False)
    y_v: np.ndarray = field(repr=False)
    status: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int

    @property
    def w(self) -> np.ndarray:
        """The free variables (inputs of the tie groups, slacks, epigraph)."""
        return self.v[: self.reduced.n_w]

    def variable(self, indices: Any) -> np.ndarray:
        """Values of QP variables that are inputs, slacks or the epigraph (not states)."""
        return self.w[self.reduced.group[indices]]

    @cached_property
    def z(self) -> np.ndarray:
        """QP variables: the free ones copied to their groups, the states by one LU solve."""
        return self.reduced.primal(self.v, self.b)

    @cached_property
    def _multipliers(self):
        return self.reduced.multipliers(self.qp, self.z, self.lam_g, self.mu_v)

    def kkt_view(self) -> tuple[Any, Any]:
        """Return the reduced QP as solved (matrices and this solve's vectors) and its frame.

        The reduced QP is the tree QP with the unobserved states eliminated exactly (their
        rows hold by construction, their stationarity defines ``y``), so its KKT
        residuals are the tree QP's; the frame's unit groups are the tree QP's, restricted
        to the reduced variables.
        """
        from types import SimpleNamespace

        from .certificate import reduced_frame

        red = self.reduced
        P = red.full_hessian()  # PIQP takes the upper triangle; the certificate the whole one
        view = SimpleNamespace(
            P=P, q=self.c, A=red.A, G=red.G, lb=self.lower, ub=self.upper,
            h=self.h if self.h is not None else np.zeros(0),
        )  # fmt: skip
        return view, reduced_frame(red, P, self.c)

    def certified(self, tol: float) -> ReducedSolution:
        """Return this answer, ``w`` clipped within ``tol`` of its bounds, or demoted.

        Bounds of ``w`` and of the observed states hold within ``tol`` (absolute), rows of
        ``G`` within ``tol (1 + max|h|)``; anything else is ``"inaccurate"`` (the controller
        then asks the tree QP).
        """
        if self.status != "optimal":
            return self
        red, nw = self.reduced, self.reduced.n_w
        w, lo, up = self.w, self.lower, self.upper
        s = self.b_eq - red._coupling.dot(w)
        w_excess = max((w - up[:nw]).max(initial=-np.inf), (lo[:nw] - w).max(initial=-np.inf))
        excess = max(w_excess, (s - up[nw:]).max(initial=-np.inf),
                     (lo[nw:] - s).max(initial=-np.inf))  # fmt: skip
        if red.n_g:
            rows = red.G @ np.concatenate([w, s]) - self.h
            excess = max(excess, rows.max() - tol * float(np.abs(self.h).max()))
        if not excess <= tol:  # NaN fails too
            detail = f"reduced bound or row violation {excess:.3g} (tolerance {tol:g})"
            return replace(self, status="inaccurate",
                           solver_status=f"{self.solver_status}; {detail}")  # fmt: skip
        if w_excess <= 0.0:
            return self
        clipped = np.clip(w, lo[:nw], up[:nw])
        return replace(self, v=np.concatenate([clipped, self.v[nw:]]))


def _same_vectors(old: tuple, new: tuple) -> bool:
    """Whether two ``(q, lb, ub, h)`` tuples hold the same values (same objects: at once).

    A step with references or bounds builds new arrays, often with the values of the last
    step; comparing them costs less than rebuilding the reduced vectors, and keeping the
    cached ones lets the workspace see by identity that nothing changed.
    """
    return all(a is b or np.array_equal(a, b) for a, b in zip(old, new, strict=True))


def reduce_qp(qp: TreeQP) -> ReducedQP:
    """Eliminate the unobserved states of ``qp`` (module docstring).

    Parameters
    ----------
    qp : TreeQP
        An assembled tree QP; its matrices and the pattern of its vectors (which entries of
        ``q`` are nonzero, which bounds finite) decide what is observed.

    Returns
    -------
    ReducedQP
    """
    observed = observed_states(qp)
    idx = qp.index
    n = qp.n_variables
    x_vars = idx.x.ravel()
    free, group = free_variables(qp)
    nw, n_s = free.size, observed.size
    n_x = idx.initial_rows.size + idx.dynamics_rows.size
    # v-index of each QP variable: its group for inputs/slacks/epigraph, nw + position for
    # observed states, -1 for eliminated states
    vindex = group.copy()
    vindex[observed] = nw + np.arange(n_s)
    position = np.full(n, -1)
    position[x_vars] = np.arange(x_vars.size)
    dynamics = np.where(np.arange(qp.A.shape[0]) < n_x, np.arange(qp.A.shape[0]), -1)
    A_w = _mapped(qp.A, dynamics, group, (n_x, nw), "csr")
    factor = spla.splu(_mapped(qp.A, dynamics, position, (n_x, x_vars.size), "csc"))
    select = np.zeros((x_vars.size, n_s))
    select[position[observed], np.arange(n_s)] = 1.0
    Y = factor.solve(select, trans="T") if n_s else select  # A_x^-T S
    T_s = (A_w.T @ Y).T  # = -T_s of the module docstring
    bounded = np.isfinite(qp.lb[x_vars]) | np.isfinite(qp.ub[x_vars])
    return ReducedQP(
        P=_mapped(qp.P, vindex, vindex, (nw + n_s, nw + n_s), "csc", upper=True),
        A=sp.csc_matrix(np.hstack([T_s, np.eye(n_s)])),
        G=_mapped(qp.G, None, vindex, (qp.n_inequalities, nw + n_s), "csc"),
        vindex=vindex,
        Z_s=np.ascontiguousarray(Y.T),
        free=free,
        group=group,
        observed=observed,
        eliminated=_eliminated(n, x_vars, observed),
        state_rows=x_vars[bounded],
        n_g=qp.n_inequalities,
        qp=qp,
        _x_factor=factor,
        _A_w=A_w,
        _coupling=np.ascontiguousarray(T_s),
    )


def _eliminated(n: int, x_vars: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Return the states not observed, sorted (``np.setdiff1d(x_vars, observed)``)."""
    kept = np.ones(n, dtype=bool)
    kept[observed] = False
    return np.unique(x_vars[kept[x_vars]])


def _entries(mat) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(row, col, value)`` of every stored entry of a sparse matrix (CSC read directly)."""
    if sp.issparse(mat) and mat.format == "csc":
        return *csc_entries(mat), mat.data
    coo = mat.tocoo()
    return coo.row, coo.col, coo.data


def _mapped(mat, rows, cols, shape, fmt: str, upper: bool = False):
    """``mat`` with its row and column indices mapped (-1: dropped), duplicates summed.

    ``rows`` / ``cols`` map every row / column index of ``mat`` (``rows=None``: the same
    rows; a row past the end of ``rows`` is not allowed); only nonzero values are kept, and
    with ``upper`` only entries with row <= column.  The result is built in compressed form
    directly (sorted indices, no explicit zeros), ``fmt`` ``"csc"`` or ``"csr"``.
    """
    row, col, data = _entries(mat)
    r = row if rows is None else rows[row]
    c = cols[col]
    keep = (r >= 0) & (c >= 0) & (data != 0)
    if upper:
        keep &= r <= c
    return _compressed(r[keep], c[keep], data[keep], shape, fmt)


def _compressed(r, c, d, shape, fmt: str):
    """Build the CSC / CSR matrix of the entries ``(r, c, d)``: duplicates summed, no zeros."""
    major, minor = (c, r) if fmt == "csc" else (r, c)
    n_major = shape[1] if fmt == "csc" else shape[0]
    in_order = bool(np.all((major[1:] > major[:-1])
                           | ((major[1:] == major[:-1]) & (minor[1:] > minor[:-1]))))  # fmt: skip
    if not in_order:  # (a map that keeps the order, as the states', keeps it sorted)
        order = np.lexsort((minor, major))  # stable: duplicates keep their order
        major, minor, d = major[order], minor[order], d[order]
    if major.size:
        new = np.empty(major.size, dtype=bool)
        new[0] = True
        np.not_equal(major[1:], major[:-1], out=new[1:])
        new[1:] |= minor[1:] != minor[:-1]
        starts = np.flatnonzero(new)
        if starts.size < major.size:
            d = np.add.reduceat(d, starts)
            major, minor = major[starts], minor[starts]
        nonzero = d != 0
        major, minor, d = major[nonzero], minor[nonzero], d[nonzero]
    indptr = np.zeros(n_major + 1, dtype=np.int64)
    np.cumsum(np.bincount(major, minlength=n_major), out=indptr[1:])
    cls = sp.csc_matrix if fmt == "csc" else sp.csr_matrix
    return cls((d, minor.astype(np.int64), indptr), shape=shape)
