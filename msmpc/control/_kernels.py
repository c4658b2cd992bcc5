"""The condensed path's kernels inside a controller: parameters, data kernels, last steps.

An x-only kernel's parameter vector is ``[x, (u_prev,) 1]``; a data kernel's is ``[x,
(u_prev,) x_ref, u_ref, bounds..., 1]`` in :func:`data_signature`'s order.  A data kernel
is probed once per kind of data (shapes and bound names) and kept per horizon.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from .._validation import all_finite, as_array, check_finite
from ..errors import MSMPCError, ShapeError
from ..qp.assembly import TreeQP
from ..qp.certificate import certify
from ..qp.stepping import step_data, step_qp
from ..solvers.affine_kernel import AffineKernel
from ..solvers.daqp_backend import FLAG_TEXT, CondensedSolution, affine_data
from ._horizon import Horizon, LastStep

__all__ = [
    "MAX_DATA_PARAMETERS",
    "affine_solution",
    "build_data_kernel",
    "data_kernel_input",
    "data_parameters",
    "data_signature",
    "kernel_last_step",
    "x_kernel_input",
    "x_parameters",
]

#: Largest parameter vector of a data kernel (one probe of the data path per entry).
MAX_DATA_PARAMETERS = 256

_FLOAT64 = np.dtype(np.float64)
_ONE = np.ones(1)


def x_parameters(kernel: AffineKernel, x: np.ndarray, u_prev: Any) -> np.ndarray:
    """Return ``[x, (u_prev,) 1]``, the x-only kernel's parameters (also the step's record)."""
    nx = x.size
    p = kernel.parameter_template.copy()  # its last entry is the 1
    p[:nx] = x
    if u_prev is not None:
        p[nx:-1] = u_prev
    return p


def data_parameters(kernel: AffineKernel, x: np.ndarray, u_prev: Any, parts: list) -> Any:
    """Return a data kernel's parameters, or None when they do not fit it or are not finite."""
    head = [x] if u_prev is None else [x, np.asarray(u_prev, dtype=float).reshape(-1)]
    p = np.concatenate([*head, *parts, _ONE])
    if p.size != kernel.n_parameters + 1 or not all_finite(p):
        return None
    return p


def data_signature(x_ref, u_ref, bounds) -> tuple[Any, list[np.ndarray]]:
    """Return the kind of a step's data (shapes, bound names) and its arrays, or (None, [])."""
    parts = []
    shapes = [None, None]
    for i, arr in enumerate((x_ref, u_ref)):
        if arr is not None:
            if type(arr) is not np.ndarray or arr.dtype != _FLOAT64:
                return None, []
            shapes[i] = arr.shape
            parts.append(arr.ravel())
    if bounds is None:
        return (shapes[0], shapes[1], None), parts
    if type(bounds) is not dict:
        return None, []
    items = []
    for key in sorted(bounds) if len(bounds) > 1 else bounds:
        val = bounds[key]
        if type(val) is float:
            items.append((key, ()))
            parts.append(np.array([val]))
        elif type(val) is np.ndarray and val.dtype == _FLOAT64:
            items.append((key, val.shape))
            parts.append(val.ravel())
        else:
            return None, []
    return (shapes[0], shapes[1], tuple(items)), parts


def _data_probe(prob, qp: TreeQP, signature, head_sizes: list[int]):
    """Return ``p ->`` the stepped QP of ``p = [x, (u_prev,) x_ref, u_ref, bounds...]``."""
    x_shape, u_shape, bound_sig = signature
    shapes = [(n,) for n in head_sizes] + [s for s in (x_shape, u_shape) if s is not None]
    shapes += [s for _, s in bound_sig or ()]
    offsets = np.cumsum([0, *(int(np.prod(s)) for s in shapes)])

    def qp_at(p: np.ndarray) -> TreeQP:
        chunks = iter(p[offsets[i] : offsets[i + 1]].reshape(s) for i, s in enumerate(shapes))
        x = next(chunks)
        data: dict[str, Any] = {"u_prev": next(chunks)} if len(head_sizes) > 1 else {}
        for name, shape in (("x_ref", x_shape), ("u_ref", u_shape)):
            if shape is not None:
                data[name] = next(chunks)
        if bound_sig:
            data["bounds"] = {name: next(chunks) for name, _ in bound_sig}
        return step_qp(qp, step_data(prob, x, **data))

    return qp_at


def _probe_steps(signature, parts, n: int) -> np.ndarray:
    """Probe steps: +1, but -1 for lower bounds (so every probe keeps its rows non-empty)."""
    steps = np.ones(n)
    bound_sig = signature[2] or ()
    bound_parts = parts[len(parts) - len(bound_sig) :]
    start = n - sum(part.size for part in bound_parts)
    for (name, _), part in zip(bound_sig, bound_parts, strict=True):
        if name.endswith("_min"):
            steps[start : start + part.size] = -1.0
        start += part.size
    return steps


