"""Compare robust-horizon settings OLMC -> MSC(r) -> OLSC on one open-loop tree problem.

The SASA-type plant of the paper (x1' = x2, x2' = -(k/J) x1 + u/J) with the four (k, J)
vertices as scenarios; maximise the mean final displacement with a terminal-velocity penalty.
The optimal tree objective can only get worse as more controls are shared.

    python examples/compare_robust_horizons.py [--fast] [--out DIR]
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

import msmpc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="shorter horizon")
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    args = parser.parse_args()

    N = 30 if args.fast else 99
    vertices = msmpc.Box(lower=[2.4, 0.55], upper=[3.6, 1.45]).vertices()
    systems = [
        msmpc.LinearSystem(A=[[0, 1], [-k / J, 0]], B=[[0], [1 / J]]).discretize(1 / N, "zoh")
        for k, J in vertices
    ]
    settings = [None, 0, 1, 2, 5, 10, N // 2, "full"]
    rows = []
    for r in settings:
        problem = msmpc.MultiStageProblem(
            systems=systems,
            horizon=N,
            robust_horizon=r,
            terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
            u_min=-1.0,
            u_max=1.0,
        )
        t0 = time.perf_counter()
        plan = msmpc.solve(problem, x0=[0.0, 0.0])
        rows.append(
            (str(r), plan.objective, np.abs(plan.x[:, -1, 1]).max(), time.perf_counter() - t0)
        )
    print(f"{'robust_horizon':>15} {'objective':>11} {'max|x2(N)|':>11} {'time [ms]':>10}")
    for name, obj, v, t in rows:
        print(f"{name:>15} {obj:11.5f} {v:11.5f} {1e3 * t:10.2f}")
    objs = [r[1] for r in rows]
    assert all(b >= a - 1e-7 for a, b in itertools.pairwise(objs)), "objective must be monotone"

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), constrained_layout=True)
    ax.plot(range(len(rows)), objs, "o-")
    ax.set_xticks(range(len(rows)), [r[0] for r in rows])
    ax.set_xlabel("robust horizon (None = OLMC, full = OLSC)")
    ax.set_ylabel("optimal expected cost")
    ax.grid(alpha=0.3)
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "robust_horizon_tradeoff.png", dpi=150)
    print(f"figure in {args.out / 'robust_horizon_tradeoff.png'}")


if __name__ == "__main__":
    main()
