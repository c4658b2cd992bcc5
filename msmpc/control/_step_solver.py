"""The backends of a controller's steps: each horizon's path, its workspaces and kernels.

A :class:`StepSolver` answers one step's QP for :class:`~msmpc.control.MPC`: the
condensed path (its affine map and kernels), the tree interior point, PIQP on the reduced
or the full sparse QP, or another backend — certified, or, for a *trial* (a search
direction of :class:`~msmpc.SuccessiveLinearizationMPC`'s iterations), the sparse
backend's own optimum left uncertified until :meth:`StepSolver.settle` certifies it.  The
controller keeps what a step is (stage, records, softening); this keeps how it is solved.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ..qp.assembly import TreeQP
from ..qp.certificate import certify
from ..qp.equilibration import is_well_scaled
from ..qp.stepping import step_data, step_qp
from ..solvers.affine_kernel import AffineKernel
from ..solvers.auto import COST_LIMIT, native_candidates
from ..solvers.certified import settle, solve_certified, solve_qp
from ..solvers.daqp_backend import DAQPWorkspace
from ..solvers.piqp_backend import PIQPWorkspace
from ..solvers.registry import AUTO
from ._horizon import Horizon, HorizonCache, LastStep, reduced_solution, tree_solution
from ._kernels import affine_solution, build_data_kernel

__all__ = ["StepSolver"]


class StepSolver:
    """How one controller solves its steps' QPs (module docstring).

    Parameters
    ----------
    problem : MultiStageProblem
        The controller's problem.
    mode : {"receding", "shrinking"}
    solver : str
        The controller's ``solver`` (``"auto"`` or a backend's name).
    solver_options : dict
        The backend's settings.
    workspaces : dict
        PIQP workspaces keyed by (remaining horizon, soft), shareable between controllers.
    needs_data : bool
        Whether every step writes data into the QP (the problem has step-dependent terms).
    """

    def __init__(self, problem, mode: str, solver: str, solver_options: dict,
                 workspaces: dict, needs_data: bool) -> None:  # fmt: skip
        self.mode, self.solver, self.solver_options = mode, solver, solver_options
        self.workspaces, self.needs_data = workspaces, needs_data
        self.candidates = native_candidates(solver, solver_options)
        self.daqp: DAQPWorkspace | None = None
        self.tree: dict[tuple[int, bool], Any] = {}  # TreeWorkspace per horizon
        self.cache = HorizonCache(problem, mode, solver, self.candidates, workspaces,
                                  self.daqp_workspace)  # fmt: skip
        self.well_scaled: dict[bool, bool] = {}  # per soft flag, from the first QP solved
        self.kernel_ok: bool | None = None  # kernels certify this problem (decided once)
        self.n_kernels = 0

    def daqp_workspace(self) -> DAQPWorkspace:
        """Return the condensed path's workspace (created on first use)."""
        if self.daqp is None:
            self.daqp = DAQPWorkspace(**self.options_for("daqp"))
        return self.daqp

    def options_for(self, path: str) -> dict[str, Any]:
        """Return the settings a path takes: the caller's for the backend they name."""
        return self.solver_options if path in self.candidates else {}

    def update_systems(self, new) -> None:
        """Take the new systems' problem: QPs re-assembled on their patterns, kernels gone."""
        self.cache.update_systems(new)
        self.n_kernels = 0
        if self.daqp is not None:
            self.daqp.forget_matrices()
        for ws in self.workspaces.values():
            ws.keep_scaling = True  # the first scaling stays exact for the new matrices

    def solve(self, remaining: int, soft: bool, x: np.ndarray, online: dict, tol: float,
              trial: bool = False) -> LastStep:  # fmt: skip
        """Answer the step's QP of ``remaining`` stages (``trial``: see the module docstring)."""
        h = self.cache.get(remaining, soft)
        prob, qp, path = h.problem, h.qp, h.path
        if path == "daqp" and set(online) <= {"u_prev"}:
            sol = self._solve_affine(h, soft, x, online.get("u_prev"), tol)
            if sol.status == "optimal":
                return LastStep(prob, qp, None, sol, None, path, x, online)  # b: sol.b
        if online or self.needs_data:
            data = step_data(prob, x, **online)
            stepped = step_qp(qp, data)
            b = stepped.b
            if not _only_b_differs(stepped, qp):
                qp = stepped  # else: the cached object, so the workspace updates b alone
        else:
            data, b = None, qp.with_initial_state(x)
        if path == "daqp":
            sol = certify(qp, b, self.daqp.solve(qp, b, warm_start="shift"), tol)
            if sol.status == "optimal":
                if not soft and set(online) - {"u_prev"} and self.kernel_certifies(qp) \
                        and self.mode == "receding":  # fmt: skip
                    before = len(h.data_kernels)
                    build_data_kernel(self.daqp, h.data_kernels, prob, h.qp, x, online)
                    self.n_kernels += len(h.data_kernels) - before
                return LastStep(prob, qp, b, sol, data, path, x, online)
            return self._solve_sparse((remaining, soft), qp, b, data, x, online, tol, True)
        return self._solve_sparse((remaining, soft), qp, b, data, x, online, tol, False, trial)

    def _solve_sparse(self, key, qp, b, data, x, online, tol: float, verdict: bool,
                      trial: bool = False) -> LastStep:  # fmt: skip
        """Solve on PIQP (reduced first under ``auto``), the tree or another backend; certified.

        ``verdict``: the condensed path's answer was not optimal, so the full sparse QP gives
        it.  ``trial``: the full sparse QP's optimum by its backend, uncertified.
        """
        h = self.cache.records[key]
        path = "piqp" if verdict else h.path
        ws = None
        if path == "tree":  # anything not certified: PIQP answers and gives every verdict
            sol = tree_solution(self.tree, key, qp, b, self.options_for("tree"), tol)
            if sol.status == "optimal":
                return LastStep(h.problem, qp, b, sol, data, path, x, online)
            path = "piqp"
        if path == "piqp":
            if key not in self.workspaces:
                self.workspaces[key] = PIQPWorkspace(**self.options_for("piqp"))
            ws = self.workspaces[key]
            if not (verdict or trial) and self.solver == AUTO \
                    and not self.needs_scaling(qp, key[1], path):  # fmt: skip
                sol = reduced_solution(h, key, qp, b, ws, self.cache.structure_key(), tol)
                if sol is not None:
                    return LastStep(h.problem, qp, b, sol, data, path, x, online)
        chain = dict(solver=path, solver_options=self.options_for(path),
                     equilibrate=self.needs_scaling(qp, key[1], path))  # fmt: skip
        if trial:
            sol = solve_qp(qp, b, workspace=ws, **chain)
            if sol.status == "optimal":
                return LastStep(h.problem, qp, b, sol, data, path, x, online, certified=False)
            sol = settle(qp, b, sol, tol=tol, **chain)
        else:
            sol = solve_certified(qp, b, workspace=ws, tol=tol, **chain)
        return LastStep(h.problem, qp, b, sol, data, path, x, online)

    def settle(self, last: LastStep, tol: float) -> LastStep:
        """Return a trial's answer certified, or the fallbacks' (:func:`~msmpc.solvers.settle`)."""
        if last.certified:
            return last
        sol = settle(last.qp, last.b, last.solution, solver=last.path, tol=tol,
                     solver_options=self.options_for(last.path),
                     equilibrate=self.needs_scaling(last.qp, last.fallback, last.path))  # fmt: skip
        return replace(last, solution=sol, certified=True)

    def _solve_affine(self, h: Horizon, soft: bool, x, u_prev, tol: float) -> Any:
        """Solve condensed from the affine map of (x, u_prev); the horizon's kernel from it."""
        sol = affine_solution(self.daqp, h, x, u_prev, tol)
        has_u = u_prev is not None
        if not soft and sol.status == "optimal" and has_u not in h.kernels \
                and self.kernel_certifies(h.qp):  # fmt: skip
            u_lo, u_up = h.problem.input_bounds
            h.kernels[has_u] = AffineKernel(self.daqp, h.affine[has_u], u_lo[0], u_up[0])
            self.n_kernels += 1
        return sol

    def kernel_certifies(self, qp: TreeQP) -> bool:
        """Whether a kernel's absolute check is this QP's certificate (decided once).

        The kernel relies on DAQP's exact stationarity and multiplier signs, which hold on a
        well-scaled QP whose condensed Hessian is positive definite.
        """
        if self.kernel_ok is None:
            self.kernel_ok = is_well_scaled(qp, cost_limit=COST_LIMIT)
        return self.kernel_ok and self.daqp_workspace().condensed(qp).positive_definite

    def needs_scaling(self, qp: TreeQP, soft: bool, path: str) -> bool:
        """Whether the solve may equilibrate: for PIQP decided on the first QP, once.

        A well-scaled full-horizon QP has well-scaled tails (their rows and columns are its own).
        """
        if path != "piqp":
            return True
        if soft not in self.well_scaled:
            self.well_scaled[soft] = is_well_scaled(qp)
        return not self.well_scaled[soft]


def _only_b_differs(stepped: TreeQP, qp: TreeQP) -> bool:
    """Whether ``step_qp`` changed nothing but ``b`` (every other array the same object)."""
    same = all(getattr(stepped, f) is getattr(qp, f) for f in ("P", "q", "G", "h", "lb", "ub"))
    return same and stepped.offset == qp.offset
