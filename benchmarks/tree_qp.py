"""Tree-QP size and speed for S scenarios x N stages (msmpc engine benchmark).

For S in {4, 16, 64, 256} and N in {10, 50, 99, 200}: QP variables and constraints,
vectorised assembly time, cold solve (PIQP setup + solve), cached solve (PIQP ``update(b)``
+ solve on the same structure, new x0), and the naive baseline (assemble + ``qpsolvers.solve_qp``
with PIQP).  Prints a Markdown table and writes JSON.

    python benchmarks/tree_qp.py [--tiny] [--repeat R] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, median_time, sasa_grid_problem, table, write_json

import msmpc


def sasa_tree_problem(n_scenarios: int, horizon: int, robust_horizon=1) -> msmpc.MultiStageProblem:
    """SASA plant with S scenarios on a (k, J) grid of the paper's crisp box (mu_k = 3)."""
    return sasa_grid_problem(n_scenarios, horizon, "delayed", robust_horizon, dt=1 / horizon)


def run_case(S: int, N: int, repeat: int) -> dict:
    import qpsolvers

    prob = sasa_tree_problem(S, N)
    t_asm, qp = median_time(lambda: msmpc.qp.assemble(prob), repeat)
    x0a, x0b = np.zeros(2), np.array([0.0, 0.01])

    def cold():
        ws = msmpc.solvers.PIQPWorkspace()
        return ws, ws.solve(qp, qp.with_initial_state(x0a))

    t_cold, (ws, sol) = median_time(cold, repeat)
    assert sol.status == "optimal"
    flip = [x0a, x0b]
    counter = iter(range(10**9))

    def cached():
        return ws.solve(qp, qp.with_initial_state(flip[next(counter) % 2]))

    cached()
    t_cached, sol2 = median_time(cached, max(repeat, 5))
    assert sol2.status == "optimal"

    def naive():
        q = msmpc.qp.assemble(prob)
        return qpsolvers.solve_qp(
            q.P, q.q, None, None, q.A, q.with_initial_state(x0a), q.lb, q.ub, solver="piqp"
        )

    t_naive, z = median_time(naive, repeat)
    assert abs(qp.objective(z) - qp.objective(sol.z)) <= 1e-6 * max(1.0, abs(qp.objective(sol.z)))
    return {
        "S": S,
        "N": N,
        "variables": qp.n_variables,
        "constraints": qp.n_equalities + qp.n_inequalities,
        "nnz_A": int(qp.A.nnz),
        "assembly_ms": 1e3 * t_asm,
        "cold_ms": 1e3 * t_cold,
        "cached_ms": 1e3 * t_cached,
        "piqp_solve_ms": 1e3 * sol2.solve_time,
        "naive_ms": 1e3 * t_naive,
        "speedup_vs_naive": t_naive / t_cached,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="one small case (CI smoke run)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/tree_qp.json"))
    args = parser.parse_args()
    blas = limit_blas_threads()
    Ss, Ns = ([4], [10]) if args.tiny else ([4, 16, 64, 256], [10, 50, 99, 200])
    rows = []
    for S in Ss:
        for N in Ns:
            rows.append(run_case(S, N, args.repeat))
            r = rows[-1]
            print(
                f"S={S:4d} N={N:4d}: cached {r['cached_ms']:.3f} ms, cold {r['cold_ms']:.2f} ms",
                flush=True,
            )
    cols = [
        ("S", "S", "d"),
        ("N", "N", "d"),
        ("variables", "variables", "d"),
        ("constraints", "constraints", "d"),
        ("assembly_ms", "assembly [ms]", ".2f"),
        ("cold_ms", "cold solve [ms]", ".2f"),
        ("cached_ms", "cached update+solve [ms]", ".3f"),
        ("piqp_solve_ms", "PIQP solve [ms]", ".3f"),
        ("naive_ms", "naive rebuild+qpsolvers [ms]", ".2f"),
        ("speedup_vs_naive", "naive/cached", ".1f"),
    ]
    print(table(rows, cols))
    write_json(
        args.json,
        {
            "benchmark": "tree_qp",
            "machine": machine(),
            "blas": blas,
            "settings": vars(args) | {"json": str(args.json)},
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
