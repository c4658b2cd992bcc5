r"""``solver="auto"``: condensed DAQP for small QPs, sparse PIQP for the rest.

The condensed QP (:mod:`msmpc.qp.condensed`) has :math:`n_w` variables (the independent inputs
after non-anticipativity and blocking, the slacks, the epigraph) and :math:`m` rows (the
inequality rows and the bounded state entries).  A dual active-set step on it costs
:math:`O(n_w (n_w + m))` dense work, and each solve writes :math:`O(n_w (n_w + m))` data;
a sparse interior-point step costs the factorisation of a banded KKT system, linear in the
horizon.  The rule picks the condensed path when

* ``daqp`` is installed, the QP is well scaled (:func:`~msmpc.qp.is_well_scaled`
  with the cost judged against :data:`COST_LIMIT`: DAQP's primal tolerance is absolute) and
* :math:`n_w (n_w + m) \le` :data:`DENSE_WORK_LIMIT` and :math:`n_w \le`
  :data:`MAX_CONDENSED_VARIABLES`, and
* the condensed Hessian is positive definite — soft constraints' slacks, an epigraph
  variable or a cost of rank below :math:`n_w` (fewer nonzero diagonal entries of
  :math:`P` than condensed inputs, e.g. a terminal-only cost) make it singular and are sent
  to PIQP before condensing; the rest is checked by a Cholesky factorisation after it.

The limits are calibrated on this machine by ``benchmarks/small_problems.py --table rule``,
which times both paths on a sweep of horizons and scenario counts and reports where the
condensed path stops winning.

A tree QP that goes to PIQP is solved *reduced* (:mod:`msmpc.qp.reduced`: the states that enter
no cost, bound or row eliminated) when at most half of its states are observed
(:func:`prefers_reduced`, counted without building anything) and the reduced matrices have
no more nonzeros than the tree QP's (:func:`reduction_pays`) — the paper's terminal-only
problems (4 of 396 states observed per scenario) are the case it is for; a problem with a
stage cost on every state is never reduced.  Only ``solver="auto"`` reduces, and only a
QP that needs no equilibration; ``solver="piqp"`` solves the tree QP as assembled.

A tree QP that would go to PIQP goes to the tree interior point instead (``solver="tree"``,
:mod:`msmpc.solvers.tree_ipm`) when :func:`prefers_tree`: the numba kernels are installed,
the QP has at least :data:`TREE_MIN_VARIABLES` variables, its tree is wide — at least 24
scenarios with 4 states or more, at least 64 with fewer (:data:`TREE_MIN_SCENARIOS`) — and
at least a tenth of its states are observed (:data:`TREE_MIN_OBSERVED_FRACTION`) or it
has at least :data:`TREE_MIN_SCENARIOS_REDUCED` scenarios (the paper's terminal-only
problems, about 1 % observed, stay on the reduced path below).  Only a controller whose
matrices stay fixed takes it (``MPC``: one node form per horizon length, built on first
use); a one-shot solve and successive linearisation (new matrices at every step) keep
PIQP, since building the node form, its layout and the multiplier map costs about as much
as PIQP's whole solve (the tree's first certified solve 0.11 s against PIQP's 83 ms at 81
scenarios, ``--table scaling``).

The kernels sweep the nodes of a stage side by side, so their advantage grows with the
tree's width and the nodes' size; measured by ``benchmarks/tree_solver.py`` (``--table
scaling`` and ``--table rule``): do-mpc's rotating masses (8 states) 1.1× PIQP at 9
scenarios, 2.4× at 27, 3.4× at 81, 4.4× at 243 (one certified solve; the warm
81-scenario loop's median step 5.1–5.4×); the paper's plant (2 states) with a stage
cost 0.8× at 30 scenarios and 1.4× at 64, terminal-only against the reduced path 0.8× at
144 and 2× at 256; a single chain of 200 stages 0.3×.  Anything the tree does not certify
is solved by PIQP, which gives every verdict.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import UnknownOptionError, ValidationError
from ..qp.assembly import TreeQP
from ..qp.condensed import condensed_size
from .daqp_backend import DAQPWorkspace, daqp_available
from .piqp_backend import PIQPWorkspace

__all__ = [
    "COST_LIMIT",
    "DENSE_WORK_LIMIT",
    "MAX_CONDENSED_VARIABLES",
    "MAX_OBSERVED_FRACTION",
    "TREE_MIN_OBSERVED_FRACTION",
    "TREE_MIN_SCENARIOS",
    "TREE_MIN_SCENARIOS_REDUCED",
    "TREE_MIN_VARIABLES",
    "auto_backend",
    "condensed_size",
    "native_candidates",
    "prefers_condensed",
    "prefers_reduced",
    "prefers_tree",
    "reduction_pays",
]

#: Largest :math:`n_w (n_w + m)` routed to the condensed path (see the module docstring).
#: Measured here: strictly convex trees are faster condensed at every size swept, up to
#: ``n_w (n_w + m) = 2e6`` (spring–mass N = 1000: 2.2 ms against PIQP's 3.3 ms per step);
#: the limit keeps a margin of 2, since a cold first step's active-set changes cost
#: :math:`O(n_w^2)` each and their number grows with the horizon.
DENSE_WORK_LIMIT = 1_000_000

#: Largest cost factor (``1 / max |P|``) of a QP routed to the condensed path: DAQP is
#: indifferent to the cost's scale up to its dual tolerance (1e-12), unlike PIQP's
#: absolute 1e-8 — probability weights of 27 scenarios are fine, a cost of 1e-8 is not.
COST_LIMIT = 2.0**20

#: Largest number of condensed variables routed to the condensed path.
MAX_CONDENSED_VARIABLES = 1_000

#: Largest fraction of observed states (in a cost, bound or row) of a QP solved reduced.
MAX_OBSERVED_FRACTION = 0.5

#: Fewest scenarios of a QP ``auto`` solves by the tree interior point, as ``(states at
#: least, scenarios at least)`` pairs, the first that applies (module docstring).
TREE_MIN_SCENARIOS = ((4, 24), (0, 64))

#: Fewest variables of a QP ``auto`` solves by the tree interior point.
TREE_MIN_VARIABLES = 2000

#: Smallest fraction of observed states of a QP ``auto`` solves by the tree interior point
#: whatever its width: below it the reduced QP (:mod:`msmpc.qp.reduced`) is the smaller one...
TREE_MIN_OBSERVED_FRACTION = 0.1

#: ...up to this many scenarios (the paper's terminal-only trees: the reduced path 1.2× the
#: tree at 144 scenarios, the tree 2× the reduced path at 256).
TREE_MIN_SCENARIOS_REDUCED = 256


def prefers_condensed(qp: TreeQP) -> bool:
    """Apply the size and structure part of the rule (before the Hessian check)."""
    from ..qp.equilibration import is_well_scaled

    n_w, m = condensed_size(qp)
    if n_w > MAX_CONDENSED_VARIABLES or n_w * (n_w + m) > DENSE_WORK_LIMIT:
        return False
    if qp.index.slack.size or qp.index.epigraph is not None:
        return False  # a singular Hessian: no need to condense to know
    # rank(T' P T) <= rank(P) <= the number of nonzero diagonal entries of the PSD matrix P:
    # fewer than n_w (a terminal-only cost, like the paper's) is singular without condensing
    if np.count_nonzero(qp.P.diagonal()) < n_w:
        return False
    return daqp_available() and is_well_scaled(qp, cost_limit=COST_LIMIT)


def prefers_reduced(qp: TreeQP) -> bool:
    """Whether at most :data:`MAX_OBSERVED_FRACTION` of ``qp``'s states are observed."""
    from ..qp.reduced import observed_states

    n_states = qp.index.x.size
    return n_states > 0 and observed_states(qp).size <= MAX_OBSERVED_FRACTION * n_states


