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
* ``peers`` — the peers' own small examples, as the nominal set: TinyMPC's constrained
  cart-pole and hovering quadrotor, qpmpc's double integrator, python-control's aircraft;
  ``auto`` must give the floor's loop (1e-6), PIQP's loop is reported.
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

    python benchmarks/small_problems.py
        [--table nominal|peers|oscillating|existing|breakdown|rule|all] [--repeat R] [--json PATH]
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

TABLES = ("nominal", "peers", "oscillating", "existing", "breakdown", "rule")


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
        u_min=-0.5, u_max=0.5, x_min=-om.X_MAX, x_max=om.X_MAX, terminal_state_bounds=False,
    )  # fmt: skip
    return prob, om.initial_state(), 60


NOMINAL = {
    "spring-mass N=20": lambda: spring_mass(20),
    "spring-mass N=99": lambda: spring_mass(99),
    "4-state N=30": four_state,
}


# ---- the peers' own small examples (their data; the conventions mapped to msmpc's ½) --------
def cart_pole() -> tuple[msmpc.MultiStageProblem, np.ndarray, int]:
    """TinyMPC's constrained cart-pole: 100 Hz, N = 20, |u| <= 0.45, to x_ref = (1, 0, 0, 0)."""
    A = np.array([[1.0, 0.01, 0.0, 0.0], [0.0, 1.0, 0.039, 0.0], [0.0, 0.0, 1.002, 0.01],
                  [0.0, 0.0, 0.458, 1.002]])  # fmt: skip
    B = np.array([[0.0], [0.02], [0.0], [0.067]])
    Q, R = np.diag([10.0, 1.0, 10.0, 1.0]), np.array([[1.0]])
    prob = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(A, B)], horizon=20,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=R), terminal_cost=msmpc.QuadraticCost(Q=Q),
        u_min=-0.45, u_max=0.45, x_ref=[1.0, 0.0, 0.0, 0.0],
    )  # fmt: skip
    return prob, np.array([0.5, 0.0, 0.0, 0.0]), 200


def quadrotor() -> tuple[msmpc.MultiStageProblem, np.ndarray, int]:
    """TinyMPC's hovering quadrotor (12 states, 4 inputs, 20 Hz, N = 20, |u| <= 2)."""
    A = np.eye(12)
    A[0, 4], A[0, 6], A[0, 10] = 0.024525, 0.05, 0.0002044
    A[1, 3], A[1, 7], A[1, 9] = -0.024525, 0.05, -0.0002044
    A[2, 8] = 0.05
    A[3, 9], A[4, 10], A[5, 11] = 0.025, 0.025, 0.025
    A[6, 4], A[6, 10] = 0.981, 0.0122625
    A[7, 3], A[7, 9] = -0.981, -0.0122625
    B = np.array([
        [-0.0007069, 0.0007773, 0.0007091, -0.0007795], [0.0007034, 0.0007747, -0.0007042,
        -0.0007739], [0.0052554] * 4, [-0.1720966, -0.1895213, 0.1722891, 0.1893288],
        [-0.1729419, 0.1901740, 0.1734809, -0.1907131], [0.0123423, -0.0045148, -0.0174024,
        0.0095748], [-0.0565520, 0.0621869, 0.0567283, -0.0623632], [0.0562756, 0.0619735,
        -0.0563386, -0.0619105], [0.2102143] * 4, [-13.7677303, -15.1617018, 13.7831318,
        15.1463003], [-13.8353509, 15.2139209, 13.8784751, -15.2570451], [0.9873856,
        -0.3611820, -1.3921880, 0.7659845],
    ])  # fmt: skip
    Q = np.diag([100.0, 100.0, 100.0, 4.0, 4.0, 400.0, 4.0, 4.0, 4.0, 2.0408163, 2.0408163, 4.0])
    prob = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(A, B)], horizon=20,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=4.0 * np.eye(4)),
        terminal_cost=msmpc.QuadraticCost(Q=Q), u_min=-2.0, u_max=2.0,
    )  # fmt: skip
    x0 = np.zeros(12)
    x0[:3] = (0.5, -0.5, 0.3)  # a displaced hover (our choice of start)
    return prob, x0, 100


def double_integrator() -> tuple[msmpc.MultiStageProblem, np.ndarray, int]:
    """Build qpmpc's double integrator: N = 18 over 3 s, |u| <= 1, 2, 1 by thirds, goal (2.5, 0).

    qpmpc's cost ``|x_N - goal|^2 + 1e-8 sum |u_k|^2`` is ``Q_N = 2 I``, ``R = 2e-8 I``.
    """
    T = 3.0 / 18
    A, B = np.array([[1.0, T], [0.0, 1.0]]), np.array([[T**2 / 2], [T]])
    bound = np.array([1.0] * 6 + [2.0] * 6 + [1.0] * 6)[:, None]
    prob = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(A, B)], horizon=18,
        stage_cost=msmpc.QuadraticCost(R=[[2e-8]]),
        terminal_cost=msmpc.QuadraticCost(Q=2.0 * np.eye(2)), u_min=-bound, u_max=bound,
        x_ref=[2.5, 0.0],
    )  # fmt: skip
    return prob, np.zeros(2), 40


