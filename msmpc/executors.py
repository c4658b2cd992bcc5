"""Where independent evaluations run: in-process, local worker processes, or a Dask cluster.

Anything with the :class:`concurrent.futures.Executor` interface works; results always come
back in input order, so a parallel or distributed run gives the same numbers as the serial one.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any

from .errors import ValidationError

__all__ = [
    "SCHEDULER_TIMEOUT",
    "Timed",
    "connect",
    "executor_for",
    "make_executor",
    "ordered_map",
    "submission_order",
    "worker_count",
]

#: Seconds to wait for a Dask scheduler before giving up (an unreachable one fails fast).
SCHEDULER_TIMEOUT = 5.0


def make_executor(workers: int | None) -> Executor | None:
    """``None`` for in-process work (``workers`` None or 1), else a local process pool."""
    if workers is None or workers == 1:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValidationError(f"workers must be an integer >= 1, got {workers!r}")
    return ProcessPoolExecutor(max_workers=workers)


def worker_count(executor: Executor | None) -> int:
    """Return how many tasks ``executor`` runs at once (1 in-process or when unknown).

    A local process (or thread) pool's ``max_workers``; a Dask executor's total worker
    threads.
    """
    if executor is None:
        return 1
    count = getattr(executor, "_max_workers", None)
    client = getattr(executor, "_client", None)
    if count is None and client is not None:
        with contextlib.suppress(Exception):  # a cluster that went away: unknown
            count = sum(client.nthreads().values())
    return int(count) if isinstance(count, int) and count > 0 else 1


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
        client = connect(scheduler)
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


def connect(scheduler: str, timeout: float = SCHEDULER_TIMEOUT) -> Any:
    """Connect a ``distributed.Client`` to ``scheduler``; a clear error within ``timeout`` s.

    Raises :class:`~msmpc.errors.ValidationError` for a malformed address or a scheduler that
    does not answer in time.
    """
    try:
        from distributed import Client
    except ImportError as exc:
        raise ValidationError(
            "scheduler= needs the 'distributed' extra: pip install -e '.[distributed]'"
        ) from exc
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise ValidationError(
            f"scheduler must be an address like tcp://host:8786, got {scheduler!r}"
        )
    try:
        return Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise ValidationError(
            f"cannot reach the Dask scheduler at {scheduler!r} within {timeout:g} s ({exc})"
        ) from exc
    except (ValueError, TypeError) as exc:
        raise ValidationError(f"bad Dask scheduler address {scheduler!r}: {exc}") from exc


def ordered_map(
    fn: Callable[[Any], Any],
    items: Iterable[Any],
    executor: Executor | None = None,
    progress: Any = None,
    *,
    keep_finished: bool = False,
    on_result: Callable[[int, Any], Any] | None = None,
    on_error: Callable[[int, BaseException], Any] | None = None,
    costs: Iterable[float] | None = None,
) -> list[Any]:
    """``[fn(x) for x in items]``, on ``executor`` if given (order preserved).

    ``progress`` (a :class:`~msmpc.progress.Progress`) is updated as results arrive, also
    from a process pool or a Dask cluster, with each item's index and the seconds it ran
    (measured where it ran: :class:`Timed`).  On Ctrl-C pending work is cancelled; with
    ``keep_finished`` the finished results are returned (``None`` for the others) instead
    of re-raising — what a campaign does to keep its finished loops.  ``on_result(i,
    result)``, if given, is called as each result arrives (in completion order) and its
    return value is stored instead of the result (to reduce large results as they come).
    ``on_error(i, exc)``, if given, turns the failure of item ``i`` on an executor — an
    exception of ``fn``, a worker process that died (``BrokenProcessPool``: an
    ``os._exit``, a segfault, an OOM kill), a Dask ``KilledWorker`` — into the value stored
    for it, and the other items go on; without it the first failure cancels the rest and
    is raised.  ``costs``, if given, estimates each item's relative cost: on an executor the
    costliest items are submitted first (the longest-processing-time order, so that no
    worker starts a long item when the others are nearly done; equal costs in the items'
    order); the results are in the items' order all the same.
    """
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise ValidationError(
            "executor must be a concurrent.futures.Executor (with submit), e.g. "
            "ProcessPoolExecutor(2) or msmpc.executors.executor_for(workers=2); got "
            f"{type(executor).__name__}"
        )
    items = list(items) if not isinstance(items, Sequence) else items
    order = submission_order(costs, len(items))
    out: list[Any] = [None] * len(items)
    keep = on_result if on_result is not None else _keep
    try:
        if executor is None:
            for i, x in enumerate(items):
                result, seconds = Timed(fn)(x)
                out[i] = keep(i, result)
                if progress is not None:
                    progress.update(item=i, seconds=seconds)
            return out
        _gather(fn, items, executor, progress, out, keep, on_error, order)
        return out
    except KeyboardInterrupt:
        if not keep_finished:
            raise
        return out


class Timed:
    """``fn`` that also returns the seconds it ran: ``Timed(fn)(x) == (fn(x), seconds)``.

    Measured where it runs (inside a worker process), so a progress ETA sees the work's
    own time, not a pool's start-up or the wait in its queue.
    """

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def __call__(self, x: Any) -> tuple[Any, float]:
        """Return ``(fn(x), seconds)``."""
        t0 = time.perf_counter()
        result = self.fn(x)
        return result, time.perf_counter() - t0


def _keep(i: int, result: Any) -> Any:
    return result


def submission_order(costs: Iterable[float] | None, n: int) -> range | list[int]:
    """Return the item indices costliest first (stable); the items' order without ``costs``.

    Parameters
    ----------
    costs : iterable of float or None
        Relative cost of each of the ``n`` items (finite, non-negative).
    n : int
        Number of items.
    """
    if costs is None:
        return range(n)
    try:
        values = [float(c) for c in costs]
    except (TypeError, ValueError):
        values = []
    if len(values) != n or not all(math.isfinite(c) and c >= 0 for c in values):
        raise ValidationError(
            f"costs must be a sequence of {n} finite, non-negative numbers (one per item), "
            f"got {costs!r}"
        )
    return sorted(range(n), key=values.__getitem__, reverse=True)


def _gather(fn, items, executor: Executor, progress: Any, out: list, keep, on_error,
            order) -> None:  # fmt: skip
    """Submit every item (in ``order``), write each result into ``out`` as it arrives.

    A failure cancels the rest and is raised, unless ``on_error`` turns it into a value.
    """
    from concurrent.futures import as_completed

    futures = {}
    for i in order:
        x = items[i]
        try:
            futures[executor.submit(Timed(fn), x)] = i
        except Exception as exc:  # a pool already broken by a dead worker
            if on_error is None:
                raise
            out[i] = on_error(i, exc)
    try:
        for fut in as_completed(futures):
            i = futures[fut]
            seconds = None
            try:
                result, seconds = fut.result()
            except Exception as exc:  # the worker's own failure, or its death
                if on_error is None:
                    raise
                out[i] = on_error(i, exc)
            else:
                out[i] = keep(i, result)
            if progress is not None:
                progress.update(item=i, seconds=seconds)
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise
