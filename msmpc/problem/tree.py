r"""Scenario trees: which scenarios must share a control at each stage.

In the scenario formulation every scenario :math:`s` carries its own states
:math:`x^s_k` and controls :math:`u^s_k`.  A tree node at stage :math:`k` is a set of
scenarios that are indistinguishable when :math:`u_k` is chosen; non-anticipativity then
requires :math:`u^s_k = u^{s'}_k` for every pair in the node, and nothing else.

Two branchings are provided.

``"delayed"`` (the paper's multi-stage control, Eq. 2)
    One root chain of ``robust_horizon`` shared nodes, then one branch per scenario.  Each
    scenario keeps one realisation (its own system) over the whole horizon.  ``None`` or 0
    gives OLMC (no sharing), ``"full"`` gives OLSC (all controls shared).

``"stagewise"`` (Lucia et al. / do-mpc)
    Branch into ``b`` realisations at every stage below the robust horizon, so there are
    :math:`S = b^r` scenarios; parameters may switch between stages, and after stage
    :math:`r-1` each scenario keeps its last realisation.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .._validation import as_array, check_choice, keywords_checked, positive_int
from ..errors import ValidationError

if TYPE_CHECKING:  # networkx is imported when a graph is first asked for
    import networkx as nx

__all__ = ["BRANCHINGS", "RobustHorizon", "ScenarioTree"]

BRANCHINGS = ("delayed", "stagewise")
#: Largest number of scenario-stages a tree may hold (guard against impossible sizes).
MAX_TREE_ENTRIES = 500_000_000
RobustHorizon = int | Literal["full"] | None


def normalize_robust_horizon(robust_horizon: Any, horizon: int) -> int:
    """Map ``None``/int/``"full"`` to a number of shared stages in ``[0, horizon]``."""
    if robust_horizon is None:
        return 0
    if isinstance(robust_horizon, str):
        if robust_horizon != "full":
            raise ValidationError(
                f"robust_horizon must be None, an integer in [0, horizon] or 'full', "
                f"got {robust_horizon!r}"
            )
        return horizon
    if isinstance(robust_horizon, bool) or not isinstance(robust_horizon, (int, np.integer)):
        raise ValidationError(
            f"robust_horizon must be None, an integer in [0, horizon] or 'full', "
            f"got {robust_horizon!r}"
        )
    if not 0 <= robust_horizon <= horizon:
        raise ValidationError(
            f"robust_horizon must lie in [0, horizon={horizon}], got {robust_horizon}"
        )
    return int(robust_horizon)


@keywords_checked
@dataclass(frozen=True, eq=False)
class ScenarioTree:
    r"""A scenario tree over ``horizon`` stages.

    Parameters
    ----------
    n_scenarios : int
        Number of scenarios S (for ``"stagewise"`` this must be :math:`b^r` for an integer
        branching factor b; see :meth:`stagewise`).
    horizon : int
        Number of stages N >= 1.
    robust_horizon : None, int or "full"
        Number of leading stages whose control is shared (``None`` → no sharing, OLMC;
        ``"full"`` → every control shared, OLSC).
    branching : {"delayed", "stagewise"}
    weights : array_like, shape (S,), optional
        Scenario probabilities (non-negative, summing to 1).  Default: 1/S each.

    Attributes
    ----------
    graph : networkx.DiGraph
        Nodes ``(stage, index)`` for stages 0..N with data ``stage``, ``scenarios`` (tuple of
        scenario indices) and ``probability``; edges run from a node to its children.
    realization : ndarray of int, shape (S, N)
        Which realisation (index into the list of systems) scenario s uses in the transition
        from stage k to k+1.  ``"delayed"``: ``realization[s, k] = s``.
    n_realizations : int
        Number of distinct realisations (systems) the scenarios draw from.
    shared_stages : int
        The robust horizon as a number of stages in ``[0, N]``.
    """

    n_scenarios: int
    horizon: int
    robust_horizon: RobustHorizon = None
    branching: str = "delayed"
    weights: np.ndarray | None = None
    realization: np.ndarray = field(init=False, repr=False)
    n_realizations: int = field(init=False)
    shared_stages: int = field(init=False)

    def __post_init__(self) -> None:
        S = positive_int("n_scenarios", self.n_scenarios)
        N = positive_int("horizon", self.horizon)
        if S * (N + 1) > MAX_TREE_ENTRIES:
            raise ValidationError(
                f"a tree of {S} scenarios x {N + 1} stages ({S * (N + 1)} scenario-stages) "
                f"exceeds msmpc.problem.tree.MAX_TREE_ENTRIES = {MAX_TREE_ENTRIES}; it cannot fit "
                "in memory"
            )
        check_choice("branching", self.branching, BRANCHINGS)
        r = normalize_robust_horizon(self.robust_horizon, N)
        if self.weights is None:
            w = np.full(S, 1.0 / S)
        else:
            w = as_array("weights", self.weights).ravel()
            if w.shape != (S,):
                raise ValidationError(f"weights must have shape ({S},), got {w.shape}")
            if not np.all(np.isfinite(w)) or np.any(w < 0) or abs(w.sum() - 1.0) > 1e-9:
                raise ValidationError(
                    f"weights must be finite, >= 0 and sum to 1, got sum {w.sum()!r}"
                )
        w.setflags(write=False)
        if self.branching == "delayed":
            b = S
            realization = np.repeat(np.arange(S)[:, None], N, axis=1)
            shared, alone = (tuple(range(S)),), tuple((s,) for s in range(S))
            full = self.robust_horizon == "full"
            # r counts the shared controls u_0..u_{r-1}; only "full" also ties u_N
            groups = [shared if (k < r or full) else alone for k in range(N + 1)]
        else:
            if r < 1:
                raise ValidationError(
                    "branching='stagewise' needs robust_horizon >= 1 (it branches at the "
                    f"stages below the robust horizon), got {self.robust_horizon!r}"
                )
            b = round(S ** (1.0 / r))
            if b**r != S:
                raise ValidationError(
                    f"branching='stagewise' with robust_horizon={r} needs n_scenarios = b**{r} "
                    f"for an integer b, got n_scenarios={S}"
                )
            # Scenario s <-> digits (i_0, ..., i_{r-1}) in base b, i_0 most significant.
            digits = np.array(list(itertools.product(range(b), repeat=r)), dtype=int)
            realization = np.concatenate(
                [digits, np.repeat(digits[:, -1:], max(N - r, 0), axis=1)], axis=1
            )[:, :N]
            groups = []
            for k in range(N + 1):
                if k < r or self.robust_horizon == "full":
                    prefix = digits[:, : min(k, r)]
                    keys: dict[tuple[int, ...], list[int]] = {}
                    for s, key in enumerate(map(tuple, prefix)):
                        keys.setdefault(key, []).append(s)
                    groups.append([tuple(v) for v in keys.values()])
                else:
                    groups.append(tuple((s,) for s in range(S)))
        realization.setflags(write=False)
        object.__setattr__(self, "n_scenarios", S)
        object.__setattr__(self, "horizon", N)
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "realization", realization)
        object.__setattr__(self, "n_realizations", b)
        object.__setattr__(self, "shared_stages", r)
        object.__setattr__(self, "_groups", tuple(tuple(g) for g in groups))

    @functools.cached_property
    def graph(self) -> nx.DiGraph:
        """The tree as a :class:`networkx.DiGraph` (built on first access)."""
        return self._build_graph(self._groups, self.weights)  # type: ignore[attr-defined]

    @classmethod
    def stagewise(
        cls, n_branches: int, horizon: int, robust_horizon: int, weights: Any = None
    ) -> ScenarioTree:
        """Lucia / do-mpc tree with ``n_branches ** robust_horizon`` scenarios."""
        b = positive_int("n_branches", n_branches)
        r = normalize_robust_horizon(robust_horizon, positive_int("horizon", horizon))
        return cls(b**r, horizon, robust_horizon=r, branching="stagewise", weights=weights)

    @staticmethod
    def _build_graph(groups: Any, w: np.ndarray) -> nx.DiGraph:
        import networkx

        g = networkx.DiGraph()
        owner: dict[int, tuple[int, int]] = {}
        for k, stage_groups in enumerate(groups):
            new_owner = {}
            for j, scen in enumerate(stage_groups):
                node = (k, j)
                g.add_node(node, stage=k, scenarios=scen, probability=float(w[list(scen)].sum()))
                parents = {owner[s] for s in scen} if k > 0 else set()
                for p in parents:
                    g.add_edge(p, node)
                for s in scen:
                    new_owner[s] = node
            owner = new_owner
        return g

    @functools.cached_property
    def representatives(self) -> np.ndarray:
        """Boolean (N+1, S): scenario s is the first member of its node at stage k."""
        rep = np.zeros((self.horizon + 1, self.n_scenarios), dtype=bool)
        for k, stage_groups in enumerate(self._groups):  # type: ignore[attr-defined]
            if len(stage_groups) == self.n_scenarios:  # every scenario alone
                rep[k] = True
            else:
                rep[k, [g[0] for g in stage_groups]] = True
        rep.setflags(write=False)
        return rep

    def groups(self, stage: int) -> tuple[tuple[int, ...], ...]:
        """Scenario groups that share the control at ``stage`` (0..N).

        Parameters
        ----------
        stage : int
            The stage, in [0, N].
        """
        if not 0 <= stage <= self.horizon:
            raise ValidationError(f"stage must lie in [0, {self.horizon}], got {stage}")
        return self._groups[stage]  # type: ignore[attr-defined]

    def same_structure(self, other: ScenarioTree) -> bool:
        """Whether ``other`` states the same tree, whatever its branching is called.

        Same scenarios, stages, weights, realisations and shared groups at every stage — so
        every problem built on either tree from the same data is the same QP.  A delayed and
        a stagewise tree with one shared stage are: a stagewise tree of robust horizon 1 and
        ``b`` branches is the delayed tree of ``b`` scenarios that share their first control.

        Parameters
        ----------
        other : ScenarioTree
            The tree to compare with.
        """
        if not isinstance(other, ScenarioTree):
            raise ValidationError(
                f"same_structure compares two ScenarioTree objects; other is a "
                f"{type(other).__name__} (pass problem.tree)"
            )
        return (
            self.n_scenarios == other.n_scenarios
            and self.horizon == other.horizon
            and np.array_equal(self.weights, other.weights)
            and np.array_equal(self.realization, other.realization)
            and all(self.groups(k) == other.groups(k) for k in range(self.horizon + 1))
        )

    def shares(self, stage: int, s: int, t: int) -> bool:
        """Whether scenarios ``s`` and ``t`` must share the control at ``stage``.

        Parameters
        ----------
        stage : int
            The stage, in [0, N].
        s, t : int
            Two scenarios.
        """
        return any(s in grp and t in grp for grp in self.groups(stage))

    def nonanticipativity_pairs(self, coupling: str = "chain") -> np.ndarray:
        """Pairs implied by the tree: rows ``(stage, s, t)`` meaning :math:`u^s_k = u^t_k`.

        Parameters
        ----------
        coupling : {"chain", "star"}
            For every node with scenarios ``(s_0, s_1, ..., s_m)``: ``"chain"`` gives
            :math:`u^{s_i}_k = u^{s_{i-1}}_k`, ``"star"`` gives :math:`u^{s_i}_k = u^{s_0}_k`,
            ``i = 1..m`` — either is a minimal set of equalities that states the sharing.

        Notes
        -----
        The chain is what :func:`~msmpc.qp.assemble` uses.  A star gives the
        representative's input a column with one entry per member, which the KKT ordering
        cannot place well: with S = 2048, N = 200 PIQP's set-up then takes minutes instead of
        a second (``benchmarks/scaling.py --coupling``).  One shared variable per node has the
        same dense column (through the dynamics rows) and the same stall.
        """
        if coupling not in ("chain", "star"):
            raise ValidationError(f"coupling must be 'chain' or 'star', got {coupling!r}")
        rows = [
            (k, grp[i], grp[i - 1] if coupling == "chain" else grp[0])
            for k in range(self.horizon + 1)
            for grp in self._groups[k]  # type: ignore[attr-defined]
            for i in range(1, len(grp))
        ]
        return np.array(rows, dtype=int).reshape(-1, 3)

    @property
    def is_decoupled(self) -> bool:
        """True when no control is shared (OLMC): the problem splits per scenario."""
        return self.nonanticipativity_pairs().shape[0] == 0

    def describe(self) -> str:
        """One-line summary: branching, S, N, robust horizon, node count."""
        return (
            f"ScenarioTree({self.branching}, S={self.n_scenarios}, N={self.horizon}, "
            f"robust_horizon={self.shared_stages})"
        )
