r"""Offset-free tracking: disturbance-augmented estimation, target calculation, robust MPC.

The nominal model is augmented with an integrating disturbance :math:`d` (Pannocchia &
Rawlings 2003; Maeder, Borrelli & Morari 2009):

.. math::
    x^+ = A x + B u + c + B_d d, \quad d^+ = d, \quad y = C x + C_d d,

with ``kind="input"`` (:math:`B_d = B`, :math:`C_d = 0`, :math:`n_d = n_u`) or
``kind="output"`` (:math:`B_d = 0`, :math:`C_d = I`, :math:`n_d = n_y`), or given
:math:`(B_d, C_d)`.  It is detectable iff :math:`(A, C)` is and
:math:`\operatorname{rank}\left[\begin{smallmatrix} I - A & -B_d \\ C & C_d
\end{smallmatrix}\right] = n_x + n_d`, which is checked.

At every step a Kalman filter of the augmented model gives :math:`(\hat x, \hat d)`, the
*target calculation* solves the small QP

.. math::
    \min_{x_s, u_s}\ \tfrac12 \|C x_s + C_d \hat d - r\|^2 + \tfrac{\epsilon}2 \|u_s -
    u_{ref}\|^2 + \tfrac{\epsilon}2\|x_s\|^2
    \ \text{s.t.}\ (I - A) x_s - (B + B^{+}) u_s = c + B_d \hat d,\ u_{min} \le u_s \le
    u_{max}

(solved first with :math:`C x_s + C_d \hat d = r` as an equality, :math:`u_s` nearest
:math:`u_{ref}`: exact tracking whenever the reference is reachable; otherwise the QP above,
the closest reachable output within the bounds),
and the multi-stage MPC tracks :math:`(x_s, u_s)` with, for each scenario :math:`s`, the
dynamics offset :math:`\delta^s = x_s - A^s x_s - (B^s + B^{+,s}) u_s - c^s`: the target is a
steady state of *every* scenario's prediction model (for the nominal one :math:`\delta = B_d
\hat d`), so when the loop settles the plan is :math:`u_s` and the output equals the
reference — whether the true plant sits at a scenario or between them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import as_array, check_choice, check_finite, keywords_checked, one_of
from ..errors import InfeasibleError, ShapeError, ValidationError
from ..model.systems import DiscreteSystem
from ..problem.multistage import MultiStageProblem
from .estimation import KalmanFilter, LinearMeasurement, covariance_matrix
from .mhe import MovingHorizonEstimator
from .mpc import MPC

__all__ = [
    "DISTURBANCE_KINDS",
    "DisturbanceModel",
    "OffsetFreeMPC",
    "disturbance_model",
    "steady_state_target",
]

#: Built-in disturbance models of :func:`disturbance_model`.
DISTURBANCE_KINDS = ("input", "output")
#: Weight of the regularising terms of the target calculation (relative to the output term).
TARGET_REGULARIZATION = 1e-8


@dataclass(frozen=True, eq=False)
class DisturbanceModel:
    r"""A nominal model with an integrating disturbance (see the module docstring).

    Attributes
    ----------
    system : DiscreteSystem
        The nominal model (nx states).
    C : ndarray (ny, nx)
    Bd : ndarray (nx, nd)
    Cd : ndarray (ny, nd)
    augmented : DiscreteSystem
        State :math:`(x, d)`, nx + nd.
    C_augmented : ndarray (ny, nx + nd)
        :math:`[C\ C_d]`.
    """

    system: DiscreteSystem
    C: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    augmented: DiscreteSystem
    C_augmented: np.ndarray

    @property
    def nd(self) -> int:
        """Number of disturbance states."""
        return self.Bd.shape[1]


def disturbance_model(
    system: DiscreteSystem, C: Any, *, kind: str = "input", Bd: Any = None, Cd: Any = None
) -> DisturbanceModel:
    """Augment ``system`` with an integrating disturbance; raise if it is not detectable."""
    if not isinstance(system, DiscreteSystem) or system.uses_next_control:
        raise ValidationError("system must be a causal (zoh/euler) DiscreteSystem")
    nx, nu = system.nx, system.nu
    C = check_finite("C", as_array("C", C))
    C = C[None, :] if C.ndim == 1 else C
    if C.ndim != 2 or C.shape[1] != nx:
        raise ShapeError(f"C must have shape (ny, {nx}), got {C.shape}")
    ny = C.shape[0]
    if Bd is None and Cd is None:
        check_choice("kind", kind, DISTURBANCE_KINDS)
        Bd, Cd = (system.B, np.zeros((ny, nu))) if kind == "input" else (
            np.zeros((nx, ny)), np.eye(ny)
        )  # fmt: skip
    elif Bd is None or Cd is None:
        raise ValidationError("give both Bd and Cd, or neither (then kind= chooses)")
    Bd = check_finite("Bd", as_array("Bd", Bd))
    Cd = check_finite("Cd", as_array("Cd", Cd))
    Bd = Bd[:, None] if Bd.ndim == 1 else Bd
    Cd = Cd[:, None] if Cd.ndim == 1 else Cd
    if Bd.ndim != 2 or Bd.shape[0] != nx:
        raise ShapeError(f"Bd must have shape ({nx}, nd), got {Bd.shape}")
    if Cd.ndim != 2 or Cd.shape[0] != ny:
        raise ShapeError(f"Cd must have shape ({ny}, nd), got {Cd.shape}")
    if Bd.shape[1] != Cd.shape[1]:
        raise ShapeError(f"Bd {Bd.shape} and Cd {Cd.shape} must have the same columns nd")
    nd = Bd.shape[1]
    test = np.block([[np.eye(nx) - system.A, -Bd], [C, Cd]])
    if np.linalg.matrix_rank(test) < nx + nd:
        raise ValidationError(
            f"the {kind if Bd is None else 'given'} disturbance model is not detectable: "
            f"rank [[I - A, -Bd], [C, Cd]] < nx + nd = {nx + nd} (use nd <= ny disturbances "
            "that the outputs can tell apart; an output disturbance needs A without "
            "integrators)"
        )
    A_aug = np.block([[system.A, Bd], [np.zeros((nd, nx)), np.eye(nd)]])
    B_aug = np.vstack([system.B, np.zeros((nd, nu))])
    c_aug = None if system.c is None else np.concatenate([system.c, np.zeros(nd)])
    augmented = DiscreteSystem(A_aug, B_aug, c=c_aug, dt=system.dt, method=system.method)
    return DisturbanceModel(system, C, Bd, Cd, augmented, np.hstack([C, Cd]))


def steady_state_target(
    model: DisturbanceModel,
    reference: Any,
    d: Any,
    *,
    u_min: Any = None,
    u_max: Any = None,
    u_ref: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Return the steady state ``(x_s, u_s)`` of the target calculation (module docstring)."""
    sysm, C, nx, nu = model.system, model.C, model.system.nx, model.system.nu
    r = check_finite("reference", as_array("reference", reference)).reshape(-1)
    if r.shape != (C.shape[0],):
        raise ShapeError(f"reference must have shape ({C.shape[0]},), got {r.shape}")
    d = check_finite("d", as_array("d", d)).reshape(-1)
    if d.shape != (model.nd,):
        raise ShapeError(f"d must have shape ({model.nd},) (the disturbance states), got {d.shape}")
    u_ref = np.zeros(nu) if u_ref is None else check_finite("u_ref", as_array("u_ref", u_ref))
    if u_ref.shape != (nu,):
        raise ShapeError(f"u_ref must have shape ({nu},), got {u_ref.shape}")
    lo = np.full(nu, -np.inf) if u_min is None else np.broadcast_to(u_min, (nu,)).astype(float)
    up = np.full(nu, np.inf) if u_max is None else np.broadcast_to(u_max, (nu,)).astype(float)
    c = np.zeros(nx) if sysm.c is None else sysm.c
    Aeq = np.hstack([np.eye(nx) - sysm.A, -sysm.B])
    beq = c + model.Bd @ d
    target = r - model.Cd @ d
    exact = _exact_target(Aeq, beq, C, target, u_ref, nx)
    if exact is not None and np.all(exact[nx:] >= lo - 1e-9) and np.all(exact[nx:] <= up + 1e-9):
        return exact[:nx], np.clip(exact[nx:], lo, up)
    eps = TARGET_REGULARIZATION * max(1.0, float(np.abs(C).max()) ** 2)
    H = np.zeros((nx + nu, nx + nu))
    H[:nx, :nx] = C.T @ C + eps * np.eye(nx)
    H[nx:, nx:] = eps * np.eye(nu)
    g = np.concatenate([-C.T @ target, -eps * u_ref])
    z = _bounded_qp(H, g, Aeq, beq, lo, up, nx)
    return z[:nx], np.clip(z[nx:], lo, up)


