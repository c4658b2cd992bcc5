"""The reproducible studies behind ``uccd reproduce STUDY``.

Each ``study_*`` function computes its results and returns a :class:`StudyResult`: a
JSON-ready ``data`` dict (keys ``study``, ``objective``, ``mu_k``, ``time_s``, ``settings``,
``paper`` and study-specific ones) plus the in-memory artefacts the figures are drawn from.
"""

from __future__ import annotations

import itertools
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import msmpc
from msmpc.executors import ordered_map
from msmpc.experiments import tree_size

from .formulations import (
    MSCEvaluator,
    continuous_ccd_optimum,
    deterministic_ccd,
    inner_solve_options,
    msc_wcr,
    msc_wcr_problem,
    olmc_wcr,
    olsc_wcr,
)
from .inner import InnerLP
from .outer import Lattice, bracket_maxima, maximize_scalar
from .paper import PAPER
from .sasa import SASAPlant, SASAUncertainty, sasa_system

__all__ = ["StudyResult", "log"]

PIQP_TOLERANCES = {"eps_abs": 1e-8, "eps_rel": 1e-9}


@dataclass(frozen=True, eq=False)
class StudyResult:
    """JSON data of a study and the objects its figures are drawn from."""

    data: dict[str, Any]
    artefacts: dict[str, Any] = field(default_factory=dict)

    def __repr__(self) -> str:
        d = self.data
        return (
            f"StudyResult(study={d.get('study')!r}, objective={d.get('objective')}, "
            f"mu_k={d.get('mu_k')}, time_s={d.get('time_s')}, artefacts={sorted(self.artefacts)})"
        )


def log(progress: bool, msg: str) -> None:
    """Print ``msg`` on stderr when ``progress``."""
    if progress:
        print(msg, file=sys.stderr, flush=True)


def _settings(nt: int, discretisation: str, **extra: Any) -> dict[str, Any]:
    return {
        "nt": nt,
        "discretisation": discretisation,
        "solver": "piqp",
        "tolerances": {"piqp": PIQP_TOLERANCES, **extra.pop("tolerances", {})},
        "seed": None,  # these studies draw no random numbers
        **extra,
    }


def study_ccd(
    *, mu_k: float | None = None, fast: bool = False, progress: bool = False, **_: Any
) -> StudyResult:
    """Deterministic CCD (TR, nt = 100), its continuous-time optimum and mesh convergence."""
    nt = 100
    t0 = time.perf_counter()
    res = deterministic_ccd(nt, "trapezoidal", mu_k=mu_k)
    elapsed = time.perf_counter() - t0
    cont = continuous_ccd_optimum()
    log(progress, f"[ccd] nt=100: {res.objective:.6f} at mu_k={res.mu_k:.5f} ({elapsed:.3f} s)")
    meshes = [25, 50, 100, 200] if fast else [25, 50, 100, 200, 400, 800]
    conv = []
    t1 = time.perf_counter()
    for n in meshes:
        r = res if n == nt else deterministic_ccd(n, "trapezoidal", mu_k=mu_k)
        conv.append(
            {
                "nt": n,
                "objective": r.objective,
                "mu_k": r.mu_k,
                "t_switch": r.t_switch,
                "objective_error": r.objective - cont["objective"],
                "mu_k_error": r.mu_k - cont["mu_k"],
            }
        )
        log(progress, f"[ccd] mesh nt={n}: {r.objective:.7f} at mu_k={r.mu_k:.6f}")
    data = {
        "study": "ccd",
        "objective": res.objective,
        "mu_k": res.mu_k,
        "time_s": elapsed,
        "t_switch": res.t_switch,
        "t_switch_grid": res.t_switch_grid,
        "continuous": cont,
        "mesh_convergence": conv,
        "mesh_convergence_time_s": time.perf_counter() - t1,
        "settings": _settings(nt, "trapezoidal", tolerances={"outer_xatol": 1e-8}, mu_k_fixed=mu_k),
        "paper": PAPER["ccd"],
    }
    return StudyResult(data, {"ccd": res})


def study_olmc_wcr(
    *,
    mu_k: float | None = None,
    fast: bool = False,
    progress: bool = False,
    uncertainty: SASAUncertainty | None = None,
    **_: Any,
) -> StudyResult:
    """OLMC-WCR: per-vertex nested CCDs (paper) and the true max-min design."""
    nt = 100
    unc = uncertainty or SASAUncertainty()
    t0 = time.perf_counter()
    res = olmc_wcr(unc, nt, mu_k=mu_k, progress=progress)
    elapsed = time.perf_counter() - t0
    w = res.worst
    data = {
        "study": "olmc-wcr",
        "objective": w["objective"],
        "mu_k": w["mu_k"],
        "k": w["k"],
        "t_switch": w["t_switch"],
        "worst_vertex": w["vertex"],
        "time_s": elapsed,
        "per_vertex": [
            {
                "vertex": r["vertex"],
                "mu_k": r["mu_k"],
                "k": r["k"],
                "objective": r["objective"],
                "t_switch": r["t_switch"],
            }
            for r in res.per_vertex
        ],
        "max_min": res.max_min,
        "settings": _settings(
            nt, "trapezoidal", tolerances={"outer_xatol": 1e-7}, k_s=unc.k_s, mu_k_fixed=mu_k
        ),
        "paper": PAPER["olmc-wcr"],
    }
    return StudyResult(data, {"olmc_wcr": res, "uncertainty": unc})


#: Outer tolerance of the reported designs (MSC-WCR, OLMC-SE): a tenth of the last of the
#: 6 significant digits the report prints of a design near 3 (1e-5), so those digits are the
#: design's, not where Brent happened to stop.
DESIGN_XATOL = 1e-6


