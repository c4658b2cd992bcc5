"""Receding- and shrinking-horizon multi-stage MPC built on cached tree QPs.

At every step the controller solves the tree problem from the measured state and applies the
shared first control :math:`u_0` (all scenarios agree on it when the robust horizon is at
least one stage).  The QP of each horizon length is assembled once and its solver set up once:
sparse PIQP (a step writes the measured state into ``b`` and calls ``update()`` +
``solve()``), or — ``solver="auto"`` on a small, strictly convex tree, or ``"daqp"`` — the
condensed QP with DAQP (:mod:`msmpc.solvers.daqp_backend`: the step's vectors from an
exact affine map of the measured state and the previous input, the last working set shifted
by one stage as warm start).  Once a horizon length has been solved that way, a step whose
only data are the
measured state (and the controller's own last input) runs on that horizon's
:class:`~msmpc.solvers.AffineKernel` — the same solve on preallocated buffers with the
certificate in absolute terms — and takes the general path whenever the kernel cannot
certify the answer, so the kernel changes a step's time, never its result.  Kernels are
built only where that absolute check is the certificate: the kernel relies on DAQP's exact
stationarity and multiplier signs, which hold on a well-scaled, positive definite condensed
QP (the ``auto`` rule's condition, decided once per controller).  A badly scaled QP forced
onto DAQP, or a singular condensed Hessian (soft slacks: DAQP's proximal iterations end
near, not at, the minimiser), takes the general path at every step, certified in full.

* ``mode="receding"`` — the same N-stage problem every step.
* ``mode="shrinking"`` — step t solves the tail problem over stages t..N-1
  (:meth:`MultiStageProblem.shrink`), with robust horizon ``min(r, N - t)``.

Infeasibility is never hidden: with ``on_infeasible="raise"`` (default) a failed step raises
:class:`~msmpc.errors.SolverError` carrying the solver status; with ``"soften"`` the step is
solved again with soft state and terminal constraints (exact L1 penalty
``problem.soft_penalty``), and the step record says so.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from .._validation import all_finite, as_array, check_choice, check_finite, keywords_checked
from ..errors import (
    InfeasibleError,
    MSMPCError,
    ShapeError,
    SolverError,
    UnknownOptionError,
    ValidationError,
)
from ..problem.multistage import MultiStageProblem
from ..qp.certificate import FEASIBILITY_TOL
from ..qp.diagnostics import raise_for_status
from ..qp.stepping import step_data, step_qp
from ..solvers.daqp_backend import FLAG_TEXT, CondensedSolution, DAQPWorkspace
from ..solvers.piqp_backend import PIQPWorkspace
from ..solvers.registry import check_solver
from ._horizon import Horizon, LastStep
from ._kernels import (
    data_kernel_input,
    kernel_last_step,
    x_kernel_input,
)
from ._step_solver import StepSolver
from .plan import Plan
from .records import StepLog, StepRecord

__all__ = ["MAX_RECORDS", "MODES", "MPC", "STEP_DATA", "StepRecord", "step_keywords"]

#: Default number of step records a receding controller keeps (``MPC(max_records=...)``).
MAX_RECORDS = 10_000

MODES = ("receding", "shrinking")
ON_INFEASIBLE = ("raise", "soften")
#: The step data :meth:`MPC.step` takes besides the state.
STEP_DATA = frozenset(
    ("u_prev", "x_ref", "u_ref", "bounds", "disturbance_bounds", "y_ref", "dynamics_offset")
)


@keywords_checked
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
        ``"auto"`` (default): per horizon length, the condensed DAQP path for small QPs,
        the tree interior point for wide trees and the sparse PIQP path otherwise, by the
        rule of :mod:`msmpc.solvers.auto`;
        ``"daqp"`` / ``"piqp"`` / ``"tree"`` force a cached native path (``"tree"``:
        :mod:`msmpc.solvers.tree_ipm`, uncertified steps solved by PIQP); another
        :func:`~msmpc.solvers.available_solvers` name solves through qpsolvers.
    solver_options : dict, optional
        Settings of the backend.  With ``solver="auto"`` they restrict the choice to the
        native backend (PIQP or DAQP) that knows all their names.
    on_infeasible : {"raise", "soften"}
        What to do when a step's QP is not solved (see module docstring).
    workspaces : dict, optional
        PIQP workspaces keyed by remaining horizon, shared with another controller whose
        problem has the same structure (e.g. the same tree for another design parameter):
        their factorisation structure is then reused and only the data are updated.
    initial_input : array_like, shape (nu,), optional
        The input assumed applied before the first step (``u_prev`` of step 0 after every
        :meth:`reset`), e.g. 0 as in do-mpc.  Default: none (no k = 0 rate term at first).
    max_records : int
        In receding mode, :attr:`records` keeps the last ``max_records`` steps (default
        :data:`MAX_RECORDS`, 10⁴: a 1 kHz loop runs for days in constant memory); a
        shrinking controller keeps all of its at most N.
    """

    def __init__(
        self,
        problem: MultiStageProblem,
        mode: str = "receding",
        *,
        solver: str = "auto",
        solver_options: dict[str, Any] | None = None,
        on_infeasible: str = "raise",
        workspaces: dict[Any, PIQPWorkspace] | None = None,
        initial_input: Any = None,
        max_records: int = MAX_RECORDS,
    ) -> None:
        _check_problem(problem)
        check_choice("mode", mode, MODES)
        check_choice("on_infeasible", on_infeasible, ON_INFEASIBLE)
        check_solver(solver)
        self.problem, self.mode, self.solver = problem, mode, solver
        self.solver_options = dict(solver_options or {})
        self.on_infeasible = on_infeasible
        self.max_records = _checked_max_records(max_records)
        self.initial_input = _checked_initial_input(initial_input, problem.nu)
        self.applied_input = self.initial_input
        self.feasibility_tol = FEASIBILITY_TOL
        #: PIQP workspaces keyed by (remaining horizon, soft), shareable between controllers.
        self.workspaces: dict[Any, PIQPWorkspace] = {} if workspaces is None else workspaces
        self._needs_data = _needs_step_data(problem)
        self._steps = StepSolver(problem, mode, solver, self.solver_options, self.workspaces,
                                 self._needs_data)  # fmt: skip
        self._stage = 0
        self._last: LastStep | tuple | None = None
        self._log = StepLog(self.max_records, bounded=mode == "receding")

    @property
    def daqp_workspace(self) -> DAQPWorkspace | None:
        """The condensed path's workspace (``None`` until a step takes that path)."""
        return self._steps.daqp

    @property
    def records(self) -> list[StepRecord]:
        """One :class:`StepRecord` per step since :meth:`reset` (receding: the last ones)."""
        return self._log.records

    @property
    def horizons(self) -> dict[tuple[int, bool], Horizon]:
        """The :class:`~msmpc.control._horizon.Horizon` record per (remaining horizon, soft)."""
        return self._steps.cache.records

    @property
    def remaining_horizon(self) -> int:
        """Stages of the next step's problem (N, or N - stage in shrinking mode)."""
        N = self.problem.horizon
        return N if self.mode == "receding" else max(N - self._stage, 0)

    @property
    def stage(self) -> int:
        """Number of steps taken since the last :meth:`reset`."""
        return self._stage

    def reset(self) -> None:
        """Start again at stage 0 (QPs and workspaces kept): a run repeats the first to rounding.

        A new controller of the same problem repeats it bit for bit (1e-15 to 7e-13 measured).
        """
        self._stage = 0
        self._last = None
        self.applied_input = self.initial_input
        self._log.clear()
        if self._steps.daqp is not None:
            self._steps.daqp.forget_warm_start()  # every run starts from the same state

    def update_systems(self, systems: Any) -> None:
        """Replace the problem's systems by others of the same structure (same count, sizes).

        The next steps' QPs are re-assembled with the new matrices only (the pattern is
        kept), so the PIQP workspaces are updated in place, not set up again; the
        condensed path condenses the new matrices.  Used by successive linearisation
        (:class:`~msmpc.SuccessiveLinearizationMPC`).

        Parameters
        ----------
        systems : sequence of DiscreteSystem
            The new systems, as many as the problem's and of its sizes.
        """
        new = _same_structure(self.problem.with_systems(systems), self.problem)
        self.problem = new
        self._steps.update_systems(new)

    def step(
        self,
        x: Any,
        *,
        u_prev: Any = None,
        x_ref: Any = None,
        u_ref: Any = None,
        bounds: dict[str, Any] | None = None,
        disturbance_bounds: Any = None,
        y_ref: Any = None,
        dynamics_offset: Any = None,
    ) -> np.ndarray:
        """Solve from measured state ``x`` and return the first control, shape (nu,).

        Parameters
        ----------
        x : array_like, shape (nx,)
            Measured (or estimated) state.
        u_prev : array_like, shape (nu,), optional
            Previously applied input :math:`u_{-1}`; default: the input this controller
            returned at its last step (none at the first step, so no k = 0 rate term).
        x_ref, u_ref : array_like, optional
            References, (nx,) or (N+1, nx) and (nu,) or (N, nu) for the current horizon;
            in shrinking mode a whole-horizon reference is sliced to the remaining stages.
        bounds : dict, optional
            New ``u_min``, ``u_max``, ``x_min``, ``x_max`` values (same finiteness).
        disturbance_bounds : (lower, upper), optional
            New bounds of a Box disturbance set.
        y_ref : array_like, optional
            Output reference, (ny,) or (N+1, ny), of the output costs.
        dynamics_offset : array_like, optional
            Added to the dynamics' affine terms, (nx,), (S, nx) or (S, N, nx) for the
            current horizon (see :func:`~msmpc.qp.step_data`).

        All of these are written into the cached QP's vectors (no re-assembly).  The
        returned input always lies within the stage-0 input bounds.
        """
        if self._steps.n_kernels and disturbance_bounds is None and y_ref is None \
                and dynamics_offset is None:  # fmt: skip
            if u_prev is None and x_ref is None and u_ref is None and bounds is None:
                u = self._kernel_step(x)  # the common step, on the condensed kernel
            else:
                u = self._data_kernel_step(x, u_prev, x_ref, u_ref, bounds)
            if u is not None:
                return u
        data = dict(u_prev=u_prev, x_ref=x_ref, u_ref=u_ref, bounds=bounds,
                    disturbance_bounds=disturbance_bounds, y_ref=y_ref,
                    dynamics_offset=dynamics_offset)  # fmt: skip
        return self.take_step(self._certified_step(_measured_state(x, self.problem.nx), data))

    def solve_step(self, x: Any, **data: Any) -> LastStep:
        """Solve the next step's QP without taking the step (nothing recorded or applied).

        The answer is certified or an error is raised, as in :meth:`step`; give it to
        :meth:`take_step` to take the step.  Used by the iterations of
        :class:`~msmpc.SuccessiveLinearizationMPC`.

        Parameters
        ----------
        x : array_like, shape (nx,)
            Measured (or estimated) state.
        **data
            The step data of :meth:`step` (``u_prev``, ``x_ref``, ``u_ref``, ``bounds``, ...).
        """
        _check_step_data(data)
        return self._certified_step(_measured_state(x, self.problem.nx), data)

    def trial_step(self, x: Any, **data: Any) -> LastStep:
        """Solve the next step's QP as :meth:`solve_step` does, its answer not yet certified.

        On the sparse path the backend's own optimum is returned unjudged (``certified``
        False): a search direction, which :meth:`take_step` refuses until
        :meth:`certify_step` has certified it.  Any other answer, and every other path's,
        is :meth:`solve_step`'s.  The iterations of
        :class:`~msmpc.SuccessiveLinearizationMPC` solve their QPs this way.

        Parameters
        ----------
        x : array_like, shape (nx,)
            Measured (or estimated) state.
        **data
            The step data of :meth:`step`.
        """
        _check_step_data(data)
        return self._certified_step(_measured_state(x, self.problem.nx), data, trial=True)

    def certify_step(self, last: LastStep) -> LastStep:
        """Return a :meth:`trial_step` answer certified, or what its fallbacks give.

        The answer goes through the certificate and, where it fails, the fallback chain of
        :func:`~msmpc.solvers.solve_certified` (:func:`~msmpc.solvers.settle`), then
        softening (``on_infeasible="soften"``) — :meth:`solve_step`'s answer to its QP.
        A certified answer is returned as it is.

        Parameters
        ----------
        last : LastStep
            An answer of :meth:`trial_step` for this controller's next step.
        """
        if not isinstance(last, LastStep):
            raise ValidationError(
                f"last must be a LastStep of trial_step, got {type(last).__name__}"
            )
        if last.certified:
            return last

        def settled() -> LastStep:  # the chain ran: soften without solving the hard QP again
            out = self._steps.settle(last, self.feasibility_tol)
            if out.solution.status == "optimal" or last.fallback or self.on_infeasible != "soften":
                return out
            return self._softened(last.problem.horizon, last.x, last.online)

        return self._judged(settled)

    def _certified_step(self, x: np.ndarray, data: dict[str, Any], trial: bool = False) -> LastStep:
        N = self.problem.horizon
        if self.mode == "shrinking" and self._stage >= N:
            raise ValidationError(
                f"shrinking-horizon MPC is at its end: {self._stage} steps taken, horizon {N}"
            )
        remaining = N - self._stage if self.mode == "shrinking" else N
        online = step_keywords(self.problem, self.mode, remaining, self._needs_data,
                               self.applied_input, **data)  # fmt: skip
        return self._judged(lambda: self._solve_or_soften(remaining, x, online, trial))

    def _judged(self, solve: Any) -> LastStep:
        """Run ``solve``; raise for a status other than optimal, naming the step."""
        try:
            last = solve()
            raise_for_status(last.solution, last.path, last.qp)
        except SolverError as exc:
            raise type(exc)(
                f"MPC step {self._stage}: {exc}", status=exc.status, solver=exc.solver
            ) from exc
        except MSMPCError as exc:
            raise type(exc)(f"MPC step {self._stage}: {exc}") from exc
        return last

    def take_step(self, last: LastStep) -> np.ndarray:
        """Take the step answered by :meth:`solve_step`: record it, return the input (nu,).

        Parameters
        ----------
        last : LastStep
            A certified answer of :meth:`solve_step` (or :meth:`certify_step`) for this
            controller's next step.
        """
        if not isinstance(last, LastStep) or not last.certified \
                or last.solution.status != "optimal":  # fmt: skip
            raise ValidationError("take_step needs a certified answer of solve_step or "
                                  "certify_step")  # fmt: skip
        self._last = last
        self._log.add(_log_entry(self._stage, last))
        self._stage += 1
        self.applied_input = _first_input(last)
        return self.applied_input

    def _solve_or_soften(self, remaining: int, x: np.ndarray, online: dict,
                         trial: bool = False) -> LastStep:  # fmt: skip
        """Solve the step; with ``on_infeasible="soften"`` a failed one again, softened."""
        try:
            last = self._steps.solve(remaining, False, x, online, self.feasibility_tol, trial)
            failed = last.solution.status != "optimal"
        except InfeasibleError:  # e.g. bounds empty by intersection, caught before PIQP
            if self.on_infeasible != "soften":
                raise
            failed = True
        if failed and self.on_infeasible == "soften":
            return self._softened(remaining, x, online, trial)
        return last

    def _softened(self, remaining: int, x: np.ndarray, online: dict, trial: bool = False):
        """Solve the step with soft constraints (``on_infeasible="soften"``), marked so."""
        soft = self._steps.solve(remaining, True, x, online, self.feasibility_tol, trial)
        return replace(soft, fallback=True)

    def _kernel_step(self, x: Any) -> np.ndarray | None:
        """Take the step on its horizon's :class:`AffineKernel` (None: the general path).

        Everything not certified here (an unusual ``x``, a DAQP flag other than optimal, a
        violation above the tolerance) goes to the general path, which validates, solves
        the same QP from the same warm start and judges as ever.
        """
        N = self.problem.horizon
        remaining = N if self.mode == "receding" else N - self._stage
        u_prev = self.applied_input if self._needs_data else None
        found = x_kernel_input(self.horizons, x, self.problem.nx, remaining, u_prev)
        result = None if found is None else found[0].run(found[1], self.feasibility_tol)
        if result is None:
            return None
        return self._kernel_record(found[0], remaining, found[1], result, None)

    def _data_kernel_step(self, x, u_prev, x_ref, u_ref, bounds) -> np.ndarray | None:
        """Take a step with references and bounds on a data kernel (None: general path)."""
        if self.mode != "receding":
            return None
        if not self._needs_data:
            if u_prev is not None:
                return None  # validated (and otherwise unused) on the general path
        elif u_prev is None:
            u_prev = self.applied_input
        N = self.problem.horizon
        found = data_kernel_input(self.horizons, x, self.problem.nx, N, u_prev, x_ref, u_ref,
                                  bounds)  # fmt: skip
        result = None if found is None else found[0].run(found[1], self.feasibility_tol)
        if result is None:
            return None
        # the step's data, made the general path's ``online`` dict only if last_plan asks
        return self._kernel_record(found[0], N, found[1], result, (u_prev, x_ref, u_ref, bounds))

    def _kernel_record(self, kernel, remaining, p, result, online) -> np.ndarray:
        """Record a kernel step and return its clipped input (shared by both kernels)."""
        self._last = (kernel, remaining, p, result, online)
        self._log.add(_kernel_entry(self._stage, kernel, result))
        self._stage += 1
        self.applied_input = _kernel_input(kernel, result)
        return self.applied_input

    def last_step(self) -> LastStep | None:
        """Return the last step's :class:`~msmpc.control._horizon.LastStep` (or None).

        A kernel step's record is turned into that form here, once, when first asked for.
        """
        last = self._last
        if isinstance(last, tuple):
            kernel, remaining, p, result, online = last
            h = self.horizons[(remaining, False)]
            last = self._last = kernel_last_step(kernel, h.problem, h.qp, p, result, online,
                                                 self.feasibility_tol)  # fmt: skip
        return last

    @property
    def last_plan(self) -> Plan | None:
        """The certified :class:`Plan` of the last step (built on demand), or ``None``."""
        last = self.last_step()
        return None if last is None else _plan_of(last, self._needs_data)


