"""The studies of the reproduction, one :class:`Study` each, in one registry.

A study has a name (the CLI's word), the function that runs it, its report section
(:mod:`uccd.sections`), its figures (:mod:`uccd.figures`) and whether ``reproduce all``
runs it before the closed-loop study (which reuses the designs of the others).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msmpc

from . import figures, sections, studies
from .studies import StudyResult, log

__all__ = ["ALL_ORDER", "REGISTRY", "Study", "iter_all", "run_all", "run_study"]


@dataclass(frozen=True)
class Study:
    """One study: ``run(**options) -> StudyResult``, its report lines and its figures."""

    name: str
    run: Callable[..., StudyResult]
    section: Callable[[dict[str, Any]], list[str]] | None
    figures: Callable[[Any, Path], list[str]]
    in_all: bool = True
    convergence: bool = False  # ``reproduce all`` asks for its convergence runs

    def draw(self, result: Any, out: Any) -> list[str]:
        """Draw the study's figures into ``out``; returns the written paths."""
        return self.figures(result, Path(out))


REGISTRY: dict[str, Study] = {
    s.name: s
    for s in (
        Study("ccd", studies.study_ccd, sections.SECTIONS["ccd"], figures.fig_ccd),
        Study("olmc-wcr", studies.study_olmc_wcr, sections.SECTIONS["olmc-wcr"],
              figures.fig_olmc_wcr),
        Study("msc-wcr", studies.study_msc_wcr, sections.SECTIONS["msc-wcr"],
              figures.fig_msc_wcr),
        Study("olsc-wcr", studies.study_olsc_wcr, sections.SECTIONS["olsc-wcr"],
              figures.fig_olsc_wcr),
        Study("robust-horizon", studies.study_robust_horizon,
              sections.SECTIONS["robust-horizon"], figures.fig_robust_horizon),
        Study("uncertainty-scale", studies.study_uncertainty_scale,
              sections.SECTIONS["uncertainty-scale"], figures.fig_uncertainty_scale),
        Study("olmc-se-mcs", studies.study_olmc_se_mcs, None, figures.fig_olmc_se_mcs,
              convergence=True),
        Study("olmc-se-gpc", studies.study_olmc_se_gpc, None, figures.fig_olmc_se_gpc,
              convergence=True),
        Study("closed-loop", studies.study_closed_loop, sections.SECTIONS["closed-loop"],
              figures.fig_closed_loop, in_all=False),
    )
}  # fmt: skip

#: The studies ``reproduce all`` runs before the closed-loop study, in order.
ALL_ORDER = tuple(name for name, s in REGISTRY.items() if s.in_all)

#: The options :func:`run_study` passes on.
RUN_OPTIONS = frozenset(
    {"mu_k", "fast", "progress", "workers", "scheduler", "sampling", "samples", "convergence"}
)


def iter_all(
    *,
    fast: bool = False,
    progress: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    skip: Iterable[str] = (),
    only: Iterable[str] | None = None,
) -> Iterator[tuple[str, StudyResult]]:
    """Run every study in turn, yielding ``(name, result)`` as soon as each finishes.

    Studies named in ``skip`` (already finished by an earlier run) are not run.  The
    closed-loop study reuses the CCD, WCR and MCS designs computed here, or computes them
    itself when those studies were skipped.  ``only`` restricts the run to those studies.
    Convergence runs are on.
    """
    skip = set(skip)
    chosen = set(only) if only is not None else set(REGISTRY)
    options = {"fast": fast, "progress": progress, "workers": workers, "scheduler": scheduler}
    results: dict[str, StudyResult] = {}
    n = len(ALL_ORDER) + 1
    for i, name in enumerate(ALL_ORDER):
        if name not in chosen:
            continue
        if name in skip:
            log(progress, f"[all {i + 1}/{n}] {name}: done earlier, skipped")
            continue
        t0 = time.perf_counter()
        log(progress, f"[all {i + 1}/{n}] {name} ...")
        extra = {"convergence": True} if REGISTRY[name].convergence else {}
        results[name] = REGISTRY[name].run(**options, **extra)
        log(progress, f"[all] {name} done in {time.perf_counter() - t0:.1f} s")
        yield name, results[name]
    if "closed-loop" not in chosen:
        return
    if "closed-loop" in skip:
        log(progress, f"[all {n}/{n}] closed-loop: done earlier, skipped")
        return
    t0 = time.perf_counter()
    log(progress, f"[all {n}/{n}] closed-loop ...")
    yield "closed-loop", studies.study_closed_loop(designs=_designs(results), **options)
    log(progress, f"[all] closed-loop done in {time.perf_counter() - t0:.1f} s")


def _designs(results: dict[str, StudyResult]) -> dict[str, Any] | None:
    """Return the CCD, OLMC-WCR and MCS designs of this run, for the closed-loop study (or None)."""
    if not all(n in results for n in ("ccd", "olmc-wcr", "olmc-se-mcs")):
        return None
    mcs = results["olmc-se-mcs"].artefacts
    return {
        "ccd": results["ccd"].artefacts["ccd"],
        "olmc_wcr": results["olmc-wcr"].artefacts["olmc_wcr"],
        "mcs_independent": mcs["main"],
        "mcs_paper-correlated": mcs["corr"],
    }


def run_all(**options: Any) -> dict[str, StudyResult]:
    """Run every study (see :func:`iter_all`) and return the results by name."""
    return dict(iter_all(**options))


def run_study(name: str, **options: Any) -> StudyResult:
    """Run study ``name`` (a key of :data:`REGISTRY`) with keyword options."""
    if name not in REGISTRY:
        raise msmpc.ValidationError(f"unknown study {name!r}; choose from {sorted(REGISTRY)}")
    unknown = set(options) - RUN_OPTIONS
    if unknown:
        raise msmpc.UnknownOptionError(f"run_study got unknown option(s) {sorted(unknown)}")
    return REGISTRY[name].run(**options)
