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
certify the answer, so the kernel changes a step's time, never its result.

* ``mode="receding"`` — the same N-stage problem every step.
* ``mode="shrinking"`` — step t solves the tail problem over stages t..N-1
  (:meth:`MultiStageProblem.shrink`), with robust horizon ``min(r, N - t)``.

Infeasibility is never hidden: with ``on_infeasible="raise"`` (default) a failed step raises
:class:`~msmpc.errors.SolverError` carrying the solver status; with ``"soften"`` the step is
solved again with soft state and terminal constraints (exact L1 penalty
``problem.soft_penalty``), and the step record says so.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .._validation import all_finite, as_array, check_choice, check_finite
from ..errors import (
    InfeasibleError,
    MSMPCError,
    ShapeError,
    SolverError,
    ValidationError,
)
from ..problem.multistage import MultiStageProblem
from ..qp.assembly import TreeQP, assemble
from ..qp.certificate import FEASIBILITY_TOL, certify
from ..qp.diagnostics import raise_for_status
from ..qp.equilibration import is_well_scaled
from ..qp.reduced import ReducedQP, reduce_qp
from ..qp.stepping import step_data, step_qp
from ..solvers.affine_kernel import AffineKernel
from ..solvers.auto import native_candidates, prefers_condensed, prefers_reduced, reduction_pays
from ..solvers.certified import solve_certified
from ..solvers.daqp_backend import (
    FLAG_TEXT,
    CondensedSolution,
    DAQPWorkspace,
    affine_data,
)
from ..solvers.piqp_backend import PIQPWorkspace
from ..solvers.reduced_piqp import ReducedWorkspace
from ..solvers.registry import check_solver
from ..solvers.solution import variable_values
from . import shared_structure
from .plan import Plan

__all__ = ["MAX_RECORDS", "MODES", "MPC", "StepRecord"]

#: Default number of step records a receding controller keeps (``MPC(max_records=...)``).
MAX_RECORDS = 10_000

MODES = ("receding", "shrinking")
ON_INFEASIBLE = ("raise", "soften")