def _plan_of(last: LastStep, needs_data: bool) -> Plan:
    """Return the certified :class:`Plan` of a controller's last step."""
    qp, b, sol, data = last.qp, last.b, last.solution, last.data
    if isinstance(sol, CondensedSolution) and data is None and (last.online or needs_data):
        # the affine fast path skipped the stepped QP: build it for the certificates
        data = step_data(last.problem, last.x, **last.online)
        qp = step_qp(qp, data)
        b = qp.b
        sol = replace(sol, qp=qp, rhs=b)
    elif b is None:
        b = sol.b
    return Plan.from_solution(last.problem, qp, b, sol, last.path, data=data)


def step_keywords(
    problem: MultiStageProblem,
    mode: str,
    remaining: int,
    needs_data: bool,
    applied: Any,
    *,
    u_prev: Any = None,
    x_ref: Any = None,
    u_ref: Any = None,
    bounds: Any = None,
    disturbance_bounds: Any = None,
    y_ref: Any = None,
    dynamics_offset: Any = None,
) -> dict:
    """Return the keyword data of a controller's step for :func:`~msmpc.qp.step_data`.

    ``applied`` is the controller's last input, the default ``u_prev`` (used only by a
    problem with rate terms, ``needs_data``); in shrinking mode whole-horizon references
    and per-stage bounds are sliced to the ``remaining`` stages.
    """
    online: dict[str, Any] = {}
    if (
        u_prev is None
        and x_ref is None
        and u_ref is None
        and bounds is None
        and disturbance_bounds is None
        and y_ref is None
        and dynamics_offset is None
    ):  # the common step: only the controller's own last input
        if needs_data and applied is not None:
            online["u_prev"] = applied
        return online
    given = u_prev is not None
    if u_prev is None:
        u_prev = applied
    if u_prev is not None and needs_data:  # only a problem with rate terms uses it
        online["u_prev"] = u_prev
    elif given:  # unused, still checked (the controller's own input needs no check)
        _check_input("u_prev", u_prev, problem.nu)
    start = problem.horizon - remaining
    refs = (
        ("x_ref", x_ref, remaining + 1),
        ("u_ref", u_ref, remaining),
        ("y_ref", y_ref, remaining + 1),
    )
    for name, val, rows in refs:
        if val is None:
            continue
        arr = np.asarray(val, dtype=float) if not isinstance(val, str) else val
        if (
            mode == "shrinking"
            and start
            and isinstance(arr, np.ndarray)
            and arr.ndim == 2
            and arr.shape[0] == rows + start
        ):
            arr = arr[start:]  # a whole-horizon reference, sliced to the tail
        online[name] = arr
    if bounds is not None:
        online["bounds"] = _slice_bounds(bounds, start) if mode == "shrinking" else bounds
    if disturbance_bounds is not None:
        online["disturbance_bounds"] = disturbance_bounds
    if dynamics_offset is not None:
        online["dynamics_offset"] = dynamics_offset
    return online


