"""msmpc's MovingHorizonEstimator versus do-mpc's MHE on do-mpc's own MHE example.

do-mpc's ``examples/rotating_oscillating_masses_mhe_mpc``: three discs and two motors
(8 states, motor time constant 0.01 s), t_step 0.1 s, collocation (Radau, degree 2), the
disc angles and the two motor set-points measured with noise of standard deviation 1e-2,
the inertia Θ1 estimated (start 1e-4, true 2.25e-4, bounds [1e-5, 1e-3]), MHE horizon 10,
no process noise, weights P_x = 1e-4 I, P_v = diag(1, 1, 1, 20, 20), P_p = 1, bounds
|u| ≤ 5 and |dφ| ≤ 6.  Mapped to msmpc: ``arrival="fixed"`` (do-mpc's arrival cost),
R_v = I, R_u = I / 20 (the measured inputs are estimated), P0 = 1e4 I, P_p = 1.

Both estimators get the same data: the plant (the model integrated by ``solve_ivp``,
Θ = 2.25e-4) driven by a fixed input sequence within the bounds (the example's MPC is not
needed to compare estimators), its measurements with do-mpc's noise (seed 99).  do-mpc's
MHE always solves a full window, so both start once the first 10 measurements exist: from
then on each window is the same problem (do-mpc's ``x_prev``/``p_est_prev`` are the previous
window's estimates, as msmpc's fixed arrival cost).  do-mpc runs IPOPT at 1e-12 (to compare
solutions, not stopping points) and at its default tolerance (for the time).

    pip install -e ".[bench]"   # do-mpc, casadi
    python benchmarks/mhe_vs_dompc.py [--steps 40] [--json PATH]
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

C_SPRING = np.array([2.697, 2.66, 3.05, 2.86]) * 1e-3
D_DAMP = np.array([6.78, 8.01, 8.82]) * 1e-5
TAU, T_STEP, HORIZON = 1e-2, 0.1, 10
THETA_TRUE, THETA_START = 2.25e-4, 1e-4
NOISE = 1e-2
P_V = np.array([1.0, 1.0, 1.0, 20.0, 20.0])
P_X = 1e-4
COLUMNS = [
    ("tool", "tool", ""), ("step_ms_median", "step median (ms)", ".2f"),
    ("step_ms_p95", "step p95 (ms)", ".2f"), ("max_state_diff", "max x̂ diff", ".1e"),
    ("max_theta_rel_diff", "max Θ̂ diff / Θ", ".1e"),
    ("final_theta", "final Θ̂1", ".4e"), ("speedup", "speed-up", ".1f"),
]  # fmt: skip


def rhs(x, u, p):
    """Return ẋ of the example's model: x = (φ1..φ3, dφ1..dφ3, φm1, φm2), p = (Θ1, Θ2, Θ3)."""
    c, d = C_SPRING, D_DAMP
    phi, dphi, phi_m = x[0:3], x[3:6], x[6:8]
    return np.array([
        dphi[0], dphi[1], dphi[2],
        (-c[0] * (phi[0] - phi_m[0]) - c[1] * (phi[0] - phi[1]) - d[0] * dphi[0]) / p[0],
        (-c[1] * (phi[1] - phi[0]) - c[2] * (phi[1] - phi[2]) - d[1] * dphi[1]) / p[1],
        (-c[2] * (phi[2] - phi[1]) - c[3] * (phi[2] - phi_m[1]) - d[2] * dphi[2]) / p[2],
        (u[0] - phi_m[0]) / TAU, (u[1] - phi_m[1]) / TAU,
    ])  # fmt: skip


def model() -> msmpc.NonlinearSystem:
    """Return the continuous model with its three inertias as parameters."""
    return msmpc.NonlinearSystem(rhs, nx=8, nu=2, n_params=3)


def data(steps: int, seed: int = 99):
    """Return inputs, measured inputs, the measurements of x_1.. and the true states x_0.."""
    rng = np.random.RandomState(seed)
    x = rng.rand(8) - 0.5  # the example's x0_true
    plant = msmpc.ContinuousPlant(model(), T_STEP, p=[THETA_TRUE] * 3, method="LSODA",
                                  rtol=1e-10, atol=1e-12)  # fmt: skip
    k = np.arange(steps)
    us = np.column_stack([np.sin(0.21 * k), 0.8 * np.cos(0.13 * k + 0.4)])  # |dφ| < 6
    xs, ys, u_meas = [x], [], []
    for i in range(steps):
        x = plant(x, us[i], i)
        xs.append(x)
        v = NOISE * rng.randn(5)
        ys.append(x[:3] + v[:3])  # φ measured at x_{i+1} ...
        u_meas.append(us[i] + v[3:])  # ... with the input applied over the interval
    return us, np.array(u_meas), np.array(ys), np.array(xs)


def msmpc_estimator() -> msmpc.MovingHorizonEstimator:
    """do-mpc's MHE in msmpc's terms (module docstring)."""
    inf = np.inf
    return msmpc.MovingHorizonEstimator(
        model(), HORIZON, np.hstack([np.eye(3), np.zeros((3, 5))]), np.diag(1 / P_V[:3]),
        dt=T_STEP, p=[THETA_START, THETA_TRUE, THETA_TRUE], estimate=[0], arrival="fixed",
        x0=np.zeros(8), P0=np.eye(8) / P_X, P_p=[1.0], R_u=np.diag(1 / P_V[3:]),
        u_min=-5.0, u_max=5.0, x_min=[-inf] * 3 + [-6.0] * 3 + [-inf] * 2,
        x_max=[inf] * 3 + [6.0] * 3 + [inf] * 2, p_min=[1e-5], p_max=[1e-3],
        iterations=30, tol=1e-10,
    )  # fmt: skip


