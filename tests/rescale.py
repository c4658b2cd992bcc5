"""A problem stated in other units: states × s_x, inputs × s_u, cost × s_c.

With physical variables :math:`x' = s_x x`, :math:`u' = s_u u` the dynamics become
:math:`x'^+ = A x' + (s_x/s_u) B u' + s_x c`, the cost :math:`s_c` times the original
(:math:`Q' = s_c Q / s_x^2`, :math:`q' = s_c q / s_x`, :math:`R' = s_c R / s_u^2`,
:math:`r' = s_c r / s_u`) and the bounds scale with their variable.  The rescaled problem's
solution is :math:`(s_x x^\\star, s_u u^\\star)` and its optimal value :math:`s_c J^\\star`.
"""

from __future__ import annotations

import numpy as np

import msmpc


def _cost(cost, sx, su, sc):
    if cost is None:
        return None
    return msmpc.QuadraticCost(
        Q=_scaled(cost.Q, sc / sx**2),
        R=_scaled(cost.R, sc / su**2),
        q=_scaled(cost.q, sc / sx),
        r=_scaled(cost.r, sc / su),
    )


def _scaled(value, s):
    return None if value is None else np.asarray(value, dtype=float) * s


def rescaled(problem, x0, sx=1.0, su=1.0, sc=1.0):
    """The problem and initial state in the new units (costs Q, R, q, r and box bounds)."""
    systems = [
        msmpc.DiscreteSystem(d.A, d.B * (sx / su), c=_scaled(d.c, sx), E=_scaled(d.E, sx))
        for d in problem.systems
    ]
    lo_u, up_u = problem.input_bounds
    lo_x, up_x = problem.state_bounds
    lo_t, up_t = problem.terminal_bounds
    new = problem.with_options(
        systems=systems,
        stage_cost=_cost(problem.stage_cost, sx, su, sc),
        terminal_cost=_cost(problem.terminal_cost, sx, su, sc),
        u_min=lo_u * su,
        u_max=up_u * su,
        x_min=lo_x * sx,
        x_max=up_x * sx,
        terminal_x_min=lo_t * sx,
        terminal_x_max=up_t * sx,
    )
    return new, np.asarray(x0, dtype=float) * sx


def rescaled_instance(problem, data, sx=1.0, su=1.0, sc=1.0):
    """Every feature of ``test_vocabulary.random_instance`` in other units, and its data.

    Beyond :func:`rescaled`: the cross term and input-change weight
    (:math:`S' = s_c S / (s_x s_u)`, :math:`R_\\Delta' = s_c R_\\Delta / s_u^2`), general rows
    (:math:`F' = F / s_x`, :math:`G' = G / s_u`, row bounds unchanged), the terminal
    polytope (:math:`H' = H / s_x`), rate limits (:math:`\\times s_u`), the disturbance gain
    (:math:`E' = s_x E`), the soft penalty (:math:`\\times s_c`: only rows are soft, and
    their slacks keep their units) and the references and previous input.
    """
    sc_cost, tc = problem.stage_cost, problem.terminal_cost
    stage = msmpc.QuadraticCost(
        Q=_scaled(sc_cost.Q, sc / sx**2), R=_scaled(sc_cost.R, sc / su**2),
        S=_scaled(sc_cost.S, sc / (sx * su)), R_delta=_scaled(sc_cost.R_delta, sc / su**2),
        q=_scaled(sc_cost.q, sc / sx), r=_scaled(sc_cost.r, sc / su),
    )  # fmt: skip
    rows = [
        msmpc.LinearConstraint(
            _scaled(c.F, 1.0 / sx),
            _scaled(c.G, 1.0 / su),
            lower=c.lower,
            upper=c.upper,
            soft=c.soft,
            name=c.name,
        )
        for c in problem.constraints
    ]
    ts = problem.terminal_set
    systems = [
        msmpc.DiscreteSystem(d.A, d.B * (sx / su), c=_scaled(d.c, sx), E=_scaled(d.E, sx))
        for d in problem.systems
    ]
    lo_u, up_u = problem.input_bounds
    lo_x, up_x = problem.state_bounds
    new = problem.with_options(
        systems=systems, stage_cost=stage,
        terminal_cost=msmpc.QuadraticCost(Q=_scaled(tc.Q, sc / sx**2)),
        u_min=lo_u * su, u_max=up_u * su, x_min=lo_x * sx, x_max=up_x * sx,
        constraints=rows,
        terminal_set=None if ts is None else msmpc.Polytope(ts.H / sx, ts.h),
        du_min=_scaled(problem.du_min, su), du_max=_scaled(problem.du_max, su),
        soft_penalty=problem.soft_penalty * sc,
    )  # fmt: skip
    scale = {"x0": sx, "x_ref": sx, "u_ref": su, "u_prev": su}
    return new, {k: np.asarray(v, dtype=float) * scale[k] for k, v in data.items()}
