r"""The paper's formulations of the SASA co-design problem, on msmpc.

* :func:`deterministic_ccd` — :math:`\max_{\mu_k} \xi_1^*(t_f; k=\mu_k, J=1, \xi_{2,0}=0)`
  (nested: an inner LP per candidate, :class:`~uccd.inner.InnerLP`).
* :func:`continuous_ccd_optimum` — the same problem in continuous time from the bang-bang
  optimality conditions (convergence check of the transcription).
* :func:`olmc_wcr` — OLMC worst-case robust: the nested CCD at each vertex of the crisp box
  (paper), and the true max–min design :math:`\max_{\mu_k}\min_v \xi_{1,v}^*(t_f)`.
* :class:`MSCEvaluator` / :func:`msc_wcr` — multi-stage control: shrinking-horizon
  tree MPC over the four (k, J) vertex plants on the nominal true plant, outer loop over the
  whole closed-loop simulation.
* :func:`olsc_wcr` — open-loop single control (robust_horizon="full") over all vertices with
  the relaxed terminal velocity :math:`|\xi_2(t_f)| \le 0.3`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize

import msmpc

from .inner import InnerLP, InnerSolution
from .outer import Lattice, OuterResult, evaluate_fixed, maximize_scalar
from .perturbation import current as current_perturbation
from .sasa import SASAPlant, SASAUncertainty, sasa_system

__all__ = [
    "CCDResult",
    "MSCEvaluation",
    "MSCEvaluator",
    "MSCWCRResult",
    "OLMCWCRResult",
    "OLSCWCRResult",
    "continuous_ccd_optimum",
    "deterministic_ccd",
    "inner_solve_options",
    "msc_wcr",
    "msc_wcr_problem",
    "olmc_wcr",
    "olsc_wcr",
    "olsc_wcr_problem",
]

MU_K_UPPER = 30.0  # upper end of the design interval searched for mu_k (open-loop studies)
TIE_TOLERANCE = 1e-6  # vertices whose optima differ by less are tied (solver tolerance ~1e-8)


@dataclass(frozen=True, eq=False)
class CCDResult:
    """Deterministic CCD optimum."""

    objective: float
    mu_k: float
    t_switch: float
    t_switch_grid: float
    solution: InnerSolution
    outer: OuterResult


def _grid_switch(sol: InnerSolution) -> float:
    """First grid time with u <= 0 (the paper's reading of the switching time)."""
    idx = np.flatnonzero(sol.u.ravel() <= 0)
    return float(sol.t[idx[0]]) if idx.size else float("nan")


def deterministic_ccd(
    nt: int = 100,
    method: str = "trapezoidal",
    *,
    mu_k: float | None = None,
    xatol: float = 1e-8,
    lp: InnerLP | None = None,
    progress: bool = False,
) -> CCDResult:
    """Solve the deterministic CCD (or evaluate it at a fixed ``mu_k``)."""
    lp = lp or InnerLP(nt, method)
    if mu_k is None:
        outer = maximize_scalar(
            lambda m: lp.solve(m).objective,
            0.1,
            12.0,
            n_scan=25,
            xatol=xatol,
            label="ccd",
            progress=progress,
        )
        mu_k = outer.x
    else:
        outer = evaluate_fixed(lambda m: lp.solve(m).objective, mu_k)
    sol = lp.solve(mu_k)
    return CCDResult(sol.objective, float(mu_k), sol.t_switch, _grid_switch(sol), sol, outer)


def continuous_ccd_optimum(J: float = 1.0, tf: float = 1.0, u_max: float = 1.0) -> dict[str, float]:
    r"""Continuous-time CCD optimum from the bang-bang optimality conditions.

    With :math:`y = k\xi_1/u_{max}` the phase point rotates at :math:`\omega=\sqrt{k/J}` about
    :math:`(+1, 0)` while :math:`u = +u_{max}` and about :math:`(-1, 0)` afterwards.  Switching
    at phase angle :math:`\theta` and stopping at :math:`t_f` requires
    :math:`\omega t_f = \theta + \operatorname{atan2}(\sin\theta, 2 - \cos\theta)`, and the
    stop point is :math:`y_f = \sqrt{5 - 4\cos\theta} - 1`.  The stationary constraint
    :math:`y_f \le 1` is :math:`\cos\theta \ge 1/4`.  Maximising :math:`\xi_1(t_f) =
    \min(y_f, 1)\,u_{max}/k` over k gives the optimum; it lies where the constraint becomes
    active, :math:`\cos\theta = 1/4`, which the numerical maximisation here confirms.
    """

    def theta_of_k(k: float) -> float:
        w = math.sqrt(k / J) * tf
        g = lambda th: th + math.atan2(math.sin(th), 2 - math.cos(th)) - w  # noqa: E731
        return scipy.optimize.brentq(g, 0.0, math.pi)

    def xi1(k: float) -> float:
        th = theta_of_k(k)
        return min(math.sqrt(5 - 4 * math.cos(th)) - 1.0, 1.0) * u_max / k

    k_hi = (J * (math.pi + math.atan2(0.0, 3.0)) ** 2) / tf**2 * 0.999
    res = scipy.optimize.minimize_scalar(
        lambda k: -xi1(k), bounds=(0.05, k_hi), method="bounded", options={"xatol": 1e-12}
    )
    th_active = math.acos(0.25)
    w_active = th_active + math.atan2(math.sin(th_active), 2 - 0.25)
    k_active = J * (w_active / tf) ** 2
    return {
        "objective": u_max / k_active,
        "mu_k": k_active,
        "t_switch": th_active / w_active * tf,
        "numerical_max_objective": -float(res.fun),
        "numerical_max_mu_k": float(res.x),
    }


@dataclass(frozen=True, eq=False)
class OLMCWCRResult:
    """Per-vertex nested CCDs (paper) and the true max–min design."""

    per_vertex: tuple[dict[str, Any], ...]
    worst: dict[str, Any]
    max_min: dict[str, Any]
    vertices: np.ndarray
    solutions: tuple[InnerSolution, ...]
    max_min_solutions: tuple[InnerSolution, ...]


def olmc_wcr(
    uncertainty: SASAUncertainty | None = None,
    nt: int = 100,
    method: str = "trapezoidal",
    *,
    mu_k: float | None = None,
    xatol: float = 1e-7,
    lp: InnerLP | None = None,
    progress: bool = False,
    vertices: np.ndarray | None = None,
) -> OLMCWCRResult:
    r"""OLMC worst-case robust co-design over the crisp box's vertices.

    Per vertex :math:`v = (\Delta k, J, \xi_{2,0})`: :math:`\max_{\mu_k \ge k_s\sigma_k}
    \xi_1^*(t_f; k = \mu_k + \Delta k, J, \xi_{2,0})` with the realised k in the stationary
    constraint (``vertices`` overrides the box's vertices, rows ``(Δk, J, ξ2,0)``).  The
    paper reports the vertex with the lowest optimum (ties between the
    ±Δk pair, which share the optimal total stiffness, are broken towards the smaller
    :math:`\mu_k`).  The max–min design is one :math:`\mu_k` for all vertices:
    :math:`\max_{\mu_k}\min_v \xi^*_{1,v}(t_f)`.  With ``mu_k`` given, both are evaluated
    at that design instead.
    """
    unc = uncertainty or SASAUncertainty()
    lp = lp or InnerLP(nt, method)
    verts = unc.offsets() if vertices is None else np.asarray(vertices, dtype=float)
    if verts.ndim != 2 or verts.shape[1] != 3 or verts.shape[0] == 0:
        raise msmpc.ShapeError(
            f"vertices must have shape (n, 3) of (dk, J, xi20), got {verts.shape}"
        )
    lo = max(unc.mu_k_min, 1e-3)
    upper = MU_K_UPPER + float(np.max(np.abs(verts[:, 0])))
    rows, sols = [], []
    for v in verts:
        dk, J, xi20 = v

        def f(m, dk=dk, J=J, xi20=xi20):
            k = m + dk
            return lp.solve(k, J, xi20).objective if k > 0 else -math.inf

        if mu_k is None:
            out = maximize_scalar(
                f, lo, upper, n_scan=60, xatol=xatol, label="olmc-wcr vertex", progress=progress
            )
        else:
            out = evaluate_fixed(f, mu_k)
        sol = lp.solve(out.x + dk, J, xi20)
        rows.append(
            {
                "vertex": [float(dk), float(J - unc.mu_J), float(xi20 - unc.mu_xi20)],
                "J": float(J),
                "xi20": float(xi20),
                "mu_k": out.x,
                "k": out.x + float(dk),
                "objective": sol.objective,
                "t_switch": sol.t_switch,
            }
        )
        sols.append(sol)
    lowest = min(r["objective"] for r in rows)
    ties = [r for r in rows if r["objective"] <= lowest + TIE_TOLERANCE]
    worst = dict(min(ties, key=lambda r: r["mu_k"]))

    def g(m):
        vals = [
            lp.solve(m + v[0], v[1], v[2]).objective if m + v[0] > 0 else -math.inf for v in verts
        ]
        return min(vals)

    if mu_k is None:
        mm = maximize_scalar(
            g, lo, upper, n_scan=60, xatol=xatol, label="olmc-wcr max-min", progress=progress
        )
    else:
        mm = evaluate_fixed(g, mu_k)
    mm_sols = tuple(lp.solve(mm.x + v[0], v[1], v[2]) for v in verts)
    which = int(np.argmin([s.objective for s in mm_sols]))
    max_min = {"mu_k": mm.x, "objective": mm.f, "active_vertex": rows[which]["vertex"]}
    return OLMCWCRResult(tuple(rows), worst, max_min, verts, tuple(sols), mm_sols)


# --- multi-stage control -----------------------------------------------------------------
def msc_wcr_problem(
    mu_k: float,
    uncertainty: SASAUncertainty | None = None,
    nt: int = 100,
    *,
    robust_horizon: Any = 1,
    branching: str = "delayed",
    plant: SASAPlant | None = None,
    terminal_penalty: float = 100.0,
    method: str = "zoh",
) -> msmpc.MultiStageProblem:
    r"""Build the MSC-WCR tree problem at design ``mu_k``.

    Scenarios: the (k, J) vertices :math:`(\mu_k \pm k_s\sigma_k, \mu_J \pm k_s\sigma_J)`,
    each with cost :math:`-\xi_1(t_f) + 100\,\xi_2(t_f)^2` (the terminal velocity condition
    as a penalty, as in the paper) and its stationary bound :math:`\xi_1(t_f) \le
    u_{max}/k_v`; inputs :math:`|u| \le u_{max}`; ``nt - 1`` steps of ZOH.
    """
    unc = uncertainty or SASAUncertainty()
    plant = plant or SASAPlant()
    N = nt - 1
    kj = unc.kj_offsets() + np.array([mu_k, 0.0])
    if np.any(kj[:, 0] <= 0):
        raise msmpc.ValidationError(f"mu_k={mu_k} gives a non-positive vertex stiffness")
    systems = [sasa_system(k, J).discretize(plant.tf / N, method) for k, J in kj]
    if branching == "stagewise":
        tbound = np.column_stack([plant.u_max / kj[:, 0], np.full(len(kj), np.inf)])
    else:
        tbound = np.column_stack([plant.u_max / kj[:, 0], np.full(len(kj), np.inf)])
    return msmpc.MultiStageProblem(
        systems=systems,
        horizon=N,
        robust_horizon=robust_horizon,
        branching=branching,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 2.0 * terminal_penalty]), q=[-1.0, 0.0]),
        u_min=-plant.u_max,
        u_max=plant.u_max,
        terminal_x_max=tbound,
    )


