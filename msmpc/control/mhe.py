r"""Moving horizon estimation: the last N steps' measurements fitted by a bounded least-squares.

Model, measurement and noises as in :mod:`msmpc.control.estimation`, with parameters
:math:`\theta` of the model estimated too (constant over the window):

.. math::
    x_{k+1} = F(x_k, u_k, \theta) + w_k, \qquad y_k = C x_k + D u_k + v_k .

At time T the window holds the states :math:`x_s..x_T` with :math:`s = \max(0, T - N)`
(``horizon`` = N intervals), and the estimate minimises

.. math::
    \tfrac12 \lVert (x_s, \theta) - (\bar x_s, \bar\theta) \rVert^2_{\bar P^{-1}}
    + \tfrac12 \sum_{k=s}^{T-1} \lVert w_k \rVert^2_{Q_w^{-1}}
    + \tfrac12 \sum_{k \in \mathcal K} \lVert y_k - C x_k - D u_k \rVert^2_{R_v^{-1}}

over :math:`x_s`, the process noises and :math:`\theta`, subject to the dynamics and the bounds
on the states, the process noises and the parameters.  ``Q_w=None`` means no process noise
(the window's states follow the model exactly, as in do-mpc's MHE without process noise).
The returned estimate is :math:`\hat x_T`.

Arrival cost (``arrival``):

* ``"filter"`` (default) — :math:`(\bar x_s, \bar\theta, \bar P)` is the Kalman filter's
  prior at s (before :math:`y_s`), run N steps behind on the same data (an extended filter
  for a nonlinear model, with :math:`\theta` a constant state), and
  :math:`\mathcal K = \{s, .., T\}`.  For a linear model without active bounds the estimate
  is then the Kalman filter's :math:`\hat x^+_T` exactly, and the batch weighted
  least-squares estimate while T ≤ N;
* ``"fixed"`` — do-mpc's arrival cost: :math:`\bar P` fixed (``P0`` and ``P_p``), the prior
  the previous window's estimate of :math:`x_s` and :math:`\theta` (the initial ones while
  s = 0), and :math:`\mathcal K = \{s+1, .., T\}`: as do-mpc, no measurement of the window's
  first state (the prior's estimate used it already).  do-mpc's weights map as
  :math:`R_v = P_v^{-1}`, :math:`\bar P = P_x^{-1}`, :math:`P_p^{-1}` (its cost has no ½;
  the minimiser is the same).

Solution.  Whitening :math:`(x_s, \theta) = (\bar x_s, \bar\theta) + L_P \xi` and
:math:`w_k = L_w \omega_k` (:math:`\bar P = L_P L_P^\top`, :math:`Q_w = L_w L_w^\top`) makes
the cost :math:`\tfrac12\lVert\nu\rVert^2 + \tfrac12\sum\lVert R_v^{-1/2}(C x_k(\nu) - d_k)
\rVert^2` of :math:`\nu = (\xi, \omega)`, with the states affine in :math:`\nu` by the
(linearised) dynamics: a dense QP of :math:`n_x + n_\theta + N\,\mathrm{rank}(Q_w)`
variables, solved in closed form without bounds and by DAQP (PIQP if DAQP's answer does not
certify) with them, and certified by its KKT conditions.  A nonlinear model is linearised
along the window's trajectory (Gauss-Newton: ``iterations`` QPs, each re-linearised at the
last estimate rolled out through the model, fewer once the step is below ``tol``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from .._validation import as_array, check_choice, check_finite, keywords_checked, positive_int
from ..errors import ShapeError, SolverError, ValidationError
from ..model.nonlinear import LINEARIZATION_METHODS, NonlinearSystem
from ..model.systems import DiscreteSystem
from .estimation import checked_vector, covariance_matrix

__all__ = ["ARRIVAL_COSTS", "KKT_TOL", "MHERecord", "MovingHorizonEstimator"]

#: Arrival costs of :class:`MovingHorizonEstimator`.
ARRIVAL_COSTS = ("filter", "fixed")
#: Relative KKT residuals an estimate's QP must meet (stationarity, feasibility,
#: complementarity, each relative to the sizes of its terms).
KKT_TOL = 1e-7


@dataclass(frozen=True)
class MHERecord:
    """What one estimate did.

    Attributes
    ----------
    time : int
        T, the index of the last measurement.
    window : int
        Intervals in the window (N once full).
    qp_solves : int
        QPs solved (Gauss-Newton iterations of a nonlinear model).
    converged : bool
        Whether the last step was below ``tol`` (always True for a linear model).
    active : int
        Bounds active at the estimate.
    """

    time: int
    window: int
    qp_solves: int
    converged: bool
    active: int


def _factor(name: str, cov: np.ndarray) -> np.ndarray:
    """``L`` with ``cov = L L^T``, its columns the eigen-directions with positive variance."""
    eig, vec = np.linalg.eigh(cov)
    keep = eig > 1e-12 * max(1.0, float(eig.max(initial=0.0)))
    if not keep.any():
        raise ValidationError(f"{name} is zero: no direction to estimate")
    return vec[:, keep] * np.sqrt(eig[keep])


def _bound(name: str, value: Any, n: int, fill: float) -> np.ndarray:
    if value is None:
        return np.full(n, fill)
    arr = as_array(name, value)
    if np.any(np.isnan(arr)):
        raise ValidationError(f"{name} contains NaN")
    arr = np.broadcast_to(arr, (n,)) if arr.ndim == 0 else arr.reshape(-1)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must be a scalar or have shape ({n},), got {np.shape(value)}")
    return np.array(arr, dtype=float)


class _StepModel:
    """The window's dynamics: the map value and Jacobians in x and θ at a point, u held."""

    def __init__(self, model, estimate, p, dt, method, substeps) -> None:
        self.linear = isinstance(model, DiscreteSystem)
        if self.linear:
            if estimate:
                raise ValidationError("parameters are estimated for a NonlinearSystem only")
            if model.uses_next_control:
                raise ValidationError("MovingHorizonEstimator needs a causal (zoh) system")
            self.system, self.n_theta = model, 0
            return
        if not isinstance(model, NonlinearSystem):
            raise ValidationError(
                f"model must be a DiscreteSystem or a NonlinearSystem, got {type(model).__name__}"
            )
        check_choice("method", method, LINEARIZATION_METHODS)
        idx = [positive_int("estimate", i, minimum=0) for i in (estimate or ())]
        if len(set(idx)) != len(idx) or any(i >= model.n_params for i in idx):
            raise ValidationError(
                f"estimate must list distinct parameter indices in [0, {model.n_params}), "
                f"got {list(estimate or ())}"
            )
        self.n_theta, self.nu = len(idx), model.nu
        full = model.parameters_of(p) if model.n_params else None
        rest = [i for i in range(model.n_params) if i not in idx]
        self.theta0 = None if full is None else full[idx]
        self.p_rest = None if full is None or not rest else full[rest]
        self.augmented = _augmented(model, idx, rest)
        self.options = dict(dt=dt if model.is_continuous else None, method=method,
                            substeps=substeps)  # fmt: skip

    def along(self, xs: np.ndarray, us: np.ndarray, theta: np.ndarray):
        """:meth:`at` at every row of ``xs``, ``us`` at once: arrays with a leading axis."""
        m, nx = xs.shape
        if m == 0:
            nu = us.shape[1]
            return np.zeros((0, nx)), np.zeros((0, nx, nx)), np.zeros((0, nx, theta.size)), \
                np.zeros((0, nx, nu))  # fmt: skip
        if self.linear:
            s = self.system
            values = xs @ s.A.T + us @ s.B.T + (0.0 if s.c is None else s.c)
            rep = np.broadcast_to
            return (
                values,
                rep(s.A, (m, *s.A.shape)),
                np.zeros((m, s.nx, 0)),
                rep(s.B, (m, *s.B.shape)),
            )
        W = np.hstack([us, np.broadcast_to(theta, (len(xs), theta.size))])
        P = (
            None
            if self.p_rest is None
            else np.broadcast_to(self.p_rest, (len(xs), self.p_rest.size))
        )
        lins = self.augmented.linearize_many(xs, W, P, **self.options)
        A = np.array([m.A for m in lins])
        B = np.array([m.B for m in lins])
        c = np.array([np.zeros(xs.shape[1]) if m.c is None else m.c for m in lins])
        values = np.einsum("mij,mj->mi", A, xs) + np.einsum("mij,mj->mi", B, W) + c
        return values, A, B[:, :, self.nu :], B[:, :, : self.nu]

    def at(self, x: np.ndarray, u: np.ndarray, theta: np.ndarray):
        """Return ``(F(x, u, θ), ∂F/∂x, ∂F/∂θ, ∂F/∂u)``."""
        if self.linear:
            s = self.system
            return s.step(x, u), s.A, np.zeros((s.nx, 0)), s.B
        lin = self.augmented.linearize(x, np.concatenate([u, theta]), self.p_rest, **self.options)
        value = lin.A @ x + lin.B @ np.concatenate([u, theta])
        if lin.c is not None:
            value = value + lin.c
        return value, lin.A, lin.B[:, self.nu :], lin.B[:, : self.nu]


