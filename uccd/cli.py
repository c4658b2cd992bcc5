"""The ``uccd`` command.

``uccd reproduce STUDY|all [--json PATH] [--plots DIR] [--out DIR] [--mu-k VALUE]
[--workers N] [--scheduler ADDRESS] [--sampling S] [--samples N] [--convergence] [--resume]
[--fast] [--quiet]``; ``uccd check-report COMMITTED FRESH`` (CI: the committed report equals
a fresh one on every number except timings, :mod:`uccd.report_check`).

Without ``--json`` it prints a readable table with the paper's numbers beside ours; progress
lines go to stderr (none with ``--quiet``).  Every file is written atomically (a temporary
file renamed into place).  ``all`` writes each study's JSON and figures as soon as that study
finishes; ``--resume`` skips studies whose JSON is already complete.  Errors are one line:
exit code 2 for a bad argument (including an unusable output path or an unreachable
scheduler, checked before the run), 1 for a failed run, 130 for Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

import msmpc

from .registry import REGISTRY, run_study

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"uccd: error: {message}\n")


def _number(text: str, option: str, kind: type, ok: Callable[[Any], bool], need: str) -> Any:
    """Parse ``text`` as ``kind`` (int or float) and check it (errors name ``option``)."""
    noun = "an integer" if kind is int else "a number"
    try:
        val = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{option} must be {noun}, got {text!r}") from None
    if not ok(val):
        raise argparse.ArgumentTypeError(f"{option} must {need}, got {text}")
    return val


def _positive_float(text: str) -> float:
    return _number(text, "--mu-k", float, lambda v: math.isfinite(v) and v > 0,
                   "be a finite number > 0")  # fmt: skip


def _workers(text: str) -> int:
    return _number(text, "--workers", int, lambda v: v >= 1, "be >= 1")


def _samples(text: str) -> int:
    return _number(text, "--samples", int, lambda v: 10 <= v <= 10**7, "lie in [10, 10**7]")


def _fraction(text: str) -> float:
    return _number(text, "--scan-offset", float, lambda v: 0.0 <= v < 1.0, "lie in [0, 1)")


def _tolerance_scale(text: str) -> float:
    def ok(v: float) -> bool:
        return math.isfinite(v) and 1e-3 <= v <= 1e3

    return _number(text, "--tolerance-scale", float, ok, "lie in [1e-3, 1e3]")


def _path(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("the path is empty")
    return Path(text)


def _study_list(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in REGISTRY]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"--only takes study names from {', '.join(sorted(REGISTRY))}, got {text!r}"
        )
    return names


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
        choices=[*sorted(REGISTRY), "all"],
        metavar="STUDY",
        help=f"one of {', '.join(sorted(REGISTRY))}, or all (every study + REPORT.md)",
    )
    rep.add_argument("--json", type=_path, help="write the results as one JSON object to PATH")
    rep.add_argument("--plots", type=_path, help="write the study's figures (PNG + PDF) into DIR")
    rep.add_argument(
        "--mu-k", type=_positive_float, help="evaluate at this design instead of optimising"
    )
    rep.add_argument(
        "--workers", type=_workers, default=1, help="local worker processes (default 1)"
    )
    rep.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler for the inner solves")
    rep.add_argument(
        "--out",
        type=_path,
        default=Path("results/reproduction"),
        help="output directory of 'all' (REPORT.md, json/, figures/)",
    )
    rep.add_argument(
        "--sampling",
        choices=["independent", "paper-correlated", "sobol"],
        default="independent",
        help="olmc-se-mcs: how the samples are drawn (default independent)",
    )
    rep.add_argument("--samples", type=_samples, help="olmc-se-mcs: number of samples")
    rep.add_argument(
        "--convergence",
        action="store_true",
        help="olmc-se-mcs / olmc-se-gpc: add the convergence and reference runs (on in 'all')",
    )
    rep.add_argument(
        "--resume", action="store_true", help="all: skip studies whose JSON is complete"
    )
    rep.add_argument(
        "--only", type=_study_list, help="all: run only these studies (comma-separated)"
    )
    rep.add_argument("--fast", action="store_true", help="reduced settings (quick check)")
    rep.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    rep.add_argument(
        "--scan-offset",
        type=_fraction,
        default=0.0,
        help="shift every outer scan by this fraction of its step, in [0, 1) (stability runs)",
    )
    rep.add_argument(
        "--tolerance-scale",
        type=_tolerance_scale,
        default=1.0,
        help="scale the inner solvers' tolerances by this factor in [1e-3, 1e3] (stability runs)",
    )
    chk = sub.add_parser(
        "check-report",
        help="compare a committed report with a fresh one on every number except timings",
    )
    chk.add_argument("committed", type=_path, help="the committed report (docs/reproduction.md)")
    chk.add_argument("fresh", type=_path, help="a fresh run's REPORT.md")
    return parser


def _check_report(args: argparse.Namespace) -> int:
    """Print every differing line; exit 0 when the reports agree, 1 when they do not."""
    from .report_check import report_differences

    texts = []
    for path in (args.committed, args.fresh):
        try:
            texts.append(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            return _error(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}", 2)
    diffs = report_differences(*texts)
    for d in diffs:
        print(d)
    if diffs:
        return _error(
            f"{args.committed} differs from {args.fresh} on {len(diffs)} line(s) beyond "
            "timings; regenerate it with uccd reproduce all --workers 2",
            1,
        )
    print(f"{args.committed} equals {args.fresh} on every number except timings")
    return 0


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


def _error(message: str, code: int) -> int:
    print(f"uccd: error: {message}", file=sys.stderr)
    return code


def _check_arguments(args: argparse.Namespace) -> str | None:
    """Every argument problem that can be found before the run, as one message (or None)."""
    from .formulations import MU_K_UPPER

    if args.mu_k is not None and args.study != "ccd" and args.mu_k <= 0.6:
        return (
            "--mu-k must exceed the plant bound "
            f"k_s*sigma_k = 0.6 for {args.study}, got {args.mu_k}"
        )
    if args.mu_k is not None and args.mu_k > 10 * MU_K_UPPER:
        return f"--mu-k {args.mu_k} is outside the studied range (0, {10 * MU_K_UPPER}]"
    if args.study == "all" and args.mu_k is not None:
        return "--mu-k applies to one study, not to 'all'"
    mcs_only = args.samples is not None or args.sampling != "independent"
    if mcs_only and args.study != "olmc-se-mcs":
        return "--sampling and --samples apply to olmc-se-mcs only"
    if (args.resume or args.only) and args.study != "all":
        return "--resume and --only apply to 'all' only"
    try:
        if args.json is not None:
            msmpc.io.check_writable(args.json, what="--json")
        if args.plots is not None:
            msmpc.io.check_writable(args.plots, directory=True, what="--plots")
        if args.study == "all":
            msmpc.io.check_writable(args.out, directory=True, what="--out")
        if args.scheduler is not None:
            from msmpc.executors import connect

            connect(args.scheduler).close()
    except msmpc.MSMPCError as exc:
        return str(exc)
    return None


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``uccd`` command; returns the exit code."""
    import msmpc.io

    args = build_parser().parse_args(argv)
    if args.command == "check-report":
        return _check_report(args)
    problem = _check_arguments(args)
    if problem is not None:
        return _error(problem, 2)
    from .perturbation import Perturbation, applied

    try:
        with applied(Perturbation(args.scan_offset, args.tolerance_scale)):
            return _run_all(args) if args.study == "all" else _run_one(args)
    except KeyboardInterrupt:
        print("uccd: interrupted (finished results were kept)", file=sys.stderr)
        return 130
    except msmpc.OutputError as exc:
        return _error(str(exc), 1)
    except OSError as exc:  # e.g. ENOSPC while a figure library writes
        return _error(f"{exc.strerror or exc} ({getattr(exc, 'filename', '')})", 1)
    except msmpc.MSMPCError as exc:
        return _error(str(exc), 1)
    except Exception as exc:  # a worker process that died takes its pool with it
        if type(exc).__name__ not in WORKER_DEATHS:
            raise
        return _error(
            f"a worker process died ({type(exc).__name__}: {exc}); the studies finished "
            "before it are written — run again with --resume",
            1,
        )


