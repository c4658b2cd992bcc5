"""Wall time of the uccd studies against the issue targets and the paper's MATLAB times.

Each study runs ``--repeat`` times in this process (fresh objects each time, so setup is
included); the median is reported.  The MSC-WCR row is also run without sharing PIQP
workspaces between outer-loop designs, to show what structure reuse buys.

    python benchmarks/uccd_studies.py [--repeat R] [--fast] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import limit_blas_threads, machine, median_time, table, write_json

from uccd import formulations as F
from uccd.paper import PAPER


class _NoReuse(F.MSCEvaluator):
    """MSC evaluator that forgets its PIQP workspaces between designs (for comparison)."""

    def evaluate(self, mu_k, keep_plan=False):
        self.workspaces = {}
        return super().evaluate(mu_k, keep_plan)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--fast", action="store_true", help="nt = 30 for the MSC rows (smoke run)")
    parser.add_argument("--json", type=Path, default=Path("results/benchmarks/uccd_studies.json"))
    args = parser.parse_args()
    blas = limit_blas_threads()
    nt_msc = 30 if args.fast else 100
    cases = [
        ("ccd", 0.5, lambda: F.deterministic_ccd(100)),
        ("olmc-wcr", 2.0, lambda: F.olmc_wcr(nt=100)),
        ("msc-wcr", 5.0, lambda: F.msc_wcr(nt=nt_msc)),
        (
            "msc-wcr (no workspace reuse)",
            None,
            lambda: F.msc_wcr(nt=nt_msc, evaluator=_NoReuse(nt=nt_msc)),
        ),
    ]
    rows = []
    for name, target, fn in cases:
        t, out = median_time(fn, args.repeat)
        key = name.split(" ")[0]
        paper_t = PAPER.get(key, {}).get("time_s")
        rows.append(
            {
                "study": name,
                "time_s": t,
                "target_s": target if target is not None else float("nan"),
                "meets_target": (t <= target) if target is not None else None,
                "paper_time_s": paper_t,
                "speedup_vs_paper": paper_t / t if paper_t else float("nan"),
                "objective": out.objective if hasattr(out, "objective") else out.worst["objective"],
            }
        )
        print(f"{name}: {t:.3f} s", flush=True)
    cols = [
        ("study", "study", ""),
        ("time_s", "time here [s]", ".3f"),
        ("target_s", "target [s]", ".1f"),
        ("meets_target", "meets target", ""),
        ("paper_time_s", "paper (MATLAB, 12 cores) [s]", ""),
        ("speedup_vs_paper", "paper/ours", ".0f"),
        ("objective", "objective", ".5f"),
    ]
    print(table(rows, cols))
    write_json(
        args.json,
        {
            "benchmark": "uccd_studies",
            "machine": machine(),
            "blas": blas,
            "settings": vars(args) | {"json": str(args.json)},
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