@dataclass(frozen=True, eq=False)
class MSCEvaluation:
    """One closed-loop evaluation of an MSC design."""

    mu_k: float
    objective: float
    x_final: np.ndarray
    n_fallbacks: int
    result: msmpc.ClosedLoopResult
    first_plan: msmpc.Plan | None = None


class MSCEvaluator:
    r"""Closed-loop MSC-WCR objective :math:`\mu_k \mapsto \xi_1(t_f) - 100\,\xi_2(t_f)^2`.

    Shares the per-horizon PIQP workspaces between designs (same sparsity for every
    :math:`\mu_k`), so an outer loop only updates data.  Steps whose QP is infeasible are
    re-solved with soft state/terminal constraints (``on_infeasible="soften"``) and counted.
    """

    def __init__(
        self,
        uncertainty=None,
        nt: int = 100,
        *,
        robust_horizon: Any = 1,
        branching: str = "delayed",
        plant: SASAPlant | None = None,
        terminal_penalty: float = 100.0,
        true_J: float | None = None,
        true_xi20: float | None = None,
    ) -> None:
        self.unc = uncertainty or SASAUncertainty()
        self.nt = nt
        self.robust_horizon = robust_horizon
        self.branching = branching
        self.plant = plant or SASAPlant()
        self.terminal_penalty = terminal_penalty
        self.true_J = self.unc.mu_J if true_J is None else true_J
        self.true_xi20 = self.unc.mu_xi20 if true_xi20 is None else true_xi20
        self.workspaces: dict[Any, msmpc.solvers.PIQPWorkspace] = {}
        self.n_evaluations = 0

    def evaluate(self, mu_k: float, keep_plan: bool = False) -> MSCEvaluation:
        """Simulate the shrinking-horizon MSC closed loop on the nominal plant at ``mu_k``."""
        problem = msc_wcr_problem(
            mu_k,
            self.unc,
            self.nt,
            robust_horizon=self.robust_horizon,
            branching=self.branching,
            plant=self.plant,
            terminal_penalty=self.terminal_penalty,
        )
        N = self.nt - 1
        true = sasa_system(mu_k, self.true_J).discretize(self.plant.tf / N, "zoh")
        # the sparse path with PIQP workspaces shared across designs: the paper's terminal-only
        # cost leaves the condensed Hessian singular, so "auto" would choose it too (bar the
        # last few tail problems, which would then be condensed anew for every design)
        pert = current_perturbation()
        ctrl = msmpc.MPC(
            problem, mode="shrinking", solver="piqp", on_infeasible="soften",
            workspaces=self.workspaces, solver_options=pert.piqp_options,
        )  # fmt: skip
        ctrl.feasibility_tol = pert.feasibility_tol
        x0 = np.array([0.0, self.true_xi20])
        first = None
        if keep_plan:
            first = msmpc.solve(problem, x0, **inner_solve_options())
        res = msmpc.closed_loop(true, ctrl, x0=x0, steps=N)
        self.n_evaluations += 1
        xf = res.x[-1]
        obj = float(xf[0] - self.terminal_penalty * xf[1] ** 2)
        return MSCEvaluation(float(mu_k), obj, xf, res.n_fallbacks, res, first)

    def __call__(self, mu_k: float) -> float:
        """Closed-loop objective at ``mu_k`` (see :meth:`evaluate`)."""
        return self.evaluate(mu_k).objective


