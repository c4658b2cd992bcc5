"""do-mpc's getting-started model (three rotating discs, two motors) as a robust tree MPC
======================================================================================

The model, weights and bounds are those of do-mpc's "Getting started: MPC" notebook: 8 states
(disc angles φ1..φ3, their rates, the two motor angles), 2 inputs (the motors' set-points),
t_step = 0.1, N = 20, lterm = mterm = φ1² + φ2² + φ3², rterm 1e-2 on each input change,
``|φ_i|`` ≤ 2π, ``|u|`` ≤ 2π, x0 = π (1, 1, −1.5, 1, −1, 1, 0, 0).  The inertias of discs 1 and 2
are uncertain, each in 2.25e-4 × {1, 0.9, 1.1}: 9 realisations, discretised exactly (ZOH)
at each.  do-mpc's tree branches at every stage below n_robust (``branching="stagewise"``):
robust horizon 1 gives 9 scenarios, 2 gives 81.

Conventions mapped to msmpc: do-mpc's lterm/mterm carry no ½ (``Q = Q_N = 2 diag(1,1,1,0..)``),
its rterm r (u_k − u_{k−1})² counts k = 0 against the last applied input
(``R_delta = 2 r``, ``MPC(initial_input=0)``), its state bounds hold on x_1..x_N.

    python examples/rotating_masses.py [--robust-horizon 2] [--steps 20] [--solver auto]
                                       [--out DIR] [--fast]
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

import msmpc

C_SPRING = np.array([2.697, 2.66, 3.05, 2.86]) * 1e-3
D_DAMP = np.array([6.78, 8.01, 8.82]) * 1e-5
THETA = 2.25e-4
TAU = 1e-2
FACTORS = (1.0, 0.9, 1.1)
T_STEP = 0.1
HORIZON = 20
X0 = np.pi * np.array([1, 1, -1.5, 1, -1, 1, 0, 0])


def continuous(theta_1: float = THETA, theta_2: float = THETA) -> msmpc.LinearSystem:
    """Return the linear model with disc inertias ``theta_1``, ``theta_2`` (disc 3: nominal)."""
    c, d, t3 = C_SPRING, D_DAMP, THETA
    A = np.zeros((8, 8))
    A[0:3, 3:6] = np.eye(3)
    A[3, [0, 1, 6, 3]] = [-(c[0] + c[1]) / theta_1, c[1] / theta_1, c[0] / theta_1, -d[0] / theta_1]
    A[4, [0, 1, 2, 4]] = [c[1] / theta_2, -(c[1] + c[2]) / theta_2, c[2] / theta_2, -d[1] / theta_2]
    A[5, [1, 2, 7, 5]] = [c[2] / t3, -(c[2] + c[3]) / t3, c[3] / t3, -d[2] / t3]
    A[6, 6] = A[7, 7] = -1.0 / TAU
    B = np.zeros((8, 2))
    B[6, 0] = B[7, 1] = 1.0 / TAU
    return msmpc.LinearSystem(A, B)


def systems() -> list[msmpc.DiscreteSystem]:
    """Return the 9 realisations (θ1, θ2) ∈ 2.25e-4 × {1, 0.9, 1.1}², exact ZOH at t_step."""
    return [continuous(THETA * f1, THETA * f2).discretize(T_STEP, "zoh")
            for f1, f2 in itertools.product(FACTORS, FACTORS)]  # fmt: skip


def build_problem(robust_horizon: int = 1, horizon: int = HORIZON) -> msmpc.MultiStageProblem:
    """Build the robust problem on do-mpc's stagewise tree (9**robust_horizon scenarios)."""
    q = 2.0 * np.diag([1, 1, 1, 0, 0, 0, 0, 0.0])
    x_max = np.array([2 * np.pi] * 3 + [np.inf] * 5)
    return msmpc.MultiStageProblem(
        systems=systems(),
        horizon=horizon,
        robust_horizon=robust_horizon,
        branching="stagewise",
        stage_cost=msmpc.QuadraticCost(Q=q, R_delta=2e-2 * np.eye(2)),
        terminal_cost=msmpc.QuadraticCost(Q=q),
        u_min=-2 * np.pi,
        u_max=2 * np.pi,
        x_min=-x_max,
        x_max=x_max,
    )


def plant() -> msmpc.DiscreteSystem:
    """Return the nominal plant (both inertias nominal)."""
    return continuous().discretize(T_STEP, "zoh")


def run(robust_horizon: int = 1, steps: int = 20, solver: str = "auto"):
    """Run the closed loop from do-mpc's start, u_prev = 0 first (as do-mpc)."""
    ctrl = msmpc.MPC(build_problem(robust_horizon), solver=solver, initial_input=np.zeros(2))
    return msmpc.closed_loop(plant(), ctrl, X0, steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--robust-horizon", type=int, default=1)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--solver", default="auto")
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    parser.add_argument("--fast", action="store_true", help="5 steps (for CI)")
    args = parser.parse_args()
    res = run(args.robust_horizon, 5 if args.fast else args.steps, args.solver)
    print(
        f"{len(res.u)} steps, |phi(t_end)| = {np.abs(res.x[-1, :3]).max():.4f}, "
        f"median solve {1e3 * np.median(res.solve_time):.2f} ms"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "rotating_masses.png"
    res.plot(path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