def _exact_target(Aeq, beq, C, target, u_ref, nx):
    r"""Return the steady state meeting ``C x_s = target`` exactly, ``u_s`` nearest ``u_ref``.

    Minimises :math:`\tfrac12\|u_s - u_{ref}\|^2 + \tfrac{\epsilon}2\|x_s\|^2` subject to the
    steady-state and tracking equalities; ``None`` when they are inconsistent (the reference
    cannot be met exactly).
    """
    nu = Aeq.shape[1] - nx
    M = np.vstack([Aeq, np.hstack([C, np.zeros((C.shape[0], nu))])])
    m = np.concatenate([beq, target])
    H = np.diag(np.concatenate([np.full(nx, TARGET_REGULARIZATION), np.ones(nu)]))
    g = np.concatenate([np.zeros(nx), -u_ref])
    z = _equality_qp(H, g, M, m)
    scale = max(1.0, float(np.abs(m).max()))
    return z if np.abs(M @ z - m).max() <= 1e-9 * scale else None


def _equality_qp(H, g, Aeq, beq) -> np.ndarray:
    n, m = H.shape[0], Aeq.shape[0]
    kkt = np.block([[H, Aeq.T], [Aeq, np.zeros((m, m))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([-g, beq]), rcond=None)[0]
    return sol[:n]


def _bounded_qp(H, g, Aeq, beq, lo, up, nx) -> np.ndarray:
    import piqp

    n = H.shape[0]
    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    lb = np.concatenate([np.full(nx, -np.inf), lo])
    ub = np.concatenate([np.full(nx, np.inf), up])
    solver.setup(H, g, Aeq, beq, None, None, None, lb, ub)
    status = solver.solve()
    if status != piqp.PIQP_SOLVED:
        raise InfeasibleError(
            f"target calculation: no steady state within the input bounds ({status})",
            status=str(status), solver="piqp",
        )  # fmt: skip
    return np.asarray(solver.result.x, dtype=float).reshape(n)


@keywords_checked
class OffsetFreeMPC:
    r"""Offset-free multi-stage MPC: augmented Kalman filter, target calculation, MPC.

    Use it as the controller of :func:`~msmpc.experiments.closed_loop` with
    ``estimator=controller.estimator``: the controller's ``step`` takes the augmented
    estimate :math:`(\hat x, \hat d)` and returns the input.

    Parameters
    ----------
    problem : MultiStageProblem
        The robust tracking problem; its stage cost is in deviations from ``x_ref`` /
        ``u_ref`` (the target), and it must not have a disturbance set of its own.
    C : array_like (ny, nx)
        Measured (and controlled) outputs.
    reference : array_like (ny,) or (T, ny), or callable
        Output setpoint: constant, a schedule over the steps (the last row repeats), or
        ``reference(k)``; ``step(..., reference=r)`` overrides it for one step.
    kind : {"input", "output"}
    Bd, Cd : array_like, optional
        A disturbance model of your own (instead of ``kind``).
    model : DiscreteSystem, optional
        Nominal model of the filter and target (default: the problem's first system).
    Q_w, Q_d : array_like
        Process-noise covariances of the states and of the disturbance (random walk).
    R_v : array_like
        Measurement-noise covariance.
    steady_state : bool
        Stationary filter gain (default True).
    mhe_horizon : int, optional
        Estimate :math:`(x, d)` by a :class:`~msmpc.control.MovingHorizonEstimator` over this
        many steps instead (its arrival cost the time-varying filter's, from the prior
        covariance I), bounded by ``d_min``/``d_max``; without bounds it equals the filter
        with ``steady_state=False``.
    d_min, d_max : float or array_like (nd,), optional
        Bounds on the estimated disturbance (with ``mhe_horizon``).
    **mpc_options
        Passed to :class:`~msmpc.control.MPC` (``solver``, ``initial_input``, ...).
    """

    def __init__(
        self,
        problem: MultiStageProblem,
        C: Any,
        reference: Any,
        *,
        kind: str = "input",
        Bd: Any = None,
        Cd: Any = None,
        model: DiscreteSystem | None = None,
        Q_w: Any = 1e-4,
        Q_d: Any = 1e-2,
        R_v: Any = 1e-2,
        steady_state: bool = True,
        mhe_horizon: int | None = None,
        d_min: Any = None,
        d_max: Any = None,
        **mpc_options: Any,
    ) -> None:
        if not isinstance(problem, MultiStageProblem):
            raise ValidationError(f"problem must be a MultiStageProblem, got {type(problem)}")
        if problem.disturbance is not None:
            raise ValidationError(
                "OffsetFreeMPC estimates the disturbance itself: build the problem without "
                "disturbance="
            )
        nominal = model if model is not None else problem.scenario_systems(0)[0]
        self.model = disturbance_model(nominal, C, kind=kind, Bd=Bd, Cd=Cd)
        self.mpc = MPC(problem, **mpc_options)
        self.problem = problem
        nx, nd = problem.nx, self.model.nd
        Q = np.zeros((nx + nd, nx + nd))
        Q[:nx, :nx] = covariance_matrix("Q_w", Q_w, nx, definite=False)
        Q[nx:, nx:] = covariance_matrix("Q_d", Q_d, nd, definite=False)
        self.estimator = _estimator(self.model, Q, R_v, steady_state, mhe_horizon, d_min, d_max)
        self._schedule = reference if callable(reference) else self._schedule_of(reference)
        self.initial_input = self.mpc.initial_input
        self.measurement = LinearMeasurement(self.model.C)
        self.targets: list[tuple[np.ndarray, np.ndarray]] = []

    def _schedule_of(self, reference: Any) -> np.ndarray:
        ny = self.model.C.shape[0]
        arr = check_finite("reference", as_array("reference", reference))
        arr = arr.reshape(1, -1) if arr.ndim <= 1 else arr
        if arr.ndim != 2 or arr.shape[1] != ny:
            raise ShapeError(f"reference must have shape ({ny},) or (T, {ny}), got {arr.shape}")
        return arr

    def reference_at(self, k: int) -> np.ndarray:
        """Return the output setpoint of step ``k``.

        Parameters
        ----------
        k : int
            The step (0 first).
        """
        if callable(self._schedule):
            return self._reference(self._schedule(k))
        return self._schedule[min(k, self._schedule.shape[0] - 1)]

    def _reference(self, reference: Any) -> np.ndarray:
        r = check_finite("reference", as_array("reference", reference)).reshape(-1)
        if r.shape != (self.model.C.shape[0],):
            raise ShapeError(f"reference must have shape ({self.model.C.shape[0]},), got {r.shape}")
        return r

    @property
    def records(self):
        """The inner MPC's step records."""
        return self.mpc.records

    def reset(self) -> None:
        """Reset the MPC, the filter and the recorded targets."""
        self.mpc.reset()
        self.estimator.reset()
        self.targets = []

    def _offsets(self, x_s: np.ndarray, u_s: np.ndarray) -> np.ndarray:
        p = self.problem
        N = self.mpc.remaining_horizon
        steady = (
            np.einsum("skij,j->ski", p.A, x_s) + np.einsum("skij,j->ski", p.B + p.B_next, u_s) + p.c
        )
        return (x_s - steady)[:, p.horizon - N :]

    def step(
        self, x_augmented: Any, *, y_ref: Any = None, reference: Any = None, **online: Any
    ) -> np.ndarray:
        r"""Control from the augmented estimate :math:`(\hat x, \hat d)`, shape (nx + nd,).

        ``y_ref`` (``reference``, its former name) replaces this step's output setpoint.

        Parameters
        ----------
        x_augmented : array_like (nx + nd,)
            The estimate of the state and the disturbance.
        y_ref : array_like (ny,), optional
            This step's output setpoint (default: the schedule's).
        reference : array_like (ny,), optional
            The former name of ``y_ref``.
        **online
            Further step data passed to :meth:`MPC.step` (bounds, ``u_prev``).
        """
        reference = one_of("y_ref", y_ref, "reference", reference)
        z = check_finite("x_augmented", as_array("x_augmented", x_augmented)).reshape(-1)
        nx = self.problem.nx
        if z.shape != (nx + self.model.nd,):
            raise ShapeError(
                f"x_augmented must have shape ({nx + self.model.nd},) = (nx + nd,) — the "
                f"estimate of controller.estimator; got {z.shape}"
            )
        r = self.reference_at(self.mpc.stage) if reference is None else self._reference(reference)
        u_lo, u_up = self.problem.input_bounds
        x_s, u_s = steady_state_target(self.model, r, z[nx:], u_min=u_lo[0], u_max=u_up[0])
        self.targets.append((x_s, u_s))
        return self.mpc.step(
            z[:nx], x_ref=x_s, u_ref=u_s, dynamics_offset=self._offsets(x_s, u_s), **online
        )


def _estimator(model: DisturbanceModel, Q, R_v, steady_state, mhe_horizon, d_min, d_max):
    """Return the Kalman filter of the augmented model, or its moving horizon estimator."""
    nx, nd = model.augmented.nx - model.nd, model.nd
    x0 = np.zeros(nx + nd)
    if mhe_horizon is None:
        if d_min is not None or d_max is not None:
            raise ValidationError("d_min/d_max bound a moving horizon estimate: give mhe_horizon")
        return KalmanFilter(model.augmented, Q, R_v, model.C_augmented,
                            steady_state=steady_state, x0=x0)  # fmt: skip
    lo = np.concatenate(
        [np.full(nx, -np.inf), np.broadcast_to(-np.inf if d_min is None else d_min, (nd,))]
    )
    up = np.concatenate(
        [np.full(nx, np.inf), np.broadcast_to(np.inf if d_max is None else d_max, (nd,))]
    )
    return MovingHorizonEstimator(model.augmented, mhe_horizon, model.C_augmented, R_v, Q_w=Q,
                                  x0=x0, x_min=lo, x_max=up)  # fmt: skip
