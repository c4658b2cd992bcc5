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
import functools
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .._validation import keywords_checked, schedule
from ..errors import ValidationError
from ..model.systems import DiscreteSystem
from ..model.uncertainty import Polytope
from ._resolve import (
    Resolved,
    delayed_tail,
    disturbance_vertices,
    resolve,
    resolve_dynamics,
    shift_constraint,
    stack_systems,
    stage_sequences,
)
from .costs import LinearConstraint, QuadraticCost
from .tree import RobustHorizon, ScenarioTree

__all__ = ["MAX_PROBLEM_BYTES", "MultiStageProblem"]

#: Largest problem (bytes of its per-scenario, per-stage arrays) built without complaint.
MAX_PROBLEM_BYTES = 8 * 2**30


@keywords_checked
@dataclass(frozen=True, eq=False)
class MultiStageProblem:
    r"""A scenario-tree optimal control problem (see the module docstring for the math).

    The resolved sizes and data (``tree``, ``nx``, ``nu``, ``nw``, ``n_scenarios``,
    ``n_controls``, ``A``, ``B``, ``B_next``, ``c``, the bounds) are read-only properties of
    one :class:`~msmpc.problem._resolve.Resolved`, built by
    :func:`~msmpc.problem._resolve.resolve` at construction.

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
    terminal_state_bounds : bool
        Whether ``x_min``/``x_max`` also bound :math:`x_N` (default ``True``).  ``False``
        leaves :math:`x_N` to ``terminal_x_min``/``terminal_x_max`` and the terminal set
        alone — do-mpc's default (``use_terminal_bounds=False``), which bounds
        :math:`x_1, \dots, x_{N-1}`.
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
    x_ref, u_ref : array_like, shape (nx,) or (N+1, nx); (nu,) or (N, nu), optional
        References of the quadratic costs (:math:`\tfrac12 (x_k - r_k)^\top Q (x_k - r_k)`),
        constant or per stage, folded into the QP's linear term once (a fixed target costs
        nothing per step); a step's own ``x_ref``/``u_ref`` replaces them for that step.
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
    terminal_state_bounds: bool = True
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
    x_ref: Any = None
    u_ref: Any = None
    resolved: Resolved = field(init=False, repr=False, compare=False)

    def __repr__(self) -> str:
        return (
            f"MultiStageProblem(n_scenarios={self.n_scenarios}, horizon={self.horizon}, "
            f"robust_horizon={self.robust_horizon!r}, branching={self.branching!r}, "
            f"nx={self.nx}, nu={self.nu}, nw={self.nw}, objective={self.objective!r}, "
            f"constraints={len(self.linear_constraints)}, soft={self.is_soft})"
        )

    def __post_init__(self) -> None:
        resolved = resolve(self, MAX_PROBLEM_BYTES)
        object.__setattr__(self, "resolved", resolved)
        object.__setattr__(self, "horizon", resolved.horizon)
        self.references  # noqa: B018 - validated at construction

    @functools.cached_property
    def references(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(x_ref, u_ref)``, shapes (N+1, nx) and (N, nu) (read-only; None: zero)."""
        return _schedules(self)

    # Resolved sizes and data --------------------------------------------------------------
    @property
    def tree(self) -> ScenarioTree:
        """The scenario tree."""
        return self.resolved.tree

    @property
    def nx(self) -> int:
        """State dimension."""
        return self.resolved.nx

    @property
    def nu(self) -> int:
        """Input dimension."""
        return self.resolved.nu

    @property
    def nw(self) -> int:
        """Disturbance dimension (0 without a disturbance input)."""
        return self.resolved.nw

    @property
    def n_scenarios(self) -> int:
        """Number of scenarios S."""
        return self.resolved.n_scenarios

    @property
    def n_controls(self) -> int:
        """N, or N + 1 when the systems use the next control (trapezoidal hold)."""
        return self.resolved.n_controls

    @property
    def A(self) -> np.ndarray:
        """State matrices, (S, N, nx, nx)."""
        return self.resolved.dynamics.A

    @property
    def B(self) -> np.ndarray:
        """Input matrices, (S, N, nx, nu)."""
        return self.resolved.dynamics.B

    @property
    def B_next(self) -> np.ndarray:
        """Next-input matrices of a trapezoidal hold, (S, N, nx, nu) (zeros without)."""
        return self.resolved.dynamics.B_next

    @property
    def c(self) -> np.ndarray:
        r"""Affine terms :math:`c^s_k + E^s_k w^s`, (S, N, nx)."""
        return self.resolved.dynamics.c

    def affine_terms(self, w_vertices: Any = None) -> np.ndarray:
        r"""Per-scenario offsets :math:`c^s_k + E^s_k w^s_k`, shape (S, N, nx).

        ``w_vertices`` (n_w, nw) replaces the disturbance set's vertices (same count and
        order), as used by online disturbance-bound updates.

        Parameters
        ----------
        w_vertices : array_like (n_w, nw), optional
            Disturbance vertices replacing the set's (same count and order).
        """
        return self.resolved.dynamics.affine_terms(w_vertices)

    @functools.cached_property
    def structure_key(self) -> tuple:
        """Everything that fixes the tree QP's pattern and its reused values.

        Two problems with equal keys differ at most in the system matrices, the affine and
        disturbance offsets and the *values* of bounds whose finiteness is the same — so
        :func:`~msmpc.qp.assemble` with ``like=`` rewrites only those values.
        """
        return _structure_key(self)

    # Resolved data ------------------------------------------------------------------------
    @property
    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(u_min, u_max)``, each of shape (n_controls, nu) (per stage)."""
        return self.resolved.u_min, self.resolved.u_max

    @property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x_min, x_max)``, each of shape (S, N, nx), for stages 1..N."""
        return self.resolved.x_min, self.resolved.x_max

    @property
    def terminal_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(terminal_x_min, terminal_x_max)``, each of shape (S, nx)."""
        return self.resolved.terminal_x_min, self.resolved.terminal_x_max

    @property
    def rate_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(du_min, du_max)``, each of shape (nu,) (±inf where unbounded)."""
        return self.resolved.du_min, self.resolved.du_max

    @property
    def has_rate_bounds(self) -> bool:
        """Whether any input-rate limit is finite."""
        lo, up = self.rate_bounds
        return bool(np.any(np.isfinite(lo)) or np.any(np.isfinite(up)))

    @property
    def linear_constraints(self) -> tuple[LinearConstraint, ...]:
        """The general constraints, as a tuple."""
        return self.resolved.constraints

    @property
    def terminal_sets(self) -> tuple[Polytope, ...]:
        """One terminal polytope per scenario (empty tuple without terminal sets)."""
        return self.resolved.terminal_sets

    @property
    def held_controls(self) -> np.ndarray:
        """Boolean (n_controls,): ``True`` where :math:`u_k = u_{k-1}` (move blocking)."""
        return self.resolved.hold

    @property
    def is_soft(self) -> bool:
        """Whether any constraint is softened."""
        return bool(
            self.soft_state or self.soft_terminal or any(c.soft for c in self.linear_constraints)
        )

    def with_options(self, **changes: Any) -> MultiStageProblem:
        """Return a copy with some constructor arguments changed (validated again).

        Parameters
        ----------
        **changes
            Constructor arguments and their new values (unknown names raise).
        """
        return replace(self, **changes)

    def with_systems(self, systems: Any) -> MultiStageProblem:
        """Return a copy with other systems of the same sizes; only the dynamics are resolved.

        ``systems`` must have the count, ``nx``, ``nu`` and ``nw`` of the problem's and the
        same kind of hold (a trapezoidal ``B_next`` or not): then nothing but the
        per-scenario arrays ``A, B, B_next, c`` can change, and the rest of the validated
        problem is shared (the per-step path of successive linearisation).  Anything else
        goes through :meth:`with_options`.

        Parameters
        ----------
        systems : sequence of DiscreteSystem
            The new systems, of the problem's count and sizes.
        """
        seqs = stage_sequences(systems, self.horizon)
        if len(seqs) != len(self.systems):
            return self.with_options(systems=systems)
        stacked = A_sys, B_sys, Bn_sys, _, E_sys = stack_systems(seqs, self.horizon)
        if A_sys.shape[2] != self.nx or B_sys.shape[3] != self.nu or E_sys.shape[3] != self.nw:
            return self.with_options(systems=systems)
        if bool(np.any(Bn_sys)) != (self.n_controls == self.horizon + 1):
            return self.with_options(systems=systems)
        new = copy.copy(self)
        object.__setattr__(new, "systems", systems)
        w_vert = disturbance_vertices(self.disturbance, self.nw)
        dynamics = resolve_dynamics(self.tree, self.horizon, stacked, w_vert)
        object.__setattr__(new, "resolved", replace(self.resolved, dynamics=dynamics))
        return new

    def scenario(self, s: int) -> MultiStageProblem:
        """Return the single-scenario problem of scenario ``s`` (weight 1).

        Parameters
        ----------
        s : int
            The scenario, in [0, S).
        """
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
        """Per-stage systems of scenario ``s`` (its disturbance vertex folded into c).

        Parameters
        ----------
        s : int
            The scenario, in [0, S).
        """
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

        Parameters
        ----------
        start : int
            The first stage of the tail, in [0, N).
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
        changes = _tail_changes(self, start)
        if self.branching == "delayed":
            return self._sliced(start, changes)
        return replace(self, **changes)

    def _sliced(self, start: int, changes: dict[str, Any]) -> MultiStageProblem:
        """Build the tail problem of a delayed tree from the validated arrays (no re-validation).

        The result equals ``replace(self, **changes)`` (tested attribute by attribute) at a
        fraction of the cost — a shrinking-horizon MPC builds one tail problem per stage.
        """
        new = object.__new__(MultiStageProblem)
        for f in self.__dataclass_fields__.values():
            if f.init:
                object.__setattr__(new, f.name, changes.get(f.name, getattr(self, f.name)))
        object.__setattr__(new, "resolved", delayed_tail(self.resolved, new, start))
        object.__setattr__(new, "horizon", new.resolved.horizon)
        return new


