"""Receding- and shrinking-horizon multi-stage MPC built on cached tree QPs.

At every step the controller solves the tree problem from the measured state and applies the
shared first control :math:`u_0` (all scenarios agree on it when the robust horizon is at
least one stage).  The QP of each horizon length is assembled once; a step only writes the
measured state into the initial-state rows of ``b`` and calls PIQP's ``update()`` + ``solve()``.

* ``mode="receding"`` — the same N-stage problem every step.
* ``mode="shrinking"`` — step t solves the tail problem over stages t..N-1
  (:meth:`MultiStageProblem.shrink`), with robust horizon ``min(r, N - t)``.

Infeasibility is never hidden: with ``on_infeasible="raise"`` (default) a failed step raises
:class:`~msmpc.errors.SolverError` carrying the solver status; with ``"soften"`` the step is
solved again with soft state and terminal constraints (exact L1 penalty
``problem.soft_penalty``), and the step record says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import as_array, check_choice, check_finite
from .errors import ShapeError, SolverError, SolverNotFoundError, ValidationError
from .plan import Plan
from .problem import MultiStageProblem
from .solve import PIQPWorkspace, QPSolution, _raise_for, available_solvers, solve_qp
from .tree_qp import TreeQP, assemble

__all__ = ["MODES", "MPC", "StepRecord"]

MODES = ("receding", "shrinking")
ON_INFEASIBLE = ("raise", "soften")


@dataclass(frozen=True)
class StepRecord:
    """What happened in one controller step."""

    stage: int
    status: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int
    fallback: bool
    max_slack: float


class MPC:
    """Multi-stage robust MPC controller.

    Parameters
    ----------
    problem : MultiStageProblem
        The tree problem (its ``horizon`` is the prediction horizon, or the remaining time
        to the end for ``mode="shrinking"``).  Unless it has a single scenario, its robust
        horizon must be at least one stage so that the applied control is shared.
    mode : {"receding", "shrinking"}
    solver : str
        ``"piqp"`` (cached native path) or another :func:`~msmpc.solve.available_solvers` name.
    solver_options : dict, optional
    on_infeasible : {"raise", "soften"}
        What to do when a step's QP is not solved (see module docstring).
    workspaces : dict, optional
        PIQP workspaces keyed by remaining horizon, shared with another controller whose
        problem has the same structure (e.g. the same tree for another design parameter):
        their factorisation structure is then reused and only the data are updated.
    """

    def __init__(
        self,
        problem: MultiStageProblem,
        mode: str = "receding",
        *,
        solver: str = "piqp",
        solver_options: dict[str, Any] | None = None,
        on_infeasible: str = "raise",
        workspaces: dict[Any, PIQPWorkspace] | None = None,
    ) -> None:
        if not isinstance(problem, MultiStageProblem):
            raise TypeError(f"problem must be a MultiStageProblem, got {type(problem).__name__}")
        check_choice("mode", mode, MODES)
        check_choice("on_infeasible", on_infeasible, ON_INFEASIBLE)
        if solver != "piqp" and solver not in available_solvers():
            raise SolverNotFoundError(
                f"solver {solver!r} is not available; available solvers: {available_solvers()}"
            )
        if problem.n_scenarios > 1 and problem.tree.shared_stages < 1:
            raise ValidationError(
                "MPC applies one control to the plant: with several scenarios the robust "
                f"horizon must be >= 1 stage, got robust_horizon={problem.robust_horizon!r}"
            )
        self.problem = problem
        self.mode = mode
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        if solver == "piqp":
            PIQPWorkspace(**self.solver_options)  # validate option names now
        self.on_infeasible = on_infeasible
        self.workspaces: dict[Any, PIQPWorkspace] = {} if workspaces is None else workspaces
        self._qps: dict[tuple[int, bool], tuple[MultiStageProblem, TreeQP]] = {}
        self._stage = 0
        self._last: tuple[MultiStageProblem, TreeQP, np.ndarray, QPSolution] | None = None
        self.records: list[StepRecord] = []

    @property
    def stage(self) -> int:
        """Number of steps taken since the last :meth:`reset`."""
        return self._stage

    def reset(self) -> None:
        """Start again at stage 0 (assembled QPs and solver workspaces are kept)."""
        self._stage = 0
        self._last = None
        self.records = []

    def _qp_for(self, remaining: int, soft: bool) -> tuple[MultiStageProblem, TreeQP]:
        key = (remaining, soft)
        if key not in self._qps:
            prob = self.problem
            if self.mode == "shrinking":
                prob = prob.shrink(prob.horizon - remaining)
            if soft:
                prob = prob.with_options(soft_state=True, soft_terminal=True)
            ws = self.workspaces.get(key)
            like = ws.last_qp if ws is not None else None
            self._qps[key] = (prob, assemble(prob, like=like))
        return self._qps[key]

    def _solve(self, remaining: int, soft: bool, x: np.ndarray) -> tuple[Any, ...]:
        prob, qp = self._qp_for(remaining, soft)
        b = qp.with_initial_state(x)
        ws = None
        if self.solver == "piqp":
            key = (remaining, soft)
            if key not in self.workspaces:
                self.workspaces[key] = PIQPWorkspace(**self.solver_options)
            ws = self.workspaces[key]
        sol = solve_qp(qp, b, solver=self.solver, solver_options=self.solver_options, workspace=ws)
        return prob, qp, b, sol

    def step(self, x: Any) -> np.ndarray:
        """Solve from measured state ``x`` and return the first control, shape (nu,)."""
        x = check_finite("x", as_array("x", x))
        if x.shape != (self.problem.nx,):
            raise ShapeError(f"x must have shape ({self.problem.nx},), got {x.shape}")
        N = self.problem.horizon
        if self.mode == "shrinking":
            if self._stage >= N:
                raise ValidationError(
                    f"shrinking-horizon MPC is at its end: {self._stage} steps taken, horizon {N}"
                )
            remaining = N - self._stage
        else:
            remaining = N
        prob, qp, b, sol = self._solve(remaining, False, x)
        fallback = False
        if sol.status != "optimal" and self.on_infeasible == "soften" and not prob.is_soft:
            prob, qp, b, sol = self._solve(remaining, True, x)
            fallback = True
        try:
            _raise_for(sol, self.solver)
        except SolverError as exc:
            raise type(exc)(
                f"MPC step {self._stage}: {exc}", status=exc.status, solver=exc.solver
            ) from exc
        self._last = (prob, qp, b, sol)
        max_slack = float(np.max(sol.z[qp.index.slack], initial=0.0))
        self.records.append(
            StepRecord(
                stage=self._stage,
                status=sol.status,
                solver_status=sol.solver_status,
                solve_time=sol.solve_time,
                setup_time=sol.setup_time,
                iterations=sol.iterations,
                fallback=fallback,
                max_slack=max_slack,
            )
        )
        self._stage += 1
        return sol.z[qp.index.u[0, 0]]

    @property
    def last_plan(self) -> Plan | None:
        """The certified :class:`Plan` of the last step (built on demand), or ``None``."""
        if self._last is None:
            return None
        prob, qp, b, sol = self._last
        return Plan.from_solution(prob, qp, b, sol, self.solver)
