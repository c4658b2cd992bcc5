r"""OLMC stochastic-in-expectation UCCD (paper Eq. SE-UCCD) with MCS or gPC propagation.

For a design :math:`\mu_k` every sample / quadrature node :math:`z` defines a realisation
:math:`k = \mu_k + \sigma_k z_1`, :math:`J = \mu_J + \sigma_J z_2`,
:math:`\xi_{2,0} = \mu_{\xi} + \sigma_{\xi} z_3` and one inner LP

.. math::  \max_u\ \xi_1(t_f)\ \text{s.t.}\ \text{TR dynamics},\ |u|\le 1,\
           \xi_2(t_f) = 0,\ \mu_k\,\xi_1(t_f) \le u_{max}

(the stationary condition uses the mean :math:`\mu_k`).  The outer loop maximises the estimated
mean :math:`\mathbb E[\xi_1(t_f)]` over :math:`\mu_k \ge k_s\sigma_k`.

Inner LPs are solved in batches: the samples of a batch are stacked trapezoidal systems whose
states :func:`msmpc.problem.stacked_terminal_map` eliminates in one vectorised pass, leaving
per sample an LP in the ``nt`` controls with two rows; a warm-started HiGHS model
(``highspy``, extra ``highs``) or, without it, PIQP's dense solver solves them, and the outer
search's objective-only evaluations use their exact closed form (:func:`solve_two_row_lps`).
Batches go to any :class:`concurrent.futures.Executor` (processes, a Dask cluster) and come
back in order, so the result does not depend on where it ran.  A failed sample is counted
and reported, never dropped: the design's objective is then ``-inf``.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import msmpc
from msmpc.executors import ordered_map
from msmpc.problem.prediction import stacked_terminal_map

from .outer import OuterResult, evaluate_fixed, maximize_scalar
from .propagation import (
    IndependentInputs,
    Normal,
    PolynomialChaos,
    mc_estimate,
    sample,
    tensor_grid,
)
from .sasa import SASAPlant, SASAUncertainty

__all__ = [
    "SAMPLINGS",
    "SEEvaluation",
    "SEObjective",
    "SEResult",
    "SampleSolutions",
    "olmc_se",
    "se_nodes",
    "solve_samples",
    "solve_two_row_lps",
]

SAMPLINGS = ("independent", "sobol", "lhs", "paper-correlated")


def _has_highs() -> bool:
    try:
        import highspy  # noqa: F401
    except ImportError:
        return False
    return True


def _new_highs():
    """Create a silent HiGHS instance (its one-off C++ banner goes to stderr, not stdout)."""
    import highspy

    from msmpc.io import suppress_stdout

    with suppress_stdout():  # the banner is printed by the constructor
        hs = highspy.Highs()
    hs.silent()
    return hs


def _tr_matrices(k: np.ndarray, J: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Discretise many SASA plants at once by the trapezoidal rule.

    The formula of :meth:`msmpc.LinearSystem.discretize`; returns ``A_d`` (n, 2, 2) and
    ``B_d = B_next`` (n, 2, 1).
    """
    n = k.size
    A = np.zeros((n, 2, 2))
    A[:, 0, 1] = 1.0
    A[:, 1, 0] = -k / J
    B = np.zeros((n, 2, 1))
    B[:, 1, 0] = 1.0 / J
    eye = np.eye(2)
    M = eye - 0.5 * h * A
    return np.linalg.solve(M, eye + 0.5 * h * A), np.linalg.solve(M, 0.5 * h * B)


@dataclass(frozen=True, eq=False)
class SampleSolutions:
    """Inner-LP results of a batch of realisations."""

    objective: np.ndarray
    t_switch: np.ndarray
    ok: np.ndarray
    u: np.ndarray | None = None
    x: np.ndarray | None = None