def _schedules(p: MultiStageProblem) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Return the problem's references as per-stage schedules (validated, read-only)."""
    N = p.horizon
    return schedule("x_ref", p.x_ref, N + 1, p.nx), schedule("u_ref", p.u_ref, N, p.nu)


def _tail_changes(p: MultiStageProblem, start: int) -> dict[str, Any]:
    """Return the fields that differ in the tail problem over stages ``start..N-1``."""
    N = p.horizon
    rh = p.robust_horizon
    if isinstance(rh, (int, np.integer)) and not isinstance(rh, bool):
        rh = min(int(rh), N - start)
    systems = [
        item if isinstance(item, DiscreteSystem) else list(item)[start:] for item in p.systems
    ]
    changes: dict[str, Any] = dict(systems=systems, horizon=N - start, robust_horizon=rh)
    for name in ("u_min", "u_max"):
        val = getattr(p, name)
        if val is not None and np.ndim(val) == 2:
            changes[name] = np.asarray(val)[start:]
    for name in ("x_min", "x_max"):
        val = getattr(p, name)
        if val is not None and np.ndim(val) >= 2:
            changes[name] = p.state_bounds[0 if name == "x_min" else 1][:, start:]
    for name, ref in zip(("x_ref", "u_ref"), p.references, strict=True):
        if ref is not None:
            changes[name] = ref[start:]
    if p.control_horizon is not None:
        changes["control_horizon"] = max(1, p.control_horizon - start)
    if p.move_blocking is not None:
        changes["move_blocking"] = None
        changes["control_horizon"] = None
    changes["constraints"] = tuple(shift_constraint(c, start, N) for c in p.linear_constraints)
    changes["constraints"] = tuple(c for c in changes["constraints"] if c is not None)
    if p.weights is not None and p.branching == "stagewise" and rh != p.robust_horizon:
        changes["weights"] = None
    return changes


