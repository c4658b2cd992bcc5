"""Resolving a multi-stage problem: its arguments validated and broadcast, in one place.

:func:`resolve` turns a :class:`~msmpc.problem.MultiStageProblem`'s constructor arguments
into one :class:`Resolved` (the tree, sizes, per-scenario dynamics, bounds, constraints and
the hold pattern of move blocking); :func:`delayed_tail` slices it for a shrinking horizon.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .._validation import as_array, broadcast_bound, check_choice, positive_int
from ..errors import ShapeError, ValidationError
from ..model.systems import DiscreteSystem, LinearSystem, StageSystems
from ..model.uncertainty import Box, Polytope
from .costs import LinearConstraint, QuadraticCost
from .tree import BRANCHINGS, ScenarioTree, normalize_robust_horizon

__all__ = [
    "OBJECTIVES",
    "Dynamics",
    "Resolved",
    "delayed_tail",
    "disturbance_vertices",
    "resolve",
    "resolve_dynamics",
    "stack_systems",
    "stage_sequences",
    "time_varying",
]

OBJECTIVES = ("expected", "worst")


def stage_sequences(systems: Any, horizon: int) -> list[Sequence[DiscreteSystem]]:
    """Normalise ``systems`` to one sequence of per-stage DiscreteSystem per entry.

    Each is a list, or a :class:`~msmpc.model.StageSystems` kept as it is (its arrays).
    """
    if isinstance(systems, (DiscreteSystem, LinearSystem)):
        systems = [systems]
    if not isinstance(systems, Sequence) or isinstance(systems, str) or len(systems) == 0:
        raise ValidationError("systems must be a non-empty sequence of DiscreteSystem")
    out: list[Sequence[DiscreteSystem]] = []
    for i, item in enumerate(systems):
        if isinstance(item, LinearSystem):
            raise ValidationError(
                f"systems[{i}] is continuous-time: call .discretize(dt, method) first"
            )
        if isinstance(item, StageSystems) and len(item) == horizon:
            out.append(item)  # its arrays are taken as they are (stack_systems)
            continue
        seq = [item] if isinstance(item, DiscreteSystem) else item
        if (
            not isinstance(seq, Sequence)
            or len(seq) not in ((1, horizon) if isinstance(item, DiscreteSystem) else (horizon,))
            or not all(isinstance(d, DiscreteSystem) for d in seq)
        ):
            raise ValidationError(
                f"systems[{i}] must be a DiscreteSystem or a sequence of horizon={horizon} "
                f"DiscreteSystem (time-varying), got {type(item).__name__}"
            )
        out.append(list(seq))
    return out


def _check_size(n_sys: int, S: int, N: int, nx: int, nu: int, nw: int, limit: int) -> None:
    """Refuse, before allocating, a problem whose arrays or QP cannot fit in memory."""
    per_stage = nx * nx + 2 * nx * nu + nx * (nw + 2)
    data_bytes = 8 * N * (n_sys + 2 * S) * per_stage
    n_var = S * (N + 1) * (nx + nu)
    qp_bytes = 8 * 6 * n_var * (nx + nu)  # dense per-stage blocks of P and A, roughly
    if data_bytes + qp_bytes > limit:
        raise ValidationError(
            f"the problem would need about {(data_bytes + qp_bytes) / 2**30:.1f} GiB "
            f"(S={S} scenarios x N={N} stages x (nx={nx}, nu={nu}); {n_var} QP variables), "
            f"more than msmpc.problem.multistage.MAX_PROBLEM_BYTES = "
            f"{limit / 2**30:.0f} GiB; "
            "shorten the horizon, use fewer scenarios or raise the limit"
        )


def stack_systems(seqs: list[Sequence[DiscreteSystem]], horizon: int) -> tuple[np.ndarray, ...]:
    """Arrays A (n, N, nx, nx), B and B_next (n, N, nx, nu), c (n, N, nx), E (n, N, nx, nw)."""
    if all(isinstance(seq, StageSystems) for seq in seqs):
        return _stacked_arrays(seqs, horizon)
    first = seqs[0][0]
    nx, nu = first.nx, first.nu
    nw = max(d.nw for seq in seqs for d in seq)
    n = len(seqs)
    A = np.empty((n, horizon, nx, nx))
    B = np.empty((n, horizon, nx, nu))
    Bn = np.zeros((n, horizon, nx, nu))
    c = np.zeros((n, horizon, nx))
    E = np.zeros((n, horizon, nx, nw))
    for i, seq in enumerate(seqs):
        for d in seq:
            if (d.nx, d.nu) != (nx, nu):
                raise ShapeError(
                    f"systems[{i}] has (nx, nu) = {(d.nx, d.nu)}, systems[0] has {(nx, nu)}"
                )
            if d.E is not None and d.nw != nw:
                raise ShapeError(f"systems[{i}] has E with nw = {d.nw}, another has nw = {nw}")
        # a time-invariant entry fills every stage by broadcasting (no per-stage loop)
        sl = slice(None) if len(seq) == 1 else np.arange(horizon)
        pick = (
            (lambda f, seq=seq: f(seq[0]))
            if len(seq) == 1
            else (lambda f, seq=seq: np.array([f(d) for d in seq]))
        )
        A[i, sl] = pick(lambda d: d.A)
        B[i, sl] = pick(lambda d: d.B)
        Bn[i, sl] = pick(lambda d: np.zeros((nx, nu)) if d.B_next is None else d.B_next)
        c[i, sl] = pick(lambda d: np.zeros(nx) if d.c is None else d.c)
        E[i, sl] = pick(lambda d: np.zeros((nx, nw)) if d.E is None else d.E)
    return A, B, Bn, c, E


def _stacked_arrays(seqs: list[StageSystems], horizon: int) -> tuple[np.ndarray, ...]:
    """:func:`stack_systems` of :class:`StageSystems` alone: their arrays, no per-stage loop."""
    nx, nu = seqs[0].nx, seqs[0].nu
    for i, seq in enumerate(seqs):
        if (seq.nx, seq.nu) != (nx, nu):
            raise ShapeError(
                f"systems[{i}] has (nx, nu) = {(seq.nx, seq.nu)}, systems[0] has {(nx, nu)}"
            )
    A = np.stack([seq.A for seq in seqs])
    B = np.stack([seq.B for seq in seqs])
    c = np.stack([seq.c for seq in seqs])
    n = len(seqs)
    return A, B, np.zeros((n, horizon, nx, nu)), c, np.zeros((n, horizon, nx, 0))


def disturbance_vertices(disturbance: Any, nw: int) -> np.ndarray:
    """Vertices (n_w, nw) of the disturbance set, or one zero "vertex" without a set."""
    if disturbance is None:
        return np.zeros((1, nw))
    if not isinstance(disturbance, (Box, Polytope)):
        raise ValidationError(
            f"disturbance must be a Box, a Polytope or None, got {type(disturbance).__name__}"
        )
    if nw == 0:
        raise ValidationError(
            "disturbance was given but no system has a disturbance matrix E: "
            "pass E=... to DiscreteSystem/LinearSystem"
        )
    if disturbance.dim != nw:
        raise ShapeError(f"disturbance has dimension {disturbance.dim}, the systems' E has nw={nw}")
    return disturbance.vertices()


def _count_scenarios(n_real: int, branching: str, r: int, max_scenarios: int) -> int:
    """Count the tree's scenarios; refuse (before allocating) more than ``max_scenarios``."""
    count = n_real if branching == "delayed" else n_real ** max(r, 1)  # exact Python int
    if count > max_scenarios:
        raise ValidationError(
            f"the scenario tree would have {count} scenarios ({n_real} realisations, "
            f"branching={branching!r}, robust horizon {r}), more than max_scenarios="
            f"{max_scenarios}; reduce the realisations or raise max_scenarios"
        )
    return count


