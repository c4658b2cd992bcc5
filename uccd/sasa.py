r"""The simple strain-actuated solar array (SASA) and its uncertainty description.

.. math::
    \dot\xi_1 = \xi_2, \qquad \dot\xi_2 = -\frac{k}{J}\,\xi_1 + \frac{u}{J},
    \qquad t \in [0, t_f],\ |u| \le u_{max},

with stiffness :math:`k` (the plant design variable, mean :math:`\mu_k`), inertia ratio
:math:`J` and initial velocity :math:`\xi_{2,0}` uncertain (paper Table 1):
:math:`k \sim \mathcal N(\mu_k, 0.2)`, :math:`J \sim \mathcal N(1, 0.15)`,
:math:`\xi_{2,0} \sim \mathcal N(0, 0.03)`; crisp sets :math:`\mu \pm k_s\sigma`, :math:`k_s = 3`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

import msmpc

__all__ = ["SASAPlant", "SASAUncertainty", "sasa_system"]


def sasa_system(k: float, J: float) -> msmpc.LinearSystem:
    """Continuous-time SASA dynamics for stiffness ``k`` and inertia ratio ``J`` (> 0)."""
    if not (np.isfinite(k) and np.isfinite(J)) or J <= 0:
        raise msmpc.ValidationError(f"SASA needs finite k and J > 0, got k={k!r}, J={J!r}")
    return msmpc.LinearSystem(A=[[0.0, 1.0], [-k / J, 0.0]], B=[[0.0], [1.0 / J]])


@dataclass(frozen=True)
class SASAPlant:
    """Problem data: final time and control bound."""

    tf: float = 1.0
    u_max: float = 1.0

    def __post_init__(self) -> None:
        for name in ("tf", "u_max"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise msmpc.ValidationError(f"{name} must be a finite number > 0, got {val!r}")


@dataclass(frozen=True)
class SASAUncertainty:
    r"""Standard deviations, means and the crisp-set size of the uncertain quantities.

    Attributes
    ----------
    sigma_k, sigma_J, sigma_xi20 : float
        Standard deviations of :math:`k`, :math:`J`, :math:`\xi_{2,0}`.
    mu_J, mu_xi20 : float
        Means of :math:`J` and :math:`\xi_{2,0}` (the mean of k is the design variable).
    k_s : float
        Constraint shift index: crisp sets are :math:`\mu \pm k_s \sigma`, and the plant
        bound is :math:`\mu_k \ge k_s \sigma_k`.
    """

    sigma_k: float = 0.2
    sigma_J: float = 0.15
    sigma_xi20: float = 0.03
    mu_J: float = 1.0
    mu_xi20: float = 0.0
    k_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("sigma_k", "sigma_J", "sigma_xi20", "k_s"):
            val = getattr(self, name)
            if not np.isfinite(val) or val < 0:
                raise msmpc.ValidationError(f"{name} must be a finite number >= 0, got {val!r}")
        if self.mu_J - self.k_s * self.sigma_J <= 0:
            raise msmpc.ValidationError(
                f"the crisp J set [{self.mu_J - self.k_s * self.sigma_J}, ...] must stay > 0"
            )

    def scaled(self, s_f: float) -> SASAUncertainty:
        """Scale every standard deviation by the size factor ``s_f`` >= 0."""
        if not np.isfinite(s_f) or s_f < 0:
            raise msmpc.ValidationError(f"s_f must be a finite number >= 0, got {s_f!r}")
        return replace(
            self,
            sigma_k=s_f * self.sigma_k,
            sigma_J=s_f * self.sigma_J,
            sigma_xi20=s_f * self.sigma_xi20,
        )

    @property
    def mu_k_min(self) -> float:
        r"""Plant bound :math:`k_s \sigma_k` on the design variable."""
        return self.k_s * self.sigma_k

    def offsets(self) -> np.ndarray:
        r"""Vertices of the crisp box relative to the nominal point, shape (8, 3).

        Columns are :math:`(\Delta k, J, \xi_{2,0})`: an offset of k (the design mean is
        added later) and absolute values of J and the initial velocity; order as
        :meth:`msmpc.Box.vertices` (Δk slowest).  Degenerate dimensions (σ = 0) collapse.
        """
        half = self.k_s * np.array([self.sigma_k, self.sigma_J, self.sigma_xi20])
        centre = np.array([0.0, self.mu_J, self.mu_xi20])
        return msmpc.Box(lower=centre - half, upper=centre + half).vertices()

    def kj_offsets(self) -> np.ndarray:
        """Return the (Δk, J) vertices of the crisp box, shape (4, 2) (ξ2,0 at its mean)."""
        half = self.k_s * np.array([self.sigma_k, self.sigma_J])
        return msmpc.Box(
            lower=np.array([0.0, self.mu_J]) - half, upper=np.array([0.0, self.mu_J]) + half
        ).vertices()
