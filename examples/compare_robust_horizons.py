"""Compare robust horizons in closed loop
======================================

A double integrator with an uncertain gain,
x+ = [[1, h], [0, 1]] x + g [h^2/2, h] u + w,  g in {0.7, 1, 1.3},  ``|u| <= 1``,
``|velocity| <= 1``, an additive disturbance w drawn per loop (seeded).  The same
campaign — 40 true plants with gains sampled in [0.7, 1.3], regulation from
x0 = (2, 0) — runs once per robust horizon (do-mpc's stagewise tree: 3, 9, 27
scenarios); the table gives the closed-loop cost, constraint violation, fallback steps
and time per step, the figure their comparison.

    python examples/compare_robust_horizons.py [--fast] [--workers N] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import msmpc
from msmpc.executors import executor_for
from msmpc.experiments import compare_robust_horizons

H = 0.2
A = np.array([[1.0, H], [0.0, 1.0]])
B = np.array([[H * H / 2], [H]])
STEPS = 40


def disturbance(i: int, rng: np.random.Generator) -> np.ndarray:
    """Loop ``i``'s disturbance sequence (small velocity kicks), from the campaign's seed."""
    return np.column_stack([np.zeros(STEPS), 0.02 * rng.standard_normal(STEPS)])


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--fast", action="store_true", help="8 plants, robust horizons 1, 2")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    args = parser.parse_args()

    problem = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(A, g * B, E=np.eye(2)) for g in (0.7, 1.0, 1.3)],
        horizon=15,
        robust_horizon=1,
        branching="stagewise",
        stage_cost=msmpc.QuadraticCost(Q=np.diag([1.0, 0.1]), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0])),
        u_min=-1.0,
        u_max=1.0,
        x_min=[-np.inf, -1.0],
        x_max=[np.inf, 1.0],
    )
    gains = np.random.default_rng(3).uniform(0.7, 1.3, 8 if args.fast else 40)
    plants = [msmpc.DiscreteSystem(A, g * B, E=np.eye(2)) for g in gains]
    settings = [1, 2] if args.fast else [None, 1, 2, 3]
    with executor_for(args.workers) as executor:
        result = compare_robust_horizons(
            problem, settings, plants, [2.0, 0.0], STEPS, disturbances=disturbance,
            executor=executor, seed=11,
        )  # fmt: skip
    print(result.to_markdown())
    args.out.mkdir(parents=True, exist_ok=True)
    result.plot(args.out / "robust_horizon_comparison.png")
    result.save(args.out / "robust_horizon_comparison.npz")
    print(f"figure and results in {args.out}")


if __name__ == "__main__":
    main()