def time_varying(name, value, fill, n_stages, nx, S, N):
    """Bounds of shape (S, n_stages, n) from scalar, (n,), (S, n), (N, n) or (S, N, n)."""
    if value is None:
        return np.full((S, n_stages, nx), fill)
    arr = as_array(name, value)
    if np.any(np.isnan(arr)):
        raise ValidationError(f"{name} contains NaN (shape {arr.shape})")
    if arr.ndim == 2 and arr.shape == (N, nx) and arr.shape == (S, nx) and S != 1:
        raise ValidationError(
            f"{name} of shape {arr.shape} is ambiguous (S = N = {N}): pass shape "
            f"(1, {N}, {nx}) for per-stage bounds, or ({S}, {N}, {nx}) per scenario and stage"
        )
    if arr.ndim == 0 or arr.shape == (nx,):
        out = np.broadcast_to(arr, (S, n_stages, nx))
    elif arr.shape == (S, nx):
        out = np.broadcast_to(arr[:, None, :], (S, n_stages, nx))
    elif arr.shape in ((N, nx), (n_stages, nx)):
        full = arr if arr.shape[0] == n_stages else np.vstack([arr, arr[-1:]])
        out = np.broadcast_to(full[None], (S, n_stages, nx))
    elif arr.shape in ((S, N, nx), (S, n_stages, nx), (1, N, nx), (1, n_stages, nx)):
        out = arr if arr.shape[1] == n_stages else np.concatenate([arr, arr[:, -1:]], axis=1)
        out = np.broadcast_to(out, (S, n_stages, nx))
    elif S == 1 and name.startswith("u"):
        raise ShapeError(
            f"{name} must be a scalar or have shape ({nx},) or ({N}, {nx}) per stage, "
            f"got {arr.shape}"
        )
    else:
        raise ShapeError(
            f"{name} must be a scalar or have shape ({nx},), ({S}, {nx}) per scenario, "
            f"({N}, {nx}) per stage or ({S}, {N}, {nx}); got {arr.shape}"
        )
    return np.array(out, dtype=float)


