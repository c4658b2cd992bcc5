"""Cold start: what a controller costs before it is fast — old commit and new, one run.

Every cell is measured in a *fresh process* (nothing imported, nothing cached), one case
per process, alternating between the two checkouts so both see the same machine:

* ``import`` — ``import msmpc`` alone;
* ``to 1st control`` — from ``import msmpc`` to the first control in hand: the import, the
  problem's construction (which imports the layers it needs), the controller, its first
  step — what a lazily imported namespace cannot hide;
* ``first step`` — the first ``step`` of a fresh controller (set-up included);
* ``first loop`` — the whole first closed loop of that controller;
* ``warm loop`` — the same controller's loop again after ``reset()`` (structures built);
* ``2nd ctrl`` — the first loop of a second controller of an equal (newly built) problem
  in the same process (what the shared structure saves);
* ``warm step`` — the median step of the warm loop;
* ``condense`` — the first ``condense_qp`` of the case's QP, in another fresh process (cases
  the condensed path takes).

Cases: the README's MSC quick start (4 scenarios, N = 99, shrinking, ``auto``) — also
vs_dompc's ``shrinking`` case — with ``grid16`` (16 scenarios) and ``receding20``; do-mpc's
oscillating masses at r = 1…3 and r = 0 (the nominal model alone, as do-mpc's n_robust = 0
predicts with one branch) (receding, 50 steps); do-mpc's rotating masses at r = 1
(9 scenarios, N = 20, 20 steps: the condensed path) and r = 2 (81 scenarios: the tree
interior point).  The plant is the nominal model of each case, simulated
by its own matrices (no API beyond ``MPC``/``step``/``reset``, so old commits run it too).

The old checkout is a ``git worktree`` of ``--base`` (default: the commit before the
cold-start work) in a temporary directory, put first on ``PYTHONPATH``.

    python benchmarks/cold_start.py [--base REV] [--cases a,b] [--repeat R] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, table, write_json  # noqa: E402

DEFAULT_BASE = "aadc120"
CASES = ("msc-quickstart", "grid16", "receding20", "oscillating-r0", "oscillating-r1",
         "oscillating-r2", "oscillating-r3", "rotating-r1", "rotating-r2")  # fmt: skip


# ---- the child: one case in a fresh process -----------------------------------------------
def _sasa(case: str):
    import msmpc

    if case == "grid16":
        kj = [(k, j) for k in np.linspace(2.4, 3.6, 4) for j in np.linspace(0.55, 1.45, 4)]
    else:
        kj = [(k, j) for k in (2.4, 3.6) for j in (0.55, 1.45)]
    kj = np.array(kj)
    dt = 1 / 99
    systems = [msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(dt, "zoh")
               for k, j in kj]  # fmt: skip
    horizon, mode = (20, "receding") if case == "receding20" else (99, "shrinking")
    prob = msmpc.MultiStageProblem(
        systems=systems, horizon=horizon, robust_horizon=1,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
        u_min=-1.0, u_max=1.0,
        terminal_x_max=np.column_stack([1.0 / kj[:, 0], np.full(len(kj), np.inf)]),
    )  # fmt: skip
    nominal = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(dt, "zoh")
    return prob, dict(mode=mode), (nominal.A, nominal.B), np.zeros(2), 99


def build_case(case: str):
    """``(problem, MPC options, (A, B) of the plant, x0, steps)`` of one case."""
    sys.path.insert(0, str(Path(os.environ.get("COLD_START_ROOT", ROOT)) / "examples"))
    if case.startswith("oscillating"):
        import oscillating_masses as om

        r = int(case[-1])  # r = 0: do-mpc's n_robust = 0, the nominal model alone
        prob = om.build_problem(robust_horizon=r) if r else om.build_problem(gains=(1.0,))
        return prob, dict(initial_input=np.zeros(1)), (om.A, om.B), om.initial_state(), 50
    if case.startswith("rotating"):
        import rotating_masses as rm

        p = rm.plant()
        return rm.build_problem(int(case[-1])), {}, (p.A, p.B), np.asarray(rm.X0, float), 20
    return _sasa(case)


def _loop(ctrl, plant, x0, steps) -> np.ndarray:
    A, B = plant
    x, times = np.array(x0, dtype=float), np.empty(steps)
    for k in range(steps):
        t0 = time.perf_counter()
        u = np.asarray(ctrl.step(x), dtype=float).ravel()
        times[k] = time.perf_counter() - t0
        x = A @ x + B @ u
    return times


def child(case: str) -> dict:
    """Measure one case (this process must be fresh)."""
    t0 = time.perf_counter()
    import msmpc

    t_import = time.perf_counter() - t0
    prob, options, plant, x0, steps = build_case(case)
    ctrl = msmpc.MPC(prob, **options)
    t_ready = time.perf_counter() - t0
    first = _loop(ctrl, plant, x0, steps)
    ctrl.reset()
    warm = _loop(ctrl, plant, x0, steps)
    second = _loop(msmpc.MPC(build_case(case)[0], **options), plant, x0, steps)
    return {
        "import_s": t_import, "first_step_s": float(first[0]), "first_loop_s": float(first.sum()),
        "first_control_s": t_ready + float(first[0]),
        "warm_loop_s": float(warm.sum()), "second_ctrl_loop_s": float(second.sum()),
        "warm_step_ms": 1e3 * float(np.median(warm)), "steps": steps,
        "msmpc_file": msmpc.__file__,
    }  # fmt: skip


def child_condense(case: str) -> dict:
    """Time the first ``condense_qp`` of the case's QP in this (fresh) process, if it condenses."""
    import msmpc
    from msmpc.qp import assemble, condense_qp
    from msmpc.solvers.auto import MAX_CONDENSED_VARIABLES, condensed_size

    qp = assemble(build_case(case)[0])
    if condensed_size(qp)[0] > MAX_CONDENSED_VARIABLES:
        return {"condense_ms": float("nan"), "msmpc_file": msmpc.__file__}
    t0 = time.perf_counter()
    condense_qp(qp)
    return {"condense_ms": 1e3 * (time.perf_counter() - t0), "msmpc_file": msmpc.__file__}


