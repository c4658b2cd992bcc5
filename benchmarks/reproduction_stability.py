"""Check that every reproduced number survives rounding-level perturbations (issue 26).

Runs the whole reproduction (``uccd reproduce all --workers 2``) four times — as it is, with
the inner solvers' tolerances tightened and loosened by 10x (``--tolerance-scale 0.1`` and
``10``) and with every outer scan offset by half a step (``--scan-offset 0.5``) — and
compares each perturbed REPORT.md with the unperturbed one line by line on every number
except timings (:func:`uccd.report_check.report_differences`).  A line that differs names a
number that is not determined to its printed digits; the table lists them with both values.

    python benchmarks/reproduction_stability.py [--out DIR] [--json PATH] [--markdown PATH]
        [--only NAMES]

Each run is a subprocess with ``--resume``, so an interrupted study keeps its finished runs;
``--only`` runs the named variants and compares the others' earlier runs in ``--out``.
Takes about four main jobs (~35 min on 2 cores).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, write_json

#: (name, --scan-offset, --tolerance-scale) of every run; the first is the reference.
VARIANTS = (
    ("as is", 0.0, 1.0),
    ("tolerances x0.1", 0.0, 0.1),
    ("tolerances x10", 0.0, 10.0),
    ("scan offset 1/2", 0.5, 1.0),
)


def run_variant(out: Path, name: str, offset: float, scale: float) -> dict:
    """Run the reproduction under one perturbation (resuming what an earlier run finished)."""
    target = out / name.replace(" ", "_").replace("/", "-")
    cmd = ["uccd", "reproduce", "all", "--workers", "2", "--quiet", "--resume", "--out",
           str(target), "--scan-offset", str(offset), "--tolerance-scale", str(scale)]  # fmt: skip
    t0 = time.perf_counter()
    print(f"[stability] {name}: {' '.join(cmd)}", file=sys.stderr, flush=True)
    proc = subprocess.run(cmd, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"[stability] {name} failed with exit code {proc.returncode}")
    elapsed = time.perf_counter() - t0
    print(f"[stability] {name}: done in {elapsed:.0f} s", file=sys.stderr, flush=True)
    return {"name": name, "scan_offset": offset, "tolerance_scale": scale,
            "report": str(target / "REPORT.md"), "time_s": elapsed}  # fmt: skip


def finished_variant(out: Path, name: str, offset: float, scale: float) -> dict | None:
    """Return a variant's earlier run (its REPORT.md), or None when it has none."""
    report = out / name.replace(" ", "_").replace("/", "-") / "REPORT.md"
    if not report.exists():
        print(f"[stability] {name}: no earlier run in {report.parent}, left out", file=sys.stderr)
        return None
    return {"name": name, "scan_offset": offset, "tolerance_scale": scale,
            "report": str(report), "time_s": float("nan")}  # fmt: skip


def compare(runs: list[dict]) -> list[dict]:
    """Differences of every perturbed report from the reference one."""
    from uccd.report_check import report_differences

    reference = Path(runs[0]["report"]).read_text(encoding="utf-8")
    for run in runs[1:]:
        text = Path(run["report"]).read_text(encoding="utf-8")
        run["differences"] = [
            {"line": d.committed_line, "as_is": d.committed, "perturbed": d.fresh}
            for d in report_differences(reference, text)
        ]
    return runs


def markdown(runs: list[dict]) -> str:
    """Return the stability table and every differing line."""
    lines = [
        "# Reproduction stability (output of `python benchmarks/reproduction_stability.py`)",
        "",
        "The whole reproduction re-run under each perturbation and compared with the "
        "unperturbed REPORT.md on every number except timings (`uccd check-report`'s "
        "masking).  A differing line is a number not determined to its printed digits.",
        "",
        "| run | --scan-offset | --tolerance-scale | lines differing | time [s] |",
        "|---|---|---|---|---|",
    ]
    for r in runs:
        n = "reference" if "differences" not in r else str(len(r["differences"]))
        took = "earlier run" if r["time_s"] != r["time_s"] else f"{r['time_s']:.0f}"
        lines.append(f"| {r['name']} | {r['scan_offset']:g} | {r['tolerance_scale']:g} | {n} | "
                     f"{took} |")  # fmt: skip
    for r in runs[1:]:
        if r["differences"]:
            lines += ["", f"## {r['name']}: differing lines", ""]
            for d in r["differences"]:
                lines += [f"- report line {d['line']}", f"  - as is:     `{d['as_is']}`",
                          f"  - perturbed: `{d['perturbed']}`"]  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> None:
    """Run every variant, compare, print the table, write JSON and Markdown."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/stability"))
    parser.add_argument("--json", type=Path, default=Path("benchmarks/results/stability.json"))
    parser.add_argument("--markdown", type=Path, default=Path("docs/reproduction_stability.md"))
    parser.add_argument("--only", help="comma-separated variant names to run (default: all)")
    args = parser.parse_args()
    wanted = None if args.only is None else {n.strip() for n in args.only.split(",")}
    runs = [run_variant(args.out, *v) if wanted is None or v[0] in wanted
            else finished_variant(args.out, *v) for v in VARIANTS]  # fmt: skip
    runs = compare([r for r in runs if r is not None])
    text = markdown(runs)
    print(text)
    from msmpc.io import atomic_write_text

    atomic_write_text(args.markdown, text)
    write_json(args.json, {"machine": machine(), "runs": runs})


if __name__ == "__main__":
    main()