def inner_solve_options() -> dict[str, Any]:
    """Keyword arguments of :func:`msmpc.solve` under the perturbation in force.

    Empty by default; a scaled tolerance gives PIQP's scaled ``eps_abs``, ``eps_rel`` (the
    path "auto" takes for these LPs and singular QPs anyway) and the scaled certificate
    tolerance (:mod:`uccd.perturbation`).
    """
    pert = current_perturbation()
    if pert.tolerance_scale == 1.0:
        return {}
    return {"solver_options": pert.piqp_options, "feasibility_tol": pert.feasibility_tol}


@dataclass(frozen=True, eq=False)
class MSCWCRResult:
    """MSC-WCR design: outer-loop optimum and its closed loop."""

    objective: float
    mu_k: float
    x_final: np.ndarray
    n_fallbacks: int
    evaluation: MSCEvaluation
    outer: OuterResult
    scan_fallbacks: tuple[int, ...] = field(default=())


def msc_wcr(
    uncertainty: SASAUncertainty | None = None,
    nt: int = 100,
    *,
    mu_k: float | None = None,
    robust_horizon: Any = 1,
    branching: str = "delayed",
    n_scan: int = 15,
    xatol: float = 1e-4,
    n_refine: int = 3,
    lattice: Lattice | None = None,
    mu_k_bounds: tuple[float, float] | None = None,
    evaluator: MSCEvaluator | None = None,
    progress: bool = False,
) -> MSCWCRResult:
    r"""Optimise :math:`\mu_k` over the whole MSC closed loop (scan, then Brent).

    ``n_scan``, ``xatol``, ``n_refine`` and ``lattice`` are
    :func:`uccd.outer.maximize_scalar`'s.
    """
    unc = uncertainty or SASAUncertainty()
    ev = evaluator or MSCEvaluator(unc, nt, robust_horizon=robust_horizon, branching=branching)
    lo = max(unc.mu_k_min, 1e-3) + 1e-9
    bounds = mu_k_bounds or (lo, 8.0)
    fallbacks: dict[float, int] = {}

    def f(m: float) -> float:
        e = ev.evaluate(m)
        fallbacks[float(m)] = e.n_fallbacks
        return e.objective

    if mu_k is None:
        outer = maximize_scalar(
            f,
            bounds[0],
            bounds[1],
            n_scan=n_scan,
            xatol=xatol,
            n_refine=n_refine,
            lattice=lattice,
            label="msc-wcr",
            progress=progress,
        )
    else:
        outer = evaluate_fixed(f, mu_k)
    best = ev.evaluate(outer.x, keep_plan=True)
    return MSCWCRResult(
        best.objective,
        best.mu_k,
        best.x_final,
        best.n_fallbacks,
        best,
        outer,
        tuple(fallbacks.get(float(x), -1) for x in outer.scan_x),
    )


