r"""The solution of a tree QP, mapped back to scenarios, with its own certificates.

A :class:`Plan` carries the optimal trajectories :math:`x^s_k, u^s_k`, the objective, the
solver status and the KKT residuals of the QP it came from

.. math::
    r_p &= \max\big(\max_i \tfrac{|A_i z-b_i|}{1 + |b_i| + |A_i||z|},\
            \max_i \tfrac{(G_i z-h_i)_+}{1 + |h_i| + |G_i||z|},\ \|(lb-z)_+\|_\infty,
            \ \|(z-ub)_+\|_\infty\big), \\
    r_d &= \|Pz + q + A^\top y + G^\top \lambda + \mu\|_\infty, \\
    r_c &= \max\big(|\lambda \odot (Gz-h)|,\ |\mu^+ \odot (ub - z)|,\ |\mu^- \odot (z - lb)|\big),

— bounds in absolute terms, rows relative to their own size (a row of terms of 1e8 cannot
hold to better than rounding) — with :math:`\lambda \ge 0` the inequality multipliers
and :math:`\mu = \mu^+ - \mu^-` the signed bound multipliers (positive at an active upper
bound).  The plan is built from the
assembly's :class:`~msmpc.tree_qp.QPIndex`, never from hand-computed offsets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import short_repr
from .problem import MultiStageProblem
from .storage import register
from .tree_qp import TreeQP

__all__ = ["Plan", "kkt_residuals"]


def kkt_residuals(
    qp: TreeQP, b: np.ndarray, z: np.ndarray, y: np.ndarray, lam: np.ndarray, mu: np.ndarray
) -> tuple[float, float, float]:
    """Primal (rows relative to their size), dual and complementarity residuals (module doc)."""
    az = np.abs(z)
    parts = [np.abs(qp.A @ z - b) / (1.0 + np.abs(b) + abs(qp.A) @ az)] if b.size else []
    if qp.h.size:
        size = 1.0 + np.abs(qp.h) + abs(qp.G) @ az
        parts.append(np.maximum(qp.G @ z - qp.h, 0.0) / size)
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


@register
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
    gradient_scale: float = 1.0

    def __repr__(self) -> str:
        return short_repr(
            self,
            (
                "status",
                "objective",
                "n_scenarios",
                "solver",
                "iterations",
                "primal_residual",
                "dual_residual",
                "x",
                "u",
            ),
        )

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
        r"""Check the KKT residuals: the certificate of optimality.

        Primal residual at most ``tol`` (absolute); dual and complementarity residuals at
        most ``tol`` relative to the size of the gradient terms at the point,
        :math:`\max(1, \|q\|_\infty, \|Pz\|_\infty)` — never to the objective's size, so
        a point of an unbounded QP with a huge objective is not passed.
        """
        scale = max(1.0, self.gradient_scale)
        return (
            self.is_feasible(tol) and max(self.dual_residual, self.complementarity) <= tol * scale
        )

    def save(self, path: Any):
        """Write to ``path`` (``.npz``, see :mod:`msmpc.storage`); :func:`msmpc.load` reads it."""
        from .storage import save

        return save(self, path)

    def plot(self, path: Any = None, **kwargs: Any):
        """Scenario fan of states and controls (see :func:`msmpc.plotting.plot_plan`)."""
        from .plotting import plot_plan

        return plot_plan(self, path=path, **kwargs)

    @classmethod
    def from_solution(
        cls,
        problem: MultiStageProblem,
        qp: TreeQP,
        b: np.ndarray,
        sol: Any,
        solver: str,
        data: Any = None,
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
            data=data,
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
        data: Any = None,
    ) -> Plan:
        """Map a QP point back to scenario trajectories and certify it."""
        idx = qp.index
        x = z[idx.x]
        u = z[idx.u]
        primal, dual, comp = kkt_residuals(qp, b, z, y, lam, mu)
        finite_z = np.all(np.isfinite(z))
        return cls(
            x=x,
            u=u,
            objective=qp.objective(z),
            gradient_scale=float(
                max(np.max(np.abs(qp.q), initial=0.0), np.max(np.abs(qp.P @ z), initial=0.0))
            )
            if finite_z
            else np.inf,
            scenario_costs=scenario_costs(problem, x, u, data),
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


def scenario_costs(
    problem: MultiStageProblem, x: np.ndarray, u: np.ndarray, data: Any = None
) -> np.ndarray:
    r""":math:`J_s`: the stated stage and terminal costs of every scenario (no penalties).

    Evaluated directly from the cost definition (references, cross term and input-change
    term included, the k = 0 change against ``data.u_prev`` when known), not from the QP.
    """
    N = problem.horizon
    J = np.zeros(x.shape[0])
    sc, tc = problem.stage_cost, problem.terminal_cost
    xr = None if data is None else data.x_ref
    ur = None if data is None else data.u_ref
    xr = np.zeros((N + 1, problem.nx)) if xr is None else xr
    ur = np.zeros((N, problem.nu)) if ur is None else ur
    dx, du = x[:, :N] - xr[:N], u[:, :N] - ur
    if sc is not None:
        if sc.Q is not None:
            J += 0.5 * np.einsum("ski,ij,skj->s", dx, sc.Q, dx)
        if sc.R is not None:
            J += 0.5 * np.einsum("ski,ij,skj->s", du, sc.R, du)
        if sc.S is not None:
            J += np.einsum("ski,ij,skj->s", dx, sc.S, du)
        if sc.q is not None:
            J += np.einsum("ski,i->s", x[:, :N], sc.q)
        if sc.r is not None:
            J += np.einsum("ski,i->s", u[:, :N], sc.r)
        if sc.R_delta is not None:
            prev = None if data is None else data.u_prev
            steps = np.diff(u[:, :N], axis=1)
            if prev is not None:
                steps = np.concatenate([(u[:, 0] - prev)[:, None], steps], axis=1)
            J += 0.5 * np.einsum("ski,ij,skj->s", steps, sc.R_delta, steps)
    J += _output_costs(problem, x, u, None if data is None else data.y_ref)
    if tc is not None:
        xn = x[:, N] - xr[N]
        if tc.Q is not None:
            J += 0.5 * np.einsum("si,ij,sj->s", xn, tc.Q, xn)
        if tc.q is not None:
            J += x[:, N] @ tc.q
    return J


def _output_costs(problem: MultiStageProblem, x: np.ndarray, u: np.ndarray, yr: Any) -> np.ndarray:
    r""":math:`\sum_k \tfrac12 (y_k - y_{ref,k})^\top Q_y (y_k - y_{ref,k}) + q_y^\top y_k`."""
    N = problem.horizon
    J = np.zeros(x.shape[0])
    for cost, xs, us, stages in (
        (problem.stage_cost, x[:, :N], u[:, :N], slice(0, N)),
        (problem.terminal_cost, x[:, N:], None, slice(N, N + 1)),
    ):
        if cost is None or not cost.n_outputs:
            continue
        y = np.zeros((*xs.shape[:2], cost.n_outputs))
        if cost.C is not None:
            y += xs @ cost.C.T
        if cost.D is not None and us is not None:
            y += us @ cost.D.T
        if cost.Q_y is not None:
            dy = y - (0.0 if yr is None else yr[stages])
            J += 0.5 * np.einsum("ski,ij,skj->s", dy, cost.Q_y, dy)
        if cost.q_y is not None:
            J += np.einsum("ski,i->s", y, cost.q_y)
    return J
