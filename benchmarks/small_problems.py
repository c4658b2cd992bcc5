"""The small-problem path: condensed DAQP against sparse PIQP, a bare floor, and do-mpc.

Tables (all ratios are of times measured side by side in this one process; the nominal and
existing tables interleave their ``--repeat`` rounds over the controllers and keep each one's
fastest per-step median, as this machine's speed drifts by 10-40 % within minutes):

* ``nominal`` — S = 1 regulation loops: spring–mass (m = 1, k = 2, c = 0.4, h = 0.1,
  |u| <= 2, |v| <= 1.5) with N = 20 and N = 99, and the 4-state oscillating masses with
  N = 30.  Per-step wall time of ``MPC(solver="auto")``, of ``solver="piqp"``, and of the
  *floor*: a bare warm-started ``daqp.Model`` loop whose condensed QP is written here from
  the textbook prediction matrices (``x_k = A^k x0 + sum_j A^(k-1-j) B u_j``), updating only
  ``f`` and the state-row bounds per step.  All three must give the same closed loop (1e-6).
* ``oscillating`` — do-mpc's linear example with an uncertain coupling stiffness
  (c in {0.8, 1.0, 1.2} times the nominal coupling of ``A``), robust horizon 1, 2, 3 on
  do-mpc's stagewise tree (3, 9, 27 scenarios), 50 steps: msmpc ``auto`` against do-mpc 5
  (IPOPT, tol 1e-12) after both reach the same closed loop to 1e-6.
* ``existing`` — the cases of ``vs_dompc.py`` (paper MSC shrinking loop, receding 20,
  16-scenario grid) and the oscillating masses: ``auto`` against the better of ``piqp``
  and ``daqp`` (``auto`` must be within 10 %).
* ``breakdown`` — per step: data (condensed vectors), DAQP solve, certificate and
  recovery, with DAQP iterations, for each nominal and oscillating case.
* ``rule`` — the calibration of :data:`msmpc.solvers.auto.DENSE_WORK_LIMIT`: both paths on
  a sweep of horizons and scenario counts, with ``n_w (n_w + m)`` and the faster path.

    python benchmarks/small_problems.py [--table nominal|oscillating|existing|breakdown|rule|all]
        [--repeat R] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, sasa_grid_problem, table, write_json

import msmpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import oscillating_masses as om

TABLES = ("nominal", "oscillating", "existing", "breakdown", "rule")


# ---- the nominal set ---------------------------------------------------------------------
def spring_mass(N: int) -> tuple[msmpc.MultiStageProblem, np.ndarray, int]:
    """Spring–mass regulation from x0 = (1.8, 0): the velocity limit and |u| bind."""
    sys_ = msmpc.LinearSystem([[0.0, 1.0], [-2.0, -0.4]], [[0.0], [1.0]]).discretize(0.1, "zoh")
    Q, R = np.diag([20.0, 1.0]), np.array([[0.1]])
    prob = msmpc.MultiStageProblem(
        systems=[sys_], horizon=N, stage_cost=msmpc.QuadraticCost(Q=Q, R=R),
        terminal_cost=msmpc.QuadraticCost(Q=10 * Q), u_min=-2.0, u_max=2.0,
        x_min=[-np.inf, -1.5], x_max=[np.inf, 1.5],
    )  # fmt: skip
    return prob, np.array([1.8, 0.0]), 60


def four_state(N: int = 30) -> tuple[msmpc.MultiStageProblem, np.ndarray, int]:
    """Build the nominal oscillating masses (S = 1), quadratic input cost instead of R_delta."""
    prob = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(om.A, om.B)], horizon=N,
        stage_cost=msmpc.QuadraticCost(Q=2 * np.eye(4), R=[[0.02]]),
        terminal_cost=msmpc.QuadraticCost(Q=2 * np.eye(4)),
        u_min=-0.5, u_max=0.5, x_min=-om.X_MAX, x_max=om.X_MAX,
    )  # fmt: skip
    return prob, om.initial_state(), 60


NOMINAL = {
    "spring-mass N=20": lambda: spring_mass(20),
    "spring-mass N=99": lambda: spring_mass(99),
    "4-state N=30": four_state,
}


def floor_controller(prob: msmpc.MultiStageProblem):
    """Build a bare condensed DAQP loop from the textbook prediction matrices."""
    import daqp

    A, B = prob.A[0, 0], prob.B[0, 0]
    N, nx, nu = prob.horizon, prob.nx, prob.nu
    sc, tc = prob.stage_cost, prob.terminal_cost
    Phi = np.zeros((N + 1, nx, nx))
    Gam = np.zeros((N + 1, nx, N * nu))
    Phi[0] = np.eye(nx)
    for k in range(N):
        Phi[k + 1] = A @ Phi[k]
        Gam[k + 1] = A @ Gam[k]
        Gam[k + 1][:, k * nu : (k + 1) * nu] = B
    Qs = [sc.Q] * N + [tc.Q]
    H = np.kron(np.eye(N), sc.R)
    F = np.zeros((N * nu, nx))
    for k in range(N + 1):
        H += Gam[k].T @ Qs[k] @ Gam[k]
        F += Gam[k].T @ Qs[k] @ Phi[k]
    x_lo, x_up = (bnd[0] for bnd in prob.state_bounds)  # scenario 0, stages 1..N
    rows = [(k, j) for k in range(1, N + 1) for j in range(nx)
            if np.isfinite(x_lo[k - 1, j]) or np.isfinite(x_up[k - 1, j])]  # fmt: skip
    C = np.array([Gam[k][j] for k, j in rows])
    E = np.array([Phi[k][j] for k, j in rows])
    c_up = np.array([x_up[k - 1, j] for k, j in rows])
    c_lo = np.array([x_lo[k - 1, j] for k, j in rows])
    u_lo, u_up = prob.input_bounds
    b_up0, b_lo0 = np.concatenate([u_up.ravel(), c_up]), np.concatenate([u_lo.ravel(), c_lo])
    n_simple = N * nu
    model = daqp.Model()
    model.setup(H, np.zeros(N * nu), C, b_up0.copy(), b_lo0.copy(), np.zeros(b_up0.size, np.int32))

    def step(x):
        shift = E @ x
        up, lo = b_up0.copy(), b_lo0.copy()
        up[n_simple:] -= shift
        lo[n_simple:] -= shift
        model.update(f=F @ x, bupper=up, blower=lo)
        w = model.solve()[0]
        return w[:nu]

    return step


def timed_loop(step, x0, steps, plant) -> tuple[np.ndarray, np.ndarray]:
    """Per-step wall times and the closed-loop states of ``step`` on ``plant`` (A, B)."""
    A, B = plant
    x, xs, times = np.asarray(x0, float), [np.asarray(x0, float)], []
    for _ in range(steps):
        t0 = time.perf_counter()
        u = step(x)
        times.append(time.perf_counter() - t0)
        x = A @ x + B @ np.ravel(u)
        xs.append(x)
    return np.array(times), np.array(xs)


def run_controller(make, x0, steps, plant, repeat):
    """Median per-step time over ``repeat`` loops (after one warm-up loop) and the states."""
    ctrl = make()
    step = ctrl.step if hasattr(ctrl, "step") else ctrl
    timed_loop(step, x0, steps, plant)  # set-up and warm-up
    runs = []
    for _ in range(repeat):
        if hasattr(ctrl, "reset"):
            ctrl.reset()
        runs.append(timed_loop(step, x0, steps, plant))
    times = np.concatenate([r[0] for r in runs])
    return float(np.median(times)), runs[0][1], ctrl


def nominal_rows(repeat: int) -> list[dict]:
    rows = []
    for name, build in NOMINAL.items():
        prob, x0, steps = build()
        plant = (prob.A[0, 0], prob.B[0, 0])
        makers = {
            "floor": lambda p=prob: floor_controller(p),
            "auto": lambda p=prob: msmpc.MPC(p),
            "piqp": lambda p=prob: msmpc.MPC(p, solver="piqp"),
        }
        fresh = {k: m() for k, m in makers.items()}  # the loops compared before any timing
        xs = {k: timed_loop(getattr(c, "step", c), x0, steps, plant)[1] for k, c in fresh.items()}
        diff = max(np.abs(xs["auto"] - xs["floor"]).max(), np.abs(xs["auto"] - xs["piqp"]).max())
        if diff > 1e-6:
            raise SystemExit(f"{name}: the loops disagree ({diff:.2e}); not timing")
        t, paths = interleaved_medians(makers, x0, steps, plant, repeat)
        rows.append({
            "case": name, "path": "+".join(paths["auto"]), "floor_us": 1e6 * t["floor"],
            "auto_us": 1e6 * t["auto"], "piqp_us": 1e6 * t["piqp"],
            "auto_over_floor": t["auto"] / t["floor"], "piqp_over_auto": t["piqp"] / t["auto"],
            "piqp_over_floor": t["piqp"] / t["floor"], "max_state_diff": diff,
        })  # fmt: skip
        print(f"[nominal] {name}: {rows[-1]['auto_us']:.1f} us auto", file=sys.stderr)
    return rows


# ---- do-mpc's oscillating masses, uncertain coupling ----------------------------------------
COUPLINGS = (1.0, 0.8, 1.2)
OM_STEPS = 50


def coupled_A(c: float) -> np.ndarray:
    """Return ``A`` with its off-diagonal (coupling) blocks scaled by ``c``."""
    A = om.A.copy()
    A[:2, 2:] *= c
    A[2:, :2] *= c
    return A


def oscillating_problem(robust_horizon: int) -> msmpc.MultiStageProblem:
    return msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(coupled_A(c), om.B) for c in COUPLINGS],
        horizon=om.HORIZON, robust_horizon=robust_horizon, branching="stagewise",
        stage_cost=msmpc.QuadraticCost(Q=2 * np.eye(4), R_delta=[[2 * om.RTERM]]),
        terminal_cost=msmpc.QuadraticCost(Q=2 * np.eye(4)),
        u_min=-0.5, u_max=0.5, x_min=-om.X_MAX, x_max=om.X_MAX,
    )  # fmt: skip


def dompc_controller(robust_horizon: int):
    """do-mpc's controller of the coupling case (``vs_dompc``'s set-up, another parameter)."""
    import vs_dompc

    A_off = np.zeros((4, 4))
    A_off[:2, 2:], A_off[2:, :2] = om.A[:2, 2:], om.A[2:, :2]
    mpc = vs_dompc.build_dompc_oscillating(
        rhs=lambda x, u, c: (om.A - A_off) @ x + c * (A_off @ x) + om.B @ u,
        values=COUPLINGS, robust_horizon=robust_horizon,
    )  # fmt: skip
    mpc.x0 = om.initial_state().reshape(-1, 1)
    mpc.u0 = np.zeros((1, 1))
    mpc.set_initial_guess()
    return lambda xk: mpc.make_step(np.asarray(xk).reshape(-1, 1))


def oscillating_rows(repeat: int) -> list[dict]:
    warnings.filterwarnings("ignore")
    plant, x0, rows = (om.A, om.B), om.initial_state(), []
    for r in (1, 2, 3):
        prob = oscillating_problem(r)
        t_ms, xs_ms, ctrl = run_controller(
            lambda p=prob: msmpc.MPC(p, initial_input=np.zeros(1)), x0, OM_STEPS, plant, repeat
        )
        t_piqp, _, _ = run_controller(
            lambda p=prob: msmpc.MPC(p, initial_input=np.zeros(1), solver="piqp"), x0, OM_STEPS,
            plant, repeat,
        )  # fmt: skip
        dm_times, xs_dm = timed_loop(dompc_controller(r), x0, OM_STEPS, plant)
        diff = float(np.abs(xs_ms - xs_dm).max())
        if diff > 1e-6:
            raise SystemExit(f"oscillating r={r}: msmpc and do-mpc disagree ({diff:.2e})")
        t_dm = float(np.median(dm_times[1:]))
        rows.append({
            "robust_horizon": r, "scenarios": prob.n_scenarios, "path": ctrl.records[-1].solver,
            "msmpc_us": 1e6 * t_ms, "piqp_us": 1e6 * t_piqp, "dompc_ms": 1e3 * t_dm,
            "dompc_over_msmpc": t_dm / t_ms, "piqp_over_auto": t_piqp / t_ms,
            "max_state_diff": diff,
        })  # fmt: skip
        print(f"[oscillating] r={r}: {t_dm / t_ms:.0f}x faster than do-mpc", file=sys.stderr)
    return rows


# ---- every existing case: auto picks the better path ---------------------------------------
def existing_cases() -> dict:
    import vs_dompc

    cases = {}
    for case in ("shrinking", "receding20", "grid16"):
        prob, mode = vs_dompc.msmpc_problem(case)
        P = vs_dompc.plant()
        cases[f"vs_dompc {case}"] = (prob, mode, np.zeros(2), vs_dompc.H_STEPS if
                                     mode == "shrinking" else 99, (P.A, P.B), None)  # fmt: skip
    cases["oscillating (gain)"] = (om.build_problem(), "receding", om.initial_state(), 50,
                                   (om.A, om.B), np.zeros(1))  # fmt: skip
    cases["oscillating (coupling) r=1"] = (
        oscillating_problem(1),
        "receding",
        om.initial_state(),
        50,
        (om.A, om.B),
        np.zeros(1),
    )
    return cases


def existing_rows(repeat: int) -> list[dict]:
    """``auto`` against both forced paths, interleaved: this machine drifts by 10-40 %."""
    rows = []
    for name, (prob, mode, x0, steps, plant, u0) in existing_cases().items():
        times, paths = interleaved_medians(
            controllers(prob, mode, u0, ("auto", "piqp", "daqp")), x0, steps, plant, repeat
        )
        best = min(times["piqp"], times["daqp"])
        rows.append({
            "case": name, "auto_path": "+".join(paths["auto"]), "auto_ms": 1e3 * times["auto"],
            "piqp_ms": 1e3 * times["piqp"], "daqp_ms": 1e3 * times["daqp"],
            "auto_over_best": times["auto"] / best,
        })  # fmt: skip
        print(f"[existing] {name}: auto/best = {rows[-1]['auto_over_best']:.2f}", file=sys.stderr)
    return rows


def controllers(prob, mode: str, u0, solvers) -> dict:
    """Factories of ``MPC(prob, mode, solver=s, initial_input=u0)`` per solver name."""
    return {s: (lambda s=s: msmpc.MPC(prob, mode=mode, solver=s, initial_input=u0))
            for s in solvers}  # fmt: skip


def interleaved_medians(makers: dict, x0, steps, plant, repeat) -> tuple[dict, dict]:
    """Per controller, the fastest of ``repeat`` per-step medians, the rounds interleaved."""
    ctrls = {name: make() for name, make in makers.items()}
    steppers = {name: getattr(c, "step", c) for name, c in ctrls.items()}  # the floor: a function
    for step in steppers.values():
        timed_loop(step, x0, steps, plant)  # set-up and warm-up
    best = dict.fromkeys(ctrls, np.inf)
    for _ in range(repeat):
        for name, ctrl in ctrls.items():
            if hasattr(ctrl, "reset"):
                ctrl.reset()
            times = timed_loop(steppers[name], x0, steps, plant)[0]
            best[name] = min(best[name], float(np.median(times)))
    paths = {name: sorted({_path_name(r.solver, c) for r in c.records})
             for name, c in ctrls.items() if hasattr(c, "records")}  # fmt: skip
    return best, paths


def _path_name(solver: str, ctrl) -> str:
    """``"piqp (reduced)"`` for ``auto``'s PIQP steps on reduced QPs (msmpc.qp.reduced)."""
    horizons = getattr(ctrl, "horizons", {}).values()
    reduced = any(h.reduction is not None and h.reduction[2] is not None for h in horizons)
    return "piqp (reduced)" if solver == "piqp" and reduced else solver


