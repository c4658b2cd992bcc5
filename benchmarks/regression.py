"""Per-step time of the existing benchmark loops: this checkout against another revision.

Each case — the README's shrinking SASA loop, vs_dompc's receding20 / grid16 / oscillating
loops and a 64-scenario receding loop of scaling.py — runs in a fresh interpreter, once on
this checkout and once on ``--against`` (a git revision checked out into a temporary
worktree), alternating for ``--repeat`` rounds.  The table reports the median per-step wall
time of each side and their ratio (new / old), and the largest difference of the loops'
final states: the "no per-step regression" check of a change to the solver layer.
``--cases`` also takes ``cstr_sqp`` and ``cstr_sqp3``: do-mpc's CSTR (``examples/cstr.py``,
collocation) on the corner plant of ``benchmarks/nonlinear.py``, 30 steps, SQP iterated to
convergence and three QPs per step.

    python benchmarks/regression.py [--against REV] [--repeat R] [--cases a,b] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, table, write_json

ROOT = Path(__file__).resolve().parents[1]

CASE = r"""
import json, sys, time
import numpy as np
root = {root!r}
sys.path[:0] = [root, root + "/benchmarks", root + "/examples"]
from _common import limit_blas_threads
limit_blas_threads()
import msmpc
case = {case!r}
if case == "sasa_shrinking":
    import sasa_closed_loop as sc
    problem, plant = sc.build(99)
    make, x0, steps = (lambda: msmpc.MPC(problem, mode="shrinking")), np.zeros(2), 99
elif case in ("receding20", "grid16"):
    import vs_dompc as vd
    problem, mode = vd.msmpc_problem(case)
    plant = vd.plant() if callable(getattr(vd, "plant", None)) else vd.plant
    make, x0 = (lambda: msmpc.MPC(problem, mode=mode)), np.zeros(2)
    steps = 40 if mode == "receding" else problem.horizon
elif case == "oscillating":
    import oscillating_masses as om
    plant = msmpc.DiscreteSystem(om.A, om.B)
    make = lambda: msmpc.MPC(om.build_problem(), initial_input=np.zeros(1))
    x0, steps = om.initial_state(), 50
elif case.startswith("cstr_sqp"):
    import cstr
    plant = cstr.true_plant(1.05, 0.9)
    iterations = 3 if case == "cstr_sqp3" else "converge"
    make = lambda: cstr.build_controller("current", method="collocation", iterations=iterations)
    x0, steps, reference = cstr.X0, 30, cstr.x_reference()
else:  # receding64
    nk = 8
    kj = [(k, j) for k in np.linspace(2.4, 3.6, nk) for j in np.linspace(0.55, 1.45, 8)]
    systems = [msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(1 / 99, "zoh")
               for k, j in kj]
    problem = msmpc.MultiStageProblem(
        systems=systems, horizon=99, robust_horizon=1,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
        u_min=-1.0, u_max=1.0)
    plant = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(1 / 99, "zoh")
    make, x0, steps = (lambda: msmpc.MPC(problem, mode="receding")), np.zeros(2), 20
reference = locals().get("reference")
ctrl = make()
msmpc.closed_loop(plant, ctrl, x0, steps, reference=reference)  # set-up and warm caches
best = []
for _ in range(3):
    ctrl.reset()
    res = msmpc.closed_loop(plant, ctrl, x0, steps, reference=reference)
    best.append(float(np.median(res.step_time)))
print(json.dumps({{"step_s": min(best), "final_state": np.asarray(res.x[-1]).tolist()}}))
"""

CASES = ("sasa_shrinking", "receding20", "grid16", "oscillating", "receding64")
#: Cases run only when ``--cases`` names them.
EXTRA_CASES = ("cstr_sqp", "cstr_sqp3")


def _run(root: Path, case: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run(
        [sys.executable, "-c", CASE.format(root=str(root), case=case)],
        capture_output=True, text=True, check=True, env=env, cwd=root,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default="HEAD~1", help="git revision to compare with")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/regression.json"))
    args = parser.parse_args()
    cases = [c for c in args.cases.split(",") if c]
    unknown = sorted(set(cases) - set(CASES) - set(EXTRA_CASES))
    if unknown or not cases:
        raise SystemExit(f"unknown cases {unknown}; choose from {[*CASES, *EXTRA_CASES]}")
    rev = subprocess.run(
        ["git", "rev-parse", "--short", args.against], capture_output=True, text=True,
        check=True, cwd=ROOT,
    ).stdout.strip()  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        old_root = Path(tmp) / "old"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(old_root), rev],
            capture_output=True, check=True, cwd=ROOT,
        )  # fmt: skip
        try:
            for case in cases:
                new, old = [], []
                for _ in range(args.repeat):
                    old.append(_run(old_root, case))
                    new.append(_run(ROOT, case))
                final_dx = float(np.abs(np.subtract(new[0]["final_state"],
                                                    old[0]["final_state"])).max())  # fmt: skip
                same = final_dx <= 1e-7
                t_new = float(np.median([r["step_s"] for r in new]))
                t_old = float(np.median([r["step_s"] for r in old]))
                rows.append({
                    "case": case, "old_us": 1e6 * t_old, "new_us": 1e6 * t_new,
                    "ratio": t_new / t_old, "same_closed_loop": bool(same),
                    "final_dx": final_dx,
                })  # fmt: skip
                print(f"{case}: {t_new / t_old:.3f}", file=sys.stderr, flush=True)
        finally:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(old_root)], cwd=ROOT, check=False
            )
    cols = [
        ("case", "case", ""),
        ("old_us", f"{rev} [µs/step]", ".1f"),
        ("new_us", "this checkout [µs/step]", ".1f"),
        ("ratio", "new / old", ".3f"),
        ("same_closed_loop", "same closed loop (1e-7)", ""),
        ("final_dx", "final ‖Δx‖∞", ".1e"),
    ]
    print(table(rows, cols))
    write_json(
        args.json,
        {
            "benchmark": "regression",
            "machine": machine(),
            "settings": vars(args) | {"json": str(args.json), "against_rev": rev},
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
