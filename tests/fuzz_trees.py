"""Random trees against the independent formulation (Clarabel): the long fuzz run.

    python tests/fuzz_trees.py [--cases 1000] [--seed 0]

Each case draws systems, horizon, robust horizon, branching and features, solves the tree
with msmpc (native PIQP) and the condensed reference (``reference_qp``), and compares the
objective and the controls.  Prints one line per 100 cases and a summary; exits 1 on any
disagreement.  ``tests/test_fuzz.py`` runs a bounded sample of the same cases in CI.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference_qp import solve_reference
from test_vocabulary import random_instance

import msmpc


def draw_case(rng: np.random.Generator) -> dict:
    """One random case description (all choices seeded by ``rng``)."""
    branching = str(rng.choice(["delayed", "stagewise"]))
    N = int(rng.integers(2, 4 if branching == "stagewise" else 7))
    choices = [1, 2, "full"] if branching == "stagewise" else [None, 0, 1, 2, "full"]
    rh = choices[int(rng.integers(len(choices)))]
    if isinstance(rh, int) and rh > N:
        rh = N
    return dict(
        seed=int(rng.integers(2**31)),
        robust_horizon=rh,
        branching=branching,
        n_sys=int(rng.integers(1, 3)),
        N=N,
        disturbance=bool(rng.integers(2)),
        control_horizon=int(rng.integers(1, N + 1)) if rng.random() < 0.3 else None,
    )


def check_case(case: dict) -> tuple[bool, str]:
    """Solve one case both ways; (agrees, message)."""
    kw = dict(case)
    seed = kw.pop("seed")
    problem, spec, data = random_instance(seed, **kw)
    try:
        plan = msmpc.solve(problem, **data)
    except msmpc.InfeasibleError:
        plan = None
    try:
        obj, u, _ = solve_reference(spec, data["x0"], data["x_ref"], data["u_ref"], data["u_prev"])
    except AssertionError:
        obj = None
    if plan is None or obj is None:
        return (plan is None) == (
            obj is None
        ), f"infeasible: msmpc {plan is None}, ref {obj is None}"
    gap = abs(plan.objective - obj) / max(1.0, abs(obj))
    du = float(np.max(np.abs(plan.u[:, 0] - u[:, 0])))
    return gap < 1e-6 and du < 1e-4 and plan.is_optimal(1e-6), f"gap {gap:.2e}, |du0| {du:.2e}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    bad = 0
    for i in range(args.cases):
        case = draw_case(rng)
        ok, msg = check_case(case)
        if not ok:
            bad += 1
            print(f"DISAGREE case {i}: {case}: {msg}", flush=True)
        if (i + 1) % 100 == 0:
            print(f"{i + 1}/{args.cases} cases, {bad} disagreements", file=sys.stderr, flush=True)
    print(f"{args.cases} cases (seed {args.seed}), {bad} disagreements")
    raise SystemExit(1 if bad else 0)


if __name__ == "__main__":
    main()
