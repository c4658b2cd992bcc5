"""Per-step cost of online data: references, u_prev and bound updates vs the x0-only update.

Both loops run the same controller side by side in one process; the ratio is the median
per-step wall time of the full-data loop over that of the x0-only loop.  Target: <= 1.10 on
the README SASA loop and on do-mpc's oscillating masses.  The full-data loop passes, at
every step, new array objects for a reference window, an input reference and the bounds,
with the same values as the plain problem — so the optimisation problem is the same and
the ratio measures the data path (validation, ``step_qp``, workspace comparison and
``update()``), not a different QP.  A row with a *moving* reference is added for
information: there the QP itself changes every step (PIQP may need another iteration).

* ``sasa`` — the README's MSC problem (4 scenarios, 99-step shrinking horizon); the full-data
  loop passes a whole-horizon state reference (sliced by the controller), an input reference
  and new input bounds at every step.
* ``oscillating`` — do-mpc's oscillating masses (3 gains, N = 7, receding, R_delta > 0, so
  u_prev is data at every step in both loops); the full-data loop adds a moving state
  reference window and new input bounds.

    python benchmarks/online_data.py [--repeat R] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import oscillating_masses as om
from _common import limit_blas_threads, machine, table, write_json

import msmpc


def sasa_problem() -> msmpc.MultiStageProblem:
    """Return the README MSC problem (the ``shrinking`` case of vs_dompc.py)."""
    from vs_dompc import msmpc_problem

    return msmpc_problem("shrinking")[0]


def loop(controller, plant, x0, steps, data_for):
    """Run a closed loop; ``data_for(k)`` gives the step's keyword data (times, states)."""
    controller.reset()
    x, times, xs = np.asarray(x0, float), [], []
    for k in range(steps):
        kwargs = data_for(k)
        t0 = time.perf_counter()
        u = controller.step(x, **kwargs)
        times.append(time.perf_counter() - t0)
        x = plant.A @ x + plant.B @ u
        xs.append(x)
    return np.array(times), np.array(xs)


def case_sasa(repeat):
    prob = sasa_problem()
    plant = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(1 / 99, "zoh")
    x_ref = np.zeros((100, 2))
    half = np.full((99, 1), 1.0)

    def full(k):
        return {
            "x_ref": x_ref.copy(),
            "u_ref": np.zeros(1),
            "bounds": {"u_max": half.copy(), "u_min": -half},
        }

    return (
        "sasa (99-step shrinking, 4 scen.)",
        msmpc.MPC(prob, mode="shrinking"),
        plant,
        [
            0.0,
            0.0,
        ],
        99,
        (lambda k: {}),
        full,
    )


def case_oscillating(repeat):
    prob = om.build_problem()
    plant = msmpc.DiscreteSystem(om.A, om.B)
    ref = np.zeros((om.HORIZON + 1, 4))

    def full(k):
        return {
            "x_ref": ref.copy(),
            "u_ref": np.zeros(1),
            "bounds": {"u_max": np.full(1, 0.5), "u_min": np.full(1, -0.5)},
        }

    ctrl = msmpc.MPC(prob, initial_input=np.zeros(1))
    return (
        "oscillating masses (N = 7, 3 scen.)",
        ctrl,
        plant,
        om.initial_state(),
        50,
        (lambda k: {}),
        full,
    )


def case_oscillating_moving(repeat):
    name, ctrl, plant, x0, steps, base, _ = case_oscillating(repeat)

    def moving(k):
        r = np.zeros((om.HORIZON + 1, 4))
        r[:, 0] = 0.01 * k
        return {"x_ref": r, "u_ref": np.zeros(1), "bounds": {"u_max": 0.5, "u_min": -0.5}}

    return name + ", moving reference (other QP)", ctrl, plant, x0, steps, base, moving


def run_case(builder, repeat):
    name, ctrl, plant, x0, steps, base, full = builder(repeat)
    loop(ctrl, plant, x0, steps, base)  # warm up: set-ups
    loop(ctrl, plant, x0, steps, full)
    t_base, t_full = [], []
    for _ in range(repeat):  # interleaved, so drift hits both alike
        t_base.append(loop(ctrl, plant, x0, steps, base)[0])
        t_full.append(loop(ctrl, plant, x0, steps, full)[0])
    b, f = np.median(np.concatenate(t_base)), np.median(np.concatenate(t_full))
    return {
        "case": name,
        "x0_only_ms": 1e3 * b,
        "full_data_ms": 1e3 * f,
        "ratio": f / b,
        "target": 1.10,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/online_data.json"))
    args = parser.parse_args()
    blas = limit_blas_threads()
    builders = (case_sasa, case_oscillating, case_oscillating_moving)
    rows = [run_case(b, args.repeat) for b in builders]
    cols = [
        ("case", "case", ""),
        ("x0_only_ms", "x0-only step [ms]", ".3f"),
        ("full_data_ms", "refs + u_prev + bounds step [ms]", ".3f"),
        ("ratio", "ratio", ".3f"),
        ("target", "target", ".2f"),
    ]
    print(table(rows, cols))
    write_json(
        args.json,
        {
            "benchmark": "online_data",
            "machine": machine(),
            "blas": blas,
            "settings": {"repeat": args.repeat},
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
