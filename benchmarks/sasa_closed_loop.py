"""The README's 99-step shrinking-horizon MSC loop: msmpc versus a naive rebuild baseline.

msmpc: tree QPs assembled once per horizon length, PIQP set up once per horizon and then only
``update(b)`` + ``solve()`` per step.  One-off setup (the first loop) is reported separately;
the loop time is the median of ``--repeat`` further loops.  Naive baseline: rebuild the
sparse QP every step (vectorised assembly) and call ``qpsolvers.solve_qp(solver="piqp")``.
Both must reach the same final state.  Prints a table and writes JSON.

    python benchmarks/sasa_closed_loop.py [--repeat R] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, table, write_json

import msmpc


def build(horizon: int = 99, mu_k: float = 3.0):
    vertices = msmpc.Box(lower=[mu_k - 0.6, 0.55], upper=[mu_k + 0.6, 1.45]).vertices()
    systems = [
        msmpc.LinearSystem(A=[[0, 1], [-k / J, 0]], B=[[0], [1 / J]]).discretize(1 / horizon, "zoh")
        for k, J in vertices
    ]
    problem = msmpc.MultiStageProblem(
        systems=systems,
        horizon=horizon,
        robust_horizon=1,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
        u_min=-1.0,
        u_max=1.0,
        terminal_x_max=np.column_stack([1.0 / vertices[:, 0], np.full(4, np.inf)]),
    )
    plant = msmpc.LinearSystem(A=[[0, 1], [-mu_k, 0]], B=[[0], [1.0]]).discretize(
        1 / horizon, "zoh"
    )
    return problem, plant


def naive_loop(problem, plant, steps):
    import qpsolvers

    x = np.zeros(2)
    xs = [x]
    times = []
    for t in range(steps):
        t0 = time.perf_counter()
        qp = msmpc.qp.assemble(problem.shrink(t))
        z = qpsolvers.solve_qp(
            qp.P, qp.q, None, None, qp.A, qp.with_initial_state(x), qp.lb, qp.ub, solver="piqp"
        )
        if z is None:
            raise RuntimeError(f"naive baseline failed at step {t}")
        u = z[qp.index.u[0, 0]]
        times.append(time.perf_counter() - t0)
        x = plant.A @ x + plant.B @ u
        xs.append(x)
    return np.array(xs), np.array(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--horizon", type=int, default=99)
    parser.add_argument(
        "--json", type=Path, default=Path("results/benchmarks/sasa_closed_loop.json")
    )
    args = parser.parse_args()
    blas = limit_blas_threads()
    steps = args.horizon
    problem, plant = build(args.horizon)
    t0 = time.perf_counter()
    controller = msmpc.MPC(problem, mode="shrinking")
    first = msmpc.closed_loop(plant, controller, x0=[0.0, 0.0], steps=steps)
    setup = time.perf_counter() - t0
    loops, solves, results = [], [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = msmpc.closed_loop(plant, controller, x0=[0.0, 0.0], steps=steps)
        loops.append(time.perf_counter() - t0)
        solves.append(res.solve_time.sum())
        results.append(res)
    naive = [naive_loop(problem, plant, steps) for _ in range(args.repeat)]
    naive_total = [t.sum() for _, t in naive]
    x_naive = naive[0][0]
    diff = float(np.max(np.abs(results[0].x - x_naive)))
    assert diff < 1e-6, f"msmpc and the naive baseline disagree: {diff}"
    assert np.allclose(first.x, results[0].x, atol=1e-10)
    per_step = np.concatenate([r.step_time for r in results])
    row = {
        "steps": steps,
        "setup_s": setup,
        "loop_median_s": float(np.median(loops)),
        "loop_max_s": float(np.max(loops)),
        "per_step_median_ms": 1e3 * float(np.median(per_step)),
        "per_step_max_ms": 1e3 * float(np.max(per_step)),
        "piqp_solve_s": float(np.median(solves)),
        "overhead_vs_piqp": float(np.median(loops) / np.median(solves)),
        "naive_loop_median_s": float(np.median(naive_total)),
        "speedup_vs_naive": float(np.median(naive_total) / np.median(loops)),
        "x_final": results[0].x[-1].tolist(),
        "max_state_diff_vs_naive": diff,
    }
    cols = [
        ("steps", "steps", "d"),
        ("setup_s", "one-off setup [s]", ".3f"),
        ("loop_median_s", "loop (median) [s]", ".4f"),
        ("per_step_median_ms", "per step median [ms]", ".3f"),
        ("per_step_max_ms", "per step max [ms]", ".3f"),
        ("piqp_solve_s", "PIQP solve total [s]", ".4f"),
        ("overhead_vs_piqp", "loop/PIQP", ".2f"),
        ("naive_loop_median_s", "naive loop [s]", ".4f"),
        ("speedup_vs_naive", "naive/msmpc", ".2f"),
    ]
    print(table([row], cols))
    print(f"final state {row['x_final']}, max |x_msmpc - x_naive| = {diff:.2e}")
    write_json(
        args.json,
        {
            "benchmark": "sasa_closed_loop",
            "machine": machine(),
            "blas": blas,
            "settings": vars(args) | {"json": str(args.json)},
            "result": row,
        },
    )


if __name__ == "__main__":
    main()
