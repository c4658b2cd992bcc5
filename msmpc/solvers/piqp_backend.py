"""PIQP's sparse solver as a cached workspace: set up once, then updated with what changed."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import ShapeError, SolverError, UnknownOptionError
from ..qp import equilibration as _equilibration
from ..qp.assembly import TreeQP
from ..qp.diagnostics import raise_empty_bounds
from ..qp.equilibration import Equilibration
from .solution import QPSolution

__all__ = [
    "PIQP_STATUS",
    "PIQPWorkspace",
    "equilibration_for",
    "new_piqp_solver",
    "scaled_qp",
    "solve_standard",
]


PIQP_STATUS = {
    "PIQP_SOLVED": "optimal",
    "PIQP_PRIMAL_INFEASIBLE": "infeasible",
    "PIQP_DUAL_INFEASIBLE": "unbounded",
    "PIQP_MAX_ITER_REACHED": "max_iter",
}


def _check_qp_data(qp: TreeQP, b: np.ndarray) -> None:
    """Guard PIQP against data it would reject (a failed setup can crash the process)."""
    n = qp.n_variables
    if b.shape != (qp.n_equalities,):
        raise ShapeError(f"b must have shape ({qp.n_equalities},), got {b.shape}")
    for name, arr in (
        ("P", qp.P.data),
        ("q", qp.q),
        ("A", qp.A.data),
        ("b", b),
        ("G", qp.G.data),
        ("h", qp.h),
    ):
        if not np.all(np.isfinite(arr)):
            raise SolverError(
                f"QP data {name} contains NaN or inf", status="invalid_data", solver="piqp"
            )
    if (
        qp.lb.shape != (n,)
        or qp.ub.shape != (n,)
        or np.any(np.isnan(qp.lb))
        or np.any(np.isnan(qp.ub))
    ):
        raise SolverError("QP bounds lb/ub are malformed", status="invalid_data", solver="piqp")
    if np.any(qp.lb > qp.ub):
        raise_empty_bounds(qp, "piqp")


def _shares_matrices(qp: TreeQP, old: TreeQP) -> bool:
    return qp.P is old.P and qp.A is old.A and qp.G is old.G


def _check_vectors(qp: TreeQP, b: np.ndarray, old: TreeQP, old_b: np.ndarray) -> None:
    """Check only the vectors that are new objects (the cheap part of ``_check_qp_data``)."""
    for name, new, prev in (("q", qp.q, old.q), ("b", b, old_b), ("h", qp.h, old.h)):
        if new is not prev and not np.isfinite(new).all():
            raise SolverError(
                f"QP data {name} contains NaN or inf", status="invalid_data", solver="piqp"
            )
    if qp.lb is not old.lb or qp.ub is not old.ub:
        if np.isnan(qp.lb).any() or np.isnan(qp.ub).any():
            raise SolverError("QP bounds lb/ub are malformed", status="invalid_data", solver="piqp")
        if (qp.lb > qp.ub).any():
            raise_empty_bounds(qp, "piqp")


def new_piqp_solver(settings: dict[str, Any]) -> Any:
    """Return a ``piqp.SparseSolver`` with ``settings`` applied (a wrong type: a clear error)."""
    import piqp

    solver = piqp.SparseSolver()
    for key, val in settings.items():
        try:
            setattr(solver.settings, key, val)
        except (TypeError, ValueError) as exc:
            raise UnknownOptionError(
                f"PIQP setting {key}={val!r} has the wrong type: {exc}"
            ) from exc
    return solver


class PIQPWorkspace:
    """A PIQP sparse solver that is set up once and then only updated.

    Parameters
    ----------
    **settings
        PIQP settings (``eps_abs``, ``eps_rel``, ``max_iter``, ``kkt_solver`` as a
        ``piqp.KKTSolver`` member name, ...).  Unknown names raise
        :class:`~msmpc.errors.UnknownOptionError`.

    Notes
    -----
    :meth:`solve` compares the new QP data with the data PIQP holds: an unchanged sparsity
    pattern leads to ``update()`` with only the changed arrays, a changed pattern to a new
    ``setup()``.  ``n_setups`` and ``n_updates`` count both.
    """

    def __init__(self, **settings: Any) -> None:
        import piqp

        self._piqp = piqp
        probe = piqp.SparseSolver()
        known = [a for a in dir(probe.settings) if not a.startswith("_")]
        unknown = sorted(set(settings) - set(known))
        if unknown:
            raise UnknownOptionError(f"PIQP has no setting(s) {unknown}; known settings: {known}")
        self._settings = {"verbose": False, **settings}
        if isinstance(self._settings.get("kkt_solver"), str):
            name = self._settings["kkt_solver"]
            members = list(piqp.KKTSolver.__members__)
            if name not in members:
                raise UnknownOptionError(f"kkt_solver must be one of {members}, got {name!r}")
            self._settings["kkt_solver"] = piqp.KKTSolver.__members__[name]
        self._solver: Any = None
        self._qp: TreeQP | None = None
        self._data: dict[str, Any] = {}
        self.n_setups = 0
        self.n_updates = 0
        self._equilibrations: dict[tuple[int, int, int], tuple[Any, ...]] = {}
        self._last_scaled: tuple[Any, float, Any] | None = None
        self._last_equilibration: Any = None
        #: Reuse the first scaling decision and factors for new matrices of the same pattern
        #: (set by :meth:`msmpc.control.MPC.update_systems`; exact, see ``Equilibration.rescaled``).
        self.keep_scaling = False
        self._scaling_decision: tuple[Any, Any] | None = None
        self._wanted: dict[str, float] = {}
        self._applied: dict[str, float] = {}
        self._defaults: dict[str, float] = {}

    @property
    def settings(self) -> dict[str, Any]:
        """The PIQP settings of this workspace (validated; a copy)."""
        return dict(self._settings)

    @property
    def last_qp(self) -> TreeQP | None:
        """The QP this workspace solved last (a template for :func:`assemble` ``like=``)."""
        return self._qp

    @staticmethod
    def _pattern(mat: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        return mat.indptr, mat.indices, mat.shape

    def _upper(self, P: sp.csc_matrix) -> sp.csc_matrix:
        """Upper triangle of ``P``; a P of the cached pattern only has its values sliced."""
        cache = getattr(self, "_triu", None)
        if cache is not None and cache[0] is P:
            return cache[1]
        if cache is not None and cache[2] is P.indices and cache[3] is P.indptr:
            up = cache[1]
            P_up = sp.csc_matrix((P.data[cache[4]], up.indices, up.indptr), shape=P.shape)
        else:
            col = np.repeat(np.arange(P.shape[1]), np.diff(P.indptr))
            mask = np.flatnonzero(P.indices <= col)
            P_up = sp.csc_matrix(
                (P.data[mask], P.indices[mask], np.searchsorted(mask, P.indptr).astype(np.int32)),
                shape=P.shape,
            )
            cache = (None, None, P.indices, P.indptr, mask)
        self._triu = (P, P_up, cache[2], cache[3], cache[4])
        return P_up

    def _new_data(self, qp: TreeQP, b: np.ndarray) -> dict[str, Any]:
        m = qp.n_inequalities
        P_up = self._upper(qp.P)
        return {
            "P": P_up,
            "c": qp.q,
            "A": qp.A,
            "b": b,
            "G": qp.G if m else None,
            "h_l": (
                self._data.get("h_l")
                if self._data.get("h_l") is not None and self._data["h_l"].shape == (m,)
                else np.full(m, -np.inf)
            )
            if m
            else None,
            "h_u": qp.h if m else None,
            "x_l": qp.lb,
            "x_u": qp.ub,
        }

    def _same_pattern(self, new: dict[str, Any]) -> bool:
        old = self._data
        if not old:
            return False
        for key in ("P", "A", "G"):
            a, b = old[key], new[key]
            if (a is None) != (b is None):
                return False
            if a is None:
                continue
            if a.indices is b.indices and a.indptr is b.indptr:
                continue
            pa, pb = self._pattern(a), self._pattern(b)
            if pa[2] != pb[2] or not (
                np.array_equal(pa[0], pb[0]) and np.array_equal(pa[1], pb[1])
            ):
                return False
        return all(
            (old[k] is None and new[k] is None)
            or (old[k] is not None and new[k] is not None and old[k].shape == new[k].shape)
            for k in ("c", "b", "h_u", "x_l", "x_u")
        )

    def solve(
        self, qp: TreeQP, b: np.ndarray, *, tolerances: dict[str, float] | None = None
    ) -> QPSolution:
        """Solve ``qp`` with right-hand side ``b`` (setup or in-place update as needed).

        ``tolerances`` replace the default termination settings for this solve (settings
        the workspace was created with take precedence).
        """
        t0 = time.perf_counter()
        self._wanted = {k: v for k, v in (tolerances or {}).items() if k not in self._settings}
        if self._solver is not None and qp is self._qp:
            # Same assembled QP object: only the right-hand side can differ.
            if b.shape != self._data["b"].shape or not np.all(np.isfinite(b)):
                _check_qp_data(qp, b)
            if not np.array_equal(b, self._data["b"]):
                self._solver.update(b=b)
                self._data["b"] = b
                self.n_updates += 1
            return self._run(qp, t0)
        if self._qp is None or not _shares_matrices(qp, self._qp):
            _check_qp_data(qp, b)
        else:
            _check_vectors(qp, b, self._qp, self._data["b"])
        new = self._new_data(qp, b)
        if self._solver is None or not self._same_pattern(new):
            solver = new_piqp_solver(self._settings)
            solver.setup(**new)
            self._solver = solver
            self._applied = {}
            self.n_setups += 1
        else:
            changed = {}
            for key, val in new.items():
                old = self._data[key]
                if val is None or val is old:
                    continue
                if sp.issparse(val):
                    if not np.array_equal(val.data, old.data):
                        changed[key] = val
                elif not np.array_equal(val, old):
                    changed[key] = val
            if "h_u" in changed:
                changed["h_l"] = self._data["h_l"]
                new["h_l"] = self._data["h_l"]
            if changed:
                self._solver.update(**changed)
                self.n_updates += 1
        self._data = new
        self._qp = qp
        return self._run(qp, t0)

    def _apply_tolerances(self) -> None:
        """Set the solve's termination settings (and restore defaults after a tight solve)."""
        if self._wanted == self._applied:
            return
        for key in set(self._applied) - set(self._wanted):
            setattr(self._solver.settings, key, self._defaults[key])
        for key, val in self._wanted.items():
            self._defaults.setdefault(key, getattr(self._solver.settings, key))
            setattr(self._solver.settings, key, val)
        self._applied = dict(self._wanted)

    def _run(self, qp: TreeQP, t0: float) -> QPSolution:
        self._apply_tolerances()
        t1 = time.perf_counter()
        status = self._solver.solve()
        t2 = time.perf_counter()
        res = self._solver.result
        lam = (np.asarray(res.z_u) - np.asarray(res.z_l)) if qp.n_inequalities else np.zeros(0)
        mu = np.asarray(res.z_bu) - np.asarray(res.z_bl)
        raw = status.name
        return QPSolution(
            z=np.array(res.x),
            y=np.array(res.y),
            lam=lam,
            mu=mu,
            status=PIQP_STATUS.get(raw, "failed"),
            solver_status=raw,
            solve_time=t2 - t1,
            setup_time=t1 - t0,
            iterations=int(res.info.iter),
        )