def aircraft() -> tuple[msmpc.MultiStageProblem, np.ndarray, int]:
    """python-control's (MPT3's) aircraft: 5 states, 2 inputs, h = 0.2, N = 6, to (x_d, u_d).

    Its cost weights the outputs, ``Q = C^T diag(10, 10, 10, 10) C``, ``R = diag(3, 2)``,
    at every time point including the last (``Q_N = Q``), around the equilibrium of
    ``u_d = (0.8, -0.3)``; inputs within ±(5, 6).
    """
    A = np.array([[0.99, 0.01, 0.18, -0.09, 0], [0, 0.94, 0, 0.29, 0], [0, 0.14, 0.81, -0.9, 0],
                  [0, -0.2, 0, 0.95, 0], [0, 0.09, 0, 0, 0.9]])  # fmt: skip
    B = np.array([[0.01, -0.02], [-0.14, 0], [0.05, -0.2], [0.02, 0], [-0.01, 0]])
    C = np.array([[0, 1, 0, 0, -1], [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [1, 0, 0, 0, 0]])
    u_d = np.array([0.8, -0.3])
    x_d = np.linalg.solve(np.eye(5) - A, B @ u_d)
    Q = C.T @ np.diag([10.0] * 4) @ C
    prob = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(A, B)], horizon=6,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=np.diag([3.0, 2.0])),
        terminal_cost=msmpc.QuadraticCost(Q=Q), u_min=[-5.0, -6.0], u_max=[5.0, 6.0],
        x_ref=x_d, u_ref=u_d,
    )  # fmt: skip
    return prob, np.zeros(5), 60


PEERS = {
    "cart-pole (TinyMPC)": cart_pole,
    "quadrotor (TinyMPC)": quadrotor,
    "double integrator (qpmpc)": double_integrator,
    "aircraft (python-control)": aircraft,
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
    zero = np.zeros((nx, nx))
    Qs = [zero if sc.Q is None else sc.Q] * N + [tc.Q]
    H = np.kron(np.eye(N), sc.R)
    F = np.zeros((N * nu, nx))
    x_ref, u_ref = getattr(prob, "references", (None, None))  # the problem's own references
    x_ref = np.zeros((N + 1, nx)) if x_ref is None else x_ref
    f_ref = -np.kron(np.eye(N), sc.R) @ (np.zeros(N * nu) if u_ref is None else u_ref.ravel())
    for k in range(N + 1):
        H += Gam[k].T @ Qs[k] @ Gam[k]
        F += Gam[k].T @ Qs[k] @ Phi[k]
        f_ref -= Gam[k].T @ Qs[k] @ x_ref[k]
    x_lo, x_up = (bnd[0] for bnd in prob.state_bounds)  # scenario 0, stages 1..N
    rows = [(k, j) for k in range(1, N + 1) for j in range(nx)
            if np.isfinite(x_lo[k - 1, j]) or np.isfinite(x_up[k - 1, j])]  # fmt: skip
    C = np.array([Gam[k][j] for k, j in rows]).reshape(len(rows), N * nu)
    E = np.array([Phi[k][j] for k, j in rows]).reshape(len(rows), nx)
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
        model.update(f=F @ x + f_ref, bupper=up, blower=lo)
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


def nominal_rows(repeat: int, cases: dict | None = None) -> list[dict]:
    """Time the floor, auto and PIQP loops; auto must give the floor's loop (1e-6).

    PIQP must too on the nominal set; on the peers' cases its loop is reported (a certified
    step differs by up to its tolerance, which an unstable or ill-conditioned plant carries
    over the loop).
    """
    rows = []
    for name, build in (NOMINAL if cases is None else cases).items():
        prob, x0, steps = build()
        plant = (prob.A[0, 0], prob.B[0, 0])
        makers = {
            "floor": lambda p=prob: floor_controller(p),
            "auto": lambda p=prob: msmpc.MPC(p),
            "piqp": lambda p=prob: msmpc.MPC(p, solver="piqp"),
        }
        fresh = {k: m() for k, m in makers.items()}  # the loops compared before any timing
        xs = {k: timed_loop(getattr(c, "step", c), x0, steps, plant)[1] for k, c in fresh.items()}
        diff = float(np.abs(xs["auto"] - xs["floor"]).max())
        piqp_diff = float(np.abs(xs["auto"] - xs["piqp"]).max())
        if cases is None:
            diff = max(diff, piqp_diff)
        if diff > 1e-6:
            raise SystemExit(f"{name}: the loops disagree ({diff:.2e}); not timing")
        t, paths = interleaved_medians(makers, x0, steps, plant, repeat)
        rows.append({
            "case": name, "path": "+".join(paths["auto"]), "floor_us": 1e6 * t["floor"],
            "auto_us": 1e6 * t["auto"], "piqp_us": 1e6 * t["piqp"],
            "auto_over_floor": t["auto"] / t["floor"], "piqp_over_auto": t["piqp"] / t["auto"],
            "piqp_over_floor": t["piqp"] / t["floor"], "max_state_diff": diff,
            "piqp_state_diff": piqp_diff,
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
        u_min=-0.5, u_max=0.5, x_min=-om.X_MAX, x_max=om.X_MAX, terminal_state_bounds=False,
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
    "peers": [("case", "case", ""), ("path", "auto path", ""), ("floor_us", "floor µs", ".1f"),
              ("auto_us", "auto µs", ".1f"), ("piqp_us", "PIQP µs", ".1f"),
              ("auto_over_floor", "auto / floor", ".2f"),
              ("piqp_over_auto", "PIQP / auto", ".1f"),
              ("max_state_diff", "auto vs floor max Δx", ".1e"),
              ("piqp_state_diff", "PIQP loop vs auto max Δx", ".1e")],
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

RUNNERS = {"nominal": nominal_rows, "peers": lambda repeat: nominal_rows(repeat, PEERS),
           "oscillating": oscillating_rows, "existing": existing_rows,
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
