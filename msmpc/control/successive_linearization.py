r"""Multi-stage MPC of a nonlinear model by successive linearisation (one QP per step).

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

Only the numbers of the QP change between steps (same sparsity), so the PIQP workspace is
updated, not set up again.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .._validation import as_array, check_choice, check_finite, keywords_checked
from ..errors import ShapeError, ValidationError
from ..model.nonlinear import LINEARIZATION_METHODS, NonlinearSystem, parameter_values
from ..problem.multistage import MultiStageProblem
from .mpc import MPC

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
        Runge-Kutta substeps per sampling time of ``method="rk4"`` (default 1).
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
        self._lin = {"dt": self.dt, "method": method, "substeps": substeps}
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
        last = self.mpc.last_step()
        prob, qp, sol = last.problem, last.qp, last.solution
        N = prob.horizon
        xs = sol.variable(qp.index.x)  # (S, N+1, nx)
        us = sol.variable(qp.index.u)  # (S, n_controls, nu)
        stages = np.minimum(np.arange(1, N + 1), N - 1)
        return [
            [self.model.linearize(xs[s, k], us[s, k], p, **self._lin) for k in stages]
            for s, p in enumerate(self.parameters)
        ]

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