#: Exceptions by which an executor reports a dead worker (concurrent.futures, Dask).
WORKER_DEATHS = ("BrokenProcessPool", "BrokenExecutor", "KilledWorker")


def _options(args: argparse.Namespace) -> dict:
    options = {"mu_k": args.mu_k, "fast": args.fast, "progress": not args.quiet}
    options["workers"] = args.workers
    if args.scheduler is not None:
        options["scheduler"] = args.scheduler
    if args.study == "olmc-se-mcs":
        options |= {"sampling": args.sampling, "samples": args.samples}
    if args.study in ("olmc-se-mcs", "olmc-se-gpc"):
        options["convergence"] = args.convergence
    return options


def _study_data(name: str, result, args: argparse.Namespace, plots) -> dict:
    data = _jsonable(result.data)
    data["settings"]["fast"] = args.fast
    data["settings"]["workers"] = args.workers
    data["settings"]["perturbation"] = {
        "scan_offset": args.scan_offset,
        "tolerance_scale": args.tolerance_scale,
    }
    if plots is not None:
        data["figures"] = REGISTRY[name].draw(result, plots)
    return data


def _run_one(args: argparse.Namespace) -> int:
    result = run_study(args.study, **_options(args))
    data = _study_data(args.study, result, args, args.plots)
    if args.json is not None:
        msmpc.io.atomic_write_text(args.json, json.dumps(data, indent=2))
        print(f"wrote {args.json}", file=sys.stderr)
    else:
        from .report import format_study

        print(format_study(data))
    return 0


