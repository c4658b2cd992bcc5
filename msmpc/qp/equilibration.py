r"""Equilibration of a tree QP: the problem every backend sees is in well-scaled units.

Users bring physical units — states of :math:`10^8`, inputs of :math:`10^{-6}`, costs of
:math:`10^{-8}` — and solvers with absolute tolerances then stop early, hit their iteration
limits or call a feasible problem infeasible.  Before a QP reaches any backend it is written
in the variables :math:`z = \sigma D \tilde z` with its rows scaled by :math:`E` (equalities)
and :math:`F` (inequalities) and its cost by :math:`c/\sigma^2`:

.. math::
    \min_{\tilde z} \tfrac12 \tilde z^\top (c D P D) \tilde z + \tfrac{c}{\sigma} (D q)^\top
    \tilde z \quad\text{s.t.}\quad (E A D)\tilde z = E b / \sigma,\;
    (F G D)\tilde z \le F h / \sigma,\; lb/(\sigma d) \le \tilde z \le ub/(\sigma d).

:math:`D, E, F` (powers of two, so the scaling is exact) come from Ruiz equilibration of
the KKT matrix
:math:`\begin{bmatrix} P & A^\top & G^\top \\ A & 0 & 0 \\ G & 0 & 0 \end{bmatrix}` (every
row and column scaled by the inverse square root of its ∞-norm, repeated; the variables of
one state or input component share one factor), :math:`c` normalises the largest entry of
the scaled Hessian (or, for an LP, the linear term), and
:math:`\sigma` is the magnitude of the scaled right-hand sides and finite bounds — the size
of the solution, which the matrices alone cannot see (a uniform change of state units leaves
:math:`A` unchanged).  The solution maps back as :math:`z = \sigma D \tilde z`,
:math:`y = (\sigma/c) E \tilde y`, :math:`\lambda = (\sigma/c) F \tilde\lambda`,
:math:`\mu = (\sigma/c) D^{-1} \tilde\mu`, so plans, multipliers and the certificate are in
physical units.

PIQP gets a QP unchanged when :func:`is_well_scaled` says so — one sweep moves no row or
column by more than :data:`WELL_SCALED`, the cost is not small (:data:`SMALL_COST`) and no
unit's bounds are tiny or huge (:data:`SMALL_BOUND`, :data:`LARGE_BOUND`) — as its own
preconditioning suffices there and the per-step data stay untouched; other backends always
get the equilibrated QP.
"""

from __future__ import annotations

import threading
import weakref
import zlib
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from ..errors import ValidationError
from ._csc import csc_entries

__all__ = [
    "FAR_BOUND",
    "LARGE_BOUND",
    "SMALL_BOUND",
    "SMALL_COST",
    "WELL_SCALED",
    "Balance",
    "Equilibration",
    "equilibrate",
    "is_well_scaled",
    "state_growth",
    "unit_balance",
]

#: Largest factor (a power of two) by which one geometric sweep may move a row or column of
#: a QP that is used as it is (the full equilibration moves it by about its square).
#: Lenient: PIQP's own preconditioning copes with unbalanced matrices (small sampling
#: times); what it cannot fix are the magnitudes its absolute tolerances are judged in.
WELL_SCALED = 256.0

#: Largest cost factor of a QP used as it is.  A small cost (large factor) is what hurts an
#: absolute dual tolerance: PIQP's 1e-8 leaves the controls 2e-6 off at a cost scaled by
#: 0.1 and 80 % off at 1e-8, while costs scaled up by 1e8 stay accurate.
SMALL_COST = 4.0

#: Range of the largest finite nonzero bound of every unit (state or input component) in a
#: QP used as it is: an absolute primal tolerance is coarse on small variables and
#: unreachable on huge ones.
SMALL_BOUND, LARGE_BOUND = 1.0 / 16.0, 4096.0

#: Scaled bounds beyond this are passed to the backend as infinite (see ``Equilibration.scale``).
FAR_BOUND = 2.0**20

#: Geometric sweeps, and at most as many Ruiz sweeps after them.
RUIZ_ITERATIONS = 10

#: Norms below this are treated as empty rows or columns (factor 1).
_TINY = 1e-300