@dataclass(frozen=True)
class StepRecord:
    """What happened in one controller step.

    ``fallback``: the step was solved again with soft constraints (``on_infeasible=
    "soften"``).  ``attempts``: the solves of the certificate's fallback chain when the
    first answer was not certified (:func:`~msmpc.solvers.solve_certified`), each
    ``"backend[, scaling]: status"``; empty when the first answer was certified.
    """

    stage: int
    status: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int
    fallback: bool
    max_slack: float
    solver: str = "piqp"
    attempts: tuple[str, ...] = ()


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
        ``"auto"`` (default): per horizon length, the condensed DAQP path for small QPs
        and the sparse PIQP path otherwise, by the rule of :mod:`msmpc.solvers.auto`;
        ``"daqp"`` / ``"piqp"`` force one of the two cached native paths; another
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
        if not isinstance(problem, MultiStageProblem):
            raise ValidationError(
                f"problem must be a MultiStageProblem, got {type(problem).__name__}"
            )
        check_choice("mode", mode, MODES)
        check_choice("on_infeasible", on_infeasible, ON_INFEASIBLE)
        check_solver(solver)
        if problem.n_scenarios > 1 and problem.tree.shared_stages < 1:
            raise ValidationError(
                "MPC applies one control to the plant: with several scenarios the robust "
                f"horizon must be >= 1 stage, got robust_horizon={problem.robust_horizon!r}"
            )
        self.problem = problem
        self.mode = mode
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        self._candidates = native_candidates(solver, self.solver_options)
        self._paths: dict[tuple[int, bool], str] = {}
        self._daqp: DAQPWorkspace | None = None
        self._affine: dict[tuple[int, bool, bool], Any] = {}
        self._kernels: dict[tuple[int, bool], AffineKernel] = {}  # (remaining, has u_prev)
        self._data_kernels: dict[tuple, AffineKernel] = {}  # (remaining, has u_prev, signature)
        self._reductions: dict[tuple[int, bool], tuple[Any, ...]] = {}
        self._store: dict | bool | None = True  # shared structure: True until looked up
        self.on_infeasible = on_infeasible
        self.workspaces: dict[Any, PIQPWorkspace] = {} if workspaces is None else workspaces
        self._well_scaled: dict[bool, bool] = {}  # per soft flag, from the first QP solved
        self._kernel_ok: bool | None = None  # kernels certify this problem (decided once)
        self._qps: dict[tuple[int, bool], tuple[MultiStageProblem, TreeQP]] = {}
        self._previous_qps: dict[tuple[int, bool], TreeQP] = {}  # patterns for update_systems
        self._stage = 0
        self._last: tuple[Any, ...] | None = None
        self._records: list[StepRecord] = []
        if isinstance(max_records, bool) or not isinstance(max_records, (int, np.integer)) \
                or max_records < 1:  # fmt: skip
            raise ValidationError(f"max_records must be an integer >= 1, got {max_records!r}")
        self.max_records = int(max_records)
        self._pending: list[tuple[Any, ...]] = []  # fields of records not built yet
        self.feasibility_tol = FEASIBILITY_TOL
        if initial_input is not None:
            initial_input = check_finite("initial_input", as_array("initial_input", initial_input))
            if initial_input.shape != (problem.nu,):
                raise ShapeError(
                    f"initial_input must have shape ({problem.nu},), got {initial_input.shape}"
                )
        self.initial_input = initial_input
        self.applied_input = initial_input
        sc = problem.stage_cost
        # problems whose QP data depend on u_prev go through step_qp at every step
        self._needs_data = problem.has_rate_bounds or (sc is not None and sc.R_delta is not None)

    @property
    def daqp_workspace(self) -> DAQPWorkspace | None:
        """The condensed path's workspace (``None`` until a step takes that path)."""
        return self._daqp

    @property
    def records(self) -> list[StepRecord]:
        """One :class:`StepRecord` per step since the last :meth:`reset`."""
        if self._pending:  # built on access: a frozen record costs microseconds per step
            keep = self._pending[-self.max_records :] if self.mode == "receding" else self._pending
            self._records.extend(StepRecord(*fields) for fields in keep)
            self._pending.clear()
            if self.mode == "receding" and len(self._records) > self.max_records:
                del self._records[: len(self._records) - self.max_records]
        return self._records

    def _bound_pending(self) -> None:
        """Keep the unbuilt records of a receding controller within ``max_records``."""
        if len(self._pending) > 2 * self.max_records and self.mode == "receding":
            del self._pending[: len(self._pending) - self.max_records]
            self._records.clear()  # older than every pending one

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
        """Start again at stage 0 (assembled QPs and solver workspaces are kept)."""
        self._stage = 0
        self._last = None
        self.applied_input = self.initial_input
        self._records, self._pending = [], []
        if self._daqp is not None:
            self._daqp.forget_warm_start()  # every run starts from the same state

    def update_systems(self, systems: Any) -> None:
        """Replace the problem's systems by others of the same structure (same count, sizes).

        The next steps' QPs are re-assembled with the new matrices only (the pattern is
        kept), so the PIQP workspaces are updated in place, not set up again; the
        condensed path condenses the new matrices.  Used by successive linearisation
        (:class:`~msmpc.control.SuccessiveLinearizationMPC`).
        """
        new = self.problem.with_systems(systems)
        old = self.problem
        if (new.n_scenarios, new.nx, new.nu, new.n_controls) != (
            old.n_scenarios,
            old.nx,
            old.nu,
            old.n_controls,
        ):
            raise ValidationError(
                "update_systems needs systems of the same structure: (S, nx, nu, controls) "
                f"{(new.n_scenarios, new.nx, new.nu, new.n_controls)} != "
                f"{(old.n_scenarios, old.nx, old.nu, old.n_controls)}"
            )
        self.problem = new
        self._store = None  # re-linearised matrices: this controller's own from now on
        self._previous_qps.update({key: qp for key, (_, qp) in self._qps.items()})
        self._qps.clear()
        self._affine.clear()
        self._kernels.clear()
        self._data_kernels.clear()
        self._reductions.clear()
        if self._daqp is not None:
            self._daqp.forget_matrices()
        for ws in self.workspaces.values():
            ws.keep_scaling = True  # the first scaling stays exact for the new matrices

    def _qp_for(self, remaining: int, soft: bool) -> tuple[MultiStageProblem, TreeQP]:
        key = (remaining, soft)
        if key not in self._qps:
            ws = self.workspaces.get(key)
            like = self._previous_qps.get(key) or (ws.last_qp if ws is not None else None)
            shared = self._structure_key() if like is None else None
            hit = shared_structure.lookup(shared, key) if shared is not None else None
            if hit is None:
                prob = self.problem
                if self.mode == "shrinking":
                    prob = prob.shrink(prob.horizon - remaining)
                if soft:
                    prob = prob.with_options(soft_state=True, soft_terminal=True)
                hit = (prob, assemble(prob, like=like))
                if shared is not None:
                    shared_structure.remember(shared, key, hit, _entries(hit[1]))
            self._qps[key] = hit
        return self._qps[key]

    def _structure_key(self) -> bytes | None:
        """Return this problem's key of :mod:`msmpc.control.shared_structure` (None: not shared)."""
        if self._store is True:
            self._store = shared_structure.problem_key(self.problem, self.mode)
        return self._store

    def _reduced_workspace(self, key, qp: TreeQP, ws: PIQPWorkspace) -> Any:
        """Set PIQP up on ``qp`` reduced (None: not reduced); the reduction shared if it can.

        Only the reduction of the shared QP itself is shared: a stepped QP's vector pattern
        (hence its reduction) depends on its data.
        """
        shared = self._structure_key()
        mine = shared is not None and shared_structure.lookup(shared, key, (None, None))[1] is qp
        rkey = ("reduced", *key)
        reduced = shared_structure.lookup(shared, rkey, _UNREDUCED) if mine else _UNREDUCED
        if reduced is _UNREDUCED:
            reduced = _reduction(qp)
            if mine:
                size = 0 if reduced is None else reduced.Z_s.size + reduced.P.nnz + reduced.A.nnz
                shared_structure.remember(shared, rkey, reduced, size)
        return None if reduced is None else ReducedWorkspace(reduced, ws.settings)

    def _solve(self, remaining: int, soft: bool, x: np.ndarray, online: dict) -> tuple[Any, ...]:
        prob, qp = self._qp_for(remaining, soft)
        path = self._path_for(remaining, soft, qp)
        if path == "daqp" and set(online) <= {"u_prev"}:
            sol = self._solve_affine(remaining, soft, prob, qp, x, online.get("u_prev"))
            if sol.status == "optimal":
                return prob, qp, None, sol, None, path  # b: sol.b, on demand
        if online or self._needs_data:
            data = step_data(prob, x, **online)
            stepped = step_qp(qp, data)
            b = stepped.b
            if not _only_b_differs(stepped, qp):
                qp = stepped  # else: the cached object, so the workspace updates b alone
        else:
            data, b = None, qp.with_initial_state(x)
        verdict = path == "daqp"
        if verdict:
            sol = self._daqp.solve(qp, b, warm_start="shift")
            sol = certify(qp, b, sol, self.feasibility_tol)
            if sol.status == "optimal":
                if not soft and set(online) - {"u_prev"} and self._kernel_certifies(qp):
                    self._add_data_kernel(remaining, prob, self._qp_for(remaining, soft)[1],
                                          x, online)  # fmt: skip
                return prob, qp, b, sol, data, path
            path = "piqp"  # a verdict other than optimal is PIQP's, certified as ever
        ws = None
        if path == "piqp":
            key = (remaining, soft)
            if key not in self.workspaces:
                self.workspaces[key] = PIQPWorkspace(**self._options_for("piqp"))
            ws = self.workspaces[key]
            sol = None if verdict else self._solve_reduced(key, qp, b, ws)
            if sol is not None:
                return prob, qp, b, sol, data, path
        sol = solve_certified(
            qp, b, solver=path, solver_options=self._options_for(path), workspace=ws,
            equilibrate=self._needs_scaling(qp, soft, path), tol=self.feasibility_tol,
        )  # fmt: skip
        return prob, qp, b, sol, data, path

    def _solve_reduced(self, key, qp: TreeQP, b: np.ndarray, ws: PIQPWorkspace) -> Any:
        """Solve ``auto``'s PIQP step on the reduced QP; None: the full sparse QP decides.

        Only an answer certified optimal on the tree QP is returned; any other outcome
        (another status, a certificate that fails, a QP whose vectors observe an eliminated
        state) is left to the full sparse QP, which gives every verdict.
        """
        if self.solver != "auto" or self._needs_scaling(qp, key[1], "piqp"):
            return None
        ids = (id(qp.P), id(qp.A), id(qp.G))
        hit = self._reductions.get(key)
        if hit is None or hit[0] != ids:  # hit[1] keeps those matrices (and ids) alive
            hit = self._reductions[key] = (ids, qp, self._reduced_workspace(key, qp, ws))
        red = hit[2]
        if red is None or not red.reduced.applies_to(qp):
            return None
        sol = red.solve(qp, b)
        if sol.status != "optimal":
            return None
        sol = certify(qp, b, sol, self.feasibility_tol)
        return sol if sol.status == "optimal" else None

    def _solve_affine(self, remaining, soft, prob, qp, x, u_prev) -> Any:
        """Solve condensed from the affine map of (x, u_prev), warm-started and shifted."""
        key = (remaining, soft, u_prev is not None)
        aff = self._affine.get(key)
        if aff is None:
            nx = prob.nx

            def qp_at(p):
                data = step_data(prob, p[:nx], u_prev=p[nx:] if p.size > nx else None)
                return step_qp(qp, data)

            n_par = nx + (prob.nu if u_prev is not None else 0)
            aff = self._affine[key] = affine_data(self._daqp, qp_at, n_par)
        if u_prev is None:
            p = x
        else:
            u_prev = check_finite("u_prev", as_array("u_prev", u_prev)).reshape(-1)
            if u_prev.shape != (prob.nu,):
                raise ShapeError(f"u_prev must have shape ({prob.nu},), got {u_prev.shape}")
            p = np.concatenate([x, u_prev])
        sol = self._daqp.solve_affine(aff, p, x, warm_start="shift")
        # the QP as stated at this step: u_prev enters its vectors (x only its b)
        if u_prev is not None:
            sol = replace(sol, qp=step_qp(qp, step_data(prob, x, u_prev=u_prev)))
        sol = certify(sol.qp, sol.b, sol, self.feasibility_tol)
        key = (remaining, u_prev is not None)
        if not soft and sol.status == "optimal" and key not in self._kernels \
                and self._kernel_certifies(qp):  # fmt: skip
            u_lo, u_up = prob.input_bounds
            self._kernels[key] = AffineKernel(self._daqp, aff, u_lo[0], u_up[0])
        return sol

    def _kernel_certifies(self, qp: TreeQP) -> bool:
        """Whether a kernel's absolute check is this QP's certificate (decided once).

        The kernel judges bounds and rows in absolute terms and relies on DAQP's exact
        stationarity and multiplier signs, which hold on a well-scaled, positive definite
        condensed QP (the ``auto`` rule's condition).  A badly scaled QP forced onto DAQP
        takes the general path at every step, each answer certified in full.
        """
        if self._kernel_ok is None:
            from ..solvers.auto import COST_LIMIT

            self._kernel_ok = is_well_scaled(qp, cost_limit=COST_LIMIT)
        # a singular condensed Hessian (soft slacks): DAQP's proximal iterations end near,
        # not at, the minimiser — every such answer is certified in full
        return self._kernel_ok and self._daqp.condensed(qp).positive_definite

    def _options_for(self, path: str) -> dict[str, Any]:
        return self.solver_options if path in self._candidates else {}

    def _path_for(self, remaining: int, soft: bool, qp: TreeQP) -> str:
        """Return the backend of one horizon length: fixed, or chosen once by ``auto``."""
        key = (remaining, soft)
        path = self._paths.get(key)
        if path is not None:
            return path
        if self.solver not in ("auto", "daqp"):
            path = self.solver
        elif self._candidates == ("piqp",):
            path = "piqp"
        elif self.solver == "daqp" or prefers_condensed(qp):
            path = "daqp"
            if self._daqp is None:
                self._daqp = DAQPWorkspace(**self._options_for("daqp"))
            if self.solver == "auto" and not self._daqp.condensed(qp).positive_definite:
                path = "piqp"
        else:
            path = "piqp"
        self._paths[key] = path
        return path

    def _needs_scaling(self, qp: TreeQP, soft: bool, path: str) -> bool:
        """Whether the solve may equilibrate: decided on the controller's first QP for PIQP.

        A well-scaled full-horizon QP has well-scaled tails (their rows and columns are its
        own), so a shrinking controller checks once instead of at every stage.
        """
        if path != "piqp":
            return True
        if soft not in self._well_scaled:
            self._well_scaled[soft] = is_well_scaled(qp)
        return not self._well_scaled[soft]

    def _online(
        self,
        remaining: int,
        u_prev,
        x_ref,
        u_ref,
        bounds,
        disturbance_bounds,
        y_ref=None,
        dynamics_offset=None,
    ) -> dict:
        """Keyword data of this step; references are sliced to the remaining horizon."""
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
            if self._needs_data and self.applied_input is not None:
                online["u_prev"] = self.applied_input
            return online
        given = u_prev is not None
        if u_prev is None:
            u_prev = self.applied_input
        if u_prev is not None and self._needs_data:  # only a problem with rate terms uses it
            online["u_prev"] = u_prev
        elif given:  # unused, still checked (the controller's own input needs no check)
            _check_input("u_prev", u_prev, self.problem.nu)
        start = self.problem.horizon - remaining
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
                self.mode == "shrinking"
                and start
                and isinstance(arr, np.ndarray)
                and arr.ndim == 2
                and arr.shape[0] == rows + start
            ):
                arr = arr[start:]  # a whole-horizon reference, sliced to the tail
            online[name] = arr
        if bounds is not None:
            online["bounds"] = _slice_bounds(bounds, start) if self.mode == "shrinking" else bounds
        if disturbance_bounds is not None:
            online["disturbance_bounds"] = disturbance_bounds
        if dynamics_offset is not None:
            online["dynamics_offset"] = dynamics_offset
        return online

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
        if (
            (self._kernels or self._data_kernels)
            and disturbance_bounds is None
            and y_ref is None
            and dynamics_offset is None
        ):
            if u_prev is None and x_ref is None and u_ref is None and bounds is None:
                u = self._kernel_step(x)  # the common step, on the condensed kernel
            elif self._data_kernels:
                u = self._data_kernel_step(x, u_prev, x_ref, u_ref, bounds)
            else:
                u = None
            if u is not None:
                return u
        x = _measured_state(x, self.problem.nx)
        N = self.problem.horizon
        if self.mode == "shrinking":
            if self._stage >= N:
                raise ValidationError(
                    f"shrinking-horizon MPC is at its end: {self._stage} steps taken, horizon {N}"
                )
            remaining = N - self._stage
        else:
            remaining = N
        online = self._online(
            remaining, u_prev, x_ref, u_ref, bounds, disturbance_bounds, y_ref, dynamics_offset
        )
        try:
            try:
                prob, qp, b, sol, data, path = self._solve(remaining, False, x, online)
                failed = sol.status != "optimal"
            except InfeasibleError:  # e.g. bounds empty by intersection, caught before PIQP
                if self.on_infeasible != "soften":
                    raise
                failed = True
            fallback = False
            if failed and self.on_infeasible == "soften":
                prob, qp, b, sol, data, path = self._solve(remaining, True, x, online)
                fallback = True
            raise_for_status(sol, path, qp)
        except SolverError as exc:
            raise type(exc)(
                f"MPC step {self._stage}: {exc}", status=exc.status, solver=exc.solver
            ) from exc
        except MSMPCError as exc:
            raise type(exc)(f"MPC step {self._stage}: {exc}") from exc
        self._last = (prob, qp, b, sol, data, path, x, online)
        slack = qp.index.slack
        max_slack = float(np.max(variable_values(sol, slack))) if slack.size else 0.0
        self._pending.append(
            (self._stage, sol.status, sol.solver_status, sol.solve_time, sol.setup_time,
             sol.iterations, fallback, max_slack, path, getattr(sol, "attempts", ()))
        )  # fmt: skip
        self._bound_pending()
        self._stage += 1
        if data is None:
            u_lo, u_up = prob.input_bounds
            lo, up = u_lo[0], u_up[0]
        else:
            lo, up = data.u_min[0], data.u_max[0]
        # certified within tol: clip the rounding
        if isinstance(sol, CondensedSolution):
            u = sol.w[sol.condensed.first_input]
        else:
            u = variable_values(sol, qp.index.u[0, 0])
        u = np.minimum(np.maximum(u, lo), up)
        self.applied_input = u
        return u

    def _kernel_step(self, x: Any) -> np.ndarray | None:
        """Take the step on its horizon's :class:`AffineKernel` (None: the general path).

        Everything not certified here (an unusual ``x``, a DAQP flag other than optimal, a
        violation above the tolerance) goes to the general path, which validates, solves
        the same QP from the same warm start and judges as ever.
        """
        prob = self.problem
        if not (
            type(x) is np.ndarray
            and x.dtype == np.float64
            and x.shape == (prob.nx,)
            and all_finite(x)
        ):
            return None
        remaining = prob.horizon if self.mode == "receding" else prob.horizon - self._stage
        u_prev = self.applied_input if self._needs_data else None
        kernel = self._kernels.get((remaining, u_prev is not None))
        if kernel is None:
            return None
        nx = prob.nx
        p = np.empty(kernel.n_parameters + 1)  # [x, (u_prev,) 1]: also the step's record
        p[:nx] = x
        if u_prev is not None:
            p[nx:-1] = u_prev
        p[-1] = 1.0
        result = kernel.run(p, self.feasibility_tol)
        if result is None:
            return None
        return self._kernel_record(kernel, remaining, p, result, None)

    def _kernel_record(self, kernel, remaining, p, result, online) -> np.ndarray:
        """Record a kernel step and return its clipped input (shared by both kernels)."""
        w, _, flag, iterations, setup_time, solve_time, inside = result
        self._last = (kernel, remaining, p, result, online)
        slack = kernel.slack_w
        self._pending.append(
            (self._stage, "optimal", FLAG_TEXT[flag], solve_time, setup_time, iterations,
             False, 0.0 if slack is None else float(np.max(w[slack])), "daqp")
        )  # fmt: skip
        if len(self._pending) > 2 * self.max_records:
            self._bound_pending()
        self._stage += 1
        u = w[kernel.first_input]
        if not inside:  # certified within tol: clip the rounding
            u_min, u_max = kernel.input_bounds()
            np.maximum(u, u_min, out=u)
            np.minimum(u, u_max, out=u)
        self.applied_input = u
        return u

    def _data_kernel_step(self, x, u_prev, x_ref, u_ref, bounds) -> np.ndarray | None:
        """Take a step with references and bounds on a data kernel (None: general path).

        Only float64 arrays (and float bounds) of a shape seen before on this horizon, all
        finite, in receding mode; the parameter vector is ``[x, (u_prev,) x_ref, u_ref,
        bounds..., 1]`` in :func:`_data_signature`'s order.
        """
        if self.mode != "receding" or type(x) is not np.ndarray or x.dtype != np.float64:
            return None
        if not self._needs_data:
            if u_prev is not None:
                return None  # validated (and otherwise unused) on the general path
        elif u_prev is None:
            u_prev = self.applied_input
        signature, parts = _data_signature(x_ref, u_ref, bounds)
        if signature is None:
            return None
        remaining = self.problem.horizon
        kernel = self._data_kernels.get((remaining, u_prev is not None, signature))
        if kernel is None or x.shape != (self.problem.nx,):
            return None
        head = [x] if u_prev is None else [x, np.asarray(u_prev, dtype=float).reshape(-1)]
        p = np.concatenate([*head, *parts, _ONE])
        if p.size != kernel.n_parameters + 1 or not all_finite(p):
            return None
        result = kernel.run(p, self.feasibility_tol)
        if result is None:
            return None
        # the step's data, made the general path's ``online`` dict only if last_plan asks
        return self._kernel_record(kernel, remaining, p, result, (u_prev, x_ref, u_ref, bounds))

    def _add_data_kernel(self, remaining, prob, qp, x, online) -> None:
        """Probe the affine map of this step's kind of data and keep it as a kernel."""
        u_prev = online.get("u_prev")
        signature, parts = _data_signature(
            online.get("x_ref"), online.get("u_ref"), online.get("bounds")
        )
        if signature is None or self.mode != "receding":
            return
        key = (remaining, u_prev is not None, signature)
        head = [x] if u_prev is None else [x, u_prev]
        at = np.concatenate([*head, *parts])
        if key in self._data_kernels or at.size > MAX_DATA_PARAMETERS:
            return
        try:
            aff = affine_data(
                self._daqp, _data_probe(prob, qp, signature, [a.size for a in head]),
                at.size, fixed_spread=False, at=at, steps=_probe_steps(signature, parts, at.size),
            )  # fmt: skip
        except MSMPCError:  # data that cannot be probed (e.g. a finiteness pattern)
            return
        u_lo, u_up = prob.input_bounds
        self._data_kernels[key] = AffineKernel(
            self._daqp, aff, u_lo[0], u_up[0], moving_bounds=bool(signature[2])
        )

    def _from_kernel(self, kernel: AffineKernel, remaining: int, p, result, online) -> tuple:
        """Build the general path's ``_last`` of a kernel step (its solution made now)."""
        w, lam, flag, iterations, setup_time, solve_time, _ = result
        prob, qp = self._qps[(remaining, False)]
        x = p[: prob.nx].copy()
        lower, upper = kernel.bounds_at(p)
        nw = kernel.condensed.n_variables
        sol = CondensedSolution(
            w, lam[:nw], lam[nw:], kernel.condensed, kernel.data.qp, x, lower, upper,
            "optimal", FLAG_TEXT[flag], solve_time, setup_time, iterations,
        ).certified(self.feasibility_tol)  # fmt: skip
        if online is None:  # the x-only kernel: u_prev is the rest of p
            online = {"u_prev": p[prob.nx : -1].copy()} if p.size > prob.nx + 1 else {}
        else:  # a data kernel's (u_prev, x_ref, u_ref, bounds)
            online = dict(zip(("u_prev", "x_ref", "u_ref", "bounds"), online, strict=True))
            online = {k: v for k, v in online.items() if v is not None}
        return prob, qp, None, sol, None, "daqp", x, online

    def last_step(self) -> tuple | None:
        """Return the last step's ``(prob, qp, b, sol, data, path, x, online)`` (or None).

        A kernel step's record is turned into that form here, once, when first asked for.
        """
        last = self._last
        if last is not None and isinstance(last[0], AffineKernel):
            last = self._last = self._from_kernel(*last)
        return last

    @property
    def last_plan(self) -> Plan | None:
        """The certified :class:`Plan` of the last step (built on demand), or ``None``."""
        last = self.last_step()
        if last is None:
            return None
        prob, qp, b, sol, data, path, x, online = last
        if isinstance(sol, CondensedSolution) and data is None and (online or self._needs_data):
            # the affine fast path skipped the stepped QP: build it for the certificates
            from dataclasses import replace

            data = step_data(prob, x, **online)
            qp = step_qp(qp, data)
            b = qp.b
            sol = replace(sol, qp=qp, rhs=b)
        elif b is None:
            b = sol.b
        return Plan.from_solution(prob, qp, b, sol, path, data=data)


