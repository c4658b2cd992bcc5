r"""Multi-stage MPC of a nonlinear model by successive linearisation (QPs per step: 1 or more).

At each step the model is linearised per parameter realisation :math:`p^i` (the tree's
scenarios), giving the affine systems of :meth:`~msmpc.model.NonlinearSystem.linearize`
— exact at the linearisation point — and the tree QP is solved with those matrices.  This is
the real-time-iteration idea (one QP per sampling time, no Newton iterations to
convergence): the QP approximates the nonlinear multi-stage problem to first order around
the point, so its plan is suboptimal for the NLP by the curvature of ``f`` along the
prediction (measured on the CSTR in ``benchmarks/nonlinear.py``).

``linearization`` chooses the point:

* ``"fixed"`` — never: the problem's systems as given (LTI MPC about an operating point);
* ``"current"`` (default) — every step about the measured state and the input applied
  last, :math:`(x_k, u_{k-1})`, one model per realisation for the whole horizon;
* ``"trajectory"`` — every step, per scenario and stage, about the previous plan shifted by
  one stage (time-varying models; the first step uses ``"current"``); delayed trees only.

``iterations`` chooses how many tree QPs a step solves: 1 (default) is the real-time
iteration above; ``k > 1`` or ``"converge"`` re-linearise at every node of the last QP's
plan and solve again — sequential quadratic programming with a merit line search
(:mod:`msmpc.control.sqp`) — so a step reaches the optimum of the nonlinear multi-stage
problem with the step map of ``method`` (which must then have exact Jacobians:
``"collocation"``, ``"rk4"`` or ``"euler"``, or a discrete model).

Only the numbers of the QP change between steps (same sparsity), so the PIQP workspace is
updated, not set up again.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .._validation import as_array, check_choice, check_finite, keywords_checked, positive_int
from ..errors import ShapeError, ValidationError
from ..model.nonlinear import LINEARIZATION_METHODS, NonlinearSystem, parameter_values
from ..model.systems import StageSystems, collocation_options
from ..problem.multistage import MultiStageProblem
from ._horizon import LastStep
from .mpc import MPC
from .sqp import ARMIJO, MAX_BACKTRACKS, MERIT_NOISE, Iterate, SQPRecord, defects, trajectory

__all__ = ["LINEARIZATIONS", "SuccessiveLinearizationMPC"]

#: Linearisation points of :class:`SuccessiveLinearizationMPC`.
LINEARIZATIONS = ("fixed", "current", "trajectory")


@keywords_checked
class SuccessiveLinearizationMPC:
    """Robust MPC of a :class:`~msmpc.model.NonlinearSystem` (module docstring).

    Parameters
    ----------
    model : NonlinearSystem
    problem : MultiStageProblem
        The tree problem (costs, bounds, robust horizon, ...) whose ``systems`` are one
        linearisation per realisation of ``parameters``, in that order — e.g.
        ``model.linearize_scenarios(x_op, u_op, parameters, dt=dt)``.  They are replaced at
        every step (unless ``linearization="fixed"``).
    parameters : Box, Polytope or array_like (n, n_params), optional
        The parameter realisations (see :func:`~msmpc.model.parameter_values`).
    dt : float, optional
        Sampling time of a continuous model.
    method : {"zoh", "rk4", "euler"}
        Discretisation of the linearisation (:meth:`NonlinearSystem.linearize`).
    linearization : {"fixed", "current", "trajectory"}
    initial_input : array_like (nu,)
        The input applied before the first step: the first linearisation point's input
        and the ``u_prev`` of input-rate terms.
    substeps : int
        Runge-Kutta substeps or collocation finite elements per sampling time (default 1).
    degree, scheme : optional
        Collocation degree and points of ``method="collocation"`` (default 2, ``"radau"``).
    iterations : int or "converge"
        Tree QPs per step: 1 (default, real-time iteration), k, or until the step's SQP
        converges (at most ``max_iterations``); see the module docstring.
    tol : float
        SQP convergence: every variable's step below ``tol * (1 + |value|)``.
    max_iterations : int
        The QPs a ``"converge"`` step may solve.
    **mpc_options
        Passed to :class:`~msmpc.control.MPC` (``solver`` defaults to ``"piqp"``: a condensed
        path would condense new matrices at every step).
    """

    def __init__(
        self,
        model: NonlinearSystem,
        problem: MultiStageProblem,
        *,
        parameters: Any = None,
        dt: Any = None,
        method: str = "zoh",
        linearization: str = "current",
        initial_input: Any,
        substeps: int = 1,
        degree: int | None = None,
        scheme: str | None = None,
        iterations: int | str = 1,
        tol: float = 1e-6,
        max_iterations: int = 30,
        **mpc_options: Any,
    ) -> None:
        if not isinstance(model, NonlinearSystem):
            raise ValidationError(f"model must be a NonlinearSystem, got {type(model).__name__}")
        check_choice("method", method, LINEARIZATION_METHODS)
        check_choice("linearization", linearization, LINEARIZATIONS)
        if initial_input is None:
            raise ValidationError(
                "initial_input is required: the input applied before the first step is the "
                "first linearisation point's input (e.g. the steady-state input)"
            )
        self.model = model
        self.parameters = parameter_values(parameters, model.n_params)
        self._parameter_array = None if model.n_params == 0 else np.array(self.parameters)
        self.dt = model.step_length(dt) if model.is_continuous else None
        self._lin = {"dt": self.dt, "method": method, "substeps": substeps, "degree": degree,
                     "scheme": scheme}  # fmt: skip
        collocation_options(method, degree, scheme, substeps)  # checked now, not at a step
        self.linearization = linearization
        mpc_options.setdefault("solver", "piqp")
        self.mpc = MPC(problem, initial_input=initial_input, **mpc_options)
        n_sys = len(problem.systems)
        if n_sys != len(self.parameters):
            raise ValidationError(
                f"problem has {n_sys} systems but there are {len(self.parameters)} parameter "
                "realisations: build the problem from model.linearize_scenarios(...)"
            )
        if (problem.nx, problem.nu) != (model.nx, model.nu):
            raise ShapeError(
                f"problem (nx, nu) = {(problem.nx, problem.nu)} but the model has "
                f"{(model.nx, model.nu)}"
            )
        if linearization == "trajectory" and (
            problem.branching != "delayed" or problem.n_scenarios != n_sys
        ):
            raise ValidationError(
                "linearization='trajectory' needs a delayed tree with one scenario per "
                "parameter realisation (no disturbance set)"
            )
        self.linearize_time: list[float] = []
        #: One :class:`~msmpc.control.sqp.SQPRecord` per step since :meth:`reset`.
        self.sqp_records: list[SQPRecord] = []
        self.iterations, self.tol, self.max_iterations = _checked_iterations(
            iterations, tol, max_iterations, method=method, linearization=linearization,
            continuous=model.is_continuous, problem=problem, mode=self.mpc.mode,
            n_systems=n_sys,
        )  # fmt: skip

    # the controller protocol of closed_loop / experiments ---------------------------------
    @property
    def problem(self) -> MultiStageProblem:
        """The current linearised problem."""
        return self.mpc.problem

    @property
    def records(self):
        """The inner MPC's step records."""
        return self.mpc.records

    @property
    def initial_input(self):
        """The input assumed applied before the first step."""
        return self.mpc.initial_input

    @property
    def mode(self) -> str:
        """``"receding"`` or ``"shrinking"`` (of the inner MPC)."""
        return self.mpc.mode

    @property
    def remaining_horizon(self) -> int:
        """Stages of the next step's problem."""
        return self.mpc.remaining_horizon

    def reset(self) -> None:
        """Start again (workspaces kept)."""
        self.mpc.reset()
        self.linearize_time = []
        self.sqp_records = []

    def _systems_at(self, x: np.ndarray, u: np.ndarray) -> list:
        """One linearisation per realisation at (x, u): batched unless RK4 sub-stepping."""
        if self._lin["method"] == "rk4":
            return [self.model.linearize(x, u, p, **self._lin) for p in self.parameters]
        n = len(self.parameters)
        return self.model.linearize_many(
            np.broadcast_to(x, (n, x.size)), np.broadcast_to(u, (n, u.size)),
            self._parameter_array, dt=self._lin["dt"], method=self._lin["method"],
        )  # fmt: skip

    def _systems_along_plan(self) -> list:
        """Per scenario, the N models about the last plan shifted by one stage (batched)."""
        last = self.mpc.last_step()
        prob, qp, sol = last.problem, last.qp, last.solution
        N = prob.horizon
        xs = sol.variable(qp.index.x)  # (S, N+1, nx)
        us = sol.variable(qp.index.u)  # (S, n_controls, nu)
        stages = np.minimum(np.arange(1, N + 1), N - 1)
        S, nx, nu = xs.shape[0], xs.shape[2], us.shape[2]
        P = None if self._parameter_array is None else np.repeat(self._parameter_array, N, 0)
        A, B, c = self.model.linearize_arrays(
            xs[:, stages].reshape(-1, nx), us[:, stages].reshape(-1, nu), P, **self._lin
        )
        return self._stage_systems(A.reshape(S, N, nx, nx), B.reshape(S, N, nx, nu),
                                   c.reshape(S, N, nx))  # fmt: skip

    def _stage_systems(self, A: np.ndarray, B: np.ndarray, c: np.ndarray) -> list:
        """One :class:`~msmpc.model.StageSystems` per scenario of the (S, N, ...) arrays."""
        label = self._lin["method"] if self.model.is_continuous else "given"
        h = self.model.step_length(self.dt)
        return [StageSystems(A[s], B[s], c[s], dt=h, method=label) for s in range(A.shape[0])]

    def step(self, x: Any, **online: Any) -> np.ndarray:
        """Linearise (per ``linearization``), solve the tree QP, return the input (nu,).

        Parameters
        ----------
        x : array_like (nx,)
            The measured (or estimated) state.
        **online
            Step data passed to :meth:`MPC.step` (``x_ref``, ``u_ref``, bounds).
        """
        x = check_finite("x", as_array("x", x)).reshape(-1)
        if x.shape != (self.model.nx,):
            raise ShapeError(f"x must have shape ({self.model.nx},), got {x.shape}")
        if self.iterations != 1:
            return self._iterated_step(x, online)
        t0 = time.perf_counter()
        if self.linearization != "fixed":
            u_prev = online.get("u_prev", self.mpc.applied_input)
            if self.linearization == "trajectory" and self.mpc.last_step() is not None:
                systems = self._systems_along_plan()
            else:
                systems = self._systems_at(x, np.asarray(u_prev, dtype=float))
            self.mpc.update_systems(systems)
        self.linearize_time.append(time.perf_counter() - t0)
        return self.mpc.step(x, **online)

    # SQP iterations (module docstring of msmpc.control.sqp) ---------------------------------
    def _first_systems(self, x: np.ndarray, online: dict) -> list:
        if self.linearization == "trajectory" and self.mpc.last_step() is not None:
            return self._systems_along_plan()
        return self._systems_at(x, np.asarray(online.get("u_prev", self.mpc.applied_input)))

    def _shifted_plan(self, x: np.ndarray) -> Iterate | None:
        """Return the last plan shifted by one stage from ``x`` (None at the first step)."""
        last = self.mpc.last_step()
        if last is None:
            return None
        index, z = last.qp.index, last.solution.z.copy()
        z[index.x[:, :-1]] = z[index.x[:, 1:]]
        z[index.u[:, :-1]] = z[index.u[:, 1:]]
        z[index.x[:, 0]] = x
        return self._iterate_at(last, z)

    def _iterate_at(self, last: LastStep, z: np.ndarray) -> Iterate:
        """Linearise the step map at every node of ``z`` (one batched call, arrays only)."""
        N = last.problem.horizon
        xs, us = trajectory(last.qp.index, z, N)
        S, nx, nu = xs.shape[0], xs.shape[2], us.shape[2]
        P = None if self._parameter_array is None else np.repeat(self._parameter_array, N, 0)
        A, B, c = self.model.linearize_arrays(xs[:, :N].reshape(-1, nx), us.reshape(-1, nu), P,
                                              **self._lin)  # fmt: skip
        A, B, c = A.reshape(S, N, nx, nx), B.reshape(S, N, nx, nu), c.reshape(S, N, nx)
        return Iterate(z, self._stage_systems(A, B, c), defects(A, B, c, xs, us))

    def _iterated_step(self, x: np.ndarray, online: dict) -> np.ndarray:
        """Solve QPs re-linearised at each plan until converged or out of iterations."""
        t1 = time.perf_counter()
        it, solves = self._shifted_plan(x), 0
        if it is None:  # the first step: a real-time iteration about (x, u_prev) first
            self.mpc.update_systems(self._first_systems(x, online))
            last, solves = self.mpc.trial_step(x, **online), 1
            it = self._iterate_at(last, last.solution.z)
        limit = self.max_iterations if self.iterations == "converge" else self.iterations
        mu, alphas, lin = 0.0, [], time.perf_counter() - t1
        while True:
            t1 = time.perf_counter()
            self.mpc.update_systems(it.systems)
            lin += time.perf_counter() - t1
            last, solves = self.mpc.trial_step(x, **online), solves + 1
            delta = last.solution.z - it.z
            size = float(np.max(np.abs(delta) / (1.0 + np.abs(it.z)), initial=0.0))
            if size <= self.tol or solves >= limit:
                break
            mu = max(mu, 2.0 * float(np.max(np.abs(last.solution.y), initial=0.0)))
            t1 = time.perf_counter()
            it, alpha = self._line_search(it, delta, last, mu)
            lin += time.perf_counter() - t1
            alphas.append(alpha)
        defect = float(np.max(np.abs(it.defect)))
        self.sqp_records.append(SQPRecord(solves, size <= self.tol, size, defect, tuple(alphas)))
        self.linearize_time.append(lin)
        return self.mpc.take_step(self.mpc.certify_step(last))

    def _line_search(self, it: Iterate, delta: np.ndarray, last: LastStep, mu: float):
        """Backtrack on the L1 merit (Armijo); return the new iterate and its step length."""
        qp = last.qp
        d1 = float(np.abs(it.defect).sum())
        phi0 = qp.objective(it.z) + mu * d1
        slope = min(float((qp.P @ it.z + qp.q) @ delta) - mu * d1, 0.0)
        noise = MERIT_NOISE * (abs(phi0) + mu * d1)  # the merit's rounding: no decrease below
        alpha = 1.0
        for _ in range(MAX_BACKTRACKS):
            trial = self._iterate_at(last, it.z + alpha * delta)
            phi = qp.objective(trial.z) + mu * float(np.abs(trial.defect).sum())
            if phi <= phi0 + ARMIJO * alpha * slope + noise:
                return trial, alpha
            alpha *= 0.5
        return trial, 2.0 * alpha


