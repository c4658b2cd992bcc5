r"""Progress lines for long work: rate-limited, on stderr, off with one flag.

A :class:`Progress` prints ``label: i/total (elapsed, ETA)`` at most once every ``every``
seconds, and always for the last item, so a loop of ten thousand quick items produces a few
lines while a loop of slow ones still shows each.  Nothing is printed when ``enabled`` is
false.  It imports nothing heavy.

The ETA (:func:`remaining_seconds`) is a schedule of the remaining work, not a count
extrapolated from the wall clock:

* each item has a relative cost (``weights``; equal by default) and, when the caller knows it
  (:func:`~msmpc.executors.ordered_map` measures it inside the worker), the seconds it took —
  so a pool's start-up and an idle worker do not enter the rate;
* ``workers`` run the items at once: the remaining items are list-scheduled on them, the
  other workers' running items counted half done;
* no ETA is printed before ``workers + 1`` items and 5 % of the work are finished (the first
  items of a pool finish together and say little about the rest).
"""

from __future__ import annotations

import heapq
import math
import sys
import time
from collections.abc import Sequence
from typing import TextIO

from .errors import ValidationError

__all__ = ["ETA_MIN_FRACTION", "Progress", "remaining_seconds"]

#: Fraction of the work (by weight) finished before an ETA is printed.
ETA_MIN_FRACTION = 0.05


def remaining_seconds(
    per_unit: float, pending: Sequence[float], workers: int, in_flight: int
) -> float:
    r"""Return the seconds the ``pending`` items still take on ``workers`` workers.

    Parameters
    ----------
    per_unit : float
        Seconds one worker takes per unit of weight (measured on the finished items).
    pending : sequence of float
        Weights of the unfinished items, in the order they run; the first ``in_flight`` of
        them are running and counted half done.
    workers : int
        Workers running items at once (>= 1).
    in_flight : int
        How many of ``pending`` are running.

    Notes
    -----
    The items are list-scheduled: each goes to the worker that frees first, so the result
    is at least the longest remaining item and about :math:`\sum_j w_j c / W` for many.
    """
    loads = [0.0] * max(1, workers)  # a heap: the worker that frees first on top
    for j, w in enumerate(pending):
        cost = w * per_unit * (0.5 if j < in_flight else 1.0)
        heapq.heapreplace(loads, loads[0] + cost)
    return max(loads)


def _checked_order(order: Sequence[int] | None, total: int | None) -> list[int]:
    """``order`` as a list, checked to be a permutation of ``range(total)``."""
    if order is None:
        return list(range(total or 0))
    try:
        out = [int(i) for i in order] if total is not None else []
    except (TypeError, ValueError):
        out = []
    if total is None or sorted(out) != list(range(total)):
        raise ValidationError(
            f"order must be a permutation of range(total) (total = {total}), got {order!r}"
        )
    return out


