r"""What a solver's answer is allowed to claim: optimality and infeasibility, checked.

:func:`certify` demotes an "optimal" answer that violates a hard bound or a row
(``"inaccurate"``); :func:`check_infeasibility` demotes an infeasibility verdict that cannot
be trusted (``"failed"``).  Both judge the QP as stated, in the user's units, whatever
scaling the backend saw.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from .equilibrate import state_growth

__all__ = [
    "CERTIFICATE_TOL",
    "FEASIBILITY_TOL",
    "GROWTH_LIMIT",
    "certify",
    "check_infeasibility",
    "farkas_residual",
]

#: Absolute feasibility tolerance of the certificate applied to every "optimal" answer.
FEASIBILITY_TOL = 1e-6


def _onto_bounds(qp: Any, z: np.ndarray, tol: float) -> np.ndarray:
    """``z`` with bound violations up to ``tol * max(1, |bound|)`` clipped onto the bound.

    An interior-point or first-order backend stops a tolerance away from the bounds it
    meets; in physical units (a bound of 1e8) that tolerance is larger than any absolute
    one.  Larger violations are kept, for the certificate to see.
    """
    with np.errstate(invalid="ignore"):
        low = (z < qp.lb) & (qp.lb - z <= tol * np.maximum(1.0, np.abs(qp.lb)))
        high = (z > qp.ub) & (z - qp.ub <= tol * np.maximum(1.0, np.abs(qp.ub)))
    if not (low.any() or high.any()):
        return z
    z = z.copy()
    z[low], z[high] = qp.lb[low], qp.ub[high]
    return z


def _rows_hold_relative(qp, z, b, eq_res, in_res, tol) -> bool:
    r"""Check every row within ``tol`` of its own size, :math:`1 + |rhs_i| + |a_i|^\top|z|`.

    The second look of the certificate, for rows whose terms are large (inputs of 1e8 in
    a non-anticipativity row) — there rounding alone exceeds an absolute tolerance.
    """
    az = np.abs(z)
    eq_size = 1.0 + np.abs(b) + abs(qp.A) @ az
    if (np.abs(eq_res) > tol * eq_size).any():
        return False
    in_size = 1.0 + np.abs(qp.h) + abs(qp.G) @ az
    return not (in_res > tol * in_size).any()


def certify(qp: Any, b: np.ndarray, sol: Any, tol: float) -> Any:
    r"""Demote an "optimal" answer that violates a hard bound or row beyond ``tol``.

    Violations of simple bounds within ``tol`` relative to the bound are first clipped
    onto the bound (:func:`_onto_bounds`); then bounds are judged in absolute terms and
    equality and inequality rows relative to the size of the right-hand sides,
    :math:`\mathrm{tol}\,(1 + \max|rhs|)`, or failing that relative to their own size
    (:func:`_rows_hold_relative`).  A demoted answer gets status ``"inaccurate"``
    (raised as :class:`SolverError`): a plan called optimal satisfies every hard bound.
    """
    if sol.status != "optimal":
        return sol
    if hasattr(sol, "certified"):  # a condensed answer: judged on its own rows (same QP)
        return sol.certified(tol)
    z = sol.z
    with np.errstate(invalid="ignore"):
        bound_viol = max(float((qp.lb - z).max(initial=0.0)), float((z - qp.ub).max(initial=0.0)))
        if bound_viol > 0.0:
            z = _onto_bounds(qp, z, tol)
            bound_viol = max(float((qp.lb - z).max()), float((z - qp.ub).max()))
    eq_res, in_res = qp.A @ z - b, qp.G @ z - qp.h
    eq_viol = float(np.abs(eq_res).max(initial=0.0))
    in_viol = float(in_res.max(initial=0.0))
    rhs = max(float(np.abs(b).max(initial=0.0)), float(np.abs(qp.h).max(initial=0.0)))
    rows_ok = max(eq_viol, in_viol) <= tol * (1.0 + rhs)  # NaN fails here
    if not rows_ok and np.isfinite(z).all():
        rows_ok = _rows_hold_relative(qp, z, b, eq_res, in_res, tol)
    if bound_viol <= tol and rows_ok:
        return sol if z is sol.z else replace(sol, z=z)
    detail = (
        f"bound violation {bound_viol:.3g}, row violation {max(eq_viol, in_viol):.3g} "
        f"(tolerance {tol:g})"
    )
    return replace(sol, status="inaccurate", solver_status=f"{sol.solver_status}; {detail}")


#: States growing by more than 2**GROWTH_LIMIT over the horizon make an infeasibility
#: verdict of the sparse formulation meaningless at double precision.
GROWTH_LIMIT = 40.0

#: Largest relative residual of a PIQP infeasibility certificate that is accepted
#: (PIQP's own threshold, ``eps_primal_inf``, is 1e-4).
CERTIFICATE_TOL = 1e-6


def farkas_residual(qp: Any, b: np.ndarray, sol: Any) -> tuple[float, float]:
    r"""Relative residual and margin of an infeasibility certificate :math:`(y, \lambda, \mu)`.

    A certificate has :math:`A^\top y + G^\top \lambda + \mu = 0` and
    :math:`-b^\top y - h^\top \lambda - \sum \mu^+ ub + \sum \mu^- lb > 0` (both relative
    to the largest multiplier).
    """
    y, lam, mu = sol.y, sol.lam, sol.mu
    size = max(np.abs(v).max(initial=0.0) for v in (y, lam, mu))
    if not np.isfinite(size) or size == 0.0:
        return np.inf, -np.inf
    # a multiplier on an infinite bound cannot belong to a certificate: dropped, its size
    # then shows in the residual
    up = np.where(np.isfinite(qp.ub), np.maximum(mu, 0.0), 0.0)
    lo = np.where(np.isfinite(qp.lb), np.maximum(-mu, 0.0), 0.0)
    res = qp.A.T @ y + (up - lo) + (qp.G.T @ lam if qp.h.size else 0.0)
    bound_terms = up @ np.where(up > 0, qp.ub, 0.0) - lo @ np.where(lo > 0, qp.lb, 0.0)
    margin = -(b @ y) - (qp.h @ lam if qp.h.size else 0.0) - bound_terms
    return float(np.abs(res).max(initial=0.0) / size), float(margin / size)


def check_infeasibility(qp: Any, b: np.ndarray, sol: Any, solver: str, resolve: Any) -> Any:
    """Demote an infeasibility verdict that cannot be trusted to ``"failed"``.

    ``resolve(settings)`` solves the QP again with PIQP and the given settings.

    Two cases: the states grow by more than ``2**GROWTH_LIMIT`` over the horizon (the QP is
    then numerically indistinguishable from an infeasible one), or PIQP's certificate does
    not hold to :data:`CERTIFICATE_TOL`, also after iterating on with PIQP's infeasibility
    tolerances at 1e-10.  A failure to converge is never reported as
    infeasibility.
    """
    growth = state_growth(qp)
    if growth > GROWTH_LIMIT:
        note = (
            f"infeasibility not certifiable: the predicted states grow by 2^{growth:.0f} over "
            "the horizon — shorten it, pre-stabilise the prediction model, or scale the plant"
        )
        return replace(sol, status="failed", solver_status=f"{sol.solver_status}; {note}")
    if solver != "piqp":
        return sol
    residual, margin = farkas_residual(qp, b, sol)
    if residual <= CERTIFICATE_TOL and margin > 0:
        return sol
    # PIQP stops at a loose certificate: iterate on with a tight one before judging
    tight = {"eps_primal_inf": 1e-10, "eps_dual_inf": 1e-10, "max_iter": 500}
    again = resolve(tight)
    residual, margin = farkas_residual(qp, b, again)
    if again.status == "infeasible" and residual <= CERTIFICATE_TOL and margin > 0:
        return replace(again, solve_time=sol.solve_time + again.solve_time)
    note = f"infeasibility certificate not confirmed (residual {residual:.2g}, margin {margin:.2g})"
    return replace(sol, status="failed", solver_status=f"{sol.solver_status}; {note}")
