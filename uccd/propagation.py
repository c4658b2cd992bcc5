r"""Uncertainty propagation: Monte Carlo and non-intrusive generalised polynomial chaos.

Inputs are independent random variables, each mapped from a *standard* variable :math:`z`:

=================  ========================  ========  ===========================
input              standard variable         family    physical value
=================  ========================  ========  ===========================
``Normal(m, s)``   :math:`z\sim N(0,1)`      Hermite   :math:`m + s z`
``Uniform(a, b)``  :math:`z\sim U(-1,1)`     Legendre  :math:`(a+b)/2 + (b-a) z/2`
``Gamma(k, θ)``    :math:`z\sim\Gamma(k,1)`  Laguerre  :math:`\text{loc} + θ z`
``Beta(α, β)``     :math:`z\in[-1,1]`        Jacobi    :math:`a + (b-a)(z+1)/2`
=================  ========================  ========  ===========================

**Monte Carlo** (:func:`sample`, :func:`mc_estimate`): plain random, scrambled Sobol or Latin
hypercube points (:mod:`scipy.stats.qmc`) through the inverse CDFs; unbiased mean and variance
with their standard errors :math:`s/\sqrt n` and
:math:`\sqrt{(m_4 - s^4 (n-3)/(n-1))/n}`.

**Polynomial chaos** (:class:`PolynomialChaos`): orthonormal bases
:math:`\Psi_\alpha(z) = \prod_i \psi^{(i)}_{\alpha_i}(z_i)`, tensor or total-degree
truncation, Gauss quadrature tensor grids with :math:`q_i` nodes per dimension;
coefficients :math:`c_\alpha = \sum_j w_j\, y(z_j)\, \Psi_\alpha(z_j)`, mean :math:`c_0`,
variance :math:`\sum_{\alpha\ne0} c_\alpha^2`.  Any output shape is propagated (objective,
whole state/control trajectories).  Correlated inputs are rejected (a Rosenblatt or
Karhunen–Loève transform must be applied first).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.special as sps
import scipy.stats
from numpy.polynomial import hermite_e

import msmpc

__all__ = [
    "Beta",
    "Gamma",
    "IndependentInputs",
    "MCEstimate",
    "Normal",
    "PolynomialChaos",
    "Uniform",
    "mc_estimate",
    "sample",
    "tensor_grid",
]


def _positive(name: str, value: float) -> float:
    if not np.isfinite(value) or value <= 0:
        raise msmpc.ValidationError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Normal:
    r"""Gaussian input :math:`N(\text{mean}, \text{std}^2)` — Hermite chaos."""

    mean: float
    std: float

    def __post_init__(self) -> None:
        if not np.isfinite(self.mean) or not np.isfinite(self.std) or self.std < 0:
            raise msmpc.ValidationError(f"Normal needs finite mean and std >= 0, got {self}")

    def from_standard(self, z: np.ndarray) -> np.ndarray:
        """Physical value of standard variable ``z``."""
        return self.mean + self.std * z

    def standard_ppf(self, p: np.ndarray) -> np.ndarray:
        """Inverse CDF of the standard variable."""
        return scipy.stats.norm.ppf(p)

    def quadrature(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        """Gauss–Hermite (probabilists') nodes and probability weights."""
        z, w = hermite_e.hermegauss(q)
        return z, w / math.sqrt(2 * math.pi)

    def basis(self, degree: int, z: np.ndarray) -> np.ndarray:
        r"""Orthonormal :math:`He_n(z)/\sqrt{n!}`, n = 0..degree, shape (degree+1, len(z))."""
        return np.array(
            [sps.eval_hermitenorm(n, z) / math.sqrt(math.factorial(n)) for n in range(degree + 1)]
        )


@dataclass(frozen=True)
class Uniform:
    """Uniform input on ``[lower, upper]`` — Legendre chaos."""

    lower: float
    upper: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lower) and np.isfinite(self.upper)) or self.lower >= self.upper:
            raise msmpc.ValidationError(f"Uniform needs finite lower < upper, got {self}")

    def from_standard(self, z: np.ndarray) -> np.ndarray:
        """Physical value of standard variable ``z`` in [-1, 1]."""
        return 0.5 * (self.lower + self.upper) + 0.5 * (self.upper - self.lower) * z

    def standard_ppf(self, p: np.ndarray) -> np.ndarray:
        """Inverse CDF of the standard variable."""
        return 2.0 * np.asarray(p) - 1.0

    def quadrature(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        """Gauss–Legendre nodes and probability weights."""
        z, w = sps.roots_legendre(q)
        return z, w / 2.0

    def basis(self, degree: int, z: np.ndarray) -> np.ndarray:
        r"""Orthonormal :math:`\sqrt{2n+1} P_n(z)`."""
        return np.array([math.sqrt(2 * n + 1) * sps.eval_legendre(n, z) for n in range(degree + 1)])


@dataclass(frozen=True)
class Gamma:
    """Gamma input with ``shape`` k and ``scale`` θ (shifted by ``loc``) — Laguerre chaos."""

    shape: float
    scale: float = 1.0
    loc: float = 0.0

    def __post_init__(self) -> None:
        _positive("shape", self.shape)
        _positive("scale", self.scale)

    def from_standard(self, z: np.ndarray) -> np.ndarray:
        """Physical value of the standard Gamma(k, 1) variable ``z``."""
        return self.loc + self.scale * z

    def standard_ppf(self, p: np.ndarray) -> np.ndarray:
        """Inverse CDF of the standard variable."""
        return scipy.stats.gamma.ppf(p, self.shape)

    def quadrature(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        """Generalised Gauss–Laguerre nodes (α = k − 1) and probability weights."""
        z, w = sps.roots_genlaguerre(q, self.shape - 1.0)
        return z, w / sps.gamma(self.shape)

    def basis(self, degree: int, z: np.ndarray) -> np.ndarray:
        """Orthonormal generalised Laguerre polynomials."""
        a = self.shape - 1.0
        out = []
        for n in range(degree + 1):
            norm = math.exp(
                0.5 * (sps.gammaln(n + a + 1) - sps.gammaln(n + 1) - sps.gammaln(a + 1))
            )
            out.append(sps.eval_genlaguerre(n, a, z) / norm)
        return np.array(out)


@dataclass(frozen=True)
class Beta:
    """Beta(α, β) input on ``[lower, upper]`` — Jacobi chaos."""

    alpha: float
    beta: float
    lower: float = 0.0
    upper: float = 1.0

    def __post_init__(self) -> None:
        _positive("alpha", self.alpha)
        _positive("beta", self.beta)
        if self.lower >= self.upper:
            raise msmpc.ValidationError(f"Beta needs lower < upper, got {self}")

    def from_standard(self, z: np.ndarray) -> np.ndarray:
        """Physical value of standard variable ``z`` in [-1, 1]."""
        return self.lower + (self.upper - self.lower) * (np.asarray(z) + 1.0) / 2.0

    def standard_ppf(self, p: np.ndarray) -> np.ndarray:
        """Inverse CDF of the standard variable."""
        return 2.0 * scipy.stats.beta.ppf(p, self.alpha, self.beta) - 1.0

    def _ab(self) -> tuple[float, float]:
        return self.beta - 1.0, self.alpha - 1.0  # Jacobi weight (1-z)^a (1+z)^b

    def quadrature(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        """Gauss–Jacobi nodes and probability weights."""
        a, b = self._ab()
        z, w = sps.roots_jacobi(q, a, b)
        return z, w / w.sum()

    def basis(self, degree: int, z: np.ndarray) -> np.ndarray:
        """Orthonormal Jacobi polynomials (w.r.t. the probability measure)."""
        a, b = self._ab()

        def log_h(n: int) -> float:
            return (
                (a + b + 1) * math.log(2)
                - math.log(2 * n + a + b + 1)
                + sps.gammaln(n + a + 1)
                + sps.gammaln(n + b + 1)
                - sps.gammaln(n + a + b + 1)
                - sps.gammaln(n + 1)
            )

        h0 = (
            (a + b + 1) * math.log(2)
            + sps.gammaln(a + 1)
            + sps.gammaln(b + 1)
            - sps.gammaln(a + b + 2)
        )
        return np.array(
            [
                sps.eval_jacobi(n, a, b, z) / math.exp(0.5 * (log_h(n) - h0))
                for n in range(degree + 1)
            ]
        )


Marginal = Normal | Uniform | Gamma | Beta


@dataclass(frozen=True, eq=False)
class IndependentInputs:
    """A vector of mutually independent inputs.

    Parameters
    ----------
    marginals : sequence of Normal, Uniform, Gamma, Beta
    correlation : array_like, optional
        Must be ``None`` or the identity: correlated inputs are out of scope and rejected
        (apply a Rosenblatt / Karhunen–Loève transform first).
    """

    marginals: tuple[Any, ...]
    correlation: Any = None

    def __post_init__(self) -> None:
        margs = tuple(self.marginals)
        if not margs or not all(isinstance(m, (Normal, Uniform, Gamma, Beta)) for m in margs):
            raise msmpc.ValidationError(
                "marginals must be a non-empty sequence of Normal/Uniform/Gamma/Beta"
            )
        object.__setattr__(self, "marginals", margs)
        if self.correlation is not None:
            c = np.asarray(self.correlation, dtype=float)
            if c.shape != (len(margs), len(margs)):
                raise msmpc.ShapeError(
                    f"correlation must have shape {(len(margs),) * 2}, got {c.shape}"
                )
            if not np.allclose(c, np.eye(len(margs))):
                raise msmpc.ValidationError(
                    "correlated inputs are not supported: the correlation matrix must be the "
                    "identity (decorrelate with a Rosenblatt / Karhunen-Loeve transform first)"
                )

    @property
    def dim(self) -> int:
        """Number of inputs."""
        return len(self.marginals)

    def from_standard(self, z: np.ndarray) -> np.ndarray:
        """Map standard points (n, d) to physical values (n, d)."""
        z = np.atleast_2d(z)
        return np.column_stack([m.from_standard(z[:, i]) for i, m in enumerate(self.marginals)])


def sample(
    inputs: IndependentInputs, n: int, *, method: str = "random", seed: int | None = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``n`` points; returns (standard points, physical points), each (n, d).

    ``method``: ``"random"`` (i.i.d.), ``"sobol"`` (scrambled; n rounded to a power of 2 is
    recommended) or ``"lhs"`` (Latin hypercube).  Reproducible for a given ``seed``.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise msmpc.ValidationError(f"n must be an integer >= 1, got {n!r}")
    d = inputs.dim
    if method == "random":
        u = np.random.default_rng(seed).random((n, d))
    elif method == "sobol":
        u = scipy.stats.qmc.Sobol(d, scramble=True, seed=seed).random(n)
    elif method == "lhs":
        u = scipy.stats.qmc.LatinHypercube(d, seed=seed).random(n)
    else:
        raise msmpc.ValidationError(f"method must be 'random', 'sobol' or 'lhs', got {method!r}")
    u = np.clip(u, 1e-16, 1 - 1e-16)
    z = np.column_stack([m.standard_ppf(u[:, i]) for i, m in enumerate(inputs.marginals)])
    return z, inputs.from_standard(z)


@dataclass(frozen=True, eq=False)
class MCEstimate:
    """Sample mean and variance with their standard errors (element-wise for array outputs)."""

    mean: np.ndarray
    var: np.ndarray
    mean_se: np.ndarray
    var_se: np.ndarray
    n: int

    @property
    def std(self) -> np.ndarray:
        """Sample standard deviation."""
        return np.sqrt(self.var)


def mc_estimate(values: Any) -> MCEstimate:
    """Unbiased mean and variance of samples ``values`` (n, ...) with standard errors."""
    y = np.asarray(values, dtype=float)
    n = y.shape[0]
    if n < 2:
        raise msmpc.ValidationError(f"need at least 2 samples, got {n}")
    if not np.all(np.isfinite(y)):
        raise msmpc.ValidationError("values contain NaN/inf: count and report failed samples first")
    mean = y.mean(axis=0)
    var = y.var(axis=0, ddof=1)
    m4 = np.mean((y - mean) ** 4, axis=0)
    var_se = np.sqrt(np.maximum(m4 - var**2 * (n - 3) / (n - 1), 0.0) / n)
    return MCEstimate(mean, var, np.sqrt(var / n), var_se, n)


def tensor_grid(inputs: IndependentInputs, q: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tensor Gauss grid with ``q`` nodes per dimension (int or one per input).

    Returns standard nodes (Q, d), physical nodes (Q, d) and probability weights (Q,).
    """
    qs = [q] * inputs.dim if np.isscalar(q) else list(q)
    if len(qs) != inputs.dim or any(int(v) < 1 for v in qs):
        raise msmpc.ValidationError(f"q must be >= 1 per dimension ({inputs.dim}), got {q!r}")
    rules = [m.quadrature(int(v)) for m, v in zip(inputs.marginals, qs, strict=True)]
    z = np.array(list(itertools.product(*[r[0] for r in rules])))
    w = np.prod(np.array(list(itertools.product(*[r[1] for r in rules]))), axis=1)
    return z, inputs.from_standard(z), w


class PolynomialChaos:
    r"""Non-intrusive (collocation) polynomial chaos of independent inputs.

    Parameters
    ----------
    inputs : IndependentInputs
    degree : int
        Highest degree per dimension (``truncation="tensor"``, :math:`M = (p+1)^d`) or total
        degree (``"total"``, :math:`M = \binom{p+d}{d}`).
    truncation : {"tensor", "total"}
    """

    def __init__(self, inputs: IndependentInputs, degree: int, truncation: str = "tensor") -> None:
        if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or degree < 0:
            raise msmpc.ValidationError(f"degree must be an integer >= 0, got {degree!r}")
        if truncation not in ("tensor", "total"):
            raise msmpc.ValidationError(
                f"truncation must be 'tensor' or 'total', got {truncation!r}"
            )
        self.inputs = inputs
        self.degree = int(degree)
        self.truncation = truncation
        idx = itertools.product(range(self.degree + 1), repeat=inputs.dim)
        if truncation == "total":
            idx = (a for a in idx if sum(a) <= self.degree)
        self.multi_indices = np.array(sorted(idx, key=lambda a: (sum(a), a)), dtype=int)
        self.coefficients: np.ndarray | None = None

    @property
    def n_terms(self) -> int:
        """Number of basis functions M."""
        return self.multi_indices.shape[0]

    def basis_matrix(self, z: np.ndarray) -> np.ndarray:
        r""":math:`\Psi_\alpha(z_j)`, shape (n_points, M), at standard points ``z``."""
        z = np.atleast_2d(z)
        uni = [m.basis(self.degree, z[:, i]) for i, m in enumerate(self.inputs.marginals)]
        out = np.ones((z.shape[0], self.n_terms))
        for i in range(self.inputs.dim):
            out *= uni[i][self.multi_indices[:, i]].T
        return out

    def fit(self, z: np.ndarray, weights: np.ndarray, values: Any) -> PolynomialChaos:
        """Coefficients by quadrature from values at grid nodes ``z`` with ``weights``."""
        y = np.asarray(values, dtype=float)
        if y.shape[0] != z.shape[0] or weights.shape != (z.shape[0],):
            raise msmpc.ShapeError(
                f"values {y.shape} / weights {weights.shape} must match nodes {z.shape}"
            )
        if not np.all(np.isfinite(y)):
            raise msmpc.ValidationError(
                "values contain NaN/inf: count and report failed nodes first"
            )
        psi = self.basis_matrix(z)
        self.coefficients = np.tensordot(psi * weights[:, None], y, axes=(0, 0))
        return self

    def _coef(self) -> np.ndarray:
        if self.coefficients is None:
            raise msmpc.ValidationError("call fit() first")
        return self.coefficients

    @property
    def mean(self) -> np.ndarray:
        """:math:`c_0`."""
        return self._coef()[0]

    @property
    def var(self) -> np.ndarray:
        r""":math:`\sum_{\alpha \ne 0} c_\alpha^2`."""
        return np.sum(self._coef()[1:] ** 2, axis=0)

    def evaluate(self, z: np.ndarray) -> np.ndarray:
        """Surrogate at standard points ``z`` (n, d)."""
        return np.tensordot(self.basis_matrix(z), self._coef(), axes=(1, 0))
