"""Jacobians of a model ``f(x, u, p)``: a user's, by complex step, by central differences.

The shared engine of :class:`~msmpc.model.NonlinearSystem` (see its module docstring for the
step sizes and when each is used); ``fun(x, u)`` is ``f`` with its parameters fixed.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import ModelError

__all__ = [
    "CENTRAL_STEP",
    "COMPLEX_STEP",
    "batch_jacobians",
    "central_jacobian",
    "complex_jacobian",
    "complex_step_works",
    "user_jacobian",
]

#: Relative step of complex-step differentiation (no subtraction: any small value works).
COMPLEX_STEP = 1e-20
#: Relative step of central differences (balances truncation and rounding).
CENTRAL_STEP = np.finfo(float).eps ** (1 / 3)


def user_jacobian(jacobian: Callable, x, u, p, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """Return ``jacobian(x, u, p)`` checked: a pair (A (nx, nx), B (nx, nu)), finite."""
    try:
        out = jacobian(x, u, p)
        A, B = out
    except (TypeError, ValueError) as exc:
        raise ModelError(f"jacobian(x, u, p) must return a pair (A, B): {exc}") from exc
    try:
        A = np.asarray(A, dtype=float).reshape(nx, -1)
        B = np.asarray(B, dtype=float).reshape(nx, -1)
    except (TypeError, ValueError) as exc:
        raise ModelError(
            f"jacobian must return A of shape ({nx}, {nx}) and B of shape ({nx}, {nu}): {exc}"
        ) from exc
    if A.shape != (nx, nx) or B.shape != (nx, nu):
        raise ModelError(
            f"jacobian returned A {A.shape} and B {B.shape}, expected ({nx}, {nx}) and ({nx}, {nu})"
        )
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ModelError(f"jacobian(x, u, p) is not finite at x={x}, u={u}")
    return A, B


def complex_step_works(fun: Callable, z: np.ndarray, nx: int) -> bool:
    """Whether ``f`` passes complex inputs through analytically (tried once, at ``z``).

    The complex-step Jacobian must be complex-valued and agree with central differences
    (to 1e-5 relative, far above their error): ``abs``, ``max`` or a real cast inside
    ``f`` would otherwise give a wrong derivative silently.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", np.exceptions.ComplexWarning)
            J_complex = complex_jacobian(fun, z, nx)
    except Exception:
        return False
    J_central = central_jacobian(fun, z, nx)
    scale = 1.0 + np.abs(J_central)
    return bool(np.all(np.abs(J_complex - J_central) <= 1e-5 * scale.max()))


def complex_jacobian(fun: Callable, z: np.ndarray, nx: int) -> np.ndarray:
    """Return the (nx, z.size) Jacobian of ``fun`` at ``z = (x, u)`` by complex step."""
    n = z.size
    J = np.empty((nx, n))
    for i in range(n):
        h = COMPLEX_STEP * max(1.0, abs(z[i]))
        zc = z.astype(complex)
        zc[i] += 1j * h
        with warnings.catch_warnings():
            warnings.simplefilter("error", np.exceptions.ComplexWarning)
            try:
                out = np.asarray(fun(zc[:nx], zc[nx:])).reshape(-1)
            except np.exceptions.ComplexWarning as exc:
                raise ModelError(
                    "f drops the imaginary part of a complex input (complex-step "
                    "differentiation); use differentiation='central'"
                ) from exc
        if not np.iscomplexobj(out):
            raise ModelError(
                "f returned real values for a complex input: complex-step "
                "differentiation needs f written with analytic numpy operations; use "
                "differentiation='central'"
            )
        if out.size != nx:
            raise ModelError(f"f returned shape {out.shape}, expected ({nx},)")
        J[:, i] = out.imag / h
    return J


def central_jacobian(fun: Callable, z: np.ndarray, nx: int) -> np.ndarray:
    """Return the (nx, z.size) Jacobian of ``fun`` at ``z = (x, u)`` by central differences."""
    n = z.size
    J = np.empty((nx, n))
    for i in range(n):
        h = CENTRAL_STEP * max(1.0, abs(z[i]))
        zp, zm = z.copy(), z.copy()
        zp[i] += h
        zm[i] -= h
        fp = np.asarray(fun(zp[:nx], zp[nx:]), dtype=float).reshape(-1)
        fm = np.asarray(fun(zm[:nx], zm[nx:]), dtype=float).reshape(-1)
        if fp.shape != (nx,) or fm.shape != (nx,):
            raise ModelError(f"f returned shape {fp.shape}, expected ({nx},)")
        J[:, i] = (fp - fm) / (zp[i] - zm[i])
    return J


def batch_jacobians(
    f: Callable, X: np.ndarray, U: np.ndarray, P: list, complex_ok: bool, nx: int
) -> Any:
    """Return ``(A (n, nx, nx), B (n, nx, nu), f (n, nx))`` of n points by one call of ``f``.

    ``f`` takes column-stacked points (X (nx, m), U (nu, m), P (n_params, m) or None); every
    point and every perturbed copy of it is one column.
    """
    n, nz = X.shape[0], X.shape[1] + U.shape[1]
    Z = np.hstack([X, U])
    if complex_ok:
        h = COMPLEX_STEP * np.maximum(1.0, np.abs(Z))  # (n, nz)
        pert = np.repeat(Z[:, None, :], nz + 1, axis=1).astype(complex)  # (n, nz+1, nz)
        idx = np.arange(nz)
        pert[:, idx + 1, idx] += 1j * h
    else:
        h = CENTRAL_STEP * np.maximum(1.0, np.abs(Z))
        pert = np.repeat(Z[:, None, :], 2 * nz + 1, axis=1)
        idx = np.arange(nz)
        pert[:, idx + 1, idx] += h
        pert[:, nz + idx + 1, idx] -= h
    m = pert.shape[1]
    cols = pert.reshape(n * m, nz).T
    Pm = None if P[0] is None else np.repeat(np.asarray(P, dtype=float).T, m, axis=1)
    out = np.asarray(f(cols[:nx], cols[nx:], Pm))
    if out.shape != (nx, n * m):
        raise ModelError(f"f returned shape {out.shape} for {n * m} stacked points")
    out = out.reshape(nx, n, m).transpose(1, 0, 2)  # (n, nx, m)
    f0 = out[:, :, 0].real.astype(float)
    if complex_ok:
        J = out[:, :, 1:].imag / h[:, None, :]
    else:
        dz = (pert[:, 1 : nz + 1] - pert[:, nz + 1 :])[:, idx, idx]  # (n, nz)
        J = (out[:, :, 1 : nz + 1].real - out[:, :, nz + 1 :].real) / dz[:, None, :]
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(f0))):
        raise ModelError("f or its Jacobian is not finite at one of the points")
    return J[:, :, :nx], J[:, :, nx:], f0
