"""What assembly leaves for stepping: the template of a tree QP's data and a step's data.

Shared by :mod:`msmpc.qp.assembly` (which builds a :class:`StepTemplate` with every QP) and
:mod:`msmpc.qp.stepping` (which writes a :class:`StepData` through it), so that neither imports
the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..problem.multistage import MultiStageProblem

__all__ = ["INACTIVE_RHS", "StepData", "StepTemplate", "default_data", "soft_rhs"]


#: Values of ``h`` for rows that are switched off (coefficients set to zero): finite, since
#: PIQP permanently drops rows whose bounds are both infinite at set-up.
INACTIVE_RHS = 1.0


@dataclass(frozen=True, eq=False)
class StepTemplate:
    """What :func:`step_qp` needs to write one solve's data into the vectors."""

    q_base: np.ndarray
    h_base: np.ndarray
    lb_base: np.ndarray
    ub_base: np.ndarray
    soft_rows: tuple  # (rows, sign, key, flat positions) of soft state/terminal bounds
    rate0: dict  # k = 0 rate rows: rows, comp, sign, bound and G.data positions "g_pos"
    g_data: np.ndarray  # G.data with the k = 0 rate coefficients at zero
    p_data: np.ndarray  # P.data without the k = 0 rate term
    p_pos: np.ndarray  # positions in P.data of the u_0 R_delta blocks
    p_val: np.ndarray  # the values added there when u_prev is known
    x_idx: np.ndarray
    u_idx: np.ndarray
    n_main: int
    weights: np.ndarray
    problem: MultiStageProblem
    variants: dict = field(default_factory=dict)  # (P, G) with / without u_prev, built once


@dataclass(frozen=True, eq=False)
class StepData:
    """The data of one solve, validated and broadcast to full shapes (see :func:`step_data`).

    Attributes
    ----------
    x0 : ndarray, shape (S, nx)
    u_prev : ndarray (nu,) or None
        The previously applied input :math:`u_{-1}`.
    x_ref : ndarray, shape (N+1, nx), or None (zero)
    u_ref : ndarray, shape (N, nu), or None (zero)
    y_ref : ndarray, shape (N+1, ny), or None (zero)
        Output reference of the output costs (stages 0..N-1 stage cost, N terminal).
    u_min, u_max : ndarray, shape (n_controls, nu)
    x_min, x_max : ndarray, shape (S, N, nx)
    c : ndarray, shape (S, N, nx)
        Dynamics offsets (affine term plus disturbance vertex).
    """

    x0: np.ndarray
    u_prev: np.ndarray | None
    x_ref: np.ndarray | None
    u_ref: np.ndarray | None
    u_min: np.ndarray
    u_max: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    c: np.ndarray
    y_ref: np.ndarray | None = None


def default_data(problem: MultiStageProblem) -> StepData:
    """Return the data an assembled QP holds: x0 = 0, no u_prev, zero refs, own bounds."""
    u_lo, u_up = problem.input_bounds
    x_lo, x_up = problem.state_bounds
    return StepData(
        x0=np.zeros((problem.n_scenarios, problem.nx)),
        u_prev=None,
        x_ref=None,
        u_ref=None,
        u_min=u_lo,
        u_max=u_up,
        x_min=x_lo,
        x_max=x_up,
        c=problem.c,
    )


def soft_rhs(prob: MultiStageProblem, soft_rows: tuple, data: StepData, h: np.ndarray) -> None:
    """Right-hand sides of soft state / terminal bound rows from the solve's bounds."""
    t_lo, t_up = prob.terminal_bounds
    source = {"xmax": data.x_max, "xmin": data.x_min, "tmax": t_up, "tmin": t_lo}
    for rows, sign, key, pos in soft_rows:
        h[rows] = sign * source[key].ravel()[pos]
