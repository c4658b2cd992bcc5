r"""Thin outer loops: maximise a scalar design objective :math:`f(\mu_k)` on an interval.

:func:`maximize_scalar` scans a grid first (so a cliff, an infeasible region or a second
local maximum cannot trap it), then refines the best few local maxima of the scan with
bounded Brent (:func:`scipy.optimize.minimize_scalar`); the result is the best of *all*
evaluated points (scan and refinements), which matters for rugged objectives with several
near-equal local maxima.
Infeasible evaluations return ``-inf`` and are counted, never dropped.  Every evaluation is
recorded in the result.

With a :class:`Lattice`, the levels after the scan evaluate absolute designs — multiples of
the lattice's steps, whatever the scan's offset — so that two searches whose scans find the
same region evaluate the same designs there and report the same one, bit for bit
(:func:`lattice_search`): objectives made of ramps ending in cliffs (the MSC closed loops)
have their narrow ramps sampled by the fine lattice, the best few refined by Brent inside
fixed brackets, and the design is the best local maximum on the snap lattice.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize

import msmpc

__all__ = [
    "Lattice",
    "OuterResult",
    "bracket_maxima",
    "evaluate_fixed",
    "lattice_search",
    "maximize_scalar",
    "scan_grid",
    "scan_maxima",
]

#: Finite stand-in for an infeasible design inside Brent's parabolic steps (never reported).
INFEASIBLE_PENALTY = 1e12
#: Most lattice points a :class:`Lattice` may put in a window, a scan cell or a bracket.
MAX_LATTICE_POINTS = 10_000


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
    #: With a :class:`Lattice`: the fine lattice's points in the window around the best,
    #: sorted, and each refined local maximum's snapped design and value.
    window: tuple[tuple[float, float], ...] = ()
    refined: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class Lattice:
    """The absolute levels of a search after its scan (:func:`lattice_search`).

    Attributes
    ----------
    step : float
        Fine lattice: the multiples ``k * step`` inside the cells beside the scan's best
        maxima, then every multiple within ``window`` of the best fine point.
    window : float
        Half-width of that window (its local maxima are the competitors).
    snap : float
        The reported design is a local maximum on the multiples of ``snap`` (Brent, with
        ``xatol = snap``, brings each competitor there, a walk on the lattice ends it).
    """

    step: float
    window: float
    snap: float

    def __post_init__(self) -> None:
        for name in ("step", "window", "snap"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise msmpc.ValidationError(
                    f"Lattice.{name} must be a positive number, got {val!r}"
                )
        if self.snap >= self.step:
            raise msmpc.ValidationError(
                f"Lattice.snap ({self.snap}) must be finer than Lattice.step ({self.step})"
            )
        for ratio, what in ((self.window / self.step, "window / step"),
                            (self.step / self.snap, "step / snap")):  # fmt: skip
            if ratio > MAX_LATTICE_POINTS:
                raise msmpc.ValidationError(
                    f"Lattice {what} = {ratio:.3g} points, more than {MAX_LATTICE_POINTS}: "
                    "use a coarser lattice"
                )


def maximize_scalar(
    f: Callable[[float], float],
    lower: float,
    upper: float,
    *,
    n_scan: int = 25,
    xatol: float = 1e-6,
    n_refine: int = 3,
    scan_offset: float | None = None,
    lattice: Lattice | None = None,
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
        How many of the scan's best local maxima are refined (bounded Brent over the two
        cells of each), so that of near-equal maxima the best is reported.
    scan_offset : float, optional
        Shift of the grid by this fraction of ``h``, in [0, 1); default
        :func:`uccd.perturbation.current`'s (0 unless a perturbation run sets it).
    lattice : Lattice, optional
        After the scan, search on absolute lattices (:func:`lattice_search`); ``xatol`` is
        then unused (``lattice.snap`` is the resolution).
    label, progress
        Progress lines on stderr (at most one every 2 s, and the last) when ``progress``.
    """
    from msmpc.progress import Progress

    from .perturbation import current

    _check_search(lower, upper, n_scan)
    scan_offset = current().scan_offset if scan_offset is None else scan_offset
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
    _check_scan(vals, label, lower, upper)
    if lattice is None:
        _refine(evaluate, grid, vals, n_refine, xatol)
        (x_best, f_best), window, refined = max(history, key=lambda c: c[1]), (), ()
    else:
        (x_best, f_best), window, refined = lattice_search(
            evaluate, grid, vals, lattice, (lower, upper), n_refine
        )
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
        window=window,
        refined=refined,
    )


