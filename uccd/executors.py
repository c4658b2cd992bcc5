"""Where independent evaluations run: in-process or in local worker processes.

Anything with the :class:`concurrent.futures.Executor` interface works; results always come
back in input order, so a parallel run gives the same numbers as the serial one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any

import msmpc

__all__ = ["make_executor", "ordered_map"]


def make_executor(workers: int | None) -> Executor | None:
    """``None`` for in-process work (``workers`` None or 1), else a process pool."""
    if workers is None or workers == 1:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise msmpc.ValidationError(f"workers must be an integer >= 1, got {workers!r}")
    return ProcessPoolExecutor(max_workers=workers)


def ordered_map(
    fn: Callable[[Any], Any], items: Iterable[Any], executor: Executor | None = None
) -> list[Any]:
    """``[fn(x) for x in items]``, on ``executor`` if given (order preserved)."""
    items = list(items) if not isinstance(items, Sequence) else items
    if executor is None:
        return [fn(x) for x in items]
    return list(executor.map(fn, items))
