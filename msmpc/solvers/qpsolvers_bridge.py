"""Any qpsolvers backend on a tree QP: one ``qpsolvers.solve_problem`` call, statuses mapped.

The options are the backend's own names (quiet and time-limited by default,
:data:`BACKEND_DEFAULTS`); a status the backend does not explain is returned as
``"failed"`` (the certified chain classifies it).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from ..errors import SolverError, UnknownOptionError
from ..qp.assembly import TreeQP
from ..qp.diagnostics import raise_empty_bounds
from .solution import QPSolution

__all__ = ["BACKEND_DEFAULTS", "TIME_LIMIT", "backend_status", "solve_qpsolvers"]


#: Default wall-time limit (seconds) of every backend call; ``solver_options`` override it.
TIME_LIMIT = 60.0


#: Quiet, time-limited defaults of qpsolvers backends (option names are the backends').
BACKEND_DEFAULTS: dict[str, dict[str, Any]] = {
    "highs": {"output_flag": False, "time_limit": TIME_LIMIT},
    "clarabel": {"time_limit": TIME_LIMIT},
    "osqp": {"time_limit": TIME_LIMIT},
    "proxqp": {},
    "daqp": {},
}


def backend_status(sol: Any) -> str:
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


def solve_qpsolvers(qp: TreeQP, b: np.ndarray, solver: str, options: dict[str, Any]) -> QPSolution:
    """Solve ``qp`` (right-hand side ``b``) with the qpsolvers backend ``solver``."""
    import qpsolvers

    from ..io import suppress_stdout

    if np.any(qp.lb > qp.ub):
        raise_empty_bounds(qp, solver)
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
    opts = {**BACKEND_DEFAULTS.get(solver, {}), **options}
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
    status = "optimal" if found else backend_status(sol)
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