def study_msc_wcr(
    *, mu_k: float | None = None, fast: bool = False, progress: bool = False, **_: Any
) -> StudyResult:
    """MSC-WCR: shrinking-horizon tree MPC, outer loop over the closed loop."""
    nt = 30 if fast else 100
    t0 = time.perf_counter()
    ev = MSCEvaluator(nt=nt)
    res = msc_wcr(nt=nt, mu_k=mu_k, evaluator=ev, xatol=DESIGN_XATOL, progress=progress)
    elapsed = time.perf_counter() - t0
    at_paper = ev.evaluate(float(PAPER["msc-wcr"]["mu_k"]))
    unc = SASAUncertainty()
    stiffest_bound = 1.0 / (res.mu_k + unc.k_s * unc.sigma_k)
    scan = [
        {"mu_k": float(x), "objective": float(f), "fallback_steps": int(fb)}
        for x, f, fb in zip(res.outer.scan_x, res.outer.scan_f, res.scan_fallbacks, strict=True)
    ]
    data = {
        "study": "msc-wcr",
        "objective": res.objective,
        "mu_k": res.mu_k,
        "x_final": res.x_final.tolist(),
        "xi1_final": float(res.x_final[0]),
        "fallback_steps": res.n_fallbacks,
        "time_s": elapsed,
        "evaluations": res.outer.n_evaluations,
        "objective_at_paper_mu_k": at_paper.objective,
        "stiffest_vertex_bound_at_optimum": stiffest_bound,
        "scan": scan,
        "settings": _settings(
            nt,
            "zoh",
            tolerances={"outer_xatol": DESIGN_XATOL},
            robust_horizon=1,
            mode="shrinking",
            terminal_penalty=100.0,
            on_infeasible="soften (L1 penalty 1e4)",
            mu_k_fixed=mu_k,
        ),
        "paper": PAPER["msc-wcr"],
    }
    return StudyResult(data, {"msc_wcr": res})


def study_olsc_wcr(
    *, mu_k: float | None = None, fast: bool = False, progress: bool = False, **_: Any
) -> StudyResult:
    """OLSC-WCR: one control for all 2³ vertices, |ξ2(tf)| <= 0.3 (conservative limit)."""
    nt = 30 if fast else 100
    t0 = time.perf_counter()
    res = olsc_wcr(nt=nt, mu_k=mu_k, progress=progress)
    elapsed = time.perf_counter() - t0
    xN = res.plan.x[:, -1]
    data = {
        "study": "olsc-wcr",
        "objective": res.objective,
        "mu_k": res.mu_k,
        "time_s": elapsed,
        "terminal_velocity_bound": res.terminal_velocity_bound,
        "max_abs_terminal_velocity": float(np.max(np.abs(xN[:, 1]))),
        "per_vertex_xi1_final": xN[:, 0].tolist(),
        "relaxation": "|xi2(tf)| <= 0.3 for every vertex (the paper's code); worst-case objective",
        "settings": _settings(
            nt,
            "trapezoidal",
            tolerances={"outer_xatol": 1e-6},
            robust_horizon="full",
            mu_k_fixed=mu_k,
        ),
        "paper": {"note": "no OLSC row in the paper's table"},
    }
    return StudyResult(data, {"olsc_wcr": res})


def _run_cases(
    fn, cases, workers, scheduler, progress, label, weights=None, costs=None
) -> list[dict[str, Any]]:
    """Run independent study cases serially or on an executor, with progress lines.

    ``weights``: each case's relative cost, for the ETA (:class:`msmpc.progress.Progress`);
    ``costs`` (default: the weights) orders the submission, costliest first
    (:func:`msmpc.executors.ordered_map`).
    """
    from msmpc.executors import executor_for, submission_order, worker_count
    from msmpc.progress import Progress

    costs = weights if costs is None else costs
    with executor_for(workers, scheduler) as ex:
        order = submission_order(costs, len(cases))
        bar = Progress(len(cases), label, enabled=progress, every=5.0, weights=weights,
                       workers=worker_count(ex), order=order)  # fmt: skip
        bar.start(f"{len(cases)} cases")
        return ordered_map(fn, cases, ex, progress=bar, costs=costs)


def _open_loop_tree(mu_k: float, nt: int, robust_horizon: Any, branching: str) -> msmpc.Plan:
    prob = msc_wcr_problem(mu_k, nt=nt, robust_horizon=robust_horizon, branching=branching)
    return msmpc.solve(prob, [0.0, 0.0], **inner_solve_options())


def _scan_peaks(x: np.ndarray, f: np.ndarray, best: float, within: float = 0.02) -> list:
    """Local maxima of the evaluated objective (sorted by x) near ``best``.

    Near: within ``within`` times the objective's scale (its largest magnitude over the
    evaluations, so that a best value near zero does not shrink the band to nothing).
    ``x, f`` are the evaluations the comparison rests on (sorted by x): for the closed-loop
    searches, the lattice window's designs and the refined maxima — the same designs in
    every run whose scan finds the same region.  More than one such maximum means the
    optimum found depends on where the loop evaluates; their spread bounds how far.
    """
    f = np.where(np.isfinite(f), f, -np.inf)
    scale = float(np.max(np.abs(f[np.isfinite(f)]), initial=abs(best)))
    peaks = []
    for i in range(len(f)):
        left = f[i - 1] if i > 0 else -np.inf
        right = f[i + 1] if i + 1 < len(f) else -np.inf
        if np.isfinite(f[i]) and f[i] >= left and f[i] >= right:
            if f[i] >= best - within * scale:
                peaks.append((float(x[i]), float(f[i])))
    return peaks


