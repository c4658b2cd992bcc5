"""Reproduce the paper's MSC-WCR co-design with the uccd building blocks
=====================================================================

The outer loop optimises the SASA stiffness mu_k over whole shrinking-horizon closed-loop
simulations of a 4-plant scenario-tree MPC (robust horizon 1).

    python examples/reproduce_msc_wcr.py [--fast] [--out DIR]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uccd.formulations import MSCEvaluator, msc_wcr
from uccd.paper import PAPER


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").strip().split("\n")[0])
    parser.add_argument("--fast", action="store_true", help="nt = 20 instead of 100")
    parser.add_argument("--out", type=Path, default=Path("results/examples"))
    args = parser.parse_args()
    nt = 20 if args.fast else 100
    evaluator = MSCEvaluator(nt=nt)  # shares PIQP workspaces across designs
    res = msc_wcr(nt=nt, evaluator=evaluator)
    paper = PAPER["msc-wcr"]
    print(
        f"MSC-WCR (nt = {nt}): objective {res.objective:.5f} at mu_k = {res.mu_k:.4f} "
        f"(paper {paper['objective']} at {paper['mu_k']}), "
        f"{res.outer.n_evaluations} closed loops, "
        f"{res.n_fallbacks} soft-constraint fallback steps"
    )
    print(f"true-plant final state: {res.x_final.round(6)}")
    args.out.mkdir(parents=True, exist_ok=True)
    res.evaluation.result.plot(
        args.out / "msc_wcr_closed_loop.png",
        state_labels=["xi1 [rad]", "xi2 [rad/s]"],
        input_labels=["u [N m]"],
    )
    print(f"figure in {args.out / 'msc_wcr_closed_loop.png'}")


if __name__ == "__main__":
    main()