class Progress:
    """Rate-limited progress lines with an ETA (module docstring).

    Parameters
    ----------
    total : int or None
        Number of items, if known (gives an ETA).
    label : str
        Prefix of every line, e.g. ``"[robust-horizon]"``.
    enabled : bool
        Print nothing when false.
    every : float
        Minimum seconds between two lines (the final line is always printed).
    stream : file, optional
        Where to write (default ``sys.stderr``).
    weights : sequence of float, optional
        Relative cost of each item, ``total`` positive numbers (default: equal).
    workers : int
        Items running at once (1 in-process; a pool's size).
    order : sequence of int, optional
        The order the items run in (a permutation of ``range(total)``; default: their
        index order), e.g. :func:`msmpc.executors.submission_order` of the costs given to
        :func:`~msmpc.executors.ordered_map`.
    """

    def __init__(
        self,
        total: int | None,
        label: str,
        *,
        enabled: bool = True,
        every: float = 2.0,
        stream: TextIO | None = None,
        weights: Sequence[float] | None = None,
        workers: int = 1,
        order: Sequence[int] | None = None,
    ) -> None:
        self.total, self.label, self.enabled, self.every = total, label, enabled, every
        self.stream = stream
        self.weights = _checked_weights(weights, total)
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValidationError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = workers
        self.order = _checked_order(order, total)
        self.done = 0
        self.lines = 0
        self._finished: set[int] = set()
        self._work_done = 0.0
        self._busy = 0.0  # seconds the finished items took, where known
        self._work_timed = 0.0  # weight of the finished items whose seconds are known
        self._t0 = time.perf_counter()
        self._last = -float("inf")

    def start(self, message: str = "") -> None:
        """Print the start line (always, when enabled)."""
        what = f"{self.total} items" if self.total is not None else "started"
        self._print(f"{self.label} {message or what}")

    def update(
        self, n: int = 1, message: str = "", *, item: int | None = None,
        seconds: float | None = None,
    ) -> None:  # fmt: skip
        """Count ``n`` finished items; print a line if ``every`` seconds have passed.

        Parameters
        ----------
        n : int
            Items finished (1 when ``item`` or ``seconds`` is given).
        message : str
            Appended to the line.
        item : int, optional
            Index of the finished item (default: the items finish in order).
        seconds : float, optional
            How long the item ran where it ran (gives the ETA its rate).
        """
        self._account(n, item, seconds)
        now = time.perf_counter()
        final = self.total is not None and self.done >= self.total
        if not (final or now - self._last >= self.every):
            return
        self._last = now
        elapsed = now - self._t0
        count = f"{self.done}/{self.total}" if self.total is not None else f"{self.done}"
        eta = self.eta(elapsed)
        eta_text = "" if eta is None else f", ETA {eta:.0f} s"
        tail = f" {message}" if message else ""
        self._print(f"{self.label} {count} ({elapsed:.1f} s{eta_text}){tail}")

    def eta(self, elapsed: float | None = None) -> float | None:
        """Seconds still to go, or None before there is evidence enough (module docstring).

        Parameters
        ----------
        elapsed : float, optional
            Seconds since the start (default: measured now).
        """
        if self.total is None or not 0 < self.done < self.total:
            return None
        total_work = self._weight_sum(range(self.total))
        if self.done < min(self.total, self.workers + 1) or (
            self._work_done < ETA_MIN_FRACTION * total_work
        ):
            return None
        if elapsed is None:
            elapsed = time.perf_counter() - self._t0
        if self._work_timed > 0:
            per_unit = self._busy / self._work_timed
        else:  # wall clock with every worker busy
            per_unit = elapsed * min(self.workers, self.total) / self._work_done
        pending = [self._weight(i) for i in self.order if i not in self._finished]
        # just after a finish: the other workers' items are running (on average half
        # done), the one that finished takes the next
        in_flight = min(self.workers - 1, len(pending))
        return remaining_seconds(per_unit, pending, self.workers, in_flight)

    def finish(self, message: str) -> None:
        """Print a closing line (always, when enabled)."""
        self._print(f"{self.label} {message}")

    def _account(self, n: int, item: int | None, seconds: float | None) -> None:
        if (item is not None or seconds is not None) and n != 1:
            raise ValidationError("update(item=..., seconds=...) counts one item: n must be 1")
        if item is None:
            items = range(self.done, self.done + n)
        else:
            items = range(item, item + 1)
        self.done += n
        if self.total is None:
            return
        new = [i for i in items if i < self.total and i not in self._finished]
        self._finished.update(new)
        work = self._weight_sum(new)
        self._work_done += work
        if seconds is not None and math.isfinite(seconds) and seconds >= 0:
            self._busy += seconds
            self._work_timed += work

    def _weight(self, i: int) -> float:
        return 1.0 if self.weights is None else self.weights[i]

    def _weight_sum(self, items) -> float:
        return float(sum(self._weight(i) for i in items))

    def _print(self, line: str) -> None:
        if self.enabled:
            print(line, file=self.stream or sys.stderr, flush=True)
            self.lines += 1


def _checked_weights(weights: Sequence[float] | None, total: int | None) -> list[float] | None:
    if weights is None:
        return None
    values = [float(w) for w in weights]
    if total is None or len(values) != total:
        raise ValidationError(f"weights must have one entry per item ({total}), got {len(values)}")
    if not all(math.isfinite(w) and w > 0 for w in values):
        raise ValidationError("weights must be finite positive numbers")
    return values