def _closed_loop_columns(r: Any, branching: str, nt: int) -> dict[str, Any]:
    """Return the MSC closed-loop design of one robust horizon and how well it is determined."""
    t1 = time.perf_counter()
    bounds = (0.6 + 1e-9, 8.0)
    res = msc_wcr(nt=nt, robust_horizon=r, branching=branching, n_scan=24, xatol=CLOSED_LOOP_XATOL,
                  n_refine=2, lattice=CLOSED_LOOP_LATTICE, mu_k_bounds=bounds)  # fmt: skip
    # the competitors: the lattice window's points with the refined maxima (the same designs
    # in every run whose scan finds the same region), not the offset-dependent scan's
    pts = np.array(sorted(set(res.outer.window) | set(res.outer.refined)))
    peaks = _scan_peaks(pts[:, 0], pts[:, 1], res.objective)
    return {
        "closed_loop_objective": res.objective,
        "closed_loop_mu_k": res.mu_k,
        "closed_loop_xatol": CLOSED_LOOP_XATOL,
        "closed_loop_lattice": [CLOSED_LOOP_LATTICE.step, CLOSED_LOOP_LATTICE.window],
        "closed_loop_local_maxima": peaks,
        "closed_loop_multimodal": len(peaks) > 1,
        "closed_loop_spread": (
            max(f for _, f in peaks) - min(f for _, f in peaks) if len(peaks) > 1 else 0.0
        ),
        # ramps narrower than the fine lattice next to the design: it cannot rank them
        "closed_loop_bracket_maxima": list(bracket_maxima(res.outer, CLOSED_LOOP_LATTICE)),
        **tolerance_spread(res.mu_k, nt, r, branching, res.objective),
        "closed_loop_mu_k_at_search_bound": bool(abs(res.mu_k - bounds[1]) < 1e-2),
        "closed_loop_fallback_steps": res.n_fallbacks,
        "closed_loop_fallbacks": fallback_steps(res.evaluation.result),
        "closed_loop_time_s": time.perf_counter() - t1,
    }


#: Outer tolerance of the robust-horizon closed-loop searches (each evaluation is a closed loop).
CLOSED_LOOP_XATOL = 2e-4
#: The closed-loop searches' absolute lattices (:class:`uccd.outer.Lattice`): fine step 0.05
#: in the cells beside the scan's 2 best maxima (step 0.32) and within two scan steps of the
#: best, designs on multiples of the outer tolerance.  Measured 2026-12-22 at step 0.025: the
#: closed loops of r = 10 and 25 are sawtooths, ramps 0.125–0.4 wide ending in cliffs, whose
#: best ramps a step of 0.32 hits or misses with its offset (tests/test_uccd_fidelity.py: on
#: random sawtooths of that kind the same design on 39 of 40 at four offsets).
CLOSED_LOOP_LATTICE = Lattice(step=0.05, window=0.64, snap=CLOSED_LOOP_XATOL)

#: Factors on the default inner tolerances at which a closed-loop design is evaluated again.
TOLERANCE_FACTORS = (0.1, 1.0, 10.0)


def tolerance_spread(mu_k: float, nt: int, r: Any, branching: str, value: float) -> dict:
    """Evaluate the closed loop at ``mu_k`` with the tolerances scaled by :data:`TOLERANCE_FACTORS`.

    The same design evaluated with the solvers' tolerances scaled by each factor (relative
    to the defaults, whatever perturbation is in force — the same three evaluations in every
    run; tighter than 0.1 the certificate's 1e-7 is out of the solvers' reach).  Returns
    ``closed_loop_tolerance_spread`` (largest change of the objective from ``value``: how
    many of its digits are the solver's, not the design's), ``closed_loop_softened_range``
    (fewest and most softened steps) and ``closed_loop_softened_steps`` (every step softened
    in any of them).  An evaluation the solvers cannot certify is left out (not an answer).
    """
    from .perturbation import Perturbation, applied, current

    offset = current().scan_offset
    change, counts, steps = 0.0, [], set()
    for factor in TOLERANCE_FACTORS:
        with applied(Perturbation(offset, factor)):
            ev = MSCEvaluator(SASAUncertainty(), nt, robust_horizon=r, branching=branching)
            try:
                e = ev.evaluate(mu_k)
            except msmpc.SolverError:
                continue
        change = max(change, abs(e.objective - value))
        soft = [f["step"] for f in fallback_steps(e.result)]
        counts.append(len(soft))
        steps.update(soft)
    return {
        "closed_loop_tolerance_spread": change,
        "closed_loop_softened_range": [min(counts), max(counts)] if counts else None,
        "closed_loop_softened_steps": sorted(steps),
    }


def fallback_steps(result: msmpc.ClosedLoopResult) -> list[dict[str, Any]]:
    """Return the steps of a closed loop that applied a fallback control, with their status."""
    return [{"step": int(k), "status": result.status[k]} for k in np.flatnonzero(result.fallback)]


#: Step of the second difference that measures the curvature of an objective at its maximum.
FLAT_STEP = 1e-3
#: Outer tolerance of the robust-horizon open-loop searches.
OPEN_LOOP_XATOL = 1e-5


def flat_width(f: Any, x: float, fx: float, bounds: tuple[float, float], xatol: float) -> float:
    r"""Half-width of the designs whose objective the certified solves cannot tell from ``fx``.

    The objective's certified accuracy is :math:`\delta` = the certificate's relative
    tolerance times :math:`|f(x)|`.  Inside the interval, with the curvature
    :math:`c = -f''(x)` from :math:`f` at :math:`x \pm h` (``h`` = :data:`FLAT_STEP`), every
    design within :math:`w = \sqrt{2\delta / c}` of ``x`` has an objective within
    :math:`\delta` of ``fx``: the maximiser is determined to :math:`w` and no better (a
    kink or a cliff gives a large :math:`c` and a tiny width, a flat top a wide one).  Within
    ``h / 2`` of a bound the maximum is the bound's, determined by the slope :math:`s`
    towards the inside: :math:`w = \delta / s`.  Never below ``xatol`` (where the search
    stopped).
    """
    from msmpc.qp.certificate import FEASIBILITY_TOL

    lo, hi = bounds
    h = FLAT_STEP
    delta = FEASIBILITY_TOL * max(abs(fx), 1e-12)
    if x - lo < h / 2 or hi - x < h / 2:
        inside = x + h if x - lo < h / 2 else x - h
        slope = abs(fx - f(inside)) / h
        width = delta / slope if slope > 0 else math.inf
    else:
        curvature = (2 * fx - f(x - h) - f(x + h)) / h**2
        width = math.sqrt(2 * delta / curvature) if curvature > 0 else h
    return max(width, xatol)


