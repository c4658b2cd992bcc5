"""OLMC-SE inner solves: per-LP cost of each backend, and scaling over workers / Dask.

1. Per-LP time (nt = 100) of the sparse tree LP (PIQP workspace), the state-eliminated LP with
   PIQP's dense solver, with warm-started HiGHS, and by its exact closed form ("dual",
   ``uccd.stochastic.solve_two_row_lps``, what the outer searches use).
2. One design evaluation with 10⁴ Monte Carlo samples: in-process, 1 and 2 local processes,
   and a 2-worker Dask LocalCluster (overhead versus local processes).

    python benchmarks/se_scaling.py [--samples N] [--repeat R] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, median_time, table, write_json

from uccd.inner import InnerLP
from uccd.stochastic import SEObjective, se_nodes, solve_samples


def seconds(fn, repeat: int) -> float:
    return median_time(fn, repeat)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/se_scaling.json"))
    args = parser.parse_args()
    blas = limit_blas_threads()
    z, _ = se_nodes("mcs", n_samples=args.samples, seed=0)
    obj = SEObjective(z, None, search="backend")  # the executor table: HiGHS batches
    k, J, xi = obj.realisations(2.5)
    m = min(500, args.samples)
    lp = InnerLP(100)
    rows_lp = []
    t_sparse = seconds(
        lambda: [lp.solve(k[i], J[i], xi[i], k_stationary=2.5) for i in range(m // 5)], 1
    ) / (m // 5)
    rows_lp.append(
        {"inner LP": "sparse tree LP, PIQP workspace update", "ms_per_lp": 1e3 * t_sparse}
    )
    try:
        import highspy  # noqa: F401

        backends = ("piqp-dense", "highs", "dual")
    except ImportError:
        print("highspy not installed (extra 'highs'): skipping the HiGHS row")
        backends = ("piqp-dense", "dual")
    for backend in backends:
        t = (
            seconds(
                lambda b=backend: solve_samples((2.5, k[:m], J[:m], xi[:m], 100, 1.0, b, False)),
                args.repeat,
            )
            / m
        )
        rows_lp.append(
            {"inner LP": f"state-eliminated LP, {backend} (incl. condensing)", "ms_per_lp": 1e3 * t}
        )
    print(table(rows_lp, [("inner LP", "inner LP", ""), ("ms_per_lp", "ms per LP", ".3f")]))

    rows = []
    base = seconds(lambda: obj.solve(2.5), args.repeat)
    rows.append({"executor": "in-process", "workers": 1, "time_s": base, "speedup": 1.0})
    for w in (1, 2):
        with ProcessPoolExecutor(w) as ex:
            o = SEObjective(z, None, executor=ex, search="backend")
            o.solve(2.5)  # start the workers
            t = seconds(lambda o=o: o.solve(2.5), args.repeat)
        rows.append({"executor": "local processes", "workers": w, "time_s": t, "speedup": base / t})
    try:
        import distributed

        with distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cl:
            with distributed.Client(cl) as client:
                o = SEObjective(z, None, executor=client.get_executor(), search="backend")
                o.solve(2.5)
                t = seconds(lambda: o.solve(2.5), args.repeat)
        rows.append(
            {"executor": "Dask LocalCluster", "workers": 2, "time_s": t, "speedup": base / t}
        )
    except ImportError:
        print("distributed not installed: skipping the Dask row")
    print(
        table(
            rows,
            [
                ("executor", "executor", ""),
                ("workers", "workers", "d"),
                ("time_s", f"{args.samples} LPs [s]", ".3f"),
                ("speedup", "speed-up", ".2f"),
            ],
        )
    )
    write_json(
        args.json,
        {
            "benchmark": "se_scaling",
            "machine": machine(),
            "blas": blas,
            "settings": vars(args) | {"json": str(args.json)},
            "inner_lp": rows_lp,
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
