"""do-mpc's CSTR, as robust multi-stage MPC by successive linearisation
====================================================================

The model, bounds, weights and uncertain parameters are those of do-mpc's ``examples/CSTR``
(Klatt & Engell's reactor, 4 states C_a, C_b, T_R, T_K, inputs F and Q_dot, sampling time
0.005 h, horizon 20, robust horizon 1, alpha in {1, 1.05, 0.95} x beta in {1, 1.1, 0.9}:
9 scenarios).  Mapping to msmpc:

* do-mpc's lterm = mterm = (C_b - 0.6)^2 without a 1/2: ``Q = Q_N = 2 e_2 e_2^T`` with
  ``x_ref = (., 0.6, ., .)``;
* its rterm F: 0.1, Q_dot: 1e-3 on the change of the *scaled* inputs (do-mpc scales F by
  100 and Q_dot by 2000, and its rterm acts on the scaled variables; k = 0 against the last
  input, 0 at the start): ``R_delta = diag(2 * 0.1 / 100**2, 2 * 1e-3 / 2000**2)``,
  ``initial_input = 0``;
* both weigh each scenario's stage and rate terms by 1/9 and its slack penalty by 1;
* its soft T_R <= 140 with penalty 1e2 on the slack: a soft ``LinearConstraint`` with
  ``soft_penalty = 1e2`` (exact L1 penalty, like do-mpc's linear slack cost); do-mpc checks
  its nonlinear constraints at x_0..x_{N-1} (x_0 is fixed), so ``stages=range(1, N)``;
* its state bounds leave x_N free (``use_terminal_bounds=False``, its default):
  ``terminal_state_bounds=False``.

The true plant is the nonlinear model integrated by ``solve_ivp`` (``msmpc.ContinuousPlant``).

    python examples/cstr.py [--steps 50] [--out DIR] [--alpha 1.0 --beta 1.0] [--fast]
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

import msmpc
from msmpc.control.successive_linearization import SuccessiveLinearizationMPC

# constants of do-mpc's template_model.py
K0_AB, K0_BC, K0_AD = 1.287e12, 1.287e12, 9.043e9
E_A_AB, E_A_BC, E_A_AD = 9758.3, 9758.3, 8560.0
H_R_AB, H_R_BC, H_R_AD = 4.2, -11.0, -41.85
RHO, CP, CP_K = 0.9342, 3.01, 2.0
A_R, V_R, M_K = 0.215, 10.01, 5.0
T_IN, K_W = 130.0, 4032.0
C_A0 = (5.7 + 4.5) / 2.0

DT = 0.005
HORIZON = 20
X0 = np.array([0.8, 0.5, 134.14, 130.0])
U0 = np.zeros(2)
ALPHAS = (1.0, 1.05, 0.95)
BETAS = (1.0, 1.1, 0.9)
C_B_REF = 0.6
X_MIN = np.array([0.1, 0.1, 50.0, 50.0])
X_MAX = np.array([2.0, 2.0, np.inf, 140.0])
U_MIN = np.array([5.0, -8500.0])
U_MAX = np.array([100.0, 0.0])
T_R_MAX, T_R_PENALTY = 140.0, 1e2
RTERM = np.array([0.1, 1e-3])
U_SCALING = np.array([100.0, 2000.0])


def rhs(x, u, p):
    """CSTR right-hand side (numpy; complex-safe, so Jacobians are by complex step)."""
    c_a, c_b, t_r, t_k = x
    f_in, q_dot = u
    alpha, beta = p
    k_1 = beta * K0_AB * np.exp(-E_A_AB / (t_r + 273.15))
    k_2 = K0_BC * np.exp(-E_A_BC / (t_r + 273.15))
    k_3 = K0_AD * np.exp(-alpha * E_A_AD / (t_r + 273.15))
    t_dif = t_r - t_k
    return np.array(
        [
            f_in * (C_A0 - c_a) - k_1 * c_a - k_3 * c_a**2,
            -f_in * c_b + k_1 * c_a - k_2 * c_b,
            (k_1 * c_a * H_R_AB + k_2 * c_b * H_R_BC + k_3 * c_a**2 * H_R_AD) / (-RHO * CP)
            + f_in * (T_IN - t_r)
            + (K_W * A_R * (-t_dif)) / (RHO * CP * V_R),
            (q_dot + K_W * A_R * t_dif) / (M_K * CP_K),
        ]
    )


def model() -> msmpc.NonlinearSystem:
    """Return the continuous CSTR with parameters p = (alpha, beta)."""
    return msmpc.NonlinearSystem(rhs, nx=4, nu=2, n_params=2)


def parameter_grid() -> np.ndarray:
    """do-mpc's scenarios: every combination of the alpha and beta values (9 x 2)."""
    return np.array(list(itertools.product(ALPHAS, BETAS)))


