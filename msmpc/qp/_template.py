"""What assembly leaves for stepping: the template of a tree QP's data and a step's data.

Shared by :mod:`msmpc.qp.assembly` (which builds a :class:`StepTemplate` with every QP) and
:mod:`msmpc.qp.stepping` (which writes a :class:`StepData` through it), so that neither imports
the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..problem.multistage import MultiStageProblem

__all__ = [
    "INACTIVE_RHS",
    "StepData",
    "StepTemplate",
    "default_data",
    "linear_term",
    "soft_rhs",
]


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
    """Return the data an assembled QP holds: x0 = 0, no u_prev, own references and bounds."""
    u_lo, u_up = problem.input_bounds
    x_lo, x_up = problem.state_bounds
    x_ref, u_ref = problem.references
    return StepData(
        x0=np.zeros((problem.n_scenarios, problem.nx)),
        u_prev=None,
        x_ref=x_ref,
        u_ref=u_ref,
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


def linear_term(t: StepTemplate, data: StepData) -> tuple[np.ndarray, float]:
    r"""Linear term and constant of the tracking and k = 0 rate terms.

    :math:`\tfrac12 (x-r)^\top Q (x-r) = \tfrac12 x^\top Q x - r^\top Q x + \tfrac12 r^\top Q r`,
    and likewise for R, the cross term S and :math:`R_\Delta` against :math:`u_{-1}`.  The
    problem's own references (:attr:`~msmpc.problem.MultiStageProblem.references`), without
    a k = 0 rate term or output reference, give the same arrays every step, computed once
    (kept in the template).
    """
    prob = t.problem
    sc = prob.stage_cost
    has_rate = sc is not None and sc.R_delta is not None and data.u_prev is not None
    has_yref = data.y_ref is not None and bool(data.y_ref.any())
    own = prob.references
    if has_rate or has_yref or data.x_ref is not own[0] or data.u_ref is not own[1]:
        return _reference_term(t, data, has_rate, has_yref)
    hit = t.variants.get("reference")
    if hit is None:
        hit = t.variants["reference"] = _reference_term(t, data, False, False)
    return hit


def _reference_term(t: StepTemplate, data: StepData, has_rate: bool, has_yref: bool):
    prob = t.problem
    N = prob.horizon
    sc, tc = prob.stage_cost, prob.terminal_cost
    xr = np.zeros((N + 1, prob.nx)) if data.x_ref is None else data.x_ref
    ur = np.zeros((N, prob.nu)) if data.u_ref is None else data.u_ref
    has_ref = (data.x_ref is not None and data.x_ref.any()) or (
        data.u_ref is not None and data.u_ref.any()
    )
    if not (has_ref or has_rate or has_yref):
        return t.q_base, 0.0
    gx = np.zeros((N + 1, prob.nx))
    gu = np.zeros((N, prob.nu))
    const = 0.0
    if sc is not None and has_ref:
        if sc.Q is not None:
            gx[:N] -= xr[:N] @ sc.Q
            const += 0.5 * float(np.einsum("ki,ij,kj->", xr[:N], sc.Q, xr[:N]))
        if sc.R is not None:
            gu -= ur @ sc.R
            const += 0.5 * float(np.einsum("ki,ij,kj->", ur, sc.R, ur))
        if sc.S is not None:
            gx[:N] -= ur @ sc.S.T
            gu -= xr[:N] @ sc.S
            const += float(np.einsum("ki,ij,kj->", xr[:N], sc.S, ur))
    if tc is not None and tc.Q is not None and has_ref:
        gx[N] -= tc.Q @ xr[N]
        const += 0.5 * float(xr[N] @ tc.Q @ xr[N])
    if has_yref:
        const += _output_reference_terms(sc, tc, data.y_ref, gx, gu, N)
    if has_rate:
        assert sc is not None and sc.R_delta is not None  # has_rate says so
        gu[0] -= sc.R_delta @ data.u_prev
        const += 0.5 * float(data.u_prev @ sc.R_delta @ data.u_prev)
    q = t.q_base.copy()
    w = t.weights
    q[t.x_idx] += w[:, None, None] * gx
    q[t.u_idx[:, :N]] += w[:, None, None] * gu
    return q, const * float(w.sum())


def _output_reference_terms(sc, tc, yr, gx, gu, N) -> float:
    r"""Add :math:`-C^\top Q_y y_{ref}` (and :math:`-D^\top Q_y y_{ref}`) to the gradients.

    Returns the constant :math:`\tfrac12 y_{ref}^\top Q_y y_{ref}` summed over the stages.
    """
    const = 0.0
    for cost, rows, stages in ((sc, yr[:N], slice(0, N)), (tc, yr[N:], slice(N, N + 1))):
        if cost is None or cost.Q_y is None:
            continue
        w = rows @ cost.Q_y  # (k, ny)
        if cost.C is not None:
            gx[stages] -= w @ cost.C
        if cost.D is not None and stages.stop <= N:
            gu[stages] -= w @ cost.D
        const += 0.5 * float(np.einsum("ki,ki->", w, rows))
    return const
