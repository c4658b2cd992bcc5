"""do-mpc's oscillating masses, as a robust multi-stage MPC with an uncertain input gain
=====================================================================================

The model, horizon, bounds and weights are those of do-mpc's
``examples/oscillating_masses_discrete`` (4 states, 1 input, N = 7, ``|u| <= 0.5``,
``|x| <= (4, 10, 4, 10)``, lterm = mterm = sum(x**2), rterm 1e-4 on the input change).  The input
gain is uncertain, p in {0.8, 1.0, 1.2}: x+ = A x + p B u, with robust horizon 1 (u_0 shared).

Conventions mapped to msmpc (see docs/msmpc_guide.md, "Conventions"):

* do-mpc's lterm sums k = 0..N-1 without a 1/2: ``sum(x**2)`` is ``Q = 2 I``;
* its mterm is the terminal cost at N: ``Q_N = 2 I``;
* its rterm ``r * (u_k - u_{k-1})**2`` includes k = 0 against the last applied input (zero
  at the start): ``R_delta = 2 r`` and ``u_prev = 0`` at the first step;
* its state bounds hold on the stages k = 0..N-1 of the horizon and leave the final state
  x_N free (``use_terminal_bounds=False``, its default); x_0 is fixed, so they bind
  x_1..x_{N-1}: msmpc's ``terminal_state_bounds=False``;
* its start is ``np.random.seed(99); np.random.uniform(-3, 3)`` of shape (4, 1), drawn the
  same way here (:func:`initial_state`).

    python examples/oscillating_masses.py [--steps 50] [--out DIR] [--fast]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import msmpc

A = np.array(
    [
        [0.763, 0.460, 0.115, 0.020],
        [-0.899, 0.763, 0.420, 0.115],
        [0.115, 0.020, 0.763, 0.460],
        [0.420, 0.115, -0.899, 0.763],
    ]
)
B = np.array([[0.014], [0.063], [0.221], [0.367]])
GAINS = (1.0, 0.8, 1.2)
HORIZON = 7
X_MAX = np.array([4.0, 10.0, 4.0, 10.0])
RTERM = 1e-4


def build_problem(gains=GAINS, robust_horizon=1) -> msmpc.MultiStageProblem:
    """Build the robust oscillating-masses problem, one scenario per gain."""
    return msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(A, g * B) for g in gains],
        horizon=HORIZON,
        robust_horizon=robust_horizon,
        stage_cost=msmpc.QuadraticCost(Q=2 * np.eye(4), R_delta=[[2 * RTERM]]),
        terminal_cost=msmpc.QuadraticCost(Q=2 * np.eye(4)),
        u_min=-0.5,
        u_max=0.5,
        x_min=-X_MAX,
        x_max=X_MAX,
        terminal_state_bounds=False,  # do-mpc's default: x_N free
    )


def initial_state(seed: int = 99) -> np.ndarray:
    """Random start in [-3, 3]^4, drawn as do-mpc's example draws it (its legacy generator)."""
    return np.random.RandomState(seed).uniform(-3.0, 3.0, size=(4, 1)).ravel()


def run(steps: int = 50, seed: int = 99) -> msmpc.ClosedLoopResult:
    """Run the closed loop on the nominal plant (gain 1); u_prev = 0 first, as in do-mpc."""
    controller = msmpc.MPC(build_problem(), initial_input=np.zeros(1))
    return msmpc.closed_loop(msmpc.DiscreteSystem(A, B), controller, initial_state(seed), steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    parser.add_argument("--fast", action="store_true", help="10 steps (for CI)")
    args = parser.parse_args()
    result = run(10 if args.fast else args.steps)
    cost = float(np.sum(result.x**2))
    print(
        f"{len(result.u)} steps, sum x^2 = {cost:.4f}, max |u| = {np.abs(result.u).max():.3f}, "
        f"median solve {1e3 * np.median(result.solve_time):.3f} ms"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "oscillating_masses.png"
    result.plot(path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