def solve_standard(qp: Any, b: np.ndarray, **settings: Any) -> QPSolution:
    """Solve a :class:`~msmpc.qp.transforms.StandardQP` (or a tree QP) once with PIQP.

    The solver of the last form of :func:`msmpc.qp.transforms.solve_through` chains:
    dense matrices (a condensed QP) are handed over sparse, the Hessian's upper triangle
    taken; a :class:`~msmpc.qp.TreeQP`'s rows are one-sided (``h_l = -inf``).  ``settings``
    are PIQP settings (unknown names raise).  No certificate: map the answer back and
    certify it on the tree QP.
    """
    t0 = time.perf_counter()
    PIQPWorkspace(**settings)  # validates the settings' names
    h_u = qp.h_u if hasattr(qp, "h_u") else qp.h
    h_l = qp.h_l if hasattr(qp, "h_l") else np.full(h_u.size, -np.inf)
    m = h_u.size
    solver = new_piqp_solver({"verbose": False, **settings})
    solver.setup(
        P=sp.triu(sp.csc_matrix(qp.P)).tocsc(), c=qp.q, A=sp.csc_matrix(qp.A), b=b,
        G=sp.csc_matrix(qp.G) if m else None, h_l=h_l if m else None, h_u=h_u if m else None,
        x_l=qp.lb, x_u=qp.ub,
    )  # fmt: skip
    t1 = time.perf_counter()
    status = solver.solve()
    t2 = time.perf_counter()
    res = solver.result
    raw = status.name
    return QPSolution(
        z=np.array(res.x), y=np.array(res.y),
        lam=(np.asarray(res.z_u) - np.asarray(res.z_l)) if m else np.zeros(0),
        mu=np.asarray(res.z_bu) - np.asarray(res.z_bl), status=PIQP_STATUS.get(raw, "failed"),
        solver_status=raw, solve_time=t2 - t1, setup_time=t1 - t0, iterations=int(res.info.iter),
    )  # fmt: skip


