"""Open-loop solves: a problem from an initial state to a certified :class:`~msmpc.Plan`."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from .._validation import keywords_checked
from ..errors import UnknownOptionError, ValidationError
from ..problem.multistage import MultiStageProblem
from ..qp.assembly import TreeQP, assemble
from ..qp.certificate import FEASIBILITY_TOL, certify
from ..qp.diagnostics import OPEN_LOOP_REMEDY, raise_for_status
from ..qp.stepping import step_data, step_qp
from ..solvers.auto import auto_backend, native_candidates
from ..solvers.certified import (
    is_settled,
    polished_if_better,
    solve_certified,
    solve_qp,
)
from ..solvers.registry import AUTO, check_solver
from ..solvers.solution import QPSolution
from .plan import Plan

__all__ = ["minimiser_is_unique", "solve"]


@keywords_checked
def solve(
    problem: MultiStageProblem,
    x0: Any,
    *,
    u_prev: Any = None,
    x_ref: Any = None,
    u_ref: Any = None,
    bounds: dict[str, Any] | None = None,
    disturbance_bounds: Any = None,
    y_ref: Any = None,
    solver: str = "auto",
    solver_options: dict[str, Any] | None = None,
    decompose: bool | str = "auto",
    raise_on_failure: bool = True,
    feasibility_tol: float = FEASIBILITY_TOL,
    polish: bool = False,
) -> Plan:
    """Solve ``problem`` from initial state ``x0`` and return a certified :class:`Plan`.

    Parameters
    ----------
    problem : MultiStageProblem
        The tree problem.
    x0 : array_like, shape (nx,) or (S, nx)
        Initial state shared by all scenarios, or one per scenario (an uncertain initial
        condition in open-loop robust design).
    u_prev : array_like, shape (nu,), optional
        The previously applied input :math:`u_{-1}`: enables the k = 0 input-change
        penalty and rate limits (without it neither applies at k = 0).
    x_ref : array_like, shape (nx,) or (N+1, nx), optional
        State reference over stages 0..N (default 0).
    u_ref : array_like, shape (nu,) or (N, nu), optional
        Input reference over stages 0..N-1 (default 0).
    bounds : dict, optional
        Replacement values for ``u_min``, ``u_max``, ``x_min``, ``x_max`` (see
        :func:`~msmpc.qp.step_data`).
    disturbance_bounds : (lower, upper), optional
        Replacement bounds of a Box disturbance set.
    y_ref : array_like, shape (ny,) or (N+1, ny), optional
        Output reference of the output costs.
    solver : str
        ``"auto"`` (default: the condensed DAQP path for small, strictly convex QPs, the
        sparse PIQP path otherwise, :func:`~msmpc.solvers.auto.auto_backend`),
        ``"piqp"``, ``"daqp"`` or any name in :func:`~msmpc.available_solvers`.
    solver_options : dict, optional
        Passed to the solver (PIQP settings are checked by name).
    decompose : {"auto", True, False}
        Solve a decoupled tree (OLMC: no shared control) as S independent QPs.  ``"auto"``
        does so when the tree is decoupled and the objective is ``"expected"``.
    raise_on_failure : bool
        Raise :class:`~msmpc.errors.SolverError` on a non-optimal status (default).  With
        ``False`` the plan is returned with its status and residuals for inspection.
    feasibility_tol : float
        The certificate's tolerance, in (0, 1): an answer is ``"optimal"`` only when its
        relative primal, dual and complementarity residuals
        (:func:`msmpc.qp.kkt_residuals`) are at most this; an answer that fails
        is solved again (:func:`solve_certified`) and otherwise reported
        ``"inaccurate"``.
    polish : bool
        Refine a certified interior-point or first-order answer on its active set
        (:func:`polish`; kept only when it certifies with smaller residuals).  The
        residuals bound the objective's error, the controls' error grows with the QP's
        conditioning: on an ill-conditioned QP (an input weight of 1e-8) polishing turns
        an answer certified to 1e-8 into the active-set minimiser.  Off by default, so
        that :func:`solve` and a controller step compute the same answer.
    """
    _check_options(problem, decompose, polish, feasibility_tol)
    data = step_data(problem, x0, u_prev=u_prev, x_ref=x_ref, u_ref=u_ref, bounds=bounds,
                     disturbance_bounds=disturbance_bounds, y_ref=y_ref)  # fmt: skip
    check_solver(solver)
    qp = step_qp(assemble(problem), data)
    solver = _backend_for(qp, solver, solver_options)
    sol = _certified_answer(problem, qp, solver, solver_options, decompose, feasibility_tol)
    if polish and sol.status == "optimal" and solver != "daqp":
        sol = polished_if_better(qp, qp.b, sol, feasibility_tol)
    if raise_on_failure:
        raise_for_status(sol, solver, qp, remedy=OPEN_LOOP_REMEDY)
    plan = Plan.from_solution(problem, qp, qp.b, sol, solver, data=data, tol=feasibility_tol)
    return replace(plan, unique=minimiser_is_unique(qp))


def _check_options(problem: Any, decompose: Any, polish: Any, feasibility_tol: Any) -> None:
    if not isinstance(problem, MultiStageProblem):
        raise ValidationError(f"problem must be a MultiStageProblem, got {type(problem).__name__}")
    if decompose not in ("auto", True, False):
        raise UnknownOptionError(f"decompose must be 'auto', True or False, got {decompose!r}")
    if not isinstance(polish, (bool, np.bool_)):
        raise ValidationError(f"polish must be True or False, got {polish!r}")
    number = isinstance(feasibility_tol, (int, float, np.floating)) and not isinstance(
        feasibility_tol, bool
    )
    if not number or not 0.0 < feasibility_tol < 1.0:
        raise ValidationError(
            f"feasibility_tol must be a number in (0, 1) (the certificate's relative "
            f"tolerance, default {FEASIBILITY_TOL:g}), got {feasibility_tol!r}"
        )


def _certified_answer(problem, qp: TreeQP, solver: str, solver_options, decompose, tol) -> Any:
    """Solve a decoupled tree per scenario when it may, else (or unsettled) the whole QP."""
    b = qp.b
    can_split = problem.tree.is_decoupled and problem.objective == "expected"
    if decompose is True and not can_split:
        raise UnknownOptionError(
            "decompose=True needs a decoupled tree (no shared control) and objective='expected'"
        )
    split = can_split and problem.n_scenarios > 1 and decompose in ("auto", True)
    split = split and solver not in ("daqp", "tree")  # these decouple by themselves
    sol = None
    if split:
        sol = certify(qp, b, _solve_split(qp, b, solver, solver_options), tol)
    if sol is None or not is_settled(sol):  # the whole tree QP, with its fallbacks
        sol = solve_certified(qp, b, solver=solver, solver_options=solver_options, tol=tol)
    return sol


def minimiser_is_unique(qp: TreeQP) -> bool | None:
    """Whether ``qp`` is strictly convex in its free variables (None: too large to check).

    The condensed Hessian (inputs after ties and blocking, slacks, epigraph; the states
    eliminated by the dynamics) is factorised when it fits the condensed path's size
    limits (:mod:`msmpc.solvers.auto`).
    """
    from ..qp.condensed import condenses_positive_definite
    from ..solvers.auto import DENSE_WORK_LIMIT, MAX_CONDENSED_VARIABLES, condensed_size

    n_w, m = condensed_size(qp)
    if n_w > MAX_CONDENSED_VARIABLES or n_w * (n_w + m) > DENSE_WORK_LIMIT:
        return None
    return condenses_positive_definite(qp)


def _backend_for(qp: TreeQP, solver: str, solver_options: Any) -> str:
    """Return the backend of ``solver`` for ``qp``: ``"auto"`` decides by :func:`auto_backend`.

    With ``solver_options``, ``"auto"`` keeps to the native backend that knows all their
    names (:func:`~msmpc.solvers.auto.native_candidates`).
    """
    if solver != AUTO:
        return solver
    fits = native_candidates(AUTO, dict(solver_options or {}))
    return fits[0] if len(fits) == 1 else auto_backend(qp)


def _solve_split(qp: TreeQP, b: np.ndarray, solver: str, solver_options: Any) -> QPSolution:
    """Solve a decoupled tree QP as independent scenario QPs and join the answers."""
    n = qp.n_variables
    z, mu = np.zeros(n), np.zeros(n)
    y, lam = np.zeros(qp.n_equalities), np.zeros(qp.n_inequalities)
    subs = []
    for var, eq, ineq in _split_scenarios(qp):
        sub = _sub_qp(qp, var, eq, ineq)
        s_sol = solve_qp(sub, b[eq], solver=solver, solver_options=solver_options)
        z[var], mu[var], y[eq] = s_sol.z, s_sol.mu, s_sol.y
        lam[ineq] = s_sol.lam
        subs.append(s_sol)
    worst = next((s for s in subs if s.status != "optimal"), subs[0])
    return QPSolution(
        z=z,
        y=y,
        lam=lam,
        mu=mu,
        status=worst.status,
        solver_status=worst.solver_status,
        solve_time=sum(s.solve_time for s in subs),
        setup_time=sum(s.setup_time for s in subs),
        iterations=max(s.iterations for s in subs),
    )


def _split_scenarios(qp: TreeQP) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Variable, equality-row and inequality-row indices of each scenario of a decoupled QP."""
    idx = qp.index
    S = idx.x.shape[0]
    n_per = (qp.n_variables - idx.slack.size) // S
    owners = idx.slack_owner[:, 0] if idx.slack.size else np.zeros(0, dtype=int)
    row_owner = idx.row_owner[:, 0]
    out = []
    for s in range(S):
        var = np.concatenate([np.arange(s * n_per, (s + 1) * n_per), idx.slack[owners == s]])
        eq = np.flatnonzero(idx.equality_owner == s)
        ineq = np.flatnonzero(row_owner == s)
        out.append((var, eq, ineq))
    return out


def _sub_qp(qp: TreeQP, var: np.ndarray, eq: np.ndarray, ineq: np.ndarray) -> TreeQP:
    return TreeQP(
        P=qp.P[var][:, var].tocsc(),
        q=qp.q[var],
        A=qp.A[eq][:, var].tocsc(),
        b=qp.b[eq],
        G=qp.G[ineq][:, var].tocsc(),
        h=qp.h[ineq],
        lb=qp.lb[var],
        ub=qp.ub[var],
        index=qp.index,
    )
