r"""The solution of a tree QP, mapped back to scenarios, with its own certificates.

A :class:`Plan` carries the optimal trajectories :math:`x^s_k, u^s_k`, the objective, the
solver status and the KKT residuals of the QP it came from

.. math::
    r_p &= \max\big(\|Az-b\|_\infty,\ \|(Gz-h)_+\|_\infty,\ \|(lb-z)_+\|_\infty,
            \ \|(z-ub)_+\|_\infty\big), \\
    r_d &= \|Pz + q + A^\top y + G^\top \lambda + \mu\|_\infty, \\
    r_c &= \max\big(|\lambda \odot (Gz-h)|,\ |\mu^+ \odot (ub - z)|,\ |\mu^- \odot (z - lb)|\big),

with :math:`\lambda \ge 0` the inequality multipliers and :math:`\mu = \mu^+ - \mu^-` the
signed bound multipliers (positive at an active upper bound).  The plan is built from the
assembly's :class:`~msmpc.tree_qp.QPIndex`, never from hand-computed offsets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .problem import MultiStageProblem
from .tree_qp import TreeQP

__all__ = ["Plan", "kkt_residuals"]


def kkt_residuals(
    qp: TreeQP, b: np.ndarray, z: np.ndarray, y: np.ndarray, lam: np.ndarray, mu: np.ndarray
) -> tuple[float, float, float]:
    """Primal, dual and complementarity residuals (∞-norms) of a QP point (see module doc)."""
    parts = [np.abs(qp.A @ z - b)] if b.size else []
    if qp.h.size:
        parts.append(np.maximum(qp.G @ z - qp.h, 0.0))
    parts += [np.maximum(qp.lb - z, 0.0), np.maximum(z - qp.ub, 0.0)]
    primal = float(max(np.max(p, initial=0.0) for p in parts))
    grad = qp.P @ z + qp.q + qp.A.T @ y + mu
    if qp.h.size:
        grad = grad + qp.G.T @ lam
    dual = float(np.max(np.abs(grad), initial=0.0))
    comp = [np.abs(lam * (qp.G @ z - qp.h))] if qp.h.size else []
    mu_up, mu_lo = np.maximum(mu, 0.0), np.maximum(-mu, 0.0)
    up_fin, lo_fin = np.isfinite(qp.ub), np.isfinite(qp.lb)
    comp.append(np.abs(mu_up[up_fin] * (qp.ub[up_fin] - z[up_fin])))
    comp.append(np.abs(mu_lo[lo_fin] * (z[lo_fin] - qp.lb[lo_fin])))
    # multipliers on infinite bounds must vanish
    comp.append(np.abs(mu_up[~up_fin]))
    comp.append(np.abs(mu_lo[~lo_fin]))
    complementarity = float(max(np.max(c, initial=0.0) for c in comp))
    return primal, dual, complementarity


@dataclass(frozen=True, eq=False)
class Plan:
    """Optimal scenario trajectories of a :class:`~msmpc.problem.MultiStageProblem`.

    Attributes
    ----------
    x : ndarray, shape (S, N+1, nx)
    u : ndarray, shape (S, n_controls, nu)
    objective : float
        Optimal value of the tree objective (including any soft-constraint penalty).
    scenario_costs : ndarray, shape (S,)
        :math:`J_s` of each scenario (stage + terminal cost, without penalties).
    status : str
        ``"optimal"``, ``"infeasible"``, ``"max_iter"`` or ``"failed"``.
    solver, solver_status : str
        Solver name and its own status string.
    solve_time, setup_time : float
        Seconds in the solver's solve and in its setup / update.
    iterations : int
        Solver iterations (-1 if the backend does not report them).
    primal_residual, dual_residual, complementarity : float
        KKT residuals of the returned point (see :func:`kkt_residuals`).
    slack : ndarray, shape (n_slack,)
        Soft-constraint slacks; ``slack_owner`` rows are (scenario, stage, component, side).
    weights : ndarray, shape (S,)
        Scenario probabilities.
    """

    x: np.ndarray
    u: np.ndarray
    objective: float
    scenario_costs: np.ndarray
    status: str
    solver: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int
    primal_residual: float
    dual_residual: float
    complementarity: float
    slack: np.ndarray
    slack_owner: np.ndarray
    weights: np.ndarray
    z: np.ndarray

    @property
    def n_scenarios(self) -> int:
        """Number of scenarios S."""
        return self.x.shape[0]

    @property
    def u0(self) -> np.ndarray:
        """First control of scenario 0 (shared by all when the robust horizon is >= 1)."""
        return self.u[0, 0].copy()

    @property
    def max_slack(self) -> float:
        """Largest soft-constraint violation (0 without soft constraints)."""
        return float(np.max(self.slack, initial=0.0))

    def soft_constraints_active(self, tol: float = 1e-7) -> bool:
        """Whether any softened constraint is violated by more than ``tol``."""
        return self.max_slack > tol

    def is_feasible(self, tol: float = 1e-6) -> bool:
        """Primal residual at most ``tol`` (and a solved status)."""
        return self.status == "optimal" and self.primal_residual <= tol

    def is_optimal(self, tol: float = 1e-6) -> bool:
        """All KKT residuals at most ``tol``, scaled by the size of the objective."""
        scale = max(1.0, abs(self.objective))
        return (
            self.is_feasible(tol) and max(self.dual_residual, self.complementarity) <= tol * scale
        )

    def plot(self, path: Any = None, **kwargs: Any):
        """Scenario fan of states and controls (see :func:`msmpc.plotting.plot_plan`)."""
        from .plotting import plot_plan

        return plot_plan(self, path=path, **kwargs)

    @classmethod
    def from_solution(
        cls, problem: MultiStageProblem, qp: TreeQP, b: np.ndarray, sol: Any, solver: str
    ) -> Plan:
        """Build from a :class:`~msmpc.solve.QPSolution` (raw solver output)."""
        return cls.from_qp(
            problem,
            qp,
            b,
            sol.z,
            sol.y,
            sol.lam,
            sol.mu,
            status=sol.status,
            solver=solver,
            solver_status=sol.solver_status,
            solve_time=sol.solve_time,
            setup_time=sol.setup_time,
            iterations=sol.iterations,
        )

    @classmethod
    def from_qp(
        cls,
        problem: MultiStageProblem,
        qp: TreeQP,
        b: np.ndarray,
        z: np.ndarray,
        y: np.ndarray,
        lam: np.ndarray,
        mu: np.ndarray,
        *,
        status: str,
        solver: str,
        solver_status: str,
        solve_time: float,
        setup_time: float,
        iterations: int,
    ) -> Plan:
        """Map a QP point back to scenario trajectories and certify it."""
        idx = qp.index
        x = z[idx.x]
        u = z[idx.u]
        primal, dual, comp = kkt_residuals(qp, b, z, y, lam, mu)
        return cls(
            x=x,
            u=u,
            objective=qp.objective(z),
            scenario_costs=scenario_costs(problem, x, u),
            status=status,
            solver=solver,
            solver_status=solver_status,
            solve_time=solve_time,
            setup_time=setup_time,
            iterations=iterations,
            primal_residual=primal,
            dual_residual=dual,
            complementarity=comp,
            slack=z[idx.slack],
            slack_owner=idx.slack_owner,
            weights=problem.tree.weights,
            z=z,
        )


def scenario_costs(problem: MultiStageProblem, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    r""":math:`J_s = \sum_k \ell(x^s_k, u^s_k) + \ell_N(x^s_N)` for every scenario."""
    N = problem.horizon
    J = np.zeros(x.shape[0])
    sc, tc = problem.stage_cost, problem.terminal_cost
    xs, us = x[:, :N], u[:, :N]
    if sc is not None:
        if sc.Q is not None:
            J += 0.5 * np.einsum("ski,ij,skj->s", xs, sc.Q, xs)
        if sc.R is not None:
            J += 0.5 * np.einsum("ski,ij,skj->s", us, sc.R, us)
        if sc.q is not None:
            J += np.einsum("ski,i->s", xs, sc.q)
        if sc.r is not None:
            J += np.einsum("ski,i->s", us, sc.r)
    if tc is not None:
        xn = x[:, N]
        if tc.Q is not None:
            J += 0.5 * np.einsum("si,ij,sj->s", xn, tc.Q, xn)
        if tc.q is not None:
            J += xn @ tc.q
    return J
