r"""The data of one solve, written into an assembled tree QP without re-assembly.

Everything that may change between solves — the measured state, the previously applied input
:math:`u_{-1}`, references, time-varying bounds, a Box disturbance's bounds — is *data*:
:func:`step_data` validates it and broadcasts it to full shapes (a :class:`StepData`), and
:func:`step_qp` writes it into the vectors ``q, b, h, lb, ub`` of a QP from
:func:`~msmpc.qp.assemble` (plus the values, never the pattern, of the few ``P``/``G``
entries that depend on whether :math:`u_{-1}` is known).  A fresh assembly and an updated one
with the same data are identical, so a factorised solver is updated in place.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .._validation import as_array, check_finite
from ..errors import ShapeError, ValidationError
from ..problem._resolve import time_varying
from ..problem.multistage import MultiStageProblem
from ._template import INACTIVE_RHS, StepData, StepTemplate, linear_term, soft_rhs
from .assembly import TreeQP

__all__ = ["BOUND_KEYS", "StepData", "step_data", "step_qp"]


BOUND_KEYS = ("u_min", "u_max", "x_min", "x_max")
_BOUND_SET = frozenset(BOUND_KEYS)


def _reference(name: str, value: Any, rows: int, n: int) -> np.ndarray | None:
    if value is None:
        return None
    arr = check_finite(name, as_array(name, value))
    if arr.shape == (n,):
        return _repeat_rows(arr, rows)
    if arr.shape == (rows, n):
        return arr
    raise ShapeError(f"{name} must have shape ({n},) or ({rows}, {n}), got {arr.shape}")


def _repeat_rows(arr: np.ndarray, rows: int) -> np.ndarray:
    """``arr`` (n,) stacked ``rows`` times, (rows, n) (what ``np.broadcast_to`` gives, faster)."""
    out = np.empty((rows, arr.size))
    out[...] = arr
    return out


def _online_bounds(problem: MultiStageProblem, bounds: Any) -> dict[str, np.ndarray]:
    """Resolve ``bounds`` overrides; a bound may not change between finite and infinite."""
    own = (*problem.input_bounds, *problem.state_bounds)
    out = dict(zip(BOUND_KEYS, own, strict=True))
    if bounds is None:
        return out
    if not isinstance(bounds, dict):
        raise ValidationError(f"bounds must be a dict with keys {BOUND_KEYS}, got {bounds!r}")
    unknown = () if bounds.keys() <= _BOUND_SET else sorted(set(bounds) - _BOUND_SET)
    if unknown:
        raise ValidationError(f"bounds has unknown key(s) {unknown}; known keys: {BOUND_KEYS}")
    S, N, nx, nu, nc = (
        problem.n_scenarios,
        problem.horizon,
        problem.nx,
        problem.nu,
        problem.n_controls,
    )
    changed = False
    for key, val in bounds.items():
        ref = out[key]
        new = _fast_bound(val, ref.shape)
        if new is None:  # any other accepted shape: the general (validating) path
            fill = -np.inf if key.endswith("min") else np.inf
            if key.startswith("u"):
                new = time_varying(key, val, fill, nc, nu, 1, N)[0]
            else:
                new = time_varying(key, val, fill, N, nx, S, N)
        if new is ref or (new.shape == ref.shape and bool((new == ref).all())):
            continue  # unchanged values: keep the problem's own array (the QP's as built)
        if np.isnan(new).any():
            raise ValidationError(f"bounds[{key!r}] contains NaN")
        if not np.array_equal(np.isfinite(new), np.isfinite(ref)):
            raise ValidationError(
                f"bounds[{key!r}] changes which entries are finite; the QP structure fixes "
                "that: state the bound (finite) in the problem and update its value"
            )
        out[key] = new
        changed = True
    if changed and ((out["u_min"] > out["u_max"]).any() or (out["x_min"] > out["x_max"]).any()):
        raise ValidationError("bounds: a lower bound exceeds its upper bound")
    return out


def _fast_bound(value: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """Return a scalar, trailing-dimension or full-shape bound as a view (else None)."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return np.broadcast_to(float(value), shape)
    if isinstance(value, np.ndarray) and value.dtype.kind == "f":
        if value.shape == shape:
            return value
        if value.shape == shape[-1:]:
            return np.broadcast_to(value, shape)
    return None


