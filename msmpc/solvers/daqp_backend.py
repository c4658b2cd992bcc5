"""The condensed tree QP solved by DAQP's dual active-set method, warm-started.

:class:`DAQPWorkspace` condenses each set of tree-QP matrices once
(:func:`~msmpc.qp.condense_qp`), sets a ``daqp.Model`` up with it once, and per solve
only writes the linear term and the bounds (``Model.update``).  The working set of the last
solve is the warm start: kept as it is (``warm_start="keep"``, DAQP's own reuse), shifted by
one stage for the next step of a receding or shrinking controller (``"shift"``: the
constraint of stage k starts as the last step's constraint of stage k + 1), or dropped
(``"cold"``).  ``"shift"`` keeps DAQP's own working set instead when the same QP is solved
again after a solve that took at most :data:`KEEP_ITERATIONS` iterations: its start was
nearly right (the active set barely moves, as along a saturated input), and a kept set
keeps DAQP's factorisation of it too, where a shifted one is factorised anew.  A warm start
changes the work, never the answer: a start DAQP rejects, or a warm solve that does not
end optimal, is solved again cold.

Answers are :class:`CondensedSolution` objects — a :class:`~msmpc.solvers.QPSolution` of the
sparse QP whose ``z, y, lam, mu`` are recovered on first use — and are certified in the
condensed space (every hard bound and row of the sparse QP is a bound or row there).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from ..errors import SolverNotFoundError, UnknownOptionError, ValidationError
from ..qp.assembly import TreeQP
from ..qp.condensed import CondensedQP, LazyMultipliers, condense_qp, shift_map

__all__ = [
    "KEEP_ITERATIONS",
    "WARM_STARTS",
    "AffineData",
    "CondensedSolution",
    "DAQPWorkspace",
    "ModelEntry",
    "affine_data",
    "daqp_available",
]

WARM_STARTS = ("keep", "shift", "cold")

#: Most iterations of the last solve of a QP after which a ``"shift"`` start of the same QP
#: keeps DAQP's working set (module docstring).  Measured with
#: ``benchmarks/small_problems.py`` (2026-12-24): TinyMPC's cart-pole, whose input bounds
#: are active over the whole horizon for most of its loop, 14.3 -> 10.1 us a step (a shifted
#: start drops the last stage's bound, which DAQP then adds back: 2 iterations); the other
#: small problems and the oscillating masses' trees unchanged within noise (1: the
#: cart-pole never leaves the shifted start; always keeping: the trees take 1.5-1.8x the
#: iterations).
KEEP_ITERATIONS = 2

#: DAQP exit flags (``daqp.solve``) in msmpc's status words.
_DAQP_STATUS = {1: "optimal", 2: "optimal", -1: "infeasible", -3: "unbounded", -4: "max_iter"}

#: Defaults msmpc sets (DAQP's primal tolerance 1e-6 would equal the certificate's).
DAQP_DEFAULTS = {"primal_tol": 1e-9}

#: Sets of QP matrices a workspace keeps condensed (a shrinking controller needs one per
#: horizon length).
MAX_ENTRIES = 2048

FLAG_TEXT = {flag: f"DAQP exitflag {flag}" for flag in range(-8, 3)}

ACTIVE, LOWER = 1, 2


def daqp_available() -> bool:
    """Whether the ``daqp`` package imports (the condensed path's solver)."""
    try:
        import daqp  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(eq=False)
class CondensedSolution(LazyMultipliers):
    """A condensed answer as a solution of the sparse QP (``z, y, lam, mu`` on demand).

    Treat it as immutable (it is not frozen only because a frozen dataclass costs a few
    microseconds to build, which is a third of a small controller step).
    """

    w: np.ndarray
    lam_w: np.ndarray
    lam_c: np.ndarray
    condensed: CondensedQP = field(repr=False)
    qp: TreeQP = field(repr=False)
    rhs: np.ndarray = field(repr=False)  # b, or the initial state x0 (then b = qp's with x0)
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    status: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int

    @cached_property
    def b(self) -> np.ndarray:
        """Right-hand side of the equality rows of the solved QP."""
        if self.rhs.size == self.qp.n_equalities:
            return self.rhs
        return self.qp.with_initial_state(self.rhs)

    @cached_property
    def z(self) -> np.ndarray:
        """QP variables :math:`z = T w + Z b`."""
        return self.condensed.primal(self.w, self.b)

    @cached_property
    def _multipliers(self):
        return self.condensed.multipliers(self.qp, self.z, self.lam_w, self.lam_c)

    def variable(self, indices: Any) -> np.ndarray:
        """Values of QP variables that are inputs, slacks or the epigraph (not states)."""
        return self.w[self.condensed.group[indices]]

    def certified(self, tol: float) -> CondensedSolution:
        """Return this answer, or it demoted to ``"inaccurate"`` if a bound or row is off by > tol.

        Simple bounds of ``w`` within ``tol * max(1, |bound|)`` are clipped onto the bound
        (as :func:`~msmpc.qp.certify` does for the sparse QP); bounded states are
        judged with the same tolerance, inequality rows against ``tol * (1 + max|h|)``.
        """
        if self.status != "optimal":
            return self
        w = self.w
        v = self.condensed.D @ w
        excess = max((v - self.upper).max(), (self.lower - v).max())
        if excess <= 1e-12:  # rounding of the row products: nothing to clip
            return self
        if excess <= tol and np.isfinite(v).all():  # within an absolute tol: clip w, pass
            return self._clipped(tol)
        return self._judged(v, tol)

    def _clipped(self, tol: float) -> CondensedSolution:
        """``w`` clipped onto its simple bounds (violations up to tol are rounding)."""
        from dataclasses import replace

        nw = self.w.size
        w = np.clip(self.w, self.lower[:nw], self.upper[:nw])
        return self if np.array_equal(w, self.w) else replace(self, w=w)

    def _judged(self, v: np.ndarray, tol: float) -> CondensedSolution:
        """Judge relatively: bounds by ``max(1, |bound|)``, G rows by the size of ``h``."""
        from dataclasses import replace

        cq = self.condensed
        qp, st, nw, n_g = self.qp, cq.state_rows, cq.n_variables, cq.n_g
        scale_lo = np.concatenate([np.abs(self.lower[:nw]), np.zeros(n_g), np.abs(qp.lb[st])])
        scale_up = np.concatenate([np.abs(self.upper[:nw]), np.zeros(n_g), np.abs(qp.ub[st])])
        scale_lo[nw : nw + n_g] = scale_up[nw : nw + n_g] = float(np.abs(qp.h).max(initial=0))
        with np.errstate(invalid="ignore"):
            over = np.maximum(
                v - self.upper - tol * np.maximum(1.0, scale_up),
                self.lower - v - tol * np.maximum(1.0, scale_lo),
            )
        worst = float(np.nanmax(over)) if np.isfinite(v).all() else np.inf
        if worst <= 0.0:
            return self._clipped(tol)
        detail = f"bound or row violation {worst + tol:.3g} (tolerance {tol:g})"
        return replace(self, status="inaccurate", solver_status=f"{self.solver_status}; {detail}")


def _raise_empty(qp: TreeQP, cq: CondensedQP, lower: np.ndarray, upper: np.ndarray) -> None:
    """Bounds empty by intersection: the sparse QP's error, or the tied inputs' one."""
    from ..errors import InfeasibleError
    from ..qp.diagnostics import describe_variable, raise_empty_bounds

    if (qp.lb > qp.ub).any():
        raise_empty_bounds(qp, "daqp")
    j = int(np.flatnonzero(lower > upper)[0])
    where = describe_variable(qp, int(cq.free[j])) if j < cq.n_variables else "a row"
    raise InfeasibleError(
        f"the bounds of {where} and the inputs tied to it by non-anticipativity or move "
        "blocking exclude each other (lower > upper); make the tied bounds overlap",
        status="invalid_bounds",
        solver="daqp",
    )


@dataclass(frozen=True, eq=False)
class AffineData:
    r"""The condensed vectors of one QP as an affine map of the step's data vector ``p``.

    :math:`(f, \ell, \upsilon) = v_0 + V p` with ``p`` the measured state, followed by
    :math:`u_{-1}` when the QP uses it — exact, since the QP's vectors are affine in both
    (:func:`affine_data`).
    """

    qp: TreeQP  # the QP at p = 0 (its matrices are the condensation's)
    offset: np.ndarray
    gain: np.ndarray
    n_variables: int


def affine_data(
    workspace: DAQPWorkspace,
    qp_at: Any,
    n_parameters: int,
    *,
    fixed_spread: bool = True,
    at: np.ndarray | None = None,
    steps: np.ndarray | None = None,
) -> AffineData:
    """Probe ``qp_at(p)`` (a stepped QP for data vector ``p``) at ``at`` and one step away.

    The columns of the gain are differences of the condensed vectors at ``at + steps_j e_j``
    and at ``at`` (default 0 and unit steps), divided by the step; the offset is the map at
    0.  Infinite bounds stay infinite (their finiteness does not depend on the data).
    ``fixed_spread``: the data move both bounds of a row together (states, inputs), so a
    row empty for one ``p`` is empty for all — checked here; bound data (``False``) move
    them apart, and their users check every ``p``.
    """
    at = np.zeros(n_parameters) if at is None else np.asarray(at, dtype=float)
    steps = np.ones(n_parameters) if steps is None else np.asarray(steps, dtype=float)
    qp0 = qp_at(at)
    cq = workspace.condensed(qp0)
    base = np.concatenate(cq.step_vectors(qp0, qp0.b))
    finite = np.isfinite(base)
    gain = np.zeros((base.size, n_parameters))
    for j in range(n_parameters):
        probe = at.copy()
        probe[j] += steps[j]
        qp_j = qp_at(probe)
        if workspace.condensed(qp_j) is not cq:
            raise ValidationError("internal: the probed QPs must share their matrices")
        col = np.concatenate(cq.step_vectors(qp_j, qp_j.b))
        gain[finite, j] = (col[finite] - base[finite]) / steps[j]
    offset = base.copy()
    offset[finite] -= gain[finite] @ at
    nw = cq.n_variables
    m = (base.size - nw) // 2
    both = finite[nw : nw + m] & finite[nw + m :]  # one-sided rows cannot become empty
    spread = gain[nw + m :][both] - gain[nw : nw + m][both]
    if fixed_spread and np.abs(spread).max(initial=0.0) > 1e-12 * max(
        1.0, np.abs(gain).max(initial=0.0)
    ):
        raise ValidationError("internal: the bounds' spread must not depend on the data")
    if fixed_spread and (base[nw : nw + m] > base[nw + m :]).any():  # empty for every p
        _raise_empty(qp0, cq, base[nw : nw + m], base[nw + m :])
    return AffineData(qp=qp0, offset=offset, gain=gain, n_variables=nw)


class ModelEntry:
    """One set of QP matrices: its condensed form and the DAQP model set up with it."""

    def __init__(self, qp: TreeQP, condensed: CondensedQP) -> None:
        self.qp = qp  # keeps the matrices (and so the ids of the cache key) alive
        self.condensed = condensed
        self.model: Any = None
        #: Who gave the model the bounds it holds (a kernel that passes them once; None: a
        #: solve of this workspace, which passes them every time).
        self.bounds_from: Any = None


class DAQPWorkspace:
    """Condensed tree QPs solved by DAQP, set up once per set of matrices.

    Parameters
    ----------
    **settings
        DAQP settings (``primal_tol``, ``iter_limit``, ``eps_prox``, ...; see
        ``daqp.Model().settings``).  Unknown names raise
        :class:`~msmpc.errors.UnknownOptionError`.  msmpc's default ``primal_tol`` is 1e-9.

    Notes
    -----
    ``n_setups`` counts condensations (one per set of matrices), ``n_updates`` the solves
    that only wrote data.  A rank-deficient Hessian (terminal-only costs, soft-constraint
    slacks, an epigraph variable) is solved by DAQP's proximal-point iterations
    (``eps_prox``), which converge to an exact minimiser of the original QP.
    """

    def __init__(self, **settings: Any) -> None:
        if not daqp_available():
            raise SolverNotFoundError(
                "solver 'daqp' needs the daqp package: pip install daqp (or msmpc's core "
                "install, which includes it)"
            )
        import daqp

        self._daqp = daqp
        known = sorted(daqp.Model().settings)
        unknown = sorted(set(settings) - set(known))
        if unknown:
            raise UnknownOptionError(f"DAQP has no setting(s) {unknown}; known settings: {known}")
        self._settings = {**DAQP_DEFAULTS, **settings}
        self._entries: dict[tuple[int, int, int], ModelEntry] = {}
        #: ``(condensed QP, multipliers)`` of the last optimal solve: the shifted warm start.
        self.last_active: tuple[CondensedQP, np.ndarray] | None = None
        #: DAQP iterations of that solve (the keep rule of ``"shift"``).
        self.last_iterations = 0
        #: A solve after it (an uncertified kernel run) moved its model's working set.
        self.model_moved = False
        self._signs: dict[int, np.ndarray] = {}
        self.n_setups = 0
        self.n_updates = 0

    def condensed(self, qp: TreeQP) -> CondensedQP:
        """Return the condensed form of ``qp``'s matrices (built on first use, then cached)."""
        return self.entry(qp).condensed

    def entry(self, qp: TreeQP) -> ModelEntry:
        """Return the condensed form and DAQP model of ``qp``'s matrices (cached by identity)."""
        key = (id(qp.P), id(qp.A), id(qp.G))
        entry = self._entries.get(key)
        if entry is None:
            if not isinstance(qp, TreeQP):
                raise ValidationError(f"qp must be a TreeQP, got {type(qp).__name__}")
            entry = ModelEntry(qp, condense_qp(qp))
            if len(self._entries) >= MAX_ENTRIES:  # the oldest set of matrices goes first
                self._entries.pop(next(iter(self._entries)))
            self._entries[key] = entry
            self.n_setups += 1
        return entry

    def forget_matrices(self) -> None:
        """Drop the cached condensations (e.g. after the system matrices changed)."""
        self._entries.clear()

    def forget_warm_start(self) -> None:
        """Drop the working set kept from the last solve (the next solve starts cold)."""
        self.last_active = None

    def keeps(self, cq: CondensedQP) -> bool:
        """Whether a ``"shift"`` start of ``cq`` keeps DAQP's working set (module docstring)."""
        last = self.last_active
        return last is not None and last[0] is cq and self.last_iterations <= KEEP_ITERATIONS

    def kept_sense(self) -> np.ndarray | None:
        """Return the kept working set's flags: None while DAQP's model holds it as it was.

        After :attr:`model_moved` (a solve whose answer was not taken), the last answer's
        set is passed explicitly (its multipliers' signs), so the next solve starts where
        it would have.
        """
        if not self.model_moved or self.last_active is None:
            return None
        return _sense_flags(np.sign(self.last_active[1]))

    def record(self, cq: CondensedQP, lam: np.ndarray | None, iterations: int) -> None:
        """Note the last solve: its QP and multipliers (None: not optimal), its iterations."""
        self.last_active = None if lam is None else (cq, lam)
        self.last_iterations = iterations
        self.model_moved = False

    def solve(self, qp: TreeQP, b: np.ndarray, *, warm_start: str = "keep") -> CondensedSolution:
        """Solve ``qp`` with right-hand side ``b`` on the condensed path.

        Parameters
        ----------
        qp : TreeQP
            The assembled (and stepped) tree QP.
        b : ndarray, shape (n_equalities,)
            Its equality right-hand side.
        warm_start : {"keep", "shift", "cold"}
            Start from the last solve's working set as it is, shifted by one stage, or
            from an empty one (module docstring).
        """
        t0 = time.perf_counter()
        entry = self.entry(qp)
        f, lower, upper = entry.condensed.step_vectors(qp, b)
        return self._run(entry, qp, f, lower, upper, warm_start, b, t0)

    def solve_affine(
        self, data: AffineData, p: np.ndarray, x0: np.ndarray, *, warm_start: str = "keep"
    ) -> CondensedSolution:
        """Solve the QP of data vector ``p`` from its :class:`AffineData` (one product).

        ``x0`` is the initial state in ``p`` (the recovered states start there); the
        solution's ``qp`` is ``data.qp``, whose vectors are those of ``p = 0``.
        """
        t0 = time.perf_counter()
        entry = self.entry(data.qp)
        out = data.offset + data.gain @ p
        nw = data.n_variables
        m = (out.size - nw) // 2
        f, lower, upper = out[:nw], out[nw : nw + m], out[nw + m :]
        return self._run(entry, data.qp, f, lower, upper, warm_start, x0, t0, checked=True)

    def _run(
        self, entry, qp, f, lower, upper, warm_start, rhs, t0, checked=False
    ) -> CondensedSolution:
        """Warm start, update, solve (and a cold retry); ``checked``: bounds known non-empty."""
        if warm_start not in WARM_STARTS:
            raise UnknownOptionError(f"warm_start must be one of {WARM_STARTS}, got {warm_start!r}")
        cq = entry.condensed
        if not checked and (lower > upper).any():
            _raise_empty(qp, cq, lower, upper)
        sense = self._warm_sense(cq, warm_start)
        setup_flag = self._load(entry, f, upper, lower, sense)
        t1 = time.perf_counter()
        if setup_flag < 0:  # DAQP refused the matrices (a Hessian singular in its arithmetic)
            nw = cq.n_variables
            return CondensedSolution(
                np.full(nw, np.nan), np.zeros(nw), np.zeros(cq.n_rows), cq, qp, rhs, lower,
                upper, "failed", f"DAQP setup exitflag {setup_flag}", 0.0, t1 - t0, 0,
            )  # fmt: skip
        w, _, flag, info = entry.model.solve()
        iterations = info["iterations"]
        if flag < 1 and (sense is None or sense.any()):
            entry.model.update(sense=np.zeros(upper.size, dtype=np.int32))
            w, _, flag, info = entry.model.solve()  # the warm start must not change the answer
            iterations += info["iterations"]
        t2 = time.perf_counter()
        lam = info["lam"]
        status = _DAQP_STATUS.get(flag, "failed")
        text = FLAG_TEXT.get(flag) or f"DAQP exitflag {flag}"
        self.record(cq, lam if flag >= 1 else None, iterations)
        nw = cq.n_variables
        return CondensedSolution(
            w, lam[:nw], lam[nw:], cq, qp, rhs, lower, upper, status, text,
            t2 - t1, t1 - t0, iterations,
        )  # fmt: skip

    def _load(self, entry: ModelEntry, f, upper, lower, sense) -> int:
        """Set the model up (first solve of these matrices) or write the new data.

        Returns DAQP's setup flag (negative: refused, the model is not kept), 1 otherwise.
        """
        if entry.model is None:
            cq = entry.condensed
            model = self._daqp.Model()
            flag = model.setup(  # DAQP's own copies: the condensed arrays are shared, read-only
                np.array(cq.H, order="C"), f, np.array(cq.C, order="C"), upper, lower,
                np.zeros(upper.size, dtype=np.int32) if sense is None else sense,
            )[0]  # fmt: skip
            if flag < 0:
                return int(flag)
            model.settings = self._settings
            entry.model = model
            return 1
        if sense is None:
            entry.model.update(f=f, bupper=upper, blower=lower)
        else:
            entry.model.update(f=f, bupper=upper, blower=lower, sense=sense)
        entry.bounds_from = None
        self.n_updates += 1
        return 1

    def _warm_sense(self, cq: CondensedQP, warm_start: str) -> np.ndarray | None:
        """DAQP sense flags of the warm start (None: keep DAQP's own working set)."""
        m = cq.n_variables + cq.n_rows
        if warm_start == "cold" or self.last_active is None:
            return np.zeros(m, dtype=np.int32)
        old, lam = self.last_active
        if warm_start == "keep":
            if old is cq:
                return self.kept_sense()
            return np.zeros(m, dtype=np.int32)
        if self.keeps(cq):
            return self.kept_sense()
        signs = self._signs.get(lam.size)
        if signs is None:  # one buffer per size; its last entry stays 0 (no predecessor)
            signs = self._signs[lam.size] = np.zeros(lam.size + 1)
        np.sign(lam, out=signs[:-1])
        return _sense_flags(signs[shift_map(cq, old)])


def _sense_flags(signs: np.ndarray) -> np.ndarray:
    """DAQP sense flags of multipliers' signs: ACTIVE | LOWER (-1), 0 (0), ACTIVE (+1).

    A sign -1 / 0 / +1 as int32 is ...11 / 0 / 1, so ``& (ACTIVE | LOWER)`` gives the flags.
    """
    return signs.astype(np.int32) & (ACTIVE | LOWER)