def _checked_iterations(iterations: Any, tol: Any, max_iterations: Any, *, method: str,
                        linearization: str, continuous: bool, problem: MultiStageProblem,
                        mode: str, n_systems: int) -> tuple:  # fmt: skip
    """Validate the SQP options against the controller they iterate (module docstring)."""
    if iterations != "converge":
        iterations = positive_int("iterations", iterations)
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 < tol < 1:
        raise ValidationError(f"tol must be a number in (0, 1), got {tol!r}")
    max_iterations = positive_int("max_iterations", max_iterations)
    if iterations == 1:
        return iterations, float(tol), max_iterations
    why = None
    if linearization == "fixed":
        why = "linearization='fixed' never re-linearises"
    elif continuous and method == "zoh":
        why = ("method='zoh' discretises each linearisation, not f, so its fixed point solves "
               "no NLP: use method='collocation' (do-mpc's), 'rk4' or 'euler'")  # fmt: skip
    elif problem.branching != "delayed" or problem.n_scenarios != n_systems:
        why = "it needs a delayed tree with one scenario per parameter realisation"
    elif mode != "receding":
        why = "it runs in receding mode only"
    if why is not None:
        raise ValidationError(f"iterations={iterations!r}: {why}")
    return iterations, float(tol), max_iterations