@dataclass(frozen=True, eq=False)
class Equilibration:
    r"""Scaling factors of one QP (see the module docstring for the transformation).

    Attributes
    ----------
    d : ndarray, shape (n,)
        Column (variable) factors :math:`D`.
    e : ndarray, shape (n_eq,)
        Equality-row factors :math:`E`.
    f : ndarray, shape (n_ineq,)
        Inequality-row factors :math:`F`.
    cost : float
        Cost factor :math:`c`.
    P, A, G : scipy.sparse.csc_matrix
        The scaled matrices :math:`cDPD`, :math:`EAD`, :math:`FGD`.
    source : tuple of weak references
        To the matrices ``P, A, G`` these factors scaled (empty: not known), so
        :meth:`applies_to` can tell their QP from another of the same shapes.

    Notes
    -----
    A member of the transform family (:mod:`msmpc.qp.transforms`): :meth:`forward` is
    :meth:`scale` at :meth:`magnitude`, :meth:`inverse` is :meth:`unscale`.
    """

    #: The name of this transform in :data:`msmpc.qp.transforms.TRANSFORMS`.
    name: ClassVar[str] = "equilibrate"

    d: np.ndarray
    e: np.ndarray
    f: np.ndarray
    cost: float
    P: sp.csc_matrix
    A: sp.csc_matrix
    G: sp.csc_matrix
    source: tuple = field(default=(), repr=False)

    def applies_to(self, qp: Any, b: Any = None) -> bool:
        """Whether ``qp`` has the matrices these factors scaled (``rescaled`` for others)."""
        if self.source:
            return all(r() is m for r, m in zip(self.source, (qp.P, qp.A, qp.G), strict=True))
        return (qp.P.shape, qp.A.shape, qp.G.shape) == (self.P.shape, self.A.shape, self.G.shape)

    def forward(self, qp: Any, b: np.ndarray) -> tuple[Any, np.ndarray]:
        """Return the scaled tree QP and right-hand side (:meth:`scale` at :meth:`magnitude`)."""
        return self.scale(qp, b, self.magnitude(qp, b))

    def inverse(self, qp: Any, b: np.ndarray, point: Any) -> Any:
        """Map a point of the scaled QP back to ``qp``'s units (:meth:`unscale`)."""
        return self.unscale(point, self.magnitude(qp, b))

    def magnitude(self, qp: Any, b: np.ndarray) -> float:
        r""":math:`\sigma`: the size of the solution as the data state it (a power of two).

        The largest scaled right-hand side (initial state, affine terms, rows) and the
        largest scaled bound that excludes zero (a bound the solution must reach).  A bound
        that contains zero says nothing about the solution's size — a huge inactive bound
        (:math:`10^7` on an input of 0.01) would otherwise make it the unit and leave the
        solution below the backend's tolerances — and is used only when nothing else gives
        a size (then the tightest one).
        """
        parts = [np.abs(self.e * b).max(initial=0.0)]
        if qp.h.size:
            fh = np.abs(self.f * qp.h)
            parts.append(fh[np.isfinite(fh)].max(initial=0.0))
        lo, up = qp.lb / self.d, qp.ub / self.d
        with np.errstate(invalid="ignore"):
            parts.append(lo[np.isfinite(lo) & (lo > 0)].max(initial=0.0))
            parts.append(-up[np.isfinite(up) & (up < 0)].min(initial=0.0))
        sigma = float(max(parts))
        if not sigma > _TINY:
            sizes = np.abs(np.concatenate([lo, up]))
            sizes = sizes[np.isfinite(sizes) & (sizes > _TINY)]
            sigma = float(sizes.min()) if sizes.size else 1.0
        return _power_of_two(sigma) if sigma > _TINY else 1.0

    def scale(self, qp: Any, b: np.ndarray, sigma: float) -> tuple[Any, np.ndarray]:
        """Return the scaled QP (a TreeQP sharing the scaled matrices) and the scaled b.

        Bounds farther than :data:`FAR_BOUND` from zero in the scaled units (a million times
        the solution's size as the data state it) are handed to the backend as infinite:
        they cannot bind an answer of that size, and an interior-point method's
        complementarity on them is what keeps it from its tolerances.  The certificate
        judges the answer against the bounds as stated, and a violated one is solved with
        it (:func:`msmpc.solvers.solve_qp`'s fallbacks).
        """
        from dataclasses import replace

        ds = self.d * sigma
        lb, ub = qp.lb / ds, qp.ub / ds
        with np.errstate(invalid="ignore"):
            lb[lb < -FAR_BOUND], ub[ub > FAR_BOUND] = -np.inf, np.inf
        scaled = replace(
            qp,
            P=self.P,
            q=(self.cost / sigma) * (self.d * qp.q),
            A=self.A,
            G=self.G,
            h=self.f * qp.h / sigma,
            lb=lb,
            ub=ub,
            offset=0.0,
            template=None,
            csc_maps=None,
        )
        return scaled, self.e * b / sigma

    def rescaled(self, qp: Any, source: Any = None) -> Equilibration:
        """Return these factors applied to the matrices of ``qp`` (same shapes, new values).

        Any positive diagonal scaling is an exact transformation of the QP, so factors found
        for one set of matrices stay valid for another (only the conditioning differs).
        ``source`` — the QP these factors were computed for: its matrices that ``qp`` shares
        (the same objects) keep their scaled form.
        """
        if qp.P.shape != self.P.shape or qp.A.shape != self.A.shape or qp.G.shape != self.G.shape:
            raise ValidationError("rescaled needs a QP of the same shapes")
        d_exp, e_exp, f_exp = (np.log2(x) for x in (self.d, self.e, self.f))

        def same(name: str) -> bool:
            return source is not None and getattr(qp, name) is getattr(source, name)

        P = self.P
        if not same("P"):
            P = _scaled(qp.P, d_exp, d_exp)
            P = sp.csc_matrix((self.cost * P.data, P.indices, P.indptr), shape=P.shape)
        return Equilibration(
            d=self.d, e=self.e, f=self.f, cost=self.cost, P=P,
            A=self.A if same("A") else _scaled(qp.A, e_exp, d_exp),
            G=self.G if same("G") else _scaled(qp.G, f_exp, d_exp), source=_refs(qp),
        )  # fmt: skip

    def unscale(self, sol: Any, sigma: float) -> Any:
        """Map a :class:`~msmpc.solvers.QPSolution` of the scaled QP back to the original units."""
        from dataclasses import replace

        back = sigma / self.cost
        return replace(
            sol,
            z=sol.z * (self.d * sigma),
            y=sol.y * (self.e * back),
            lam=sol.lam * (self.f * back),
            mu=sol.mu * (back / self.d),
        )


