"""Solving tree QPs: a cached native PIQP workspace and any qpsolvers backend.

``solver="piqp"`` (default) goes through :class:`PIQPWorkspace`, which sets PIQP up once and
afterwards calls ``update()`` with only the arrays that changed (PIQP then reuses its memory,
ordering and symbolic factorisation).  Any other name known to :mod:`qpsolvers` is solved
through :func:`qpsolvers.solve_problem`.  Either way the result is a certified
:class:`~msmpc.plan.Plan`; a non-optimal status raises :class:`~msmpc.errors.SolverError`
(:class:`~msmpc.errors.InfeasibleError` when the solver proves infeasibility) unless
``raise_on_failure=False``.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from . import equilibrate as _equilibrate
from .certificate import (
    FEASIBILITY_TOL,
    certify,
    check_infeasibility,
    check_unboundedness,
    qp_frame,
)
from .equilibrate import Equilibration
from .errors import (
    InfeasibleError,
    MSMPCError,
    ShapeError,
    SolverError,
    SolverNotFoundError,
    UnboundedError,
    UnknownOptionError,
    ValidationError,
)
from .online import step_data, step_qp
from .plan import Plan
from .problem import MultiStageProblem
from .tree_qp import TreeQP, assemble

__all__ = [
    "FEASIBILITY_TOL",
    "PIQPWorkspace",
    "QPSolution",
    "available_solvers",
    "solve",
    "solve_qp",
]


def available_solvers() -> list[str]:
    """QP solvers usable here: ``"piqp"`` (native path) and every installed qpsolvers backend."""
    import qpsolvers

    names = set(qpsolvers.available_solvers)
    try:
        import piqp  # noqa: F401

        names.add("piqp")
    except ImportError:  # pragma: no cover - piqp is a core dependency
        pass
    return sorted(names)


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Raw solver output in msmpc's sign convention (see :func:`msmpc.plan.kkt_residuals`)."""

    z: np.ndarray
    y: np.ndarray
    lam: np.ndarray
    mu: np.ndarray
    status: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int
    attempts: tuple[str, ...] = ()


_PIQP_STATUS = {
    "PIQP_SOLVED": "optimal",
    "PIQP_PRIMAL_INFEASIBLE": "infeasible",
    "PIQP_DUAL_INFEASIBLE": "unbounded",
    "PIQP_MAX_ITER_REACHED": "max_iter",
}


def _check_qp_data(qp: TreeQP, b: np.ndarray) -> None:
    """Guard PIQP against data it would reject (a failed setup can crash the process)."""
    n = qp.n_variables
    if b.shape != (qp.n_equalities,):
        raise ShapeError(f"b must have shape ({qp.n_equalities},), got {b.shape}")
    for name, arr in (
        ("P", qp.P.data),
        ("q", qp.q),
        ("A", qp.A.data),
        ("b", b),
        ("G", qp.G.data),
        ("h", qp.h),
    ):
        if not np.all(np.isfinite(arr)):
            raise SolverError(
                f"QP data {name} contains NaN or inf", status="invalid_data", solver="piqp"
            )
    if (
        qp.lb.shape != (n,)
        or qp.ub.shape != (n,)
        or np.any(np.isnan(qp.lb))
        or np.any(np.isnan(qp.ub))
    ):
        raise SolverError("QP bounds lb/ub are malformed", status="invalid_data", solver="piqp")
    if np.any(qp.lb > qp.ub):
        _raise_empty_bounds(qp, "piqp")


def _describe_variable(qp: TreeQP, i: int) -> str:
    """Name QP variable ``i`` as ``x[s, k, j]``, ``u[s, k, j]``, a slack or the epigraph."""
    idx = qp.index
    for name, arr in (("x", idx.x), ("u", idx.u)):
        hit = np.argwhere(arr == i)
        if hit.size:
            s, k, j = hit[0]
            return f"{name}[scenario {s}, stage {k}, component {j}]"
    return "a slack" if i in idx.slack else "the epigraph variable"


