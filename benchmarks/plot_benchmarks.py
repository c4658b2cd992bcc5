"""Draw docs/figures/time_per_step.png from the JSON of scaling.py and vs_dompc.py.

python benchmarks/plot_benchmarks.py [--results results/benchmarks] [--out docs/figures]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("results/benchmarks"))
    parser.add_argument("--out", type=Path, default=Path("docs/figures"))
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scaling = json.loads((args.results / "scaling.json").read_text())["tables"]["sizes"]
    vs = json.loads((args.results / "vs_dompc.json").read_text())["rows"]
    fig, ax = plt.subplots(figsize=(6.5, 4.2), layout="constrained")
    d = [r for r in scaling if r["branching"] == "delayed"]
    ax.loglog(
        [r["S"] * r["N"] for r in d],
        [r["step_median_ms"] for r in d],
        "o",
        label="msmpc, delayed tree (receding)",
    )
    s = [r for r in scaling if r["branching"] == "stagewise"]
    ax.loglog(
        [r["S"] * r["N"] for r in s],
        [r["step_median_ms"] for r in s],
        "s",
        label="msmpc, stagewise tree r = 1..3",
    )
    sizes = {"shrinking": 4 * 99, "receding20": 4 * 20, "grid16": 16 * 99}
    for tool, marker in (
        ("msmpc", "*"),
        ("do-mpc (IPOPT)", "X"),
        ("naive rebuild + qpsolvers", "^"),
    ):
        rows = [r for r in vs if r["tool"] == tool]
        ax.loglog(
            [sizes[r["case"]] for r in rows],
            [r["cpu_median_ms"] for r in rows],
            marker,
            ms=10,
            label=f"{tool}, SASA comparison cases",
        )
    ax.set_xlabel("scenarios × horizon  (S·N)")
    ax.set_ylabel("time per MPC step, median [ms]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "time_per_step.png", dpi=150)
    print(f"wrote {args.out / 'time_per_step.png'}")


if __name__ == "__main__":
    main()