class _BoundedCache:
    """Values by key within a count and a byte budget; the oldest go first (thread-safe)."""

    def __init__(self, max_items: int, max_bytes: int) -> None:
        self.max_items, self.max_bytes = max_items, max_bytes
        self._items: dict[Any, Any] = {}
        self._sizes: dict[Any, int] = {}
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, key: Any) -> Any:
        """Return the value kept for ``key`` (None if none)."""
        return self._items.get(key)

    def put(self, key: Any, value: Any, size: int) -> None:
        """Keep ``value`` (``size`` bytes) unless it alone exceeds the budget."""
        if size > self.max_bytes:
            return
        with self._lock:
            while self._items and (len(self._items) >= self.max_items
                                   or self._bytes + size > self.max_bytes):  # fmt: skip
                oldest = next(iter(self._items))
                del self._items[oldest]
                self._bytes -= self._sizes.pop(oldest)
            if key not in self._items:
                self._items[key], self._sizes[key] = value, size
                self._bytes += size


#: Bytes of index tables each pattern cache keeps (the equilibration's row/column
#: bookkeeping, :func:`unit_balance`'s tables): 64 MB hold the ~200 tail patterns of a
#: shrinking 99-step MSC controller (~0.1 MB each) many times over, and a tree of millions
#: of entries is scaled without its tables being kept.
PATTERN_CACHE_BYTES = 64 * 2**20
_MAX_PATTERNS = 512

#: Row/column bookkeeping of recently seen sparsity patterns (a new design of the same tree
#: has new matrices of the same pattern: only its values are new).
_PATTERNS = _BoundedCache(_MAX_PATTERNS, PATTERN_CACHE_BYTES)


def _pattern_of(M: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray, _Lines, _Lines]:
    """Rows and columns of the nonzero entries of ``M`` and their lines (cached by pattern)."""
    nz = M.data != 0
    key = (M.shape, zlib.crc32(M.indices), zlib.crc32(M.indptr), zlib.crc32(nz))
    hit = _PATTERNS.get(key)
    if hit is not None:
        return hit
    rows, cols = csc_entries(M, nonzero=True)
    out = (rows, cols, _Lines(cols, M.shape[1]), _Lines(rows, M.shape[0]))
    _PATTERNS.put(key, out, rows.nbytes + cols.nbytes + out[2].nbytes() + out[3].nbytes())
    return out