#: Largest parameter vector of a data kernel (one probe of the data path per entry).
MAX_DATA_PARAMETERS = 256

_FLOAT64 = np.dtype(np.float64)
_ONE = np.ones(1)


def _data_signature(x_ref, u_ref, bounds) -> tuple[Any, list[np.ndarray]]:
    """Return the kind of a step's data (shapes, bound names) and its arrays, or (None, [])."""
    parts = []
    shapes = [None, None]
    for i, arr in enumerate((x_ref, u_ref)):
        if arr is not None:
            if type(arr) is not np.ndarray or arr.dtype != _FLOAT64:
                return None, []
            shapes[i] = arr.shape
            parts.append(arr.ravel())
    if bounds is None:
        return (shapes[0], shapes[1], None), parts
    if type(bounds) is not dict:
        return None, []
    items = []
    for key in sorted(bounds) if len(bounds) > 1 else bounds:
        val = bounds[key]
        if type(val) is float:
            items.append((key, ()))
            parts.append(np.array([val]))
        elif type(val) is np.ndarray and val.dtype == _FLOAT64:
            items.append((key, val.shape))
            parts.append(val.ravel())
        else:
            return None, []
    return (shapes[0], shapes[1], tuple(items)), parts


def _data_probe(prob, qp: TreeQP, signature, head_sizes: list[int]):
    """Return ``p ->`` the stepped QP of ``p = [x, (u_prev,) x_ref, u_ref, bounds...]``."""
    x_shape, u_shape, bound_sig = signature
    shapes = [(n,) for n in head_sizes] + [s for s in (x_shape, u_shape) if s is not None]
    shapes += [s for _, s in bound_sig or ()]
    offsets = np.cumsum([0, *(int(np.prod(s)) for s in shapes)])

    def qp_at(p: np.ndarray) -> TreeQP:
        chunks = iter(p[offsets[i] : offsets[i + 1]].reshape(s) for i, s in enumerate(shapes))
        x = next(chunks)
        data = {"u_prev": next(chunks)} if len(head_sizes) > 1 else {}
        for name, shape in (("x_ref", x_shape), ("u_ref", u_shape)):
            if shape is not None:
                data[name] = next(chunks)
        if bound_sig:
            data["bounds"] = {name: next(chunks) for name, _ in bound_sig}
        return step_qp(qp, step_data(prob, x, **data))

    return qp_at


