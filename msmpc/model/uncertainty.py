r"""Polytopic uncertainty sets: axis-aligned boxes and general H-polytopes.

Robust multi-stage MPC for a linear system whose parameters lie in a polytope
:math:`\mathcal P` only needs the vertices of :math:`\mathcal P` as scenarios (for
parameters entering the dynamics affinely this is exact; otherwise it is the usual
vertex approximation).  Both sets here enumerate their vertices, test membership and draw
seeded uniform samples.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import as_array, check_finite, keywords_checked, positive_int
from ..errors import ShapeError, ValidationError

__all__ = ["Box", "Polytope"]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


#: Box.vertices refuses more than 2**MAX_VERTEX_DIMS vertices (before allocating).
MAX_VERTEX_DIMS = 20
#: Largest sample array (bytes) that sample() will allocate.
MAX_SAMPLE_BYTES = 2**31


def _sample_count(n: Any, dim: int) -> int:
    n = positive_int("n", n)
    size = n * dim * 8
    if size > MAX_SAMPLE_BYTES:
        raise ValidationError(
            f"sample(n={n}) of dimension {dim} needs {size / 2**30:.1f} GiB, more than "
            f"{MAX_SAMPLE_BYTES / 2**30:.0f} GiB; draw in batches with one Generator as seed"
        )
    return n


def _sample_triangulation(verts: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Exact uniform samples of conv(verts): volume-weighted simplices, Dirichlet points."""
    import scipy.spatial

    tri = scipy.spatial.Delaunay(verts)
    simplices = verts[tri.simplices]  # (m, d+1, d)
    edges = simplices[:, 1:] - simplices[:, :1]
    vol = np.abs(np.linalg.det(edges))
    pick = rng.choice(len(vol), size=n, p=vol / vol.sum())
    bary = rng.dirichlet(np.ones(verts.shape[1] + 1), size=n)
    return np.einsum("nk,nkd->nd", bary, simplices[pick])


def _points(name: str, points: Any, dim: int) -> tuple[np.ndarray, bool]:
    pts = check_finite(name, as_array(name, points))
    single = pts.ndim == 1
    pts = np.atleast_2d(pts)
    if pts.ndim != 2 or pts.shape[1] != dim:
        raise ShapeError(f"{name} must have shape ({dim},) or (n, {dim}), got {pts.shape}")
    return pts, single


