"""What the QP transforms share: the standard form, a primal-dual point, the Protocol.

Public names of a private module (:mod:`msmpc.qp.transforms` documents and re-exports
them), so the transforms and their family's table import them without a cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .assembly import TreeQP

__all__ = ["PrimalDual", "QPTransform", "StandardQP", "with_point"]


@dataclass(frozen=True, eq=False)
class StandardQP:
    r"""A QP in standard form, the form a general QP solver reads.

    :math:`\min \tfrac12 x^\top P x + q^\top x` s.t. :math:`Ax = b`,
    :math:`h_l \le Gx \le h_u`, :math:`lb \le x \le ub`.

    ``P`` is the full symmetric Hessian; ``P``, ``A``, ``G`` are sparse or dense.  A point's
    multipliers follow :func:`msmpc.qp.kkt_residuals`' convention,
    :math:`Px + q + A^\top y + G^\top\lambda + \mu = 0`, with :math:`\lambda, \mu` positive
    at upper and negative at lower limits.
    """

    P: Any
    q: np.ndarray
    A: Any
    b: np.ndarray
    G: Any
    h_l: np.ndarray
    h_u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    @property
    def n_variables(self) -> int:
        """Number of variables."""
        return int(self.q.size)


@dataclass(frozen=True, eq=False)
class PrimalDual:
    """A primal-dual point ``(z, y, lam, mu)`` (signs as in :class:`StandardQP`)."""

    z: np.ndarray
    y: np.ndarray
    lam: np.ndarray
    mu: np.ndarray


@runtime_checkable
class QPTransform(Protocol):
    """What every member of the QP-transform family has (:mod:`msmpc.qp.transforms`)."""

    name: str

    def applies_to(self, qp: TreeQP, b: np.ndarray) -> bool:
        """Whether the way there and back is exact for ``qp``'s data and ``b``."""
        ...

    def forward(self, qp: TreeQP, b: np.ndarray) -> tuple[Any, Any]:
        """Return ``(transformed QP, its right-hand side)``."""
        ...

    def inverse(self, qp: TreeQP, b: np.ndarray, point: Any) -> Any:
        """Map a point of the transformed QP back to ``qp``: primal and multipliers."""
        ...


def with_point(point: Any, z: np.ndarray, y: np.ndarray, lam: np.ndarray, mu: np.ndarray) -> Any:
    """Return ``point`` (a dataclass with ``z, y, lam, mu``) with those four replaced."""
    from dataclasses import is_dataclass, replace

    if is_dataclass(point) and not isinstance(point, type):
        return replace(point, z=z, y=y, lam=lam, mu=mu)
    return PrimalDual(z, y, lam, mu)