#: Names of the axes of resolved bounds, by their number of dimensions.
_BOUND_AXES = {1: ("component",), 2: ("stage", "component"), 3: ("scenario", "stage", "component")}


def _check_interval(lo_name, lo, up_name, up) -> None:
    if np.any(lo > up):
        at = tuple(int(i) for i in np.argwhere(lo > up)[0])
        axes = _BOUND_AXES.get(len(at), ())
        where = ", ".join(f"{a} {i}" for a, i in zip(axes, at, strict=True)) or f"index {at}"
        raise ValidationError(
            f"{lo_name} > {up_name} at {where} ({lo[at]:g} > {up[at]:g}): the bounds are "
            f"empty; swap them or fix that entry ({int(np.sum(lo > up))} entries like it)"
        )
    if np.any(lo == np.inf) or np.any(up == -np.inf):
        raise ValidationError(f"{lo_name} must not be +inf and {up_name} must not be -inf")


def hold_pattern(control_horizon, move_blocking, n_controls: int, N: int) -> np.ndarray:
    """Boolean (n_controls,): ``hold[k]`` means :math:`u_k = u_{k-1}` (blocked input)."""
    hold = np.zeros(n_controls, dtype=bool)
    if control_horizon is not None and move_blocking is not None:
        raise ValidationError("give control_horizon or move_blocking, not both")
    if control_horizon is not None:
        M = positive_int("control_horizon", control_horizon)
        if M > N:
            raise ValidationError(f"control_horizon must lie in [1, horizon={N}], got {M}")
        hold[M:] = True
    elif move_blocking is not None:
        blocks = np.atleast_1d(np.asarray(move_blocking))
        if (
            blocks.ndim != 1
            or blocks.size == 0
            or not np.issubdtype(blocks.dtype, np.integer)
            or np.any(blocks < 1)
            or blocks.sum() != N
        ):
            raise ValidationError(
                f"move_blocking must be positive integer block lengths summing to horizon={N}, "
                f"got {move_blocking!r}"
            )
        hold[:N] = True
        hold[np.concatenate([[0], np.cumsum(blocks)[:-1]])] = False
        if n_controls > N:
            hold[N] = True  # the trapezoidal end control joins the last block
    return hold


