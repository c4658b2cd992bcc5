r"""``solver="tree"``: an interior-point method whose Newton steps are Riccati sweeps over the tree.

The tree QP is solved on its node form (:mod:`msmpc.qp.node_form`: each state, input,
slack once, on the tree node where it is decided) by Mehrotra's predictor–corrector method;
each iteration factorises the Newton system by one backward Riccati sweep over the nodes
and solves it twice (predictor, corrector) by a backward and a forward sweep
(``msmpc.solvers._tree_kernels``, compiled by numba): :math:`O(\sum_n n_{v,n}^3)`
work with small dense blocks, where a sparse factorisation of the same KKT system
(PIQP's) pays for pivoting and fill of a system with :math:`S N (n_x + n_u)` columns.
The sweeps run on a batched layout (``msmpc.solvers._tree_layout``): the nodes of one
stage and shape side by side, so every innermost loop runs over a stage's nodes (81 at
once on do-mpc's 81-scenario tree) and compiles to vector instructions.  A controller's
``solver="auto"`` takes this path for wide trees while its matrices stay fixed
(:func:`msmpc.solvers.auto.prefers_tree`).  First use
compiles the kernels (about 50 s once per installation; numba caches them on disk, and
later processes load them in about 0.5 s).

Far from the stopping rule an iteration does not compute its residuals: a step of length
:math:`\alpha` along the Newton direction leaves :math:`1 - \alpha` of each (and of
stationarity :math:`-\alpha\delta\,\Delta v`, the static regularisation's share), to
rounding; within a factor 100 of the rule they are computed, and the rule is tested on
them only.

The start's Newton matrix (every inequality weight 1) depends on the matrices only, so
the first solve on a layout factorises it and later ones reuse its factors; the start's
residuals (at the origin) are written down, not computed.  The certificate of a tree
answer takes the compiled arithmetic (:func:`msmpc.qp.certificate.compiled_applies`:
numba is loaded here).

The answer maps back to the tree QP exactly: the primal point by the node layout, the row
and bound multipliers as they are, the equality multipliers from the stationarity of the
states and input copies (the rule of :mod:`msmpc.qp.condensed`) — a full
:class:`~msmpc.solvers.QPSolution`, certified by :func:`msmpc.qp.certify` like any other.
A problem stated in units far from balanced (states × 1e8, inputs × 1e-8) can meet the
interior point's stopping rule, or miss it, where the certificate does not hold; from the
first such answer on, a workspace solves in the certificate's balanced units
(``msmpc.solvers._node_scaling``: an exact diagonal change of variables of the node form).
A QP the node form cannot hold, an iteration limit or numerical trouble is reported as
``"failed"``; callers hand those to PIQP, so every infeasibility or unboundedness verdict
stays PIQP's checked one.

Settings: ``eps_abs`` (1e-10) and ``eps_rel`` (1e-9) of the residuals (relative to the
sizes of the terms they balance), ``eps_gap`` (1e-14) of every complementarity product
(relative to the product of the dual and primal sizes: each constraint's relative slack or
multiplier then lies near 1e-7, inside the certificate's 1e-6), ``max_iter`` (100) and the static
regularisation ``delta`` (1e-11, relative to the largest Hessian entry) of the Newton matrix.
No warm start: an interior point restarted near the last answer's active set gains a
couple of iterations at best and loses robustness (measured: ``benchmarks/tree_solver.py``).
"""

from __future__ import annotations

import threading
import time
import weakref
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import UnknownOptionError, ValidationError
from ..qp.assembly import TreeQP
from ..qp.certificate import FEASIBILITY_TOL, certify, qp_frame
from ..qp.node_form import NodeForm, NodeQP, node_form, node_form_reason
from ._node_scaling import NodeScaling, node_scaling
from ._tree_layout import TreeLayout, tree_layout
from .solution import FAILED, MAX_ITER, OPTIMAL, QPSolution

__all__ = [
    "MAX_FORMS",
    "TIGHTER",
    "TREE_DEFAULTS",
    "TreeWorkspace",
    "shared_node_form",
    "solve_node_qp",
]