def _check_scan(vals: np.ndarray, label: str, lower: float, upper: float) -> None:
    """Raise :class:`msmpc.SolverError` when no scanned design is feasible."""
    if not np.any(np.isfinite(vals)):
        raise msmpc.SolverError(
            f"{label or 'outer loop'}: every scanned design is infeasible on [{lower}, {upper}]",
            status="all_infeasible",
            solver="outer",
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


def lattice_search(evaluate: Callable[[float], float], grid: np.ndarray, vals: np.ndarray,
                   lattice: Lattice, bounds: tuple[float, float],
                   n_refine: int) -> tuple[tuple[float, float], tuple, tuple]:  # fmt: skip
    """Search after a scan on absolute lattices; return the best, the window, the refined.

    1. Fine: every multiple of ``lattice.step`` inside the cells beside the scan's
       ``n_refine`` best maxima.
    2. Window: every multiple within ``lattice.window`` of the best fine point (and a bound
       there), re-centred until the best is the centre's.
    3. The window's ``n_refine`` best local maxima, each refined by bounded Brent between
       its lattice neighbours (``xatol = lattice.snap``), then walked uphill on the
       multiples of ``lattice.snap`` to a local maximum there.

    Everything after the scan evaluates designs that depend on the region the scan found,
    not on its offset: two searches whose best fine points agree report the same design.

    Parameters
    ----------
    evaluate : callable
        The objective (``-inf`` where infeasible); each design is evaluated once.
    grid, vals : ndarray
        The scan's designs (sorted) and values.
    lattice : Lattice
        The fine and snap lattices and the window.
    bounds : tuple of float
        The search interval ``(lower, upper)``.
    n_refine : int
        How many scan maxima get a fine scan and how many window maxima are refined.

    Returns
    -------
    tuple
        ``((x, f), window, refined)``: the best refined design and its value, the window's
        designs and values (sorted), each refined maximum's design and value.
    """
    seen: dict[float, float] = dict(zip(grid.tolist(), vals.tolist(), strict=True))

    def at(x: float) -> float:
        if x not in seen:
            seen[x] = evaluate(x)
        return seen[x]

    lo, hi = bounds
    cells = float(np.max(np.diff(grid), initial=0.0)) / lattice.step
    if cells > MAX_LATTICE_POINTS:
        raise msmpc.ValidationError(
            f"Lattice.step {lattice.step} puts {cells:.3g} points in a scan cell, more than "
            f"{MAX_LATTICE_POINTS}: use a coarser lattice or more scan points"
        )
    for i in scan_maxima(vals, n_refine):
        for x in _multiples(grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)], lattice.step):
            at(x)
    window = _window(at, seen, lattice, bounds)
    wx = np.array([x for x, _ in window])
    wf = np.array([v for _, v in window])
    refined = []
    for j in scan_maxima(wf, n_refine):
        a, b = wx[max(j - 1, 0)], wx[min(j + 1, len(wx) - 1)]
        x0 = _brent(at, a, b, wx[j], lattice.snap)
        refined.append(_snap_uphill(at, x0, lattice.snap, (max(a, lo), min(b, hi))))
    # no finite design in the window (an infeasible region): the best evaluated one
    best = max(refined or seen.items(), key=lambda c: (c[1], -c[0]))
    return best, tuple(window), tuple(refined)


def _multiples(a: float, b: float, step: float) -> list[float]:
    """Return the multiples of ``step`` in ``[a, b]`` (exact floats: ``round(k * step, 12)``)."""
    k0, k1 = math.ceil(a / step - 1e-9), math.floor(b / step + 1e-9)
    return [x for x in (round(k * step, 12) for k in range(k0, k1 + 1)) if a <= x <= b]


def _window(at: Callable[[float], float], seen: dict, lattice: Lattice,
            bounds: tuple[float, float]) -> list[tuple[float, float]]:  # fmt: skip
    """Return the fine lattice around its best point (re-centred at most 3 times), valued."""
    lo, hi = bounds
    fine = {x for x in seen if _on_lattice(x, lattice.step)}
    centre = max(sorted(fine or seen), key=lambda x: seen[x])  # no multiple yet: the best
    for _ in range(3):
        a, b = max(centre - lattice.window, lo), min(centre + lattice.window, hi)
        xs = _multiples(a, b, lattice.step) + [x for x in (*bounds, centre) if a <= x <= b]
        for x in xs:
            at(x)
        new = max(sorted(set(xs)), key=lambda x: seen[x])
        if new == centre:
            break
        centre = new
    return [(x, seen[x]) for x in sorted(set(xs))]


