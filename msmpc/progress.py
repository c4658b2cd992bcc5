"""Progress lines for long work: rate-limited, on stderr, off with one flag.

A :class:`Progress` prints ``label: i/total (elapsed, ETA)`` at most once every ``every``
seconds, and always for the last item, so a loop of ten thousand quick items produces a few
lines while a loop of slow ones still shows each.  Nothing is printed when ``enabled`` is
false.  It has no dependency and imports nothing heavy.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """Rate-limited progress lines.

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
    """

    def __init__(
        self,
        total: int | None,
        label: str,
        *,
        enabled: bool = True,
        every: float = 2.0,
        stream: TextIO | None = None,
    ) -> None:
        self.total, self.label, self.enabled, self.every = total, label, enabled, every
        self.stream = stream
        self.done = 0
        self.lines = 0
        self._t0 = time.perf_counter()
        self._last = -float("inf")

    def start(self, message: str = "") -> None:
        """Print the start line (always, when enabled)."""
        what = f"{self.total} items" if self.total is not None else "started"
        self._print(f"{self.label} {message or what}")

    def update(self, n: int = 1, message: str = "") -> None:
        """Count ``n`` finished items; print a line if ``every`` seconds have passed."""
        self.done += n
        now = time.perf_counter()
        final = self.total is not None and self.done >= self.total
        if not (final or now - self._last >= self.every):
            return
        self._last = now
        elapsed = now - self._t0
        count = f"{self.done}/{self.total}" if self.total is not None else f"{self.done}"
        eta = ""
        if self.total is not None and 0 < self.done < self.total:
            eta = f", ETA {elapsed * (self.total - self.done) / self.done:.0f} s"
        tail = f" {message}" if message else ""
        self._print(f"{self.label} {count} ({elapsed:.1f} s{eta}){tail}")

    def finish(self, message: str) -> None:
        """Print a closing line (always, when enabled)."""
        self._print(f"{self.label} {message}")

    def _print(self, line: str) -> None:
        if self.enabled:
            print(line, file=self.stream or sys.stderr, flush=True)
            self.lines += 1
