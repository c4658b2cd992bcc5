r"""Thin outer loops: maximise a scalar design objective :math:`f(\mu_k)` on an interval.

:func:`maximize_scalar` scans a grid first (so a cliff, an infeasible region or a second
local maximum cannot trap it), then refines the best few local maxima of the scan with
bounded Brent (:func:`scipy.optimize.minimize_scalar`); the result is the best of *all*
evaluated points (scan and refinements), which matters for rugged objectives with several
near-equal local maxima.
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

__all__ = ["OuterResult", "evaluate_fixed", "maximize_scalar", "scan_grid", "scan_maxima"]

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
    n_refine: int = 3,
    scan_offset: float | None = None,
    label: str = "",
    progress: bool = False,
) -> OuterResult:
    """Maximise ``f`` on ``[lower, upper]``: grid scan, then Brent around the best maxima.

    Parameters
    ----------
    f : callable
        Objective; may return ``-inf`` (or raise :class:`msmpc.SolverError`, treated the
        same) where the design is infeasible.
    lower, upper : float
        Search interval, ``lower < upper``.
    n_scan : int
        Grid points of the scan (>= 3), step ``h = (upper - lower) / (n_scan - 1)``.
    xatol : float
        Absolute tolerance of each refinement.
    n_refine : int
        How many of the scan's best local maxima are refined (each by bounded Brent over its
        two cells): near-equal maxima (the closed loops' cliffs) are each resolved, so the
        reported one is the best to ``xatol``, not the one rounding happened to favour.
    scan_offset : float, optional
        Shift of the grid by this fraction of ``h``, in [0, 1) (the points beyond
        ``upper`` dropped); default :func:`uccd.perturbation.current`'s (0 unless a
        perturbation run sets it).
    label, progress
        Progress lines on stderr (at most one every 2 s, and the last) when ``progress``.
    """
    from msmpc.progress import Progress

    from .perturbation import current

    _check_search(lower, upper, n_scan)
    if scan_offset is None:
        scan_offset = current().scan_offset
    t0 = time.perf_counter()
    history: list[tuple[float, float]] = []
    bar = Progress(None, f"[{label}]", enabled=progress)

    def evaluate(x: float) -> float:
        val = _value(f, x)
        history.append((float(x), val))
        bar.update(message=f"evaluations, last mu_k = {x:.6f}, f = {val:.6f}")
        return val

    grid = scan_grid(lower, upper, n_scan, scan_offset)
    vals = np.array([evaluate(x) for x in grid])
    if not np.any(np.isfinite(vals)):
        raise msmpc.SolverError(
            f"{label or 'outer loop'}: every scanned design is infeasible on [{lower}, {upper}]",
            status="all_infeasible",
            solver="outer",
        )
    _refine(evaluate, grid, vals, n_refine, xatol)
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


def _value(f: Callable[[float], float], x: float) -> float:
    """``f(x)``, with an infeasible design (SolverError or NaN) as ``-inf``."""
    try:
        val = float(f(x))
    except msmpc.SolverError:
        return -math.inf
    return -math.inf if math.isnan(val) else val


def _refine(evaluate: Callable[[float], float], grid, vals, n_refine: int, xatol: float) -> None:
    """Bounded Brent over the two cells around each of the best ``n_refine`` scan maxima.

    Every point Brent evaluates goes through ``evaluate`` (so into the history, where the
    best of all of them is taken).
    """

    def brent_objective(x: float) -> float:
        val = evaluate(x)  # recorded as is (-inf stays -inf in the history)
        return -val if math.isfinite(val) else INFEASIBLE_PENALTY

    for i in scan_maxima(vals, n_refine):
        a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        scipy.optimize.minimize_scalar(brent_objective, bounds=(a, b), method="bounded",
                                       options={"xatol": xatol})  # fmt: skip


def scan_grid(lower: float, upper: float, n_scan: int, offset: float = 0.0) -> np.ndarray:
    """``lower + (i + offset) h``, ``h = (upper - lower) / (n_scan - 1)``, and both bounds.

    The interior points ``i = 0..n_scan-1`` inside ``(lower, upper)``; the bounds are always
    scanned, so that an optimum on a bound (or in the cell next to it) is found whatever the
    offset.  ``offset = 0`` is ``linspace(lower, upper, n_scan)``.
    """
    if not 0.0 <= offset < 1.0:
        raise msmpc.ValidationError(f"scan offset must lie in [0, 1), got {offset!r}")
    if offset == 0.0:
        return np.linspace(lower, upper, n_scan)
    h = (upper - lower) / (n_scan - 1)
    inner = lower + (np.arange(n_scan) + offset) * h
    return np.concatenate([[lower], inner[inner < upper], [upper]])


def scan_maxima(vals: np.ndarray, n: int) -> list[int]:
    """Return the indices of the ``n`` best local maxima of a scan (finite values; ties: first)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise msmpc.ValidationError(f"n_refine must be an integer >= 1, got {n!r}")
    v = np.where(np.isfinite(vals), vals, -np.inf)
    left = np.concatenate([[-np.inf], v[:-1]])
    right = np.concatenate([v[1:], [-np.inf]])
    peaks = np.flatnonzero(np.isfinite(v) & (v >= left) & (v > right))
    order = sorted(peaks, key=lambda i: (-v[i], i))
    return [int(i) for i in order[:n]]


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
