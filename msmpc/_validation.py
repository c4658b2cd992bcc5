"""Input validation helpers shared by the public constructors (private module)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from .errors import ShapeError, UnknownOptionError, ValidationError

__all__ = [
    "all_finite",
    "as_array",
    "broadcast_bound",
    "check_choice",
    "check_finite",
    "check_options",
    "keywords_checked",
    "one_of",
    "per_row",
    "positive_int",
    "schedule",
    "short_repr",
    "unknown_keyword_message",
]


def as_array(name: str, value: Any, ndim: int | None = None) -> np.ndarray:
    """Convert ``value`` to a float array, naming ``name`` in any error.

    ``None``, strings, complex numbers and numbers too large for a float are refused with a
    message that says what was given (instead of NaN, a dropped imaginary part or a
    builtin error).
    """
    if type(value) is np.ndarray and value.dtype == np.float64:  # the common case, fast
        arr = value.copy()
        if ndim is not None and arr.ndim != ndim:
            raise ShapeError(f"{name} must be {ndim}-dimensional, got shape {arr.shape}")
        return arr
    if value is None:
        raise ValidationError(f"{name} must be a numeric array, got None")
    if isinstance(value, (str, bytes)):
        raise ValidationError(f"{name} must be numeric, got the string {value!r}")
    try:
        raw = np.asarray(value)
        if raw.dtype.kind == "c" or np.iscomplexobj(raw):
            raise ValidationError(f"{name} must be real, got complex values (shape {raw.shape})")
        if (
            raw.dtype.kind in "USO"
            and raw.size
            and any(isinstance(v, (str, bytes)) or v is None for v in raw.ravel().tolist())
        ):
            raise ValidationError(f"{name} must be numeric, got {value!r}")
        arr = np.array(raw, dtype=float)
    except OverflowError as exc:
        raise ValidationError(f"{name} has a number too large for a float: {value!r}") from exc
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ValidationError):
            raise
        raise ValidationError(f"{name} must be numeric array-like, got {value!r}") from exc
    if ndim is not None and arr.ndim != ndim:
        raise ShapeError(f"{name} must be {ndim}-dimensional, got shape {arr.shape}")
    return arr


def all_finite(vector: np.ndarray) -> bool:
    """Whether every entry of the 1-D float array ``vector`` is finite (no NaN, no ±inf).

    One Python sum of its entries (a hot path: a fraction of a microsecond for a state);
    only when that sum is not finite — a NaN, an inf, or finite entries whose sum overflows
    — are the entries checked one by one.  Never emits a floating-point warning.
    """
    values = vector.tolist()
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def per_row(name: str, value: Any, n: int) -> np.ndarray:
    """``value`` as a finite (n, k) float array: one row for all (shape (k,)) or one per row.

    Raises naming ``name`` and the accepted shapes ``(nx,)`` / ``(n, nx)`` (nx >= 1); a
    broadcast row is a read-only view.
    """
    arr = check_finite(name, as_array(name, value))
    if arr.ndim == 1:
        arr = np.broadcast_to(arr, (n, arr.size))
    if arr.ndim != 2 or arr.shape[0] != n or arr.shape[1] == 0:
        raise ShapeError(f"{name} must have shape (nx,) or ({n}, nx), got {arr.shape}")
    return arr


def check_finite(name: str, arr: np.ndarray) -> np.ndarray:
    """Raise if ``arr`` holds NaN or ±inf."""
    if not np.isfinite(arr).all():  # (the method: half the time of np.all)
        raise ValidationError(f"{name} contains NaN or inf (shape {arr.shape})")
    return arr


def broadcast_bound(
    name: str, value: Any, shape: tuple[int, ...], fill: float, allowed: Iterable[tuple[int, ...]]
) -> np.ndarray:
    """Broadcast a bound to ``shape``; ``None`` means ``fill`` (±inf); NaN is rejected.

    ``allowed`` lists the input shapes accepted besides a scalar (for instance ``(nx,)`` and
    ``(S, nx)``); anything else raises :class:`ShapeError` naming the expected shapes.
    """
    if value is None:
        return np.full(shape, fill)
    arr = as_array(name, value)
    if np.any(np.isnan(arr)):
        raise ValidationError(f"{name} contains NaN (shape {arr.shape})")
    allowed = tuple(allowed)
    if arr.ndim != 0 and arr.shape not in allowed:
        expected = " or ".join(str(s) for s in allowed)
        raise ShapeError(f"{name} must be a scalar or have shape {expected}, got {arr.shape}")
    return np.broadcast_to(arr, shape).astype(float, copy=True)


def positive_int(name: str, value: Any, minimum: int = 1) -> int:
    """Return ``value`` as an ``int`` ≥ ``minimum`` (bools are rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValidationError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValidationError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def check_choice(name: str, value: Any, choices: Iterable[str]) -> str:
    """Raise unless ``value`` is one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        raise ValidationError(f"{name} must be one of {choices}, got {value!r}")
    return value


def check_options(where: str, options: dict[str, Any], known: Iterable[str]) -> None:
    """Raise :class:`UnknownOptionError` for option names not in ``known``."""
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise UnknownOptionError(
            f"{where} got unknown option(s) {unknown}; known options: {sorted(known)}"
        )


def short_repr(obj: Any, fields: Iterable[str]) -> str:
    """``Name(a=..., b=...)`` with arrays shown as their shape and dtype, floats to 6 digits."""
    parts = []
    for name in fields:
        val = getattr(obj, name)
        if isinstance(val, np.ndarray):
            text = (
                f"<{val.dtype} {val.shape}>"
                if val.size > 6
                else np.array2string(val, precision=6, separator=", ")
            )
        elif isinstance(val, float):
            text = f"{val:.6g}"
        elif isinstance(val, (list, tuple)) and len(val) > 6:
            text = f"<{type(val).__name__} of {len(val)}>"
        else:
            text = repr(val)
        parts.append(f"{name}={text}")
    return f"{type(obj).__name__}({', '.join(parts)})"


def one_of(name: str, value: Any, former: str, former_value: Any) -> Any:
    """Return the reference given as ``name`` (``x_ref``) or by its former name (``reference``).

    References are ``x_ref`` / ``u_ref`` / ``y_ref`` everywhere, as on
    :meth:`msmpc.MPC.step`; the former names (``reference``, ``input_reference``) are still
    accepted.
    """
    if value is not None and former_value is not None:
        raise ValidationError(f"{name} and {former} are the same reference: give {name} only")
    return value if value is not None else former_value


def schedule(name: str, value: Any, rows: int, width: int) -> np.ndarray | None:
    """Return a constant ``(width,)`` or per-row ``(rows, width)`` array as ``(rows, width)``.

    None stays None.

    The result is a new read-only array (finite, float), so callers may keep it.
    """
    if value is None:
        return None
    arr = check_finite(name, as_array(name, value))
    if arr.shape == (width,):
        out = np.empty((rows, width))
        out[...] = arr
    elif arr.shape == (rows, width):
        out = np.array(arr, dtype=float)
    else:
        raise ShapeError(f"{name} must have shape ({width},) or ({rows}, {width}), got {arr.shape}")
    out.setflags(write=False)
    return out


def keywords_checked(obj: Any) -> Any:
    """Make a misspelt keyword an error that names the closest ones (decorator).

    On a function, or on a class (its ``__init__``): a call with a keyword the signature
    does not have raises :class:`~msmpc.errors.UnknownOptionError` (a ``TypeError``)
    saying which keyword is unknown, the closest known ones (``difflib``) and every
    keyword the callable takes — instead of Python's bare ``TypeError``.  Calls that bind
    pay one ``try``; signatures with ``**kwargs`` are left alone.
    """
    import functools
    import inspect

    if isinstance(obj, type):
        obj.__init__ = keywords_checked(obj.__init__)  # type: ignore[misc]
        return obj
    params = inspect.signature(obj).parameters.values()
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return obj
    names = [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
             and p.name != "self"]  # fmt: skip
    known = frozenset(names)
    label = obj.__qualname__.removesuffix(".__init__")

    @functools.wraps(obj)
    def checked(*args: Any, **kwargs: Any) -> Any:
        try:
            return obj(*args, **kwargs)
        except TypeError:
            unknown = [k for k in kwargs if k not in known]
            if not unknown:
                raise
            raise UnknownOptionError(unknown_keyword_message(label, unknown[0], names)) from None

    return checked


def unknown_keyword_message(where: str, name: str, known: Iterable[str]) -> str:
    """Say that ``where`` has no keyword ``name``, the closest known ones and all of them."""
    import difflib

    known = list(known)
    lower = {k.lower(): k for k in reversed(known)}
    close = [lower[c] for c in difflib.get_close_matches(name.lower(), list(lower), n=3,
                                                         cutoff=0.6)]  # fmt: skip
    guess = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
    return f"{where}() got an unknown keyword {name!r}{guess} (its keywords: {', '.join(known)})"
