"""msmpc alone: step time, set-up time, peak memory and QP size versus S and N.

Each case runs in a fresh subprocess (so peak RSS is that case's own), on the SASA plant with
S scenarios on a (k, J) grid.  Tables (``--table``, default all):

``sizes``
    Delayed tree, robust horizon 1, S ∈ {4, 16, 64, 256}, N ∈ {10, 50, 99, 200}, plus the
    stagewise (do-mpc) tree with 4 realisations for r = 1, 2, 3 (S = 4, 16, 64).  A case =
    MPC setup + 20 receding steps on the nominal plant; the median step time excludes the
    first (setup) step.
``coupling``
    Large delayed trees (r = 1, up to S = 4096, N = 200) with the chained non-anticipativity
    rows msmpc assembles and the star rows it used before (``assemble(coupling=...)``):
    problem construction + assembly, PIQP set-up and PIQP solve timed separately, peak RSS;
    a case that does not finish within ``--timeout`` seconds is reported as such.  Small
    trees add the median of 20 warm receding solves (x0 changing) for both; large chained
    ones the user's end-to-end time (problem construction + ``msmpc.solve``, which adds
    the scaling check, equilibration where needed and the certificate).

``units``
    Random trees (delayed and stagewise) stated in other units — states, inputs and cost
    each rescaled by 10^k, k = -8..8 (``tests/rescale.py``) — solved by every installed
    backend; a case agrees when the status equals that of the unscaled problem and, if
    optimal, the controls in physical units match the unscaled ones to 1e-6 relative.
    Backends that do not solve the unscaled problem are left out of that tree's count.

    python benchmarks/scaling.py [--table sizes|coupling|units|all] [--tiny] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, table, write_json

import msmpc

CASE = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {here!r})
from _common import limit_blas_threads, sasa_grid_problem
limit_blas_threads()
import msmpc
S, N, branching, r = {S}, {N}, {branching!r}, {r}
prob = sasa_grid_problem(S, N, branching, r)
qp = msmpc.qp.assemble(prob)
plant = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(1 / 99, "zoh")
ctrl = msmpc.MPC(prob, mode="receding")
t0 = time.perf_counter()
res = msmpc.closed_loop(plant, ctrl, [0.0, 0.0], 20)
print(json.dumps({{
    "S": prob.n_scenarios, "N": N, "branching": branching, "robust_horizon": r,
    "variables": qp.n_variables, "constraints": qp.n_equalities + qp.n_inequalities,
    "nnz": int(qp.A.nnz + qp.P.nnz), "first_step_s": float(res.step_time[0]),
    "step_median_ms": 1e3 * float(np.median(res.step_time[1:])),
    "piqp_solve_median_ms": 1e3 * float(np.median(res.solve_time[1:])),
    "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
}}))
"""


COUPLING_CASE = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {here!r})
from _common import limit_blas_threads, sasa_grid_problem
limit_blas_threads()
import msmpc
S, N, coupling, steps = {S}, {N}, {coupling!r}, {steps}
t0 = time.perf_counter()
prob = sasa_grid_problem(S, N)
qp = msmpc.qp.assemble(prob, coupling=coupling)
build = time.perf_counter() - t0
ws = msmpc.solvers.PIQPWorkspace()
sol = ws.solve(qp, qp.with_initial_state(np.zeros(2)))
warm = []
for x in np.linspace(0.0, 0.02, steps):
    t1 = time.perf_counter()
    ws.solve(qp, qp.with_initial_state(np.array([x, 0.0])))
    warm.append(time.perf_counter() - t1)
e2e = None
if coupling == "chain" and steps == 0:  # the user's call: validation, assembly, checks, solve
    del ws
    t2 = time.perf_counter()
    plan = msmpc.solve(prob, np.zeros(2))
    e2e = time.perf_counter() - t2 + build