def _augmented(model: NonlinearSystem, idx: list, rest: list) -> NonlinearSystem:
    """``model`` with the estimated parameters moved into its input (after u)."""
    nu, n_p = model.nu, model.n_params

    def f(x, w, p_rest):
        u, theta = w[:nu], w[nu:]
        dtype = np.result_type(theta, 0.0 if p_rest is None else p_rest)
        p = np.empty((n_p, *np.shape(theta)[1:]), dtype=dtype)
        p[idx] = theta
        if rest:
            p[rest] = p_rest
        return model.f(x, u, p)

    return NonlinearSystem(f, model.nx, nu + len(idx), len(rest), dt=model.dt,
                           differentiation=model.differentiation)  # fmt: skip


@keywords_checked
class MovingHorizonEstimator:
    r"""Moving horizon estimator (module docstring), with the filters' protocol.

    ``correct(y, u)`` → :math:`\hat x_T`, ``predict(u)``, ``update(y, u)``, ``reset()``, and
    ``C``, ``D``, ``nx``, ``nu``: it drops into :func:`~msmpc.experiments.closed_loop` and
    campaigns where a :class:`~msmpc.KalmanFilter` does.

    Parameters
    ----------
    model : DiscreteSystem or NonlinearSystem
        The dynamics :math:`F` (a continuous ``NonlinearSystem`` is discretised by
        ``method`` over ``dt``).
    horizon : int
        N, the intervals of a full window.
    C : array_like (ny, nx)
    R_v : array_like (ny, ny) or (ny,)
        Measurement-noise covariance (positive definite).
    D : array_like (ny, nu), optional
    Q_w : array_like (nx, nx) or (nx,), optional
        Process-noise covariance (PSD); ``None``: the states follow the model exactly.
    dt : float, optional
        Sampling time of a continuous model.
    p : array_like (n_params,), optional
        The model's parameter values; those listed in ``estimate`` are the initial guesses.
    method : {"collocation", "rk4", "zoh", "euler"}
        Discretisation of a continuous model (``"collocation"`` is do-mpc's).
    substeps : int
        RK4 steps or collocation elements per sampling time.
    estimate : sequence of int, optional
        Indices of the model's parameters to estimate (constant over the window).
    x0, P0 : array_like, optional
        Prior mean and covariance of :math:`x_0` (default 0 and I); with
        ``arrival="fixed"`` ``P0`` is the arrival covariance throughout.
    P_p : array_like (n_est, n_est) or (n_est,), optional
        Prior covariance of the estimated parameters (default I).
    arrival : {"filter", "fixed"}
    x_min, x_max, w_min, w_max, p_min, p_max : float or array_like, optional
        Bounds on every window state, every process noise and the estimated parameters.
    R_u : array_like (nu, nu) or (nu,), optional
        Covariance of the noise on the *measured* inputs (do-mpc's input measurements): the
        window's inputs :math:`u_k = \tilde u_k + e_k` are estimated too, with
        :math:`\tfrac12\lVert e_k\rVert^2_{R_u^{-1}}` in the cost; ``None``: the inputs
        given to :meth:`predict` are exact.
    u_min, u_max : float or array_like (nu,), optional
        Bounds on the estimated inputs (with ``R_u``).
    iterations : int
        Gauss-Newton QPs per estimate of a nonlinear model (a linear model needs one).
    tol : float
        Gauss-Newton stops once the whitened step is below ``tol``.
    """

    def __init__(
        self,
        model: Any,
        horizon: int,
        C: Any,
        R_v: Any,
        D: Any = None,
        *,
        Q_w: Any = None,
        dt: Any = None,
        p: Any = None,
        method: str = "collocation",
        substeps: int = 1,
        estimate: Any = None,
        x0: Any = None,
        P0: Any = None,
        P_p: Any = None,
        arrival: str = "filter",
        x_min: Any = None,
        x_max: Any = None,
        w_min: Any = None,
        w_max: Any = None,
        p_min: Any = None,
        p_max: Any = None,
        R_u: Any = None,
        u_min: Any = None,
        u_max: Any = None,
        iterations: int = 1,
        tol: float = 1e-8,
    ) -> None:
        self.step_model = _StepModel(model, estimate, p, dt, method, substeps)
        self.model, self.nx, self.nu = model, model.nx, model.nu
        self.horizon = positive_int("horizon", horizon)
        check_choice("arrival", arrival, ARRIVAL_COSTS)
        self.arrival = arrival
        self._setup_output(C, D, R_v, Q_w)
        self.R_u = None if R_u is None else covariance_matrix("R_u", R_u, self.nu, definite=True)
        self._Lu = None if self.R_u is None else np.linalg.cholesky(self.R_u)
        self._setup_prior(x0, P0, P_p)
        n_t = self.step_model.n_theta
        nx, nu = self.nx, self.nu
        self.bounds = {
            "x": (_bound("x_min", x_min, nx, -np.inf), _bound("x_max", x_max, nx, np.inf)),
            "w": (_bound("w_min", w_min, nx, -np.inf), _bound("w_max", w_max, nx, np.inf)),
            "p": (_bound("p_min", p_min, n_t, -np.inf), _bound("p_max", p_max, n_t, np.inf)),
            "u": (_bound("u_min", u_min, nu, -np.inf), _bound("u_max", u_max, nu, np.inf)),
        }
        if self._Lw is None and np.isfinite(np.concatenate(self.bounds["w"])).any():
            raise ValidationError("w_min/w_max bound the process noise: give Q_w as well")
        if self._Lu is None and np.isfinite(np.concatenate(self.bounds["u"])).any():
            raise ValidationError("u_min/u_max bound the estimated inputs: give R_u as well")
        self.iterations = 1 if self.step_model.linear else positive_int("iterations", iterations)
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 < tol < 1:
            raise ValidationError(f"tol must be a number in (0, 1), got {tol!r}")
        self.tol = float(tol)
        self.reset()

    def _setup_output(self, C, D, R_v, Q_w) -> None:
        nx, nu = self.nx, self.nu
        C = check_finite("C", as_array("C", C))
        C = C[None, :] if C.ndim == 1 else C
        if C.ndim != 2 or C.shape[1] != nx or C.shape[0] == 0:
            raise ShapeError(f"C must have shape (ny, {nx}), got {np.shape(C)}")
        ny = C.shape[0]
        self.C = C
        self.D = np.zeros((ny, nu)) if D is None else check_finite("D", as_array("D", D))
        if self.D.shape != (ny, nu):
            raise ShapeError(f"D must have shape ({ny}, {nu}), got {self.D.shape}")
        self.R_v = covariance_matrix("R_v", R_v, ny, definite=True)
        self._W = scipy.linalg.inv(np.linalg.cholesky(self.R_v))  # whitens y - C x - D u
        self.Q_w = None if Q_w is None else covariance_matrix("Q_w", Q_w, nx, definite=False)
        self._Lw = None if self.Q_w is None else _factor("Q_w", self.Q_w)

    def _setup_prior(self, x0, P0, P_p) -> None:
        nx, n_t = self.nx, self.step_model.n_theta
        x0 = np.zeros(nx) if x0 is None else check_finite("x0", as_array("x0", x0)).reshape(-1)
        if x0.shape != (nx,):
            raise ShapeError(f"x0 must have shape ({nx},), got {x0.shape}")
        P0 = np.eye(nx) if P0 is None else covariance_matrix("P0", P0, nx, definite=True)
        theta0 = np.zeros(0) if n_t == 0 else self.step_model.theta0
        if n_t and theta0 is None:
            raise ValidationError("pass p=: the initial guesses of the estimated parameters")
        Pp = np.eye(n_t) if P_p is None else covariance_matrix("P_p", P_p, n_t, definite=True)
        self._z0 = np.concatenate([x0, theta0])
        self._P0 = scipy.linalg.block_diag(P0, Pp)

    @property
    def ny(self) -> int:
        """Number of measured outputs."""
        return self.C.shape[0]

    def reset(self) -> None:
        """Back to the prior: no measurements, the window at 0."""
        self._y: list[np.ndarray] = []
        self._u_meas: list[np.ndarray | None] = []
        self._u: list[np.ndarray] = []
        self._start = 0
        self._arrival_mean, self._arrival_cov = self._z0.copy(), self._P0.copy()
        self._window: np.ndarray | None = None  # estimates of x_s..x_T of the last solve
        self.theta_estimate = self._z0[self.nx :].copy()
        self.x_estimate = self._z0[: self.nx].copy()
        self.x_prior = self.x_estimate.copy()
        self.input_estimates = np.zeros((0, self.nu))
        self.records: list[MHERecord] = []

    # the estimator protocol ------------------------------------------------------------
    def correct(self, y: Any, u: Any = None) -> np.ndarray:
        r"""Add the measurement ``y`` (taken while ``u`` was applied); return :math:`\hat x_T`.

        Parameters
        ----------
        y : array_like (ny,)
            The measurement of the newest state.
        u : array_like (nu,), optional
            The input held when ``y`` was taken (its ``D u`` term; none when omitted).
        """
        if len(self._u) != len(self._y):
            raise ValidationError(
                "call predict(u) with the applied input between two corrections (the window "
                f"has {len(self._y)} measurements but {len(self._u)} inputs)"
            )
        self._y.append(checked_vector("y", y, self.ny))
        self._u_meas.append(None if u is None else checked_vector("u", u, self.nu))
        T = len(self._y) - 1
        while self._start < max(0, T - self.horizon):
            self._advance()
        self._estimate(T)
        return self.x_estimate.copy()

    def predict(self, u: Any) -> np.ndarray:
        """Record the input applied over the next interval; return the predicted state.

        Parameters
        ----------
        u : array_like (nu,)
            The input applied from the newest measurement to the next.
        """
        if len(self._u) != len(self._y) - 1 and self._y:
            raise ValidationError("call correct(y, u) before each predict(u)")
        u = checked_vector("u", u, self.nu)
        self._u.append(u)
        self.x_prior = self.step_model.at(self.x_estimate, u, self.theta_estimate)[0]
        return self.x_prior.copy()

    def update(self, y: Any, u: Any) -> np.ndarray:
        """:meth:`correct` with ``(y, u)``, then :meth:`predict` with ``u``; returns x̂_T.

        Parameters
        ----------
        y : array_like (ny,)
            The measurement.
        u : array_like (nu,)
            The input, held when ``y`` was taken and applied over the next interval.
        """
        estimate = self.correct(y, u)
        self.predict(u)
        return estimate

    # the window --------------------------------------------------------------------------
    def _advance(self) -> None:
        """Move the window start s → s + 1, and the arrival cost with it."""
        s = self._start
        if self.arrival == "fixed":
            assert self._window is not None  # the window slides after a solve
            self._arrival_mean = np.concatenate([self._window[1], self.theta_estimate])
        else:
            self._arrival_mean, self._arrival_cov = self._filter_step(s)
        self._start = s + 1
        if self._window is not None:
            self._window = self._window[1:]

    def _filter_step(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Return the Kalman filter's prior at s + 1 from that at s (correct with y_s, predict)."""
        z, P, nx = self._arrival_mean, self._arrival_cov, self.nx
        Ca = np.hstack([self.C, np.zeros((self.ny, z.size - nx))])
        innovation = self._y[s] - Ca @ z
        if self._u_meas[s] is not None:
            innovation = innovation - self.D @ self._u_meas[s]
        S = Ca @ P @ Ca.T + self.R_v
        L = scipy.linalg.solve(S, Ca @ P, assume_a="pos").T
        z = z + L @ innovation
        M = np.eye(z.size) - L @ Ca
        P = M @ P @ M.T + L @ self.R_v @ L.T
        value, A, Bt, _ = self.step_model.at(z[:nx], self._u[s], z[nx:])
        Aa = np.block([[A, Bt], [np.zeros((z.size - nx, nx)), np.eye(z.size - nx)]])
        Qa = np.zeros_like(P)
        if self.Q_w is not None:
            Qa[:nx, :nx] = self.Q_w
        return np.concatenate([value, z[nx:]]), Aa @ P @ Aa.T + Qa

    def _measured(self, T: int) -> list[int]:
        """Return the measurement times in the window (module docstring)."""
        s = self._start
        first = s + 1 if self.arrival == "fixed" else s
        return list(range(first, T + 1))

    def _estimate(self, T: int) -> None:
        """Gauss-Newton on the window: linearise along the guess, solve the QP, roll out."""
        s = self._start
        traj, theta = self._guess(T)
        inputs = np.array(self._u[s:T]).reshape(T - s, self.nu)
        converged, solves, active = self.step_model.linear, 0, 0
        for _ in range(self.iterations):
            H, f, G, h = self._condensed(traj, inputs, theta, s, T)
            nu_vec, active = _certified_qp(H, f, G, h)
            solves += 1
            new_traj, new_theta, new_inputs = self._linearised_plan(nu_vec, s, T)
            change = max(_relative_change(new_traj, traj), _relative_change(new_theta, theta))
            traj, theta, inputs = new_traj, new_theta, new_inputs
            if change <= self.tol:
                converged = True
                break
        self._window, self.theta_estimate, self.x_estimate = traj, theta, traj[-1].copy()
        self.input_estimates = inputs
        self.records.append(MHERecord(T, T - s, solves, converged, active))

    def _guess(self, T: int) -> tuple[np.ndarray, np.ndarray]:
        """Return the last window extended by the prediction, or a rollout of the prior."""
        s, nx = self._start, self.nx
        if self._window is not None and len(self._window) == T - s:
            return np.vstack([self._window, self.x_prior]), self.theta_estimate.copy()
        z = self._arrival_mean
        inputs = np.array(self._u[s:T]).reshape(T - s, self.nu)
        return self._rollout(z[:nx], z[nx:], None, inputs), z[nx:].copy()

    def _rollout(self, x_s, theta, noises, inputs) -> np.ndarray:
        traj = [np.asarray(x_s, dtype=float)]
        for j in range(len(inputs)):
            nxt = self.step_model.at(traj[-1], inputs[j], theta)[0]
            traj.append(nxt if noises is None else nxt + noises[j])
        return np.array(traj)

    def _layout(self, M: int) -> tuple[int, int, int]:
        """``(na, r, n_v)``: arrival block, process-noise rank, variables (ξ, ω, ε)."""
        na, r = self._arrival_mean.size, 0 if self._Lw is None else self._Lw.shape[1]
        n_e = 0 if self._Lu is None else self.nu
        return na, r, na + M * (r + n_e)

    def _unwhitened(self, nu_vec: np.ndarray, s: int, T: int):
        """``(x_s, θ, w, u)`` of the whitened solution (module docstring)."""
        nx, M = self.nx, T - s
        na, r, _ = self._layout(M)
        z = self._arrival_mean + np.linalg.cholesky(self._arrival_cov) @ nu_vec[:na]
        noises = None if self._Lw is None else nu_vec[na : na + M * r].reshape(M, r) @ self._Lw.T
        inputs = np.array(self._u[s:T]).reshape(M, self.nu)
        if self._Lu is not None:
            inputs = inputs + nu_vec[na + M * r :].reshape(M, self.nu) @ self._Lu.T
        return z[:nx], z[nx:], noises, inputs

    def _condensed(self, traj, inputs, theta, s: int, T: int):
        """Return the window's QP in the whitened variables: ``(H, f, G, h)``."""
        nx, M = self.nx, T - s
        na, r, n_v = self._layout(M)
        LP = np.linalg.cholesky(self._arrival_cov)
        S, o = np.zeros((M + 1, nx, n_v)), np.zeros((M + 1, nx))
        S[0, :, :na], o[0] = LP[:nx], self._arrival_mean[:nx]
        Th = np.zeros((na - nx, n_v))
        Th[:, :na] = LP[nx:]
        theta_bar = self._arrival_mean[nx:]
        values, As, Bts, Bus = self.step_model.along(traj[:-1], inputs, theta)
        for j in range(M):
            value, A, Bt, Bu = values[j], As[j], Bts[j], Bus[j]
            S[j + 1] = A @ S[j] + Bt @ Th + Bu @ self._input_block(j, M, n_v)
            if r:
                S[j + 1, :, na + j * r : na + (j + 1) * r] += self._Lw
            shift = Bu @ (self._u[s + j] - inputs[j])
            o[j + 1] = value + A @ (o[j] - traj[j]) + Bt @ (theta_bar - theta) + shift
        J, d = self._residuals(S, o, s, T)
        H = np.eye(n_v) + J.T @ J
        G, h = self._constraints(S, o, Th, theta_bar, s, T)
        self._affine = (S, o, Th, theta_bar)  # the states and θ as affine maps of ν
        return H, -J.T @ d, G, h

    def _linearised_plan(self, nu_vec: np.ndarray, s: int, T: int):
        """Return the window's states, θ and inputs at ν by the linearised dynamics.

        Gauss-Newton's next linearisation points (multiple-shooting style): at a fixed
        point each state is the step map of the previous one, so no rollout is needed.
        """
        S, o, Th, theta_bar = self._affine
        inputs = self._unwhitened(nu_vec, s, T)[3]
        return S @ nu_vec + o, Th @ nu_vec + theta_bar, inputs

    def _input_block(self, j: int, M: int, n_v: int) -> np.ndarray:
        """``∂u_j/∂ν`` (nu, n_v): ``L_u`` at ε_j with measured inputs, else zero."""
        out = np.zeros((self.nu, n_v))
        if self._Lu is not None:
            na, r, _ = self._layout(M)
            start = na + M * r + j * self.nu
            out[:, start : start + self.nu] = self._Lu
        return out

    def _residuals(self, S, o, s: int, T: int):
        rows, rhs = [], []
        for k in self._measured(T):
            target = self._y[k] - self.C @ o[k - s]
            if self._u_meas[k] is not None:
                target = target - self.D @ self._u_meas[k]
            rows.append(self._W @ self.C @ S[k - s])
            rhs.append(self._W @ target)
        if not rows:  # "fixed" at T = 0: the prior alone
            return np.zeros((0, S.shape[2])), np.zeros(0)
        return np.vstack(rows), np.concatenate(rhs)

    def _constraints(self, S, o, Th, theta_bar, s: int, T: int):
        """Finite bounds as rows ``G ν ≤ h``."""
        M, n_v = T - s, S.shape[2]
        na, r, _ = self._layout(M)
        blocks: list[tuple[np.ndarray, np.ndarray]] = []
        x_lo, x_up = self.bounds["x"]
        for j in range(M + 1):
            blocks += _box_rows(S[j], o[j], x_lo, x_up)
        blocks += _box_rows(Th, theta_bar, *self.bounds["p"])
        for j in range(M if r else 0):
            Wj = np.zeros((self.nx, n_v))
            Wj[:, na + j * r : na + (j + 1) * r] = self._Lw
            blocks += _box_rows(Wj, np.zeros(self.nx), *self.bounds["w"])
        for j in range(M if self._Lu is not None else 0):
            blocks += _box_rows(self._input_block(j, M, n_v), self._u[s + j], *self.bounds["u"])
        if not blocks:
            return np.zeros((0, n_v)), np.zeros(0)
        return np.vstack([g for g, _ in blocks]), np.concatenate([v for _, v in blocks])


def _box_rows(M: np.ndarray, offset: np.ndarray, lo: np.ndarray, up: np.ndarray) -> list:
    """Rows of ``lo <= M ν + offset <= up`` for the finite sides."""
    out = []
    top, bottom = np.isfinite(up), np.isfinite(lo)
    if top.any():
        out.append((M[top], up[top] - offset[top]))
    if bottom.any():
        out.append((-M[bottom], offset[bottom] - lo[bottom]))
    return out


def _relative_change(new: np.ndarray, old: np.ndarray) -> float:
    if new.size == 0:
        return 0.0
    return float(np.max(np.abs(new - old) / (1.0 + np.abs(old))))


def _certified_qp(H, f, G, h) -> tuple[np.ndarray, int]:
    r"""Solve ``min ½ν'Hν + f'ν, Gν ≤ h`` and check its KKT conditions; (ν, active rows).

    Solved and certified in Jacobi-balanced variables :math:`\nu = d \odot \mu`,
    :math:`d_i = H_{ii}^{-1/2}`, with unit-norm constraint rows (an equivalent QP: estimated
    parameters make :math:`H` span many decades).
    """
    d = 1.0 / np.sqrt(np.diag(H))
    Hs, fs = d[:, None] * H * d[None, :], d * f
    if not G.shape[0]:
        return d * scipy.linalg.cho_solve(scipy.linalg.cho_factor(Hs), -fs), 0
    Gs = G * d[None, :]
    norms = np.abs(Gs).max(axis=1)
    if np.any((norms == 0) & (h < 0)):
        raise SolverError("the window's bounds are empty", status="infeasible", solver="mhe")
    keep = norms > 0  # a zero row holds whatever ν is
    Gs, hs = Gs[keep] / norms[keep, None], h[keep] / norms[keep]
    if not Gs.shape[0]:
        return d * scipy.linalg.cho_solve(scipy.linalg.cho_factor(Hs), -fs), 0
    import qpsolvers

    tried = []
    for solver in ("daqp", "piqp", "clarabel"):
        if solver not in qpsolvers.available_solvers:
            continue
        sparse = solver == "clarabel"  # it takes CSC matrices only
        P_, G_ = (sp.csc_matrix(Hs), sp.csc_matrix(Gs)) if sparse else (Hs, Gs)
        sol = qpsolvers.solve_problem(qpsolvers.Problem(P_, fs, G_, hs), solver=solver)
        if sol.found and sol.x is not None and sol.z is not None:
            worst = _kkt_worst(Hs, fs, Gs, hs, sol.x, sol.z)
            if worst <= KKT_TOL:
                slack = hs - Gs @ sol.x
                return d * sol.x, int(np.sum(slack <= KKT_TOL * (1.0 + np.abs(hs))))
            tried.append(f"{solver}: KKT residual {worst:.1e}")
        else:
            tried.append(f"{solver}: not solved")
    raise SolverError(
        "the moving-horizon QP was not solved to its KKT conditions (" + "; ".join(tried)
        + "): check that the bounds admit the measurements", status="failed", solver="mhe",
    )  # fmt: skip


def _kkt_worst(H, f, G, h, v, lam) -> float:
    """Return the largest relative KKT residual (stationarity, feasibility, complementarity)."""
    Hv, Gl = H @ v, G.T @ lam
    stat = np.max(np.abs(Hv + f + Gl)) / max(np.max(np.abs(Hv)), np.max(np.abs(f)),
                                             np.max(np.abs(Gl)), 1e-300)  # fmt: skip
    size = np.abs(G) @ np.abs(v) + np.abs(h) + 1e-300
    slack = (h - G @ v) / size
    scale = max(float(np.max(np.abs(lam))), 1e-300)
    comp = np.max(np.minimum(np.maximum(slack, 0.0), np.maximum(lam, 0.0) / scale))
    return float(max(stat, np.max(-slack), np.max(-lam) / scale, comp))