def _finished(path: Path, fast: bool, name: str, perturbation: dict | None = None) -> dict | None:
    """Return a study JSON completed by an earlier run with the same settings, or None.

    Anything this command did not write — unreadable, deeply nested, another study's, a
    different schema (the report's formatter cannot read it) — counts as absent: the
    study runs again.
    """
    from .report import format_study

    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(data, dict) or data.get("complete") is not True:
        return None
    settings = data.get("settings")
    if not isinstance(settings, dict) or settings.get("fast") != fast:
        return None
    unperturbed = {"scan_offset": 0.0, "tolerance_scale": 1.0}
    if settings.get("perturbation", unperturbed) != (perturbation or unperturbed):
        return None
    if data.get("study", name) != name:
        return None
    try:
        format_study(data)
    except Exception:  # a file of unknown shape: any failure means "not ours"
        return None
    return data


def _run_all(args: argparse.Namespace) -> int:
    """``uccd reproduce all``: each study's JSON + figures as it finishes, then REPORT.md."""
    import time

    from .registry import ALL_ORDER, iter_all
    from .report import write_report

    t0 = time.perf_counter()
    out = args.out
    datas: dict[str, dict] = {}
    if args.resume:
        perturbation = {"scan_offset": args.scan_offset, "tolerance_scale": args.tolerance_scale}
        for name in (*ALL_ORDER, "closed-loop"):
            done = _finished(out / "json" / f"{name}.json", args.fast, name, perturbation)
            if done is not None:
                datas[name] = done
    runner = iter_all(
        fast=args.fast,
        progress=not args.quiet,
        workers=args.workers,
        scheduler=args.scheduler,
        skip=set(datas),
        only=args.only,
    )
    ran: set[str] = set()
    for name, result in runner:
        ran.add(name)
        data = _study_data(name, result, args, args.plots or out / "figures")
        data["complete"] = True  # written last: a file without it is not a finished study
        msmpc.io.atomic_write_text(out / "json" / f"{name}.json", json.dumps(data, indent=2))
        datas[name] = data
    datas = {n: datas[n] for n in (*ALL_ORDER, "closed-loop") if n in datas}
    total = time.perf_counter() - t0
    resumed = sorted(set(datas) - ran)
    report = write_report(datas, out, total, resumed=resumed)
    if args.json is not None:
        msmpc.io.atomic_write_text(
            args.json, json.dumps({"study": "all", "time_s": total, "studies": datas}, indent=2)
        )
    print(f"wrote {report} ({total:.1f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
