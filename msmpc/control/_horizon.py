"""What a controller keeps per horizon length: one :class:`Horizon` record per (N, soft).

A receding controller has one horizon length, a shrinking one up to N; each has a hard and,
after a softened step, a soft variant.  Its record holds the tail problem, the assembled
tree QP, the backend chosen for it, the reduced PIQP workspace and the condensed path's
affine maps and kernels — built on first use, kept until the systems change.
:class:`LastStep` is what a controller remembers of its last step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..problem.multistage import MultiStageProblem
from ..qp.assembly import TreeQP, assemble
from ..qp.certificate import certify
from ..qp.condensed import condenses_positive_definite
from ..qp.reduced import ReducedQP, reduce_qp
from ..solvers.auto import prefers_condensed, prefers_reduced, prefers_tree, reduction_pays
from ..solvers.daqp_backend import DAQPWorkspace
from ..solvers.piqp_backend import PIQPWorkspace
from ..solvers.reduced_piqp import ReducedWorkspace
from ..solvers.registry import AUTO
from ..solvers.tree_ipm import TreeWorkspace
from . import shared_structure

__all__ = [
    "UNREDUCED",
    "Horizon",
    "HorizonCache",
    "LastStep",
    "choose_path",
    "qp_entries",
    "reduced_solution",
    "tree_solution",
]

#: Marker of a reduction not looked up yet in the shared structure.
UNREDUCED = object()


@dataclass(eq=False)
class Horizon:
    """One horizon length (and softness) of a controller.

    ``reduction`` is ``(ids of P, A, G; that QP; ReducedWorkspace or None)`` — the QP keeps
    its matrices, so their ids stay theirs; ``affine`` maps "has ``u_prev``" to the
    condensed path's :class:`~msmpc.solvers.AffineData`, ``kernels`` to its x-only
    :class:`~msmpc.solvers.AffineKernel`; ``data_kernels`` are keyed by ("has ``u_prev``",
    the data's signature).
    """

    problem: MultiStageProblem
    qp: TreeQP
    path: str | None = None
    reduction: tuple | None = None
    affine: dict[bool, Any] = field(default_factory=dict)
    kernels: dict[bool, Any] = field(default_factory=dict)
    data_kernels: dict[tuple, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class LastStep:
    """A controller's last step on the general path: its QP, answer and data.

    ``b`` is None when the answer carries its own right-hand side (the condensed path's);
    ``data`` is the step's :class:`~msmpc.qp.StepData` when the step wrote it into the QP,
    ``online`` the keyword data it was given, ``fallback`` whether it was softened
    (``on_infeasible="soften"``), ``certified`` False for a trial's answer the backend
    called optimal and the certificate has not judged (:meth:`MPC.trial_step`).
    """

    problem: MultiStageProblem
    qp: TreeQP
    b: Any
    solution: Any
    data: Any
    path: str
    x: Any
    online: dict
    fallback: bool = False
    certified: bool = True


def qp_entries(qp: TreeQP) -> int:
    """Matrix and vector entries of ``qp`` (its size in :mod:`msmpc.control.shared_structure`)."""
    return qp.P.nnz + qp.A.nnz + qp.G.nnz + 4 * qp.n_variables


def choose_path(solver: str, candidates: tuple[str, ...], qp: TreeQP, daqp: Any,
                tree: bool = True) -> str:  # fmt: skip
    """Return the backend of one horizon: fixed, or chosen by ``auto``'s rule.

    ``tree``: whether ``auto`` may take the tree interior point (the horizon's matrices stay
    the problem's own, so its node form is built once).

    ``daqp`` is a callable returning the controller's :class:`DAQPWorkspace` (created on
    first use): ``auto`` takes the condensed path only when its Hessian is positive definite,
    else the tree interior point when :func:`~msmpc.solvers.auto.prefers_tree`, else PIQP.
    """
    if solver not in (AUTO, "daqp"):
        return solver
    if candidates == ("piqp",):
        return "piqp"
    if solver == "daqp" or prefers_condensed(qp):
        ws: DAQPWorkspace = daqp()
        if solver == "daqp" or condenses_positive_definite(qp, ws.condensed):
            return "daqp"
    return "tree" if tree and prefers_tree(qp) else "piqp"


def _reduction(qp: TreeQP) -> ReducedQP | None:
    """Return ``qp`` reduced, if the rule of :mod:`msmpc.solvers.auto` says it pays."""
    if not prefers_reduced(qp):
        return None
    reduced = reduce_qp(qp)
    return reduced if reduction_pays(qp, reduced) else None


def _reduced_workspace(shared: Any, key: tuple, qp: TreeQP, ws: PIQPWorkspace) -> Any:
    """Set PIQP up on ``qp`` reduced (None: not reduced); the reduction shared if it can.

    Only the reduction of the shared QP itself is shared: a stepped QP's vector pattern
    (hence its reduction) depends on its data.
    """
    mine = shared is not None and shared_structure.lookup(shared, key, (None, None))[1] is qp
    rkey = ("reduced", *key)
    reduced = shared_structure.lookup(shared, rkey, UNREDUCED) if mine else UNREDUCED
    if reduced is UNREDUCED:
        reduced = _reduction(qp)
        if mine:
            size = 0 if reduced is None else reduced.Z_s.size + reduced.P.nnz + reduced.A.nnz
            shared_structure.remember(shared, rkey, reduced, size)
    return None if reduced is None else ReducedWorkspace(reduced, ws.settings)


def reduced_solution(h: Horizon, key: tuple, qp: TreeQP, b: Any, ws: PIQPWorkspace,
                     shared: Any, tol: float) -> Any:  # fmt: skip
    """Solve ``auto``'s PIQP step on the reduced QP; None: the full sparse QP decides.

    Only an answer certified optimal on the tree QP is returned; any other outcome
    (another status, a certificate that fails, a QP whose vectors observe an eliminated
    state) is left to the full sparse QP, which gives every verdict.
    """
    ids = (id(qp.P), id(qp.A), id(qp.G))
    if h.reduction is None or h.reduction[0] != ids:
        h.reduction = (ids, qp, _reduced_workspace(shared, key, qp, ws))
    red = h.reduction[2]
    if red is None or not red.reduced.applies_to(qp):
        return None
    sol = red.solve(qp, b)
    if sol.status != "optimal":
        return None
    sol = certify(qp, b, sol, tol)
    return sol if sol.status == "optimal" else None


def tree_solution(workspaces: dict, key: tuple, qp: TreeQP, b: Any, options: dict,
                  tol: float) -> Any:  # fmt: skip
    """Solve one horizon's QP by the tree interior point (one workspace per key), certified.

    A converged answer the certificate rejects is solved once more to tighter tolerances
    (a constraint left undecided within the default gap); the caller hands anything but a
    certified optimum to PIQP, which gives every verdict.
    """
    ws = workspaces.get(key)
    if ws is None:
        ws = workspaces[key] = TreeWorkspace(**options)
    sol = certify(qp, b, ws.solve(qp, b), tol)
    if sol.status == "inaccurate":
        sol = certify(qp, b, ws.solve(qp, b, tighter=True), tol)
    return sol


class HorizonCache:
    """A controller's :class:`Horizon` records, keyed (remaining horizon, soft).

    A record's QP is assembled on first use — or taken from
    :mod:`msmpc.control.shared_structure` when an equal problem assembled it — and after
    :meth:`update_systems` re-assembled with the new matrices on the old pattern
    (``like=``), keeping the backend chosen for it.
    """

    def __init__(self, problem, mode: str, solver: str, candidates: tuple, workspaces: dict,
                 daqp: Any) -> None:  # fmt: skip
        self.problem, self.mode, self.solver = problem, mode, solver
        self.candidates, self.workspaces, self.daqp = candidates, workspaces, daqp
        self.records: dict[tuple[int, bool], Horizon] = {}
        self._previous: dict[tuple[int, bool], tuple[TreeQP, str | None]] = {}
        self._fixed = True  # the problem's own matrices (no update_systems yet)
        self._store: Any = True  # shared structure: True until looked up

    def get(self, remaining: int, soft: bool) -> Horizon:
        """Return the record of one horizon length (assembled, or shared, on first use)."""
        key = (remaining, soft)
        h = self.records.get(key)
        if h is not None:
            return h
        ws = self.workspaces.get(key)
        like, path = self._previous.get(key, (None, None))
        like = like or (ws.last_qp if ws is not None else None)
        shared = self.structure_key() if like is None else None
        hit = shared_structure.lookup(shared, key) if shared is not None else None
        if hit is None:
            prob = self.problem
            if self.mode == "shrinking":
                prob = prob.shrink(prob.horizon - remaining)
            if soft:
                prob = prob.with_options(soft_state=True, soft_terminal=True)
            hit = (prob, assemble(prob, like=like))
            if shared is not None:
                shared_structure.remember(shared, key, hit, qp_entries(hit[1]))
        h = self.records[key] = Horizon(*hit)
        h.path = path or choose_path(self.solver, self.candidates, h.qp, self.daqp, self._fixed)
        return h

    def structure_key(self) -> Any:
        """Return the problem's key of :mod:`msmpc.control.shared_structure` (None: not shared)."""
        if self._store is True:
            self._store = shared_structure.problem_key(self.problem, self.mode)
        return self._store

    def update_systems(self, problem) -> None:
        """Forget the records of the old systems (their QPs stay patterns for the new).

        New matrices at every step would build a node form at every step: ``auto``'s
        horizons leave the tree interior point for PIQP from here on.
        """
        self.problem = problem
        self._store = None  # re-linearised matrices: this controller's own from now on
        self._fixed = False
        auto_tree = self.solver == AUTO
        self._previous.update({key: (h.qp, "piqp" if auto_tree and h.path == "tree" else h.path)
                               for key, h in self.records.items()})  # fmt: skip
        self.records.clear()