def equilibration_for(
    qp: TreeQP, ws: PIQPWorkspace | None, *, always: bool
) -> Equilibration | None:
    """Equilibrate ``qp``'s matrices (cached per workspace); None when not needed.

    PIQP (absolute tolerances of 1e-8 and a fast per-step path) gets the QP as it is when
    :func:`~msmpc.qp.is_well_scaled` — decided once per set of matrices, at the
    first solve with them; other backends always get the equilibrated QP and
    :data:`SCALED_TOLERANCES`, as their default tolerances are loose.
    """
    cache = ws._equilibrations if ws is not None and not always else {}
    key = (id(qp.P), id(qp.A), id(qp.G))
    hit = cache.get(key)
    if hit is not None:  # the entry holds the matrices, so their ids are still theirs
        return hit[0]
    if not all(np.isfinite(M.data).all() for M in (qp.P, qp.A, qp.G)):
        return None  # the backend's data check reports it
    if always:
        return _equilibration.equilibrate(qp)
    if ws is not None and ws.keep_scaling and ws._scaling_decision is not None:
        first, source = ws._scaling_decision
        scaling = None if first is None else first.rescaled(qp, source)
    else:
        scaling = None
        if not _equilibration.is_well_scaled(qp):
            scaling = _equilibration.equilibrate(qp, like=ws._last_equilibration if ws else None)
            if ws is not None:
                ws._last_equilibration = scaling
        if ws is not None:
            ws._scaling_decision = (scaling, qp)
    if len(cache) >= 4:
        cache.pop(next(iter(cache)))
    cache[key] = (scaling, qp)  # qp keeps the matrices (and so their ids) alive
    return scaling


def scaled_qp(scaling, qp, b, sigma, ws):
    """Scaled QP and b; the scaled QP object is reused while qp and sigma are unchanged."""
    last = ws._last_scaled if ws is not None else None
    if last is not None and last[0] is qp and last[1] == sigma:
        return last[2], scaling.e * b / sigma
    scaled_qp, scaled_b = scaling.scale(qp, b, sigma)
    if ws is not None:
        ws._last_scaled = (qp, sigma, scaled_qp)
    return scaled_qp, scaled_b