def _measured_state(x: Any, nx: int) -> np.ndarray:
    """``x`` validated as a finite float vector of shape (nx,) (a copy; fast for arrays)."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (nx,) and all_finite(x):
        return x.copy()
    x = check_finite("x", as_array("x", x))
    if x.shape != (nx,):
        raise ShapeError(f"x must have shape ({nx},), got {x.shape}")
    return x


def _slice_bounds(bounds: Any, start: int) -> Any:
    """Per-stage bound arrays of the whole horizon, sliced to the tail from ``start``."""
    if not isinstance(bounds, dict) or not start:
        return bounds
    out = {}
    for key, val in bounds.items():
        arr = np.asarray(val, dtype=float)
        out[key] = arr[start:] if arr.ndim == 2 and key.startswith("u") else val
    return out


def _check_input(name: str, value: Any, nu: int) -> None:
    """Validate an input vector the problem does not use (shape and finiteness only)."""
    arr = check_finite(name, as_array(name, value)).reshape(-1)
    if arr.shape != (nu,):
        raise ShapeError(f"{name} must have shape ({nu},), got {np.shape(value)}")


def _checked_max_records(max_records: Any) -> int:
    if isinstance(max_records, bool) or not isinstance(max_records, (int, np.integer)) \
            or max_records < 1:  # fmt: skip
        raise ValidationError(f"max_records must be an integer >= 1, got {max_records!r}")
    return int(max_records)


def _log_entry(stage: int, last: LastStep) -> tuple:
    """Return the :class:`StepRecord` fields of a general-path step."""
    sol, slack = last.solution, last.qp.index.slack
    max_slack = float(np.max(sol.variable(slack))) if slack.size else 0.0
    return (stage, sol.status, sol.solver_status, sol.solve_time, sol.setup_time,
            sol.iterations, last.fallback, max_slack, last.path,
            getattr(sol, "attempts", ()))  # fmt: skip


def _kernel_entry(stage: int, kernel: Any, result: tuple) -> tuple:
    """Return the :class:`StepRecord` fields of a kernel step."""
    w, _, flag, iterations, setup_time, solve_time, _ = result
    slack = kernel.slack_w
    return (stage, "optimal", FLAG_TEXT[flag], solve_time, setup_time, iterations, False,
            0.0 if slack is None else float(np.max(w[slack])), "daqp")  # fmt: skip


def _kernel_input(kernel: Any, result: tuple) -> np.ndarray:
    """Return a kernel step's first input (certified within tol: its rounding clipped)."""
    w, inside = result[0], result[-1]
    u = w[kernel.first_input]
    return u if inside else kernel.clip_input(u)


