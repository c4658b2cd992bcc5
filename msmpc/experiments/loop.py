r"""Closed-loop simulation of a controller on a (possibly different) true plant.

.. math::  u_k = \kappa(x_k), \qquad x_{k+1} = f(x_k, u_k, k),

where :math:`\kappa` is a controller's ``step`` and :math:`f` the true plant: a
:class:`~msmpc.model.DiscreteSystem` (zero-order hold type) or any callable
``plant(x, u, k) -> x_next``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .._validation import (
    all_finite,
    as_array,
    check_finite,
    keywords_checked,
    one_of,
    positive_int,
    short_repr,
)
from ..control.controller import Controller, Resettable
from ..errors import ShapeError, ValidationError
from ..model.nonlinear import NonlinearSystem
from ..model.systems import DiscreteSystem, LinearSystem
from ..storage import register
from .signals import check_signal, reference_window

__all__ = ["ClosedLoopResult", "closed_loop", "own_reference"]


@register
@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    r"""Trajectories and per-step solver records of a closed-loop run.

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
    x_ref : ndarray, shape (steps, nx), or None
        The state reference at each step (the first row of the window given to the
        controller), when a reference drove the loop — given to :func:`closed_loop`, or
        the controller's problem's own ``x_ref`` (:func:`own_reference`).
    disturbance : ndarray, shape (steps, nw), or None
        The disturbance applied to the plant at each step.
    x_estimate : ndarray, shape (steps, nx), or None
        With an estimator: the estimate :math:`\hat x_k` the controller was given (``x``
        stays the true state).
    y : ndarray, shape (steps, ny), or None
        With an estimator: the measurements :math:`y_k`.
    """

    #: How the arrays' dimensions agree (checked on loading, :func:`msmpc.storage.check_fields`).
    SAVED_SHAPES: ClassVar[dict[str, tuple]] = {
        "x": ("steps+1", "nx"), "u": ("steps", "nu"), "solve_time": ("steps",),
        "setup_time": ("steps",), "step_time": ("steps",), "fallback": ("steps",),
        "iterations": ("steps",), "x_ref": ("steps", "nx"), "disturbance": ("steps", "nw"),
        "x_estimate": ("steps", "nx"), "y": ("steps", "ny"),
    }  # fmt: skip

    x: np.ndarray
    u: np.ndarray
    solve_time: np.ndarray
    setup_time: np.ndarray
    step_time: np.ndarray
    status: tuple[str, ...]
    fallback: np.ndarray
    iterations: np.ndarray
    dt: float | None = None
    x_ref: np.ndarray | None = None
    disturbance: np.ndarray | None = None
    x_estimate: np.ndarray | None = None
    y: np.ndarray | None = None

    def __repr__(self) -> str:
        return short_repr(self, ("steps", "n_fallbacks", "dt", "x", "u"))

    @property
    def steps(self) -> int:
        """Number of closed-loop steps."""
        return self.u.shape[0]

    def __iter__(self):
        """Unpack as ``x, u = result``."""
        return iter((self.x, self.u))

    @property
    def n_fallbacks(self) -> int:
        """Number of steps solved with the soft-constraint fallback."""
        return int(np.sum(self.fallback))

    def save(self, path: Any):
        """Write to ``path`` (``.npz``, see :mod:`msmpc.storage`); :func:`msmpc.load` reads it.

        Parameters
        ----------
        path : str or path-like
            Where to write (``.npz`` appended if missing).
        """
        from ..storage import save

        return save(self, path)

    def plot(self, path: Any = None, **kwargs: Any):
        """States and controls over time (see :func:`msmpc.plotting.plot_closed_loop`).

        Parameters
        ----------
        path : str or path-like, optional
            Where to save the figure (atomically).
        **kwargs
            Passed to :func:`msmpc.plotting.plot_closed_loop` (labels, ``time_unit``, ``tracked``).
        """
        from ..plotting import plot_closed_loop

        return plot_closed_loop(self, path=path, **kwargs)


def _disturbance_at(disturbance: Any, k: int) -> np.ndarray | None:
    if disturbance is None:
        return None
    w = disturbance(k) if callable(disturbance) else disturbance[min(k, len(disturbance) - 1)]
    w = np.asarray(w, dtype=float).ravel()
    if not np.all(np.isfinite(w)):
        raise ValidationError(f"disturbance at step {k} is not finite: {w}")
    return w


@keywords_checked
def closed_loop(
    plant: DiscreteSystem | Callable[..., Any],
    controller: Any,
    x0: Any,
    steps: int,
    *,
    x_ref: Any = None,
    u_ref: Any = None,
    disturbance: Any = None,
    dt: float | None = None,
    estimator: Any = None,
    measurement: Any = None,
    reference: Any = None,
    input_reference: Any = None,
) -> ClosedLoopResult:
    r"""Run ``controller`` on ``plant`` for ``steps`` steps from ``x0``.

    Parameters
    ----------
    plant : DiscreteSystem or callable
        The true plant.  A ``DiscreteSystem`` must not use the next control (zoh/euler);
        its affine term ``c`` and, with a disturbance, ``E w`` are applied.  A callable gets
        ``(x, u, k)`` — or ``(x, u, k, w)`` when a disturbance is given — and returns the
        next state.
    controller : object with ``step(x) -> u``
        Typically :class:`~msmpc.control.MPC`; its ``reset()`` is called first if it has one.
    x0 : array_like, shape (nx,)
        Initial state of the plant.
    steps : int
        Number of steps, >= 1 (at most the horizon for a shrinking-horizon MPC).
    x_ref : array_like (nx,) or (T, nx), or callable, optional
        State reference over time.  A (T, nx) array gives the MPC at step k the window of
        rows k..k+n as its ``x_ref`` (n its current horizon; the last row repeats past the
        end), a (nx,) array a constant setpoint; a callable ``x_ref(k)`` returns what to pass
        as ``x_ref`` directly.
    u_ref : array_like (nu,) or (T, nu), or callable, optional
        Input reference, windowed the same way (rows k..k+n-1).
    disturbance : array_like (steps, nw) or callable, optional
        Disturbance applied to the plant, ``w_k`` (``disturbance(k)`` for a callable).
    dt : float, optional
        Sampling time to record (default: the plant's own, if it has one).
    estimator : object with ``correct(y, u)`` and ``predict(u)``, optional
        E.g. :class:`~msmpc.control.KalmanFilter`.  At step k: :math:`y_k` =
        ``measurement(x_k, u_{k-1}, k)`` (the input held when it is sampled; the
        controller's ``initial_input`` or 0 at k = 0), :math:`\hat x_k` =
        ``estimator.correct(y_k, u_{k-1})`` goes to the controller, then
        ``estimator.predict(u_k)``.  Its ``reset()`` is called first.
    measurement : callable, optional
        ``measurement(x, u, k)`` (or ``(x, k)``, or ``(x)``) -> y; default: the
        controller's ``measurement`` attribute if it has one, else the estimator's
        noiseless ``C x + D u``.  Only used with an estimator.
    reference, input_reference : optional
        The former names of ``x_ref`` and ``u_ref`` (still accepted).
    """
    reference = one_of("x_ref", x_ref, "reference", reference)
    input_reference = one_of("u_ref", u_ref, "input_reference", input_reference)
    steps = positive_int("steps", steps)
    x0 = check_finite("x0", as_array("x0", x0))
    advance, plant_dt = _plant_function(plant, x0, disturbance is not None)
    if dt is not None:
        from ..model.systems import check_dt

        plant_dt = check_dt(dt)
    _check_controller(controller)
    problem = getattr(controller, "problem", None)
    if problem is not None:
        _check_against_controller(problem, controller, x0, steps)
    reference = check_signal("reference", reference, x0.size)
    input_reference = check_signal("input_reference", input_reference, getattr(problem, "nu", None))
    disturbance = _checked_disturbance(disturbance, steps)
    feed = _StateFeed(estimator, measurement, controller, problem)
    if isinstance(controller, Resettable):
        controller.reset()
    signals = (reference, input_reference, disturbance)
    xs, us, step_time, refs, ws = _simulate(controller, advance, feed, x0, steps, signals)
    result = _result(controller, xs, us, step_time, steps, plant_dt, refs, ws)
    return feed.recorded(result)


def _simulate(controller, advance, feed, x0: np.ndarray, steps: int, signals: tuple) -> tuple:
    """Run the loop: returns states, inputs, step times, state references, disturbances."""
    reference, input_reference, disturbance = signals
    xs: list[np.ndarray] = [x0]
    us: list[np.ndarray] = []
    refs: list[np.ndarray] = []
    ws: list[np.ndarray] = []
    step_time = np.empty(steps)
    x = x0
    for k in range(steps):
        rows = getattr(controller, "remaining_horizon", None)
        kwargs = _references_at(reference, input_reference, k, rows, refs, controller)
        x_seen = feed.observe(x, k)
        t0 = time.perf_counter()
        u = np.asarray(controller.step(x_seen, **kwargs), dtype=float).ravel()
        step_time[k] = time.perf_counter() - t0
        feed.applied(u)
        w = _disturbance_at(disturbance, k)
        x_next = advance(x, u, k) if w is None else advance(x, u, k, w)
        x = _checked_state(x_next, x0.shape, k)
        us.append(u)
        xs.append(x)
        if w is not None:
            ws.append(w)
    return xs, us, step_time, refs, ws


def _check_controller(controller: Any) -> None:
    if not isinstance(controller, Controller) or not callable(controller.step):
        raise ValidationError(
            f"controller must have a step(x) method (msmpc.control.Controller), got "
            f"{type(controller).__name__}"
        )


def _checked_disturbance(disturbance: Any, steps: int) -> Any:
    """Return a callable as it is, else a (steps, nw) finite array (at least ``steps`` rows)."""
    if disturbance is None or callable(disturbance):
        return disturbance
    disturbance = check_finite("disturbance", as_array("disturbance", disturbance))
    disturbance = disturbance.reshape(disturbance.shape[0], -1)
    if disturbance.shape[0] < steps:
        raise ShapeError(
            f"disturbance has {disturbance.shape[0]} rows for {steps} steps: give one "
            "row per step, shape (steps, nw), or a callable k -> w"
        )
    return disturbance


def own_reference(controller: Any, k: int, which: int = 0) -> np.ndarray | None:
    """Return the stage-0 reference a controller's problem sets at step ``k`` (or None).

    ``which``: 0 for ``x_ref``, 1 for ``u_ref``.  A shrinking controller's step ``k`` is
    row ``k`` of the problem's schedule, a receding one's always row 0 (the schedule is
    over the prediction); a constant reference is every row.
    """
    if which not in (0, 1) or isinstance(k, bool) or not isinstance(k, (int, np.integer)) \
            or k < 0:  # fmt: skip
        raise ValidationError(
            f"own_reference needs a step k >= 0 and which 0 (x_ref) or 1 (u_ref), got k={k!r}, "
            f"which={which!r}"
        )
    problem = getattr(controller, "problem", None)
    refs = getattr(problem, "references", None)
    if not isinstance(refs, tuple) or refs[which] is None:
        return None
    rows = refs[which]
    return rows[min(k, rows.shape[0] - 1)] if getattr(controller, "mode", "") == "shrinking" \
        else rows[0]  # fmt: skip


def _references_at(reference, input_reference, k: int, rows: Any, refs: list,
                   controller: Any = None) -> dict:  # fmt: skip
    """Return the step's ``x_ref``/``u_ref`` windows, ``rows`` ahead (x_ref into ``refs``).

    Without a reference, the controller's problem's own stage-0 reference is recorded.
    """
    kwargs = {}
    if reference is not None:
        window = reference_window(reference, k, None if rows is None else rows + 1)
        kwargs["x_ref"] = window
        refs.append(window[0] if window.ndim == 2 else window)
    elif (own := own_reference(controller, k)) is not None:
        refs.append(own)
    if input_reference is not None:
        kwargs["u_ref"] = reference_window(input_reference, k, rows)
    return kwargs


class _StateFeed:
    """What the controller sees: the true state, or an estimator's estimate from outputs."""

    def __init__(self, estimator: Any, measurement: Any, controller: Any, problem: Any) -> None:
        self.estimator = estimator
        self.x_hat: list[np.ndarray] = []
        self.y: list[np.ndarray] = []
        if estimator is None:
            if measurement is not None:
                raise ValidationError(
                    "measurement was given without an estimator: pass estimator= (e.g. a "
                    "msmpc.KalmanFilter) to turn measurements into the controller's state"
                )
            return
        if not (
            callable(getattr(estimator, "correct", None))
            and callable(getattr(estimator, "predict", None))
        ):
            raise ValidationError(
                "estimator must have correct(y, u) and predict(u) methods (e.g. "
                f"msmpc.KalmanFilter), got {type(estimator).__name__}"
            )
        from ..control.estimation import LinearMeasurement, measurement_function

        if measurement is None:  # the controller's own (an augmented-model one), or C x + D u
            measurement = getattr(controller, "measurement", None)
        if measurement is None:
            if getattr(estimator, "C", None) is None:
                raise ValidationError("pass measurement=: the estimator has no C matrix")
            measurement = LinearMeasurement(estimator.C, getattr(estimator, "D", None))
        self.measure = measurement_function(measurement)
        nu = getattr(problem, "nu", None) or getattr(estimator, "nu", None)
        held = getattr(controller, "initial_input", None)
        self.u_held = np.zeros(nu) if held is None else np.asarray(held, dtype=float)
        if hasattr(estimator, "reset"):
            estimator.reset()

    def observe(self, x: np.ndarray, k: int) -> np.ndarray:
        if self.estimator is None:
            return x
        y = np.asarray(self.measure(x, self.u_held, k), dtype=float).ravel()
        if not np.all(np.isfinite(y)):
            raise ValidationError(f"the measurement at step {k} is not finite: {y}")
        x_hat = np.asarray(self.estimator.correct(y, self.u_held), dtype=float).ravel()
        if not np.all(np.isfinite(x_hat)):
            raise ValidationError(f"the state estimate at step {k} is not finite: {x_hat}")
        self.y.append(y)
        self.x_hat.append(x_hat)
        return x_hat

    def applied(self, u: np.ndarray) -> None:
        if self.estimator is not None:
            self.estimator.predict(u)
            self.u_held = u

    def recorded(self, result: ClosedLoopResult) -> ClosedLoopResult:
        if self.estimator is None:
            return result
        from dataclasses import replace

        return replace(result, x_estimate=np.array(self.x_hat), y=np.array(self.y))


def _plant_function(plant: Any, x0: np.ndarray, with_w: bool):
    """Return the plant as ``f(x, u, k[, w])`` and its sampling time."""
    if isinstance(plant, DiscreteSystem):
        if plant.uses_next_control:
            raise ValidationError(
                "closed_loop needs a causal plant: this DiscreteSystem uses u_{k+1} "
                "(trapezoidal); discretise the true plant with 'zoh' or pass a callable"
            )
        if x0.shape != (plant.nx,):
            raise ShapeError(f"x0 must have shape ({plant.nx},) to match the plant, got {x0.shape}")
        if with_w and plant.E is None:
            raise ValidationError("a disturbance was given but the plant has no E matrix")
        nw = plant.E.shape[1] if plant.E is not None else 0
        A, B, c = plant.A, plant.B, plant.c
        nu = plant.nu

        def advance(x: np.ndarray, u: np.ndarray, k: int, w: Any = None) -> np.ndarray:
            if u.shape != (nu,):
                raise ShapeError(
                    f"the controller returned u of shape {u.shape}, the plant takes ({nu},)"
                )
            out = A.dot(x) + B.dot(u)  # .dot: the faster call for these small shapes
            if c is not None:
                out = out + c
            if w is None:
                return out
            if w.shape != (nw,):
                raise ShapeError(
                    f"disturbance at step {k} has shape {w.shape}, the plant's E takes ({nw},)"
                )
            return out + plant.E @ w

        return advance, plant.dt
    if isinstance(plant, LinearSystem):
        raise ValidationError(
            "plant is a continuous-time LinearSystem: discretise it first, "
            "plant.discretize(dt) with the controller's sampling time (exact under a "
            "zero-order hold)"
        )
    if isinstance(plant, NonlinearSystem) and plant.is_continuous:
        raise ValidationError(
            "plant is a continuous-time NonlinearSystem: simulate it between steps with "
            "msmpc.ContinuousPlant(plant, dt)"
        )
    if callable(plant):
        return plant, getattr(plant, "dt", None)
    raise ValidationError(
        f"plant must be a DiscreteSystem or a callable, got {type(plant).__name__}"
    )


def _check_against_controller(problem: Any, controller: Any, x0: np.ndarray, steps: int) -> None:
    if x0.shape != (problem.nx,):
        raise ShapeError(
            f"x0 must have shape ({problem.nx},) to match the controller, got {x0.shape}"
        )
    if getattr(controller, "mode", None) == "shrinking" and steps > problem.horizon:
        raise ValidationError(
            f"steps={steps} exceeds the shrinking horizon {problem.horizon} of the controller"
        )


def _checked_state(x_next: Any, shape: tuple[int, ...], k: int) -> np.ndarray:
    if (
        type(x_next) is np.ndarray
        and x_next.dtype == np.float64
        and x_next.shape == shape
        and x_next.ndim == 1
        and all_finite(x_next)
    ):
        return x_next
    if x_next is None:
        raise ValidationError(f"the plant returned None at step {k}; it must return the next state")
    x = np.asarray(x_next, dtype=float)
    if x.size != int(np.prod(shape)):
        raise ShapeError(
            f"the plant returned a state of shape {x.shape} at step {k}, expected {shape}"
        )
    x = x.reshape(shape)
    if not np.all(np.isfinite(x)):
        raise ValidationError(f"plant state became non-finite at step {k}")
    return x


def _records_of(controller: Any) -> list:
    """Return the solver records of ``controller`` or of the controller it wraps.

    Looked for under :data:`WRAPPED_ATTRIBUTES`, so a wrapper keeps the timing data.
    """
    for obj in (controller, *(getattr(controller, a, None) for a in WRAPPED_ATTRIBUTES)):
        records = getattr(obj, "records", None)
        if records is not None:
            return list(records)
    return []


#: Attribute names under which closed_loop looks for a wrapped controller's records.
WRAPPED_ATTRIBUTES = ("controller", "mpc", "inner", "wrapped")


def _result(controller, xs, us, step_time, steps, dt, refs, ws) -> ClosedLoopResult:
    records = _records_of(controller)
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
        x_ref=np.array(refs) if refs else None,
        disturbance=np.array(ws) if ws else None,
    )
