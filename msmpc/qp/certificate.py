r"""What a solver's answer is allowed to claim: optimality, infeasibility, unboundedness.

One certificate for every path (sparse, reduced, condensed, any qpsolvers backend): the KKT
conditions of the tree QP *as the user stated it* — original units, before any
equilibration or elimination —

.. math::
    \min_z \tfrac12 z^\top P z + q^\top z \quad\text{s.t.}\quad Az = b,\ Gz \le h,\
    lb \le z \le ub,

with multipliers :math:`y` (equalities), :math:`\lambda \ge 0` (rows) and
:math:`\mu = \mu^+ - \mu^-` (bounds, positive at an active upper bound).
:func:`kkt_residuals` measures three dimensionless residuals, each relative to the terms it
balances *within one unit*:

* the *unit groups*: the variables of one state component (all stages and scenarios), of
  one input component, and each slack and the epigraph alone.  A group's size is its
  largest :math:`|z_j|`; a group whose values are only rounding (an unexcited component)
  is floored at :data:`FLOOR` times the largest state or input group — compared across
  groups in the *balanced units* of :class:`~msmpc.qp.equilibration.Balance` (the matrices'
  Ruiz factors, which absorb any change of units) — or at :data:`FLOOR` times the
  tightest bound the solution could reach (finite, nonzero, within :data:`BOUND_RANGE`
  of the solution's size: a regulator converging to zero is judged against the accuracy
  its bounds need, a huge inactive bound never sets a scale);
* *primal*: every row's violation relative to its terms evaluated at the groups' sizes,
  :math:`|A_i z - b_i| / (|b_i| + \sum_j |A_{ij}| s_j)` (likewise :math:`(G_i z - h_i)_+`),
  every bound's violation relative to its group's size :math:`s_j`;
* *dual*: every stationarity component :math:`(Pz + q + A^\top y + G^\top \lambda + \mu)_j`
  — plus any wrong-signed :math:`\lambda` and any multiplier on an infinite bound —
  relative to its group's largest sum of absolute terms, floored like the sizes;
* with no cost at all (:math:`P = 0,\ q = 0`: a feasibility problem) every feasible point
  is a minimiser and zero multipliers are exact: dual and complementarity are 0;
* *complementarity*: every bound and row, the smaller of its relative slack and its
  relative multiplier (a constraint neither tight nor free of its multiplier is one an
  interior-point method left undecided), and the duality gap relative to the objective's
  terms :math:`\max(|z^\top Pz|, |q^\top z|)` (what bounds the objective's error).

Ratios of terms of one unit do not change when states, inputs or the cost are rescaled by
any factors — no ``max(1, ·)`` anywhere — and a small group is never judged against a large
one.  ``"optimal"`` means all three are at most the tolerance (:data:`FEASIBILITY_TOL`,
1e-6).  They bound the objective's error; the controls' error also grows with the QP's
conditioning, which is why :func:`msmpc.solve` polishes an interior-point answer on its
active set (:func:`msmpc.solvers.polish`).

:func:`certify` demotes an "optimal" answer whose residuals exceed the tolerance to
``"inaccurate"``; :func:`check_infeasibility` demotes an infeasibility verdict that cannot
be trusted to ``"failed"``, :func:`check_unboundedness` an unboundedness verdict without a
direction of recession (:func:`recession_residual`).
"""

from __future__ import annotations

import sys
import threading
import weakref
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import ValidationError
from .equilibration import Balance, state_growth, unit_balance, unit_groups

__all__ = [
    "BOUND_RANGE",
    "CERTIFICATE_TOL",
    "COMPILED_MIN_ENTRIES",
    "FEASIBILITY_TOL",
    "FLOOR",
    "GROWTH_LIMIT",
    "CertificateFrame",
    "KKTResiduals",
    "active_sets",
    "certify",
    "check_infeasibility",
    "check_unboundedness",
    "compiled_applies",
    "farkas_residual",
    "kkt_residuals",
    "qp_frame",
    "recession_residual",
    "reduced_frame",
    "residuals_in",
]

#: Tolerance of the certificate applied to every "optimal" answer (each relative residual).
FEASIBILITY_TOL = 1e-6

#: The floor of the residuals' scales, as a fraction of the tightest reachable bound.
FLOOR = 1e-2

#: A bound counts for the floor only while it is within this factor of the solution's size.
BOUND_RANGE = 1e6

#: Alternating passes of a frame's balance (``unit_balance``): enough to make states and
#: inputs commensurate through the dynamics, cheap enough for every QP a controller meets.
FRAME_PASSES = 2


@dataclass(frozen=True)
class KKTResiduals:
    """Relative KKT residuals of a point (module docstring); all dimensionless."""

    primal: float
    dual: float
    complementarity: float

    @property
    def worst(self) -> float:
        """The largest of the three (NaN counts as infinite)."""
        vals = (self.primal, self.dual, self.complementarity)
        return float(np.inf) if any(v != v for v in vals) else float(max(vals))

    def holds(self, tol: float) -> bool:
        """Whether every residual is at most ``tol``."""
        return self.worst <= tol

    def describe(self, tol: float) -> str:
        """One line naming the residuals against the tolerance."""
        return (
            f"relative KKT residuals primal {self.primal:.2g}, dual {self.dual:.2g}, "
            f"complementarity {self.complementarity:.2g} (tolerance {tol:g})"
        )


