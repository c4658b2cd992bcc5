"""msmpc alone: receding-horizon step time, peak memory and QP size versus S and N.

Each case runs in a fresh subprocess (so peak RSS is that case's own): the SASA plant with S
scenarios on a (k, J) grid (delayed tree, robust horizon 1) for S ∈ {4, 16, 64, 256} and
N ∈ {10, 50, 99, 200}, plus the stagewise (do-mpc) tree with 4 realisations for r = 1, 2, 3
(S = 4, 16, 64).  A case = MPC setup + 20 receding steps on the nominal plant; the median
step time excludes the first (setup) step.

    python benchmarks/scaling.py [--tiny] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, table, write_json

CASE = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {here!r})
from _common import limit_blas_threads
limit_blas_threads()
import msmpc
S, N, branching, r = {S}, {N}, {branching!r}, {r}
if branching == "stagewise":
    kj = np.array([(k, j) for k in (2.4, 3.6) for j in (0.55, 1.45)])
else:
    nk = int(np.sqrt(S))
    ks, js = np.linspace(2.4, 3.6, nk), np.linspace(0.55, 1.45, S // nk)
    kj = np.array([(k, j) for k in ks for j in js])
systems = [
    msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(1 / 99, "zoh")
    for k, j in kj
]
prob = msmpc.MultiStageProblem(
    systems=systems, horizon=N, robust_horizon=r, branching=branching,
    terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
    u_min=-1.0, u_max=1.0,
    terminal_x_max=np.column_stack([1.0 / kj[:, 0], np.full(len(kj), np.inf)]),
)
qp = msmpc.assemble(prob)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="two small cases (CI smoke run)")
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/scaling.json"))
    args = parser.parse_args()
    here = str(Path(__file__).resolve().parent)
    if args.tiny:
        cases = [(4, 10, "delayed", 1), (4, 10, "stagewise", 2)]
    else:
        cases = [(S, N, "delayed", 1) for S in (4, 16, 64, 256) for N in (10, 50, 99, 200)]
        cases += [(4**r, 99, "stagewise", r) for r in (1, 2, 3)]
    rows = []
    for S, N, br, r in cases:
        out = subprocess.run(
            [sys.executable, "-c", CASE.format(here=here, S=S, N=N, branching=br, r=r)],
            capture_output=True,
            text=True,
            check=True,
        )
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(
            f"S={rows[-1]['S']} N={N} {br} r={r}: {rows[-1]['step_median_ms']:.3f} ms/step",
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
    write_json(
        args.json,
        {
            "benchmark": "scaling",
            "machine": machine(),
            "settings": vars(args) | {"json": str(args.json)},
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
