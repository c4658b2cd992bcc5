"""The polish's active-set KKT system: built from its entries against the sparse products.

The answers the certificate rejects in uccd's MSC closed loops (robust horizon 10, 4
scenarios, 99 shrinking tails per design; at PIQP's default tolerances about one tail in
eight) go first to :func:`msmpc.solvers.certified.polish`, whose KKT matrix
:func:`msmpc.qp._kkt_system.active_set_kkt` now builds from its entries.  The reference is
the construction it replaced (``c * (D @ P @ D)``, ``R @ vstack([A, G_a, I_a]) @ D``,
``bmat``, ``K + diags``: ``tests/kkt_reference.py``).  Both are run on the same answers,
alternating in one process (``--rounds``):

* ``polish``: the median per-polish time over every polish of the evaluations, and whether
  every polished answer (z, y, lam, mu) is the same bit for bit;
* ``evaluation``: one MSC closed-loop evaluation per design (``--designs`` designs after
  one warm-up), per-evaluation time and whether the objectives are the same.

    python benchmarks/polish.py [--designs 6] [--rounds 3] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _common import limit_blas_threads, machine, table, write_json
from kkt_reference import sparse_products


def _polished_cases(designs: list[float]):
    """Return (qp, b, first answer) of every tail whose answer went to the polish."""
    import msmpc.control._step_solver as steps
    import msmpc.solvers.certified as certified
    from uccd.formulations import MSCEvaluator

    cases, original = [], certified.solve_certified

    def recording(qp, b, **kw):
        sol = original(qp, b, **kw)
        attempts = getattr(sol, "attempts", None) or ()
        if len(attempts) > 1 and attempts[1].startswith("polish"):
            opts = {k: kw[k] for k in ("solver_options", "workspace", "equilibrate")}
            first = certified.solve_qp(qp, b, solver="piqp", **opts)
            cases.append((qp, b.copy(), first))
        return sol

    steps.solve_certified = recording
    try:
        ev = MSCEvaluator(robust_horizon=10)
        for m in designs:
            ev.evaluate(m)
    finally:
        steps.solve_certified = original
    return cases


def _timed_polishes(cases, builder):
    import msmpc.solvers.certified as certified

    certified.active_set_kkt = builder
    times, out = [], []
    for qp, b, first in cases:
        t0 = time.perf_counter()
        out.append(certified.polish(qp, b, first))
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def polish_rows(designs: list[float], rounds: int) -> list[dict]:
    import msmpc.solvers.certified as certified

    entries = certified.active_set_kkt
    cases = _polished_cases(designs)
    rows = []
    try:
        for k in range(rounds):
            t_old, old = _timed_polishes(cases, sparse_products)
            t_new, new = _timed_polishes(cases, entries)
            same = all(a.status == b.status and all(np.array_equal(x, y) for x, y in
                       ((a.z, b.z), (a.y, b.y), (a.lam, b.lam), (a.mu, b.mu)))
                       for a, b in zip(old, new, strict=True))  # fmt: skip
            rows.append({"round": k + 1, "polishes": len(cases), "old_ms": 1e3 * t_old,
                         "new_ms": 1e3 * t_new, "ratio": t_old / t_new, "same": same})  # fmt: skip
    finally:
        certified.active_set_kkt = entries
    return rows


def evaluation_rows(designs: list[float], rounds: int) -> list[dict]:
    import msmpc.solvers.certified as certified
    from uccd.formulations import MSCEvaluator

    entries = certified.active_set_kkt
    rows = []
    try:
        for k in range(rounds):
            res = {}
            for name, builder in (("old", sparse_products), ("new", entries)):
                certified.active_set_kkt = builder
                ev = MSCEvaluator(robust_horizon=10)
                ev.evaluate(designs[0] - 0.1)  # warm-up: imports, workspaces
                t0 = time.perf_counter()
                objs = [ev.evaluate(m).objective for m in designs]
                res[name] = ((time.perf_counter() - t0) / len(designs), objs)
            rows.append({"round": k + 1, "designs": len(designs), "old_ms": 1e3 * res["old"][0],
                         "new_ms": 1e3 * res["new"][0], "ratio": res["old"][0] / res["new"][0],
                         "same": res["old"][1] == res["new"][1]})  # fmt: skip
    finally:
        certified.active_set_kkt = entries
    return rows


COLUMNS = {
    "polish": [("round", "round", ""), ("polishes", "polishes", ""),
               ("old_ms", "sparse products ms", ".3f"), ("new_ms", "from entries ms", ".3f"),
               ("ratio", "old / new", ".2f"), ("same", "same answers", "")],
    "evaluation": [("round", "round", ""), ("designs", "designs", ""),
                   ("old_ms", "sparse products ms/eval", ".1f"),
                   ("new_ms", "from entries ms/eval", ".1f"), ("ratio", "old / new", ".3f"),
                   ("same", "same objectives", "")],
}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/polish.json"))
    args = parser.parse_args()
    if args.designs < 1 or args.rounds < 1:
        parser.error("--designs and --rounds must be at least 1")
    blas = limit_blas_threads()
    designs = [float(m) for m in np.linspace(3.0, 4.2, args.designs)]
    out = {"polish": polish_rows(designs, args.rounds),
           "evaluation": evaluation_rows(designs, args.rounds)}  # fmt: skip
    for name, rows in out.items():
        print(f"\n{name}\n")
        print(table(rows, COLUMNS[name]))
    write_json(args.json, {"machine": machine(), "blas": blas, "designs": designs, **out})


if __name__ == "__main__":
    main()
