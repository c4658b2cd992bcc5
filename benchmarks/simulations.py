"""Simulation campaigns: uccd's tracking loop (paper Table 4) on msmpc.experiments.simulations.

One closed-loop system — the DET-SYS tracking law on Gaussian (k, J, ξ2,0) samples, 5 s of
simulated time — integrated by uccd's vectorised BDF2 simulator (``TrackingSimulator``).
Rows, side by side in one process:

* ``direct`` — one ``simulate_tracking`` call on all samples (the floor: no campaign);
* ``run_simulations`` in-process, on 2 local processes and on a Dask ``LocalCluster`` of 2
  worker processes (one batch per worker; bitwise the direct trajectories, asserted);
* ``4 systems`` — four such campaigns in one ``run_simulation_campaigns`` pass on 2
  processes, reduced to their statistics on the workers (what the closed-loop study does)
  and, for comparison, with their trajectories sent back and reduced here (``vs direct``:
  against four direct calls).

``direct`` and the in-process campaign run ``--repeat`` times, interleaved; the fastest of
each is kept.  Peak RSS of this process after each row.

    python benchmarks/simulations.py [--samples 10000] [--dt 2e-4] [--repeat 2] [--json PATH]
        [--tiny]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, peak_rss_mb, table, write_json

from msmpc.experiments.simulations import run_simulation_campaigns, run_simulations
from uccd.closed_loop import (
    Reference,
    plant_samples,
    simulate_tracking,
    system_stats,
    tracking_campaign,
)
from uccd.formulations import deterministic_ccd
from uccd.sasa import SASAUncertainty


def det_reference() -> tuple[Reference, float]:
    """Return the DET-SYS reference (the CCD design's trajectories) and its design μk."""
    ccd = deterministic_ccd(100)
    sol = ccd.solution
    return Reference(sol.t, sol.u[:, 0], sol.x[:, 1]), ccd.mu_k


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--dt", type=float, default=2e-4)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--tiny", action="store_true", help="200 samples, dt 1e-3 (CI)")
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/simulations.json"))
    args = parser.parse_args()
    if args.tiny:
        args.samples, args.dt, args.repeat = 200, 1e-3, 1
    blas = limit_blas_threads()
    ref, mu_k = det_reference()
    k, J, xi = plant_samples(mu_k, "stochastic", "independent", args.samples, 1, SASAUncertainty())
    camp = tracking_campaign("DET-SYS", "stochastic", ref, k, J, xi, seed=1, dt=args.dt)
    rows = single_system_rows(camp, ref, (k, J, xi), args)
    rows += multi_system_rows(camp, args.samples, rows[0]["seconds"])
    cols = [("runner", "runner", ""), ("seconds", "wall s", ".2f"),
            ("samples_per_s", "samples / s", ".0f"), ("vs_direct", "vs direct", "+.1%"),
            ("rss_mb", "peak RSS MB", ".0f")]  # fmt: skip
    print(table(rows, cols))
    write_json(args.json, {"machine": machine(), "blas": blas, "samples": args.samples,
                           "dt": args.dt, "rows": rows})  # fmt: skip


def single_system_rows(camp, ref, samples, args) -> list[dict]:
    """Direct call vs one campaign in-process, on 2 processes and on Dask."""
    k, J, xi = samples
    t_direct, t_in = float("inf"), float("inf")
    for _ in range(max(1, args.repeat)):  # interleaved: both see the same machine state
        td, (_, x_direct) = timed(lambda: simulate_tracking(ref, k, J, xi, dt=args.dt))
        ti, res = timed(lambda: run_simulations(camp.simulate, camp.parameters, camp.x0s))
        t_direct, t_in = min(t_direct, td), min(t_in, ti)
    expected = x_direct.transpose(1, 0, 2)
    assert np.array_equal(res.x, expected)
    rows = [
        {"runner": "direct simulate_tracking", "seconds": t_direct, "rss_mb": peak_rss_mb()},
        {"runner": "run_simulations, in-process", "seconds": t_in, "rss_mb": peak_rss_mb()},
    ]
    with ProcessPoolExecutor(2) as pool:
        t, res = timed(
            lambda: run_simulations(camp.simulate, camp.parameters, camp.x0s, executor=pool)
        )
    assert np.array_equal(res.x, expected)  # bitwise, whatever the batching
    rows.append({"runner": "run_simulations, 2 processes", "seconds": t, "rss_mb": peak_rss_mb()})
    rows.append(dask_row(camp, expected))
    for r in rows:
        r["samples_per_s"] = args.samples / r["seconds"]
        r["vs_direct"] = r["seconds"] / t_direct - 1.0
    return rows


def multi_system_rows(camp, n: int, t_direct: float) -> list[dict]:
    """Four campaigns in one pass on 2 processes: reduced on the workers, or here.

    ``vs direct`` is against four direct calls (4 × ``t_direct``).
    """
    campaigns = [dataclasses.replace(camp, settings={"system": f"S{i}", "samples": "s"})
                 for i in range(4)]  # fmt: skip
    rows = []
    with ProcessPoolExecutor(2) as pool:
        t_w, on_workers = timed(
            lambda: run_simulation_campaigns(campaigns, executor=pool, reduce=system_stats)
        )
        rows.append({"runner": "4 systems, 2 processes, reduced on the workers",
                     "seconds": t_w, "rss_mb": peak_rss_mb()})  # fmt: skip
        split = [dataclasses.replace(c, batch_size=-(-n // 2)) for c in campaigns]
        t_h, here = timed(
            lambda: run_simulation_campaigns(split, executor=pool, reduce=system_stats)
        )
        rows.append({"runner": "4 systems, 2 processes, trajectories sent back",
                     "seconds": t_h, "rss_mb": peak_rss_mb()})  # fmt: skip
    for a, b in zip(on_workers, here, strict=True):
        assert np.array_equal(a.final, b.final) and a.mean == b.mean
    for r in rows:
        r["samples_per_s"] = 4 * n / r["seconds"]
        r["vs_direct"] = r["seconds"] / (4 * t_direct) - 1.0
    return rows


def dask_row(camp, expected) -> dict:
    try:
        import distributed
    except ImportError:
        return {"runner": "run_simulations, Dask (not installed)", "seconds": float("nan")}
    from msmpc.executors import executor_for

    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        executor_for(scheduler=cluster.scheduler_address) as ex,
    ):
        t, res = timed(
            lambda: run_simulations(camp.simulate, camp.parameters, camp.x0s, executor=ex)
        )
    assert np.array_equal(res.x, expected)
    return {"runner": "run_simulations, Dask LocalCluster (2)", "seconds": t,
            "rss_mb": peak_rss_mb()}  # fmt: skip


if __name__ == "__main__":
    main()