def step_data(
    problem: MultiStageProblem,
    x0: Any,
    *,
    u_prev: Any = None,
    x_ref: Any = None,
    u_ref: Any = None,
    bounds: dict[str, Any] | None = None,
    disturbance_bounds: Any = None,
    y_ref: Any = None,
    dynamics_offset: Any = None,
) -> StepData:
    """Validate the data of one solve and broadcast it to full shapes.

    Parameters
    ----------
    problem : MultiStageProblem
        The problem whose structure the data must fit.
    x0 : array_like, shape (nx,) or (S, nx)
        Measured state (or one per scenario).
    u_prev : array_like, shape (nu,), optional
        Previously applied input :math:`u_{-1}` (enables the k = 0 rate term and limits).
    x_ref : array_like, shape (nx,) or (N+1, nx), optional
        State reference over stages 0..N (default: the problem's ``x_ref``).
    u_ref : array_like, shape (nu,) or (N, nu), optional
        Input reference over stages 0..N-1 (default: the problem's ``u_ref``).
    bounds : dict, optional
        New values of ``u_min``, ``u_max`` (shapes as in the problem), ``x_min``,
        ``x_max``; which entries are finite must not change.
    disturbance_bounds : tuple (lower, upper), optional
        New bounds of a :class:`~msmpc.model.Box` disturbance set.
    y_ref : array_like, shape (ny,) or (N+1, ny), optional
        Output reference of the output costs (``QuadraticCost(C=..., D=..., Q_y=...)``).
    dynamics_offset : array_like, shape (nx,), (S, nx) or (S, N, nx), optional
        Added to the affine term of every dynamics row, :math:`x_{k+1} = A x_k + B u_k + c^s_k +
        d^s_k` — a measured disturbance, an estimated one (offset-free tracking), or a
        linearisation offset.
    """
    S, N, nx, nu = problem.n_scenarios, problem.horizon, problem.nx, problem.nu
    x0 = check_finite("x0", as_array("x0", x0))
    if x0.shape not in ((nx,), (S, nx)):
        raise ShapeError(
            f"x0 must have shape ({nx},) or, per scenario, ({S}, {nx}); got {x0.shape}"
        )
    if u_prev is not None:
        u_prev = check_finite("u_prev", as_array("u_prev", u_prev)).reshape(-1)
        if u_prev.shape != (nu,):
            raise ShapeError(f"u_prev must have shape ({nu},), got {np.shape(u_prev)}")
    own_x, own_u = problem.references  # the problem's own, unless the step gives one
    xr = own_x if x_ref is None else _reference("x_ref", x_ref, N + 1, nx)
    ur = own_u if u_ref is None else _reference("u_ref", u_ref, N, nu)
    yr = None
    if y_ref is not None:
        ny = _output_count(problem)
        if not ny:
            raise ValidationError("y_ref was given but no cost of the problem has outputs (Q_y)")
        yr = _reference("y_ref", y_ref, N + 1, ny)
    b = _online_bounds(problem, bounds)
    c = problem.affine_terms(_disturbance_vertices(problem, disturbance_bounds))
    if dynamics_offset is not None:
        c = c + _dynamics_offset(dynamics_offset, S, N, nx)
    data = object.__new__(StepData)  # validated above: skip the frozen __init__ (hot path)
    data.__dict__.update(
        x0=x0 if x0.ndim == 2 else _repeat_rows(x0, S), u_prev=u_prev, x_ref=xr, u_ref=ur, c=c,
        y_ref=yr, **b,
    )  # fmt: skip
    return data


def _dynamics_offset(value: Any, S: int, N: int, nx: int) -> np.ndarray:
    arr = check_finite("dynamics_offset", as_array("dynamics_offset", value))
    if arr.shape == (nx,):
        return arr
    if arr.shape == (S, nx):
        return arr[:, None, :]
    if arr.shape == (S, N, nx):
        return arr
    raise ShapeError(
        f"dynamics_offset must have shape ({nx},), ({S}, {nx}) or ({S}, {N}, {nx}); got {arr.shape}"
    )


def _output_count(problem: MultiStageProblem) -> int:
    counts = {
        c.n_outputs
        for c in (problem.stage_cost, problem.terminal_cost)
        if c is not None and c.n_outputs
    }
    if len(counts) > 1:
        raise ValidationError(f"stage and terminal output costs have different outputs {counts}")
    return counts.pop() if counts else 0


def _disturbance_vertices(problem: MultiStageProblem, bounds: Any) -> np.ndarray | None:
    if bounds is None:
        return None
    from ..model.uncertainty import Box

    if not isinstance(problem.disturbance, Box):
        raise ValidationError("disturbance_bounds needs a problem whose disturbance is a Box")
    try:
        lower, upper = bounds
    except (TypeError, ValueError) as exc:
        raise ValidationError("disturbance_bounds must be a pair (lower, upper)") from exc
    box = Box(lower=lower, upper=upper)
    if box.vertices().shape != problem.disturbance.vertices().shape:
        raise ValidationError(
            "disturbance_bounds changes the number of disturbance vertices (a degenerate "
            "dimension appeared or vanished); the tree's size is fixed"
        )
    return box.vertices()