def _probe_steps(signature, parts, n: int) -> np.ndarray:
    """Probe steps: +1, but -1 for lower bounds (so every probe keeps its rows non-empty)."""
    steps = np.ones(n)
    bound_sig = signature[2] or ()
    bound_parts = parts[len(parts) - len(bound_sig) :]
    start = n - sum(part.size for part in bound_parts)
    for (name, _), part in zip(bound_sig, bound_parts, strict=True):
        if name.endswith("_min"):
            steps[start : start + part.size] = -1.0
        start += part.size
    return steps


_UNREDUCED = object()


def _entries(qp: TreeQP) -> int:
    """Matrix and vector entries of ``qp`` (its size in :mod:`msmpc.control.shared_structure`)."""
    return qp.P.nnz + qp.A.nnz + qp.G.nnz + 4 * qp.n_variables


def _reduction(qp: TreeQP) -> ReducedQP | None:
    """Return ``qp`` reduced, if the rule of :mod:`msmpc.solvers.auto` says it pays."""
    if not prefers_reduced(qp):
        return None
    reduced = reduce_qp(qp)
    return reduced if reduction_pays(qp, reduced) else None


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


def _only_b_differs(stepped: TreeQP, qp: TreeQP) -> bool:
    """Whether ``step_qp`` changed nothing but ``b`` (every other array the same object)."""
    same = all(getattr(stepped, f) is getattr(qp, f) for f in ("P", "q", "G", "h", "lb", "ub"))
    return same and stepped.offset == qp.offset
