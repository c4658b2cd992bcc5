"""Reference signals of a closed loop: a callable of the step or a (T, width) array.

At step ``k`` the controller gets the rows ``k, k+1, ...`` (the last row repeated past the
end); a (width,) array is a constant signal.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import as_array, check_finite
from ..errors import ShapeError

__all__ = ["check_signal", "reference_window"]


def reference_window(reference: Any, k: int, rows: int | None) -> np.ndarray:
    """Return the reference the controller gets at step ``k``: ``rows`` rows from k."""
    if callable(reference):
        return np.asarray(reference(k), dtype=float)
    ref = reference
    if rows is None:
        return ref[min(k, ref.shape[0] - 1)]
    idx = np.minimum(np.arange(k, k + rows), ref.shape[0] - 1)
    return ref[idx]


def check_signal(name: str, value: Any, width: int | None) -> Any:
    """Validate a reference signal: a callable or a (T, width) array ((width,) = constant)."""
    if value is None or callable(value):
        return value
    arr = check_finite(name, as_array(name, value))
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or (width is not None and arr.shape[1] != width):
        raise ShapeError(
            f"{name} must have shape ({width},) or (T, {width}), or be a callable; "
            f"got {np.shape(value)}"
        )
    return arr