class _Lines:
    """The entries of every line (row or column) of a sparse pattern, for their log ranges.

    ``line`` labels each entry with its line (``size`` lines).  Short lines are read as a
    padded ``(width, size)`` table of entry positions (the pad an appended ±inf), so a
    range is one gather and ``width - 1`` elementwise minima; a pattern with a long line
    (padding over 4x its entries) uses ``reduceat`` over the entries sorted by line.
    """

    def __init__(self, line: np.ndarray, size: int) -> None:
        in_order = line.size < 2 or bool((line[1:] >= line[:-1]).all())  # CSC's columns
        order = np.arange(line.size) if in_order else np.argsort(line, kind="stable")
        sorted_line = line[order]
        count = np.bincount(line, minlength=size)
        width = int(count.max(initial=0))
        self.size, self.padded = size, width * size <= 4 * line.size + 64
        if self.padded:
            first = np.cumsum(count) - count  # each line's first position in sorted order
            self.table = np.full((width, size), line.size)
            self.table[np.arange(line.size) - first[sorted_line], sorted_line] = order
        else:
            self.order = order
            self.starts, self.ids = _starts(sorted_line)

    def nbytes(self) -> int:
        """Return the bytes of the index arrays held."""
        return sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray))

    def ranges(self, log: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-line (min, max) of ``log`` (one value per entry); (+inf, -inf) on empty lines."""
        if not self.padded:
            return _reduce(log[self.order], self.starts, self.ids, self.size)
        if not self.table.shape[0]:
            return np.full(self.size, np.inf), np.full(self.size, -np.inf)
        lo = np.minimum.reduce(np.append(log, np.inf)[self.table], axis=0)
        hi = np.maximum.reduce(np.append(log, -np.inf)[self.table], axis=0)
        return lo, hi


class _LogMagnitudes:
    """log2 magnitudes of a sparse matrix's nonzero entries, rescaled in place.

    All factors are powers of two, so a sweep adds integer exponents to the entries'
    logarithms; a line's range is read through the pattern's :class:`_Lines`.
    """

    def __init__(self, M: sp.csc_matrix) -> None:
        self.log = _log_entries(M)
        self.shape = M.shape
        self.rows, self.cols, self._columns, self._row_lines = _pattern_of(M)

    def scale(self, row_exp: np.ndarray, col_exp: np.ndarray) -> None:
        self.log += row_exp[self.rows] + col_exp[self.cols]

    def column_range(self) -> tuple[np.ndarray, np.ndarray]:
        return self._columns.ranges(self.log)

    def row_range(self) -> tuple[np.ndarray, np.ndarray]:
        return self._row_lines.ranges(self.log)


def _check_qp(qp: Any, name: str = "qp") -> None:
    """Raise a clear error unless ``qp`` is an assembled tree QP."""
    from .assembly import TreeQP

    if not isinstance(qp, TreeQP):
        raise ValidationError(
            f"{name} must be a TreeQP from msmpc.qp.assemble, got {type(qp).__name__}"
        )


def _starts(sorted_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start positions and ids of the runs of equal values in a sorted array."""
    if sorted_ids.size == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    starts = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
    return starts, sorted_ids[starts]


def _reduce(log, starts, ids, size):
    """Per-line (min, max) of log magnitudes; (+inf, -inf) for empty lines."""
    lo, hi = np.full(size, np.inf), np.full(size, -np.inf)
    if starts.size:
        lo[ids] = np.minimum.reduceat(log, starts)
        hi[ids] = np.maximum.reduceat(log, starts)
    return lo, hi


def _exponent(lo: np.ndarray, hi: np.ndarray, geometric: bool) -> np.ndarray:
    r"""Integer power-of-two exponent per row or column (0 for empty ones).

    Geometric: :math:`-	frac14 \log_2(\min \cdot \max)` — centres the magnitudes of the
    line on one (half a step, as the scaling acts from both sides of the KKT matrix).
    Otherwise Ruiz: :math:`-	frac12 \log_2 \max`.
    """
    out = np.zeros(hi.shape)
    ok = np.isfinite(hi)
    size = 0.5 * (lo[ok] + hi[ok]) if geometric else hi[ok]
    out[ok] = np.round(-0.5 * size)
    return out


def _power_of_two(value: float) -> float:
    return float(np.exp2(np.round(np.log2(value))))


def _scaled(M: sp.csc_matrix, row_exp: np.ndarray, col_exp: np.ndarray) -> sp.csc_matrix:
    """``diag(2^row_exp) M diag(2^col_exp)`` with ``M``'s pattern (exact, zeros kept)."""
    data = _scaled_data(M.data, *csc_entries(M), row_exp, col_exp)
    return sp.csc_matrix((data, M.indices, M.indptr), shape=M.shape)


def _scaled_data(data, rows, cols, row_exp: np.ndarray, col_exp: np.ndarray) -> np.ndarray:
    """Entries ``data`` at ``(rows, cols)`` times ``2^(row_exp + col_exp)`` (exact)."""
    return np.ldexp(data, (row_exp[rows] + col_exp[cols]).astype(np.int64))


def _grouped(lo: np.ndarray, hi: np.ndarray, groups: list[np.ndarray]):
    """Column ranges with every group (columns of one unit) set to the group's range."""
    for idx in groups:
        flat = idx.reshape(-1, idx.shape[-1])
        lo[flat], hi[flat] = lo[flat].min(axis=0), hi[flat].max(axis=0)
    return lo, hi


def _unit_groups(qp: Any) -> list[np.ndarray]:
    """Variables that share a physical unit: each state component, each input component.

    Scaling them with one factor keeps the equilibration unique (the initial states, fixed
    by their rows alone, otherwise keep a factor of their own) and exact under a change of
    units.  (Factors per stage would follow an unstable plant's growth, but in tests they
    balance worse: the geometric sweeps then trade state scale against input scale.)
    """
    n = qp.P.shape[0]
    groups = [arr for arr in (qp.index.x, qp.index.u) if arr.size]
    if any(arr.max() >= n for arr in groups):
        return []  # a sub-QP carrying its parent's index: no unit information
    return groups


def _kkt_column_range(P, A, G):
    """Column ranges of the constraint matrices; the Hessian's only for columns without any.

    The cost has its own factor :math:`c`: a Hessian entry balanced against constraint
    entries would tie the variables' scale to the (arbitrary) scale of the cost.
    """
    lo, hi = A.column_range()
    if G.shape[0]:
        g_lo, g_hi = G.column_range()
        lo, hi = np.minimum(lo, g_lo), np.maximum(hi, g_hi)
    free = ~np.isfinite(hi)
    if free.any():
        p_lo, p_hi = P.column_range()
        lo[free], hi[free] = 0.5 * p_lo[free], 0.5 * p_hi[free]
    return lo, hi


def _sweeps(P, A, G, groups, iterations, start=None):
    """Geometric sweeps, then Ruiz sweeps: accumulated exponents of (d, e, f).

    Geometric scaling first evens out the spread of every row and column (an ∞-norm
    equilibrium alone is not unique: a row can balance on one large entry while the
    physically coupled entries stay tiny); Ruiz then brings the largest entries to one.
    From ``start`` (the exponents of a QP of the same pattern) only Ruiz sweeps run.
    """
    Pm, Am, Gm = _LogMagnitudes(P), _LogMagnitudes(A), _LogMagnitudes(G)
    d, e, f = np.zeros(P.shape[0]), np.zeros(A.shape[0]), np.zeros(G.shape[0])
    first = 0
    if start is not None:
        d, e, f = (x.copy() for x in start)
        Pm.scale(d, d), Am.scale(e, d), Gm.scale(f, d)
        first = iterations
    for sweep in range(first, 2 * iterations):
        geometric = sweep < iterations
        dd, de, df = _sweep(Pm, Am, Gm, groups, geometric)
        if not (dd.any() or de.any() or df.any()):
            if geometric:
                continue
            break
        d, e, f = d + dd, e + de, f + df
        Pm.scale(dd, dd), Am.scale(de, dd), Gm.scale(df, dd)
    return d, e, f


def state_growth(qp: Any) -> float:
    r""":math:`\log_2` of the largest state-transition norm :math:`\max_{s,k} \|\Phi^s_k\|_\infty`.

    :math:`\Phi^s_k = A^s_{k-1} \cdots A^s_0` is scenario s's state transition: an
    unstable plant's states grow by it over the horizon (A = 1.5 I over 100 stages: 4e17),
    which no balancing of the matrix entries can see — its rows are balanced.  0 when
    ``qp`` carries no problem (a sub-QP) or nothing grows.
    """
    _check_qp(qp)
    template = qp.template
    if template is None:
        return 0.0
    A = template.problem.A  # (S, N, nx, nx)
    phi = np.broadcast_to(np.eye(A.shape[-1]), A.shape[:1] + A.shape[2:]).copy()
    largest, log_size = 0.0, 0.0
    for k in range(A.shape[1]):
        phi = A[:, k] @ phi
        size = float(np.abs(phi).sum(axis=2).max())
        if not np.isfinite(size) or size == 0.0:
            break  # nilpotent: later states are driven by the inputs alone
        phi /= size  # normalised, so the product stays finite; its log size accumulates
        log_size += np.log2(size)
        largest = max(largest, log_size)
    return largest


def _sweep(Pm, Am, Gm, groups, geometric):
    """Exponents of one sweep for columns, equality rows and inequality rows."""
    dd = _exponent(*_grouped(*_kkt_column_range(Pm, Am, Gm), groups), geometric)
    return dd, _exponent(*Am.row_range(), geometric), _exponent(*Gm.row_range(), geometric)


def is_well_scaled(qp: Any, *, cost_limit: float = SMALL_COST) -> bool:
    """Whether PIQP gets ``qp`` as it is: one pass over its entries and bounds.

    True when one geometric sweep moves no row or column by more than
    :data:`WELL_SCALED`, the cost factor is at most ``cost_limit`` (default
    :data:`SMALL_COST`; an active-set method, indifferent to the cost's scale up to its
    dual tolerance, is judged with a larger one), every state and input component with a
    finite nonzero bound has its largest one in ``[SMALL_BOUND, LARGE_BOUND]``.
    """
    _check_qp(qp)
    if not isinstance(cost_limit, (int, float)) or not cost_limit >= 1.0:
        raise ValidationError(f"cost_limit must be a number >= 1, got {cost_limit!r}")
    Pm, Am, Gm = _LogMagnitudes(qp.P), _LogMagnitudes(qp.A), _LogMagnitudes(qp.G)
    steps = _sweep(Pm, Am, Gm, _unit_groups(qp), True)
    if max(np.abs(x).max(initial=0.0) for x in steps) > np.log2(WELL_SCALED):
        return False
    if _cost_factor(qp.P.data, qp.q) > cost_limit:
        return False
    for idx in _unit_groups(qp):
        flat = idx.reshape(-1, idx.shape[-1])  # (scenarios x stages, components)
        size = np.abs(np.concatenate([qp.lb[flat], qp.ub[flat]]))
        size[~np.isfinite(size)] = 0.0  # infinite and zero bounds carry no magnitude
        largest = size.max(axis=0)
        if ((largest > 0) & ((largest < SMALL_BOUND) | (largest > LARGE_BOUND))).any():
            return False
    return True


def _cost_factor(hessian: np.ndarray, q: np.ndarray) -> float:
    """``1 / max |P|`` (``1 / max |q|`` without Hessian; 1 if both vanish), a power of two.

    ``hessian``: the stored entries of ``P``.
    """
    size = float(np.abs(hessian).max(initial=0.0))
    if size <= _TINY:
        size = float(np.abs(q).max(initial=0.0))
    return _power_of_two(float(np.clip(1.0 / size, 2.0**-40, 2.0**40))) if size > _TINY else 1.0


def equilibrate(
    qp: Any, *, iterations: int = RUIZ_ITERATIONS, like: Equilibration | None = None
) -> Equilibration:
    """Ruiz and cost factors of ``qp`` (a :class:`~msmpc.qp.TreeQP`).

    Every factor is a power of two, so scaling and unscaling are exact in floating point.
    A state or input component shares its factor across scenarios (:func:`_unit_groups`).
    The cost factor is ``1 / max |entry|`` of the scaled Hessian, or for a QP without
    Hessian ``1 / ||D q||_inf`` (1 when both vanish), within :math:`[2^{-40}, 2^{40}]`.
    ``like`` — the equilibration of a QP with the same pattern (the previous design point
    of a parameter sweep) — is the starting point: then only Ruiz sweeps adjust it.
    """
    _check_qp(qp)
    if like is not None and not isinstance(like, Equilibration):
        raise ValidationError(f"like must be an Equilibration or None, got {type(like).__name__}")
    integer = isinstance(iterations, (int, np.integer)) and not isinstance(iterations, bool)
    if not integer or iterations < 1:
        raise ValidationError(f"iterations must be an integer >= 1, got {iterations!r}")
    if like is None:
        return _recent_equilibration(qp, int(iterations))
    return _equilibrated(qp, int(iterations), like)


#: The last few equilibrations computed from no starting point, by their matrices'
#: identity: a fallback chain equilibrates one QP for several solves (other scaling,
#: tight, the infeasibility check's re-solve), the same computation each time.
_RECENT = _BoundedCache(8, 64 * 2**20)


def _recent_equilibration(qp: Any, iterations: int) -> Equilibration:
    """:func:`equilibrate` from no start, kept for as long as the matrices are these."""
    mats = (qp.P, qp.A, qp.G)
    key = (*(id(m) for m in mats), iterations)
    hit = _RECENT.get(key)
    if hit is not None and all(r() is m for r, m in zip(hit.source, mats, strict=True)):
        return hit
    out = _equilibrated(qp, iterations, None)
    if len(out.source) == 3:  # matrices that take weak references only
        _RECENT.put(key, out, _equilibration_bytes(out))
    return out


def _equilibration_bytes(eq: Equilibration) -> int:
    arrays = [eq.d, eq.e, eq.f, *(a for M in (eq.P, eq.A, eq.G)
                                  for a in (M.data, M.indices, M.indptr))]  # fmt: skip
    return sum(a.nbytes for a in arrays)


def _equilibrated(qp: Any, iterations: int, like: Equilibration | None) -> Equilibration:
    """Run the Ruiz sweeps of :func:`equilibrate` (``like``: their start, or None)."""
    start = None
    if like is not None and like.P.shape == qp.P.shape and like.A.shape == qp.A.shape:
        if like.G.shape == qp.G.shape and like.A.nnz == qp.A.nnz:
            start = tuple(np.log2(x) for x in (like.d, like.e, like.f))
    d_exp, e_exp, f_exp = _sweeps(qp.P, qp.A, qp.G, _unit_groups(qp), iterations, start)
    P = _scaled(qp.P, d_exp, d_exp)
    d = np.exp2(d_exp)
    cost = _cost_factor(P.data, d * qp.q)
    P = sp.csc_matrix((cost * P.data, P.indices, P.indptr), shape=P.shape)
    return Equilibration(
        d=d, e=np.exp2(e_exp), f=np.exp2(f_exp), cost=cost, P=P,
        A=_scaled(qp.A, e_exp, d_exp), G=_scaled(qp.G, f_exp, d_exp), source=_refs(qp),
    )  # fmt: skip


def _refs(qp: Any) -> tuple:
    """Weak references to ``qp``'s matrices (empty for matrices that take none)."""
    try:
        return tuple(weakref.ref(m) for m in (qp.P, qp.A, qp.G))
    except TypeError:
        return ()


@dataclass(frozen=True, eq=False)
class Balance:
    r"""Balanced units of a QP's matrices: the frame in which the certificate measures.

    :math:`z = D \tilde z`, equality rows scaled by :math:`E`, inequality rows by
    :math:`F`, the cost by :math:`c` — the factors of :func:`unit_balance` (alternating
    centring of the units' columns and the rows, one factor per state or input
    component).  A change of the user's units (states, inputs or cost multiplied by any
    factors) changes these factors by the inverse factors, up to the powers of two they
    are rounded to, so ratios measured in balanced units are the same in every unit system.

    Attributes
    ----------
    d, e, f : ndarray
        Column, equality-row and inequality-row factors.
    cost : float
        Cost factor (1 / largest entry of :math:`DPD`; for an LP, of :math:`Dq`).
    has_hessian : bool
        Whether ``P`` has a nonzero entry.
    """

    d: np.ndarray
    e: np.ndarray
    f: np.ndarray
    cost: float
    has_hessian: bool


def unit_groups(qp: Any) -> list[np.ndarray]:
    """Return the variables of each state and each input component of a tree QP."""
    return _unit_groups(qp)


def unit_balance(
    P: sp.csc_matrix,
    A: sp.csc_matrix,
    G: sp.csc_matrix,
    q: np.ndarray,
    groups: Any = (),
    passes: int = 4,
) -> Balance:
    """Balanced units by alternating passes: centre every unit's columns, then every row.

    The certificate's frame (:mod:`msmpc.qp.certificate`), computed for every set of QP
    matrices a controller meets, so it must be cheap: a pass over the columns sets each
    unit group's factor to the inverse geometric centre of its constraint entries (a full
    step), a pass over the scaled rows does the same for every row, ``passes`` times (or
    until nothing moves).  A change of a unit by any factor moves its entries by that
    factor and its factor by the inverse at every pass, so balanced values are the same in
    every unit system (to the powers of two they are rounded to) — up to one common factor
    for all states and inputs, which the certificate's ratios do not see.  Not a
    conditioning transform: :func:`equilibrate` is the backends' one.

    The index tables of a pattern (and its unit groups) are built once and cached, so a
    QP of a known pattern costs a few array operations per pass (~0.1 ms for the 836
    variables of a 69-step MSC tail, against 0.27 ms by per-matrix ``reduceat``); the
    exponents are those of the passes written on dense matrices, to the bit
    (``tests/test_unit_balance.py``).
    """
    pat = _balance_pattern(P, A, G, groups)
    k_log = np.concatenate([_log_entries(A), _log_entries(G)])
    p_log = _log_entries(P)
    d_exp, k_exp = np.zeros(P.shape[0]), np.zeros(A.shape[0] + G.shape[0])
    for _ in range(passes):  # alternate: centre the units' columns, then the rows
        lo, hi = pat.k_columns.ranges(k_log)
        if pat.p_columns is not None:  # columns without constraint entries: P's, halved
            p_lo, p_hi = pat.p_columns.ranges(p_log)
            lo[pat.free], hi[pat.free] = 0.5 * p_lo[pat.free], 0.5 * p_hi[pat.free]
        g_lo = np.minimum.reduceat(lo[pat.group_order], pat.group_starts)
        g_hi = np.maximum.reduceat(hi[pat.group_order], pat.group_starts)
        dd = _centre(g_lo, g_hi)[pat.group_of]
        p_log += dd[pat.p_rows] + dd[pat.p_cols]
        k_log += dd[pat.k_cols]
        dk = _centre(*pat.k_row_lines.ranges(k_log))
        k_log += dk[pat.k_rows]
        d_exp, k_exp = d_exp + dd, k_exp + dk
        if not (dd.any() or dk.any()):
            break
    d = np.exp2(d_exp)
    hessian = _scaled_data(P.data, pat.p_all_rows, pat.p_all_cols, d_exp, d_exp)
    return Balance(
        d=d, e=np.exp2(k_exp[: A.shape[0]]), f=np.exp2(k_exp[A.shape[0]:]),
        cost=_cost_factor(hessian, d * q),
        has_hessian=bool(np.abs(P.data).max(initial=0.0) > _TINY),
    )  # fmt: skip


@dataclass(frozen=True, eq=False)
class _BalancePattern:
    """Index bookkeeping of :func:`unit_balance` for one pattern of ``P``, ``[A; G]``, groups.

    ``k_*``: the nonzero entries of ``[A; G]`` (G's rows after A's; A's entries, then G's,
    each in storage order) with their rows, columns and lines; ``p_*``: ``P``'s nonzero
    entries (``p_all_*``: every stored entry); ``free``: the columns without an entry in
    ``[A; G]``; ``group_of``: every column's unit group (its own for ungrouped ones), with
    the columns in group order and the groups' starts.
    """

    k_rows: np.ndarray
    k_cols: np.ndarray
    k_columns: _Lines
    k_row_lines: _Lines
    p_rows: np.ndarray
    p_cols: np.ndarray
    p_columns: _Lines | None  # only with free columns
    p_all_rows: np.ndarray
    p_all_cols: np.ndarray
    free: np.ndarray
    group_of: np.ndarray
    group_order: np.ndarray
    group_starts: np.ndarray

    def nbytes(self) -> int:
        """Return the bytes of the arrays held (what the cache counts)."""
        lines = (self.k_columns, self.k_row_lines, self.p_columns)
        return sum(v.nbytes for v in vars(self).values() if isinstance(v, np.ndarray)) + sum(
            x.nbytes() for x in lines if x is not None
        )


_BALANCE_PATTERNS = _BoundedCache(_MAX_PATTERNS, PATTERN_CACHE_BYTES)


def _log_entries(M: sp.csc_matrix) -> np.ndarray:
    """log2 magnitudes of ``M``'s nonzero entries, in its storage order."""
    return np.log2(np.abs(M.data[M.data != 0]))


def _balance_pattern(P, A, G, groups: Any) -> _BalancePattern:
    """Return the (cached) :class:`_BalancePattern` of these matrices' patterns and groups."""
    groups = [np.asarray(idx) for idx in groups]
    mats = (P, A, G)
    arrays = [M.data != 0 for M in mats] + [x for M in mats for x in (M.indices, M.indptr)]
    key = (P.shape, A.shape, G.shape, *(zlib.crc32(np.ascontiguousarray(x)) for x in arrays),
           *((g.shape, zlib.crc32(np.ascontiguousarray(g))) for g in groups))  # fmt: skip
    hit = _BALANCE_PATTERNS.get(key)
    if hit is None:
        hit = _build_balance_pattern(P, A, G, groups)
        _BALANCE_PATTERNS.put(key, hit, hit.nbytes())
    return hit


def _build_balance_pattern(P, A, G, groups: list[np.ndarray]) -> _BalancePattern:
    """Build the index tables of :class:`_BalancePattern` (no values are read but zeros)."""
    n = P.shape[0]
    a_rows, a_cols = csc_entries(A, nonzero=True)
    g_rows, g_cols = csc_entries(G, nonzero=True)
    k_rows = np.concatenate([a_rows, g_rows + A.shape[0]])
    k_cols = np.concatenate([a_cols, g_cols])
    p_rows, p_cols = csc_entries(P, nonzero=True)
    free = np.flatnonzero(np.bincount(k_cols, minlength=n) == 0)
    label = np.arange(n) + n * (len(groups) + 1)  # ungrouped columns: a group of their own
    for gid, idx in enumerate(groups):
        flat = idx.reshape(-1, idx.shape[-1])
        label[flat] = gid * n + np.arange(flat.shape[1])
    group_order = np.argsort(label, kind="stable")
    group_starts, _ = _starts(label[group_order])
    group_of = np.empty(n, dtype=np.intp)  # labels renumbered 0, 1, ... in sorted order
    group_of[group_order] = np.repeat(np.arange(group_starts.size), np.diff(np.r_[group_starts, n]))
    return _BalancePattern(
        k_rows, k_cols, _Lines(k_cols, n), _Lines(k_rows, A.shape[0] + G.shape[0]),
        p_rows, p_cols, _Lines(p_cols, n) if free.size else None, *csc_entries(P),
        free, group_of, group_order, group_starts,
    )  # fmt: skip


def _centre(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Power-of-two exponents that centre each line's log range on 0 (0 for empty lines)."""
    out = np.zeros(hi.shape)
    ok = np.isfinite(hi)
    out[ok] = np.round(-0.5 * (lo[ok] + hi[ok]))
    return out