def build_data_kernel(daqp: Any, kernels: dict, prob: Any, qp: TreeQP, x: Any, online: dict):
    """Probe the affine map of this step's kind of data and keep it in ``kernels``.

    ``kernels`` is the horizon's ``data_kernels``; nothing is added when the data cannot be
    probed (e.g. a finiteness pattern) or has more than :data:`MAX_DATA_PARAMETERS` entries.
    """
    u_prev = online.get("u_prev")
    signature, parts = data_signature(
        online.get("x_ref"), online.get("u_ref"), online.get("bounds")
    )
    if signature is None:
        return
    key = (u_prev is not None, signature)
    head = [x] if u_prev is None else [x, u_prev]
    at = np.concatenate([*head, *parts])
    if key in kernels or at.size > MAX_DATA_PARAMETERS:
        return
    try:
        aff = affine_data(
            daqp, _data_probe(prob, qp, signature, [a.size for a in head]),
            at.size, fixed_spread=False, at=at, steps=_probe_steps(signature, parts, at.size),
        )  # fmt: skip
    except MSMPCError:
        return
    u_lo, u_up = prob.input_bounds
    kernels[key] = AffineKernel(daqp, aff, u_lo[0], u_up[0], moving_bounds=bool(signature[2]))


def kernel_last_step(kernel: AffineKernel, prob, qp, p, result, online, tol: float) -> LastStep:
    """Return the :class:`LastStep` of a kernel step (its certified solution made now).

    ``online`` is None for an x-only kernel (``u_prev`` is the rest of ``p``), else a data
    kernel's ``(u_prev, x_ref, u_ref, bounds)``.
    """
    w, lam, flag, iterations, setup_time, solve_time, _ = result
    x = p[: prob.nx].copy()
    lower, upper = kernel.bounds_at(p)
    nw = kernel.condensed.n_variables
    sol = CondensedSolution(
        w, lam[:nw], lam[nw:], kernel.condensed, kernel.data.qp, x, lower, upper,
        "optimal", FLAG_TEXT[flag], solve_time, setup_time, iterations,
    ).certified(tol)  # fmt: skip
    if online is None:
        online = {"u_prev": p[prob.nx : -1].copy()} if p.size > prob.nx + 1 else {}
    else:
        online = dict(zip(("u_prev", "x_ref", "u_ref", "bounds"), online, strict=True))
        online = {k: v for k, v in online.items() if v is not None}
    return LastStep(prob, qp, None, sol, None, "daqp", x, online)


def x_kernel_input(horizons: dict, x: Any, nx: int, remaining: int, u_prev: Any) -> Any:
    """Return ``(kernel, parameters)`` of an x-only kernel step, or None (the general path).

    Only a finite float64 ``x`` of shape (nx,) on a horizon that has the kernel.
    """
    if not (type(x) is np.ndarray and x.dtype == _FLOAT64 and x.shape == (nx,)
            and all_finite(x)):  # fmt: skip
        return None
    h = horizons.get((remaining, False))
    kernel = None if h is None else h.kernels.get(u_prev is not None)
    return None if kernel is None else (kernel, x_parameters(kernel, x, u_prev))


def data_kernel_input(horizons: dict, x: Any, nx: int, N: int, u_prev, x_ref, u_ref, bounds):
    """Return ``(kernel, parameters)`` of a data kernel step, or None (the general path).

    Only float64 arrays (and float bounds) of a shape seen before on this horizon, all
    finite; ``u_prev`` is the one the step uses (None without rate terms).
    """
    if type(x) is not np.ndarray or x.dtype != _FLOAT64 or x.shape != (nx,):
        return None
    signature, parts = data_signature(x_ref, u_ref, bounds)
    h = horizons.get((N, False))
    if signature is None or h is None:
        return None
    kernel = h.data_kernels.get((u_prev is not None, signature))
    p = None if kernel is None else data_parameters(kernel, x, u_prev, parts)
    return None if p is None else (kernel, p)


def affine_solution(daqp: Any, h: Horizon, x: np.ndarray, u_prev: Any, tol: float) -> Any:
    """Solve a step condensed from the affine map of (x, u_prev), warm-started and shifted.

    The map of ``h``'s QP in (x, u_prev) is probed once (kept in ``h.affine``); the answer
    is certified on the QP as stated at this step (u_prev enters its vectors, x its b).
    """
    prob, qp = h.problem, h.qp
    has_u = u_prev is not None
    aff = h.affine.get(has_u)
    if aff is None:
        nx = prob.nx

        def qp_at(p):
            data = step_data(prob, p[:nx], u_prev=p[nx:] if p.size > nx else None)
            return step_qp(qp, data)

        aff = h.affine[has_u] = affine_data(daqp, qp_at, nx + (prob.nu if has_u else 0))
    if has_u:
        u_prev = check_finite("u_prev", as_array("u_prev", u_prev)).reshape(-1)
        if u_prev.shape != (prob.nu,):
            raise ShapeError(f"u_prev must have shape ({prob.nu},), got {u_prev.shape}")
        p = np.concatenate([x, u_prev])
    else:
        p = x
    sol = daqp.solve_affine(aff, p, x, warm_start="shift")
    if has_u:
        sol = replace(sol, qp=step_qp(qp, step_data(prob, x, u_prev=u_prev)))
    return certify(sol.qp, sol.b, sol, tol)
