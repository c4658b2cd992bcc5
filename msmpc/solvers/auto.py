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

``auto`` does not take the tree interior point (``solver="tree"``): measured by
``benchmarks/tree_solver.py``, it is at parity with PIQP (0.8–1.1× on stagewise trees of
9–243 scenarios) and slower than the reduced path on terminal-only trees, so no size rule
would pick it yet.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import UnknownOptionError
from ..qp.assembly import TreeQP
from ..qp.condensed import condensed_size
from .daqp_backend import DAQPWorkspace, daqp_available
from .piqp_backend import PIQPWorkspace

__all__ = [
    "COST_LIMIT",
    "DENSE_WORK_LIMIT",
    "MAX_CONDENSED_VARIABLES",
    "MAX_OBSERVED_FRACTION",
    "auto_backend",
    "condensed_size",
    "native_candidates",
    "prefers_condensed",
    "prefers_reduced",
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
    import scipy.sparse as sp

    full = sp.triu(qp.P).nnz + qp.A.nnz + qp.G.nnz
    return reduced.nnz <= full


def auto_backend(qp: TreeQP) -> str:
    """Return the backend ``solver="auto"`` gives one QP: ``"daqp"`` or ``"piqp"``.

    The condensed path when :func:`prefers_condensed` and the condensed Hessian is positive
    definite (a unique minimiser DAQP's active set finds exactly); the sparse path otherwise.
    """
    if not prefers_condensed(qp):
        return "piqp"
    from ..qp.condensed import condense_qp

    return "daqp" if condense_qp(qp).positive_definite else "piqp"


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
