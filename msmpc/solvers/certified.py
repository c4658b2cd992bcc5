"""Certified solves of tree QPs: one backend call, checked verdicts, and the fallback chain.

:func:`solve_qp` hands a :class:`~msmpc.qp.TreeQP` to one registered backend
(:mod:`msmpc.solvers.registry`) — equilibrated first when badly scaled — and keeps an
infeasibility or unboundedness verdict only with a checked certificate.
:func:`solve_certified` certifies the answer (:func:`msmpc.qp.certify`) and, when it does
not certify, solves again along a fixed chain of other scalings and backends.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import (
    InfeasibleError,
    MSMPCError,
    SolverError,
    UnknownOptionError,
    ValidationError,
)
from ..qp._kkt_system import active_set_kkt
from ..qp.assembly import TreeQP
from ..qp.certificate import (
    FEASIBILITY_TOL,
    certify,
    check_infeasibility,
    check_unboundedness,
    qp_frame,
)
from .auto import auto_backend
from .piqp_backend import PIQPWorkspace, equilibration_for, scaled_qp
from .qpsolvers_bridge import solve_qpsolvers
from .registry import AUTO, available_solvers, check_solver
from .solution import FAILED, SETTLED, QPSolution
from .tree_ipm import TreeWorkspace

__all__ = [
    "FEASIBILITY_TOL",
    "available_solvers",
    "checked_verdict",
    "is_settled",
    "polish",
    "polished_if_better",
    "recession_direction",
    "settle",
    "solve_certified",
    "solve_qp",
]


def _diagnose(qp: TreeQP, b: np.ndarray) -> str:
    """Classify a failure the backend did not explain: infeasible, unbounded or failed."""
    try:
        probe = solve_qp(qp, b, solver_options={"max_iter": 500})
    except SolverError as exc:
        return "infeasible" if isinstance(exc, InfeasibleError) else "failed"
    return probe.status if probe.status in ("infeasible", "unbounded") else "failed"


#: Tolerances of an equilibrated solve (its data are of order one, so absolute tolerances
#: are relative accuracy); ``solver_options`` override them.
SCALED_TOLERANCES: dict[str, dict[str, Any]] = {
    "piqp": {
        "eps_abs": 1e-10,
        "eps_rel": 1e-10,
        "eps_duality_gap_abs": 1e-10,
        "eps_duality_gap_rel": 1e-10,
    },
    "clarabel": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12},
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True},
    "highs": {
        "primal_feasibility_tolerance": 1e-10,
        "dual_feasibility_tolerance": 1e-10,
        "qp_regularization_value": 0.0,
    },
}


def solve_qp(
    qp: TreeQP,
    b: np.ndarray,
    *,
    solver: str = "piqp",
    solver_options: dict[str, Any] | None = None,
    workspace: PIQPWorkspace | None = None,
    equilibrate: bool = True,
) -> QPSolution:
    """Solve an assembled :class:`TreeQP` with right-hand side ``b``.

    ``workspace`` (a :class:`PIQPWorkspace`, or a
    :class:`~msmpc.solvers.DAQPWorkspace` for ``solver="daqp"``) is reused, so repeated
    solves of QPs with one sparsity pattern only update the solver's data.  A badly scaled
    QP is equilibrated first (:mod:`msmpc.qp.equilibration`) and its solution returned in the
    original units; ``equilibrate=False`` hands the QP to the backend as it is.

    ``solver="daqp"`` is msmpc's native condensed path (:mod:`msmpc.qp.condensed`, solved by
    DAQP's dual active-set method, states recovered, multipliers mapped back; never
    equilibrated — its tolerances act on the condensed rows); a non-optimal DAQP verdict is
    confirmed by a sparse PIQP solve, whose status is returned.  ``solver="tree"`` is the
    tree interior point (:mod:`msmpc.solvers.tree_ipm`, ``workspace`` a
    :class:`~msmpc.solvers.TreeWorkspace`); any answer of it but "optimal" is replaced by
    PIQP's.
    """
    if not isinstance(equilibrate, (bool, np.bool_)):
        raise ValidationError(f"equilibrate must be True or False, got {equilibrate!r}")
    options = dict(solver_options or {})
    sol = _solve_qp(qp, b, solver, options, workspace, equilibrate)
    return checked_verdict(qp, b, sol, solver)


def checked_verdict(qp: TreeQP, b: np.ndarray, sol: Any, solver: str) -> Any:
    """Keep an infeasibility or unboundedness verdict only with a checked certificate."""
    if sol.status == "infeasible":
        return check_infeasibility(
            qp, b, sol, solver, resolve=lambda tight: _solve_qp(qp, b, "piqp", tight, None, True)
        )
    if sol.status == "unbounded":
        return check_unboundedness(
            qp, b, sol, direction=lambda: recession_direction(qp),
            point=lambda: _feasible_point(qp, b),
        )  # fmt: skip
    return sol


def recession_direction(qp: TreeQP) -> np.ndarray:
    r"""Find a direction of recession of ``qp`` of steepest descent, from an independent LP.

    In balanced units (:func:`~msmpc.qp.certificate.qp_frame`):
    :math:`\min \tilde q^\top \tilde d` over :math:`\tilde P \tilde d = 0`,
    :math:`\tilde A \tilde d = 0`, :math:`\tilde G \tilde d \le 0`, the bounds' signs
    and :math:`|\tilde d| \le 1`, solved by PIQP; returned in the QP's units (zeros when
    the LP fails, which no certificate passes).
    """
    import piqp

    bal = qp_frame(qp).balance
    n = qp.n_variables
    dd = sp.diags(bal.d)
    cost = bal.cost
    eq = sp.vstack([cost * (dd @ qp.P @ dd), sp.diags(bal.e) @ qp.A @ dd], format="csc")
    lo = np.where(np.isfinite(qp.lb), 0.0, -1.0)
    up = np.where(np.isfinite(qp.ub), 0.0, 1.0)
    solver = piqp.SparseSolver()
    solver.settings.verbose = False
    G = (sp.diags(bal.f) @ qp.G @ dd).tocsc() if qp.n_inequalities else None
    solver.setup(
        P=sp.csc_matrix((n, n)), c=cost * bal.d * qp.q, A=eq, b=np.zeros(eq.shape[0]),
        G=G, h_l=None if G is None else np.full(G.shape[0], -np.inf),
        h_u=None if G is None else np.zeros(G.shape[0]), x_l=lo, x_u=up,
    )  # fmt: skip
    status = solver.solve()
    if status.name != "PIQP_SOLVED":
        return np.zeros(n)
    return np.asarray(solver.result.x) * bal.d


def _feasible_point(qp: TreeQP, b: np.ndarray) -> Any:
    """Solve the constraints of ``qp`` alone (zero linear term: bounded below)."""
    flat = replace(qp, q=np.zeros(qp.n_variables))
    return certify(flat, b, solve_qp(flat, b, solver="piqp"), FEASIBILITY_TOL)


#: PIQP settings of the last fallback: an equilibrated solve to tight tolerances.
TIGHT_PIQP = {
    "eps_abs": 1e-12,
    "eps_rel": 1e-12,
    "eps_duality_gap_abs": 1e-12,
    "eps_duality_gap_rel": 1e-12,
    "max_iter": 500,
}


#: Options that set a budget: an answer under such a limit is reported, never re-solved.
BUDGET_OPTIONS = frozenset({"time_limit", "max_iter", "maxiter", "max_time", "time_limit_sec"})


def solve_certified(
    qp: TreeQP,
    b: np.ndarray,
    *,
    solver: str = "piqp",
    solver_options: dict[str, Any] | None = None,
    workspace: Any = None,
    equilibrate: bool = True,
    tol: float = FEASIBILITY_TOL,
) -> Any:
    """Solve and certify; an answer that is not certified is solved again before it is reported.

    The fallbacks, in order, each only when the previous answer is neither certified
    optimal (:func:`~msmpc.qp.certify`) nor a checked verdict (infeasible,
    unbounded) — an answer called optimal that the certificate rejects
    (``"inaccurate"``), a verdict that did not check out (``"failed"``) or the backend's
    own default iteration limit (status ``"max_iter"``: PIQP stalls on some epigraph
    QPs that every other path solves); a limit the caller set (any
    :data:`BUDGET_OPTIONS` in ``solver_options``) is the caller's budget and its answer
    is reported as it is.  The fallbacks: the polish of a rejected answer; the same
    backend with the other scaling choice (equilibrated or as it
    is); PIQP on the equilibrated QP at tight tolerances (:data:`TIGHT_PIQP`) — before the
    other scaling when an equilibrated PIQP answer converged but was rejected (the QP was
    judged badly scaled as stated); the condensed
    DAQP path (exact active set) when the QP condenses to a positive definite one.  The
    first certified answer is returned; otherwise the first answer, with every attempt in
    its ``solver_status``.  ``attempts`` (a field of the returned solution, where it has
    one, else in ``solver_status``) lists ``"backend[, scaling]: status"`` per solve.
    """
    answer = solve_qp(qp, b, solver=solver, solver_options=solver_options, workspace=workspace,
                      equilibrate=equilibrate)  # fmt: skip
    return settle(qp, b, answer, solver=solver, solver_options=solver_options,
                  equilibrate=equilibrate, tol=tol)  # fmt: skip


def settle(
    qp: TreeQP,
    b: np.ndarray,
    answer: Any,
    *,
    solver: str = "piqp",
    solver_options: dict[str, Any] | None = None,
    equilibrate: bool = True,
    tol: float = FEASIBILITY_TOL,
) -> Any:
    """Certify an answer of :func:`solve_qp`; one that does not certify takes the fallbacks.

    :func:`solve_certified` with its first solve done: ``answer`` is what
    :func:`solve_qp` returned for ``qp``, ``b`` with these ``solver``, ``solver_options``
    and ``equilibrate`` (a search direction taken uncertified, certified once it is to be
    applied: :meth:`msmpc.control.MPC.certify_step`).  The same chain, the same result.
    """
    if not all(hasattr(answer, f) for f in ("z", "y", "lam", "mu", "status")):
        raise ValidationError(
            f"answer must be a solution of solve_qp (z, y, lam, mu, status), got "
            f"{type(answer).__name__}"
        )
    first = certify(qp, b, answer, tol)
    budget = BUDGET_OPTIONS & set(solver_options or {})
    if is_settled(first) or budget:  # a limit the caller set is the caller's
        return first
    attempts = [f"{solver}: {first.status}"]
    for name, run in _fallbacks(qp, b, solver, solver_options, equilibrate, first):
        try:
            sol = certify(qp, b, checked_verdict(qp, b, run(), name), tol)
        except (SolverError, ValidationError) as exc:  # e.g. too large to condense
            attempts.append(f"{name}: {type(exc).__name__}")
            continue
        attempts.append(f"{name}: {sol.status}")
        if is_settled(sol):
            return _with_attempts(sol, attempts)
    return _with_attempts(first, attempts)


#: Relative regularisation of the polishing system, and its refinement steps.
POLISH_REGULARISATION, POLISH_REFINEMENTS = 1e-11, 5
#: Active-set corrections of :func:`polish` (solves in all).
POLISH_ROUNDS = 4
#: A polished point violating a constraint by more than this (relative) corrects the set.
POLISH_VIOLATION = 1e-9


def polish(qp: TreeQP, b: np.ndarray, sol: Any, *, correct: bool = False) -> QPSolution:
    r"""Solve for the exact minimiser on the active set of an approximate answer.

    A constraint is taken active where its slack, relative to its unit group
    (:func:`~msmpc.qp.kkt_residuals`' sizes), is smaller than its multiplier
    relative to its scale — the answer's own evidence.  The equality-constrained QP

    .. math::
        \begin{bmatrix} P & A^\top & G_a^\top & I_a^\top \\ A & & & \\ G_a & & & \\
        I_a & & & \end{bmatrix}
        \begin{bmatrix} z \\ y \\ \lambda_a \\ \mu_a \end{bmatrix} =
        \begin{bmatrix} -q \\ b \\ h_a \\ \text{bound}_a \end{bmatrix}

    is solved in balanced units by one sparse LU factorisation of the system regularised to
    quasi-definiteness (:data:`POLISH_REGULARISATION`), refined against the exact system;
    inactive constraints get zero multipliers.
    What an interior-point method leaves a tolerance away from the bounds it meets is then
    on them, and its stationarity exact.  A degenerate answer (a constraint with both its
    slack and its multiplier small) can be guessed wrong: with ``correct``, the constraints
    the solve violates join the active set and those with a multiplier of the wrong sign
    leave it, for up to :data:`POLISH_ROUNDS` solves (a primal active-set correction; the
    last fallback of :func:`solve_certified`).  The result is certified like any answer (a
    wrong active set fails the certificate).

    Parameters
    ----------
    qp : TreeQP
        The QP.
    b : ndarray
        Its equality right-hand side.
    sol : solution
        The approximate answer whose active set is taken.
    correct : bool
        Whether to correct the active set (default: one solve on the answer's own).
    """
    from ..qp.certificate import active_sets

    rows, up_b, lo_b = active_sets(qp, b, sol)
    result = _polish_on(qp, b, sol, rows, up_b, lo_b)
    for _ in range(POLISH_ROUNDS - 1 if correct else 0):
        if result.status != "optimal":
            break
        changed = _corrected_active_set(qp, result, rows, up_b, lo_b)
        if changed is None:
            break
        rows, up_b, lo_b = changed
        result = _polish_on(qp, b, sol, rows, up_b, lo_b, rounds=result.iterations + 1)
    return result


def _corrected_active_set(qp: TreeQP, sol: QPSolution, rows, up_b, lo_b) -> tuple | None:
    """Add the constraints ``sol`` violates, drop wrong-sign multipliers; None if none."""
    tol = POLISH_VIOLATION
    slack = qp.h - qp.G @ sol.z
    scale = 1.0 + np.abs(qp.h)
    add_rows = np.flatnonzero(np.isfinite(qp.h) & (slack < -tol * scale))
    with np.errstate(invalid="ignore"):
        add_up = np.flatnonzero(sol.z - qp.ub > tol * (1.0 + np.abs(qp.ub)))
        add_lo = np.flatnonzero(qp.lb - sol.z > tol * (1.0 + np.abs(qp.lb)))
    keep_rows = rows[sol.lam[rows] >= 0]
    keep_up, keep_lo = up_b[sol.mu[up_b] >= 0], lo_b[sol.mu[lo_b] <= 0]
    if not (add_rows.size or add_up.size or add_lo.size) and keep_rows.size == rows.size \
            and keep_up.size == up_b.size and keep_lo.size == lo_b.size:  # fmt: skip
        return None
    return (np.union1d(keep_rows, add_rows), np.union1d(keep_up, add_up),
            np.setdiff1d(np.union1d(keep_lo, add_lo), add_up))  # fmt: skip


def _polish_on(qp, b, sol, rows, up_b, lo_b, rounds: int = 1) -> QPSolution:
    """One regularised, refined KKT solve on the given active set (see :func:`polish`)."""
    import scipy.sparse.linalg as spla

    t0 = time.perf_counter()
    n = qp.n_variables
    bnd = np.concatenate([up_b, lo_b])
    bal = qp_frame(qp).balance
    # in balanced units, regularised (quasi-definite, so the LU exists), then refined
    row_f = np.concatenate([bal.e, bal.f[rows], 1.0 / bal.d[bnd]])
    K, K_reg, _ = active_set_kkt(qp, bal, rows, bnd, row_f, POLISH_REGULARISATION)
    rhs = np.concatenate(
        [
            -bal.cost * bal.d * qp.q,
            row_f * np.concatenate([b, qp.h[rows], qp.ub[up_b], qp.lb[lo_b]]),
        ]
    )
    fail = QPSolution(
        z=sol.z, y=sol.y, lam=sol.lam, mu=sol.mu, status="failed",
        solver_status="polish: singular active-set system", solve_time=0.0,
        setup_time=0.0, iterations=0,
    )  # fmt: skip
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lu = spla.splu(K_reg)
            v = lu.solve(rhs)
            for _ in range(POLISH_REFINEMENTS):
                v = v + lu.solve(rhs - K @ v)
    except RuntimeError:
        return fail
    if not np.isfinite(v).all():
        return fail
    v[:n] *= bal.d
    v[n:] *= row_f / bal.cost
    m_eq, m_a = qp.n_equalities, int(rows.size)
    lam = np.zeros(qp.n_inequalities)
    lam[rows] = v[n + m_eq : n + m_eq + m_a]
    mu = np.zeros(n)
    k = n + m_eq + m_a
    mu[up_b] = v[k : k + up_b.size]
    mu[lo_b] = v[k + up_b.size :]
    return QPSolution(
        z=v[:n], y=v[n : n + m_eq], lam=lam, mu=mu, status="optimal",
        solver_status=f"polished on {m_a} rows and {bnd.size} bounds",
        solve_time=time.perf_counter() - t0, setup_time=0.0, iterations=rounds,
    )  # fmt: skip


def polished_if_better(qp: TreeQP, b: np.ndarray, sol: Any, tol: float) -> Any:
    """Return the :func:`polish` of a certified answer if it certifies with smaller residuals.

    An interior-point or first-order answer certified to ``tol`` can still be far from the
    minimiser of an ill-conditioned QP (an input weight of 1e-8: a residual of 1e-8 moves
    the controls by 1e-4); on its active set the minimiser is one linear solve away.
    """
    from ..qp.certificate import kkt_residuals

    try:
        better = polish(qp, b, sol)
    except (MSMPCError, ValueError, np.linalg.LinAlgError):
        return sol
    if better.status != "optimal":
        return sol
    new = kkt_residuals(qp, b, better.z, better.y, better.lam, better.mu)
    old = kkt_residuals(qp, b, sol.z, sol.y, sol.lam, sol.mu)
    if not new.holds(tol) or new.worst > old.worst:
        return sol
    note = f"{getattr(sol, 'solver_status', '')}; polished on its active set"
    return replace(better, solver_status=note, solve_time=sol.solve_time + better.solve_time,
                   setup_time=sol.setup_time, iterations=sol.iterations)  # fmt: skip


def is_settled(sol: Any) -> bool:
    """Whether ``sol`` is final: certified optimal or a checked verdict."""
    return sol.status in SETTLED


def _with_attempts(sol: Any, attempts: list[str]) -> Any:
    text = f"{sol.solver_status}; attempts: {', '.join(attempts)}"
    if isinstance(sol, QPSolution):
        return replace(sol, solver_status=text, attempts=tuple(attempts))
    return replace(sol, solver_status=text)


def _fallbacks(qp, b, solver, options, equilibrate, first):
    """``(name, solve)`` pairs of the fallback chain of :func:`solve_certified`."""
    opts = dict(options or {})
    if first.status == "inaccurate" and np.isfinite(first.z).all():
        yield "polish", lambda: polish(qp, b, first)
    other_scaling, tight_first = None, False
    if solver == "tree":  # an answer the certificate rejects: PIQP decides
        yield "piqp", lambda: _solve_qp(qp, b, "piqp", {}, None, equilibrate)
    elif solver != "daqp":
        scaled = equilibrate and (solver != "piqp" or equilibration_for(qp, None, always=False))
        other = not scaled
        label = f"{solver}, {'equilibrated' if other else 'as stated'}"
        other_scaling = (label, lambda: _solve_qp(qp, b, solver, opts, None, other, force=other))
        # an equilibrated PIQP answer that converged but missed the certificate wants more
        # accuracy in the same units before the units the QP was judged badly scaled in
        tight_first = solver == "piqp" and scaled and first.status == "inaccurate"
    if other_scaling is not None and not tight_first:
        yield other_scaling
    tight = {}

    def tight_solve():
        tight["sol"] = _solve_qp(qp, b, "piqp", TIGHT_PIQP, None, True, force=True)
        return tight["sol"]

    yield "piqp, equilibrated, tight", tight_solve
    if tight.get("sol") is not None and tight["sol"].status == "optimal":
        yield "polish of the tight answer", lambda: polish(qp, b, tight["sol"])
    if other_scaling is not None and tight_first:
        yield other_scaling
    if solver != "daqp":
        yield "daqp", lambda: _as_qp_solution(_solve_condensed(qp, b, {}, None, verdict=False))
    for label, answer in (("", first), (" of the tight answer", tight.get("sol"))):
        if answer is not None and answer.status in ("optimal", "inaccurate") \
                and np.isfinite(answer.z).all():  # fmt: skip
            yield f"polish{label}, active set corrected", \
                lambda a=answer: polish(qp, b, a, correct=True)  # fmt: skip


def _as_qp_solution(sol: Any) -> QPSolution:
    """Return a plain :class:`QPSolution` of any answer (multipliers recovered)."""
    if isinstance(sol, QPSolution):
        return sol
    return QPSolution(
        z=sol.z, y=sol.y, lam=sol.lam, mu=sol.mu, status=sol.status,
        solver_status=sol.solver_status, solve_time=sol.solve_time,
        setup_time=sol.setup_time, iterations=sol.iterations,
    )  # fmt: skip


def _solve_condensed(qp, b, options, workspace, verdict=True):
    """Solve on the condensed DAQP path; a non-optimal verdict is PIQP's (sparse).

    ``verdict=False`` returns DAQP's own non-optimal status (a fallback's answer).
    """
    from ..qp.condensed import condenses_positive_definite
    from .daqp_backend import DAQPWorkspace

    ws = workspace if isinstance(workspace, DAQPWorkspace) else DAQPWorkspace(**options)
    if not verdict and not condenses_positive_definite(qp, ws.condensed):
        raise SolverError("not a positive definite condensed QP", status="skipped",
                          solver="daqp")  # fmt: skip
    sol = ws.solve(qp, b)
    if sol.status == "optimal" or not verdict:
        return sol
    # DAQP's infeasibility and unboundedness verdicts carry no checked certificate here:
    # the sparse PIQP solve (with its Farkas check) gives the verdict
    again = _solve_qp(qp, b, "piqp", {}, None, True)
    note = f"condensed DAQP: {sol.status} ({sol.solver_status}); sparse PIQP: "
    return replace(again, solver_status=note + again.solver_status)


def _solve_qp(qp, b, solver, options, workspace, equilibrate, force=False):
    """One solve; ``force``: equilibrate even a well-scaled QP (a fallback's choice)."""
    if solver == AUTO:
        solver = auto_backend(qp)
    if solver == "daqp":
        return _solve_condensed(qp, b, options, workspace)
    if solver == "tree":
        return _solve_tree(qp, b, options, workspace)
    check_solver(solver, allow_auto=False)
    if workspace is not None and solver != "piqp":
        raise UnknownOptionError("workspace is only used with solver='piqp'")
    ws = workspace if workspace is not None or solver != "piqp" else PIQPWorkspace(**options)
    always = solver != "piqp" or force
    scaling = equilibration_for(qp, None if force else ws, always=always) if equilibrate else None
    if scaling is None:
        return _backend_solve(qp, b, solver, options, ws)
    sigma = scaling.magnitude(qp, b)
    s_qp, s_b = scaled_qp(scaling, qp, b, sigma, ws)
    if solver == "piqp":
        sol = ws.solve(s_qp, s_b, tolerances=SCALED_TOLERANCES["piqp"])
    else:
        options = {**SCALED_TOLERANCES.get(solver, {}), **options}
        sol = _explained(qp, b, solve_qpsolvers(s_qp, s_b, solver, options))
    return scaling.unscale(sol, sigma)


def _solve_tree(qp: TreeQP, b: np.ndarray, options: dict[str, Any], workspace: Any) -> Any:
    """Solve by the tree interior point; anything but "optimal" is solved again by sparse PIQP.

    So every infeasibility or unboundedness verdict is PIQP's checked one; only an
    iteration limit the caller set (``max_iter`` in ``options``) is reported as it is.
    """
    check_solver("tree", allow_auto=False)
    if workspace is not None and not isinstance(workspace, TreeWorkspace):
        raise UnknownOptionError("solver='tree' takes a TreeWorkspace as its workspace")
    ws = workspace if workspace is not None else TreeWorkspace(**options)
    sol = ws.solve(qp, b)
    if sol.status == "optimal" or (sol.status == "max_iter" and "max_iter" in options):
        return sol
    again = _solve_qp(qp, b, "piqp", {}, None, True)
    note = f"{sol.solver_status} ({sol.status}); sparse PIQP: "
    return replace(again, solver_status=note + again.solver_status)


def _explained(qp: TreeQP, b: np.ndarray, sol: QPSolution) -> QPSolution:
    """Return a qpsolvers answer whose failure the backend did not explain, classified by PIQP."""
    return replace(sol, status=_diagnose(qp, b)) if sol.status == FAILED else sol


def _backend_solve(qp, b, solver, options, ws):
    if solver == "piqp":
        return ws.solve(qp, b)
    return _explained(qp, b, solve_qpsolvers(qp, b, solver, options))
