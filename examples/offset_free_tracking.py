"""Offset-free robust tracking with plant-model mismatch and an unmeasured disturbance
===================================================================================

A damped oscillator whose input gain is uncertain, b in {0.8, 1.2} (two scenarios, robust
horizon 1), must hold its position at a setpoint that steps from 0.5 to -0.3.  The true plant
has b = 1.05 — between the scenarios — and a constant unmeasured force 0.3 from t = 4 s.
Only the position is measured, with noise.

* ``MPC`` with the setpoint as x_ref (and the true state) settles with an offset;
* ``OffsetFreeMPC`` — Kalman filter on the input-disturbance model, target calculation,
  and per-scenario dynamics offsets (see :mod:`msmpc.control.offset_free`) — removes it from the
  noisy measurement alone.

    python examples/offset_free_tracking.py [--steps 200] [--out DIR] [--fast]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import msmpc
from msmpc.io import atomic_savefig

A_C = np.array([[0.0, 1.0], [-1.0, -0.5]])
DT = 0.2
GAINS = (0.8, 1.2)
TRUE_GAIN = 1.05
FORCE, FORCE_START = 0.3, 20


def build_problem() -> msmpc.MultiStageProblem:
    """Two gain scenarios, robust horizon 1, position/velocity cost around the target."""
    systems = [msmpc.LinearSystem(A_C, [[0.0], [b]]).discretize(DT) for b in GAINS]
    return msmpc.MultiStageProblem(
        systems, 15, robust_horizon=1, u_min=-3.0, u_max=3.0,
        stage_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0]), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0])),
    )  # fmt: skip


def setpoint(k: int) -> float:
    """Position setpoint: 0.5, then -0.3 from the middle of the run."""
    return 0.5 if k < 100 else -0.3


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    parser.add_argument("--fast", action="store_true", help="60 steps (a smoke run)")
    args = parser.parse_args()
    steps = 60 if args.fast else args.steps
    plant = msmpc.LinearSystem(A_C, [[0.0], [TRUE_GAIN]], E=[[0.0], [1.0]]).discretize(DT)
    force = np.where(np.arange(steps) >= FORCE_START, FORCE, 0.0)[:, None]
    problem = build_problem()
    plain = msmpc.closed_loop(
        plant, msmpc.MPC(problem), [0.0, 0.0], steps, disturbance=force,
        x_ref=lambda k: np.array([setpoint(k), 0.0]),
    )  # fmt: skip
    schedule = [[setpoint(k)] for k in range(steps)]
    ctrl = msmpc.OffsetFreeMPC(problem, [[1.0, 0.0]], schedule, R_v=1e-4, Q_d=1e-4)
    sensor = msmpc.LinearMeasurement([[1.0, 0.0]], noise=0.01, seed=0)
    free = msmpc.closed_loop(
        plant, ctrl, [0.0, 0.0], steps, estimator=ctrl.estimator,
        measurement=sensor, disturbance=force,
    )  # fmt: skip
    window = np.arange(max(0, steps - 30), steps)  # the last 30 steps
    ref = np.array([setpoint(k) for k in window])
    for name, res in (("MPC", plain), ("OffsetFreeMPC", free)):
        err = res.x[window + 1, 0] - ref
        print(f"{name:14s} mean position error over the last 30 steps {err.mean():+.2e} "
              f"(std {err.std():.1e})")  # fmt: skip
    print(f"OffsetFreeMPC  estimated disturbance (input units) {free.x_estimate[-1, 2]:+.3f}")
    _plot(plain, free, steps, args.out / "offset_free_tracking.png")


def _plot(plain, free, steps: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = DT * np.arange(steps + 1)
    fig, (ax_y, ax_u) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    ax_y.plot(t, [setpoint(k) for k in range(steps + 1)], "k--", lw=1, label="setpoint")
    ax_y.plot(t, plain.x[:, 0], label="MPC (true state)")
    ax_y.plot(t, free.x[:, 0], label="OffsetFreeMPC (noisy position only)")
    ax_y.set_ylabel("position")
    ax_y.legend(loc="best", fontsize=8)
    ax_u.step(t[:-1], plain.u[:, 0], where="post", label="MPC")
    ax_u.step(t[:-1], free.u[:, 0], where="post", label="OffsetFreeMPC")
    ax_u.set_ylabel("input")
    ax_u.set_xlabel("time [s]")
    fig.suptitle(f"true gain {TRUE_GAIN} between scenarios {GAINS}, force {FORCE} from "
                 f"t = {FORCE_START * DT:g} s", fontsize=9)  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_savefig(fig, path, dpi=150)  # left open: the documentation's gallery shows it
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