def _raise_empty_bounds(qp: TreeQP, solver: str) -> None:
    bad = np.flatnonzero(qp.lb > qp.ub)
    where = ", ".join(_describe_variable(qp, int(i)) for i in bad[:3])
    more = f" and {bad.size - 3} more" if bad.size > 3 else ""
    raise InfeasibleError(
        f"the bounds are empty by intersection (lower > upper) at {where}{more}: e.g. state "
        "bounds and terminal bounds that exclude each other; relax them, or use "
        "on_infeasible='soften' / soft constraints",
        status="invalid_bounds",
        solver=solver,
    )


def _infeasibility_hint(qp: TreeQP, sol: QPSolution) -> str:
    """Name the constraints with the largest multipliers of an infeasibility certificate."""
    idx = qp.index
    parts = []
    if sol.lam.size and np.all(np.isfinite(sol.lam)) and np.abs(sol.lam).max() > 0:
        top = np.argsort(-np.abs(sol.lam))[:2]
        for r in top:
            if abs(sol.lam[r]) > 1e-3 * np.abs(sol.lam).max() and idx.row_family.size:
                s, k = idx.row_owner[r]
                parts.append(f"{idx.row_family[r]} row (scenario {s}, stage {k})")
    if sol.mu.size and np.all(np.isfinite(sol.mu)) and np.abs(sol.mu).max() > 0:
        for i in np.argsort(-np.abs(sol.mu))[:2]:
            if abs(sol.mu[i]) > 1e-3 * np.abs(sol.mu).max():
                parts.append(f"the bound of {_describe_variable(qp, int(i))}")
    return f"; the certificate points at {', '.join(parts)}" if parts else ""


def _shares_matrices(qp: TreeQP, old: TreeQP) -> bool:
    return qp.P is old.P and qp.A is old.A and qp.G is old.G


def _check_vectors(qp: TreeQP, b: np.ndarray, old: TreeQP, old_b: np.ndarray) -> None:
    """Check only the vectors that are new objects (the cheap part of ``_check_qp_data``)."""
    for name, new, prev in (("q", qp.q, old.q), ("b", b, old_b), ("h", qp.h, old.h)):
        if new is not prev and not np.isfinite(new).all():
            raise SolverError(
                f"QP data {name} contains NaN or inf", status="invalid_data", solver="piqp"
            )
    if qp.lb is not old.lb or qp.ub is not old.ub:
        if np.isnan(qp.lb).any() or np.isnan(qp.ub).any():
            raise SolverError("QP bounds lb/ub are malformed", status="invalid_data", solver="piqp")
        if (qp.lb > qp.ub).any():
            _raise_empty_bounds(qp, "piqp")


def new_piqp_solver(settings: dict[str, Any]) -> Any:
    """Return a ``piqp.SparseSolver`` with ``settings`` applied (a wrong type: a clear error)."""
    import piqp

    solver = piqp.SparseSolver()
    for key, val in settings.items():
        try:
            setattr(solver.settings, key, val)
        except (TypeError, ValueError) as exc:
            raise UnknownOptionError(
                f"PIQP setting {key}={val!r} has the wrong type: {exc}"
            ) from exc
    return solver


