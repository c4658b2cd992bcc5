r"""Thin outer loops: maximise a scalar design objective :math:`f(\mu_k)` on an interval.

:func:`maximize_scalar` scans a grid first (so a cliff, an infeasible region or a second
local maximum cannot trap it), then refines the best grid cell with bounded Brent
(:func:`scipy.optimize.minimize_scalar`); the result is the best of *all* evaluated points
(scan and refinement), which matters for rugged objectives with several local maxima.
Infeasible evaluations return ``-inf`` and are counted, never dropped.  Every evaluation is
recorded in the result.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize

import msmpc

__all__ = ["OuterResult", "evaluate_fixed", "maximize_scalar"]

#: Finite stand-in for an infeasible design inside Brent's parabolic steps (never reported).
INFEASIBLE_PENALTY = 1e12


@dataclass(frozen=True, eq=False)
class OuterResult:
    """Maximiser, maximum and every evaluation of an outer loop."""

    x: float
    f: float
    n_evaluations: int
    n_infeasible: int
    scan_x: np.ndarray
    scan_f: np.ndarray
    history: tuple[tuple[float, float], ...]
    time_s: float


def maximize_scalar(
    f: Callable[[float], float],
    lower: float,
    upper: float,
    *,
    n_scan: int = 25,
    xatol: float = 1e-6,
    label: str = "",
    progress: bool = False,
) -> OuterResult:
    """Maximise ``f`` on ``[lower, upper]``: grid scan, then Brent in the best cell.

    Parameters
    ----------
    f : callable
        Objective; may return ``-inf`` (or raise :class:`msmpc.SolverError`, treated the
        same) where the design is infeasible.
    lower, upper : float
        Search interval, ``lower < upper``.
    n_scan : int
        Grid points of the scan (>= 3).
    xatol : float
        Absolute tolerance of the refinement.
    label, progress
        Progress lines on stderr (at most one every 2 s, and the last) when ``progress``.
    """
    from msmpc.progress import Progress

    _check_search(lower, upper, n_scan)
    t0 = time.perf_counter()
    history: list[tuple[float, float]] = []
    bar = Progress(None, f"[{label}]", enabled=progress)

    def evaluate(x: float) -> float:
        try:
            val = float(f(x))
        except msmpc.SolverError:
            val = -math.inf
        if math.isnan(val):
            val = -math.inf
        history.append((float(x), val))
        bar.update(message=f"evaluations, last mu_k = {x:.6f}, f = {val:.6f}")
        return val

    grid = np.linspace(lower, upper, n_scan)
    vals = np.array([evaluate(x) for x in grid])
    if not np.any(np.isfinite(vals)):
        raise msmpc.SolverError(
            f"{label or 'outer loop'}: every scanned design is infeasible on [{lower}, {upper}]",
            status="all_infeasible",
            solver="outer",
        )
    i = int(np.argmax(vals))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, n_scan - 1)]

    def brent_objective(x: float) -> float:
        val = evaluate(x)  # recorded as is (-inf stays -inf in the history)
        return -val if math.isfinite(val) else INFEASIBLE_PENALTY

    # every point Brent evaluates is in the history; the best of all of them is reported
    scipy.optimize.minimize_scalar(brent_objective, bounds=(a, b), method="bounded",
                                   options={"xatol": xatol})  # fmt: skip
    x_best, f_best = max(history, key=lambda c: c[1])
    bar.finish(
        f"done: {len(history)} evaluations in {time.perf_counter() - t0:.1f} s, "
        f"best mu_k = {x_best:.6f}, f = {f_best:.6f}"
    )
    return OuterResult(
        x=float(x_best),
        f=float(f_best),
        n_evaluations=len(history),
        n_infeasible=sum(1 for _, v in history if not math.isfinite(v)),
        scan_x=grid,
        scan_f=vals,
        history=tuple(history),
        time_s=time.perf_counter() - t0,
    )


def _check_search(lower: float, upper: float, n_scan: int) -> None:
    if not (np.isfinite(lower) and np.isfinite(upper)) or lower >= upper:
        raise msmpc.ValidationError(f"need finite lower < upper, got [{lower!r}, {upper!r}]")
    if n_scan < 3:
        raise msmpc.ValidationError(f"n_scan must be >= 3, got {n_scan}")


def evaluate_fixed(f: Callable[[float], float], x: float) -> OuterResult:
    """Evaluate ``f`` at one fixed design ``x`` (``--mu-k``), as an :class:`OuterResult`."""
    t0 = time.perf_counter()
    try:
        val = float(f(x))
    except msmpc.SolverError:
        val = -math.inf
    return OuterResult(
        float(x),
        val,
        1,
        int(not math.isfinite(val)),
        np.array([x]),
        np.array([val]),
        ((float(x), val),),
        time.perf_counter() - t0,
    )
