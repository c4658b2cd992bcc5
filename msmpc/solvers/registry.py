"""The registry of QP backends: what ``solver=`` may name, and what is installed here.

Every backend is a :class:`Backend` entry, filled on first use under ``except ImportError``
(as qpsolvers fills its own; qpsolvers' backends only when a name is not native, so a native
solve never imports qpsolvers): the native paths msmpc drives itself — ``"piqp"`` (the sparse
tree QP in a cached :class:`~msmpc.solvers.PIQPWorkspace`), ``"daqp"`` (the condensed
QP by DAQP's dual active-set method, :class:`~msmpc.solvers.DAQPWorkspace`) and ``"tree"``
(the node form by an interior-point method with Riccati sweeps,
:class:`~msmpc.solvers.TreeWorkspace`) — then every
backend qpsolvers finds (solved through :mod:`msmpc.solvers.qpsolvers_bridge`).
``"auto"`` is not a backend but the rule of :mod:`msmpc.solvers.auto`, accepted wherever a
solver is named.  A new native backend registers here with :func:`register_backend`,
and every ``solver=`` argument knows it.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

from ..errors import SolverNotFoundError, ValidationError

__all__ = [
    "AUTO",
    "NATIVE",
    "QPSOLVERS",
    "Backend",
    "available_solvers",
    "backend",
    "check_solver",
    "is_native",
    "register_backend",
]

#: The rule that picks a backend per QP (:mod:`msmpc.solvers.auto`).
AUTO = "auto"

#: Families of backends: driven by msmpc itself, or through qpsolvers.
NATIVE, QPSOLVERS = "native", "qpsolvers"


@dataclass(frozen=True)
class Backend:
    """One QP backend: its ``name`` (the ``solver=`` word), ``family`` and ``description``."""

    name: str
    family: str
    description: str


_BACKENDS: dict[str, Backend] = {}
_FILLED = [False, False]  # native backends, qpsolvers' backends


def register_backend(entry: Backend) -> Backend:
    """Add ``entry`` to the registry (a name already taken raises)."""
    if not isinstance(entry, Backend) or entry.family not in (NATIVE, QPSOLVERS):
        raise ValidationError(f"entry must be a Backend of family native or qpsolvers: {entry!r}")
    _fill_qpsolvers()
    if entry.name in _BACKENDS or entry.name == AUTO:
        raise ValidationError(f"a backend named {entry.name!r} is registered already")
    _BACKENDS[entry.name] = entry
    return entry


def _fill() -> None:
    """Register the installed backends (once; an import that fails leaves its name out)."""
    if _FILLED[0]:
        return
    _FILLED[0] = True
    try:
        import piqp  # noqa: F401

        _BACKENDS["piqp"] = Backend("piqp", NATIVE, "sparse interior point, cached workspace")
    except ImportError:  # pragma: no cover - piqp is a core dependency
        pass
    try:
        import daqp  # noqa: F401

        _BACKENDS["daqp"] = Backend("daqp", NATIVE, "condensed dual active set, affine kernels")
    except ImportError:  # pragma: no cover - daqp is a core dependency
        pass
    if importlib.util.find_spec("numba") is not None:  # the "tree" extra; imported on use
        _BACKENDS["tree"] = Backend("tree", NATIVE, "tree interior point, Riccati sweeps (numba)")


def _fill_qpsolvers() -> None:
    """Register every backend qpsolvers finds (once; importing qpsolvers takes ~0.1 s)."""
    _fill()
    if _FILLED[1]:
        return
    _FILLED[1] = True
    try:
        import qpsolvers
    except ImportError:  # pragma: no cover - qpsolvers is a core dependency
        return
    for name in qpsolvers.available_solvers:
        _BACKENDS.setdefault(name, Backend(name, QPSOLVERS, f"{name} through qpsolvers"))


def available_solvers() -> list[str]:
    """QP backends usable here (sorted): the native ones and every installed qpsolvers one."""
    _fill_qpsolvers()
    return sorted(_BACKENDS)


def is_native(name: str) -> bool:
    """Whether ``name`` is a native backend installed here (qpsolvers is not imported)."""
    if not isinstance(name, str):
        raise ValidationError(f"name must be a backend's name (a str), got {type(name).__name__}")
    _fill()
    entry = _BACKENDS.get(name)
    return entry is not None and entry.family == NATIVE


def backend(name: str) -> Backend:
    """Return the registered backend ``name`` (not ``"auto"``); unknown: SolverNotFoundError."""
    _fill()
    entry = _BACKENDS.get(name) if isinstance(name, str) else None
    if entry is None and isinstance(name, str):  # not native: qpsolvers' names, on first use
        _fill_qpsolvers()
        entry = _BACKENDS.get(name)
    if entry is None:
        raise SolverNotFoundError(
            f"solver {name!r} is not available; available solvers: {[AUTO, *available_solvers()]}"
        )
    return entry


def check_solver(name: str, *, allow_auto: bool = True) -> str:
    """Return ``name`` if it names a registered backend (or ``"auto"``), else raise."""
    if allow_auto and name == AUTO:
        return name
    return backend(name).name