#: Default settings of :class:`TreeWorkspace` (module docstring).
TREE_DEFAULTS: dict[str, Any] = {"eps_abs": 1e-10, "eps_rel": 1e-9, "eps_gap": 1e-14,
                                 "max_iter": 100, "delta": 1e-11}  # fmt: skip

#: Factor of the tolerances of a retry (:meth:`TreeWorkspace.solve` with ``tighter``).
TIGHTER = 1e-2


def _checked_settings(settings: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(settings) - set(TREE_DEFAULTS))
    if unknown:
        raise UnknownOptionError(
            f"solver_options {unknown} are not settings of the tree solver; known settings: "
            f"{sorted(TREE_DEFAULTS)}"
        )
    out = {**TREE_DEFAULTS, **settings}
    for name in ("eps_abs", "eps_rel", "eps_gap", "delta"):
        val = out[name]
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not 0 <= val < 1:
            raise ValidationError(f"tree setting {name} must be a number in [0, 1), got {val!r}")
    it = out["max_iter"]
    if isinstance(it, bool) or not isinstance(it, (int, np.integer)) or it < 1:
        raise ValidationError(f"tree setting max_iter must be an int >= 1, got {it!r}")
    out["max_iter"] = int(it)
    return out


#: Node forms a :class:`TreeWorkspace` keeps, most recently used first: a controller's QP
#: of its first step (no ``u_prev``) and of the later ones (with it) alternate at every
#: reset, so each would otherwise be built anew twice a loop.
MAX_FORMS = 4


@dataclass(eq=False)
class _FormEntry:
    """A kept node form, weak references to its matrices and what was done on it.

    ``checked``: its first answer went through the certificate (:meth:`TreeWorkspace.solve`);
    ``scaling``: its balanced units, once the workspace solves in them.
    """

    form: NodeForm
    refs: tuple[Any, Any, Any]
    checked: bool = False
    scaling: NodeScaling | None = None

    def holds(self, qp: TreeQP, b: np.ndarray) -> bool:
        """Whether this is the node form of ``qp`` (its matrices alive, the same) with ``b``."""
        return _same_matrices(self.refs, qp) and self.form.applies_to(qp, b)


_SHARED: dict[tuple[int, int, int], list[tuple[tuple[Any, Any, Any], NodeForm]]] = {}
_SHARED_LOCK = threading.Lock()


def _forget(key: tuple[int, int, int]) -> None:
    with _SHARED_LOCK:
        _SHARED.pop(key, None)


def shared_node_form(qp: TreeQP, b: np.ndarray) -> NodeForm | None:
    """Return the node form of ``qp`` with ``b``, shared by every workspace of its matrices.

    A node form is read-only once built, so the controllers of one shared QP
    (:mod:`msmpc.control.shared_structure`) and their threads use one: up to
    :data:`MAX_FORMS` per set of matrices, kept while the matrices live (weak references;
    the entry dropped when ``P`` is collected).  None: no tree holds ``qp``.
    """
    if not isinstance(qp, TreeQP):
        raise ValidationError(f"qp must be a TreeQP, got {type(qp).__name__}")
    key = (id(qp.P), id(qp.A), id(qp.G))
    with _SHARED_LOCK:
        kept = list(_SHARED.get(key, ()))
    for refs, kept_form in kept:
        if _same_matrices(refs, qp) and kept_form.applies_to(qp, b):
            return kept_form
    form = node_form(qp, b)
    if form is None:
        return None
    with _SHARED_LOCK:
        if key not in _SHARED:
            weakref.finalize(qp.P, _forget, key)
        _SHARED[key] = [(_matrix_refs(qp), form), *_SHARED.get(key, [])[: MAX_FORMS - 1]]
    return form


def _matrix_refs(qp: TreeQP) -> tuple[Any, Any, Any]:
    """Weak references to ``qp``'s matrices ``P, A, G``."""
    return weakref.ref(qp.P), weakref.ref(qp.A), weakref.ref(qp.G)


def _same_matrices(refs: tuple[Any, Any, Any], qp: TreeQP) -> bool:
    """Whether ``refs`` (:func:`_matrix_refs`) still point at ``qp``'s own matrices."""
    return refs[0]() is qp.P and refs[1]() is qp.A and refs[2]() is qp.G