@dataclass(frozen=True, eq=False)
class OLSCWCRResult:
    """OLSC-WCR (one control for all vertices, relaxed terminal velocity)."""

    objective: float
    mu_k: float
    plan: msmpc.Plan
    outer: OuterResult
    terminal_velocity_bound: float


def olsc_wcr_problem(
    mu_k: float,
    uncertainty=None,
    nt: int = 100,
    *,
    method: str = "trapezoidal",
    plant: SASAPlant | None = None,
    velocity_bound: float = 0.3,
) -> tuple[msmpc.MultiStageProblem, np.ndarray]:
    r"""Open-loop single control over the 2³ vertices (k, J, ξ2,0), worst-case objective.

    :math:`\max_u \min_v \xi_{1,v}(t_f)` s.t. :math:`k_v\xi_{1,v}(t_f) \le u_{max}`,
    :math:`|\xi_{2,v}(t_f)| \le 0.3` (the paper code's relaxation), one u for all v.
    Returns the problem and the per-scenario initial states.
    """
    unc = uncertainty or SASAUncertainty()
    plant = plant or SASAPlant()
    verts = unc.offsets() + np.array([mu_k, 0.0, 0.0])
    if np.any(verts[:, 0] <= 0):
        raise msmpc.ValidationError(f"mu_k={mu_k} gives a non-positive vertex stiffness")
    N = nt - 1
    systems = [sasa_system(k, J).discretize(plant.tf / N, method) for k, J, _ in verts]
    prob = msmpc.MultiStageProblem(
        systems=systems,
        horizon=N,
        robust_horizon="full",
        objective="worst",
        terminal_cost=msmpc.QuadraticCost(q=[-1.0, 0.0]),
        u_min=-plant.u_max,
        u_max=plant.u_max,
        terminal_x_min=np.column_stack(
            [np.full(len(verts), -np.inf), np.full(len(verts), -velocity_bound)]
        ),
        terminal_x_max=np.column_stack(
            [plant.u_max / verts[:, 0], np.full(len(verts), velocity_bound)]
        ),
    )
    x0 = np.column_stack([np.zeros(len(verts)), verts[:, 2]])
    return prob, x0


def olsc_wcr(
    uncertainty=None,
    nt: int = 100,
    *,
    mu_k: float | None = None,
    velocity_bound: float = 0.3,
    xatol: float = 1e-6,
    progress: bool = False,
) -> OLSCWCRResult:
    r"""Optimise :math:`\mu_k` for the OLSC-WCR problem (conservative limit of MSC)."""
    unc = uncertainty or SASAUncertainty()

    def solve_at(m):
        prob, x0 = olsc_wcr_problem(m, unc, nt, velocity_bound=velocity_bound)
        return msmpc.solve(prob, x0, raise_on_failure=False, **inner_solve_options())

    def f(m):
        plan = solve_at(m)
        return -plan.objective if plan.status == "optimal" else -math.inf

    lo = max(unc.mu_k_min, 1e-3) + 1e-9
    outer = (
        maximize_scalar(f, lo, 12.0, n_scan=25, xatol=xatol, label="olsc-wcr", progress=progress)
        if mu_k is None
        else evaluate_fixed(f, mu_k)
    )
    plan = solve_at(outer.x)
    return OLSCWCRResult(-plan.objective, outer.x, plan, outer, velocity_bound)