@keywords_checked
@dataclass(frozen=True, eq=False)
class Box:
    r"""Axis-aligned box :math:`\{q : \ell \le q \le u\}`.

    Parameters
    ----------
    lower, upper : array_like, shape (d,)
        Finite bounds with ``lower <= upper`` element-wise (equal bounds give a degenerate,
        lower-dimensional box).
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        lo = check_finite("lower", as_array("lower", self.lower, ndim=1))
        up = check_finite("upper", as_array("upper", self.upper, ndim=1))
        if lo.shape != up.shape or lo.size == 0:
            raise ShapeError(
                f"lower and upper must be non-empty and of equal shape, got {lo.shape} "
                f"and {up.shape}"
            )
        bad = np.flatnonzero(lo > up)
        if bad.size:
            raise ValidationError(
                f"empty Box: lower > upper in dimension(s) {bad.tolist()} "
                f"(lower={lo[bad].tolist()}, upper={up[bad].tolist()})"
            )
        object.__setattr__(self, "lower", _frozen(lo))
        object.__setattr__(self, "upper", _frozen(up))

    @classmethod
    def from_std(cls, mean: Any, std: Any, k_s: float = 3.0) -> Box:
        r"""Crisp set :math:`\mu \pm k_s \sigma` of a vector of Gaussian quantities.

        Parameters
        ----------
        mean, std : array_like, shape (d,)
            Means and standard deviations (std >= 0).
        k_s : float
            Constraint shift index (half-width in standard deviations), >= 0.
        """
        mu = check_finite("mean", as_array("mean", mean, ndim=1))
        sigma = check_finite("std", as_array("std", std, ndim=1))
        if sigma.shape != mu.shape:
            raise ShapeError(f"std must have the shape of mean {mu.shape}, got {sigma.shape}")
        if np.any(sigma < 0):
            raise ValidationError(f"std must be >= 0, got {sigma.tolist()}")
        if (
            isinstance(k_s, bool)
            or not isinstance(k_s, (int, float, np.integer, np.floating))
            or not np.isfinite(k_s)
            or k_s < 0
        ):
            raise ValidationError(f"k_s must be a finite number >= 0, got {k_s!r}")
        return cls(lower=mu - k_s * sigma, upper=mu + k_s * sigma)

    @property
    def dim(self) -> int:
        """Dimension d of the parameter space."""
        return self.lower.size

    @property
    def center(self) -> np.ndarray:
        r"""Centre :math:`(\ell + u)/2`."""
        return 0.5 * (self.lower + self.upper)

    def vertices(self) -> np.ndarray:
        """Vertices in lexicographic order (first dimension slowest, lower before upper).

        Dimensions with ``lower == upper`` contribute one value, so a box with ``m``
        non-degenerate dimensions has ``2**m`` vertices.

        Returns
        -------
        ndarray, shape (2**m, d)
        """
        m = int(np.sum(self.lower != self.upper))
        if m > MAX_VERTEX_DIMS:
            raise ValidationError(
                f"Box.vertices: {m} non-degenerate dimensions give 2**{m} = {2**m} vertices, "
                f"more than 2**{MAX_VERTEX_DIMS}; use samples (Box.sample) instead of vertices"
            )
        axes = [
            (lo,) if lo == up else (lo, up)
            for lo, up in zip(self.lower.tolist(), self.upper.tolist(), strict=True)
        ]
        return np.array(list(itertools.product(*axes)), dtype=float)

    def contains(self, points: Any, tol: float = 0.0) -> np.ndarray | bool:
        """Whether each point lies in the box (within ``tol``).

        Parameters
        ----------
        points : array_like (dim,) or (n, dim)
            One point or many.
        tol : float
            Allowed excess over the bounds.
        """
        pts, single = _points("points", points, self.dim)
        inside = np.all((pts >= self.lower - tol) & (pts <= self.upper + tol), axis=1)
        return bool(inside[0]) if single else inside

    def sample(self, n: int, seed: int | np.random.Generator | None = None) -> np.ndarray:
        """``n`` independent uniform samples, reproducible for a given ``seed``.

        Parameters
        ----------
        n : int
            Number of samples.
        seed : int, Generator or None
            Seed of the draw (the same seed gives the same samples).
        """
        n = _sample_count(n, self.dim)
        rng = np.random.default_rng(seed)
        return self.lower + (self.upper - self.lower) * rng.random((n, self.dim))

    def to_polytope(self) -> Polytope:
        r"""Return the set in half-space form :math:`[I; -I] q \le [u; -\ell]`."""
        eye = np.eye(self.dim)
        return Polytope(H=np.vstack([eye, -eye]), h=np.concatenate([self.upper, -self.lower]))


#: A polytope filling less of its bounding box than this is sampled by triangulation, not
#: by rejection (``Polytope.sample``, and ``sample_parameters``' Sobol points).
THIN_FILL = 0.05


@keywords_checked
@dataclass(frozen=True, eq=False)
class Polytope:
    r"""Bounded polytope in half-space form :math:`\{q : H q \le h\}`.

    Parameters
    ----------
    H : array_like, shape (m, d)
        Half-space normals (one row per constraint).
    h : array_like, shape (m,)
        Right-hand sides.

    Notes
    -----
    The set must be bounded and have a non-empty interior; both are checked at construction
    (a Chebyshev-centre linear program on rows normalised to unit length), so an empty or
    unbounded set raises :class:`~msmpc.errors.ValidationError` at once.
    """

    H: np.ndarray
    h: np.ndarray

    def __post_init__(self) -> None:
        H = check_finite("H", as_array("H", self.H, ndim=2))
        h = check_finite("h", as_array("h", self.h, ndim=1))
        if H.shape[0] != h.shape[0] or H.shape[0] == 0 or H.shape[1] == 0:
            raise ShapeError(
                f"H must have shape (m, d) and h shape (m,), got {H.shape} and {h.shape}"
            )
        object.__setattr__(self, "H", _frozen(H))
        object.__setattr__(self, "h", _frozen(h))
        self._chebyshev()  # raises on empty / unbounded sets

    @property
    def dim(self) -> int:
        """Dimension d of the parameter space."""
        return self.H.shape[1]

    def _scaled(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Rows normalised to unit length and ``h`` divided by its largest entry ``s``.

        The linear programs below then see a set of size about one whatever the units, so
        tiny and huge (but well-proportioned) polytopes are judged alike.
        """
        big = np.abs(self.H).max(axis=1)  # row norms without overflow at 1e200
        with np.errstate(invalid="ignore", divide="ignore"):
            norms = big * np.linalg.norm(self.H / np.where(big > 0, big, 1.0)[:, None], axis=1)
        if np.any(norms == 0):
            raise ValidationError("Polytope has a zero row in H (a constraint 0 <= h_i)")
        hn = self.h / norms
        scale = float(np.max(np.abs(hn)))
        scale = scale if scale > 0 else 1.0
        return self.H / norms[:, None], hn / scale, scale

    def _chebyshev(self) -> tuple[np.ndarray, float]:
        """Chebyshev centre and radius; raises if the set is empty, flat or unbounded."""
        import scipy.optimize

        Hn, hn, scale = self._scaled()
        c = np.zeros(self.dim + 1)
        c[-1] = -1.0
        res = scipy.optimize.linprog(
            c,
            A_ub=np.column_stack([Hn, np.ones(len(hn))]),
            b_ub=hn,
            bounds=[(None, None)] * self.dim + [(0, None)],
            method="highs",
        )
        if res.status == 3:
            raise ValidationError("Polytope is unbounded: H q <= h must describe a bounded set")
        if res.status != 0:
            raise ValidationError(f"Polytope is empty: H q <= h has no solution ({res.message})")
        radius = float(res.x[-1])
        if radius <= 1e-10:
            raise ValidationError(
                "Polytope is empty or has no interior (Chebyshev radius "
                f"{radius * scale:.3g} at the set's scale {scale:.3g}); if it is a thin set far "
                "from the origin, shift the coordinates"
            )
        self._bounds_lp()  # raises if some direction is unbounded
        return res.x[:-1] * scale, radius * scale

    def _bounds_lp(self) -> tuple[np.ndarray, np.ndarray]:
        import scipy.optimize

        Hn, hn, scale = self._scaled()
        lo = np.empty(self.dim)
        up = np.empty(self.dim)
        for i in range(self.dim):
            for sign, out in ((1.0, lo), (-1.0, up)):
                c = np.zeros(self.dim)
                c[i] = sign
                res = scipy.optimize.linprog(
                    c, A_ub=Hn, b_ub=hn, bounds=[(None, None)] * self.dim, method="highs"
                )
                if res.status == 3:
                    raise ValidationError(
                        f"Polytope is unbounded along dimension {i}: H q <= h must be bounded"
                    )
                out[i] = res.x[i] * scale
        return lo, up

    def bounding_box(self) -> Box:
        """Smallest axis-aligned box containing the polytope (2·d linear programs)."""
        lo, up = self._bounds_lp()
        return Box(lower=lo, upper=up)

    def vertices(self) -> np.ndarray:
        """Vertices by :class:`scipy.spatial.HalfspaceIntersection` (rows sorted lexicographically).

        Returns
        -------
        ndarray, shape (n_vertices, d)
        """
        import scipy.spatial

        centre, _ = self._chebyshev()
        if self.dim == 1:
            box = self.bounding_box()
            return np.unique(np.array([box.lower, box.upper]), axis=0)
        Hn, hn, size = self._scaled()  # of order one: Qhull's tolerances are absolute
        halfspaces = np.column_stack([Hn, -hn])
        try:
            hs = scipy.spatial.HalfspaceIntersection(halfspaces, centre / size)
        except scipy.spatial.QhullError as exc:
            raise ValidationError(
                f"Polytope vertices could not be enumerated ({str(exc).splitlines()[0]}); "
                "the set is too thin or badly proportioned — rescale its coordinates"
            ) from exc
        pts = hs.intersections * size
        span = float(np.max(np.ptp(pts, axis=0)))  # the set's own size, not 1 (scale-aware)
        scale = span if span > 0 else 1.0
        keys = np.round((pts - pts.min(axis=0)) / scale, 9)
        _, idx = np.unique(keys, axis=0, return_index=True)  # drop repeated intersections
        order = np.lexsort(keys[idx].T[::-1])  # first column is the primary key
        return pts[idx][order]

    def contains(self, points: Any, tol: float = 1e-12) -> np.ndarray | bool:
        r"""Whether each point satisfies :math:`H q \le h + tol`.

        Parameters
        ----------
        points : array_like (dim,) or (n, dim)
            One point or many.
        tol : float
            Allowed excess over the faces.
        """
        pts, single = _points("points", points, self.dim)
        inside = np.all(pts @ self.H.T <= self.h + tol, axis=1)
        return bool(inside[0]) if single else inside

    def box_fill(self) -> float:
        """Volume of the polytope over that of its bounding box (1 in one dimension)."""
        import scipy.spatial

        if self.dim == 1:
            return 1.0
        box = self.bounding_box()
        hull = scipy.spatial.ConvexHull(self.vertices() - box.lower)
        return float(hull.volume / np.prod(box.upper - box.lower))

    def sample(self, n: int, seed: int | np.random.Generator | None = None) -> np.ndarray:
        """``n`` exact uniform samples, reproducible per seed.

        Rejection from the bounding box where the polytope fills at least 5 % of it (a
        bounded number of batches); otherwise — thin or high-dimensional sets such as a
        12-D simplex, where rejection would practically never accept — a Delaunay
        triangulation of the vertices, a simplex drawn with probability proportional to
        its volume and a flat Dirichlet point inside it (exactly uniform).

        Parameters
        ----------
        n : int
            Number of samples.
        seed : int, Generator or None
            Seed of the draw (the same seed gives the same samples).
        """
        n = _sample_count(n, self.dim)
        rng = np.random.default_rng(seed)
        box = self.bounding_box()
        width = box.upper - box.lower
        verts = self.vertices()
        if self.box_fill() < THIN_FILL:
            return _sample_triangulation(verts, n, rng)
        out: list[np.ndarray] = []
        count = 0
        for _ in range(1000):
            cand = box.lower + width * rng.random((max(2 * n, 64), self.dim))
            keep = cand[self.contains(cand)]
            out.append(keep)
            count += keep.shape[0]
            if count >= n:
                return np.concatenate(out)[:n]
        raise ValidationError(  # pragma: no cover - fill >= 5 % makes this vanishingly rare
            f"Polytope.sample accepted only {count} of the requested {n} points"
        )
