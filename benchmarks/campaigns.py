"""Closed-loop campaigns: many loops of the README's MSC controller on sampled true plants.

The controller is the README's 99-step shrinking-horizon MSC loop (4 (k, J) vertices, robust
horizon 1; ``sasa_closed_loop.build``); the true plants are (k, J) points drawn uniformly in
the uncertainty box (seeded).  Rows:

* ``bare`` — ``closed_loop`` called in a plain Python loop on one controller (the floor of the
  campaign machinery), in-process;
* ``campaign`` — ``msmpc.experiments.run_closed_loops`` in-process, on 2 local processes, and
  on a Dask ``LocalCluster`` of 2 worker processes; loops per second and the overhead per loop
  over ``bare``; peak RSS of this process after each run (memory must stay flat from 100 to
  1000 loops).  ``bare`` and the in-process campaign run ``--repeat`` times, interleaved, and
  the fastest of each is kept (this machine's speed drifts by 10–20 % within minutes).

    python benchmarks/campaigns.py [--loops 1000] [--small 100] [--repeat 2] [--json PATH] [--tiny]
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, peak_rss_mb, table, write_json
from sasa_closed_loop import build

import msmpc
from msmpc.experiments import run_closed_loops, sample_parameters


def make_controller(horizon: int):
    """Build the README's MSC controller, softened where a sampled plant is infeasible."""
    problem, _ = build(horizon)
    return msmpc.MPC(problem, mode="shrinking", on_infeasible="soften")


def true_plants(n: int, horizon: int, seed: int = 0) -> list:
    kj = sample_parameters(msmpc.Box([2.4, 0.55], [3.6, 1.45]), n, method="uniform", seed=seed)
    return [
        msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(1 / horizon, "zoh")
        for k, j in kj
    ]


def bare(plants, horizon: int) -> tuple[float, np.ndarray]:
    t0 = time.perf_counter()
    ctrl = make_controller(horizon)  # built once, as every campaign batch builds its own
    xs = [msmpc.closed_loop(p, ctrl, [0.0, 0.0], horizon).x for p in plants]
    return time.perf_counter() - t0, np.array(xs)


def campaign(plants, horizon: int, executor) -> tuple[float, np.ndarray]:
    t0 = time.perf_counter()
    res = run_closed_loops(
        functools.partial(make_controller, horizon), plants, [0.0, 0.0], horizon, executor=executor
    )
    assert all(s == "ok" for s in res.status)
    return time.perf_counter() - t0, res.x


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loops", type=int, default=1000)
    parser.add_argument("--small", type=int, default=100)
    parser.add_argument("--horizon", type=int, default=99)
    parser.add_argument("--tiny", action="store_true", help="8 / 4 loops, horizon 20 (CI)")
    parser.add_argument(
        "--repeat", type=int, default=2,
        help="bare and in-process runs, interleaved; the fastest of each is reported",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/campaigns.json"))
    args = parser.parse_args()
    if args.tiny:
        args.loops, args.small, args.horizon = 8, 4, 20
    blas = limit_blas_threads()
    from concurrent.futures import ProcessPoolExecutor

    rows = []
    for n in (args.small, args.loops):
        plants = true_plants(n, args.horizon)
        t_bare, t = float("inf"), float("inf")
        for _ in range(max(1, args.repeat)):  # interleaved: both see the same machine state
            tb, x_bare = bare(plants, args.horizon)
            tc, x = campaign(plants, args.horizon, None)
            t_bare, t = min(t_bare, tb), min(t, tc)
        rows.append({"loops": n, "runner": "bare closed_loop", "seconds": t_bare,
                     "rss_mb": peak_rss_mb()})  # fmt: skip
        diff = float(np.abs(x - x_bare).max())
        print(f"[campaigns] {n} loops: max |x_campaign - x_bare| = {diff:.1e}", file=sys.stderr)
        # not asserted: the MSC problem's terminal-only cost leaves its optimal inputs
        # non-unique, so one controller for all loops (bare) and one per batch (campaign,
        # other equilibration warm starts) may apply different optimal inputs; the campaign
        # variants below must agree bitwise
        rows.append({"loops": n, "runner": "campaign, in-process", "seconds": t,
                     "rss_mb": peak_rss_mb(), "max_diff_vs_bare": diff})  # fmt: skip
        with ProcessPoolExecutor(2) as pool:
            t, x_pool = campaign(plants, args.horizon, pool)
        assert np.array_equal(x_pool, x)  # same batches: bitwise the in-process campaign
        rows.append({"loops": n, "runner": "campaign, 2 processes", "seconds": t,
                     "rss_mb": peak_rss_mb()})  # fmt: skip
        rows.append(dask_row(plants, args.horizon, x, n))
        for r in rows[-4:]:
            r["loops_per_s"] = n / r["seconds"]
            r["per_loop_ms"] = 1e3 * r["seconds"] / n
            r["overhead_vs_bare"] = r["seconds"] / t_bare - 1.0
        print(f"[campaigns] {n} loops done", file=sys.stderr)
    cols = [("loops", "loops", ""), ("runner", "runner", ""), ("seconds", "wall s", ".2f"),
            ("per_loop_ms", "ms / loop", ".1f"), ("loops_per_s", "loops / s", ".1f"),
            ("overhead_vs_bare", "vs bare", "+.1%"), ("rss_mb", "peak RSS MB", ".0f")]  # fmt: skip
    print(table(rows, cols))
    write_json(args.json, {"machine": machine(), "blas": blas, "horizon": args.horizon,
                           "rows": rows})  # fmt: skip


def dask_row(plants, horizon: int, x_campaign, n: int) -> dict:
    try:
        import distributed
    except ImportError:
        return {"loops": n, "runner": "campaign, Dask (not installed)", "seconds": float("nan")}
    from msmpc.executors import executor_for

    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        executor_for(scheduler=cluster.scheduler_address) as ex,
    ):
        t, x = campaign(plants, horizon, ex)
    assert np.array_equal(x, x_campaign)  # bitwise the in-process campaign
    return {"loops": n, "runner": "campaign, Dask LocalCluster (2)", "seconds": t,
            "rss_mb": peak_rss_mb()}  # fmt: skip


if __name__ == "__main__":
    main()