# ---- breakdown ------------------------------------------------------------------------------
def breakdown_rows(repeat: int) -> list[dict]:
    """Time of each part of a condensed step, measured inside the controller's records."""
    rows = []
    cases = {name: build() for name, build in NOMINAL.items()}
    for r in (1, 2, 3):
        cases[f"oscillating coupling r={r}"] = (oscillating_problem(r), om.initial_state(), 50)
    for name, (prob, x0, steps) in cases.items():
        u0 = np.zeros(1) if prob.stage_cost.R_delta is not None else None
        plant = (prob.A[0, 0], prob.B[0, 0])
        t_step, _, ctrl = run_controller(lambda p=prob, u=u0: msmpc.MPC(p, initial_input=u), x0,
                                         steps, plant, repeat)  # fmt: skip
        recs = ctrl.records
        plan_t = _median_time(lambda c=ctrl: c.last_plan, 20)
        qp = ctrl.horizons[(prob.horizon, False)].qp
        in_solver = float(np.median([r.setup_time + r.solve_time for r in recs]))
        rows.append({
            "case": name, "step_us": 1e6 * t_step,
            "n_w": ctrl.daqp_workspace.condensed(qp).n_variables if ctrl.daqp_workspace else None,
            "data_us": 1e6 * float(np.median([r.setup_time for r in recs])),
            "solve_us": 1e6 * float(np.median([r.solve_time for r in recs])),
            "rest_us": 1e6 * (t_step - in_solver),
            "iterations": float(np.mean([r.iterations for r in recs])),
            "plan_recovery_us": 1e6 * plan_t,
        })  # fmt: skip
    return rows