def reduction_pays(qp: TreeQP, reduced) -> bool:
    """Whether the reduced QP has no more nonzeros than ``qp`` (``P`` upper, ``A``, ``G``)."""
    from ..qp._csc import upper_entries

    full = upper_entries(qp.P) + qp.A.nnz + qp.G.nnz
    return reduced.nnz <= full


def prefers_tree(qp: TreeQP) -> bool:
    """Whether ``auto``'s sparse path takes the tree interior point (module docstring)."""
    from ..qp.reduced import observed_states
    from .registry import is_native

    if not isinstance(qp, TreeQP):
        raise ValidationError(f"qp must be a TreeQP (msmpc.qp.assemble), got {type(qp).__name__}")
    S, _, nx = qp.index.x.shape
    wide = next(S >= least for states, least in TREE_MIN_SCENARIOS if nx >= states)
    if not wide or qp.n_variables < TREE_MIN_VARIABLES or not is_native("tree"):
        return False
    if observed_states(qp).size >= TREE_MIN_OBSERVED_FRACTION * qp.index.x.size:
        return True
    return S >= TREE_MIN_SCENARIOS_REDUCED  # the reduced QP's dense rows grow with S


def auto_backend(qp: TreeQP, tree: bool = False) -> str:
    """Return the backend ``solver="auto"`` gives one QP: ``"daqp"``, ``"tree"`` or ``"piqp"``.

    The condensed path when :func:`prefers_condensed` and the condensed Hessian is positive
    definite (a unique minimiser DAQP's active set finds exactly); else the tree interior
    point when ``tree`` (its node form will be reused: a controller's fixed matrices) and
    :func:`prefers_tree`; else the sparse path.
    """
    if prefers_condensed(qp):
        from ..qp.condensed import condenses_positive_definite

        if condenses_positive_definite(qp):
            return "daqp"
    return "tree" if tree and prefers_tree(qp) else "piqp"


def native_candidates(solver: str, options: dict[str, Any]) -> tuple[str, ...]:
    """Native backends ``solver`` may use, given the names of ``options`` (validated here)."""
    if solver == "tree":
        from .tree_ipm import TreeWorkspace

        TreeWorkspace(**options)  # names and values checked now
        return (solver,)
    if solver not in ("auto", "piqp", "daqp"):
        return (solver,)
    names = {"piqp": _piqp_setting_names(), "daqp": _daqp_setting_names()}
    wanted = ("piqp", "daqp") if solver == "auto" else (solver,)
    fits = tuple(b for b in wanted if (of_b := names[b]) is not None and set(options) <= of_b)
    if solver == "auto" and names["daqp"] is None:
        fits = tuple(b for b in fits if b != "daqp")
    if not fits:
        known = {b: sorted(names[b] or ()) for b in wanted}
        unknown = sorted(set(options) - set().union(*(names[b] or set() for b in wanted)))
        raise UnknownOptionError(
            f"solver_options {unknown or sorted(options)} are not settings of "
            f"{' or '.join(wanted)}; known settings: {known}"
        )
    if solver == "daqp" or fits == ("daqp",):
        DAQPWorkspace(**options)  # types checked at the first solve
    if "piqp" in fits and options and len(fits) == 1:
        PIQPWorkspace(**options)  # validate the values' types now
    return fits


def _piqp_setting_names() -> set[str]:
    import piqp

    return {a for a in dir(piqp.SparseSolver().settings) if not a.startswith("_")}


def _daqp_setting_names() -> set[str] | None:
    if not daqp_available():
        return None
    import daqp

    return set(daqp.Model().settings)