class TreeWorkspace:
    """The tree interior-point method, its node forms and multiplier maps kept per matrices.

    Up to :data:`MAX_FORMS` node forms are kept (the least recently used dropped first),
    each for as long as its matrices live; a form comes from :func:`shared_node_form`, so
    the workspaces of one set of matrices build it once.

    Parameters
    ----------
    **settings
        ``eps_abs``, ``eps_rel``, ``max_iter``, ``delta`` (module docstring); an unknown
        name raises :class:`~msmpc.errors.UnknownOptionError`.
    """

    def __init__(self, **settings: Any) -> None:
        self.settings = _checked_settings(settings)
        tol = ("eps_abs", "eps_rel", "eps_gap")
        self._tighter = {k: v * TIGHTER if k in tol else v for k, v in self.settings.items()}
        self._forms: list[_FormEntry] = []  # most recently used first
        self._reason: tuple[tuple[int, int, int], str] | None = None
        self._balanced = False  # set by the first answer the certificate rejects
        self.n_setups = 0
        self.n_updates = 0

    @property
    def node_form(self) -> NodeForm | None:
        """The node form of the last QP solved (None before the first solve)."""
        return self._forms[0].form if self._forms else None

    def _entry_for(self, qp: TreeQP, b: np.ndarray) -> _FormEntry | None:
        """Return the kept node form of ``qp`` with ``b``, built (and kept) if none is."""
        for i, entry in enumerate(self._forms):
            if entry.holds(qp, b):
                if i:
                    self._forms.insert(0, self._forms.pop(i))
                self.n_updates += 1
                return entry
        ids = (id(qp.P), id(qp.A), id(qp.G))
        if self._reason is not None and self._reason[0] == ids:
            return None
        form = shared_node_form(qp, b)
        if form is None:
            self._reason = (ids, node_form_reason(qp, b) or "")
            return None
        entry = _FormEntry(form, _matrix_refs(qp))
        self._forms = [entry, *self._forms[: MAX_FORMS - 1]]
        self.n_setups += 1
        return entry

    def _scaling_for(self, entry: _FormEntry, qp: TreeQP) -> NodeScaling | None:
        """Return the balanced units of a form once this workspace needs them (else None)."""
        if not self._balanced:
            return None
        if entry.scaling is None:
            bal = qp_frame(qp).balance
            entry.scaling = node_scaling(entry.form, bal.d, bal.f, bal.cost)
        return entry.scaling

    def solve(self, qp: TreeQP, b: np.ndarray, tighter: bool = False) -> QPSolution:
        """Solve ``qp`` with right-hand side ``b`` (status ``"failed"`` when no tree holds it).

        ``tighter`` stops at tolerances :data:`TIGHTER` times the settings': the retry of
        an answer the certificate rejected for a constraint the interior point left
        undecided (slack and multiplier both small) within the default gap.

        The node form is solved as it is until the first answer on a set of matrices is not
        certified optimal (:func:`~msmpc.qp.certify` at
        :data:`~msmpc.qp.certificate.FEASIBILITY_TOL`: a stopping rule met, or missed, in
        units the certificate does not judge in; later answers on the same matrices are not
        checked here, the caller certifies them); that solve and every later one of this
        workspace then runs in the certificate's balanced units
        (``msmpc.solvers._node_scaling``), where the interior point stops where the
        certificate holds, in any units.
        """
        t0 = time.perf_counter()
        if not isinstance(qp, TreeQP):
            raise ValidationError(f"qp must be a TreeQP, got {type(qp).__name__}")
        if not isinstance(tighter, bool):
            raise ValidationError(f"tighter must be True or False, got {tighter!r}")
        entry = self._entry_for(qp, b)
        if entry is None:
            reason = self._reason[1] if self._reason else "no node form"
            return _failed(qp, f"tree: {reason}", time.perf_counter() - t0)
        node_qp, _ = entry.form.forward(qp, b)
        settings = self._tighter if tighter else self.settings
        back = self._solved(entry, qp, b, node_qp, settings)
        if not self._balanced and not entry.checked:  # once per set of matrices
            entry.checked = True
            if certify(qp, b, back, FEASIBILITY_TOL).status != OPTIMAL:
                self._balanced = True
                first = back.solve_time
                back = self._solved(entry, qp, b, node_qp, settings)
                back = replace(back, solve_time=back.solve_time + first)
        return replace(back, setup_time=time.perf_counter() - t0 - back.solve_time)

    def _solved(self, entry: _FormEntry, qp: TreeQP, b: np.ndarray, node_qp: NodeQP,
                settings: dict[str, Any]) -> Any:  # fmt: skip
        """One interior-point solve of ``node_qp`` (balanced if needed), mapped to ``qp``."""
        scaling = self._scaling_for(entry, qp)
        if scaling is None:
            point = solve_node_qp(node_qp, settings)
        else:
            point = scaling.inverse(solve_node_qp(scaling.forward(node_qp), settings))
        return entry.form.inverse(qp, b, point)