def _on_lattice(x: float, step: float) -> bool:
    return round(round(x / step) * step, 12) == x


def _brent(at: Callable[[float], float], a: float, b: float, x_lattice: float,
           xatol: float) -> float:  # fmt: skip
    """Bounded Brent on ``[a, b]``; the best point it evaluated (or ``x_lattice``)."""
    trail: list[tuple[float, float]] = [(x_lattice, at(x_lattice))]

    def objective(x: float) -> float:
        val = at(float(x))
        trail.append((float(x), val))
        return -val if math.isfinite(val) else INFEASIBLE_PENALTY

    if b > a:
        scipy.optimize.minimize_scalar(objective, bounds=(a, b), method="bounded",
                                       options={"xatol": xatol})  # fmt: skip
    return max(trail, key=lambda c: (c[1], -c[0]))[0]


def bracket_maxima(result: OuterResult, lattice: Lattice,
                   within: float = 0.02) -> tuple[tuple[float, float], ...]:  # fmt: skip
    """Return the distinct local maxima a lattice search evaluated within one step of its best.

    The fine lattice compares ramps that are wider than its step.  Within one step of the
    reported design the refinement (Brent and the snap walk) evaluates densely; two or more
    *distinct* local maxima there — tops separated by a drop of more than ``within`` times
    the objective's scale there (its largest magnitude), i.e. by a cliff or a valley — are
    ramps narrower than the fine step, which the lattice cannot rank: any of them, or one
    between them that no evaluation hit, could be the best in another run.  Their spread
    of values and designs is the measured part of that uncertainty.

    Only evaluations that every search whose scan finds the same region makes are used:
    the scan's interior points off the fine lattice (they move with the scan's offset) are
    left out.  Interior maxima only: a bracket end that is the highest point there is the
    foot of a ramp the window compares.

    Returns
    -------
    tuple of (float, float)
        ``(design, value)`` of each distinct maximum, sorted by design (one or none when
        the lattice resolves the objective there).
    """
    if not isinstance(result, OuterResult) or not isinstance(lattice, Lattice):
        raise msmpc.ValidationError(
            f"bracket_maxima needs an OuterResult and a Lattice, got "
            f"{type(result).__name__} and {type(lattice).__name__}"
        )
    if isinstance(within, bool) or not isinstance(within, (int, float)) or not 0 <= within < 1:
        raise msmpc.ValidationError(
            f"within must be a number in [0, 1) (a fraction of the objective's scale), "
            f"got {within!r}"
        )
    scan = set(result.scan_x.tolist()[1:-1])
    pts = sorted((x, f) for x, f in dict(result.history).items()
                 if abs(x - result.x) <= lattice.step * (1 + 1e-9)
                 and (x not in scan or _on_lattice(x, lattice.step)))  # fmt: skip
    f = np.array([v for _, v in pts], dtype=float)
    if f.size < 3 or not np.isfinite(f).any():
        return ()
    band = within * float(np.max(np.abs(f[np.isfinite(f)])))
    g = np.where(np.isfinite(f), f, -np.inf)
    tops: list[int] = []
    for i in range(1, len(g) - 1):
        if not (np.isfinite(g[i]) and g[i] >= g[i - 1] and g[i] >= g[i + 1]):
            continue
        if tops and np.min(g[tops[-1] : i + 1]) >= min(g[tops[-1]], g[i]) - band:
            tops[-1] = tops[-1] if g[tops[-1]] >= g[i] else i  # one ramp: keep its top
        else:
            tops.append(i)
    return tuple(pts[i] for i in tops)


def _snap_uphill(at: Callable[[float], float], x0: float, snap: float,
                 bounds: tuple[float, float]) -> tuple[float, float]:  # fmt: skip
    """Walk from the multiples of ``snap`` next to ``x0`` to a local maximum among them."""
    lo, hi = bounds
    k_lo, k_hi = math.ceil(lo / snap - 1e-9), math.floor(hi / snap + 1e-9)

    def point(k: int) -> float:
        return round(k * snap, 12)

    if k_lo > k_hi:  # no multiple inside the bracket: its best end
        return max(((x, at(x)) for x in (lo, hi)), key=lambda c: (c[1], -c[0]))
    k = min(max(math.floor(x0 / snap), k_lo), k_hi)
    if k + 1 <= k_hi and at(point(k + 1)) > at(point(k)):
        k += 1
    while True:
        up = [j for j in (k - 1, k + 1) if k_lo <= j <= k_hi and at(point(j)) > at(point(k))]
        if not up:
            return point(k), at(point(k))
        k = max(up, key=lambda j: at(point(j)))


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