class CertificateFrame:
    """Balanced units, unit groups and absolute-value matrices of one set of QP matrices.

    ``var_group`` labels every variable with its unit group (a state or input component
    across stages and scenarios, or the variable alone: slacks, the epigraph);
    ``physical`` marks the groups of states and inputs, whose sizes set the floors;
    ``row_group`` labels the inequality rows by family (rows of one constraint across
    stages and scenarios share their multipliers' unit).  ``P_abs``, ``A_abs``, ``G_abs``
    and the transposes ``A_T``, ``A_abs_T``, ``G_T``, ``G_abs_T`` are built once (the ``G``
    ones are None for a QP without inequality rows).
    """

    def __init__(self, P, A, G, q, groups, row_family) -> None:
        n = P.shape[0]
        self.balance: Balance = unit_balance(P, A, G, q, groups, passes=FRAME_PASSES)
        self.P_abs, self.A_abs = abs(P), abs(A)  # not P, A, G: weak keys
        # transposes built once (views of the data, not of the matrices the keys watch)
        self.A_T, self.A_abs_T = A.T, self.A_abs.T
        # without inequality rows none of these is needed
        self.G_abs: Any = None
        self.G_T: Any = None
        self.G_abs_T: Any = None
        if G.shape[0]:
            self.G_abs, self.G_T = abs(G), G.T
            self.G_abs_T = self.G_abs.T
        self.zero_hessian = not np.any(self.P_abs.data if hasattr(P, "nnz") else self.P_abs)
        labels = _labels(n, G.shape[0], groups, row_family)
        self.var_group, self.n_var_groups, self.var_grouping, self.physical = labels[:4]
        self.row_group, self.n_row_groups, self.row_grouping = labels[4:]
        self.vectors: Any = None  # the last solve's derived bound data (``_vectors``)
        b = self.balance  # the compiled kernels' unit data (``msmpc.qp._kkt_kernels``)
        self.units = (b.d, b.e, b.f, self.var_group, self.physical, self.row_group,
                      self.n_row_groups)  # fmt: skip

    def row_products(self, A: Any, G: Any, x: np.ndarray) -> np.ndarray:
        """Return ``[A x; G x]`` (``A``, ``G``: the frame's matrices or their absolute values)."""
        ax = A @ x
        return ax if self.G_abs is None else np.concatenate([ax, G @ x])


_LABELS: dict[tuple, tuple] = {}
_MAX_LABELS = 256


def _labels(n: int, m: int, groups: Any, row_family: Any) -> tuple:
    """Return the unit groups of variables and rows (cached while the same index arrays come)."""
    groups = [np.asarray(idx) for idx in groups]
    key = (n, m, *(id(g) for g in groups), id(row_family))
    hit = _LABELS.get(key)
    if hit is not None and all(a is b for a, b in zip(hit[0], (*groups, row_family),
                                                       strict=True)):  # fmt: skip
        return hit[1]
    label = np.full(n, -1)
    for gid, idx in enumerate(groups):
        width = idx.shape[-1]
        label[idx.reshape(-1, width)] = np.arange(gid * 10**6, gid * 10**6 + width)
    n_phys = int((label >= 0).sum())
    rest = label < 0
    label[rest] = 10**9 + np.arange(int(rest.sum()))
    var_group, n_var_groups = _relabel(label)
    physical = np.zeros(n_var_groups, dtype=bool)
    if n_phys:
        physical[np.unique(var_group[~rest])] = True
    if row_family is not None and len(row_family) == m:
        _, fam = np.unique(np.asarray(row_family, dtype=str), return_inverse=True)
    else:
        fam = np.arange(m)
    row_group, n_row_groups = _relabel(fam)
    out = (var_group, n_var_groups, _grouping(var_group), physical, row_group, n_row_groups,
           _grouping(row_group))  # fmt: skip
    with _FRAMES_LOCK:
        if len(_LABELS) >= _MAX_LABELS:
            _LABELS.pop(next(iter(_LABELS)))
        _LABELS[key] = ((*groups, row_family), out)
    return out


def _relabel(label: np.ndarray) -> tuple[np.ndarray, int]:
    """Labels renumbered 0..k-1 (in order of first appearance of the sorted values)."""
    _, inverse = np.unique(label, return_inverse=True)
    return inverse.astype(np.intp), int(inverse.max(initial=-1)) + 1