def _robust_horizon_row(args: tuple[Any, str, int, bool]) -> dict[str, Any]:
    r, branching, nt, closed = args
    t0 = time.perf_counter()

    def f(m: float) -> float:
        return -_open_loop_tree(m, nt, r, branching).objective

    out = maximize_scalar(f, 0.6 + 1e-9, 8.0, n_scan=25, xatol=OPEN_LOOP_XATOL)
    plan = _open_loop_tree(out.x, nt, r, branching)
    size = tree_size(msc_wcr_problem(out.x, nt=nt, robust_horizon=r, branching=branching))
    row: dict[str, Any] = {
        "robust_horizon": _horizon_label(r),
        "branching": branching,
        "scenarios": size["n_scenarios"],
        "objective": out.f,
        "mu_k": out.x,
        "mu_k_flat_width": flat_width(f, out.x, out.f, (0.6 + 1e-9, 8.0), OPEN_LOOP_XATOL),
        "worst_terminal_velocity": float(np.max(np.abs(plan.x[:, -1, 1]))),
        "qp_variables": size["qp_variables"],
        "qp_constraints": size["qp_constraints"],
        "time_s": time.perf_counter() - t0,
    }
    row.update(_closed_loop_columns(r, branching, nt) if closed else dict.fromkeys(
        ("closed_loop_objective", "closed_loop_mu_k", "closed_loop_mu_k_at_search_bound",
         "closed_loop_fallback_steps", "closed_loop_time_s")))  # fmt: skip
    return row


def case_trees(cases: list[tuple[Any, str, int, bool]]) -> list[msmpc.ScenarioTree]:
    """Return the MSC-WCR tree of each robust-horizon case ``(r, branching, nt, closed)``."""
    return [msc_wcr_problem(1.0, nt=nt, robust_horizon=r, branching=b).tree
            for r, b, nt, _ in cases]  # fmt: skip


def same_tree_cases(cases: list[tuple[Any, str, int, bool]], trees: list) -> list[int]:
    """Index of the first case each robust-horizon case repeats (its own when none).

    ``trees``: the cases' trees (:func:`case_trees`).  Two cases repeat each other when
    their trees have the same structure (:meth:`msmpc.ScenarioTree.same_structure`: then
    every open-loop and closed-loop QP of the two is the same) and both or neither search
    the closed loop — robust horizon 0 is OLMC (no shared control), a stagewise tree of
    robust horizon 1 the delayed one.
    """

    def repeats(j: int, i: int) -> bool:
        return cases[j][2:] == cases[i][2:] and trees[j].same_structure(trees[i])

    return [next(j for j in range(i + 1) if repeats(j, i)) for i in range(len(cases))]


def _horizon_label(r: Any) -> Any:
    """Return a robust horizon as its row names it ("OLMC" for None)."""
    return "OLMC" if r is None else r


def _rows_of_cases(cases: list, source: list[int], computed: dict) -> list[dict[str, Any]]:
    """Every case's row; a repeated case's is its first case's, named as asked, no time.

    ``computed``: the row of each computed case, by its index in ``cases``.
    """
    rows = []
    for i, j in enumerate(source):
        row = dict(computed[j])
        if j != i:
            first = cases[j]
            row.update(
                robust_horizon=_horizon_label(cases[i][0]),
                branching=cases[i][1],
                time_s=0.0,
                same_tree_as={"robust_horizon": _horizon_label(first[0]), "branching": first[1]},
            )
            if row.get("closed_loop_time_s") is not None:
                row["closed_loop_time_s"] = 0.0
        rows.append(row)
    return rows


#: A robust-horizon case with its closed-loop search costs about this many open-loop-only
#: cases (the ETA's weights): measured 2026-12-22 with 2 workers and the lattice search,
#: 43–97 s against 3.9–4.0 s.
CLOSED_LOOP_CASE_COST = 15.0

#: Seed of the robust-horizon campaign's sampled true plants.
CAMPAIGN_SEED = 0
#: Decimals of the MSC-WCR design at which the robust-horizon campaign runs: the r = 1 closed
#: loop's search (xatol 2e-4) ends within 2e-4 below the cliff at 3.353998, 5e-4 from the
#: nearest rounding boundary of 3 decimals.
CAMPAIGN_DECIMALS = 3