def _structure_key(p: MultiStageProblem) -> tuple:
    """Return :meth:`MultiStageProblem.structure_key` (module-level: the class stays short)."""

    def arr(a):
        return None if a is None else (np.shape(a), np.asarray(a).tobytes())

    def cost(c):
        fields = ("Q", "R", "q", "r", "S", "R_delta", "C", "D", "Q_y", "q_y")
        return None if c is None else tuple(arr(getattr(c, f)) for f in fields)

    def con(c):
        return (arr(c.F), arr(c.G), arr(c.lower), arr(c.upper), arr(c.stages),
                arr(c.scenarios), bool(c.soft), c.name)  # fmt: skip

    finite = [np.isfinite(a).tobytes() for a in (*p.input_bounds, *p.state_bounds,
                                                 *p.terminal_bounds)]  # fmt: skip
    return (
        p.n_scenarios, p.horizon, p.nx, p.nu, p.nw, p.n_controls,
        p.branching, p.tree.shared_stages, p.robust_horizon == "full",
        p.objective, bool(p.soft_state), bool(p.soft_terminal),
        float(p.soft_penalty), p.tree.weights.tobytes(),
        cost(p.stage_cost), cost(p.terminal_cost), *finite,
        arr(p.resolved.du_min), arr(p.resolved.du_max), p.held_controls.tobytes(),
        tuple(con(c) for c in p.linear_constraints),
        tuple((arr(t.H), arr(t.h)) for t in p.terminal_sets),
    )  # fmt: skip