def _median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


# ---- calibration of the rule ------------------------------------------------------------------
def rule_rows(repeat: int) -> list[dict]:
    from msmpc.solvers.auto import DENSE_WORK_LIMIT, condensed_size

    rows = []
    sweep = [("spring-mass", N, 1) for N in (10, 40, 99, 250, 500, 1000)]
    sweep += [("oscillating coupling", N, r) for N in (7, 15, 30) for r in (1, 3)]
    sweep += [("oscillating coupling", N, 1) for N in (60, 120)]
    sweep += [("SASA grid", N, S) for N, S in ((20, 4), (40, 4), (99, 4), (20, 16))]
    for family, N, r in sweep:
        if family == "spring-mass":
            prob, x0, _ = spring_mass(N)
            u0, mode, steps = None, "receding", 30
        elif family == "oscillating coupling":
            prob = oscillating_problem(r).with_options(horizon=N) if N != om.HORIZON else \
                oscillating_problem(r)  # fmt: skip
            x0, u0, mode, steps = om.initial_state(), np.zeros(1), "receding", 30
        else:
            prob = sasa_grid_problem(r, N)
            x0, u0, mode, steps = np.zeros(2), None, "receding", 30
        plant = (prob.A[0, 0], prob.B[0, 0])
        times, paths = interleaved_medians(
            controllers(prob, mode, u0, ("piqp", "daqp", "auto")), x0, steps, plant, repeat
        )
        qp = msmpc.qp.assemble(prob)
        n_w, m = condensed_size(qp)
        rows.append({
            "family": family, "N": N, "S or r": r, "n_w": n_w, "m": m, "work": n_w * (n_w + m),
            "piqp_us": 1e6 * times["piqp"], "daqp_us": 1e6 * times["daqp"],
            "auto_us": 1e6 * times["auto"],
            "faster": "daqp" if times["daqp"] < times["piqp"] else "piqp",
            "auto": "+".join(paths["auto"]), "limit": DENSE_WORK_LIMIT,
        })  # fmt: skip
        print(f"[rule] {family} N={N} {r}: {rows[-1]['faster']}", file=sys.stderr)
    return rows