def shift_constraint(con: LinearConstraint, start: int, N: int) -> LinearConstraint | None:
    """Re-index a constraint's stages for the tail problem (None if none is left)."""
    if con.stages is None:
        return con
    stages = np.asarray(con.stages) - start
    lo = 0 if con.has_input else 1
    hi = N - start - 1 if con.has_input else N - start
    stages = stages[(stages >= lo) & (stages <= hi)]
    return replace(con, stages=stages) if stages.size else None


@dataclass(frozen=True, eq=False)
class Dynamics:
    r"""Per-scenario, per-stage dynamics, each (S, N, ...).

    :math:`x^s_{k+1} = A^s_k x^s_k + B^s_k u^s_k + B^{+,s}_k u^s_{k+1} + c^s_k`, where
    :math:`c^s_k` = ``c_affine`` + ``E`` :math:`w^s`, the disturbance vertex ``w_index``.
    """

    A: np.ndarray
    B: np.ndarray
    B_next: np.ndarray
    E: np.ndarray
    c_affine: np.ndarray
    w_index: np.ndarray
    c: np.ndarray

    def affine_terms(self, w_vertices: Any = None) -> np.ndarray:
        r"""Return :math:`c^s_k + E^s_k w^s_k`, (S, N, nx) (``w_vertices``: other vertices)."""
        if w_vertices is None:
            return self.c
        w = np.asarray(w_vertices, dtype=float)[self.w_index]  # (S, N, nw)
        return self.c_affine + np.einsum("skij,skj->ski", self.E, w)

    def tail(self, start: int) -> Dynamics:
        """Return the dynamics of stages ``start..N-1``."""
        return Dynamics(*(_readonly(getattr(self, n)[:, start:]) for n in _DYNAMICS))


_DYNAMICS = ("A", "B", "B_next", "E", "c_affine", "w_index", "c")


@dataclass(frozen=True, eq=False)
class Resolved:
    """Everything a problem's arguments resolve to (read-only arrays).

    Sizes, the tree, the :class:`Dynamics`; input bounds (n_controls, nu), state bounds
    (S, N, nx) on stages 1..N, terminal bounds (S, nx), rate limits (nu,), the constraints,
    one terminal polytope per scenario (or none) and the hold pattern (n_controls,).
    """

    tree: ScenarioTree
    horizon: int
    nx: int
    nu: int
    nw: int
    n_scenarios: int
    n_controls: int
    dynamics: Dynamics
    u_min: np.ndarray
    u_max: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    terminal_x_min: np.ndarray
    terminal_x_max: np.ndarray
    du_min: np.ndarray
    du_max: np.ndarray
    constraints: tuple[LinearConstraint, ...]
    terminal_sets: tuple[Polytope, ...]
    hold: np.ndarray


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def resolve(p: Any, max_bytes: int) -> Resolved:
    """Validate and broadcast the arguments of the problem ``p`` (refused above ``max_bytes``)."""
    N = positive_int("horizon", p.horizon)
    check_choice("branching", p.branching, BRANCHINGS)
    check_choice("objective", p.objective, OBJECTIVES)
    max_s = positive_int("max_scenarios", p.max_scenarios)
    r = normalize_robust_horizon(p.robust_horizon, N)
    seqs = stage_sequences(p.systems, N)
    n_sys, nx, nu = len(seqs), seqs[0][0].nx, seqs[0][0].nu
    nw = max(d.nw for seq in seqs for d in seq)
    w_vert = disturbance_vertices(p.disturbance, nw)
    n_real = n_sys * w_vert.shape[0]
    if p.branching == "stagewise" and r < 1:
        ScenarioTree(1, N, p.robust_horizon, "stagewise")  # raises the tree's message
    S = _count_scenarios(n_real, p.branching, r, max_s)
    _check_size(n_sys, S, N, nx, nu, nw, max_bytes)
    tree = ScenarioTree(S, N, p.robust_horizon, p.branching, p.weights)
    dyn = resolve_dynamics(tree, N, stack_systems(seqs, N), w_vert)
    nc = N + 1 if bool(np.any(dyn.B_next)) else N
    _check_costs(p, nx, nu)
    _check_soft(p)
    bounds = _bounds(p, tree, S, N, nx, nu, nc, n_real)
    constraints, sets = _constraints(p, nx, nu, S, N)
    du = [_readonly(b) for b in _rates(p, nu)]
    hold = _readonly(hold_pattern(p.control_horizon, p.move_blocking, nc, N))
    u_lo, u_up, x_lo, x_up, t_lo, t_up = bounds
    return Resolved(tree, N, nx, nu, nw, S, nc, dyn, u_lo, u_up, x_lo, x_up, t_lo, t_up,
                    du[0], du[1], constraints, sets, hold)  # fmt: skip