def step_qp(qp: TreeQP, data: StepData) -> TreeQP:
    """Return ``qp`` with the vectors (and data-dependent values) of one solve's ``data``.

    Writes: ``b`` (initial state, dynamics offsets), ``q`` and ``offset`` (references and
    the k = 0 input-change term), ``h`` (soft-bound right-hand sides, k = 0 rate limits),
    ``lb``/``ub`` (bounds) and the values — not the pattern — of ``P``/``G`` entries that
    depend on whether ``u_prev`` is known.  Unchanged arrays are passed on as the same
    objects, so a workspace sees at once what did not change.
    """
    t = qp.template
    if t is None:
        raise ValidationError("step_qp needs a QP built by msmpc.qp.assemble")
    prob = t.problem
    idx = qp.index
    b = qp.b.copy()
    b[idx.initial_rows] = data.x0
    b[idx.dynamics_rows] = data.c
    q, offset = linear_term(t, data)
    P, G = _matrices_for(t, qp, data.u_prev is not None)
    h = t.h_base
    if t.soft_rows or t.rate0["rows"].size:
        h = t.h_base.copy()
        soft_rhs(prob, t.soft_rows, data, h)
        _rate0_rhs(t, data, h)
    lb, ub = _bounds_for(t, prob, data)
    return _with_vectors(qp, P=P, q=q, b=b, G=G, h=h, lb=lb, ub=ub, offset=offset)


def _with_vectors(qp: TreeQP, **changes: Any) -> TreeQP:
    """``dataclasses.replace(qp, **changes)`` without re-running ``__init__`` (a hot path).

    ``qp`` is an assembled, consistent QP and ``changes`` are arrays of its own shapes, so
    there is nothing to check; the copy shares every other field.
    """
    new = object.__new__(TreeQP)
    new.__dict__.update(qp.__dict__)
    new.__dict__.update(changes)
    return new


def _bounds_for(t: StepTemplate, prob: MultiStageProblem, data: StepData):
    """``lb, ub`` of the solve: the template's, with only the changed bound families rewritten."""
    u_lo, u_up = prob.input_bounds
    x_lo, x_up = prob.state_bounds
    u_new = data.u_min is not u_lo or data.u_max is not u_up
    x_new = (data.x_min is not x_lo or data.x_max is not x_up) and not prob.soft_state
    if not (u_new or x_new):
        return t.lb_base, t.ub_base
    lb, ub = t.lb_base.copy(), t.ub_base.copy()
    if u_new:
        lb[t.u_idx], ub[t.u_idx] = data.u_min, data.u_max
    if x_new:
        N = prob.horizon
        lb[t.x_idx[:, 1:]], ub[t.x_idx[:, 1:]] = data.x_min, data.x_max
        if not prob.soft_terminal:
            t_lo, t_up = prob.terminal_bounds
            lb[t.x_idx[:, N]] = np.maximum(lb[t.x_idx[:, N]], t_lo)
            ub[t.x_idx[:, N]] = np.minimum(ub[t.x_idx[:, N]], t_up)
    return lb, ub


def _matrices_for(t: StepTemplate, qp: TreeQP, known: bool):
    """``(P, G)`` with the k = 0 rate terms on (``known``) or off — each built once."""
    if known in t.variants:
        return t.variants[known]
    P, G = qp.P, qp.G
    if t.p_pos.size:
        p_data = t.p_data.copy()
        if known:
            p_data[t.p_pos] += t.p_val
        P = sp.csc_matrix((p_data, P.indices, P.indptr), shape=P.shape)
    if t.rate0["rows"].size:
        g_data = t.g_data.copy()
        g_data[t.rate0["g_pos"]] = t.rate0["sign"] if known else 0.0
        G = sp.csc_matrix((g_data, G.indices, G.indptr), shape=G.shape)
    t.variants[known] = (P, G)
    return P, G


def _rate0_rhs(t: StepTemplate, data: StepData, h: np.ndarray) -> None:
    """Right-hand sides of the k = 0 rate rows: against u_prev, or switched off (h = 1)."""
    r0 = t.rate0
    if not r0["rows"].size:
        return
    rows = r0["rows"].astype(int)
    if data.u_prev is None:
        h[rows] = INACTIVE_RHS
    else:
        h[rows] = r0["sign"] * (r0["bound"] + data.u_prev[r0["comp"].astype(int)])