def build_problem(systems) -> msmpc.MultiStageProblem:
    """Build the robust CSTR problem on the given linearisations (one per parameter value)."""
    Q = np.diag([0.0, 2.0, 0.0, 0.0])
    return msmpc.MultiStageProblem(
        systems=systems,
        horizon=HORIZON,
        robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=Q, R_delta=np.diag(2 * RTERM / U_SCALING**2)),
        terminal_cost=msmpc.QuadraticCost(Q=Q),
        u_min=U_MIN,
        u_max=U_MAX,
        x_min=X_MIN,
        x_max=X_MAX,
        terminal_state_bounds=False,
        constraints=[
            msmpc.LinearConstraint(
                F=[[0.0, 0.0, 1.0, 0.0]],
                upper=T_R_MAX,
                stages=range(1, HORIZON),
                soft=True,
                name="T_R",
            )
        ],
        soft_penalty=T_R_PENALTY,
    )


def build_controller(linearization: str = "current", **options) -> SuccessiveLinearizationMPC:
    """Successive-linearisation multi-stage MPC, first linearised at (X0, U0)."""
    m = model()
    params = parameter_grid()
    problem = build_problem(m.linearize_scenarios(X0, U0, params, dt=DT))
    return SuccessiveLinearizationMPC(
        m, problem, parameters=params, dt=DT, linearization=linearization,
        initial_input=U0, **options,
    )  # fmt: skip


def x_reference() -> np.ndarray:
    """State reference: only C_b is weighted."""
    return np.array([0.0, C_B_REF, 0.0, 0.0])


def true_plant(alpha: float = 1.0, beta: float = 1.0) -> msmpc.ContinuousPlant:
    """Return the nonlinear plant at (alpha, beta), integrated by solve_ivp (LSODA)."""
    return msmpc.ContinuousPlant(model(), DT, p=[alpha, beta], method="LSODA")


def closed_loop_cost(x: np.ndarray, u: np.ndarray) -> float:
    r"""do-mpc's objective on a realised trajectory, steps 0..T-1 plus the final state.

    :math:`\sum_k (C_{b,k} - 0.6)^2 + \sum_k r^\top ((u_k - u_{k-1}) / s_u)^2` with do-mpc's
    input scaling :math:`s_u`, plus the soft-bound penalty :math:`10^2 \max(0, T_R - 140)`.
    """
    track = float(np.sum((x[:, 1] - C_B_REF) ** 2))
    du = np.diff(np.vstack([U0, u]), axis=0) / U_SCALING
    soft = T_R_PENALTY * float(np.sum(np.maximum(x[:, 2] - T_R_MAX, 0.0)))
    return track + float(np.sum(du**2 * RTERM)) + soft


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--alpha", type=float, default=1.0)
    parser.add_argument("--beta", type=float, default=1.0)
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    parser.add_argument("--fast", action="store_true", help="10 steps (a smoke run)")
    args = parser.parse_args()
    steps = 10 if args.fast else args.steps
    ctrl = build_controller()
    result = msmpc.closed_loop(
        true_plant(args.alpha, args.beta), ctrl, X0, steps, reference=x_reference()
    )
    x, u = result.x, result.u
    print(f"closed-loop cost {closed_loop_cost(x, u):.6g}")
    print(f"max T_R {x[:, 2].max():.3f} (soft bound {T_R_MAX})")
    print(f"final C_b {x[-1, 1]:.4f} (reference {C_B_REF})")
    print(f"median step {1e3 * np.median(result.step_time):.2f} ms "
          f"(linearisation {1e3 * np.median(ctrl.linearize_time):.2f} ms)")  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "cstr_closed_loop.png"
    result.plot(path, time_unit="h", state_labels=["$C_a$", "$C_b$", "$T_R$", "$T_K$"],
                input_labels=["$F$", r"$\dot Q$"])  # fmt: skip
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
