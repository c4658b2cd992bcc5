r"""Closed-loop simulation of a controller on a (possibly different) true plant.

.. math::  u_k = \kappa(x_k), \qquad x_{k+1} = f(x_k, u_k, k),

where :math:`\kappa` is a controller's ``step`` and :math:`f` the true plant: a
:class:`~msmpc.systems.DiscreteSystem` (zero-order hold type) or any callable
``plant(x, u, k) -> x_next``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import as_array, check_finite, positive_int
from .errors import ShapeError, ValidationError
from .systems import DiscreteSystem

__all__ = ["ClosedLoopResult", "closed_loop"]


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """Trajectories and per-step solver records of a closed-loop run.

    Attributes
    ----------
    x : ndarray, shape (steps+1, nx)
    u : ndarray, shape (steps, nu)
    solve_time, setup_time : ndarray, shape (steps,)
        Seconds in the QP solver and in its setup/update, per step (NaN if the controller
        keeps no records).
    step_time : ndarray, shape (steps,)
        Wall time of each whole controller step.
    status : tuple of str
    fallback : ndarray of bool, shape (steps,)
        Steps that needed the soft-constraint fallback.
    iterations : ndarray of int, shape (steps,)
    dt : float or None
        Sampling time, if the plant knows it.
    """

    x: np.ndarray
    u: np.ndarray
    solve_time: np.ndarray
    setup_time: np.ndarray
    step_time: np.ndarray
    status: tuple[str, ...]
    fallback: np.ndarray
    iterations: np.ndarray
    dt: float | None = None

    def __iter__(self):
        """Unpack as ``x, u = result``."""
        return iter((self.x, self.u))

    @property
    def n_fallbacks(self) -> int:
        """Number of steps solved with the soft-constraint fallback."""
        return int(np.sum(self.fallback))

    def plot(self, path: Any = None, **kwargs: Any):
        """States and controls over time (see :func:`msmpc.plotting.plot_closed_loop`)."""
        from .plotting import plot_closed_loop

        return plot_closed_loop(self, path=path, **kwargs)


def closed_loop(
    plant: DiscreteSystem | Callable[[np.ndarray, np.ndarray, int], Any],
    controller: Any,
    x0: Any,
    steps: int,
) -> ClosedLoopResult:
    """Run ``controller`` on ``plant`` for ``steps`` steps from ``x0``.

    Parameters
    ----------
    plant : DiscreteSystem or callable
        The true plant.  A ``DiscreteSystem`` must not use the next control (zoh/euler);
        a callable gets ``(x, u, k)`` and returns the next state.
    controller : object with ``step(x) -> u``
        Typically :class:`~msmpc.mpc.MPC`; its ``reset()`` is called first if it has one.
    x0 : array_like, shape (nx,)
        Initial state of the plant.
    steps : int
        Number of steps, >= 1 (at most the horizon for a shrinking-horizon MPC).
    """
    steps = positive_int("steps", steps)
    x0 = check_finite("x0", as_array("x0", x0))
    if isinstance(plant, DiscreteSystem):
        if plant.uses_next_control:
            raise ValidationError(
                "closed_loop needs a causal plant: this DiscreteSystem uses u_{k+1} "
                "(trapezoidal); discretise the true plant with 'zoh' or pass a callable"
            )
        if x0.shape != (plant.nx,):
            raise ShapeError(f"x0 must have shape ({plant.nx},) to match the plant, got {x0.shape}")
        A, B = plant.A, plant.B

        def advance(x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
            return A @ x + B @ u

        dt = plant.dt
    elif callable(plant):
        advance, dt = plant, None
    else:
        raise ValidationError(
            f"plant must be a DiscreteSystem or a callable, got {type(plant).__name__}"
        )
    problem = getattr(controller, "problem", None)
    if problem is not None:
        if x0.shape != (problem.nx,):
            raise ShapeError(
                f"x0 must have shape ({problem.nx},) to match the controller, got {x0.shape}"
            )
        if getattr(controller, "mode", None) == "shrinking" and steps > problem.horizon:
            raise ValidationError(
                f"steps={steps} exceeds the shrinking horizon {problem.horizon} of the controller"
            )
    if hasattr(controller, "reset"):
        controller.reset()
    xs = [x0]
    us = []
    step_time = np.empty(steps)
    x = x0
    for k in range(steps):
        t0 = time.perf_counter()
        u = np.asarray(controller.step(x), dtype=float).ravel()
        step_time[k] = time.perf_counter() - t0
        x = np.asarray(advance(x, u, k), dtype=float).reshape(x0.shape)
        if not np.all(np.isfinite(x)):
            raise ValidationError(f"plant state became non-finite at step {k}")
        us.append(u)
        xs.append(x)
    records = list(getattr(controller, "records", []))
    if len(records) == steps:
        solve_time = np.array([r.solve_time for r in records])
        setup_time = np.array([r.setup_time for r in records])
        status = tuple(r.status for r in records)
        fallback = np.array([r.fallback for r in records], dtype=bool)
        iterations = np.array([r.iterations for r in records], dtype=int)
    else:
        solve_time = np.full(steps, np.nan)
        setup_time = np.full(steps, np.nan)
        status = ("unknown",) * steps
        fallback = np.zeros(steps, dtype=bool)
        iterations = np.full(steps, -1)
    return ClosedLoopResult(
        x=np.array(xs),
        u=np.array(us),
        solve_time=solve_time,
        setup_time=setup_time,
        step_time=step_time,
        status=status,
        fallback=fallback,
        iterations=iterations,
        dt=dt,
    )