def dompc_estimator(ipopt_tol: float | None = None):
    """do-mpc's MHE of the example (its model, settings, weights, bounds); returns (mhe, window).

    ``window`` is the array (HORIZON, 5) the MHE's measurement function reads.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import casadi as ca
        import do_mpc
    m = do_mpc.model.Model("continuous", "SX")
    names = ["phi_1", "phi_2", "phi_3", "dphi_1", "dphi_2", "dphi_3", "phi_m_1", "phi_m_2"]
    x = [m.set_variable("_x", n) for n in names]
    u = [m.set_variable("_u", n) for n in ("phi_m_set_1", "phi_m_set_2")]
    p = [m.set_variable("_p", n) for n in ("Theta_1", "Theta_2", "Theta_3")]
    m.set_meas("phi_meas", ca.vertcat(*x[:3]))
    m.set_meas("phi_m_set_meas", ca.vertcat(*u))
    for name, expr in zip(names, rhs(x, u, p), strict=True):
        m.set_rhs(name, expr)
    m.setup()
    mhe = do_mpc.estimator.MHE(m, ["Theta_1"])
    mhe.settings.n_horizon, mhe.settings.t_step = HORIZON, T_STEP
    mhe.settings.collocation_type, mhe.settings.collocation_deg = "radau", 2
    mhe.settings.collocation_ni = 1
    mhe.settings.store_full_solution = False
    mhe.settings.supress_ipopt_output()
    if ipopt_tol is not None:
        mhe.settings.nlpsol_opts["ipopt.tol"] = ipopt_tol
    mhe.set_default_objective(P_X * np.eye(8), np.diag(P_V), np.eye(1))
    p_template = mhe.get_p_template()
    p_template["Theta_2"] = p_template["Theta_3"] = THETA_TRUE
    mhe.set_p_fun(lambda t: p_template)
    window = np.zeros((HORIZON, 5))
    y_template = mhe.get_y_template()

    def y_fun(t):
        for k in range(HORIZON):
            y_template["y_meas", k] = window[k]
        return y_template

    mhe.set_y_fun(y_fun)
    for name in ("phi_m_set_1", "phi_m_set_2"):
        mhe.bounds["lower", "_u", name], mhe.bounds["upper", "_u", name] = -5.0, 5.0
    for name in ("dphi_1", "dphi_2", "dphi_3"):
        mhe.bounds["lower", "_x", name], mhe.bounds["upper", "_x", name] = -6.0, 6.0
    mhe.bounds["lower", "_p_est", "Theta_1"], mhe.bounds["upper", "_p_est", "Theta_1"] = 1e-5, 1e-3
    mhe.setup()
    mhe.x0, mhe.p_est0 = np.zeros(8), THETA_START
    mhe.set_initial_guess()
    return mhe, window


def run_msmpc(steps: int):
    """Run msmpc's MHE; its estimates at T = HORIZON..steps: (x̂, Θ̂, step times, MHE)."""
    _, u_meas, ys, xs = data(steps)
    mhe = msmpc_estimator()
    mhe.correct(xs[0][:3])  # y at x_0: outside the fixed arrival's measurements
    out, theta, times = [], [], []
    for T in range(1, steps + 1):
        t0 = time.perf_counter()
        mhe.predict(u_meas[T - 1])
        x_hat = mhe.correct(ys[T - 1])
        if T >= HORIZON:
            times.append(time.perf_counter() - t0)
            out.append(x_hat)
            theta.append(mhe.theta_estimate[0])
    return np.array(out), np.array(theta), np.array(times), mhe


def run_dompc(steps: int, ipopt_tol: float | None = None):
    """Run do-mpc's MHE at the same times on the same measurements: (x̂, Θ̂, step times)."""
    _, u_meas, ys, _ = data(steps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mhe, window = dompc_estimator(ipopt_tol)
        out, theta, times = [], [], []
        for T in range(HORIZON, steps + 1):
            window[:] = np.hstack([ys[T - HORIZON : T], u_meas[T - HORIZON : T]])
            t0 = time.perf_counter()
            x_hat = np.ravel(mhe.make_step(window[-1]))
            times.append(time.perf_counter() - t0)
            out.append(x_hat)
            theta.append(float(np.ravel(mhe.p_est0.cat.full())[0]))  # data["_p"] lags a step
    return np.array(out), np.array(theta), np.array(times)


def compare(steps: int) -> list[dict]:
    ms = run_msmpc(steps)
    peers = {"do-mpc, IPOPT 1e-12": run_dompc(steps, 1e-12), "do-mpc": run_dompc(steps)}
    reference = peers["do-mpc, IPOPT 1e-12"]
    rows = []
    for tool, (x_hat, theta, times) in {"msmpc MHE": ms[:3], **peers}.items():
        rows.append({
            "tool": tool, "step_ms_median": 1e3 * float(np.median(times)),
            "step_ms_p95": 1e3 * float(np.percentile(times, 95)),
            "max_state_diff": float(np.abs(x_hat - reference[0]).max()),
            "max_theta_rel_diff": float(np.abs(theta - reference[1]).max() / THETA_TRUE),
            "final_theta": float(theta[-1]),
        })  # fmt: skip
    dm = next(r for r in rows if r["tool"] == "do-mpc")
    for r in rows:
        r["speedup"] = dm["step_ms_median"] / r["step_ms_median"]
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/mhe_vs_dompc.json"))
    args = parser.parse_args(argv)
    threads = limit_blas_threads()
    rows = compare(args.steps)
    print("(x̂, Θ̂ differences: from do-mpc with IPOPT at 1e-12; speed-up: over do-mpc)")
    print(table(rows, COLUMNS))
    write_json(args.json, {"machine": machine(), "threads": threads, "steps": args.steps,
                           "rows": rows})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