def _first_input(last: LastStep) -> np.ndarray:
    """Return the certified first input, clipped to the stage-0 bounds (rounding only)."""
    sol = last.solution
    data = last.data
    lo, up = last.problem.input_bounds if data is None else (data.u_min, data.u_max)
    if isinstance(sol, CondensedSolution):
        u = sol.w[sol.condensed.first_input]
    else:
        u = sol.variable(last.qp.index.u[0, 0])
    return np.minimum(np.maximum(u, lo[0]), up[0])


def _same_structure(new: MultiStageProblem, old: MultiStageProblem) -> MultiStageProblem:
    """Return ``new`` if it has ``old``'s (S, nx, nu, controls), else raise."""
    sizes = [(p.n_scenarios, p.nx, p.nu, p.n_controls) for p in (new, old)]
    if sizes[0] != sizes[1]:
        raise ValidationError(
            "update_systems needs systems of the same structure: (S, nx, nu, controls) "
            f"{sizes[0]} != {sizes[1]}"
        )
    return new


def _check_step_data(data: dict[str, Any]) -> None:
    unknown = set(data) - STEP_DATA
    if unknown:
        raise UnknownOptionError(f"unknown step data {sorted(unknown)}; known: {sorted(STEP_DATA)}")


def _needs_step_data(problem: MultiStageProblem) -> bool:
    """Whether the QP data depend on ``u_prev`` (then every step goes through step_qp)."""
    sc = problem.stage_cost
    return problem.has_rate_bounds or (sc is not None and sc.R_delta is not None)


def _check_problem(problem: Any) -> None:
    if not isinstance(problem, MultiStageProblem):
        raise ValidationError(f"problem must be a MultiStageProblem, got {type(problem).__name__}")
    if problem.n_scenarios > 1 and problem.tree.shared_stages < 1:
        raise ValidationError(
            "MPC applies one control to the plant: with several scenarios the robust "
            f"horizon must be >= 1 stage, got robust_horizon={problem.robust_horizon!r}"
        )


def _checked_initial_input(initial_input: Any, nu: int) -> np.ndarray | None:
    if initial_input is None:
        return None
    initial_input = check_finite("initial_input", as_array("initial_input", initial_input))
    if initial_input.shape != (nu,):
        raise ShapeError(f"initial_input must have shape ({nu},), got {initial_input.shape}")
    return initial_input