# ---- the parent: checkouts, alternation, the table -------------------------------------------
def _run_child(case: str, root: Path, mode: str = "--child") -> dict:
    env = dict(os.environ, PYTHONPATH=str(root), COLD_START_ROOT=str(root),
               OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")  # fmt: skip
    out = subprocess.run([sys.executable, __file__, mode, case], env=env, cwd=root,
                         capture_output=True, text=True, check=False)  # fmt: skip
    if out.returncode != 0:
        raise SystemExit(f"{case} at {root}: {out.stderr.strip().splitlines()[-1:]}")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    if not row["msmpc_file"].startswith(str(root)):
        raise SystemExit(f"{case}: imported {row['msmpc_file']}, not the checkout {root}")
    return row


def _best(rows: list[dict]) -> dict:
    """Per metric, the median over the repeats."""
    return {k: float(np.nanmedian([r[k] for r in rows])) if np.isfinite(rows[0][k]) else
            float("nan") for k in rows[0] if k != "msmpc_file"}  # fmt: skip


def _measure(cases, roots: dict[str, Path], repeat: int) -> list[dict]:
    out = []
    for case in cases:
        per: dict[str, list[dict]] = {name: [] for name in roots}
        for _ in range(repeat):
            for name, root in roots.items():  # alternate old / new
                row = _run_child(case, root)
                row.update(_run_child(case, root, "--child-condense"))
                per[name].append(row)
        for name in roots:
            row = _best(per[name])
            row.update(case=case, commit=name)
            row["first_vs_warm_step"] = 1e3 * row["first_step_s"] / row["warm_step_ms"]
            row["first_vs_warm_loop"] = row["first_loop_s"] / row["warm_loop_s"]
            out.append(row)
            print(f"{case:16s} {name:4s} first loop {row['first_loop_s']:.3f} s, warm loop "
                  f"{row['warm_loop_s']:.3f} s", file=sys.stderr)  # fmt: skip
    return out


COLUMNS = [
    ("case", "case", ""), ("commit", "commit", ""), ("import_s", "import s", ".2f"),
    ("first_control_s", "to 1st control s", ".2f"),
    ("first_step_s", "first step s", ".3f"), ("first_loop_s", "first loop s", ".3f"),
    ("warm_loop_s", "warm loop s", ".3f"), ("second_ctrl_loop_s", "2nd ctrl loop s", ".3f"),
    ("warm_step_ms", "warm step ms", ".2f"), ("first_vs_warm_step", "first / warm step", ".0f"),
    ("first_vs_warm_loop", "first / warm loop", ".1f"),
    ("condense_ms", "condense ms", ".1f"),
]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--child-condense", help=argparse.SUPPRESS)
    parser.add_argument("--base", default=DEFAULT_BASE, help="old commit (default %(default)s)")
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--repeat", type=int, default=3, help="fresh processes per cell")
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks/results/cold_start.json")
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return
    if args.child_condense:
        print(json.dumps(child_condense(args.child_condense)))
        return
    cases = [c for c in args.cases.split(",") if c]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        raise SystemExit(f"unknown cases {unknown}; choose from {list(CASES)}")
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old),
                        args.base], check=True, capture_output=True)  # fmt: skip
        try:
            rows = _measure(cases, {"old": old, "new": ROOT}, args.repeat)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)],
                           check=False, capture_output=True)  # fmt: skip
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True, check=False).stdout.strip()  # fmt: skip
    print(f"old = {args.base}, new = {head} (working tree); median of {args.repeat} fresh "
          "processes per cell\n")  # fmt: skip
    print(table(rows, COLUMNS))
    write_json(args.json, {"machine": machine(), "base": args.base, "head": head,
                           "repeat": args.repeat, "rows": rows})  # fmt: skip


if __name__ == "__main__":
    main()
