r"""The multi-stage (scenario-tree) optimal control problem.

For scenarios :math:`s = 1..S` with probabilities :math:`p_s`, systems
:math:`x^s_{k+1} = A^s_k x^s_k + B^s_k u^s_k + B^{+,s}_k u^s_{k+1}` and the tree's
non-anticipativity constraints, the problem is

.. math::
    \min \; \Phi\big(J_1, \dots, J_S\big) + w \sum (\text{slacks}), \qquad
    J_s = \sum_{k=0}^{N-1} \ell(x^s_k, u^s_k) + \ell_N(x^s_N),

with :math:`\ell(x,u) = \tfrac12 x^\top Q x + \tfrac12 u^\top R u + q^\top x + r^\top u`,
:math:`\ell_N(x) = \tfrac12 x^\top Q_N x + q_N^\top x`, and :math:`\Phi` either the expectation
:math:`\sum_s p_s J_s` or the worst case :math:`\max_s J_s` (an epigraph variable; allowed only
when every :math:`J_s` is linear, so the problem stays a QP/LP).  Constraints:
:math:`x^s_0 = x_0`, input bounds on every control, state bounds on :math:`x_1..x_{N-1}`,
per-scenario terminal bounds on :math:`x_N` (state bounds too, intersected).  Soft state /
terminal constraints add non-negative slacks with an exact L1 penalty :math:`w`.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import KW_ONLY, dataclass, field, replace
from typing import Any

import numpy as np

from ._validation import as_array, broadcast_bound, check_choice, check_finite, positive_int
from .errors import ShapeError, ValidationError
from .systems import DiscreteSystem, LinearSystem
from .tree import BRANCHINGS, RobustHorizon, ScenarioTree, normalize_robust_horizon
from .uncertainty import Box, Polytope

__all__ = ["OBJECTIVES", "LinearConstraint", "MultiStageProblem", "QuadraticCost"]

OBJECTIVES = ("expected", "worst")


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _check_psd(name: str, m: np.ndarray) -> None:
    r"""Raise unless ``m`` is symmetric positive semidefinite, naming the failing eigenvalue.

    The tolerance is the rounding level of a symmetric eigen-solve,
    :math:`10\,n\,\epsilon \max|m|`; an eigenvalue below minus that cannot come from
    rounding, however large the matrix's scale (``diag(1e12, -1)`` is rejected).
    """
    scale = float(np.abs(m).max(initial=0.0))
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * max(1.0, scale)):
        raise ValidationError(f"{name} must be symmetric (max |{name} - {name}.T| too large)")
    if not m.size or scale == 0.0:
        return
    eig = np.linalg.eigvalsh(0.5 * (m + m.T))
    tol = 10.0 * m.shape[0] * np.finfo(float).eps * scale
    if eig[0] < -tol:
        raise ValidationError(
            f"{name} must be positive semidefinite (convex cost): its smallest eigenvalue is "
            f"{eig[0]:.6g} (tolerance {tol:.3g}, largest entry {scale:.3g})"
        )


@dataclass(frozen=True, eq=False)
class QuadraticCost:
    r"""Quadratic stage or terminal cost with references and an input-change term.

    Stage cost, for :math:`k = 0..N-1` (:math:`\tilde x = x_k - x_{ref,k}`,
    :math:`\tilde u = u_k - u_{ref,k}`):

    .. math::
        \ell_k = \tfrac12 \tilde x^\top Q \tilde x + \tfrac12 \tilde u^\top R \tilde u
        + \tilde x^\top S \tilde u + q^\top x_k + r^\top u_k
        + \tfrac12 (u_k - u_{k-1})^\top R_\Delta (u_k - u_{k-1}),

    where the :math:`k = 0` input-change term uses the previously applied input
    :math:`u_{-1}` and is present only when it is given (``u_prev``).  Terminal cost:
    :math:`\tfrac12 (x_N - x_{ref,N})^\top Q (x_N - x_{ref,N}) + q^\top x_N` (only ``Q`` and
    ``q``).  References default to zero, which gives the plain quadratic cost.

    Every field is optional (``None`` = zero).  ``Q``, ``R``, ``R_delta`` must be symmetric
    positive semidefinite and the joint matrix :math:`[Q, S; S^\top, R]` too.

    Output cost: with ``Q_y`` or ``q_y`` and the output map ``C`` (and, for a stage cost,
    ``D``), the term :math:`\tfrac12 (y - y_{ref})^\top Q_y (y - y_{ref}) + q_y^\top y` with
    :math:`y = C x + D u` is added (``y_ref`` is online data like ``x_ref``); output
    constraints are :class:`LinearConstraint` rows with ``F = C``, ``G = D``.
    """

    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    q: np.ndarray | None = None
    r: np.ndarray | None = None
    S: np.ndarray | None = None
    R_delta: np.ndarray | None = None
    C: np.ndarray | None = None
    D: np.ndarray | None = None
    Q_y: np.ndarray | None = None
    q_y: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._validate_own_terms()
        self._validate_output_terms()

    def _validate_own_terms(self) -> None:
        for name in ("Q", "R", "R_delta"):
            val = getattr(self, name)
            if val is None:
                continue
            m = check_finite(name, as_array(name, val, ndim=2))
            if m.shape[0] != m.shape[1]:
                raise ShapeError(f"{name} must be square, got shape {m.shape}")
            _check_psd(name, m)
            object.__setattr__(self, name, _frozen(m))
        if self.S is not None:
            S = check_finite("S", as_array("S", self.S, ndim=2))
            object.__setattr__(self, "S", _frozen(S))
            if (
                self.Q is not None
                and self.R is not None
                and S.shape
                == (
                    self.Q.shape[0],
                    self.R.shape[0],
                )
            ):
                _check_psd("[[Q, S], [S.T, R]]", np.block([[self.Q, S], [S.T, self.R]]))
        for name in ("q", "r"):
            val = getattr(self, name)
            if val is not None:
                object.__setattr__(
                    self, name, _frozen(check_finite(name, as_array(name, val, ndim=1)))
                )

    def _validate_output_terms(self) -> None:
        """Validate ``C, D, Q_y, q_y`` and store the expanded matrices the QP uses."""
        out = {}
        for name, vector in (("C", False), ("D", False), ("Q_y", False), ("q_y", True)):
            val = getattr(self, name)
            if val is not None:
                arr = check_finite(name, as_array(name, val, ndim=1 if vector else 2))
                out[name] = _frozen(arr)
                object.__setattr__(self, name, out[name])
        if ("Q_y" in out or "q_y" in out) and "C" not in out and "D" not in out:
            raise ValidationError("an output cost (Q_y, q_y) needs the output map C and/or D")
        ny = next((out[n].shape[0] for n in ("C", "D", "Q_y", "q_y") if n in out), 0)
        for name in ("C", "D"):
            if name in out and out[name].shape[0] != ny:
                raise ShapeError(f"{name} must have {ny} rows (outputs), got {out[name].shape}")
        if "Q_y" in out:
            if out["Q_y"].shape != (ny, ny):
                raise ShapeError(f"Q_y must have shape ({ny}, {ny}), got {out['Q_y'].shape}")
            _check_psd("Q_y", out["Q_y"])
        if "q_y" in out and out["q_y"].shape != (ny,):
            raise ShapeError(f"q_y must have shape ({ny},), got {out['q_y'].shape}")
        object.__setattr__(self, "_ny", ny if ("Q_y" in out or "q_y" in out) else 0)

    @property
    def n_outputs(self) -> int:
        """Number of outputs of the output cost (0 without one)."""
        return self._ny  # type: ignore[attr-defined]

    def expanded(self, nx: int, nu: int | None) -> dict[str, np.ndarray | None]:
        r"""Return the cost as the QP sees it: ``Q, R, S, q, r`` with the output terms folded in.

        :math:`Q + C^\top Q_y C`, :math:`R + D^\top Q_y D`, :math:`S + C^\top Q_y D`,
        :math:`q + C^\top q_y`, :math:`r + D^\top q_y` (``None`` where a term is absent).
        """
        Q, R, S, q, r = self.Q, self.R, self.S, self.q, self.r
        if not self.n_outputs:
            return {"Q": Q, "R": R, "S": S, "q": q, "r": r}
        C = self.C if self.C is not None else np.zeros((self.n_outputs, nx))
        D = self.D if self.D is not None else np.zeros((self.n_outputs, nu or 0))

        def add(a, b):
            return b if a is None else a + b

        if self.Q_y is not None:
            Q = add(Q, C.T @ self.Q_y @ C)
            if nu is not None and self.D is not None:
                R = add(R, D.T @ self.Q_y @ D)
                S = add(S, C.T @ self.Q_y @ D)
        if self.q_y is not None:
            q = add(q, C.T @ self.q_y)
            if nu is not None and self.D is not None:
                r = add(r, D.T @ self.q_y)
        return {"Q": Q, "R": R, "S": S, "q": q, "r": r}

    @property
    def is_linear(self) -> bool:
        """True when there is no quadratic term (Q, R, S, R_delta and Q_y zero)."""
        return all(
            m is None or not np.any(m) for m in (self.Q, self.R, self.S, self.R_delta, self.Q_y)
        )

    def check_dims(self, name: str, nx: int, nu: int | None) -> None:
        """Raise :class:`ShapeError` unless the fields fit ``nx`` states and ``nu`` inputs."""
        dims = {"Q": (nx, nx), "q": (nx,)}
        if nu is not None:
            dims |= {"R": (nu, nu), "r": (nu,), "S": (nx, nu), "R_delta": (nu, nu)}
        for field_name, shape in dims.items():
            val = getattr(self, field_name)
            if val is not None and val.shape != shape:
                raise ShapeError(f"{name}.{field_name} must have shape {shape}, got {val.shape}")
        if nu is None and any(
            getattr(self, f) is not None for f in ("R", "r", "S", "R_delta", "D")
        ):
            raise ValidationError(
                f"{name} is a terminal cost: it takes only Q, q (and the output terms C, Q_y, q_y)"
            )
        if self.C is not None and self.C.shape[1] != nx:
            raise ShapeError(
                f"{name}.C must have shape ({self.C.shape[0]}, {nx}), got {self.C.shape}"
            )
        if nu is not None and self.D is not None and self.D.shape[1] != nu:
            raise ShapeError(
                f"{name}.D must have shape ({self.D.shape[0]}, {nu}), got {self.D.shape}"
            )
        if nu is not None and self.S is not None and (self.Q is None or self.R is None):
            _check_psd(
                f"{name} joint matrix [[Q, S], [S.T, R]]",
                np.block(
                    [
                        [np.zeros((nx, nx)) if self.Q is None else self.Q, self.S],
                        [self.S.T, np.zeros((nu, nu)) if self.R is None else self.R],
                    ]
                ),
            )


@dataclass(frozen=True, eq=False)
class LinearConstraint:
    r"""Polytopic stage constraint :math:`\ell \le F x_k + G u_k \le \upsilon`.

    Parameters
    ----------
    F : array_like, shape (m, nx), optional
        State part (``None`` = zero; then ``G`` is required).
    G : array_like, shape (m, nu), optional
        Input part.  Rows with an input part apply at stages :math:`k = 0..N-1`; pure
        state rows (``G`` is ``None`` or zero) apply at :math:`k = 1..N`, like state bounds.
    lower, upper : float or array_like (m,), optional
        Row bounds (``None`` = unbounded on that side; at least one side finite somewhere).
    stages : sequence of int, optional
        Restrict to these stages (within the default range above).
    scenarios : sequence of int, optional
        Restrict to these scenarios (default: all).
    soft : bool
        Soften with non-negative slacks and the problem's exact L1 penalty.
    name : str
        Used in messages and slack records.
    """

    F: Any = None
    G: Any = None
    lower: Any = None
    upper: Any = None
    _: KW_ONLY
    stages: Any = None
    scenarios: Any = None
    soft: bool = False
    name: str = "constraint"

    def __post_init__(self) -> None:
        F = None if self.F is None else check_finite("F", as_array("F", self.F))
        G = None if self.G is None else check_finite("G", as_array("G", self.G))
        if F is not None and F.ndim == 1:
            F = F.reshape(1, -1)
        if G is not None and G.ndim == 1:
            G = G.reshape(1, -1)
        if F is None and G is None:
            raise ValidationError("LinearConstraint needs F, G or both")
        for nm, m in (("F", F), ("G", G)):
            if m is not None and (m.ndim != 2 or m.shape[0] == 0):
                raise ShapeError(f"LinearConstraint.{nm} must have shape (m, n), got {m.shape}")
        if F is not None and G is not None and F.shape[0] != G.shape[0]:
            raise ShapeError(
                f"LinearConstraint F {F.shape} and G {G.shape} must have the same rows"
            )
        if G is not None and not np.any(G):
            G = None
        m = (F if F is not None else G).shape[0]
        lo = broadcast_bound("LinearConstraint.lower", self.lower, (m,), -np.inf, [(m,)])
        up = broadcast_bound("LinearConstraint.upper", self.upper, (m,), np.inf, [(m,)])
        if np.any(lo > up):
            bad = np.flatnonzero(lo > up).tolist()
            raise ValidationError(f"LinearConstraint {self.name!r}: lower > upper in rows {bad}")
        if np.any(lo == np.inf) or np.any(up == -np.inf):
            raise ValidationError(
                f"LinearConstraint {self.name!r}: lower must not be +inf, upper not -inf"
            )
        if not np.any(np.isfinite(lo) | np.isfinite(up)):
            raise ValidationError(
                f"LinearConstraint {self.name!r} has no finite bound: give lower or upper"
            )
        if not isinstance(self.soft, (bool, np.bool_)):
            raise ValidationError(f"LinearConstraint.soft must be True or False, got {self.soft!r}")
        for nm, val in (("F", F), ("G", G), ("lower", lo), ("upper", up)):
            object.__setattr__(self, nm, None if val is None else _frozen(val))

    @property
    def n_rows(self) -> int:
        """Number of rows m."""
        return (self.F if self.F is not None else self.G).shape[0]

    @property
    def has_input(self) -> bool:
        """Whether the rows involve the input (then they apply at k = 0..N-1)."""
        return self.G is not None

    def resolve(self, nx: int, nu: int, n_scenarios: int, horizon: int):
        """Return ``(F, G, stages, scenarios)`` as full arrays, validated for the problem."""
        m = self.n_rows
        F = np.zeros((m, nx)) if self.F is None else self.F
        G = np.zeros((m, nu)) if self.G is None else self.G
        if F.shape != (m, nx):
            raise ShapeError(
                f"constraint {self.name!r}: F must have shape ({m}, {nx}), got {F.shape}"
            )
        if G.shape != (m, nu):
            raise ShapeError(
                f"constraint {self.name!r}: G must have shape ({m}, {nu}), got {G.shape}"
            )
        default = range(horizon) if self.has_input else range(1, horizon + 1)
        stages = _index_set(f"constraint {self.name!r} stages", self.stages, default)
        scen = _index_set(f"constraint {self.name!r} scenarios", self.scenarios, range(n_scenarios))
        return F, G, stages, scen


def _index_set(name: str, value: Any, allowed: range) -> np.ndarray:
    """Sorted unique integer indices within ``allowed`` (``None`` = all of it)."""
    if value is None:
        return np.arange(allowed.start, allowed.stop)
    arr = np.atleast_1d(np.asarray(value))
    if arr.size == 0 or arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise ValidationError(f"{name} must be a non-empty sequence of integers, got {value!r}")
    if arr.min() < allowed.start or arr.max() >= allowed.stop:
        raise ValidationError(
            f"{name} must lie in [{allowed.start}, {allowed.stop - 1}], got {arr.tolist()}"
        )
    return np.unique(arr)


def _stage_sequences(systems: Any, horizon: int) -> list[list[DiscreteSystem]]:
    """Normalise ``systems`` to one list of per-stage DiscreteSystem per entry."""
    if isinstance(systems, (DiscreteSystem, LinearSystem)):
        systems = [systems]
    if not isinstance(systems, Sequence) or isinstance(systems, str) or len(systems) == 0:
        raise ValidationError("systems must be a non-empty sequence of DiscreteSystem")
    out = []
    for i, item in enumerate(systems):
        if isinstance(item, LinearSystem):
            raise ValidationError(
                f"systems[{i}] is continuous-time: call .discretize(dt, method) first"
            )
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


#: Largest problem (bytes of its per-scenario, per-stage arrays) built without complaint.
MAX_PROBLEM_BYTES = 8 * 2**30


def _check_size(n_sys: int, S: int, N: int, nx: int, nu: int, nw: int) -> None:
    """Refuse, before allocating, a problem whose arrays or QP cannot fit in memory."""
    per_stage = nx * nx + 2 * nx * nu + nx * (nw + 2)
    data_bytes = 8 * N * (n_sys + 2 * S) * per_stage
    n_var = S * (N + 1) * (nx + nu)
    qp_bytes = 8 * 6 * n_var * (nx + nu)  # dense per-stage blocks of P and A, roughly
    if data_bytes + qp_bytes > MAX_PROBLEM_BYTES:
        raise ValidationError(
            f"the problem would need about {(data_bytes + qp_bytes) / 2**30:.1f} GiB "
            f"(S={S} scenarios x N={N} stages x (nx={nx}, nu={nu}); {n_var} QP variables), "
            f"more than msmpc.problem.MAX_PROBLEM_BYTES = {MAX_PROBLEM_BYTES / 2**30:.0f} GiB; "
            "shorten the horizon, use fewer scenarios or raise the limit"
        )


def _stack_systems(seqs: list[list[DiscreteSystem]], horizon: int) -> tuple[np.ndarray, ...]:
    """Arrays A (n, N, nx, nx), B and B_next (n, N, nx, nu), c (n, N, nx), E (n, N, nx, nw)."""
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


def _disturbance_vertices(disturbance: Any, nw: int) -> np.ndarray:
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


def _check_interval(lo_name, lo, up_name, up) -> None:
    if np.any(lo > up):
        raise ValidationError(f"{lo_name} > {up_name} somewhere: the bounds are empty")
    if np.any(lo == np.inf) or np.any(up == -np.inf):
        raise ValidationError(f"{lo_name} must not be +inf and {up_name} must not be -inf")


def _hold_pattern(control_horizon, move_blocking, n_controls: int, N: int) -> np.ndarray:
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


@dataclass(frozen=True, eq=False)
class MultiStageProblem:
    r"""A scenario-tree optimal control problem (see the module docstring for the math).

    Parameters
    ----------
    systems : sequence of DiscreteSystem (or of per-stage sequences for time-varying systems)
        One entry per parameter realisation.
    horizon : int
        Number of stages N >= 1.
    robust_horizon : None, int or "full"
        Shared leading controls: ``None``/0 → OLMC, ``r`` → MSC (:math:`u_0..u_{r-1}`
        shared), ``"full"`` → OLSC (every control, also the trapezoidal :math:`u_N`).
    branching : {"delayed", "stagewise"}
    weights : array_like, shape (S,), optional
        Scenario probabilities; default 1/S.
    stage_cost, terminal_cost : QuadraticCost, optional
    u_min, u_max : float or array_like (nu,) or (N, nu)
        Input bounds on every control (per stage 0..N-1 when (N, nu); a trapezoidal
        :math:`u_N` takes the last row).
    x_min, x_max : float or array_like (nx,), (S, nx), (N, nx), (1, N, nx) or (S, N, nx)
        State bounds on :math:`x_1, \dots, x_N` (per stage when (N, nx) or (1, N, nx); the
        latter is unambiguous when S = N).
    terminal_x_min, terminal_x_max : float or array_like (nx,) or (S, nx)
        Per-scenario bounds on :math:`x_N` (for ``"stagewise"`` also
        ``(n_realizations, nx)``, indexed by each scenario's last realisation).
    soft_state, soft_terminal : bool
        Replace the hard state / terminal bounds (and terminal sets) by slack with an exact
        L1 penalty.
    soft_penalty : float
        The L1 weight :math:`w` > 0 (exact once larger than the bounds' multipliers).
    objective : {"expected", "worst"}
    disturbance : Box or Polytope, optional
        Additive disturbance set for :math:`E w`.  Its vertices are realisations next to the
        systems: realisation ``i * n_w + j`` is (system i, disturbance vertex j), so a
        delayed tree has ``len(systems) * n_w`` scenarios (w held over the horizon) and a
        stagewise tree ``(len(systems) * n_w) ** r``.
    constraints : sequence of LinearConstraint
        General polytopic stage constraints :math:`\ell \le F x_k + G u_k \le \upsilon`.
    terminal_set : Polytope or sequence of S Polytope, optional
        :math:`H x_N \le h` for every scenario, or one polytope per scenario.
    du_min, du_max : float or array_like (nu,), optional
        Input-rate limits :math:`du_{min} \le u_k - u_{k-1} \le du_{max}` for
        :math:`k \ge 1`, and for :math:`k = 0` against the previous input when ``u_prev``
        is given.  They must contain 0.
    control_horizon : int, optional
        ``M``: :math:`u_k = u_{M-1}` for :math:`k \ge M` (inputs frozen after M moves).
    move_blocking : sequence of int, optional
        Block lengths summing to N: the input is constant within each block.  Blocks and the
        robust horizon are both counted in original stages; a shared stage inside a block
        simply shares the block's value.
    max_scenarios : int
        Guard against trees that cannot fit in memory (default 10⁵).

    Attributes
    ----------
    tree : ScenarioTree
    nx, nu, nw, n_scenarios, n_controls : int
        ``n_controls`` is N, or N+1 when the systems use the next control (trapezoidal).
    A, B, B_next, c : ndarray
        Per-scenario, per-stage data (S, N, ...); ``c`` includes :math:`E w` of the
        scenario's disturbance vertex.
    """

    systems: Sequence[Any]
    horizon: int
    robust_horizon: RobustHorizon = None
    branching: str = "delayed"
    weights: Any = None
    stage_cost: QuadraticCost | None = None
    terminal_cost: QuadraticCost | None = None
    u_min: Any = None
    u_max: Any = None
    x_min: Any = None
    x_max: Any = None
    terminal_x_min: Any = None
    terminal_x_max: Any = None
    soft_state: bool = False
    soft_terminal: bool = False
    soft_penalty: float = 1e4
    objective: str = "expected"
    disturbance: Any = None
    constraints: Sequence[LinearConstraint] = ()
    terminal_set: Any = None
    du_min: Any = None
    du_max: Any = None
    control_horizon: int | None = None
    move_blocking: Sequence[int] | None = None
    max_scenarios: int = 100_000
    tree: ScenarioTree = field(init=False, repr=False)
    nx: int = field(init=False)
    nu: int = field(init=False)
    nw: int = field(init=False)
    n_scenarios: int = field(init=False)
    n_controls: int = field(init=False)
    A: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)
    B_next: np.ndarray = field(init=False, repr=False)
    c: np.ndarray = field(init=False, repr=False)

    def __repr__(self) -> str:
        return (
            f"MultiStageProblem(n_scenarios={self.n_scenarios}, horizon={self.horizon}, "
            f"robust_horizon={self.robust_horizon!r}, branching={self.branching!r}, "
            f"nx={self.nx}, nu={self.nu}, nw={self.nw}, objective={self.objective!r}, "
            f"constraints={len(self.linear_constraints)}, soft={self.is_soft})"
        )

    def __post_init__(self) -> None:
        N = positive_int("horizon", self.horizon)
        check_choice("branching", self.branching, BRANCHINGS)
        check_choice("objective", self.objective, OBJECTIVES)
        max_s = positive_int("max_scenarios", self.max_scenarios)
        r = normalize_robust_horizon(self.robust_horizon, N)
        seqs = _stage_sequences(self.systems, N)
        n_sys, nx, nu = len(seqs), seqs[0][0].nx, seqs[0][0].nu
        nw = max(d.nw for seq in seqs for d in seq)
        w_vert = _disturbance_vertices(self.disturbance, nw)
        n_real = n_sys * w_vert.shape[0]
        if self.branching == "stagewise" and r < 1:
            ScenarioTree(1, N, self.robust_horizon, "stagewise")  # raises the tree's message
        S = _count_scenarios(n_real, self.branching, r, max_s)
        _check_size(n_sys, S, N, nx, nu, nw)
        A_sys, B_sys, Bn_sys, c_sys, E_sys = _stack_systems(seqs, N)
        tree = ScenarioTree(S, N, self.robust_horizon, self.branching, self.weights)
        self._set("tree", tree)
        self._set("horizon", N)
        for name, val in (("nx", nx), ("nu", nu), ("nw", nw), ("n_scenarios", S)):
            self._set(name, val)
        self._resolve_dynamics(A_sys, B_sys, Bn_sys, c_sys, E_sys, w_vert)
        uses_next = bool(np.any(self.B_next))
        self._set("n_controls", N + 1 if uses_next else N)
        self._check_costs()
        self._resolve_bounds(n_real)
        self._resolve_constraints()
        self._resolve_rates()
        self._set(
            "_hold", _hold_pattern(self.control_horizon, self.move_blocking, self.n_controls, N)
        )
        for name, val in (("soft_state", self.soft_state), ("soft_terminal", self.soft_terminal)):
            if not isinstance(val, (bool, np.bool_)):
                raise ValidationError(f"{name} must be True or False, got {val!r}")
        pen = self.soft_penalty
        if (
            isinstance(pen, bool)
            or not isinstance(pen, (int, float, np.integer, np.floating))
            or not np.isfinite(pen)
            or pen <= 0
        ):
            raise ValidationError(f"soft_penalty must be a finite number > 0, got {pen!r}")

    def _set(self, name: str, value: Any) -> None:
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
        object.__setattr__(self, name, value)

    def _resolve_dynamics(self, A_sys, B_sys, Bn_sys, c_sys, E_sys, w_vert) -> None:
        """Per-scenario, per-stage A, B, B_next and c (affine term plus E w of the vertex)."""
        n_w = w_vert.shape[0]
        real = self.tree.realization  # (S, N) realisation index = i * n_w + j
        sys_idx, w_idx = real // n_w, real % n_w
        stage_idx = np.arange(self.horizon)
        self._set("A", A_sys[sys_idx, stage_idx])
        self._set("B", B_sys[sys_idx, stage_idx])
        self._set("B_next", Bn_sys[sys_idx, stage_idx])
        self._set("_E", E_sys[sys_idx, stage_idx])
        self._set("_c_affine", c_sys[sys_idx, stage_idx])
        self._set("_w_index", w_idx)
        self._set("c", self.affine_terms(w_vert))

    def affine_terms(self, w_vertices: Any = None) -> np.ndarray:
        r"""Per-scenario offsets :math:`c^s_k + E^s_k w^s_k`, shape (S, N, nx).

        ``w_vertices`` (n_w, nw) replaces the disturbance set's vertices (same count and
        order), as used by online disturbance-bound updates.
        """
        if w_vertices is None:
            return self.c
        w = np.asarray(w_vertices, dtype=float)[self._w_index]  # (S, N, nw)
        return self._c_affine + np.einsum("skij,skj->ski", self._E, w)

    def _check_costs(self) -> None:
        for name, cost, nu_ in (
            ("stage_cost", self.stage_cost, self.nu),
            ("terminal_cost", self.terminal_cost, None),
        ):
            if cost is None:
                continue
            if not isinstance(cost, QuadraticCost):
                raise ValidationError(f"{name} must be a QuadraticCost, got {type(cost).__name__}")
            cost.check_dims(name, self.nx, nu_)
            if self.objective == "worst" and not cost.is_linear:
                raise ValidationError(
                    f"objective='worst' needs linear costs to stay a QP (epigraph of "
                    f"max_s J_s); {name} has a quadratic term (Q, R, S or R_delta)"
                )

    def _resolve_bounds(self, n_real: int) -> None:
        S, N, nx, nu, nc = self.n_scenarios, self.horizon, self.nx, self.nu, self.n_controls
        u_lo = time_varying("u_min", self.u_min, -np.inf, nc, nu, 1, N)[0]
        u_up = time_varying("u_max", self.u_max, np.inf, nc, nu, 1, N)[0]
        x_lo = time_varying("x_min", self.x_min, -np.inf, N, nx, S, N)
        x_up = time_varying("x_max", self.x_max, np.inf, N, nx, S, N)
        t_shapes = [(nx,), (S, nx)]
        if self.branching == "stagewise" and n_real != S:
            t_shapes.append((n_real, nx))
        t_lo = self._terminal_bound(
            "terminal_x_min", self.terminal_x_min, -np.inf, t_shapes, n_real
        )
        t_up = self._terminal_bound("terminal_x_max", self.terminal_x_max, np.inf, t_shapes, n_real)
        for lo_name, lo, up_name, up in (
            ("u_min", u_lo, "u_max", u_up),
            ("x_min", x_lo, "x_max", x_up),
            ("terminal_x_min", t_lo, "terminal_x_max", t_up),
        ):
            _check_interval(lo_name, lo, up_name, up)
        for name, arr in (
            ("u_min", u_lo),
            ("u_max", u_up),
            ("x_min", x_lo),
            ("x_max", x_up),
            ("terminal_x_min", t_lo),
            ("terminal_x_max", t_up),
        ):
            self._set(f"_{name}", arr)

    def _terminal_bound(self, name, value, fill, shapes, n_real) -> np.ndarray:
        S, nx = self.n_scenarios, self.nx
        if value is not None:
            arr = as_array(name, value)
            if arr.shape == (n_real, nx) and n_real != S:
                return np.array(arr[self.tree.realization[:, -1]], dtype=float)
        return broadcast_bound(name, value, (S, nx), fill, shapes)

    def _resolve_constraints(self) -> None:
        cons = self.constraints
        if isinstance(cons, LinearConstraint):
            cons = (cons,)
        if not isinstance(cons, Sequence) or not all(isinstance(c, LinearConstraint) for c in cons):
            raise ValidationError("constraints must be a sequence of LinearConstraint")
        for con in cons:
            con.resolve(self.nx, self.nu, self.n_scenarios, self.horizon)  # validates sizes
        self._set("_constraints", tuple(cons))
        ts = self.terminal_set
        if ts is None:
            sets: tuple = ()
        elif isinstance(ts, Polytope):
            sets = (ts,) * self.n_scenarios
        elif (
            isinstance(ts, Sequence)
            and len(ts) == self.n_scenarios
            and all(isinstance(p, Polytope) for p in ts)
        ):
            sets = tuple(ts)
        else:
            raise ValidationError(
                f"terminal_set must be a Polytope or a sequence of {self.n_scenarios} "
                f"Polytope (one per scenario), got {type(ts).__name__}"
            )
        for s, p in enumerate(sets):
            if p.dim != self.nx:
                raise ShapeError(
                    f"terminal_set[{s}] has dimension {p.dim}, the state has {self.nx}"
                )
        self._set("_terminal_sets", sets)

    def _resolve_rates(self) -> None:
        nu = self.nu
        lo = broadcast_bound("du_min", self.du_min, (nu,), -np.inf, [(nu,)])
        up = broadcast_bound("du_max", self.du_max, (nu,), np.inf, [(nu,)])
        if np.any(lo > 0) or np.any(up < 0):
            raise ValidationError(
                f"du_min <= 0 <= du_max is required (holding the input must be allowed), "
                f"got du_min={lo.tolist()}, du_max={up.tolist()}"
            )
        self._set("_du_min", lo)
        self._set("_du_max", up)

    @functools.cached_property
    def structure_key(self) -> tuple:
        """Everything that fixes the tree QP's pattern and its reused values.

        Two problems with equal keys differ at most in the system matrices, the affine and
        disturbance offsets and the *values* of bounds whose finiteness is the same — so
        :func:`~msmpc.tree_qp.assemble` with ``like=`` rewrites only those values.
        """

        def arr(a):
            return None if a is None else (np.shape(a), np.asarray(a).tobytes())

        def cost(c):
            fields = ("Q", "R", "q", "r", "S", "R_delta", "C", "D", "Q_y", "q_y")
            return None if c is None else tuple(arr(getattr(c, f)) for f in fields)

        def con(c):
            return (arr(c.F), arr(c.G), arr(c.lower), arr(c.upper), arr(c.stages),
                    arr(c.scenarios), bool(c.soft), c.name)  # fmt: skip

        finite = [np.isfinite(a).tobytes() for a in (*self.input_bounds, *self.state_bounds,
                                                     *self.terminal_bounds)]  # fmt: skip
        return (
            self.n_scenarios, self.horizon, self.nx, self.nu, self.nw, self.n_controls,
            self.branching, self.tree.shared_stages, self.robust_horizon == "full",
            self.objective, bool(self.soft_state), bool(self.soft_terminal),
            float(self.soft_penalty), self.tree.weights.tobytes(),
            cost(self.stage_cost), cost(self.terminal_cost), *finite,
            arr(self._du_min), arr(self._du_max), self.held_controls.tobytes(),  # type: ignore[attr-defined]
            tuple(con(c) for c in self.linear_constraints),
            tuple((arr(p.H), arr(p.h)) for p in self.terminal_sets),
        )  # fmt: skip

    # Resolved data ------------------------------------------------------------------------
    @property
    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(u_min, u_max)``, each of shape (n_controls, nu) (per stage)."""
        return self._u_min, self._u_max  # type: ignore[attr-defined]

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x_min, x_max)``, each of shape (S, N, nx), for stages 1..N."""
        return self._x_min, self._x_max  # type: ignore[attr-defined]

    @property
    def terminal_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(terminal_x_min, terminal_x_max)``, each of shape (S, nx)."""
        return self._terminal_x_min, self._terminal_x_max  # type: ignore[attr-defined]

    @property
    def rate_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(du_min, du_max)``, each of shape (nu,) (±inf where unbounded)."""
        return self._du_min, self._du_max  # type: ignore[attr-defined]

    @property
    def has_rate_bounds(self) -> bool:
        """Whether any input-rate limit is finite."""
        lo, up = self.rate_bounds
        return bool(np.any(np.isfinite(lo)) or np.any(np.isfinite(up)))

    @property
    def linear_constraints(self) -> tuple[LinearConstraint, ...]:
        """The general constraints, as a tuple."""
        return self._constraints  # type: ignore[attr-defined]

    @property
    def terminal_sets(self) -> tuple[Polytope, ...]:
        """One terminal polytope per scenario (empty tuple without terminal sets)."""
        return self._terminal_sets  # type: ignore[attr-defined]

    @property
    def held_controls(self) -> np.ndarray:
        """Boolean (n_controls,): ``True`` where :math:`u_k = u_{k-1}` (move blocking)."""
        return self._hold  # type: ignore[attr-defined]

    @property
    def is_soft(self) -> bool:
        """Whether any constraint is softened."""
        return bool(
            self.soft_state or self.soft_terminal or any(c.soft for c in self.linear_constraints)
        )

    def with_options(self, **changes: Any) -> MultiStageProblem:
        """Return a copy with some constructor arguments changed (validated again)."""
        return replace(self, **changes)

    def with_systems(self, systems: Any) -> MultiStageProblem:
        """Return a copy with other systems of the same sizes; only the dynamics are resolved.

        ``systems`` must have the count, ``nx``, ``nu`` and ``nw`` of the problem's and the
        same kind of hold (a trapezoidal ``B_next`` or not): then nothing but the
        per-scenario arrays ``A, B, B_next, c`` can change, and the rest of the validated
        problem is shared (the per-step path of successive linearisation).  Anything else
        goes through :meth:`with_options`.
        """
        seqs = _stage_sequences(systems, self.horizon)
        if len(seqs) != len(self.systems):
            return self.with_options(systems=systems)
        A_sys, B_sys, Bn_sys, c_sys, E_sys = _stack_systems(seqs, self.horizon)
        if A_sys.shape[2] != self.nx or B_sys.shape[3] != self.nu or E_sys.shape[3] != self.nw:
            return self.with_options(systems=systems)
        if bool(np.any(Bn_sys)) != (self.n_controls == self.horizon + 1):
            return self.with_options(systems=systems)
        new = copy.copy(self)
        object.__setattr__(new, "systems", systems)
        w_vert = _disturbance_vertices(self.disturbance, self.nw)
        new._resolve_dynamics(A_sys, B_sys, Bn_sys, c_sys, E_sys, w_vert)
        return new

    def scenario(self, s: int) -> MultiStageProblem:
        """Return the single-scenario problem of scenario ``s`` (weight 1)."""
        if (
            isinstance(s, bool)
            or not isinstance(s, (int, np.integer))
            or not 0 <= s < self.n_scenarios
        ):
            raise ValidationError(f"scenario index must lie in [0, {self.n_scenarios}), got {s!r}")
        x_lo, x_up = self.state_bounds
        t_lo, t_up = self.terminal_bounds
        u_lo, u_up = self.input_bounds
        cons = tuple(
            replace(c, scenarios=None)
            for c in self.linear_constraints
            if c.scenarios is None or s in np.atleast_1d(c.scenarios)
        )
        return MultiStageProblem(
            systems=[self.scenario_systems(s)],
            horizon=self.horizon,
            robust_horizon=None,
            stage_cost=self.stage_cost,
            terminal_cost=self.terminal_cost,
            u_min=u_lo,
            u_max=u_up,
            x_min=x_lo[s],
            x_max=x_up[s],
            terminal_x_min=t_lo[s],
            terminal_x_max=t_up[s],
            soft_state=self.soft_state,
            soft_terminal=self.soft_terminal,
            soft_penalty=self.soft_penalty,
            objective=self.objective,
            constraints=cons,
            terminal_set=self.terminal_sets[s] if self.terminal_sets else None,
            du_min=self.du_min,
            du_max=self.du_max,
            control_horizon=self.control_horizon,
            move_blocking=self.move_blocking,
        )

    def scenario_systems(self, s: int) -> list[DiscreteSystem]:
        """Per-stage systems of scenario ``s`` (its disturbance vertex folded into c)."""
        uses_next = self.n_controls > self.horizon
        return [
            DiscreteSystem(
                self.A[s, k],
                self.B[s, k],
                self.B_next[s, k] if uses_next else None,
                c=self.c[s, k],
            )
            for k in range(self.horizon)
        ]

    def shrink(self, start: int) -> MultiStageProblem:
        """Return the tail problem over stages ``start..N-1`` (shrinking-horizon MPC).

        The robust horizon becomes ``min(r, N - start)`` (``"full"`` and ``None`` are kept);
        time-varying systems and per-stage bounds are sliced, a control horizon shrinks with
        the stages, everything else is passed on unchanged, so a stagewise tree re-branches
        from the current stage.  Explicit scenario weights are kept only while the tree keeps
        its size (a smaller stagewise tree gets uniform weights).
        """
        N = self.horizon
        if (
            isinstance(start, bool)
            or not isinstance(start, (int, np.integer))
            or not 0 <= start < N
        ):
            raise ValidationError(f"start must be an integer in [0, {N}), got {start!r}")
        if start == 0:
            return self
        rh = self.robust_horizon
        if isinstance(rh, (int, np.integer)) and not isinstance(rh, bool):
            rh = min(int(rh), N - start)
        systems = [
            item if isinstance(item, DiscreteSystem) else list(item)[start:]
            for item in self.systems
        ]
        changes: dict[str, Any] = dict(systems=systems, horizon=N - start, robust_horizon=rh)
        for name in ("u_min", "u_max"):
            val = getattr(self, name)
            if val is not None and np.ndim(val) == 2:
                changes[name] = np.asarray(val)[start:]
        for name in ("x_min", "x_max"):
            val = getattr(self, name)
            if val is not None and np.ndim(val) >= 2:
                changes[name] = self.state_bounds[0 if name == "x_min" else 1][:, start:]
        if self.control_horizon is not None:
            changes["control_horizon"] = max(1, self.control_horizon - start)
        if self.move_blocking is not None:
            changes["move_blocking"] = None
            changes["control_horizon"] = None
        changes["constraints"] = tuple(
            _shift_constraint(c, start, N) for c in self.linear_constraints
        )
        changes["constraints"] = tuple(c for c in changes["constraints"] if c is not None)
        if self.weights is not None and self.branching == "stagewise" and rh != self.robust_horizon:
            changes["weights"] = None
        if self.branching == "delayed":
            return self._sliced(start, changes)
        return replace(self, **changes)

    def _sliced(self, start: int, changes: dict[str, Any]) -> MultiStageProblem:
        """Build the tail problem of a delayed tree from the validated arrays (no re-validation).

        A delayed tree keeps its scenarios, so every per-scenario, per-stage array is the
        parent's sliced from ``start``; the result equals ``replace(self, **changes)``
        (tested attribute by attribute) at a fraction of the cost — a shrinking-horizon MPC
        builds one tail problem per stage.
        """
        new = object.__new__(MultiStageProblem)
        for f in dataclasses.fields(self):
            if f.init:
                object.__setattr__(new, f.name, changes.get(f.name, getattr(self, f.name)))
        N = self.horizon - start
        tree = ScenarioTree(self.n_scenarios, N, new.robust_horizon, "delayed", self.weights)
        set_ = new._set
        set_("tree", tree)
        set_("horizon", N)
        for name in ("nx", "nu", "nw", "n_scenarios"):
            set_(name, getattr(self, name))
        for name in ("A", "B", "B_next", "_E", "_c_affine", "c"):
            set_(name, getattr(self, name)[:, start:])
        set_("_w_index", self._w_index[:, start:])  # type: ignore[attr-defined]
        set_("n_controls", self.n_controls - start)
        u_lo, u_up = self.input_bounds
        x_lo, x_up = self.state_bounds
        for name, val in (("_u_min", u_lo[start:]), ("_u_max", u_up[start:]),
                          ("_x_min", x_lo[:, start:]), ("_x_max", x_up[:, start:])):  # fmt: skip
            set_(name, val)
        for name in ("_terminal_x_min", "_terminal_x_max", "_du_min", "_du_max",
                     "_terminal_sets"):  # fmt: skip
            set_(name, getattr(self, name))
        set_("_constraints", tuple(new.constraints))
        for c in new._constraints:  # type: ignore[attr-defined]
            c.resolve(self.nx, self.nu, self.n_scenarios, N)
        set_("_hold", _hold_pattern(new.control_horizon, new.move_blocking, new.n_controls, N))
        return new


def _shift_constraint(con: LinearConstraint, start: int, N: int) -> LinearConstraint | None:
    """Re-index a constraint's stages for the tail problem (None if none is left)."""
    if con.stages is None:
        return con
    stages = np.asarray(con.stages) - start
    lo = 0 if con.has_input else 1
    hi = N - start - 1 if con.has_input else N - start
    stages = stages[(stages >= lo) & (stages <= hi)]
    return replace(con, stages=stages) if stages.size else None