def resolve_dynamics(tree: ScenarioTree, N: int, stacked: tuple, w_vert: np.ndarray) -> Dynamics:
    """Per-scenario, per-stage dynamics from the stacked systems and disturbance vertices."""
    A_sys, B_sys, Bn_sys, c_sys, E_sys = stacked
    n_w = w_vert.shape[0]
    real = tree.realization  # (S, N) realisation index = i * n_w + j
    sys_idx, w_idx = real // n_w, real % n_w
    stage_idx = np.arange(N)
    E, c_aff = E_sys[sys_idx, stage_idx], c_sys[sys_idx, stage_idx]
    c = c_aff + np.einsum("skij,skj->ski", E, w_vert[w_idx])
    parts = (A_sys[sys_idx, stage_idx], B_sys[sys_idx, stage_idx], Bn_sys[sys_idx, stage_idx],
             E, c_aff, w_idx, c)  # fmt: skip
    return Dynamics(*(_readonly(a) for a in parts))


def _check_costs(p: Any, nx: int, nu: int) -> None:
    for name, cost, nu_ in (
        ("stage_cost", p.stage_cost, nu),
        ("terminal_cost", p.terminal_cost, None),
    ):
        if cost is None:
            continue
        if not isinstance(cost, QuadraticCost):
            raise ValidationError(f"{name} must be a QuadraticCost, got {type(cost).__name__}")
        cost.check_dims(name, nx, nu_)
        if p.objective == "worst" and not cost.is_linear:
            raise ValidationError(
                f"objective='worst' needs linear costs to stay a QP (epigraph of "
                f"max_s J_s); {name} has a quadratic term (Q, R, S or R_delta)"
            )


def _check_soft(p: Any) -> None:
    for name, val in (
        ("soft_state", p.soft_state),
        ("soft_terminal", p.soft_terminal),
        ("terminal_state_bounds", p.terminal_state_bounds),
    ):
        if not isinstance(val, (bool, np.bool_)):
            raise ValidationError(f"{name} must be True or False, got {val!r}")
    pen = p.soft_penalty
    number = isinstance(pen, (int, float, np.integer, np.floating)) and not isinstance(pen, bool)
    if not number or not np.isfinite(pen) or pen <= 0:
        raise ValidationError(f"soft_penalty must be a finite number > 0, got {pen!r}")


def _bounds(p: Any, tree: ScenarioTree, S: int, N: int, nx: int, nu: int, nc: int, n_real: int):
    """``(u_min, u_max, x_min, x_max, terminal_x_min, terminal_x_max)``, read-only."""
    u_lo = time_varying("u_min", p.u_min, -np.inf, nc, nu, 1, N)[0]
    u_up = time_varying("u_max", p.u_max, np.inf, nc, nu, 1, N)[0]
    x_lo = time_varying("x_min", p.x_min, -np.inf, N, nx, S, N)
    x_up = time_varying("x_max", p.x_max, np.inf, N, nx, S, N)
    if not p.terminal_state_bounds:  # do-mpc's default: x_min/x_max bound x_1..x_{N-1} only
        x_lo, x_up = np.array(x_lo), np.array(x_up)
        x_lo[:, -1], x_up[:, -1] = -np.inf, np.inf
    shapes = [(nx,), (S, nx)]
    if p.branching == "stagewise" and n_real != S:
        shapes.append((n_real, nx))
    t_lo = _terminal_bound("terminal_x_min", p.terminal_x_min, -np.inf, tree, shapes, n_real, nx)
    t_up = _terminal_bound("terminal_x_max", p.terminal_x_max, np.inf, tree, shapes, n_real, nx)
    for lo_name, lo, up_name, up in (
        ("u_min", u_lo, "u_max", u_up),
        ("x_min", x_lo, "x_max", x_up),
        ("terminal_x_min", t_lo, "terminal_x_max", t_up),
    ):
        _check_interval(lo_name, lo, up_name, up)
    return tuple(_readonly(a) for a in (u_lo, u_up, x_lo, x_up, t_lo, t_up))


