"""Naming what failed: QP variables, empty bounds, an infeasibility's rows, status errors.

A QP variable is named ``x[scenario s, stage k, component j]``; a non-optimal status raises
the :mod:`msmpc.errors` class of its kind, naming the constraints its certificate points at.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InfeasibleError, SolverError, UnboundedError
from .assembly import TreeQP

__all__ = ["describe_variable", "infeasibility_hint", "raise_empty_bounds", "raise_for_status"]


def describe_variable(qp: TreeQP, i: int) -> str:
    """Name QP variable ``i`` as ``x[s, k, j]``, ``u[s, k, j]``, a slack or the epigraph."""
    idx = qp.index
    for name, arr in (("x", idx.x), ("u", idx.u)):
        hit = np.argwhere(arr == i)
        if hit.size:
            s, k, j = hit[0]
            return f"{name}[scenario {s}, stage {k}, component {j}]"
    return "a slack" if i in idx.slack else "the epigraph variable"


def raise_empty_bounds(qp: TreeQP, solver: str) -> None:
    """Raise :class:`~msmpc.errors.InfeasibleError` naming the bounds with lower > upper."""
    bad = np.flatnonzero(qp.lb > qp.ub)
    where = ", ".join(describe_variable(qp, int(i)) for i in bad[:3])
    more = f" and {bad.size - 3} more" if bad.size > 3 else ""
    raise InfeasibleError(
        f"the bounds are empty by intersection (lower > upper) at {where}{more}: e.g. state "
        "bounds and terminal bounds that exclude each other; relax them, or use "
        "on_infeasible='soften' / soft constraints",
        status="invalid_bounds",
        solver=solver,
    )


def infeasibility_hint(qp: TreeQP, sol: Any) -> str:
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
                parts.append(f"the bound of {describe_variable(qp, int(i))}")
    return f"; the certificate points at {', '.join(parts)}" if parts else ""


#: What to try when a controller's QP is infeasible (``MPC`` has ``on_infeasible``).
CONTROLLER_REMEDY = "try on_infeasible='soften' or soft constraints"

#: What to try when an open-loop QP is infeasible (``msmpc.solve`` has no ``on_infeasible``).
OPEN_LOOP_REMEDY = (
    "try soft constraints (problem.with_options(soft_state=True, soft_terminal=True)) or "
    "looser bounds"
)


def raise_for_status(
    sol: Any, solver: str, qp: TreeQP | None = None, remedy: str = CONTROLLER_REMEDY
) -> None:
    """Raise the error of a non-optimal ``sol`` (nothing when it is optimal).

    ``remedy`` is what an infeasibility message suggests (:data:`CONTROLLER_REMEDY`, or
    :data:`OPEN_LOOP_REMEDY` for :func:`msmpc.solve`).
    """
    if sol.status == "optimal":
        return
    cls = {"infeasible": InfeasibleError, "unbounded": UnboundedError}.get(sol.status, SolverError)
    hint = ""
    if sol.status == "infeasible":
        where = infeasibility_hint(qp, sol) if qp is not None else ""
        hint = f"; the constraints cannot all hold{where} — {remedy}"
    raise cls(
        f"{solver} did not solve the tree QP: status {sol.status} ({sol.solver_status}){hint}",
        status=sol.solver_status,
        solver=solver,
    )
