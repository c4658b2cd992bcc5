"""Certified answers in any units: random trees rewritten in other units, every path.

Each tree (``tests/test_vocabulary.random_instance``: both branchings, soft rows, general
rows, rate terms, a terminal polytope, disturbances) is solved by the independent
formulation (``tests/reference_qp``, Clarabel) in its own units, then in 8 other unit
systems (states, inputs, cost ×1e±8 and combined) by ``msmpc.solve`` (PIQP, DAQP, Clarabel)
and a first ``MPC`` step (auto, PIQP, DAQP).  Per path: answers certified optimal, those
among them that are wrong (objective off by more than 1e-6 relative or first control by
more than 1e-5 relative to the plan's input size), and honest refusals.  Prints a table
and writes JSON.  ``tests/test_rescaling.py`` asserts the same on the same 200 trees.

    python benchmarks/units_certificate.py [--trees 200] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "benchmarks"), str(ROOT / "tests")]
from _common import machine, table, write_json  # noqa: E402

import msmpc  # noqa: E402


def main() -> None:
    import test_rescaling as tr

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trees", type=int, default=tr.N_TREES)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/units.json"))
    args = parser.parse_args()
    counts: dict[str, dict[str, int]] = {}
    t0 = time.perf_counter()
    for n, (seed, kw) in enumerate(tr.TREES[: args.trees]):
        _count_tree(tr, seed, kw, counts)
        if (n + 1) % 25 == 0:
            print(f"{n + 1}/{args.trees} trees, {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)  # fmt: skip
    rows = [{"path": p, **c} for p, c in counts.items()]
    print(
        table(
            rows,
            [
                ("path", "path", ""),
                ("optimal", "certified optimal", "d"),
                ("wrong", "of them wrong", "d"),
                ("honest", "honestly not optimal", "d"),
            ],
        )
    )
    write_json(args.json, {"rows": rows, "trees": args.trees, "units": tr.UNITS,
                           "machine": machine()})  # fmt: skip


def _count_tree(tr, seed, kw, counts) -> None:
    """Tally one tree's answers per path (the test's judge, counted instead of asserted)."""
    problem, spec, data = tr.random_instance(seed, **kw)
    try:
        obj, u, _ = tr.solve_reference(spec, data["x0"], data["x_ref"], data["u_ref"],
                                       data["u_prev"])  # fmt: skip
    except AssertionError:
        return
    for scale in tr.UNITS:
        new, d = tr.rescaled_instance(problem, data, *scale)
        for solver in tr.SOLVE_PATHS:
            if solver in msmpc.available_solvers():
                plan = msmpc.solve(new, **d, solver=solver, raise_on_failure=False)
                _tally(tr, f"solve {solver}", plan.status, plan.objective, plan.u[0, 0],
                       (obj, u), scale, counts)  # fmt: skip
        if problem.n_scenarios > 1 and problem.tree.shared_stages < 1:
            continue
        for solver in tr.MPC_PATHS:
            mpc = msmpc.MPC(new, solver=solver, initial_input=d["u_prev"])
            try:
                u0 = mpc.step(d["x0"], x_ref=d["x_ref"], u_ref=d["u_ref"])
                status, objective = "optimal", mpc.last_plan.objective
            except msmpc.SolverError:
                status, u0, objective = "inaccurate", None, np.nan
            _tally(tr, f"MPC {solver}", status, objective, u0, (obj, u), scale, counts)


def _tally(tr, path, status, objective, u0, ref, scale, counts) -> None:
    c = counts.setdefault(path, {"optimal": 0, "wrong": 0, "honest": 0})
    tally = {"optimal": 0, "honest": 0}
    wrong = tr._judge(path, status, objective, u0, ref, scale, tally)
    c["optimal"] += tally["optimal"]
    c["honest"] += tally["honest"]
    c["wrong"] += wrong is not None


if __name__ == "__main__":
    main()