def robust_horizon_campaign(
    mu_k: float, nt: int, *, fast: bool = False, executor: Any = None
) -> dict[str, Any]:
    r"""Closed-loop Monte Carlo check of each robust horizon at one design.

    :func:`msmpc.experiments.compare_robust_horizons` on the MSC-WCR problem at ``mu_k``:
    the shrinking-horizon MSC controller for r = 1, 2, 5 and "full" (1 and "full" with
    ``fast``) on true plants with (k, J) drawn uniformly in the uncertainty box around the
    design (:func:`msmpc.experiments.sample_parameters`, seeded), from ξ = (0, μ_ξ2,0).  The
    cost column is the problem's own expected cost :math:`-\xi_1(t_f) + 100\,\xi_2(t_f)^2`
    (lower is better).  The campaign runs again with PIQP alone at each tolerance factor
    (:func:`campaign_solver_options`); each row records how far those runs move its cost
    mean and max (:func:`campaign_spread`), the digits the report prints.
    """
    from msmpc.experiments import compare_robust_horizons, sample_parameters

    unc, plant = SASAUncertainty(), SASAPlant()
    N = nt - 1
    kj = unc.kj_offsets() + np.array([mu_k, 0.0])
    box = msmpc.Box(lower=kj.min(axis=0), upper=kj.max(axis=0))
    n = 8 if fast else 12
    samples = sample_parameters(box, n, method="uniform", seed=CAMPAIGN_SEED)
    plants = [sasa_system(k, J).discretize(plant.tf / N, "zoh") for k, J in samples]
    problem = msc_wcr_problem(mu_k, unc, nt, robust_horizon=1)
    horizons = [1, "full"] if fast else [1, 2, 5, "full"]

    def run(mpc_options: dict[str, Any] | None) -> Any:
        comparison = compare_robust_horizons(
            problem, horizons, plants, [0.0, unc.mu_xi20], N, mode="shrinking",
            executor=executor, seed=CAMPAIGN_SEED, mpc_options=mpc_options,
        )  # fmt: skip
        lost = sum(row.get("lost_loops", 0) for row in comparison.rows)
        if lost:  # a report without them would be silently wrong: the run stops, as a pool
            raise msmpc.MSMPCError(
                f"a worker process died: {lost} closed loops of the robust-horizon campaign "
                "were lost; the studies finished before it are written — run again with "
                "--resume"
            )
        return comparison

    main = run(None)
    reruns = [run(options).rows for options in campaign_solver_options()]
    spread = campaign_spread(main.rows, reruns)
    return {
        "design_mu_k": float(mu_k),
        "plants": n,
        "seed": CAMPAIGN_SEED,
        "sampling": "uniform in the (k, J) box around the design",
        "rows": [row | spread.get(row["robust_horizon"], {}) for row in main.rows],
        "spread_runs": {"solver": "piqp", "tolerance_factors": list(TOLERANCE_FACTORS)},
        "settings": main.settings,
    }


def campaign_solver_options() -> list[dict[str, Any]]:
    """Return the controllers' options of the campaign's spread runs: PIQP per tolerance.

    The campaign itself runs as a user's would (``solver="auto"``: condensed DAQP for the
    tails whose Hessian is positive definite, PIQP for the others); the spread runs take
    PIQP alone with its ``eps_abs``, ``eps_rel`` and the certificate's tolerance scaled by
    :data:`TOLERANCE_FACTORS` (absolute factors, as :func:`tolerance_spread`).
    """
    from .perturbation import PIQP_EPS_ABS, PIQP_EPS_REL, Perturbation

    out = []
    for factor in TOLERANCE_FACTORS:
        pert = Perturbation(0.0, factor)
        eps = pert.piqp_options or {"eps_abs": PIQP_EPS_ABS, "eps_rel": PIQP_EPS_REL}
        out.append({"solver": "piqp", "solver_options": eps, "feasibility_tol":
                    pert.feasibility_tol})  # fmt: skip
    return out


def campaign_spread(rows: list[dict], reruns: list[list[dict]]) -> dict[Any, dict[str, Any]]:
    """Per robust horizon, how far the spread runs move its cost mean and max (measured).

    Returns ``{robust_horizon: {"cost_mean_spread", "cost_max_spread", "fallback_range"}}``
    for the rows that ran (status "ok") in the campaign and in every rerun.
    """
    out: dict[Any, dict[str, Any]] = {}
    for row in rows:
        key = row["robust_horizon"]
        same = [r for rerun in reruns for r in rerun if r["robust_horizon"] == key]
        if row.get("status") != "ok" or any(r.get("status") != "ok" for r in same):
            continue
        steps = [row["infeasible_steps"]] + [r["infeasible_steps"] for r in same]
        out[key] = {
            "cost_mean_spread": max(abs(r["cost_mean"] - row["cost_mean"]) for r in same),
            "cost_max_spread": max(abs(r["cost_max"] - row["cost_max"]) for r in same),
            "fallback_range": [min(steps), max(steps)],
        }
    return out


def study_robust_horizon(
    *,
    mu_k: float | None = None,
    fast: bool = False,
    progress: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    **_: Any,
) -> StudyResult:
    r"""Open-loop tree and MSC closed loop for robust horizons OLMC, 0, 1, ..., full.

    Objective: the MSC-WCR one, :math:`-\mathbb E_v[-\xi_1(t_f) + 100\xi_2(t_f)^2]` for the
    open loop (maximised over μk) and :math:`\xi_1(t_f) - 100\xi_2(t_f)^2` of the true plant
    for the closed loop.  Closed loops need a shared first control (r >= 1).
    """
    nt = 30 if fast else 100
    N = nt - 1
    rs: list[Any] = [None, 0, 1, 2, 5, 10, 25, 50, 75, 90, "full"]
    rs = [r for r in rs if r is None or r == "full" or r <= N]
    cases = [(r, "delayed", nt, r not in (None, 0)) for r in rs]
    cases += [(1, "stagewise", nt, True), (2, "stagewise", nt, not fast)]
    t0 = time.perf_counter()
    trees = case_trees(cases)
    source = same_tree_cases(cases, trees)
    distinct = [i for i in range(len(cases)) if source[i] == i]
    weights = [CLOSED_LOOP_CASE_COST if cases[i][3] else 1.0 for i in distinct]
    computed = _run_cases(
        _robust_horizon_row,
        [cases[i] for i in distinct],
        workers,
        scheduler,
        progress,
        "[robust-horizon]",
        weights=weights,
        # larger trees first among equal weights (the stagewise r = 2 closed loop, 16
        # scenarios, is one of the longest): no worker is left with it at the end
        costs=[
            w * (1.0 + 1e-3 * trees[i].n_scenarios) for w, i in zip(weights, distinct, strict=True)
        ],
    )
    rows = _rows_of_cases(cases, source, dict(zip(distinct, computed, strict=True)))
    delayed = [row for row in rows if row["branching"] == "delayed"]
    open_objs = [row["objective"] for row in delayed]
    monotone = all(b <= a + 1e-6 for a, b in itertools.pairwise(open_objs))
    best = max(rows, key=lambda row: row["closed_loop_objective"] or -math.inf)
    msc = next(r for r in delayed if r["robust_horizon"] == 1)
    log(progress, "[robust-horizon] campaign: every robust horizon on sampled true plants ...")
    from msmpc.executors import executor_for

    with executor_for(workers, scheduler) as ex:
        # at the design to 3 decimals (CAMPAIGN_DECIMALS): the MSC design sits on the cliff
        # of its stiffest vertex, where sampled plants' loops change with designs 1e-8 apart
        design = round(msc["closed_loop_mu_k"], CAMPAIGN_DECIMALS)
        campaign = robust_horizon_campaign(design, nt, fast=fast, executor=ex)
    data = {
        "study": "robust-horizon",
        "objective": best["closed_loop_objective"],
        "mu_k": best["closed_loop_mu_k"],
        "best_closed_loop": {
            "robust_horizon": best["robust_horizon"],
            "branching": best["branching"],
        },
        "open_loop_monotone": monotone,
        "time_s": time.perf_counter() - t0,
        "rows": rows,
        "campaign": campaign,
        "settings": _settings(nt, "zoh", terminal_penalty=100.0, mode="shrinking"),
        "paper": {"msc-wcr (r = 1)": PAPER["msc-wcr"]},
    }
    return StudyResult(data, {"rows": rows})


