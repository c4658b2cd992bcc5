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

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ._validation import as_array, broadcast_bound, check_choice, check_finite, positive_int
from .errors import ShapeError, ValidationError
from .systems import DiscreteSystem, LinearSystem
from .tree import BRANCHINGS, RobustHorizon, ScenarioTree, normalize_robust_horizon

__all__ = ["OBJECTIVES", "MultiStageProblem", "QuadraticCost"]

OBJECTIVES = ("expected", "worst")


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class QuadraticCost:
    r"""Quadratic cost :math:`\tfrac12 x^\top Q x + \tfrac12 u^\top R u + q^\top x + r^\top u`.

    Every field is optional (``None`` = zero).  As a terminal cost only ``Q`` and ``q`` are
    used.  ``Q`` and ``R`` must be symmetric positive semidefinite.
    """

    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    q: np.ndarray | None = None
    r: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("Q", "R"):
            val = getattr(self, name)
            if val is None:
                continue
            m = check_finite(name, as_array(name, val, ndim=2))
            if m.shape[0] != m.shape[1]:
                raise ShapeError(f"{name} must be square, got shape {m.shape}")
            if not np.allclose(m, m.T, atol=1e-12 * max(1.0, np.abs(m).max())):
                raise ValidationError(f"{name} must be symmetric")
            if m.size and np.linalg.eigvalsh(m).min() < -1e-10 * max(1.0, np.abs(m).max()):
                raise ValidationError(f"{name} must be positive semidefinite (convex cost)")
            object.__setattr__(self, name, _frozen(m))
        for name in ("q", "r"):
            val = getattr(self, name)
            if val is not None:
                object.__setattr__(
                    self, name, _frozen(check_finite(name, as_array(name, val, ndim=1)))
                )

    @property
    def is_linear(self) -> bool:
        """True when there is no quadratic term (Q and R zero)."""
        return all(m is None or not np.any(m) for m in (self.Q, self.R))

    def check_dims(self, name: str, nx: int, nu: int | None) -> None:
        """Raise :class:`ShapeError` unless the fields fit ``nx`` states and ``nu`` inputs."""
        dims = {"Q": (nx, nx), "q": (nx,)}
        if nu is not None:
            dims |= {"R": (nu, nu), "r": (nu,)}
        for field_name, shape in dims.items():
            val = getattr(self, field_name)
            if val is not None and val.shape != shape:
                raise ShapeError(f"{name}.{field_name} must have shape {shape}, got {val.shape}")
        if nu is None and (self.R is not None or self.r is not None):
            raise ValidationError(f"{name} is a terminal cost: it takes only Q and q")


def _stack_systems(systems: Any, horizon: int) -> tuple[np.ndarray, ...]:
    """Normalise ``systems`` to arrays A (n, N, nx, nx), B, B_next (n, N, nx, nu)."""
    if isinstance(systems, (DiscreteSystem, LinearSystem)):
        systems = [systems]
    if not isinstance(systems, Sequence) or len(systems) == 0:
        raise ValidationError("systems must be a non-empty sequence of DiscreteSystem")
    first = systems[0] if isinstance(systems[0], DiscreteSystem) else None
    if first is None and isinstance(systems[0], Sequence) and len(systems[0]):
        first = systems[0][0]
    if not isinstance(first, DiscreteSystem):
        if isinstance(systems[0], LinearSystem):
            raise ValidationError(
                "systems[0] is continuous-time: call .discretize(dt, method) first"
            )
        raise ValidationError(
            "systems must contain DiscreteSystem objects (or per-stage sequences)"
        )
    nx, nu = first.nx, first.nu
    zeros = np.zeros((nx, nu))
    A = np.empty((len(systems), horizon, nx, nx))
    B = np.empty((len(systems), horizon, nx, nu))
    Bn = np.empty((len(systems), horizon, nx, nu))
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
                "DiscreteSystem (time-varying)"
            )
        for d in seq:
            if (d.nx, d.nu) != (nx, nu):
                raise ShapeError(
                    f"systems[{i}] has (nx, nu) = {(d.nx, d.nu)}, systems[0] has {(nx, nu)}"
                )
        # a time-invariant entry fills every stage by broadcasting (no per-stage loop)
        A[i] = [d.A for d in seq] if len(seq) > 1 else seq[0].A
        B[i] = [d.B for d in seq] if len(seq) > 1 else seq[0].B
        Bn[i] = (
            [zeros if d.B_next is None else d.B_next for d in seq]
            if len(seq) > 1
            else (zeros if seq[0].B_next is None else seq[0].B_next)
        )
    return A, B, Bn