def _group_max(values: np.ndarray, grouping: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Largest value of each group (``grouping``: an order and the groups' starts in it)."""
    order, starts = grouping
    if not starts.size:
        return np.zeros(0)
    return np.maximum.reduceat(values[order], starts)


def _grouping(label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the order sorting ``label`` (0..k-1, all used) and each group's start."""
    order = np.argsort(label, kind="stable")
    if not order.size:
        return order, np.zeros(0, dtype=np.intp)
    sorted_label = label[order]
    starts = np.flatnonzero(np.r_[True, sorted_label[1:] != sorted_label[:-1]])
    return order, starts


_FRAMES: dict[tuple[int, int, int], tuple[Any, CertificateFrame]] = {}
_FRAMES_LOCK = threading.Lock()


def _forget(key: tuple[int, int, int]) -> None:
    with _FRAMES_LOCK:
        _FRAMES.pop(key, None)


def _frame(P, A, G, q, groups_of: Any, row_family: Any = None) -> CertificateFrame:
    """Return the cached frame of these matrices (by identity, for as long as they live).

    An entry holds weak references only and is dropped when ``P`` is collected, so a
    controller's QPs (99 horizon lengths of a shrinking one) keep theirs while they exist.
    """
    key = (id(P), id(A), id(G))
    hit = _FRAMES.get(key)
    if hit is not None:
        refs, frame = hit
        if refs[0]() is P and refs[1]() is A and refs[2]() is G:
            return frame
    frame = CertificateFrame(P, A, G, q, groups_of(), row_family)
    refs = tuple(weakref.ref(m) for m in (P, A, G))
    with _FRAMES_LOCK:
        _FRAMES[key] = (refs, frame)
    weakref.finalize(P, _forget, key)
    return frame


def reduced_frame(red: Any, P: Any, c: np.ndarray) -> CertificateFrame:
    """Return the frame of a :class:`~msmpc.qp.ReducedQP` (the tree QP's unit groups).

    Reduced variable ``i`` belongs to the unit group of the tree-QP variable it stands
    for: its tie group's representative input, or the observed state itself.  ``P`` is
    the reduced Hessian in full (symmetric), kept by the caller.
    """

    def groups() -> list[np.ndarray]:
        label = np.full(red.qp.n_variables, -1)
        for gid, idx in enumerate(unit_groups(red.qp)):
            idx = np.asarray(idx).reshape(-1, np.asarray(idx).shape[-1])
            label[idx] = gid * 10**6 + np.arange(idx.shape[1])
        mapped = np.concatenate([label[red.free], label[red.observed]])
        return [np.flatnonzero(mapped == g)[:, None] for g in np.unique(mapped[mapped >= 0])]

    return _frame(P, red.A, red.G, c, groups, red.qp.index.row_family)


def qp_frame(qp: Any) -> CertificateFrame:
    """Return the balanced frame of a :class:`~msmpc.qp.TreeQP` (its unit groups shared)."""
    if not hasattr(qp, "index"):
        return _frame(qp.P, qp.A, qp.G, qp.q, list)
    return _frame(qp.P, qp.A, qp.G, qp.q, lambda: unit_groups(qp), qp.index.row_family)


def _inf_norm(v: np.ndarray) -> float:
    return float(np.abs(v).max(initial=0.0))


class _Vectors:
    """What the certificate derives from one solve's bounds and row limits (cached)."""

    def __init__(self, frame: CertificateFrame, lb, ub, h) -> None:
        self.arrays = (lb, ub, h)  # held: the cache key is their identity
        d = frame.balance.d
        self.lb_fin, self.ub_fin = np.isfinite(lb), np.isfinite(ub)
        self.h_fin_mask = np.isfinite(h)
        self.h_fin = np.where(self.h_fin_mask, h, 0.0)
        self.f_h = _inf_norm(frame.balance.f * self.h_fin)
        with np.errstate(invalid="ignore", divide="ignore"):
            mags = np.abs(np.concatenate([lb / d, ub / d]))
        mags = mags[np.isfinite(mags) & (mags > 0.0)]
        self.tightest = float(mags.min()) if mags.size else np.inf
        self.bounds = tuple(np.ascontiguousarray(a) for a in (
            lb, ub, self.lb_fin, self.ub_fin, self.h_fin, self.h_fin_mask))  # fmt: skip


def _vectors(frame: CertificateFrame, qp: Any) -> _Vectors:
    hit = frame.vectors
    if hit is not None and hit.arrays[0] is qp.lb and hit.arrays[1] is qp.ub \
            and hit.arrays[2] is qp.h:  # fmt: skip
        return hit
    frame.vectors = _Vectors(frame, qp.lb, qp.ub, qp.h)
    return frame.vectors


def kkt_residuals(
    qp: Any, b: np.ndarray, z: np.ndarray, y: np.ndarray, lam: np.ndarray, mu: np.ndarray
) -> KKTResiduals:
    """Relative primal, dual and complementarity residuals of a point (module docstring).

    ``qp`` is anything with the tree QP's fields ``P, q, A, G, h, lb, ub`` (a
    :class:`~msmpc.qp.TreeQP`, or a reduced QP's data); ``b`` is the equality
    right-hand side that was solved.
    """
    return residuals_in(qp_frame(qp), qp, b, z, y, lam, mu)


def residuals_in(frame: CertificateFrame, qp: Any, b, z, y, lam, mu,
                 compiled: bool | None = None) -> KKTResiduals:  # fmt: skip
    """:func:`kkt_residuals` in a given frame.

    ``compiled`` chooses the arithmetic: numpy (False) or the same steps compiled by numba
    (True, ``msmpc.qp._kkt_kernels``: CSC matrices, numba installed, else numpy).  None
    (default) decides by :func:`compiled_applies`; both agree to rounding.
    """
    if compiled is not None and not isinstance(compiled, bool):
        raise ValidationError(f"compiled must be None, True or False, got {compiled!r}")
    if compiled is not False and compiled_applies(qp, compiled is True):
        return _compiled_residuals(frame, qp, b, z, y, lam, mu)
    if not (np.isfinite(z).all() and np.isfinite(y).all() and np.isfinite(lam).all()
            and np.isfinite(mu).all()):  # fmt: skip
        return KKTResiduals(np.inf, np.inf, np.inf)
    vec = _vectors(frame, qp)
    sizes = _primal_sizes(frame, qp, b, z, vec)
    primal, row_val, row_size = _primal(frame, qp, b, z, sizes, vec)
    if frame.zero_hessian and not np.any(qp.q):
        return KKTResiduals(primal, 0.0, 0.0)  # no cost: every feasible point, zero duals
    Pz = qp.P @ z
    dual, dual_scale = _dual(frame, qp, z, y, lam, mu, sizes, vec, Pz)
    comp = _complementarity(frame, qp, z, lam, mu, sizes, dual_scale, row_val, row_size, vec,
                            Pz)  # fmt: skip
    return KKTResiduals(primal, dual, comp)


#: Matrix entries (``P``, ``A`` and ``G`` together) from which :func:`residuals_in` takes
#: the compiled kernels once numba is loaded (``benchmarks/tree_solver.py --table
#: certificate``: 1.8x numpy's time from here up, 2-4x below, where a process that
#: certifies a few small QPs would wait seconds for the kernels' first compilation).
COMPILED_MIN_ENTRIES = 20_000

_KERNELS: list[Any] = []  # [module or None], filled on the first compiled request


def _kernels() -> Any:
    """Return ``msmpc.qp._kkt_kernels`` (None without numba), imported once."""
    if not _KERNELS:
        import importlib.util

        try:
            found = importlib.util.find_spec("numba") is not None
        except (ImportError, ValueError):
            found = False
        _KERNELS.append(importlib.import_module("._kkt_kernels", __package__) if found else None)
    return _KERNELS[0]


def compiled_applies(qp: Any, forced: bool = False) -> bool:
    """Whether :func:`residuals_in` takes the compiled kernels for ``qp`` by default.

    ``P``, ``A`` and ``G`` must be CSC and numba installed.  By default (``forced``
    False) the matrices must also hold :data:`COMPILED_MIN_ENTRIES` entries or more and
    numba be loaded already (by the tree interior point, ``solver="tree"``): the
    certificate never pays numba's import itself (0.5 s, or seconds to compile its
    kernels on a fresh installation), so a one-shot solve keeps numpy's path.  Both
    give the same residuals to rounding; only the time differs.
    """
    if not isinstance(forced, bool):
        raise ValidationError(f"forced must be True or False, got {forced!r}")
    mats = tuple(getattr(qp, name, None) for name in ("P", "A", "G"))
    if any(m is None for m in mats):
        raise ValidationError(f"qp must have matrices P, A and G (a TreeQP), got "
                              f"{type(qp).__name__}")  # fmt: skip
    if not all(getattr(m, "format", None) == "csc" for m in mats):
        return False
    if not forced and ("numba" not in sys.modules
                       or sum(m.nnz for m in mats) < COMPILED_MIN_ENTRIES):  # fmt: skip
        return False
    return _kernels() is not None


def _compiled_residuals(frame: CertificateFrame, qp: Any, b, z, y, lam, mu) -> KKTResiduals:
    """:func:`residuals_in` by ``msmpc.qp._kkt_kernels`` (the same steps, compiled)."""
    vec = _vectors(frame, qp)
    mats = tuple(a for m in (qp.P, qp.A, qp.G) for a in (m.data, m.indices, m.indptr))
    bal = frame.balance
    scalars = (float(bal.cost), float(vec.f_h), float(vec.tightest), FLOOR, BOUND_RANGE)
    zero_cost = bool(frame.zero_hessian and not np.any(qp.q))
    out = _kernels().kkt_residuals_compiled(
        mats, _floats(qp.q), _floats(b), _floats(z), _floats(y), _floats(lam), _floats(mu),
        frame.units, vec.bounds, scalars, zero_cost,
    )  # fmt: skip
    return KKTResiduals(*(float(v) for v in out))


def _floats(v: Any) -> np.ndarray:
    return np.ascontiguousarray(v, dtype=np.float64)


def _primal_sizes(
    frame: CertificateFrame, qp: Any, b: np.ndarray, z: np.ndarray, vec=None
) -> np.ndarray:
    r"""Size of every variable: its unit group's largest :math:`|z|`, with the floor.

    The floor, for a group whose values are rounding (an unexcited component), is
    :data:`FLOOR` times the largest physical group's size in balanced units (or the
    tightest reachable bound), converted back to the group's units.
    """
    vec = _vectors(frame, qp) if vec is None else vec
    d = frame.balance.d
    zb = np.abs(z) / d
    g_size = _group_max(zb, frame.var_grouping)
    phys = g_size[frame.physical] if frame.physical.any() else g_size
    data = max(_inf_norm(frame.balance.e * b), vec.f_h)
    top = float(phys.max(initial=0.0))
    size = max(top, data)
    # the tightest bound within BOUND_RANGE of the size (the smallest one, if it is)
    reach = FLOOR * vec.tightest if 0.0 < size and vec.tightest <= BOUND_RANGE * size else 0.0
    floor = max(FLOOR * size, reach)
    return np.maximum(g_size, floor)[frame.var_group] * d


def _primal(frame, qp, b, z, sizes, vec=None):
    """Rows relative to their terms at the groups' sizes, bounds to the group size."""
    vec = _vectors(frame, qp) if vec is None else vec
    h = qp.h
    rhs = np.concatenate([b, vec.h_fin]) if h.size else b
    row_val = frame.row_products(qp.A, qp.G, z) - rhs
    n_eq = b.size
    row_res = np.abs(row_val)
    if h.size:
        row_res[n_eq:] = np.where(vec.h_fin_mask, np.maximum(row_val[n_eq:], 0.0), 0.0)
    row_size = frame.row_products(frame.A_abs, frame.G_abs, sizes) + np.abs(rhs)
    bound_res = np.maximum(np.maximum(qp.lb - z, 0.0), np.maximum(z - qp.ub, 0.0))
    primal = max(_worst_ratio(row_res, row_size), _worst_ratio(bound_res, sizes))
    return primal, row_val, row_size


def _worst_ratio(res: np.ndarray, scale: np.ndarray) -> float:
    """``max(res / scale)`` over the nonzero residuals (infinite over a zero scale)."""
    hit = res > 0
    if not hit.any():
        return 0.0
    if (scale[hit] <= 0).any():
        return float(np.inf)
    return float((res[hit] / scale[hit]).max())


def _dual(frame, qp, z, y, lam, mu, sizes, vec=None, Pz=None):
    r"""Stationarity per variable, relative to its unit group's gradient terms.

    Returns the residual and the per-variable dual scale (balanced, with the floor:
    :data:`FLOOR` times the largest physical group's scale).  ``Pz``: ``qp.P @ z``, if
    the caller has it.
    """
    bal = frame.balance
    cd = bal.cost * bal.d
    grad = (qp.P @ z if Pz is None else Pz) + qp.q + mu + frame.A_T @ y
    size = frame.P_abs @ sizes + np.abs(qp.q) + np.abs(mu) + frame.A_abs_T @ np.abs(y)
    if lam.size:
        grad += frame.G_T @ lam
        size += frame.G_abs_T @ np.abs(lam)
    grad, size = np.abs(grad), cd * size
    vec = _vectors(frame, qp) if vec is None else vec
    mu_up, mu_lo = np.maximum(mu, 0.0), np.maximum(-mu, 0.0)
    wrong = np.where(vec.ub_fin, 0.0, mu_up) + np.where(vec.lb_fin, 0.0, mu_lo)
    if lam.size:
        wrong = wrong + frame.G_abs_T @ np.maximum(-lam, 0.0)
    res = cd * (grad + wrong)
    g_scale = _group_max(size, frame.var_grouping)
    phys = g_scale[frame.physical] if frame.physical.any() else g_scale
    top = float(phys.max(initial=0.0))
    scale = np.maximum(g_scale, FLOOR * top)[frame.var_group]
    return _worst_ratio(res, scale), (scale, top)


def _complementarity(frame, qp, z, lam, mu, sizes, dual_scale, row_val, row_size, vec=None,
                     Pz=None):  # fmt: skip
    r"""Per constraint, the smaller of its relative slack and its relative multiplier.

    A bound or row that is neither tight nor free of its multiplier (an interior-point
    method stopped early, a weakly active constraint left undecided) shows here:
    :math:`\min(|s|/\text{size},\ |\text{multiplier}|/\text{scale})` — a tight constraint
    (small slack) or an irrelevant one (small multiplier) passes, one that is neither
    bounds how far the answer may still be from the minimiser.  The multiplier of a bound
    is judged against its variable's dual scale, of a row against its family's largest
    multiplier (floored by :data:`FLOOR` of the largest physical dual scale).  And the
    duality gap :math:`\sum \lambda_i |s_i|` over the objective's own terms
    :math:`\max(|z^\top P z|, |q^\top z|)`, which bounds the objective's relative error.
    ``Pz``: ``qp.P @ z``, if the caller has it.
    """
    vec = _vectors(frame, qp) if vec is None else vec
    bal = frame.balance
    cd = bal.cost * bal.d
    dual_scale, top = dual_scale
    worst, bound_gaps = 0.0, []
    for bound, mult, finite in ((qp.ub, np.maximum(mu, 0.0), vec.ub_fin),
                                (qp.lb, np.maximum(-mu, 0.0), vec.lb_fin)):  # fmt: skip
        fin = finite & (mult > 0)
        if fin.any():
            m_fin = mult[fin]
            dist = np.abs(bound[fin] - z[fin])
            slack = _safe_ratio(dist, sizes[fin])
            rel = cd[fin] * m_fin / dual_scale[fin]  # mult > 0: its scale is > 0
            worst = max(worst, float(np.minimum(slack, rel).max()))
            bound_gaps.append(float((m_fin * dist).sum()))
    n_eq = row_val.size - lam.size
    gap = 0.0
    if lam.size:
        fin = vec.h_fin_mask & (lam != 0)
        if fin.any():
            lam_b = bal.cost * np.abs(lam) / bal.f
            fam = _group_max(lam_b, frame.row_grouping)
            scale = np.maximum(fam, FLOOR * top)[frame.row_group]
            slack = _safe_ratio(np.abs(row_val[n_eq:][fin]), row_size[n_eq:][fin])
            worst = max(worst, float(np.minimum(slack, lam_b[fin] / scale[fin]).max()))
            gap += float(np.abs(lam[fin] * row_val[n_eq:][fin]).sum())
    for part in bound_gaps:  # after the rows' part, upper bounds before lower ones
        gap += part
    # the duality gap against the objective's own terms: what bounds the objective's error
    terms = max(abs(float(z @ (qp.P @ z if Pz is None else Pz))), abs(float(qp.q @ z)))
    return max(worst, _ratio(gap, terms))


def _safe_ratio(res: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``res / scale`` elementwise: 0 where ``res`` is 0, infinite over a zero scale."""
    out = np.where(res > 0, np.inf, 0.0)
    np.divide(res, scale, out=out, where=scale > 0)
    return out


def _ratio(residual: float, scale: float) -> float:
    """``residual / scale``; 0 for an exact zero, infinite over a zero scale."""
    if residual == 0.0:
        return 0.0
    return residual / scale if scale > 0.0 else float(np.inf)


def active_sets(qp: Any, b: np.ndarray, sol: Any) -> tuple[np.ndarray, ...]:
    """Inequality rows, upper bounds and lower bounds that an answer holds active.

    Active: the slack relative to its size is below the multiplier relative to its scale
    (the measures of :func:`_complementarity`), or the slack is zero.
    """
    frame = qp_frame(qp)
    z, lam, mu = sol.z, sol.lam, sol.mu
    sizes = _primal_sizes(frame, qp, b, z)
    _, row_val, row_size = _primal(frame, qp, b, z, sizes)
    _, (scale, top) = _dual(frame, qp, z, sol.y, lam, mu, sizes)
    bal = frame.balance
    cd = bal.cost * bal.d
    with np.errstate(invalid="ignore", divide="ignore"):
        up_s = np.abs(qp.ub - z) / sizes
        lo_s = np.abs(z - qp.lb) / sizes
        up = np.isfinite(qp.ub) & ((up_s < cd * np.maximum(mu, 0.0) / scale) | (up_s == 0))
        lo = np.isfinite(qp.lb) & ((lo_s < cd * np.maximum(-mu, 0.0) / scale) | (lo_s == 0))
        lo &= ~up
        rows = np.zeros(lam.size, dtype=bool)
        if lam.size:
            n_eq = b.size
            lam_b = bal.cost * np.abs(lam) / bal.f
            fam = _group_max(lam_b, frame.row_grouping)
            fam_scale = np.maximum(fam, FLOOR * top)[frame.row_group]
            slack = np.abs(row_val[n_eq:]) / row_size[n_eq:]
            rows = np.isfinite(qp.h) & (slack < lam_b / fam_scale) & (lam > 0)
    return np.flatnonzero(rows), np.flatnonzero(up), np.flatnonzero(lo)


def _onto_bounds(qp: Any, z: np.ndarray, tol: float) -> np.ndarray:
    """``z`` with bound violations up to ``tol`` (relative to the unit group) clipped.

    An interior-point or first-order backend stops a tolerance away from the bounds it
    meets; the certificate judges the clipped point.  Larger violations are kept, for the
    certificate to see.
    """
    with np.errstate(invalid="ignore"):
        low, high = z < qp.lb, z > qp.ub
    if not (low.any() or high.any()):
        return z
    if not np.isfinite(z).all():
        return z
    sizes = _primal_sizes(qp_frame(qp), qp, np.zeros(qp.A.shape[0]), z)
    with np.errstate(invalid="ignore"):
        low &= (qp.lb - z) <= tol * sizes
        high &= (z - qp.ub) <= tol * sizes
    if not (low.any() or high.any()):
        return z
    z = z.copy()
    z[low], z[high] = qp.lb[low], qp.ub[high]
    return z


def certify(qp: Any, b: np.ndarray, sol: Any, tol: float) -> Any:
    r"""Demote an "optimal" answer whose KKT conditions do not hold to ``tol``.

    The answer's point, clipped onto bounds it misses by rounding (:func:`_onto_bounds`),
    and its multipliers are judged by :func:`kkt_residuals` on the tree QP ``qp`` with
    right-hand side ``b`` as stated (whatever scaling or elimination the backend saw).
    A demoted answer gets status ``"inaccurate"`` with the residuals in its
    ``solver_status``: a plan called optimal satisfies the full KKT conditions.
    """
    if sol.status != "optimal":
        return sol
    if hasattr(sol, "certified"):  # a condensed or reduced answer: its own rows first
        sol = sol.certified(tol)
        if sol.status != "optimal":
            return sol
    if hasattr(sol, "kkt_view"):  # a reduced answer: the tree QP's KKT, in reduced form
        view, frame = sol.kkt_view()
        res = residuals_in(frame, view, sol.b_eq, sol.v, sol.y_v, sol.lam_g, sol.mu_v)
        if res.holds(tol):
            return sol
        return replace(sol, status="inaccurate",
                       solver_status=f"{sol.solver_status}; {res.describe(tol)}")  # fmt: skip
    z = sol.z
    clipped = _onto_bounds(qp, z, tol)
    res = kkt_residuals(qp, b, clipped, sol.y, sol.lam, sol.mu)
    if res.holds(tol):
        if clipped is z:
            return sol
        return replace(sol, z=clipped) if not hasattr(sol, "certified") else sol
    detail = res.describe(tol)
    return replace(sol, status="inaccurate", solver_status=f"{sol.solver_status}; {detail}")


#: States growing by more than 2**GROWTH_LIMIT over the horizon make an infeasibility
#: verdict of the sparse formulation meaningless at double precision.
GROWTH_LIMIT = 40.0

#: Largest relative residual of a PIQP infeasibility certificate that is accepted
#: (PIQP's own threshold, ``eps_primal_inf``, is 1e-4).
CERTIFICATE_TOL = 1e-6


def farkas_residual(qp: Any, b: np.ndarray, sol: Any) -> tuple[float, float]:
    r"""Relative residual and margin of an infeasibility certificate :math:`(y, \lambda, \mu)`.

    A certificate has :math:`A^\top y + G^\top \lambda + \mu = 0` and
    :math:`-b^\top y - h^\top \lambda - \sum \mu^+ ub + \sum \mu^- lb > 0` (both relative
    to the largest multiplier).
    """
    y, lam, mu = sol.y, sol.lam, sol.mu
    size = max(np.abs(v).max(initial=0.0) for v in (y, lam, mu))
    if not np.isfinite(size) or size == 0.0:
        return np.inf, -np.inf
    # a multiplier on an infinite bound cannot belong to a certificate: dropped, its size
    # then shows in the residual
    up = np.where(np.isfinite(qp.ub), np.maximum(mu, 0.0), 0.0)
    lo = np.where(np.isfinite(qp.lb), np.maximum(-mu, 0.0), 0.0)
    res = qp.A.T @ y + (up - lo) + (qp.G.T @ lam if qp.h.size else 0.0)
    bound_terms = up @ np.where(up > 0, qp.ub, 0.0) - lo @ np.where(lo > 0, qp.lb, 0.0)
    margin = -(b @ y) - (qp.h @ lam if qp.h.size else 0.0) - bound_terms
    return float(np.abs(res).max(initial=0.0) / size), float(margin / size)


def check_infeasibility(qp: Any, b: np.ndarray, sol: Any, solver: str, resolve: Any) -> Any:
    """Demote an infeasibility verdict that cannot be trusted to ``"failed"``.

    ``resolve(settings)`` solves the QP again with PIQP and the given settings.  Another
    backend's verdict is PIQP's to confirm: its own multipliers follow other conventions,
    so the QP is solved by PIQP, whose optimal answer is returned if it finds one.

    Two cases: the states grow by more than ``2**GROWTH_LIMIT`` over the horizon (the QP is
    then numerically indistinguishable from an infeasible one), or PIQP's certificate does
    not hold to :data:`CERTIFICATE_TOL`, also after iterating on with PIQP's infeasibility
    tolerances at 1e-10.  A failure to converge is never reported as
    infeasibility.
    """
    growth = state_growth(qp)
    if growth > GROWTH_LIMIT:
        note = (
            f"infeasibility not certifiable: the predicted states grow by 2^{growth:.0f} over "
            "the horizon — shorten it, pre-stabilise the prediction model, or scale the plant"
        )
        return replace(sol, status="failed", solver_status=f"{sol.solver_status}; {note}")
    if solver != "piqp":  # another backend's verdict: PIQP's checked certificate decides
        again = resolve({})
        if again.status != "infeasible":
            note = f"{solver}'s infeasibility not confirmed by PIQP ({again.status})"
            if again.status == "optimal":  # certified by the caller like any answer
                return replace(again, solver_status=f"{sol.solver_status}; {note}")
            return replace(sol, status="failed", solver_status=f"{sol.solver_status}; {note}")
        sol = again
    residual, margin = farkas_residual(qp, b, sol)
    if residual <= CERTIFICATE_TOL and margin > 0:
        return sol
    # PIQP stops at a loose certificate: iterate on with a tight one before judging
    tight = {"eps_primal_inf": 1e-10, "eps_dual_inf": 1e-10, "max_iter": 500}
    again = resolve(tight)
    residual, margin = farkas_residual(qp, b, again)
    if again.status == "infeasible" and residual <= CERTIFICATE_TOL and margin > 0:
        return replace(again, solve_time=sol.solve_time + again.solve_time)
    note = f"infeasibility certificate not confirmed (residual {residual:.2g}, margin {margin:.2g})"
    return replace(sol, status="failed", solver_status=f"{sol.solver_status}; {note}")


def recession_residual(qp: Any, direction: np.ndarray) -> tuple[float, float]:
    r"""Residual and margin of a direction of recession :math:`d` (balanced units).

    A convex QP that has a feasible point is unbounded exactly when some :math:`d` has
    :math:`Pd = 0`, :math:`Ad = 0`, :math:`Gd \le 0`, :math:`d_j \ge 0` where
    :math:`lb_j` is finite, :math:`d_j \le 0` where :math:`ub_j` is finite, and
    :math:`q^\top d < 0`.  Returns the largest violation of the first five, relative to the
    size of their terms, and the margin :math:`-\tilde q^\top \tilde d / (\|\tilde q\|_\infty
    \|\tilde d\|_1)` (positive for a descent direction), with :math:`\tilde d = D^{-1}d`.
    """
    frame = qp_frame(qp)
    bal = frame.balance
    if not np.isfinite(direction).all():
        return np.inf, -np.inf
    d_scaled = direction / bal.d
    size = float(np.abs(d_scaled).sum())
    if size == 0.0:
        return np.inf, -np.inf
    ad = np.abs(direction)
    row_f = np.concatenate([bal.e, bal.f])
    rows = np.concatenate([qp.A @ direction, qp.G @ direction])
    n_eq = qp.A.shape[0]
    viol = np.abs(rows)
    viol[n_eq:] = np.maximum(rows[n_eq:], 0.0)
    row_size = _inf_norm(row_f * frame.row_products(frame.A_abs, frame.G_abs, ad))
    cd = bal.cost * bal.d
    hess = _inf_norm(cd * (qp.P @ direction))
    hess_size = _inf_norm(cd * (frame.P_abs @ ad))
    sign = np.maximum(np.where(np.isfinite(qp.lb), -d_scaled, 0.0), 0.0)
    sign = np.maximum(sign, np.where(np.isfinite(qp.ub), d_scaled, 0.0))
    scale = float(np.abs(d_scaled).max())
    residual = max(
        _ratio(_inf_norm(row_f * viol), max(row_size, scale)),
        _ratio(hess, max(hess_size, scale) if bal.has_hessian else 1.0),
        _ratio(_inf_norm(sign), scale),
    )
    q_scaled = cd * qp.q
    q_size = _inf_norm(q_scaled)
    margin = -float(q_scaled @ d_scaled) / (q_size * size) if q_size > 0 else -np.inf
    return residual, margin


def check_unboundedness(qp: Any, b: np.ndarray, sol: Any, direction: Any, point: Any) -> Any:
    """Keep an unboundedness verdict only with a checked certificate, else ``"failed"``.

    ``direction()`` returns a candidate direction of recession (an independent LP over the
    recession cone, :func:`msmpc.solvers.certified.recession_direction`), ``point()`` a solution of
    the constraints alone (or raises :class:`~msmpc.errors.InfeasibleError`).  The verdict
    stands when the direction passes :func:`recession_residual` to
    :data:`CERTIFICATE_TOL` with a positive margin and a feasible point exists; an
    infeasibility found on the way is returned as such (already checked).
    """
    residual, margin = recession_residual(qp, direction())
    if residual <= CERTIFICATE_TOL and margin > CERTIFICATE_TOL:
        feasible = point()
        if feasible.status == "optimal":
            return sol
        if feasible.status == "infeasible":
            return replace(feasible, solve_time=sol.solve_time + feasible.solve_time)
        note = f"unboundedness not confirmed: no feasible point found ({feasible.status})"
    else:
        note = (
            f"unboundedness not confirmed: no direction of recession (residual "
            f"{residual:.2g}, margin {margin:.2g})"
        )
    return replace(sol, status="failed", solver_status=f"{sol.solver_status}; {note}")