def _terminal_bound(name, value, fill, tree, shapes, n_real, nx) -> np.ndarray:
    S = tree.n_scenarios
    if value is not None:
        arr = as_array(name, value)
        if arr.shape == (n_real, nx) and n_real != S:
            return np.array(arr[tree.realization[:, -1]], dtype=float)
    return broadcast_bound(name, value, (S, nx), fill, shapes)


def _constraints(p: Any, nx: int, nu: int, S: int, N: int) -> tuple[tuple, tuple]:
    """Return the general constraints (sizes validated) and one terminal polytope per scenario."""
    cons = p.constraints
    if isinstance(cons, LinearConstraint):
        cons = (cons,)
    if not isinstance(cons, Sequence) or not all(isinstance(c, LinearConstraint) for c in cons):
        raise ValidationError("constraints must be a sequence of LinearConstraint")
    for con in cons:
        con.resolve(nx, nu, S, N)  # validates sizes
    ts = p.terminal_set
    if ts is None:
        sets: tuple = ()
    elif isinstance(ts, Polytope):
        sets = (ts,) * S
    elif isinstance(ts, Sequence) and len(ts) == S and all(isinstance(q, Polytope) for q in ts):
        sets = tuple(ts)
    else:
        raise ValidationError(
            f"terminal_set must be a Polytope or a sequence of {S} Polytope (one per "
            f"scenario), got {type(ts).__name__}"
        )
    for s, poly in enumerate(sets):
        if poly.dim != nx:
            raise ShapeError(f"terminal_set[{s}] has dimension {poly.dim}, the state has {nx}")
    return tuple(cons), sets


def _rates(p: Any, nu: int) -> tuple[np.ndarray, np.ndarray]:
    lo = broadcast_bound("du_min", p.du_min, (nu,), -np.inf, [(nu,)])
    up = broadcast_bound("du_max", p.du_max, (nu,), np.inf, [(nu,)])
    if np.any(lo > 0) or np.any(up < 0):
        raise ValidationError(
            f"du_min <= 0 <= du_max is required (holding the input must be allowed), "
            f"got du_min={lo.tolist()}, du_max={up.tolist()}"
        )
    return lo, up


def delayed_tail(res: Resolved, new: Any, start: int) -> Resolved:
    """Return the resolved tail over stages ``start..N-1`` of a delayed tree (no re-validation).

    A delayed tree keeps its scenarios, so every per-scenario, per-stage array is the
    parent's sliced from ``start``; ``new`` is the tail problem's (unresolved) arguments.
    """
    N = res.horizon - start
    tree = ScenarioTree(res.n_scenarios, N, new.robust_horizon, "delayed", new.weights)
    constraints = tuple(new.constraints)
    for c in constraints:
        c.resolve(res.nx, res.nu, res.n_scenarios, N)
    nc = res.n_controls - start
    hold = _readonly(hold_pattern(new.control_horizon, new.move_blocking, nc, N))
    u_lo, u_up = _readonly(res.u_min[start:]), _readonly(res.u_max[start:])
    x_lo, x_up = _readonly(res.x_min[:, start:]), _readonly(res.x_max[:, start:])
    return Resolved(
        tree, N, res.nx, res.nu, res.nw, res.n_scenarios, nc, res.dynamics.tail(start),
        u_lo, u_up, x_lo, x_up, res.terminal_x_min, res.terminal_x_max, res.du_min,
        res.du_max, constraints, res.terminal_sets, hold,
    )  # fmt: skip