def _olmc_wcr_point(args: tuple[str, float]) -> dict[str, Any]:
    kind, value = args
    unc = SASAUncertainty().scaled(value) if kind == "s_f" else SASAUncertainty(k_s=value)
    res = olmc_wcr(unc, 100, lp=InnerLP(100))
    w = res.worst
    return {
        kind: value,
        "objective": w["objective"],
        "mu_k": w["mu_k"],
        "k": w["k"],
        "max_min_objective": res.max_min["objective"],
        "max_min_mu_k": res.max_min["mu_k"],
    }


def study_uncertainty_scale(
    *,
    mu_k: float | None = None,
    fast: bool = False,
    progress: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    **_: Any,
) -> StudyResult:
    """OLMC-WCR versus the size factor s_f (σ scaled) and the set size k_s (paper Fig. 7)."""
    n = 5 if fast else 21
    s_f = np.linspace(0.0, 2.0, n)
    k_s = np.linspace(0.1, 5.0, n if fast else 25)
    cases = [("s_f", float(v)) for v in s_f] + [("k_s", float(v)) for v in k_s]
    t0 = time.perf_counter()
    rows = _run_cases(
        _olmc_wcr_point,
        cases,
        workers,
        scheduler,
        progress,
        "[uncertainty-scale]",
    )
    sf_rows = [r for r in rows if "s_f" in r]
    ks_rows = [r for r in rows if "k_s" in r]
    nominal = next((r for r in sf_rows if abs(r["s_f"] - 1.0) < 1e-12), sf_rows[len(sf_rows) // 2])
    data = {
        "study": "uncertainty-scale",
        "objective": nominal["objective"],
        "mu_k": nominal["mu_k"],
        "time_s": time.perf_counter() - t0,
        "s_f": sf_rows,
        "k_s": ks_rows,
        "settings": _settings(100, "trapezoidal", tolerances={"outer_xatol": 1e-7}),
        "paper": {"olmc-wcr (s_f = 1, k_s = 3)": PAPER["olmc-wcr"]},
    }
    return StudyResult(data, {"s_f": sf_rows, "k_s": ks_rows})


def _se_row(res: Any) -> dict[str, Any]:
    ev = res.evaluation
    return {
        "method": res.method,
        "sampling": res.settings["sampling"],
        "n_nodes": res.n_nodes,
        "seed": res.settings["seed"],
        "objective": ev.mean,
        "std": ev.std,
        "mean_se": ev.mean_se,
        "mu_k": res.mu_k,
        "t_switch": ev.t_switch_mean,
        "failed_samples": ev.n_failed,
        "evaluations": res.outer.n_evaluations,
        "time_s": res.settings["time_s"],
    }


def _bands(res: Any, weights: np.ndarray | None) -> dict[str, Any]:
    """Mean and ±σ of ξ1, ξ2, u over samples/nodes at the optimum (same propagation)."""
    from .propagation import IndependentInputs, Normal, PolynomialChaos, mc_estimate
    from .stochastic import se_nodes

    sol = res.evaluation.solutions
    traj = np.concatenate([sol.x, sol.u[:, :, None]], axis=2)  # (n, nt, 3)
    if weights is None:
        est = mc_estimate(traj)
        mean, std = est.mean, est.std
    else:
        z, _ = se_nodes("gpc", q=res.settings["q"])
        pce = PolynomialChaos(IndependentInputs((Normal(0.0, 1.0),) * 3), res.settings["degree"])
        pce.fit(z, weights, traj)
        mean, std = pce.mean, np.sqrt(pce.var)
    return {"t": np.linspace(0, 1, traj.shape[1]), "mean": mean, "std": std}


def study_olmc_se_mcs(
    *,
    mu_k: float | None = None,
    fast: bool = False,
    progress: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    seed: int = 0,
    sampling: str = "independent",
    samples: int | None = None,
    convergence: bool = False,
    **_: Any,
) -> StudyResult:
    """OLMC-SE-UCCD with Monte Carlo (``sampling``, ``samples``; seeded).

    With ``convergence`` also the paper-correlated run (the paper's sampling), smaller and
    Sobol reference runs; ``uccd reproduce all`` turns it on.
    """
    from msmpc.executors import executor_for

    from .stochastic import olmc_se

    n = samples if samples is not None else (1000 if fast else 10_000)
    t0 = time.perf_counter()

    def run(m, how, show=False):
        return olmc_se("mcs", n_samples=m, sampling=how, seed=seed, mu_k=mu_k, executor=ex,
                       xatol=DESIGN_XATOL, progress=progress and show)  # fmt: skip

    corr, conv = None, []
    with executor_for(workers, scheduler) as ex:
        log(progress, f"[olmc-se-mcs] {n} {sampling} samples ...")
        main = run(n, sampling, show=True)
        elapsed = time.perf_counter() - t0
        if convergence:
            log(progress, "[olmc-se-mcs] convergence: paper-correlated, smaller and Sobol runs")
            corr = main if sampling == "paper-correlated" else run(n, "paper-correlated")
            for m in [250, 500] if fast else [1000, 3000]:
                conv.append(_se_row(run(m, "independent")))
                log(progress, f"[olmc-se-mcs] convergence n={m} done")
            if sampling == "independent":
                conv.append(_se_row(main))
            conv.append(_se_row(run(2**9 if fast else 2**14, "sobol")))
            log(progress, "[olmc-se-mcs] Sobol reference done")
    ev = main.evaluation
    data = {
        "study": "olmc-se-mcs",
        "objective": ev.mean,
        "std": ev.std,
        "mean_se": ev.mean_se,
        "mu_k": main.mu_k,
        "t_switch": ev.t_switch_mean,
        "n_samples": n,
        "sampling": sampling,
        "seed": seed,
        "failed_samples": ev.n_failed,
        "time_s": elapsed,
        "paper_correlated": _se_row(corr) if corr is not None else None,
        "convergence": conv,
        "total_time_s": time.perf_counter() - t0,
        "settings": _settings(
            100,
            "trapezoidal",
            tolerances={"outer_xatol": DESIGN_XATOL},
            seed=seed,
            sampling=sampling,
            samples=n,
            convergence=convergence,
            inner_backend=main.settings["backend"],
            batch_size=main.settings["batch_size"],
            workers=workers,
            scheduler=scheduler,
            mu_k_fixed=mu_k,
            t_switch_definition="mean over samples of the interpolated first +/- crossing",
        ),
        "paper": PAPER["olmc-se-mcs"],
    }
    return StudyResult(data, {"main": main, "corr": corr, "bands": _bands(main, None)})


def study_olmc_se_gpc(
    *,
    mu_k: float | None = None,
    fast: bool = False,
    progress: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    convergence: bool = False,
    **_: Any,
) -> StudyResult:
    """OLMC-SE-UCCD with gPC (10³ Gauss-Hermite nodes, degree 8).

    With ``convergence`` also the grid refinement q = 4..14.
    """
    from msmpc.executors import executor_for

    from .stochastic import olmc_se

    q = 6 if fast else 10
    t0 = time.perf_counter()
    with executor_for(workers, scheduler) as ex:
        main = olmc_se("gpc", q=q, degree=min(8, q - 1), mu_k=mu_k, executor=ex,
                       xatol=DESIGN_XATOL, progress=progress)  # fmt: skip
        elapsed = time.perf_counter() - t0
        refine = []
        grids = ([4, 6] if fast else [4, 6, 8, 10, 12, 14]) if convergence else [q]
        log(progress, f"[olmc-se-gpc] {q**3} nodes done; grids {grids}")
        for qq in grids:
            r = (
                main
                if qq == q
                else olmc_se(
                    "gpc", q=qq, degree=min(8, qq - 1), mu_k=mu_k, executor=ex, xatol=DESIGN_XATOL
                )
            )
            refine.append(_se_row(r) | {"q": qq})
    ev = main.evaluation
    data = {
        "study": "olmc-se-gpc",
        "objective": ev.mean,
        "std": ev.std,
        "mu_k": main.mu_k,
        "t_switch": ev.t_switch_mean,
        "grid": [q, q, q],
        "n_nodes": q**3,
        "degree": min(8, q - 1),
        "truncation": "tensor",
        "sampling": "gauss-hermite tensor grid",
        "seed": None,
        "failed_samples": ev.n_failed,
        "time_s": elapsed,
        "grid_refinement": refine,
        "total_time_s": time.perf_counter() - t0,
        "settings": _settings(
            100,
            "trapezoidal",
            tolerances={"outer_xatol": DESIGN_XATOL},
            inner_backend=main.settings["backend"],
            workers=workers,
            scheduler=scheduler,
            mu_k_fixed=mu_k,
        ),
        "paper": PAPER["olmc-se-gpc"],
    }
    from .stochastic import se_nodes

    _, w = se_nodes("gpc", q=q)
    return StudyResult(data, {"main": main, "bands": _bands(main, w)})


def closed_loop_designs(
    *,
    fast: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Compute the open-loop designs the closed-loop systems are synthesised from."""
    from msmpc.executors import executor_for

    from .stochastic import olmc_se

    n = 1000 if fast else 10_000
    designs: dict[str, Any] = {
        "ccd": deterministic_ccd(100),
        "olmc_wcr": olmc_wcr(SASAUncertainty(), 100),
    }
    with executor_for(workers, scheduler) as ex:
        for sampling in ("independent", "paper-correlated"):
            designs[f"mcs_{sampling}"] = olmc_se("mcs", n_samples=n, sampling=sampling,
                                                 executor=ex, xatol=DESIGN_XATOL,
                                                 progress=progress)  # fmt: skip
    return designs


def _se_reference(se_result: Any, p: float) -> Any:
    """Pointwise p-th percentile of the OLMC-SE optimal control and velocity trajectories.

    Uses the trajectories :func:`~uccd.stochastic.olmc_se` kept at its optimum (no re-solve).
    """
    from .closed_loop import Reference

    sol = se_result.evaluation.solutions
    t = np.linspace(0.0, 1.0, sol.u.shape[1])
    return Reference(t, np.percentile(sol.u, p, axis=0), np.percentile(sol.x[:, :, 1], p, axis=0))


def _closed_loop_tasks(designs: dict[str, Any], n: int, dt: float, seed: int) -> list:
    """Return the 14 systems of paper Table 4 (DET-SYS, SE-SYS-p, WCR-SYS per sampling) and 3 more.

    The 3 more: SE-SYS-p for p in :data:`ENVELOPE_PERCENTILES` under the paper's sampling,
    which measure how far SE-SYS-100 (the pointwise maximum of the sample trajectories)
    depends on the last percent of the sample envelope.
    """
    from .closed_loop import Reference

    unc = SASAUncertainty()
    ccd = designs["ccd"]
    det_ref = Reference(ccd.solution.t, ccd.solution.u[:, 0], ccd.solution.x[:, 1])
    wcr = designs["olmc_wcr"]
    iw = next(
        i
        for i, r in enumerate(wcr.per_vertex)
        if r["vertex"] == wcr.worst["vertex"] and r["mu_k"] == wcr.worst["mu_k"]
    )
    ws = wcr.solutions[iw]
    wcr_ref = Reference(ws.t, ws.u[:, 0], ws.x[:, 1])
    tasks = []
    for sampling in ("independent", "paper-correlated"):
        se = designs[f"mcs_{sampling}"]
        tasks += [
            ("DET-SYS", "stochastic", sampling, det_ref, ccd.mu_k, n, seed, unc, dt),
            ("DET-SYS", "crisp", sampling, det_ref, ccd.mu_k, n, seed, unc, dt),
        ]
        tasks += [
            (f"SE-SYS-{p}", "stochastic", sampling, _se_reference(se, p), se.mu_k, n, seed, unc, dt)
            for p in (10, 50, 90, 100)
        ]
        tasks.append(("WCR-SYS", "crisp", sampling, wcr_ref, wcr.worst["mu_k"], n, seed, unc, dt))
    se = designs["mcs_paper-correlated"]
    tasks += [  # how much SE-SYS-100 depends on the envelope's last percent (not in the paper)
        (f"SE-SYS-{p:g}", "stochastic", "paper-correlated", _se_reference(se, p), se.mu_k, n,
         seed, unc, dt)
        for p in ENVELOPE_PERCENTILES
    ]  # fmt: skip
    return tasks


#: Percentiles below 100 whose references measure SE-SYS-100's dependence on the envelope.
ENVELOPE_PERCENTILES = (99.0, 99.9, 99.99)


def _is_envelope(row: dict[str, Any]) -> bool:
    """Whether a closed-loop row is one of the :data:`ENVELOPE_PERCENTILES` references."""
    return row["system"] in {f"SE-SYS-{p:g}" for p in ENVELOPE_PERCENTILES}


def study_closed_loop(
    *,
    mu_k: float | None = None,
    fast: bool = False,
    progress: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    seed: int = 1,
    designs: dict[str, Any] | None = None,
    **_: Any,
) -> StudyResult:
    """Closed-loop investigations (paper Table 4): DET-SYS, SE-SYS-p, WCR-SYS on 10⁴ samples."""
    from msmpc.executors import executor_for

    from .closed_loop import run_systems

    t0 = time.perf_counter()
    log(progress, "[closed-loop] designs (CCD, OLMC-WCR, MCS) ..." if designs is None
        else "[closed-loop] 14 closed-loop systems on the computed designs ...")  # fmt: skip
    if designs is None:
        designs = closed_loop_designs(
            fast=fast, workers=workers, scheduler=scheduler, progress=progress
        )
    t_design = time.perf_counter() - t0
    n, dt = (1000, 2e-4) if fast else (10_000, 1e-4)
    tasks = _closed_loop_tasks(designs, n, dt, seed)
    t1 = time.perf_counter()
    log(progress, f"[closed-loop] {len(tasks)} systems x {n} samples")
    with executor_for(workers, scheduler) as ex:  # all systems' campaigns share the workers
        stats = run_systems(tasks, ex, progress=progress)
    rows = []
    for task, st in zip(tasks, stats, strict=True):
        row = st.as_row() | {"sampling": task[2], "mu_k": float(task[4])}
        rows.append(row)
        log(
            progress,
            f"[closed-loop] {row['system']} {row['samples']} ({row['sampling']}): "
            f"{row['mean']:.4f} ± {row['std']:.4f}, t_settle {row['t_settle']:.3f} s",
        )
    t_sim = time.perf_counter() - t1
    main = next(r for r in rows if r["system"] == "DET-SYS" and r["samples"] == "stochastic")
    data = {
        "study": "closed-loop",
        "objective": main["mean"],
        "mu_k": main["mu_k"],
        "time_s": t_sim,
        "design_time_s": t_design,
        # the paper's 14 systems; the envelope references (not in the paper) apart
        "rows": [r for r in rows if not _is_envelope(r)],
        "envelope_rows": [r for r in rows if _is_envelope(r)],
        "samples": n,
        "seed": seed,
        "settings": _settings(
            100,
            "trapezoidal (references), BDF2 exact-saturation integrator (plant)",
            seed=seed,
            samples=n,
            integrator_dt=dt,
            k_d=1e6,
            k_p=0.0,
            t_end=5.0,
            settling="last time |xi2| > band * max|xi2|; t_settle: band 2 %, "
            "t_settle_band_0.02pct: band 0.02 %",
            hold_law="u = sat(k xi1 - K_d xi2) for t > 1 with the plant's own k",
        ),
        "paper": {"rows": PAPER["closed-loop"]},
    }
    return StudyResult(data, {"stats": stats, "tasks": tasks})
