"""Setpoint tracking with an input-rate limit, an uncertain gain and a step disturbance
====================================================================================

A mass (position, velocity) whose actuator gain lies in [0.7, 1.3] is driven by robust MPC
(robust horizon 1, the two gain vertices times the two vertices of the disturbance set
w in [-0.3, 0.3]: 4 scenarios).  At step 30 the position setpoint changes from 0 to 1 (the
controller sees it coming through its reference preview); from step 70 a constant force
w = 0.25 pushes the mass.  The input is limited to ``|u| <= 1.5`` and ``|u_k - u_{k-1}| <= 0.15``.
Each step writes only data into the cached QP: state, previous input, reference window.
Under the constant disturbance a small offset remains (about 6 %): the model knows w only
as a set; offset-free tracking needs a disturbance estimate (an integrating disturbance model).

    python examples/setpoint_tracking.py [--fast] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import msmpc

DT, HORIZON = 0.1, 25


def mass(gain: float) -> msmpc.LinearSystem:
    return msmpc.LinearSystem([[0, 1], [0, -0.5]], [[0], [gain]], E=[[0], [1]])


def build_problem() -> msmpc.MultiStageProblem:
    return msmpc.MultiStageProblem(
        systems=[mass(g).discretize(DT) for g in (0.7, 1.3)],
        disturbance=msmpc.Box(lower=[-0.3], upper=[0.3]),
        horizon=HORIZON,
        robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=np.diag([20.0, 1.0]), R=[[0.01]], R_delta=[[1.0]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([200.0, 10.0])),
        u_min=-1.5,
        u_max=1.5,
        du_min=-0.15,
        du_max=0.15,
        x_min=[-0.2, -2.0],
        x_max=[1.15, 2.0],
        soft_state=True,  # a disturbance may push past the limits: penalise, never fail
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--fast", action="store_true", help="shorter simulation")
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    args = parser.parse_args()
    steps = 60 if args.fast else 120
    reference = np.zeros((steps + HORIZON + 1, 2))
    reference[30:, 0] = 1.0
    disturbance = np.zeros((steps, 1))
    disturbance[70:] = 0.25
    problem = build_problem()
    controller = msmpc.MPC(problem, initial_input=[0.0])
    plant = mass(1.0).discretize(DT)  # the true gain lies between the scenarios
    result = msmpc.closed_loop(
        plant, controller, [0.0, 0.0], steps, x_ref=reference, disturbance=disturbance
    )
    du = np.abs(np.diff(np.concatenate([[0.0], result.u[:, 0]])))
    print(f"{problem.n_scenarios} scenarios; position at the end {result.x[-1, 0]:.4f}")
    print(f"max |u| {np.abs(result.u).max():.3f} (<= 1.5), max |du| {du.max():.4f} (<= 0.15)")
    print(f"median step {1e3 * np.median(result.step_time):.3f} ms")
    args.out.mkdir(parents=True, exist_ok=True)
    result.plot(
        args.out / "setpoint_tracking.png",
        state_labels=["position", "velocity"],
        input_labels=["force"],
    )
    print(f"wrote {args.out / 'setpoint_tracking.png'}")


if __name__ == "__main__":
    main()