COLUMNS = {
    "nominal": [("case", "case", ""), ("path", "auto path", ""), ("floor_us", "floor µs", ".1f"),
                ("auto_us", "auto µs", ".1f"), ("piqp_us", "PIQP µs", ".1f"),
                ("auto_over_floor", "auto / floor", ".2f"),
                ("piqp_over_auto", "PIQP / auto", ".1f"),
                ("piqp_over_floor", "PIQP / floor", ".1f")],
    "oscillating": [("robust_horizon", "r", ""), ("scenarios", "S", ""), ("path", "path", ""),
                    ("msmpc_us", "msmpc µs", ".1f"), ("piqp_us", "PIQP µs", ".1f"),
                    ("dompc_ms", "do-mpc ms", ".2f"),
                    ("dompc_over_msmpc", "do-mpc / msmpc", ".0f"),
                    ("max_state_diff", "max Δx", ".1e")],
    "existing": [("case", "case", ""), ("auto_path", "auto path", ""),
                 ("auto_ms", "auto ms", ".3f"),
                 ("piqp_ms", "PIQP ms", ".3f"), ("daqp_ms", "DAQP ms", ".3f"),
                 ("auto_over_best", "auto / best", ".2f")],
    "breakdown": [("case", "case", ""), ("n_w", "n_w", ""), ("step_us", "step µs", ".1f"),
                  ("data_us", "data µs", ".1f"), ("solve_us", "DAQP µs", ".1f"),
                  ("rest_us", "certificate + rest µs", ".1f"), ("iterations", "iterations", ".2f"),
                  ("plan_recovery_us", "Plan recovery µs", ".0f")],
    "rule": [("family", "family", ""), ("N", "N", ""), ("S or r", "S or r", ""), ("n_w", "n_w", ""),
             ("m", "m", ""), ("work", "n_w (n_w + m)", ""), ("piqp_us", "PIQP µs", ".1f"),
             ("daqp_us", "DAQP µs", ".1f"), ("faster", "faster", ""), ("auto", "auto", ""),
             ("auto_us", "auto µs", ".1f")],
}  # fmt: skip

RUNNERS = {"nominal": nominal_rows, "oscillating": oscillating_rows, "existing": existing_rows,
           "breakdown": breakdown_rows, "rule": rule_rows}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", choices=(*TABLES, "all"), default="all")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/small_problems.json"))
    args = parser.parse_args()
    blas = limit_blas_threads()
    chosen = TABLES if args.table == "all" else (args.table,)
    tables = {}
    for name in chosen:
        rows = RUNNERS[name](args.repeat)
        tables[name] = rows
        print(f"\n### {name}\n\n{table(rows, COLUMNS[name])}\n", flush=True)
    write_json(args.json, {"machine": machine(), "blas": blas, "repeat": args.repeat,
                           "tables": tables})  # fmt: skip


if __name__ == "__main__":
    main()
