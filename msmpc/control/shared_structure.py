"""Shared tree-QP structure: the controllers of one problem in one process build it once.

A horizon's assembled tree QP (:func:`~msmpc.qp.assemble`) and its reduction
(:func:`~msmpc.qp.reduce_qp`, with the rule that decides whether it pays) depend on the
problem alone — no solver state, no history.  So :class:`~msmpc.control.MPC` controllers of
equal problems in one process share them: every batch of a campaign builds a fresh
controller (fresh workspaces and warm starts, which keeps its numbers independent of the
batching and the executor) without paying for the structure again.  Solver workspaces,
warm starts, condensed kernels and everything else a controller learns by running stay its
own, so a controller's numbers are bitwise those it would have without sharing (tested).

Problems are equal when their pickles (with the controller's mode) are; a problem that
cannot be pickled is not shared.  The structures of the :data:`MAX_PROBLEMS` problems used
last are kept; :func:`clear` drops them all.
"""

from __future__ import annotations

import hashlib
import pickle
import threading
from collections import OrderedDict
from typing import Any

__all__ = ["MAX_ENTRIES", "MAX_PROBLEMS", "clear", "lookup", "problem_key", "remember"]

#: Problems whose structures are kept (the most recently used).
MAX_PROBLEMS = 2

#: Largest number of matrix and vector entries kept over all problems (about 256 MB; the
#: README's 99-step MSC problem needs 0.8 M, its 16-scenario grid 11 M — every tail of a
#: shrinking controller is kept, as that controller keeps them while it lives); past it a
#: structure is not kept (its controller still has it).
MAX_ENTRIES = 2**24

_STORES: OrderedDict[bytes, dict] = OrderedDict()
_SIZES: dict[bytes, int] = {}
_LOCK = threading.Lock()  # controllers may be built in threads (a threaded Dask worker)
_MISSING = object()


def problem_key(problem: Any, mode: str) -> bytes | None:
    """Return the digest that identifies ``problem`` in ``mode``, or None if unpicklable."""
    try:
        payload = pickle.dumps((mode, problem), protocol=5)
    except Exception:  # whatever stops pickling only stops the sharing
        return None
    return hashlib.sha1(payload).digest()


def lookup(key: bytes, name: Any, default: Any = None) -> Any:
    """Return the structure ``name`` kept for the problem ``key`` (``default`` if none).

    :class:`~msmpc.control.MPC` keeps ``(remaining, soft) -> (problem, qp)`` and
    ``("reduced", remaining, soft) -> ReducedQP or None`` of that very ``qp``.
    """
    with _LOCK:
        store = _STORES.get(key)
        if store is None:
            return default
        _STORES.move_to_end(key)
        return store.get(name, default)


def remember(key: bytes, name: Any, value: Any, size: int) -> None:
    """Keep ``value`` as ``name`` of the problem ``key``; ``size``: its entries (a bound)."""
    with _LOCK:
        if sum(_SIZES.values()) + size > MAX_ENTRIES:
            return
        store = _STORES.get(key)
        if store is None:
            store = _STORES[key] = {}
            _SIZES[key] = 0
            while len(_STORES) > MAX_PROBLEMS:
                old, _ = _STORES.popitem(last=False)
                del _SIZES[old]
        _STORES.move_to_end(key)
        store[name] = value
        _SIZES[key] += size


def clear() -> None:
    """Forget every shared structure (controllers keep what they already hold)."""
    with _LOCK:
        _STORES.clear()
        _SIZES.clear()
