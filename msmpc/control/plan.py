r"""The solution of a tree QP, mapped back to scenarios, with its own certificates.

A :class:`Plan` carries the optimal trajectories :math:`x^s_k, u^s_k`, the objective, the
solver status and the relative KKT residuals of the tree QP it came from
(:func:`msmpc.qp.kkt_residuals`: measured in the QP as stated, in balanced units,
so they mean the same in any units).  ``status == "optimal"`` means exactly that the
residuals hold to the certificate's tolerance: :meth:`Plan.is_optimal` and the status never
disagree.  The plan is built from the assembly's :class:`~msmpc.qp.QPIndex`, never from
hand-computed offsets.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from .._validation import short_repr
from ..errors import ValidationError
from ..problem.multistage import MultiStageProblem
from ..qp.assembly import TreeQP
from ..qp.certificate import FEASIBILITY_TOL, kkt_residuals
from ..qp.kkt_point import KKTPoint
from ..storage import register

__all__ = ["UNVERIFIED", "Plan", "kkt_residuals"]

#: The status of a loaded plan whose claim the file gives no means to check (a file without
#: its QP, written before plans kept one; an infeasibility or unboundedness verdict).
UNVERIFIED = "unverified"

#: Statuses that claim something a certificate must back.
_CLAIMS = ("optimal", "infeasible", "unbounded")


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
        ``"optimal"`` (certified), ``"inaccurate"``, ``"infeasible"``, ``"unbounded"``,
        ``"max_iter"`` or ``"failed"``; a loaded plan may also be ``"unverified"``
        (:meth:`from_saved`).
    solver, solver_status : str
        Solver name and its own status string.
    solve_time, setup_time : float
        Seconds in the solver's solve and in its setup / update.
    iterations : int
        Solver iterations (-1 if the backend does not report them).
    primal_residual, dual_residual, complementarity : float
        Relative KKT residuals of the returned point
        (:func:`msmpc.qp.kkt_residuals`).
    slack : ndarray, shape (n_slack,)
        Soft-constraint slacks.
    slack_owner : ndarray of int, shape (n_slack, 4)
        For each slack: scenario, stage, component (state or constraint row) and side.
    weights : ndarray, shape (S,)
        Scenario probabilities.
    z : ndarray, shape (n,)
        The tree QP's primal point (``x``, ``u`` and the slacks are views of it).
    gradient_scale : float
        Unused since the residuals are relative (kept so older files load).
    certificate_tol : float
        The tolerance the residuals were certified with (:meth:`is_optimal`'s default).
    unique : bool or None
        ``True``: the QP is strictly convex in its free variables (the condensed Hessian is
        positive definite), so this is *the* minimiser.  ``False``: that Hessian is
        singular — a terminal-only cost, an input without weight, soft slacks — and the
        minimiser may not be unique: the plan is one certified minimiser, the tie-break
        being the backend's (PIQP's interior point tends to the centre of the optimal set,
        DAQP's active set to a vertex of it), so compare such plans by objective, not by
        controls.  ``None``: not checked (too large to condense, or not from
        :func:`msmpc.solve`).
    kkt : KKTPoint or None
        The QP as stated and the primal-dual point the residuals were computed from (no
        copies: the QP's own matrices), so the certificate can be recomputed anywhere —
        :func:`msmpc.load` does.  ``None`` in files written before plans kept it.
    """

    #: How the arrays' dimensions agree (checked on loading, :func:`msmpc.storage.check_fields`).
    SAVED_SHAPES: ClassVar[dict[str, tuple]] = {
        "x": ("S", "N+1", "nx"), "u": ("S", "n_controls", "nu"), "scenario_costs": ("S",),
        "weights": ("S",), "slack": ("n_slack",), "slack_owner": ("n_slack", 4), "z": ("n",),
    }  # fmt: skip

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
    gradient_scale: float = 1.0  # unused since the residuals are relative (old files load)
    certificate_tol: float = FEASIBILITY_TOL
    unique: bool | None = None
    kkt: KKTPoint | None = None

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
        """Whether any softened constraint is violated by more than ``tol``.

        Parameters
        ----------
        tol : float
            Slack above which a softened constraint counts as violated.
        """
        return self.max_slack > tol

    def is_feasible(self, tol: float | None = None) -> bool:
        """Relative primal residual at most ``tol`` (default: the certificate's) and solved.

        Parameters
        ----------
        tol : float, optional
            Relative primal tolerance (default: the certificate's, ``certificate_tol``).
        """
        tol = self.certificate_tol if tol is None else tol
        return self.status == "optimal" and self.primal_residual <= tol

    def is_optimal(self, tol: float | None = None) -> bool:
        """Check the certificate: every relative KKT residual at most ``tol`` and status optimal.

        ``tol`` defaults to the tolerance the plan was certified with
        (``certificate_tol``), so ``plan.is_optimal()`` is ``plan.status == "optimal"``.

        Parameters
        ----------
        tol : float, optional
            Relative KKT tolerance (default: the certificate's, ``certificate_tol``).
        """
        tol = self.certificate_tol if tol is None else tol
        worst = max(self.primal_residual, self.dual_residual, self.complementarity)
        return self.status == "optimal" and bool(worst <= tol)

    def save(self, path: Any):
        """Write to ``path`` (``.npz``, see :mod:`msmpc.storage`); :func:`msmpc.load` reads it.

        Parameters
        ----------
        path : str or path-like
            Where to write (``.npz`` appended if missing).
        """
        from ..storage import save

        return save(self, path)

    def plot(self, path: Any = None, **kwargs: Any):
        """Scenario fan of states and controls (see :func:`msmpc.plotting.plot_plan`).

        Parameters
        ----------
        path : str or path-like, optional
            Where to save the figure (atomically).
        **kwargs
            Passed to :func:`msmpc.plotting.plot_plan` (``dt``, labels, ``time_unit``).
        """
        from ..plotting import plot_plan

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
        tol: float = FEASIBILITY_TOL,
    ) -> Plan:
        """Build from a :class:`~msmpc.solvers.QPSolution` (raw solver output)."""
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
            tol=tol,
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
        tol: float = FEASIBILITY_TOL,
    ) -> Plan:
        """Map a QP point back to scenario trajectories with its certificate.

        A status of ``"optimal"`` whose residuals do not hold to ``tol`` is recorded as
        ``"inaccurate"``: the status never claims more than the residuals show.
        """
        idx = qp.index
        x = z[idx.x]
        u = z[idx.u]
        res = kkt_residuals(qp, b, z, y, lam, mu)
        primal, dual, comp = res.primal, res.dual, res.complementarity
        if status == "optimal" and not res.holds(tol):
            status = "inaccurate"
            solver_status = f"{solver_status}; {res.describe(tol)}"
        return cls(
            x=x,
            u=u,
            objective=qp.objective(z),
            certificate_tol=float(tol),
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
            kkt=KKTPoint.of(qp, b, z, y, lam, mu),
        )

    @classmethod
    def from_saved(cls, fields: dict[str, Any], where: str = "plan") -> Plan:
        """Rebuild a plan read from a file, its certificate recomputed, never the file's.

        The residuals are recomputed from the stored QP and point (:class:`KKTPoint`), and
        ``x``, ``u``, ``slack``, ``z`` and ``objective`` are re-derived from that point, so
        no edit of the file can make a plan claim more than its data show: a file that says
        ``"optimal"`` for a point whose residuals do not hold loads as ``"inaccurate"``.  A
        claim the file gives no means to check — an ``"optimal"`` without a stored QP (files
        written before plans kept one), an ``"infeasible"`` or ``"unbounded"`` verdict (its
        certificate is not stored) — loads as ``"unverified"``; the saved status is kept in
        ``solver_status``.  The certificate is of the QP in the file: to hold a plan to
        *your* problem, solve it again.  ``scenario_costs`` and ``weights`` are the file's.
        """
        plan = cls(**fields)
        tol = plan.certificate_tol
        if not (isinstance(tol, float) and 0.0 < tol < 1.0):
            raise ValidationError(f"{where}: certificate_tol must lie in (0, 1), got {tol!r}")
        point = plan.kkt
        if point is None:
            return plan._unverified("the file holds no QP to recompute its certificate from")
        point.check(f"{where}: kkt")
        res = point.residuals()
        z = point.z
        status, solver_status = plan.status, plan.solver_status
        if status == "optimal" and not res.holds(tol):
            status, solver_status = "inaccurate", f"{solver_status}; {res.describe(tol)}"
        recomputed = replace(
            plan, x=z[point.x_index], u=z[point.u_index], slack=z[point.slack_index], z=z,
            objective=point.objective(), primal_residual=res.primal, dual_residual=res.dual,
            complementarity=res.complementarity, status=status, solver_status=solver_status,
        )  # fmt: skip
        if status in ("infeasible", "unbounded"):
            return recomputed._unverified("the file holds no certificate of the verdict")
        return recomputed

    def _unverified(self, why: str) -> Plan:
        """Return the plan with a claim it cannot back demoted to ``"unverified"``."""
        if self.status not in _CLAIMS:
            return self
        note = f"saved as {self.status!r}, not re-certified: {why}"
        return replace(self, status=UNVERIFIED, solver_status=f"{self.solver_status}; {note}")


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
    xr, ur = problem.references if data is None else (data.x_ref, data.u_ref)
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
