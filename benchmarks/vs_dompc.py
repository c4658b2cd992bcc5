"""msmpc versus do-mpc (CasADi + IPOPT) and a naive rebuild baseline on the same closed loops.

Cases (true plant k = mu_k = 3, J = 1, x0 = 0, 99 steps of h = 1/99):

* ``shrinking`` — the MSC-WCR problem: 4 (k, J) vertices, n_robust = 1, exact ZOH, terminal
  cost −ξ1 + 100 ξ2² per scenario, per-scenario terminal bound ξ1 ≤ 1/k_v, shrinking horizon
  to t = 1.  do-mpc has no shrinking horizon: it gets a fixed 99-step horizon whose stages past
  t = 1 are frozen through a time-varying parameter (``active``: x⁺ = x + active·(A x + B u − x)),
  so its terminal state is the state at t = 1.
* ``receding20`` — the same scenarios and costs with a receding 20-step horizon.
* ``grid16`` — 16 scenarios (4 × 4 grid of k and J), shrinking horizon as above.
* ``oscillating`` — do-mpc's own linear example (``examples/oscillating_masses_discrete``:
  4 states, N = 7, |u| ≤ 0.5, |x| ≤ (4, 10, 4, 10), lterm = mterm = Σx², rterm 1e-4) with an
  uncertain input gain p ∈ {1.0, 0.8, 1.2} and n_robust = 1; 50 receding steps on the nominal
  plant from do-mpc's random start.  Mapping: Q = Q_N = 2I (no ½ in do-mpc), R_Δ = 2·1e-4
  with do-mpc's u_prev = 0 at the first step (``MPC(initial_input=0)``).  msmpc's problem
  is :func:`examples.oscillating_masses.build_problem`.

How do-mpc is set up (do-mpc 5): a ``discrete`` model whose right-hand side is the closed-form
ZOH of the oscillator, ``A_d = [[cos ωh, sin ωh/ω], [−ω sin ωh, cos ωh]]``,
``B_d = [(1 − cos ωh)/k, sin ωh/(ωJ)]``, ω = √(k/J) (identical to msmpc's matrix exponential);
uncertain parameters k, J through ``set_uncertainty_values`` (all combinations, equal weights);
``mterm`` = −ξ1 + 100 ξ2²; input bounds ±1; the per-scenario terminal bound is appended to the
low-level ``nlp_cons`` between ``prepare_nlp()`` and ``create_nlp()`` (``set_nl_cons`` acts on
x_0..x_{N−1} only); IPOPT with tol 1e-10, no output.  Both tools must reach the same final state
(1e-5) before any time is reported.

    pip install -e ".[bench]"   # do-mpc, casadi
    python benchmarks/vs_dompc.py [--repeat R] [--cases shrinking,receding20,grid16] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, table, write_json

import msmpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import oscillating_masses as om

H_STEPS = 99
OM_STEPS = 50
OM_PLANT = (om.A, om.B)
DT = 1.0 / H_STEPS


def scenarios(case: str) -> np.ndarray:
    if case == "grid16":
        return np.array(
            [(k, j) for k in np.linspace(2.4, 3.6, 4) for j in np.linspace(0.55, 1.45, 4)]
        )
    return np.array([(k, j) for k in (2.4, 3.6) for j in (0.55, 1.45)])


def msmpc_problem(case: str) -> tuple[msmpc.MultiStageProblem, str]:
    kj = scenarios(case)
    horizon, mode = (20, "receding") if case == "receding20" else (H_STEPS, "shrinking")
    systems = [
        msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(DT, "zoh")
        for k, j in kj
    ]
    prob = msmpc.MultiStageProblem(
        systems=systems,
        horizon=horizon,
        robust_horizon=1,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
        u_min=-1.0,
        u_max=1.0,
        terminal_x_max=np.column_stack([1.0 / kj[:, 0], np.full(len(kj), np.inf)]),
    )
    return prob, mode


def plant() -> msmpc.DiscreteSystem:
    return msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(DT, "zoh")


def run_msmpc(case: str, repeat: int):
    prob, mode = msmpc_problem(case)
    t0 = time.process_time(), time.perf_counter()
    ctrl = msmpc.MPC(prob, mode=mode)
    first = msmpc.closed_loop(plant(), ctrl, [0.0, 0.0], H_STEPS)
    setup = (time.process_time() - t0[0], time.perf_counter() - t0[1])
    P = plant()
    runs = []
    for _ in range(repeat):
        ctrl.reset()
        runs.append(_timed_loop(lambda x, k: ctrl.step(x), np.zeros(2), H_STEPS, (P.A, P.B)))
    assert np.allclose(runs[0][2], first.x, atol=1e-10)
    return setup, runs


def run_naive(case: str, repeat: int):
    import qpsolvers

    prob, mode = msmpc_problem(case)
    P = plant()

    def step(x, t):  # rebuild the QP from scratch every step
        qp = msmpc.qp.assemble(prob.shrink(t) if mode == "shrinking" else prob)
        z = qpsolvers.solve_qp(
            qp.P, qp.q, None, None, qp.A, qp.with_initial_state(x), qp.lb, qp.ub, solver="piqp"
        )
        return z[qp.index.u[0, 0]]

    return [_timed_loop(step, np.zeros(2), H_STEPS, (P.A, P.B)) for _ in range(repeat)]


def build_dompc(case: str):
    import casadi as ca
    import do_mpc

    kj = scenarios(case)
    model = do_mpc.model.Model("discrete")
    x1 = model.set_variable("_x", "x1")
    x2 = model.set_variable("_x", "x2")
    u = model.set_variable("_u", "u")
    k = model.set_variable("_p", "k")
    J = model.set_variable("_p", "J")
    active = model.set_variable("_tvp", "active")
    w = ca.sqrt(k / J)
    c, s = ca.cos(w * DT), ca.sin(w * DT)
    x1n = c * x1 + s / w * x2 + (1 - c) / k * u
    x2n = -w * s * x1 + c * x2 + s / (w * J) * u
    model.set_rhs("x1", x1 + active * (x1n - x1))
    model.set_rhs("x2", x2 + active * (x2n - x2))
    model.setup()
    horizon = 20 if case == "receding20" else H_STEPS
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = horizon
    mpc.settings.n_robust = 1
    mpc.settings.t_step = DT
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {
        "ipopt.print_level": 0,
        "print_time": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": 1e-10,
    }
    mpc.set_objective(mterm=-x1 + 100 * x2**2, lterm=ca.DM(0))
    mpc.set_rterm(u=0)
    mpc.bounds["lower", "_u", "u"] = -1.0
    mpc.bounds["upper", "_u", "u"] = 1.0
    mpc.set_uncertainty_values(k=np.unique(kj[:, 0]), J=np.unique(kj[:, 1]))
    tvp = mpc.get_tvp_template()
    shrinking = case != "receding20"

    def tvp_fun(t_now):
        step = int(np.round(float(np.asarray(t_now).ravel()[0]) / DT))
        for kk in range(horizon + 1):
            tvp["_tvp", kk, "active"] = 1.0 if (not shrinking or step + kk < H_STEPS) else 0.0
        return tvp

    mpc.set_tvp_fun(tvp_fun)
    mpc.prepare_nlp()
    n_s = mpc.n_combinations
    for sc in range(n_s):  # per-scenario terminal bound k_s * x1(N) <= 1
        xN = mpc.opt_x["_x", horizon, sc, -1]
        ps = mpc.opt_p["_p", sc]
        mpc.nlp_cons.append(ps[0] * xN[0])
        mpc.nlp_cons_lb.append(np.array([-np.inf]))
        mpc.nlp_cons_ub.append(np.array([1.0]))
    mpc.create_nlp()
    return mpc


def run_dompc(case: str, repeat: int):
    warnings.filterwarnings("ignore")
    t0 = time.process_time(), time.perf_counter()
    mpc = build_dompc(case)
    setup = (time.process_time() - t0[0], time.perf_counter() - t0[1])
    P = plant()
    runs = []
    for _ in range(repeat):
        mpc.reset_history()
        mpc.t0 = 0.0
        mpc.x0 = np.zeros((2, 1))
        mpc.set_initial_guess()
        runs.append(
            _timed_loop(
                lambda x, k: mpc.make_step(x.reshape(-1, 1)), np.zeros(2), H_STEPS, (P.A, P.B)
            )
        )
    return setup, runs


def run_msmpc_oscillating(repeat: int):
    t0 = time.process_time(), time.perf_counter()
    ctrl = msmpc.MPC(om.build_problem(), initial_input=np.zeros(1))
    first = msmpc.closed_loop(msmpc.DiscreteSystem(om.A, om.B), ctrl, om.initial_state(), OM_STEPS)
    setup = (time.process_time() - t0[0], time.perf_counter() - t0[1])
    runs = []
    for _ in range(repeat):
        ctrl.reset()
        runs.append(_timed_loop(lambda x, k: ctrl.step(x), om.initial_state(), OM_STEPS, OM_PLANT))
    assert np.allclose(runs[0][2], first.x, atol=1e-10)
    return setup, runs


def _timed_loop(step, x0, steps, plant):
    """Run ``step(x, k)`` on ``plant`` (A, B); CPU and wall time per step, and the states."""
    A, B = plant
    cpu, wall, x = [], [], np.asarray(x0, dtype=float)
    xs = [x]
    for k in range(steps):
        c0, w0 = time.process_time(), time.perf_counter()
        u = np.asarray(step(x, k)).ravel()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
        x = A @ x + B @ u
        xs.append(x)
    return np.array(cpu), np.array(wall), np.array(xs)


def build_dompc_oscillating(rhs=None, values=om.GAINS, robust_horizon: int = 1):
    """do-mpc's oscillating-masses MPC with one uncertain parameter ``p``.

    ``rhs(x, u, p)`` is the model's right-hand side (default: uncertain input gain,
    ``A x + p B u``); ``values`` the parameter's scenario values; ``robust_horizon`` do-mpc's
    ``n_robust`` (its stagewise tree).
    """
    import casadi as ca
    import do_mpc

    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", shape=(4, 1))
    u = model.set_variable("_u", "u", shape=(1, 1))
    p = model.set_variable("_p", "p")
    model.set_rhs("x", (rhs or (lambda x, u, p: om.A @ x + p * (om.B @ u)))(x, u, p))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = om.HORIZON
    mpc.settings.n_robust = robust_horizon
    mpc.settings.t_step = 0.5
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {
        "ipopt.print_level": 0,
        "print_time": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": 1e-12,
    }
    cost = ca.sum1(x**2)
    mpc.set_objective(mterm=cost, lterm=cost)
    mpc.set_rterm(u=om.RTERM)
    mpc.bounds["lower", "_x", "x"] = -om.X_MAX
    mpc.bounds["upper", "_x", "x"] = om.X_MAX
    mpc.bounds["lower", "_u", "u"] = -0.5
    mpc.bounds["upper", "_u", "u"] = 0.5
    mpc.set_uncertainty_values(p=np.array(values))
    mpc.setup()
    return mpc


def run_dompc_oscillating(repeat: int):
    warnings.filterwarnings("ignore")
    t0 = time.process_time(), time.perf_counter()
    mpc = build_dompc_oscillating()
    setup = (time.process_time() - t0[0], time.perf_counter() - t0[1])
    runs = []
    for _ in range(repeat):
        mpc.reset_history()
        mpc.t0 = 0.0
        mpc.x0 = om.initial_state().reshape(-1, 1)
        mpc.u0 = np.zeros((1, 1))
        mpc.set_initial_guess()
        runs.append(
            _timed_loop(
                lambda x, k: mpc.make_step(x.reshape(-1, 1)), om.initial_state(), OM_STEPS, OM_PLANT
            )
        )
    return setup, runs


def summarise(tool, case, setup, runs):
    cpu = np.concatenate([r[0] for r in runs])
    wall = np.concatenate([r[1] for r in runs])
    total = np.median([r[1].sum() for r in runs])
    return {
        "case": case,
        "tool": tool,
        "setup_s": setup[1] if setup else float("nan"),
        "cpu_median_ms": 1e3 * float(np.median(cpu)),
        "cpu_max_ms": 1e3 * float(np.max(cpu)),
        "wall_median_ms": 1e3 * float(np.median(wall)),
        "wall_max_ms": 1e3 * float(np.max(wall)),
        "loop_s": float(total),
        "x_final": runs[0][2][-1].tolist(),
    }


def oscillating_rows(repeat: int) -> list[dict]:
    """Run the oscillating-masses case: same closed loop to 1e-5 first, then per-step times."""
    ms_setup, ms_runs = run_msmpc_oscillating(repeat)
    dm_setup, dm_runs = run_dompc_oscillating(repeat)
    diff = float(np.max(np.abs(ms_runs[0][2] - dm_runs[0][2])))
    print(f"[oscillating] max |x_msmpc - x_dompc| over the loop = {diff:.2e}", flush=True)
    if diff > 1e-5:
        raise SystemExit(f"oscillating: the tools disagree ({diff:.2e}): not timing")
    r_ms = summarise("msmpc", "oscillating", ms_setup, ms_runs)
    r_dm = summarise("do-mpc (IPOPT)", "oscillating", dm_setup, dm_runs)
    for r in (r_ms, r_dm):
        r["dompc_over_tool_cpu"] = r_dm["cpu_median_ms"] / r["cpu_median_ms"]
        r["max_state_diff_vs_msmpc"] = diff if r is r_dm else 0.0
    return [r_ms, r_dm]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--cases", default="shrinking,receding20,grid16,oscillating")
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/vs_dompc.json"))
    args = parser.parse_args()
    blas = limit_blas_threads()
    rows = []
    for case in args.cases.split(","):
        if case == "oscillating":
            rows += oscillating_rows(args.repeat)
            continue
        ms_setup, ms_runs = run_msmpc(case, args.repeat)
        dm_setup, dm_runs = run_dompc(case, args.repeat)
        nv_runs = run_naive(case, args.repeat)
        diff = float(np.max(np.abs(ms_runs[0][2] - dm_runs[0][2])))
        diff_naive = float(np.max(np.abs(ms_runs[0][2] - nv_runs[0][2])))
        print(
            f"[{case}] max |x_msmpc - x_dompc| = {diff:.2e}, vs naive {diff_naive:.2e}", flush=True
        )
        if diff > 1e-5 or diff_naive > 1e-6:
            raise SystemExit(
                f"{case}: the tools disagree (do-mpc {diff:.2e}, naive {diff_naive:.2e}): "
                "not timing"
            )
        r_ms = summarise("msmpc", case, ms_setup, ms_runs)
        r_dm = summarise("do-mpc (IPOPT)", case, dm_setup, dm_runs)
        r_nv = summarise("naive rebuild + qpsolvers", case, None, nv_runs)
        for r in (r_ms, r_dm, r_nv):
            r["dompc_over_tool_cpu"] = r_dm["cpu_median_ms"] / r["cpu_median_ms"]
            r["max_state_diff_vs_msmpc"] = float(
                np.max(np.abs(np.array(r["x_final"]) - np.array(r_ms["x_final"])))
            )
        rows += [r_ms, r_dm, r_nv]
    cols = [
        ("case", "case", ""),
        ("tool", "tool", ""),
        ("setup_s", "setup [s]", ".3f"),
        ("cpu_median_ms", "CPU/step median [ms]", ".3f"),
        ("cpu_max_ms", "CPU/step max [ms]", ".3f"),
        ("wall_median_ms", "wall/step median [ms]", ".3f"),
        ("wall_max_ms", "wall/step max [ms]", ".3f"),
        ("loop_s", "loop [s]", ".4f"),
        ("dompc_over_tool_cpu", "do-mpc/tool (CPU)", ".1f"),
    ]
    print(table(rows, cols))
    import casadi
    import do_mpc

    write_json(
        args.json,
        {
            "benchmark": "vs_dompc",
            "machine": machine(),
            "blas": blas,
            "versions": {"do_mpc": do_mpc.__version__, "casadi": casadi.__version__},
            "settings": vars(args) | {"json": str(args.json)},
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
