r"""State estimation: Kalman filters for linear and nonlinear models, linear measurements.

Model and measurement, with :math:`w_k \sim \mathcal N(0, Q_w)` on the state and
:math:`v_k \sim \mathcal N(0, R_v)` on the output:

.. math::
    x_{k+1} = F(x_k, u_k) + w_k, \qquad y_k = C x_k + D u_k + v_k,

where :math:`F(x, u) = A x + B u + c` for :class:`KalmanFilter` and the nonlinear model's step
for :class:`ExtendedKalmanFilter`.  The filters keep the *prior* :math:`\hat x^-_k,
P^-_k` (before :math:`y_k`) and follow the "current estimator" form:

* :meth:`~KalmanFilter.correct` ``(y, u)`` — measurement update with the gain
  :math:`L = P^- C^\top (C P^- C^\top + R_v)^{-1}`:
  :math:`\hat x^+ = \hat x^- + L (y - C \hat x^- - D u)`,
  :math:`P^+ = (I - LC) P^- (I - LC)^\top + L R_v L^\top` (Joseph form);
* :meth:`~KalmanFilter.predict` ``(u)`` — time update :math:`\hat x^-_{k+1} =
  F(\hat x^+_k, u)`, :math:`P^-_{k+1} = A P^+ A^\top + Q_w` (:math:`A = \partial F/\partial
  x` at :math:`\hat x^+_k` for the EKF);
* :meth:`~KalmanFilter.update` ``(y, u)`` — both with the same ``u`` (the input applied at
  step k, which is also the one in :math:`D u_k`); returns :math:`\hat x^+_k`.

In a closed loop the input of step k depends on :math:`\hat x^+_k`, so
:func:`~msmpc.experiments.closed_loop` calls ``correct(y_k, u_{k-1})`` (the input held when
:math:`y_k` is sampled), then the controller, then ``predict(u_k)``.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
import scipy.linalg

from .._validation import as_array, check_choice, check_finite, keywords_checked, positive_int
from ..errors import ShapeError, ValidationError
from ..model.nonlinear import LINEARIZATION_METHODS, NonlinearSystem
from ..model.systems import DiscreteSystem

__all__ = [
    "ExtendedKalmanFilter",
    "KalmanFilter",
    "LinearMeasurement",
    "LinearOutputFilter",
    "checked_vector",
    "measurement_function",
]


def _matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    arr = check_finite(name, as_array(name, value))
    if arr.ndim == 1 and shape[0] == 1:
        arr = arr[None, :]
    if arr.ndim == 0 and shape == (1, 1):
        arr = arr.reshape(1, 1)
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


def covariance_matrix(name: str, value: Any, n: int, *, definite: bool) -> np.ndarray:
    """Return a validated symmetric covariance (n, n); a vector (n,) is a diagonal."""
    arr = check_finite(name, as_array(name, value))
    if arr.ndim <= 1:
        arr = np.diag(np.broadcast_to(arr, (n,)))
    if arr.shape != (n, n):
        raise ShapeError(f"{name} must have shape ({n}, {n}) (or ({n},) for a diagonal)")
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-14 * max(1.0, np.abs(arr).max())):
        raise ValidationError(f"{name} must be symmetric")
    arr = 0.5 * (arr + arr.T)
    eig = np.linalg.eigvalsh(arr)
    floor = 1e-12 * max(1.0, float(np.abs(eig).max()))
    if definite and eig.min() <= floor:
        raise ValidationError(
            f"{name} must be positive definite (a singular measurement covariance makes the "
            f"gain undefined); its smallest eigenvalue is {eig.min():.3g}"
        )
    if not definite and eig.min() < -floor:
        raise ValidationError(
            f"{name} must be positive semidefinite; its smallest eigenvalue is {eig.min():.3g}"
        )
    return arr


class LinearOutputFilter:
    """The measurement update shared by the Kalman filters (see the module docstring)."""

    nx: int
    nu: int

    def predict(self, u: Any) -> np.ndarray:  # the filters' own time update
        """Propagate the estimate by one step with input ``u``; returns the prior."""
        raise NotImplementedError

    def _setup_output(self, Q_w, R_v, C, D, x0, P0) -> None:
        nx, nu = self.nx, self.nu
        self.C = check_finite("C", as_array("C", C))
        if self.C.ndim == 1:
            self.C = self.C[None, :]
        if self.C.ndim != 2 or self.C.shape[1] != nx or self.C.shape[0] == 0:
            raise ShapeError(f"C must have shape (ny, {nx}), got {np.shape(C)}")
        ny = self.C.shape[0]
        self.D = np.zeros((ny, nu)) if D is None else _matrix("D", D, (ny, nu))
        self.Q_w = covariance_matrix("Q_w", Q_w, nx, definite=False)
        self.R_v = covariance_matrix("R_v", R_v, ny, definite=True)
        self._x0 = np.zeros(nx) if x0 is None else checked_vector("x0", x0, nx)
        self._P0 = np.eye(nx) if P0 is None else covariance_matrix("P0", P0, nx, definite=False)
        self.reset()

    @property
    def ny(self) -> int:
        """Number of measured outputs."""
        return self.C.shape[0]

    def reset(self) -> None:
        """Back to the initial prior ``x0``, ``P0``."""
        self.x_prior = self._x0.copy()
        self.P_prior = self._P0.copy()
        self.x_estimate = self._x0.copy()
        self.P = self._P0.copy()

    def _gain(self, P: np.ndarray) -> np.ndarray:
        S = self.C @ P @ self.C.T + self.R_v
        return scipy.linalg.solve(S, self.C @ P, assume_a="pos").T

    @property
    def gain(self) -> np.ndarray:
        r"""Measurement-update gain :math:`L = P^- C^\top (C P^- C^\top + R_v)^{-1}` (nx, ny)."""
        return self._gain(self.P_prior)

    def correct(self, y: Any, u: Any = None) -> np.ndarray:
        """Measurement update with ``y`` (taken while ``u`` was applied); returns x̂⁺."""
        y = checked_vector("y", y, self.ny)
        innovation = y - self.C @ self.x_prior
        if u is not None:
            innovation -= self.D @ checked_vector("u", u, self.nu)
        L = self.gain
        self.x_estimate = self.x_prior + L @ innovation
        M = np.eye(self.nx) - L @ self.C
        self.P = M @ self.P_prior @ M.T + L @ self.R_v @ L.T
        return self.x_estimate.copy()

    def update(self, y: Any, u: Any) -> np.ndarray:
        """:meth:`correct` with ``(y, u)``, then :meth:`predict` with ``u``; returns x̂⁺."""
        estimate = self.correct(y, u)
        self.predict(u)
        return estimate


def checked_vector(name: str, value: Any, n: int) -> np.ndarray:
    """Return ``value`` as a finite vector of shape (n,), or raise naming ``name``."""
    arr = check_finite(name, as_array(name, value)).reshape(-1)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {np.shape(value)}")
    return arr


@keywords_checked
class KalmanFilter(LinearOutputFilter):
    r"""Kalman filter of a :class:`~msmpc.model.DiscreteSystem` (module docstring).

    Parameters
    ----------
    system : DiscreteSystem
        :math:`x^+ = A x + B u + c` (zero-order-hold type).
    Q_w : array_like (nx, nx) or (nx,)
        Process-noise covariance on the state (PSD).
    R_v : array_like (ny, ny) or (ny,)
        Measurement-noise covariance (positive definite).
    C : array_like (ny, nx)
    D : array_like (ny, nu), optional
    steady_state : bool
        Use the stationary filter: :math:`P^-` the stabilising solution of the filter DARE
        :math:`P = A P A^\top - A P C^\top (C P C^\top + R_v)^{-1} C P A^\top + Q_w`, fixed.
    x0, P0 : array_like, optional
        Initial prior (default 0 and I; ``P0`` is ignored when ``steady_state``).
    """

    def __init__(
        self,
        system: DiscreteSystem,
        Q_w: Any,
        R_v: Any,
        C: Any,
        D: Any = None,
        *,
        steady_state: bool = False,
        x0: Any = None,
        P0: Any = None,
    ) -> None:
        if not isinstance(system, DiscreteSystem):
            raise ValidationError(f"system must be a DiscreteSystem, got {type(system).__name__}")
        if system.uses_next_control:
            raise ValidationError("KalmanFilter needs a causal (zoh/euler) DiscreteSystem")
        self.system = system
        self.nx, self.nu = system.nx, system.nu
        self.steady_state = bool(steady_state)
        self._setup_output(Q_w, R_v, C, D, x0, P0)
        if self.steady_state:
            self._P0 = self._stationary_prior()
            self.reset()

    def _stationary_prior(self) -> np.ndarray:
        A, C = self.system.A, self.C
        try:
            P = scipy.linalg.solve_discrete_are(A.T, C.T, self.Q_w, self.R_v)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ValidationError(
                f"no stationary Kalman filter: the filter DARE has no stabilising solution "
                f"((A, C) not detectable or (A, Q_w) with unit-circle modes): {exc}"
            ) from exc
        if not np.all(np.isfinite(P)):
            raise ValidationError("no stationary Kalman filter: the DARE solution is not finite")
        return 0.5 * (P + P.T)

    def predict(self, u: Any) -> np.ndarray:
        """Time update with the applied input ``u``; returns the new prior x̂⁻.

        Parameters
        ----------
        u : array_like (nu,)
            The input applied over the step.
        """
        sysm = self.system
        u = checked_vector("u", u, self.nu)
        x = sysm.A @ self.x_estimate + sysm.B @ u
        if sysm.c is not None:
            x = x + sysm.c
        self.x_prior = x
        if not self.steady_state:
            self.P_prior = sysm.A @ self.P @ sysm.A.T + self.Q_w
        return x.copy()


@keywords_checked
class ExtendedKalmanFilter(LinearOutputFilter):
    r"""Extended Kalman filter of a :class:`~msmpc.model.NonlinearSystem`.

    The time update propagates the mean through the model's step (a discrete ``f``, or a
    continuous one discretised by ``method`` over ``dt``: ``"rk4"`` by default) and the
    covariance with its Jacobian at :math:`\hat x^+` (module docstring).

    Parameters
    ----------
    model : NonlinearSystem
    Q_w, R_v, C, D : as for :class:`KalmanFilter`
    dt : float, optional
        Sampling time of a continuous model (required there).
    p : array_like, optional
        Parameter values the filter assumes (required when the model has parameters).
    method : {"rk4", "zoh", "euler"}
    substeps : int
        RK4 sub-steps per sampling time.
    x0, P0 : array_like, optional
        Initial prior (default 0 and I).
    """

    def __init__(
        self,
        model: NonlinearSystem,
        Q_w: Any,
        R_v: Any,
        C: Any,
        D: Any = None,
        *,
        dt: Any = None,
        p: Any = None,
        method: str = "rk4",
        substeps: int = 1,
        x0: Any = None,
        P0: Any = None,
    ) -> None:
        if not isinstance(model, NonlinearSystem):
            raise ValidationError(f"model must be a NonlinearSystem, got {type(model).__name__}")
        check_choice("method", method, LINEARIZATION_METHODS)
        self.model = model
        self.nx, self.nu = model.nx, model.nu
        self.dt = model.step_length(dt)
        self.p = model.parameters_of(p)
        self.method = method
        self.substeps = positive_int("substeps", substeps)
        self._setup_output(Q_w, R_v, C, D, x0, P0)

    def predict(self, u: Any) -> np.ndarray:
        """Time update with the applied input ``u``; returns the new prior x̂⁻.

        Parameters
        ----------
        u : array_like (nu,)
            The input applied over the step.
        """
        u = checked_vector("u", u, self.nu)
        lin = self.model.linearize(
            self.x_estimate, u, self.p, dt=self.dt if self.model.is_continuous else None,
            method=self.method, substeps=self.substeps,
        )  # fmt: skip
        self.x_prior = lin.A @ self.x_estimate + lin.B @ u + (0.0 if lin.c is None else lin.c)
        self.P_prior = lin.A @ self.P @ lin.A.T + self.Q_w
        return self.x_prior.copy()


@keywords_checked
class LinearMeasurement:
    r"""Measurement :math:`y_k = C x_k + D u + v_k`, with seeded Gaussian noise if asked.

    Callable as ``measurement(x, u, k)``; the noise of step ``k`` depends on ``(seed, k)``
    only.

    Parameters
    ----------
    C : array_like (ny, nx)
    D : array_like (ny, nu), optional
    noise : array_like, optional
        Standard deviations (ny,) or covariance (ny, ny) of :math:`v_k`.
    seed : int
    """

    def __init__(self, C: Any, D: Any = None, *, noise: Any = None, seed: int = 0) -> None:
        self.C = check_finite("C", as_array("C", C))
        if self.C.ndim == 1:
            self.C = self.C[None, :]
        if self.C.ndim != 2:
            raise ShapeError(f"C must have shape (ny, nx), got {np.shape(C)}")
        ny = self.C.shape[0]
        self.D = None
        if D is not None:
            self.D = check_finite("D", as_array("D", D))
            self.D = self.D.reshape(1, -1) if self.D.ndim == 1 and ny == 1 else self.D
            if self.D.ndim != 2 or self.D.shape[0] != ny:
                raise ShapeError(f"D must have shape ({ny}, nu), got {np.shape(D)}")
        self.noise = None
        if noise is not None:
            noise = check_finite("noise", as_array("noise", noise))
            if noise.ndim == 2:
                noise = covariance_matrix("noise", noise, ny, definite=False)
            elif np.any(noise < 0):
                raise ValidationError("noise standard deviations must be >= 0")
            self.noise = noise
        self.seed = positive_int("seed", seed, minimum=0)

    def __call__(self, x: Any, u: Any = None, k: int = 0) -> np.ndarray:
        """Return :math:`y_k`."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.C.shape[1],):
            raise ShapeError(
                f"the measurement takes x of shape ({self.C.shape[1]},), got {x.shape}"
            )
        y = self.C @ x
        if self.D is not None and u is not None:
            u = np.asarray(u, dtype=float).reshape(-1)
            if u.shape != (self.D.shape[1],):
                raise ShapeError(
                    f"the measurement takes u of shape ({self.D.shape[1]},), got {u.shape}"
                )
            y = y + self.D @ u
        if self.noise is None:
            return y
        rng = np.random.default_rng([self.seed, int(k)])
        if self.noise.ndim == 2:
            return y + rng.multivariate_normal(np.zeros(y.size), self.noise)
        return y + rng.standard_normal(y.size) * np.broadcast_to(self.noise, y.shape)


def measurement_function(measurement: Any) -> Any:
    """Return ``measurement`` as ``m(x, u, k)``: a callable of (x), (x, k) or (x, u, k)."""
    if not callable(measurement):
        raise ValidationError(
            f"measurement must be callable measurement(x, u, k), got {type(measurement).__name__}"
        )
    try:
        params = inspect.signature(measurement).parameters.values()
        n = sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)
        var = any(p.kind == p.VAR_POSITIONAL for p in params)
    except (TypeError, ValueError):  # builtins without a signature: assume the full form
        n, var = 3, False
    if var or n >= 3:
        return measurement
    if n == 2:
        return lambda x, u, k: measurement(x, k)
    return lambda x, u, k: measurement(x)
