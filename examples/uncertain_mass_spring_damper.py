"""msmpc on a new system
=====================

A mass-spring-damper whose mass and stiffness are uncertain.
    m x'' + c x' + k x = u,   m in [0.8, 1.5],   k in [1.5, 2.5],   ``|u| <= 2``,   ``|x'| <= 1.5``

Robust multi-stage MPC with one branching stage (robust horizon 1) drives the position to the
setpoint 0.75, which every plant of the box can hold within ``|u| <= 2`` (it needs u = 0.75 k <=
1.875; a setpoint of 1 could not be held by plants with k > 2).  The true plant is a sample
inside the box; tracking uses the references x_ref, u_ref of the cost.

    python examples/uncertain_mass_spring_damper.py [--fast] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import msmpc


def msd(m: float, k: float, c: float = 0.4) -> msmpc.LinearSystem:
    return msmpc.LinearSystem(A=[[0.0, 1.0], [-k / m, -c / m]], B=[[0.0], [1.0 / m]])


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--fast", action="store_true", help="shorter simulation")
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    args = parser.parse_args()

    dt, horizon = 0.1, 30
    box = msmpc.Box(lower=[0.8, 1.5], upper=[1.5, 2.5])  # (mass, stiffness)
    systems = [msd(m, k).discretize(dt, "zoh") for m, k in box.vertices()]
    target = np.array([0.75, 0.0])
    # tracking cost ½(x - x_ref)ᵀQ(x - x_ref) + ½(u - u_ref)ᵀR(u - u_ref), references as data
    Q, R = np.diag([20.0, 1.0]), np.array([[0.1]])
    problem = msmpc.MultiStageProblem(
        systems=systems,
        horizon=horizon,
        robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=R),
        terminal_cost=msmpc.QuadraticCost(Q=10 * Q),
        u_min=-2.0,
        u_max=2.0,
        x_min=[-np.inf, -1.5],
        x_max=[np.inf, 1.5],
    )
    true_m, true_k = box.sample(1, seed=4)[0]
    plant = msd(true_m, true_k).discretize(dt, "zoh")
    controller = msmpc.MPC(problem, mode="receding")
    steps = 40 if args.fast else 100
    u_ss = 0.75 * box.center[1]  # steady input of the nominal stiffness
    result = msmpc.closed_loop(
        plant, controller, [0.0, 0.0], steps, reference=target, input_reference=[u_ss]
    )

    print(f"true plant: m = {true_m:.3f}, k = {true_k:.3f}; {problem.n_scenarios} scenarios")
    print(f"final state {result.x[-1].round(4)}, max |velocity| {np.abs(result.x[:, 1]).max():.3f}")
    print(
        f"median QP solve {1e3 * np.median(result.solve_time):.3f} ms, "
        f"fallbacks {result.n_fallbacks}"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    result.plot(
        args.out / "msd_closed_loop.png",
        state_labels=["position [m]", "velocity [m/s]"],
        input_labels=["force [N]"],
    )
    controller.last_plan.plot(args.out / "msd_last_plan.png", dt=dt)
    print(f"figures in {args.out}")


if __name__ == "__main__":
    main()
