"""The ``uccd`` command.

``uccd reproduce STUDY [--json PATH] [--plots DIR] [--mu-k VALUE] [--workers N]
[--scheduler ADDRESS] [--fast]``

Without ``--json`` it prints a readable table with the paper's numbers beside ours; progress
lines go to stderr.  Bad arguments give a one-line error and exit code 2; Ctrl-C stops a run
with exit code 130.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import NoReturn

import numpy as np

import msmpc

from .studies import STUDIES, run_study

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"uccd: error: {message}\n")


def _positive_float(text: str) -> float:
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--mu-k must be a number, got {text!r}") from None
    if not math.isfinite(val) or val <= 0:
        raise argparse.ArgumentTypeError(f"--mu-k must be a finite number > 0, got {text}")
    return val


def _workers(text: str) -> int:
    try:
        val = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers must be an integer, got {text!r}") from None
    if val < 1:
        raise argparse.ArgumentTypeError(f"--workers must be >= 1, got {val}")
    return val


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser of ``uccd``."""
    parser = _Parser(
        prog="uccd", description="Uncertain control co-design of the SASA problem on msmpc."
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    rep = sub.add_parser(
        "reproduce", help="run one study of the paper and compare with its numbers"
    )
    rep.add_argument(
        "study",
        choices=[*sorted(STUDIES), "all"],
        metavar="STUDY",
        help=f"one of {', '.join(sorted(STUDIES))}",
    )
    rep.add_argument("--json", type=Path, help="write the results as one JSON object to PATH")
    rep.add_argument("--plots", type=Path, help="write the study's figures (PNG + PDF) into DIR")
    rep.add_argument(
        "--mu-k", type=_positive_float, help="evaluate at this design instead of optimising"
    )
    rep.add_argument(
        "--workers", type=_workers, default=1, help="local worker processes (default 1)"
    )
    rep.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler for the inner solves")
    rep.add_argument(
        "--out",
        type=Path,
        default=Path("results/reproduction"),
        help="output directory of 'all' (REPORT.md, json/, figures/)",
    )
    rep.add_argument("--fast", action="store_true", help="reduced settings (quick check)")
    rep.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return parser


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        val = float(obj)
        return val if math.isfinite(val) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``uccd`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    from .formulations import MU_K_UPPER

    if args.mu_k is not None and args.study != "ccd" and args.mu_k <= 0.6:
        print(
            "uccd: error: --mu-k must exceed the plant bound "
            f"k_s*sigma_k = 0.6 for {args.study}, got {args.mu_k}",
            file=sys.stderr,
        )
        return 2
    if args.mu_k is not None and args.mu_k > 10 * MU_K_UPPER:
        print(
            f"uccd: error: --mu-k {args.mu_k} is outside the studied range (0, {10 * MU_K_UPPER}]",
            file=sys.stderr,
        )
        return 2
    if args.study == "all":
        if args.mu_k is not None:
            print("uccd: error: --mu-k applies to one study, not to 'all'", file=sys.stderr)
            return 2
        return _run_all(args)
    try:
        options = {"mu_k": args.mu_k, "fast": args.fast, "progress": not args.quiet}
        options["workers"] = args.workers
        if args.scheduler is not None:
            options["scheduler"] = args.scheduler
        result = run_study(args.study, **options)
    except KeyboardInterrupt:
        print("uccd: interrupted", file=sys.stderr)
        return 130
    except msmpc.MSMPCError as exc:
        print(f"uccd: error: {exc}", file=sys.stderr)
        return 1
    data = _jsonable(result.data)
    data["settings"]["fast"] = args.fast
    data["settings"]["workers"] = args.workers
    if args.plots is not None:
        from .figures import make_figures

        data["figures"] = make_figures(args.study, result, args.plots)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(data, indent=2))
        print(f"wrote {args.json}", file=sys.stderr)
    else:
        from .report import format_study

        print(format_study(data))
    return 0


def _run_all(args: argparse.Namespace) -> int:
    """``uccd reproduce all``: every study, JSON + figures + REPORT.md under ``--out``."""
    import time

    from .figures import make_figures
    from .report import write_report
    from .studies import run_all

    t0 = time.perf_counter()
    try:
        results = run_all(
            fast=args.fast, progress=not args.quiet, workers=args.workers, scheduler=args.scheduler
        )
    except KeyboardInterrupt:
        print("uccd: interrupted", file=sys.stderr)
        return 130
    except msmpc.MSMPCError as exc:
        print(f"uccd: error: {exc}", file=sys.stderr)
        return 1
    out = args.out
    datas = {}
    for name, result in results.items():
        data = _jsonable(result.data)
        data["settings"]["fast"] = args.fast
        data["settings"]["workers"] = args.workers
        data["figures"] = make_figures(name, result, args.plots or out / "figures")
        (out / "json").mkdir(parents=True, exist_ok=True)
        (out / "json" / f"{name}.json").write_text(json.dumps(data, indent=2))
        datas[name] = data
    total = time.perf_counter() - t0
    report = write_report(datas, out, total)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps({"study": "all", "time_s": total, "studies": datas}, indent=2)
        )
    print(f"wrote {report} ({total:.1f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
