"""Where independent evaluations run: in-process, local worker processes, or a Dask cluster.

Anything with the :class:`concurrent.futures.Executor` interface works; results always come
back in input order, so a parallel or distributed run gives the same numbers as the serial one.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any

import msmpc

__all__ = ["executor_for", "make_executor", "ordered_map"]


def make_executor(workers: int | None) -> Executor | None:
    """``None`` for in-process work (``workers`` None or 1), else a local process pool."""
    if workers is None or workers == 1:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise msmpc.ValidationError(f"workers must be an integer >= 1, got {workers!r}")
    return ProcessPoolExecutor(max_workers=workers)


@contextlib.contextmanager
def executor_for(
    workers: int | None = None, scheduler: str | None = None
) -> Iterator[Executor | None]:
    """Yield the executor for ``scheduler`` (Dask) or ``workers`` (local processes).

    A Dask scheduler address such as ``"tcp://127.0.0.1:8786"`` wins; else ``workers > 1``
    gives a local process pool; else ``None`` (in-process).

    Dask needs the optional extra ``distributed`` (``pip install -e ".[distributed]"``).
    """
    if scheduler is not None:
        try:
            from distributed import Client
        except ImportError as exc:
            raise msmpc.ValidationError(
                "scheduler= needs the 'distributed' extra: pip install -e '.[distributed]'"
            ) from exc
        client = Client(scheduler)
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    pool = make_executor(workers)
    try:
        yield pool
    finally:
        if pool is not None:
            pool.shutdown()


def ordered_map(
    fn: Callable[[Any], Any], items: Iterable[Any], executor: Executor | None = None
) -> list[Any]:
    """``[fn(x) for x in items]``, on ``executor`` if given (order preserved)."""
    items = list(items) if not isinstance(items, Sequence) else items
    if executor is None:
        return [fn(x) for x in items]
    return list(executor.map(fn, items))