print(json.dumps({{
    "S": S, "N": N, "coupling": coupling, "variables": qp.n_variables, "solve_e2e_s": e2e,
    "build_s": build, "piqp_setup_s": sol.setup_time, "piqp_solve_s": sol.solve_time,
    "status": sol.status, "iterations": sol.iterations,
    "warm_solve_median_ms": 1e3 * float(np.median(warm)) if warm else None,
    "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
}}))
"""


def _run_case(code: str, timeout: float | None = None) -> dict | None:
    """Run one case in a fresh interpreter; its last stdout line is the JSON row."""
    try:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True,
            timeout=timeout,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def coupling_table(here: str, tiny: bool, timeout: float) -> list[dict]:
    """Chained versus star non-anticipativity rows on large (and small) delayed trees."""
    if tiny:
        cases = [(16, 20, 5)]
    else:
        cases = [(S, 99, 20) for S in (4, 16, 64, 256)]
        cases += [(1024, 200, 0), (1536, 200, 0), (2048, 200, 0), (4096, 50, 0), (4096, 200, 0)]
    rows = []
    for S, N, steps in cases:
        for coupling in ("chain", "star"):
            code = COUPLING_CASE.format(here=here, S=S, N=N, coupling=coupling, steps=steps)
            row = _run_case(code, timeout)
            if row is None:
                row = {"S": S, "N": N, "coupling": coupling, "status": f"> {timeout:.0f} s"}
            rows.append(row)
            print(f"S={S} N={N} {coupling}: {row['status']}", file=sys.stderr, flush=True)
    cols = [
        ("S", "S", "d"),
        ("N", "N", "d"),
        ("coupling", "coupling", ""),
        ("variables", "QP variables", "d"),
        ("build_s", "build [s]", ".2f"),
        ("piqp_setup_s", "PIQP setup [s]", ".2f"),
        ("piqp_solve_s", "PIQP solve [s]", ".2f"),
        ("warm_solve_median_ms", "warm solve [ms]", ".3f"),
        ("solve_e2e_s", "problem + msmpc.solve [s]", ".2f"),
        ("status", "status", ""),
        ("peak_rss_mb", "peak RSS [MB]", ".0f"),
    ]
    print(table(rows, cols))
    return rows


def sizes_table(here: str, tiny: bool) -> list[dict]:
    """Receding-horizon step time and memory versus S and N (the MPC path)."""
    if tiny:
        cases = [(4, 10, "delayed", 1), (4, 10, "stagewise", 2)]
    else:
        cases = [(S, N, "delayed", 1) for S in (4, 16, 64, 256) for N in (10, 50, 99, 200)]
        cases += [(4**r, 99, "stagewise", r) for r in (1, 2, 3)]
    rows = []
    for S, N, br, r in cases:
        rows.append(_run_case(CASE.format(here=here, S=S, N=N, branching=br, r=r)))
        print(
            f"S={rows[-1]['S']} N={N} {br} r={r}: {rows[-1]['step_median_ms']:.3f} ms/step",
            file=sys.stderr,
            flush=True,
        )
    cols = [
        ("S", "S", "d"),
        ("N", "N", "d"),
        ("branching", "tree", ""),
        ("robust_horizon", "r", "d"),
        ("variables", "QP variables", "d"),
        ("constraints", "constraints", "d"),
        ("nnz", "nnz(A)+nnz(P)", "d"),
        ("step_median_ms", "step median [ms]", ".3f"),
        ("piqp_solve_median_ms", "PIQP solve [ms]", ".3f"),
        ("first_step_s", "first step incl. setup [s]", ".3f"),
        ("peak_rss_mb", "peak RSS [MB]", ".0f"),
    ]
    print(table(rows, cols))
    return rows


UNIT_BACKENDS = ("piqp", "clarabel", "highs", "proxqp", "osqp")


def _unit_trees(tiny: bool) -> list[tuple[msmpc.MultiStageProblem, np.ndarray]]:
    """Random strictly convex trees with box bounds on states and inputs."""
    specs = [(0, "delayed", 2, 3)] if tiny else [
        (0, "delayed", 2, 3), (1, "delayed", 1, 4), (2, "stagewise", 2, 2), (3, "delayed", 3, 4)
    ]  # fmt: skip
    trees = []
    for seed, branching, r, n_sys in specs:
        rng = np.random.default_rng(seed)
        systems = []
        for _ in range(n_sys):
            a = rng.normal(size=(3, 3))
            a = 0.95 * a / max(1.0, np.max(np.abs(np.linalg.eigvals(a))))
            systems.append(msmpc.DiscreteSystem(a, rng.normal(size=(3, 2))))
        m = rng.normal(size=(3, 3))
        problem = msmpc.MultiStageProblem(
            systems=systems, horizon=6 if branching == "delayed" else 3, robust_horizon=r,
            branching=branching, u_min=-1.0, u_max=1.0, x_min=-5.0, x_max=5.0,
            stage_cost=msmpc.QuadraticCost(
                Q=m @ m.T + 0.1 * np.eye(3), R=rng.uniform(0.1, 1.0) * np.eye(2),
                q=rng.normal(size=3), r=rng.normal(size=2),
            ),
            terminal_cost=msmpc.QuadraticCost(Q=2.0 * np.eye(3)),
        )  # fmt: skip
        trees.append((problem, 0.5 * rng.normal(size=3)))
    return trees


def _unit_case(problem, x0, base, solver, what, k) -> tuple[bool, float]:
    from rescale import rescaled

    scale = {what: 10.0**k}
    scaled, y0 = rescaled(problem, x0, **scale)
    plan = msmpc.solve(scaled, y0, solver=solver, raise_on_failure=False)
    if plan.status != base.status:
        return False, np.nan
    if plan.status != "optimal":
        return True, 0.0
    err = np.abs(plan.u / scale.get("su", 1.0) - base.u).max() / np.abs(base.u).max()
    return bool(err <= 1e-6), float(err)


def units_table(here: str, tiny: bool) -> list[dict]:
    """Compare status and controls (1e-6 relative) after a change of units, per backend."""
    sys.path.insert(0, str(Path(here).parent / "tests"))
    backends = [b for b in UNIT_BACKENDS if b in msmpc.available_solvers()]
    trees = _unit_trees(tiny)
    bases = [{b: msmpc.solve(p, x0, solver=b, raise_on_failure=False) for b in backends}
             for p, x0 in trees]  # fmt: skip
    rows = []
    for what, label in (("sx", "states"), ("su", "inputs"), ("sc", "cost")):
        for k in range(-8, 9, 4 if tiny else 1):
            row = {"scaled": label, "k": k}
            for b in backends:
                cases = [
                    _unit_case(p, x0, base[b], b, what, k)
                    for (p, x0), base in zip(trees, bases, strict=True)
                    if base[b].status == "optimal"
                ]
                agree = sum(ok for ok, _ in cases)
                worst = max((e for _, e in cases if np.isfinite(e)), default=0.0)
                row[b] = f"{agree}/{len(cases)} ({worst:.0e})"
                row[f"{b}_agree"], row[f"{b}_cases"], row[f"{b}_worst"] = agree, len(cases), worst
            rows.append(row)
        print(f"units: {label} done", file=sys.stderr, flush=True)
    cols = [("scaled", "scaled", ""), ("k", "10^k", "d")] + [(b, b, "") for b in backends]
    print(table(rows, cols))
    total = {b: (sum(r[f"{b}_agree"] for r in rows), sum(r[f"{b}_cases"] for r in rows))
             for b in backends}  # fmt: skip
    print("agreeing / cases: " + ", ".join(f"{b} {a}/{n}" for b, (a, n) in total.items()))
    return rows


TABLES = {"sizes": sizes_table, "coupling": coupling_table, "units": units_table}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", choices=[*TABLES, "all"], default="all")
    parser.add_argument("--tiny", action="store_true", help="small cases only (CI smoke run)")
    parser.add_argument(
        "--timeout", type=float, default=60.0, help="seconds before a coupling case is cut off"
    )
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/scaling.json"))
    args = parser.parse_args()
    here = str(Path(__file__).resolve().parent)
    names = list(TABLES) if args.table == "all" else [args.table]
    result = {}
    for name in names:
        print(f"\n## {name}\n")
        if name == "coupling":
            result[name] = coupling_table(here, args.tiny, args.timeout)
        else:
            result[name] = TABLES[name](here, args.tiny)
    write_json(
        args.json,
        {
            "benchmark": "scaling",
            "machine": machine(),
            "settings": vars(args) | {"json": str(args.json)},
            "tables": result,
        },
    )


if __name__ == "__main__":
    main()