class PIQPWorkspace:
    """A PIQP sparse solver that is set up once and then only updated.

    Parameters
    ----------
    **settings
        PIQP settings (``eps_abs``, ``eps_rel``, ``max_iter``, ``kkt_solver`` as a
        ``piqp.KKTSolver`` member name, ...).  Unknown names raise
        :class:`~msmpc.errors.UnknownOptionError`.

    Notes
    -----
    :meth:`solve` compares the new QP data with the data PIQP holds: an unchanged sparsity
    pattern leads to ``update()`` with only the changed arrays, a changed pattern to a new
    ``setup()``.  ``n_setups`` and ``n_updates`` count both.
    """

    def __init__(self, **settings: Any) -> None:
        import piqp

        self._piqp = piqp
        probe = piqp.SparseSolver()
        known = [a for a in dir(probe.settings) if not a.startswith("_")]
        unknown = sorted(set(settings) - set(known))
        if unknown:
            raise UnknownOptionError(f"PIQP has no setting(s) {unknown}; known settings: {known}")
        self._settings = {"verbose": False, **settings}
        if isinstance(self._settings.get("kkt_solver"), str):
            name = self._settings["kkt_solver"]
            members = list(piqp.KKTSolver.__members__)
            if name not in members:
                raise UnknownOptionError(f"kkt_solver must be one of {members}, got {name!r}")
            self._settings["kkt_solver"] = piqp.KKTSolver.__members__[name]
        self._solver = None
        self._qp: TreeQP | None = None
        self._data: dict[str, Any] = {}
        self.n_setups = 0
        self.n_updates = 0
        self._equilibrations: dict[tuple[int, int, int], tuple[Any, ...]] = {}
        self._last_scaled: tuple[Any, float, Any] | None = None
        self._last_equilibration: Any = None
        #: Reuse the first scaling decision and factors for new matrices of the same pattern
        #: (set by :meth:`msmpc.mpc.MPC.update_systems`; exact, see ``Equilibration.rescaled``).
        self.keep_scaling = False
        self._scaling_decision: tuple[Any, Any] | None = None
        self._wanted: dict[str, float] = {}
        self._applied: dict[str, float] = {}
        self._defaults: dict[str, float] = {}

    @property
    def settings(self) -> dict[str, Any]:
        """The PIQP settings of this workspace (validated; a copy)."""
        return dict(self._settings)

    @property
    def last_qp(self) -> TreeQP | None:
        """The QP this workspace solved last (a template for :func:`assemble` ``like=``)."""
        return self._qp

    @staticmethod
    def _pattern(mat: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        return mat.indptr, mat.indices, mat.shape

    def _upper(self, P: sp.csc_matrix) -> sp.csc_matrix:
        """Upper triangle of ``P``; a P of the cached pattern only has its values sliced."""
        cache = getattr(self, "_triu", None)
        if cache is not None and cache[0] is P:
            return cache[1]
        if cache is not None and cache[2] is P.indices and cache[3] is P.indptr:
            up = cache[1]
            P_up = sp.csc_matrix((P.data[cache[4]], up.indices, up.indptr), shape=P.shape)
        else:
            col = np.repeat(np.arange(P.shape[1]), np.diff(P.indptr))
            mask = np.flatnonzero(P.indices <= col)
            P_up = sp.csc_matrix(
                (P.data[mask], P.indices[mask], np.searchsorted(mask, P.indptr).astype(np.int32)),
                shape=P.shape,
            )
            cache = (None, None, P.indices, P.indptr, mask)
        self._triu = (P, P_up, cache[2], cache[3], cache[4])
        return P_up

    def _new_data(self, qp: TreeQP, b: np.ndarray) -> dict[str, Any]:
        m = qp.n_inequalities
        P_up = self._upper(qp.P)
        return {
            "P": P_up,
            "c": qp.q,
            "A": qp.A,
            "b": b,
            "G": qp.G if m else None,
            "h_l": (
                self._data.get("h_l")
                if self._data.get("h_l") is not None and self._data["h_l"].shape == (m,)
                else np.full(m, -np.inf)
            )
            if m
            else None,
            "h_u": qp.h if m else None,
            "x_l": qp.lb,
            "x_u": qp.ub,
        }

    def _same_pattern(self, new: dict[str, Any]) -> bool:
        old = self._data
        if not old:
            return False
        for key in ("P", "A", "G"):
            a, b = old[key], new[key]
            if (a is None) != (b is None):
                return False
            if a is None:
                continue
            if a.indices is b.indices and a.indptr is b.indptr:
                continue
            pa, pb = self._pattern(a), self._pattern(b)
            if pa[2] != pb[2] or not (
                np.array_equal(pa[0], pb[0]) and np.array_equal(pa[1], pb[1])
            ):
                return False
        return all(
            (old[k] is None and new[k] is None)
            or (old[k] is not None and new[k] is not None and old[k].shape == new[k].shape)
            for k in ("c", "b", "h_u", "x_l", "x_u")
        )

    def solve(
        self, qp: TreeQP, b: np.ndarray, *, tolerances: dict[str, float] | None = None
    ) -> QPSolution:
        """Solve ``qp`` with right-hand side ``b`` (setup or in-place update as needed).

        ``tolerances`` replace the default termination settings for this solve (settings
        the workspace was created with take precedence).
        """
        t0 = time.perf_counter()
        self._wanted = {k: v for k, v in (tolerances or {}).items() if k not in self._settings}
        if self._solver is not None and qp is self._qp:
            # Same assembled QP object: only the right-hand side can differ.
            if b.shape != self._data["b"].shape or not np.all(np.isfinite(b)):
                _check_qp_data(qp, b)
            if not np.array_equal(b, self._data["b"]):
                self._solver.update(b=b)
                self._data["b"] = b
                self.n_updates += 1
            return self._run(qp, t0)
        if self._qp is None or not _shares_matrices(qp, self._qp):
            _check_qp_data(qp, b)
        else:
            _check_vectors(qp, b, self._qp, self._data["b"])
        new = self._new_data(qp, b)
        if self._solver is None or not self._same_pattern(new):
            solver = new_piqp_solver(self._settings)
            solver.setup(**new)
            self._solver = solver
            self._applied = {}
            self.n_setups += 1
        else:
            changed = {}
            for key, val in new.items():
                old = self._data[key]
                if val is None or val is old:
                    continue
                if sp.issparse(val):
                    if not np.array_equal(val.data, old.data):
                        changed[key] = val
                elif not np.array_equal(val, old):
                    changed[key] = val
            if "h_u" in changed:
                changed["h_l"] = self._data["h_l"]
                new["h_l"] = self._data["h_l"]
            if changed:
                self._solver.update(**changed)
                self.n_updates += 1
        self._data = new
        self._qp = qp
        return self._run(qp, t0)

    def _apply_tolerances(self) -> None:
        """Set the solve's termination settings (and restore defaults after a tight solve)."""
        if self._wanted == self._applied:
            return
        for key in set(self._applied) - set(self._wanted):
            setattr(self._solver.settings, key, self._defaults[key])
        for key, val in self._wanted.items():
            self._defaults.setdefault(key, getattr(self._solver.settings, key))
            setattr(self._solver.settings, key, val)
        self._applied = dict(self._wanted)

    def _run(self, qp: TreeQP, t0: float) -> QPSolution:
        self._apply_tolerances()
        t1 = time.perf_counter()
        status = self._solver.solve()
        t2 = time.perf_counter()
        res = self._solver.result
        lam = (np.asarray(res.z_u) - np.asarray(res.z_l)) if qp.n_inequalities else np.zeros(0)
        mu = np.asarray(res.z_bu) - np.asarray(res.z_bl)
        raw = status.name
        return QPSolution(
            z=np.array(res.x),
            y=np.array(res.y),
            lam=lam,
            mu=mu,
            status=_PIQP_STATUS.get(raw, "failed"),
            solver_status=raw,
            solve_time=t2 - t1,
            setup_time=t1 - t0,
            iterations=int(res.info.iter),
        )


#: Default wall-time limit (seconds) of every backend call; ``solver_options`` override it.
TIME_LIMIT = 60.0

#: Quiet, time-limited defaults of qpsolvers backends (option names are the backends').
_BACKEND_DEFAULTS: dict[str, dict[str, Any]] = {
    "highs": {"output_flag": False, "time_limit": TIME_LIMIT},
    "clarabel": {"time_limit": TIME_LIMIT},
    "osqp": {"time_limit": TIME_LIMIT},
    "proxqp": {},
    "daqp": {},
}


def _backend_status(sol: Any) -> str:
    """Map a backend's own status (qpsolvers ``extras``) to msmpc's status words."""
    extras = getattr(sol, "extras", {}) or {}
    raw = extras.get("status")
    if raw is None and "info" in extras:
        raw = getattr(extras["info"], "status", None)
    text = str(raw).lower().replace("_", " ") if raw is not None else ""
    if "dual infeasible" in text or "dualinfeasible" in text or "unbounded" in text:
        return "unbounded"
    if "infeasible" in text:
        return "infeasible"
    if "time" in text or "max iter" in text or "maxiter" in text or "maxtime" in text:
        return "max_iter"
    return "failed"


def _diagnose(qp: TreeQP, b: np.ndarray) -> str:
    """Classify a failure the backend did not explain: infeasible, unbounded or failed."""
    try:
        probe = solve_qp(qp, b, solver_options={"max_iter": 500})
    except SolverError as exc:
        return "infeasible" if isinstance(exc, InfeasibleError) else "failed"
    return probe.status if probe.status in ("infeasible", "unbounded") else "failed"


def _solve_qpsolvers(qp: TreeQP, b: np.ndarray, solver: str, options: dict[str, Any]) -> QPSolution:
    import qpsolvers

    from .io import suppress_stdout

    if np.any(qp.lb > qp.ub):
        _raise_empty_bounds(qp, solver)
    t0 = time.perf_counter()
    problem = qpsolvers.Problem(
        qp.P,
        qp.q,
        qp.G if qp.n_inequalities else None,
        qp.h if qp.n_inequalities else None,
        qp.A,
        b,
        qp.lb,
        qp.ub,
    )
    t1 = time.perf_counter()
    opts = {**_BACKEND_DEFAULTS.get(solver, {}), **options}
    try:
        with warnings.catch_warnings(), suppress_stdout():
            warnings.simplefilter("ignore")  # the status is reported by msmpc, not as a warning
            sol = qpsolvers.solve_problem(problem, solver=solver, **opts)
    except qpsolvers.exceptions.QPError as exc:
        raise SolverError(
            f"{solver} failed: {exc}", status=type(exc).__name__, solver=solver
        ) from exc
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise UnknownOptionError(
            f"{solver} rejected its options {sorted(opts)}: {exc}; check the names and "
            "types of solver_options against the backend's documentation"
        ) from exc
    t2 = time.perf_counter()
    n = qp.n_variables
    found = bool(sol.found) and sol.x is not None
    extras = getattr(sol, "extras", {}) or {}
    raw_status = str(extras.get("status", "found" if found else "not found"))
    status = "optimal" if found else _backend_status(sol)
    if status == "failed":
        status = _diagnose(qp, b)
    return QPSolution(
        z=np.asarray(sol.x, dtype=float) if found else np.full(n, np.nan),
        y=np.asarray(sol.y, dtype=float) if sol.y is not None else np.zeros(qp.n_equalities),
        lam=np.asarray(sol.z, dtype=float) if sol.z is not None else np.zeros(qp.n_inequalities),
        mu=np.asarray(sol.z_box, dtype=float) if sol.z_box is not None else np.zeros(n),
        status=status,
        solver_status=raw_status,
        solve_time=t2 - t1,
        setup_time=t1 - t0,
        iterations=-1,
    )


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
    :class:`~msmpc.active_set.DAQPWorkspace` for ``solver="daqp"``) is reused, so repeated
    solves of QPs with one sparsity pattern only update the solver's data.  A badly scaled
    QP is equilibrated first (:mod:`msmpc.equilibrate`) and its solution returned in the
    original units; ``equilibrate=False`` hands the QP to the backend as it is.

    ``solver="daqp"`` is msmpc's native condensed path (:mod:`msmpc.condensed`, solved by
    DAQP's dual active-set method, states recovered, multipliers mapped back; never
    equilibrated — its tolerances act on the condensed rows); a non-optimal DAQP verdict is
    confirmed by a sparse PIQP solve, whose status is returned.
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

    In balanced units (:func:`~msmpc.certificate.qp_frame`):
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
    optimal (:func:`~msmpc.certificate.certify`) nor a checked verdict (infeasible,
    unbounded) — an answer called optimal that the certificate rejects
    (``"inaccurate"``) or a verdict that did not check out (``"failed"``); an iteration or
    time limit (status ``"max_iter"``, or any :data:`BUDGET_OPTIONS` in
    ``solver_options``) is the caller's budget and is reported as it is: the same
    backend with the other scaling choice (equilibrated or as it
    is); PIQP on the equilibrated QP at tight tolerances (:data:`TIGHT_PIQP`); the condensed
    DAQP path (exact active set) when the QP condenses to a positive definite one.  The
    first certified answer is returned; otherwise the first answer, with every attempt in
    its ``solver_status``.  ``attempts`` (a field of the returned solution, where it has
    one, else in ``solver_status``) lists ``"backend[, scaling]: status"`` per solve.
    """
    first = certify(qp, b, solve_qp(qp, b, solver=solver, solver_options=solver_options,
                                    workspace=workspace, equilibrate=equilibrate), tol)  # fmt: skip
    budget = BUDGET_OPTIONS & set(solver_options or {})
    if _settled(first) or first.status == "max_iter" or budget:  # a limit is the caller's
        return first
    attempts = [f"{solver}: {first.status}"]
    for name, run in _fallbacks(qp, b, solver, solver_options, equilibrate, first):
        try:
            sol = certify(qp, b, checked_verdict(qp, b, run(), name), tol)
        except (SolverError, ValidationError) as exc:  # e.g. too large to condense
            attempts.append(f"{name}: {type(exc).__name__}")
            continue
        attempts.append(f"{name}: {sol.status}")
        if _settled(sol):
            return _with_attempts(sol, attempts)
    return _with_attempts(first, attempts)


#: Relative regularisation of the polishing system, and its refinement steps.
POLISH_REGULARISATION, POLISH_REFINEMENTS = 1e-11, 5


def polish(qp: TreeQP, b: np.ndarray, sol: Any) -> QPSolution:
    r"""Solve for the exact minimiser on the active set of an approximate answer (one linear solve).

    A constraint is taken active where its slack, relative to its unit group
    (:func:`~msmpc.certificate.kkt_residuals`' sizes), is smaller than its multiplier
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
    on them, and its stationarity exact.  The result is certified like any answer (a wrong
    guess of the active set fails the certificate).
    """
    import scipy.sparse.linalg as spla

    from .certificate import active_sets

    t0 = time.perf_counter()
    n = qp.n_variables
    rows, up_b, lo_b = active_sets(qp, b, sol)
    bnd = np.concatenate([up_b, lo_b])
    eye = sp.csr_matrix((np.ones(bnd.size), (np.arange(bnd.size), bnd)), shape=(bnd.size, n))
    bal = qp_frame(qp).balance
    # in balanced units, regularised (quasi-definite, so the LU exists), then refined
    row_f = np.concatenate([bal.e, bal.f[rows], 1.0 / bal.d[bnd]])
    D, R = sp.diags(bal.d), sp.diags(row_f)
    C = (R @ sp.vstack([qp.A, qp.G[rows], eye]) @ D).tocsc()
    K = sp.bmat([[bal.cost * (D @ qp.P @ D), C.T], [C, None]], format="csc")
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
    delta = POLISH_REGULARISATION * float(np.abs(K.data).max(initial=1.0))
    m = C.shape[0]
    reg = sp.diags(np.concatenate([np.full(n, delta), np.full(m, -delta)]), format="csc")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lu = spla.splu(K + reg)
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
        solve_time=time.perf_counter() - t0, setup_time=0.0, iterations=1,
    )  # fmt: skip


def _polished_if_better(qp: TreeQP, b: np.ndarray, sol: Any, tol: float) -> Any:
    """Return the :func:`polish` of a certified answer if it certifies with smaller residuals.

    An interior-point or first-order answer certified to ``tol`` can still be far from the
    minimiser of an ill-conditioned QP (an input weight of 1e-8: a residual of 1e-8 moves
    the controls by 1e-4); on its active set the minimiser is one linear solve away.
    """
    from .certificate import kkt_residuals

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


def _settled(sol: Any) -> bool:
    return sol.status in ("optimal", "infeasible", "unbounded")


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
    if solver != "daqp":
        scaled = equilibrate and (solver != "piqp" or _equilibration(qp, None, always=False))
        other = not scaled
        label = f"{solver}, {'equilibrated' if other else 'as stated'}"
        yield label, lambda: _solve_qp(qp, b, solver, opts, None, other, force=other)
    tight = {}

    def tight_solve():
        tight["sol"] = _solve_qp(qp, b, "piqp", TIGHT_PIQP, None, True, force=True)
        return tight["sol"]

    yield "piqp, equilibrated, tight", tight_solve
    if tight.get("sol") is not None and tight["sol"].status == "optimal":
        yield "polish of the tight answer", lambda: polish(qp, b, tight["sol"])
    if solver != "daqp":
        yield "daqp", lambda: _as_qp_solution(_solve_condensed(qp, b, {}, None, verdict=False))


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
    from .active_set import DAQPWorkspace

    ws = workspace if isinstance(workspace, DAQPWorkspace) else DAQPWorkspace(**options)
    if not verdict and not ws.condensed(qp).positive_definite:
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
    if solver == "daqp":
        return _solve_condensed(qp, b, options, workspace)
    if solver != "piqp" and solver not in available_solvers():
        raise SolverNotFoundError(
            f"solver {solver!r} is not available; available solvers: {available_solvers()}"
        )
    if workspace is not None and solver != "piqp":
        raise UnknownOptionError("workspace is only used with solver='piqp'")
    ws = workspace if workspace is not None or solver != "piqp" else PIQPWorkspace(**options)
    always = solver != "piqp" or force
    scaling = _equilibration(qp, None if force else ws, always=always) if equilibrate else None
    if scaling is None:
        return _backend_solve(qp, b, solver, options, ws)
    sigma = scaling.magnitude(qp, b)
    scaled_qp, scaled_b = _scaled_qp(scaling, qp, b, sigma, ws)
    if solver == "piqp":
        sol = ws.solve(scaled_qp, scaled_b, tolerances=SCALED_TOLERANCES["piqp"])
    else:
        options = {**SCALED_TOLERANCES.get(solver, {}), **options}
        sol = _solve_qpsolvers(scaled_qp, scaled_b, solver, options)
    return scaling.unscale(sol, sigma)


def _backend_solve(qp, b, solver, options, ws):
    if solver == "piqp":
        return ws.solve(qp, b)
    return _solve_qpsolvers(qp, b, solver, options)


def _equilibration(qp: TreeQP, ws: PIQPWorkspace | None, *, always: bool) -> Equilibration | None:
    """Equilibrate ``qp``'s matrices (cached per workspace); None when not needed.

    PIQP (absolute tolerances of 1e-8 and a fast per-step path) gets the QP as it is when
    :func:`~msmpc.equilibrate.is_well_scaled` — decided once per set of matrices, at the
    first solve with them; other backends always get the equilibrated QP and
    :data:`SCALED_TOLERANCES`, as their default tolerances are loose.
    """
    cache = ws._equilibrations if ws is not None and not always else {}
    key = (id(qp.P), id(qp.A), id(qp.G))
    hit = cache.get(key)
    if hit is not None:  # the entry holds the matrices, so their ids are still theirs
        return hit[0]
    if not all(np.isfinite(M.data).all() for M in (qp.P, qp.A, qp.G)):
        return None  # the backend's data check reports it
    if always:
        return _equilibrate.equilibrate(qp)
    if ws is not None and ws.keep_scaling and ws._scaling_decision is not None:
        first, source = ws._scaling_decision
        scaling = None if first is None else first.rescaled(qp, source)
    else:
        scaling = None
        if not _equilibrate.is_well_scaled(qp):
            scaling = _equilibrate.equilibrate(qp, like=ws._last_equilibration if ws else None)
            if ws is not None:
                ws._last_equilibration = scaling
        if ws is not None:
            ws._scaling_decision = (scaling, qp)
    if len(cache) >= 4:
        cache.pop(next(iter(cache)))
    cache[key] = (scaling, qp)  # qp keeps the matrices (and so their ids) alive
    return scaling


def _scaled_qp(scaling, qp, b, sigma, ws):
    """Scaled QP and b; the scaled QP object is reused while qp and sigma are unchanged."""
    last = ws._last_scaled if ws is not None else None
    if last is not None and last[0] is qp and last[1] == sigma:
        return last[2], scaling.e * b / sigma
    scaled_qp, scaled_b = scaling.scale(qp, b, sigma)
    if ws is not None:
        ws._last_scaled = (qp, sigma, scaled_qp)
    return scaled_qp, scaled_b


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


def _raise_for(sol: QPSolution, solver: str, qp: TreeQP | None = None) -> None:
    if sol.status == "optimal":
        return
    cls = {"infeasible": InfeasibleError, "unbounded": UnboundedError}.get(sol.status, SolverError)
    hint = ""
    if sol.status == "infeasible":
        where = _infeasibility_hint(qp, sol) if qp is not None else ""
        hint = (
            f"; the constraints cannot all hold{where} — try on_infeasible='soften' or "
            "soft constraints"
        )
    raise cls(
        f"{solver} did not solve the tree QP: status {sol.status} ({sol.solver_status}){hint}",
        status=sol.solver_status,
        solver=solver,
    )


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
    solver: str = "piqp",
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
        :func:`~msmpc.tree_qp.step_data`).
    disturbance_bounds : (lower, upper), optional
        Replacement bounds of a Box disturbance set.
    y_ref : array_like, shape (ny,) or (N+1, ny), optional
        Output reference of the output costs.
    solver : str
        ``"piqp"`` (native, default) or any name in :func:`available_solvers`.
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
        (:func:`msmpc.certificate.kkt_residuals`) are at most this; an answer that fails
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
    data = step_data(
        problem,
        x0,
        u_prev=u_prev,
        x_ref=x_ref,
        u_ref=u_ref,
        bounds=bounds,
        disturbance_bounds=disturbance_bounds,
        y_ref=y_ref,
    )
    if solver != "piqp" and solver not in available_solvers():
        raise SolverNotFoundError(
            f"solver {solver!r} is not available; available solvers: {available_solvers()}"
        )
    qp = step_qp(assemble(problem), data)
    b = qp.b
    can_split = problem.tree.is_decoupled and problem.objective == "expected"
    if decompose is True and not can_split:
        raise UnknownOptionError(
            "decompose=True needs a decoupled tree (no shared control) and objective='expected'"
        )
    split = can_split and problem.n_scenarios > 1 and decompose in ("auto", True)
    split = split and solver != "daqp"  # the condensed path decouples by itself
    sol = None
    if split:
        sol = certify(qp, b, _solve_split(qp, b, solver, solver_options), feasibility_tol)
    if sol is None or not _settled(sol):  # the whole tree QP, with its fallbacks
        sol = solve_certified(
            qp, b, solver=solver, solver_options=solver_options, tol=feasibility_tol
        )
    if polish and sol.status == "optimal" and solver != "daqp":
        sol = _polished_if_better(qp, b, sol, feasibility_tol)
    if raise_on_failure:
        _raise_for(sol, solver, qp)
    plan = Plan.from_solution(problem, qp, b, sol, solver, data=data, tol=feasibility_tol)
    return replace(plan, unique=minimiser_is_unique(qp))


def minimiser_is_unique(qp: TreeQP) -> bool | None:
    """Whether ``qp`` is strictly convex in its free variables (None: too large to check).

    The condensed Hessian (inputs after ties and blocking, slacks, epigraph; the states
    eliminated by the dynamics) is factorised when it fits the condensed path's size
    limits (:mod:`msmpc.solver_rule`).
    """
    from .condensed import condense_qp
    from .solver_rule import DENSE_WORK_LIMIT, MAX_CONDENSED_VARIABLES, condensed_size

    n_w, m = condensed_size(qp)
    if n_w > MAX_CONDENSED_VARIABLES or n_w * (n_w + m) > DENSE_WORK_LIMIT:
        return None
    return bool(condense_qp(qp).positive_definite)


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