def _switch_times(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Vectorised first + to − crossing of each row of ``u`` (NaN when there is none)."""
    cross = (u[:, :-1] > 0) & (u[:, 1:] <= 0)
    has = cross.any(axis=1)
    i = np.argmax(cross, axis=1)
    rows = np.arange(u.shape[0])
    u0, u1 = u[rows, i], u[rows, i + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        ts = t[i] + (t[i + 1] - t[i]) * u0 / (u0 - u1)
    return np.where(has, ts, np.nan)


def _box_equality_max(g: np.ndarray, a: np.ndarray, beta: np.ndarray, U: float):
    r"""Row-wise :math:`\max g^\top u` s.t. :math:`a^\top u = \beta`, :math:`|u| \le U`.

    Through the one-dimensional dual :math:`\min_\lambda D(\lambda) = U \sum_j |g_j -
    \lambda a_j| + \lambda \beta`, convex and piecewise linear with breakpoints
    :math:`\lambda_j = g_j / a_j` at which its slope rises by :math:`2U|a_j|` from
    :math:`\beta - U\sum_j |a_j|`: the minimiser :math:`\lambda^*` is the first sorted
    breakpoint where the slope turns non-negative.  The primal optimum is
    :math:`u_j = U \operatorname{sign}(g_j - \lambda^* a_j)` off the tie set
    :math:`T = \{j : g_j = \lambda^* a_j\}` and, on it, the share of the remaining
    :math:`a^\top u = \beta` (:math:`g_T = \lambda^* a_T`, so the objective does not depend
    on how it is shared).  Vectorised over rows (sorting).

    Returns ``(value, u, feasible)``; infeasible rows (:math:`|\beta| > U \sum |a_j|`) have
    value ``-inf``.
    """
    n = g.shape[0]
    absa = np.abs(a)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(absa > 0, g / np.where(absa > 0, a, 1.0), np.inf)
    order = np.argsort(lam, axis=1)
    rows = np.arange(n)[:, None]
    slope = (
        beta[:, None]
        - U * absa.sum(axis=1, keepdims=True)
        + np.cumsum(2.0 * U * absa[rows, order], axis=1)
    )
    scale = U * absa.sum(axis=1)
    feasible = np.abs(beta) <= scale * (1.0 + 1e-12) + 1e-300
    first = np.argmax(slope >= -1e-14 * scale[:, None], axis=1)
    lam_star = lam[np.arange(n), order[np.arange(n), first]]
    lam_star = np.where(np.isfinite(lam_star), lam_star, 0.0)
    resid = g - lam_star[:, None] * a
    tie = np.abs(resid) <= 1e-13 * (np.abs(g) + np.abs(lam_star[:, None] * a) + 1e-300)
    u = U * np.sign(resid)
    u[tie] = 0.0
    need = beta - np.einsum("ij,ij->i", a, u)  # what the tie set must produce
    cap = U * np.where(tie, absa, 0.0).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.clip(np.where(cap > 0, np.abs(need) / cap, 0.0), 0.0, 1.0)
    u = np.where(tie, U * np.sign(a) * (np.sign(need) * theta)[:, None], u)
    value = np.einsum("ij,ij->i", g, u)
    return np.where(feasible, value, -np.inf), u, feasible


def solve_two_row_lps(g, a, beta, gamma, U: float):
    r"""Row-wise exact solution of the SE inner LP in its eliminated form.

    .. math::  \max_u\ g^\top u \ \text{s.t.}\ a^\top u = \beta,\ g^\top u \le
               \gamma,\ |u| \le U.

    Without the inequality the optimum is :func:`_box_equality_max`'s :math:`v_{max}`; the
    values :math:`g^\top u` over the (convex) equality-and-box set fill
    :math:`[v_{min}, v_{max}]`, so the LP's optimum is :math:`\min(v_{max}, \gamma)`, and it
    is infeasible when :math:`\gamma < v_{min}`.  When :math:`\gamma` binds, the returned
    plan is the convex combination of the two extreme plans with value :math:`\gamma` (the
    optimal plan is then not unique).  Returns ``(value, u, ok)``.
    """
    v_max, u_max, ok_max = _box_equality_max(g, a, beta, U)
    v_neg, u_min, _ = _box_equality_max(-g, a, beta, U)
    v_min = np.where(ok_max, -v_neg, 0.0)  # infeasible rows: any finite value, masked below
    tol = 1e-12 * (np.abs(gamma) + np.abs(v_min) + 1.0)
    ok = ok_max & (gamma >= v_min - tol)
    binds = ok & (v_max > gamma)
    v_max_ok = np.where(ok_max, v_max, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.clip(np.where(v_max_ok > v_min, (gamma - v_min) / (v_max_ok - v_min), 1.0), 0, 1)
    u = np.where(binds[:, None], theta[:, None] * u_max + (1 - theta[:, None]) * u_min, u_max)
    value = np.where(binds, gamma, v_max)
    return np.where(ok, value, -np.inf), u, ok


def solve_samples(task: tuple[Any, ...]) -> SampleSolutions:
    """Solve the inner LPs of one batch (a pure function: safe to run in any worker).

    ``task = (mu_k, k, J, xi20, nt, u_max, backend, trajectories)``; ``backend`` is
    ``"highs"``, ``"piqp-dense"`` or ``"dual"`` (:func:`solve_two_row_lps`, exact and
    vectorised, for objective-only evaluations).
    """
    mu_k, k, J, xi20, nt, u_max, backend, trajectories = task
    k, J, xi20 = (np.asarray(a, dtype=float) for a in (k, J, xi20))
    n = k.size
    N = nt - 1
    h = 1.0 / N
    Ad, Bd = _tr_matrices(k, J, h)
    Phi, Gamma = stacked_terminal_map(Ad, Bd, Bd, horizon=N)  # x_N = Phi x0 + Gamma u
    x0 = np.column_stack([np.zeros(n), xi20])
    free = np.einsum("sij,sj->si", Phi, x0)
    nc = Gamma.shape[2]
    obj = np.full(n, np.nan)
    u_all = np.full((n, nc), np.nan)
    ok = np.zeros(n, dtype=bool)
    ub1 = u_max / mu_k
    if backend == "dual":
        value, u, ok = solve_two_row_lps(
            Gamma[:, 0], Gamma[:, 1], -free[:, 1], ub1 - free[:, 0], u_max
        )
        obj = np.where(ok, value + free[:, 0], np.nan)
        u_all = np.where(ok[:, None], u, np.nan)
    elif backend == "highs":
        obj, u_all, ok = _highs_lps(Gamma, free, ub1, u_max)
    else:  # PIQP dense solver with update()
        obj, u_all, ok = _piqp_dense_lps(Gamma, free, ub1, u_max)
    ts = _switch_times(np.linspace(0.0, 1.0, nt), u_all)
    x = _trajectories(Ad, Bd, x0, u_all, nt) if trajectories else None
    return SampleSolutions(obj, ts, ok, u_all if trajectories else None, x)


def _highs_lps(Gamma, free, ub1, u_max):
    """Solve the inner LPs by HiGHS, warm-started from one sample to the next; (obj, u, ok)."""
    n, nc = Gamma.shape[0], Gamma.shape[2]
    obj = np.full(n, np.nan)
    u_all = np.full((n, nc), np.nan)
    ok = np.zeros(n, dtype=bool)
    import highspy

    hs = _new_highs()
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = nc, 2
    lp.col_cost_ = -Gamma[0, 0]
    lp.col_lower_, lp.col_upper_ = -u_max * np.ones(nc), u_max * np.ones(nc)
    lp.row_lower_ = np.array([-free[0, 1], -np.inf])
    lp.row_upper_ = np.array([-free[0, 1], ub1 - free[0, 0]])
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.array([0, nc, 2 * nc], dtype=np.int32)
    cols = np.arange(nc, dtype=np.int32)
    lp.a_matrix_.index_ = np.tile(cols, 2)
    lp.a_matrix_.value_ = np.concatenate([Gamma[0, 1], Gamma[0, 0]])
    hs.passModel(lp)
    optimal = highspy.HighsModelStatus.kOptimal
    rows = np.array([0, 1], dtype=np.int32)
    starts = np.array([0, nc], dtype=np.int32)
    index = np.tile(cols, 2)
    for i in range(n):
        if i > 0:  # warm start: same model, new data
            hs.changeColsCost(nc, cols, -Gamma[i, 0])
            hs.deleteRows(2, rows)
            hs.addRows(
                2,
                np.array([-free[i, 1], -np.inf]),
                np.array([-free[i, 1], ub1 - free[i, 0]]),
                2 * nc,
                starts,
                index,
                np.concatenate([Gamma[i, 1], Gamma[i, 0]]),
            )
        hs.run()
        if hs.getModelStatus() == optimal:
            u = np.asarray(hs.getSolution().col_value)
            u_all[i] = u
            obj[i] = Gamma[i, 0] @ u + free[i, 0]
            ok[i] = True
    return obj, u_all, ok


def _piqp_dense_lps(Gamma, free, ub1, u_max):
    """Solve the inner LPs by PIQP's dense solver, set up once and updated; (obj, u, ok)."""
    n, nc = Gamma.shape[0], Gamma.shape[2]
    obj = np.full(n, np.nan)
    u_all = np.full((n, nc), np.nan)
    ok = np.zeros(n, dtype=bool)
    import piqp

    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    for i in range(n):
        data = dict(
            c=-Gamma[i, 0],
            A=Gamma[i, 1:2],
            b=np.array([-free[i, 1]]),
            G=Gamma[i, 0:1],
            h_u=np.array([ub1 - free[i, 0]]),
        )
        if i == 0:
            solver.setup(
                np.zeros((nc, nc)),
                data["c"],
                data["A"],
                data["b"],
                data["G"],
                np.array([-np.inf]),
                data["h_u"],
                -u_max * np.ones(nc),
                u_max * np.ones(nc),
            )
        else:
            solver.update(**data)
        status = solver.solve()
        if status.name == "PIQP_SOLVED":
            u = np.asarray(solver.result.x)
            u_all[i] = u
            obj[i] = Gamma[i, 0] @ u + free[i, 0]
            ok[i] = True
    return obj, u_all, ok


def _trajectories(Ad, Bd, x0, u_all, nt: int) -> np.ndarray:
    """States (n, nt, 2) of every sample under its inputs (trapezoidal hold)."""
    n, N = x0.shape[0], nt - 1
    x = np.zeros((n, nt, 2))
    x[:, 0] = x0
    for kk in range(N):
        x[:, kk + 1] = np.einsum("sij,sj->si", Ad, x[:, kk]) + Bd[:, :, 0] * (
            u_all[:, kk, None] + u_all[:, kk + 1, None]
        )
    return x


def se_nodes(
    method: str,
    *,
    n_samples: int = 10_000,
    sampling: str = "independent",
    seed: int = 0,
    q: int = 10,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Return standard points z (n, 3) and, for gPC, the quadrature weights.

    ``method="mcs"`` with ``sampling`` in :data:`SAMPLINGS`: ``"independent"`` (default,
    i.i.d. normal per input), ``"sobol"``/``"lhs"`` (QMC), or ``"paper-correlated"`` — one
    normal stream drives all three inputs (``z1 = z2 = z3``), which is what the paper's public
    code does and what its MCS row is reproduced with.  ``method="gpc"``: the tensor
    Gauss–Hermite grid with ``q`` nodes per input.
    """
    std = IndependentInputs((Normal(0.0, 1.0),) * 3)
    if method == "gpc":
        z, _, w = tensor_grid(std, q)
        return z, w
    if method != "mcs":
        raise msmpc.ValidationError(f"method must be 'mcs' or 'gpc', got {method!r}")
    if sampling not in SAMPLINGS:
        raise msmpc.ValidationError(f"sampling must be one of {SAMPLINGS}, got {sampling!r}")
    if sampling == "paper-correlated":
        z1 = np.random.default_rng(seed).standard_normal(n_samples)
        return np.column_stack([z1, z1, z1]), None
    kind = {"independent": "random", "sobol": "sobol", "lhs": "lhs"}[sampling]
    z, _ = sample(std, n_samples, method=kind, seed=seed)
    return z, None


@dataclass(frozen=True, eq=False)
class SEEvaluation:
    """Propagated statistics of one design."""

    mu_k: float
    mean: float
    std: float
    mean_se: float | None
    t_switch_mean: float
    n_failed: int
    solutions: SampleSolutions | None = None


class SEObjective:
    r""":math:`\mu_k \mapsto` estimated :math:`\mathbb E[\xi_1(t_f)]` on fixed nodes.

    The same standard points are used for every design (common random numbers), so the
    estimate is a smooth deterministic function of :math:`\mu_k` the outer loop can refine.
    """

    def __init__(
        self,
        z: np.ndarray,
        weights: np.ndarray | None,
        *,
        uncertainty: SASAUncertainty | None = None,
        nt: int = 100,
        plant: SASAPlant | None = None,
        executor: Executor | None = None,
        batch_size: int = 500,
        backend: str = "auto",
        search: str = "dual",
    ) -> None:
        if search not in ("dual", "backend"):
            raise msmpc.ValidationError(f"search must be 'dual' or 'backend', got {search!r}")
        self.search = search
        if backend == "auto":
            backend = "highs" if _has_highs() else "piqp-dense"
        if backend not in ("highs", "piqp-dense"):
            raise msmpc.ValidationError(
                f"backend must be 'auto', 'highs' or 'piqp-dense', got {backend!r}"
            )
        if batch_size < 1:
            raise msmpc.ValidationError(f"batch_size must be >= 1, got {batch_size}")
        self.z = np.asarray(z, dtype=float)
        self.weights = weights
        self.unc = uncertainty or SASAUncertainty()
        self.nt = nt
        self.plant = plant or SASAPlant()
        self.executor = executor
        self.batch_size = batch_size
        self.backend = backend
        self.n_evaluations = 0

    def realisations(self, mu_k: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k, J, ξ2,0) of every node for design ``mu_k``."""
        u = self.unc
        return (
            mu_k + u.sigma_k * self.z[:, 0],
            u.mu_J + u.sigma_J * self.z[:, 1],
            u.mu_xi20 + u.sigma_xi20 * self.z[:, 2],
        )

    def solve(self, mu_k: float, trajectories: bool = False) -> SampleSolutions:
        """Inner LPs of every node, batched over the executor, results in node order.

        With ``trajectories`` (the reported evaluation) the LPs go to ``backend``; the
        objective-only evaluations of the outer search use the exact closed form
        :func:`solve_two_row_lps` when ``search="dual"`` (the same optimal values; the
        plans may differ only where the terminal bound makes them non-unique).
        """
        k, J, xi = self.realisations(mu_k)
        n = k.size
        tasks = [
            (
                float(mu_k),
                k[a : a + self.batch_size],
                J[a : a + self.batch_size],
                xi[a : a + self.batch_size],
                self.nt,
                self.plant.u_max,
                self.backend if trajectories or self.search == "backend" else "dual",
                trajectories,
            )
            for a in range(0, n, self.batch_size)
        ]
        parts = ordered_map(solve_samples, tasks, self.executor)

        def cat(name: str) -> np.ndarray | None:
            first = getattr(parts[0], name)
            return None if first is None else np.concatenate([getattr(p, name) for p in parts])

        return SampleSolutions(cat("objective"), cat("t_switch"), cat("ok"), cat("u"), cat("x"))

    def evaluate(self, mu_k: float, keep: bool = False) -> SEEvaluation:
        """Statistics of ξ1(tf) at ``mu_k`` (mean, std, its standard error for MCS)."""
        sol = self.solve(mu_k, trajectories=keep)
        self.n_evaluations += 1
        n_failed = int(np.sum(~sol.ok))
        if n_failed:
            return SEEvaluation(
                float(mu_k), -math.inf, math.nan, None, math.nan, n_failed, sol if keep else None
            )
        if self.weights is None:
            est = mc_estimate(sol.objective)
            mean, std, se = float(est.mean), float(est.std), float(est.mean_se)
            ts = float(np.nanmean(sol.t_switch))
        else:
            w = self.weights
            mean = float(w @ sol.objective)
            std = float(np.sqrt(max(w @ (sol.objective - mean) ** 2, 0.0)))
            se = None
            ts = float(np.nansum(w * sol.t_switch) / np.sum(w[np.isfinite(sol.t_switch)]))
        return SEEvaluation(float(mu_k), mean, std, se, ts, 0, sol if keep else None)

    def __call__(self, mu_k: float) -> float:
        """Estimated mean objective (``-inf`` if any sample failed)."""
        return self.evaluate(mu_k).mean


@dataclass(frozen=True, eq=False)
class SEResult:
    """OLMC-SE design and its statistics."""

    method: str
    mu_k: float
    evaluation: SEEvaluation
    outer: OuterResult
    n_nodes: int
    settings: dict[str, Any] = field(default_factory=dict)


def olmc_se(
    method: str = "mcs",
    *,
    n_samples: int = 10_000,
    sampling: str = "independent",
    seed: int = 0,
    q: int = 10,
    degree: int = 8,
    mu_k: float | None = None,
    nt: int = 100,
    executor: Executor | None = None,
    batch_size: int = 500,
    backend: str = "auto",
    xatol: float = 1e-4,
    bounds: tuple[float, float] = (0.6, 6.0),
    progress: bool = False,
    uncertainty: SASAUncertainty | None = None,
    search: str = "dual",
) -> SEResult:
    """Solve OLMC-SE-UCCD with Monte Carlo (``"mcs"``) or polynomial chaos (``"gpc"``).

    For gPC the mean is the chaos coefficient :math:`c_0` of ``degree`` (tensor truncation,
    as the paper: :math:`r_i = 8`, :math:`M = 9^3`) fitted on a ``q``-node tensor grid
    (:math:`Q = 10^3`); with Gauss quadrature this equals the quadrature mean.
    ``search="dual"`` (default) evaluates the outer search's designs with the exact closed
    form of the inner LPs (:func:`solve_two_row_lps`); the design found is then evaluated
    once more with ``backend``, which gives every reported number (``"backend"`` searches
    with it too).
    """
    t0 = time.perf_counter()
    z, w = se_nodes(method, n_samples=n_samples, sampling=sampling, seed=seed, q=q)
    obj = SEObjective(z, w, uncertainty=uncertainty, nt=nt, executor=executor,
                      batch_size=batch_size, backend=backend, search=search)  # fmt: skip
    if mu_k is None:
        outer = maximize_scalar(obj, bounds[0] + 1e-9, bounds[1], n_scan=12, xatol=xatol,
                                label=f"olmc-se-{method}", progress=progress)  # fmt: skip
        best = outer.x
    else:
        best = float(mu_k)
        outer = evaluate_fixed(obj, best)
    ev = obj.evaluate(best, keep=True)
    if method == "gpc" and ev.solutions is not None and ev.n_failed == 0:
        pce = PolynomialChaos(IndependentInputs((Normal(0.0, 1.0),) * 3), degree, "tensor")
        pce.fit(z, w, ev.solutions.objective)
        ev = SEEvaluation(ev.mu_k, float(pce.mean), float(np.sqrt(pce.var)), None,
                          ev.t_switch_mean, 0, ev.solutions)  # fmt: skip
    settings = {
        "method": method,
        "n_nodes": int(z.shape[0]),
        "sampling": sampling if method == "mcs" else "gauss-hermite tensor grid",
        "seed": seed if method == "mcs" else None,
        "q": q if method == "gpc" else None,
        "degree": degree if method == "gpc" else None,
        "backend": obj.backend,
        "search": search,
        "batch_size": batch_size,
        "time_s": time.perf_counter() - t0,
    }
    return SEResult(method, float(best), ev, outer, int(z.shape[0]), settings)