@dataclass(frozen=True, eq=False)
class MultiStageProblem:
    r"""A scenario-tree optimal control problem (see the module docstring for the math).

    Parameters
    ----------
    systems : sequence of DiscreteSystem (or of per-stage sequences for time-varying systems)
        One entry per scenario (``"delayed"``) or per realisation (``"stagewise"``).
    horizon : int
        Number of stages N >= 1.
    robust_horizon : None, int or "full"
        Shared leading stages: ``None`` → OLMC, ``r`` → MSC, ``"full"`` → OLSC.
    branching : {"delayed", "stagewise"}
    weights : array_like, shape (S,), optional
        Scenario probabilities; default 1/S.
    stage_cost, terminal_cost : QuadraticCost, optional
    u_min, u_max : float or array_like (nu,)
        Input bounds on every control.
    x_min, x_max : float or array_like (nx,) or (S, nx)
        State bounds on :math:`x_1, \dots, x_N`.
    terminal_x_min, terminal_x_max : float or array_like (nx,) or (S, nx)
        Per-scenario bounds on :math:`x_N` (for ``"stagewise"`` also
        ``(n_realizations, nx)``, indexed by each scenario's last realisation).
    soft_state, soft_terminal : bool
        Replace the hard state / terminal bounds by slack with an exact L1 penalty.
    soft_penalty : float
        The L1 weight :math:`w` > 0 (exact once larger than the bounds' multipliers).
    objective : {"expected", "worst"}

    Attributes
    ----------
    tree : ScenarioTree
    nx, nu, n_scenarios, n_controls : int
        ``n_controls`` is N, or N+1 when the systems use the next control (trapezoidal).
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
    tree: ScenarioTree = field(init=False, repr=False)
    nx: int = field(init=False)
    nu: int = field(init=False)
    n_scenarios: int = field(init=False)
    n_controls: int = field(init=False)
    A: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)
    B_next: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        N = positive_int("horizon", self.horizon)
        check_choice("branching", self.branching, BRANCHINGS)
        check_choice("objective", self.objective, OBJECTIVES)
        normalize_robust_horizon(self.robust_horizon, N)
        A_sys, B_sys, Bn_sys = _stack_systems(self.systems, N)
        n_sys, nx, nu = A_sys.shape[0], A_sys.shape[2], B_sys.shape[3]
        if self.branching == "delayed":
            tree = ScenarioTree(n_sys, N, self.robust_horizon, "delayed", self.weights)
        else:
            r = normalize_robust_horizon(self.robust_horizon, N)
            tree = ScenarioTree(
                n_sys ** max(r, 1), N, self.robust_horizon, "stagewise", self.weights
            )
        S = tree.n_scenarios
        stage_idx = np.arange(N)
        A = A_sys[tree.realization, stage_idx]  # (S, N, nx, nx)
        B = B_sys[tree.realization, stage_idx]
        Bn = Bn_sys[tree.realization, stage_idx]
        for name, arr in (("A", A), ("B", B), ("B_next", Bn)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        uses_next = bool(np.any(Bn))
        for name, cost, nu_ in (
            ("stage_cost", self.stage_cost, nu),
            ("terminal_cost", self.terminal_cost, None),
        ):
            if cost is not None:
                if not isinstance(cost, QuadraticCost):
                    raise ValidationError(
                        f"{name} must be a QuadraticCost, got {type(cost).__name__}"
                    )
                cost.check_dims(name, nx, nu_)
        if self.objective == "worst":
            for name, cost in (
                ("stage_cost", self.stage_cost),
                ("terminal_cost", self.terminal_cost),
            ):
                if cost is not None and not cost.is_linear:
                    raise ValidationError(
                        f"objective='worst' needs linear costs to stay a QP (epigraph of "
                        f"max_s J_s); {name} has a quadratic term Q or R"
                    )
        u_shapes = [(nu,)]
        x_shapes = [(nx,), (S, nx)]
        t_shapes = [(nx,), (S, nx)]
        if self.branching == "stagewise" and n_sys != S:
            t_shapes.append((n_sys, nx))
        u_lo = broadcast_bound("u_min", self.u_min, (nu,), -np.inf, u_shapes)
        u_up = broadcast_bound("u_max", self.u_max, (nu,), np.inf, u_shapes)
        x_lo = broadcast_bound("x_min", self.x_min, (S, nx), -np.inf, x_shapes)
        x_up = broadcast_bound("x_max", self.x_max, (S, nx), np.inf, x_shapes)
        t_lo = self._terminal_bound(
            "terminal_x_min", self.terminal_x_min, -np.inf, t_shapes, tree, n_sys, nx
        )
        t_up = self._terminal_bound(
            "terminal_x_max", self.terminal_x_max, np.inf, t_shapes, tree, n_sys, nx
        )
        for lo_name, lo, up_name, up in (
            ("u_min", u_lo, "u_max", u_up),
            ("x_min", x_lo, "x_max", x_up),
            ("terminal_x_min", t_lo, "terminal_x_max", t_up),
        ):
            if np.any(lo > up):
                raise ValidationError(f"{lo_name} > {up_name} somewhere: the bounds are empty")
            if np.any(lo == np.inf) or np.any(up == -np.inf):
                raise ValidationError(f"{lo_name} must not be +inf and {up_name} must not be -inf")
        for name, val in (("soft_state", self.soft_state), ("soft_terminal", self.soft_terminal)):
            if not isinstance(val, (bool, np.bool_)):
                raise ValidationError(f"{name} must be True or False, got {val!r}")
        pen = self.soft_penalty
        if isinstance(pen, bool) or not np.isscalar(pen) or not np.isfinite(pen) or pen <= 0:
            raise ValidationError(f"soft_penalty must be a finite number > 0, got {pen!r}")
        for name, arr in (
            ("u_min", u_lo),
            ("u_max", u_up),
            ("x_min", x_lo),
            ("x_max", x_up),
            ("terminal_x_min", t_lo),
            ("terminal_x_max", t_up),
        ):
            arr.setflags(write=False)
            object.__setattr__(self, f"_{name}", arr)
        object.__setattr__(self, "horizon", N)
        object.__setattr__(self, "tree", tree)
        object.__setattr__(self, "nx", nx)
        object.__setattr__(self, "nu", nu)
        object.__setattr__(self, "n_scenarios", S)
        object.__setattr__(self, "n_controls", N + 1 if uses_next else N)

    @staticmethod
    def _terminal_bound(name, value, fill, shapes, tree, n_sys, nx) -> np.ndarray:
        S = tree.n_scenarios
        if value is not None:
            arr = as_array(name, value)
            if arr.shape == (n_sys, nx) and n_sys != S:
                return np.array(arr[tree.realization[:, -1]], dtype=float)
        return broadcast_bound(name, value, (S, nx), fill, shapes)

    # Resolved bounds, broadcast to their full shapes ------------------------------------
    @property
    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(u_min, u_max)``, each of shape (nu,)."""
        return self._u_min, self._u_max  # type: ignore[attr-defined]

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x_min, x_max)``, each of shape (S, nx), for stages 1..N."""
        return self._x_min, self._x_max  # type: ignore[attr-defined]

    @property
    def terminal_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(terminal_x_min, terminal_x_max)``, each of shape (S, nx)."""
        return self._terminal_x_min, self._terminal_x_max  # type: ignore[attr-defined]

    @property
    def is_soft(self) -> bool:
        """Whether any constraint is softened."""
        return bool(self.soft_state or self.soft_terminal)

    def with_options(self, **changes: Any) -> MultiStageProblem:
        """Return a copy with some constructor arguments changed (validated again)."""
        return replace(self, **changes)

    def scenario(self, s: int) -> MultiStageProblem:
        """Return the single-scenario problem of scenario ``s`` (weight 1)."""
        if not 0 <= s < self.n_scenarios:
            raise ValidationError(f"scenario index must lie in [0, {self.n_scenarios}), got {s}")
        systems = [self._scenario_systems(s)]
        x_lo, x_up = self.state_bounds
        t_lo, t_up = self.terminal_bounds
        return MultiStageProblem(
            systems=systems,
            horizon=self.horizon,
            robust_horizon=None,
            stage_cost=self.stage_cost,
            terminal_cost=self.terminal_cost,
            u_min=self._u_min,  # type: ignore[attr-defined]
            u_max=self._u_max,  # type: ignore[attr-defined]
            x_min=x_lo[s],
            x_max=x_up[s],
            terminal_x_min=t_lo[s],
            terminal_x_max=t_up[s],
            soft_state=self.soft_state,
            soft_terminal=self.soft_terminal,
            soft_penalty=self.soft_penalty,
            objective=self.objective,
        )

    def _scenario_systems(self, s: int) -> Any:
        """Systems entry for scenario ``s`` alone (as given for delayed trees)."""
        if self.branching == "delayed":
            return self.systems[s]
        uses_next = self.n_controls > self.horizon
        return [
            DiscreteSystem(self.A[s, k], self.B[s, k], self.B_next[s, k] if uses_next else None)
            for k in range(self.horizon)
        ]

    def shrink(self, start: int) -> MultiStageProblem:
        """Return the tail problem over stages ``start..N-1`` (shrinking-horizon MPC).

        The robust horizon becomes ``min(r, N - start)`` (``"full"`` and ``None`` are kept);
        time-varying systems are sliced, everything else is passed on unchanged, so a
        stagewise tree re-branches from the current stage (with fewer scenarios once
        ``N - start < r``; per-scenario arguments must then fit the smaller tree).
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
        return replace(self, systems=systems, horizon=N - start, robust_horizon=rh)