def solve_node_qp(node_qp: NodeQP, settings: dict[str, Any] | None = None) -> QPSolution:
    """Solve a node-form QP (:meth:`~msmpc.qp.node_form.NodeForm.forward`) by the tree IPM.

    The answer is a point of the node form, ``(v, pi, lam_r, lam_b)`` as ``z, y, lam, mu``
    (:meth:`~msmpc.qp.node_form.NodeForm.inverse` maps it to the tree QP), with the
    status word (``"optimal"``, ``"max_iter"``, ``"failed"``), iterations and solve time.
    ``settings`` as :class:`TreeWorkspace`'s (the defaults when None).
    """
    st = _checked_settings(settings or {})
    form, vec = node_qp.form, node_qp.vectors
    t0 = time.perf_counter()
    status, iters, v, pi, lam_r, lam_b = _run(form, vec, st)
    word = {0: OPTIMAL, 1: MAX_ITER}.get(status, FAILED)
    raw = {0: "converged", 1: "max_iter"}.get(status, "numerical trouble")
    return QPSolution(z=v, y=pi, lam=lam_r, mu=lam_b, status=word, solver_status=f"tree: {raw}",
                      solve_time=time.perf_counter() - t0, setup_time=0.0,
                      iterations=int(iters))  # fmt: skip


def _run(form: NodeForm, vec: Any, st: dict[str, Any]) -> tuple:
    """Run the kernels on ``form``'s batched layout; the point back in the flat layout.

    The static regularisation is ``delta`` times the layout's largest Hessian entry.
    """
    from ._tree_kernels import ipm_solve

    lay = tree_layout(form)
    delta = st["delta"] * lay.hessian_scale
    data = (lay.to_batched(vec.g), lay.to_batched(vec.e), vec.d, vec.beta)
    work, iw, start = _scratch(lay)
    status, iters, v, pi, lam_r, lam_b = ipm_solve(
        lay.kernel, work, iw, start, data, float(st["eps_abs"]), float(st["eps_rel"]),
        float(st["eps_gap"]), int(st["max_iter"]), float(delta),
    )  # fmt: skip
    return status, iters, lay.to_flat(v), lay.to_flat(pi), lam_r, lam_b


_SCRATCH = threading.local()


def _scratch(lay: TreeLayout) -> tuple:
    """Return the kernels' scratch for ``lay`` in this thread (made once, kept while it lives).

    Its third part holds the start's factorisation, which depends on the layout's
    matrices only: the first solve on ``lay`` in a thread computes it, later ones reuse it.
    """
    from ._tree_kernels import inequality_work, new_work, start_work

    cache = getattr(_SCRATCH, "by_layout", None)
    if cache is None:
        cache = _SCRATCH.by_layout = weakref.WeakKeyDictionary()
    hit = cache.get(lay)
    if hit is None:
        L = lay.kernel
        hit = cache[lay] = (new_work(L, lay.max_lanes, lay.max_nv),
                            inequality_work(int(L[22][-1]), int(L[19].size)),
                        start_work(L))  # fmt: skip
    return hit


def _failed(qp: TreeQP, why: str, elapsed: float) -> QPSolution:
    n = qp.n_variables
    return QPSolution(z=np.zeros(n), y=np.zeros(qp.n_equalities), lam=np.zeros(qp.n_inequalities),
                      mu=np.zeros(n), status=FAILED, solver_status=why, solve_time=0.0,
                      setup_time=elapsed, iterations=0)  # fmt: skip
