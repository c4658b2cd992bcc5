r"""A primal-dual point of a tree QP together with the QP: what a certificate is computed from.

A :class:`~msmpc.Plan` keeps one, so its certificate can be recomputed wherever the plan
goes — in particular after :func:`msmpc.load`, which never trusts the residuals or the
status a file states.  The QP is held as stated (the user's units, before any
equilibration or elimination):

.. math::

   \min_z \tfrac12 z^\top P z + q^\top z + c_0 \quad\text{s.t.}\quad
   Az = b,\; Gz \le h,\; lb \le z \le ub,

with the multipliers of :func:`msmpc.qp.kkt_residuals`' sign convention.  Besides the
matrices it keeps what the certificate's unit groups are built from (the variable indices
of every state and input, the families of the inequality rows) and where the slacks are.
Nothing is copied when a point is taken of a live QP: the matrices are the QP's own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import ValidationError
from ..storage import register
from .certificate import KKTResiduals, kkt_residuals

__all__ = ["KKTPoint"]


@dataclass(frozen=True)
class _UnitIndex:
    """The part of :class:`~msmpc.qp.QPIndex` the certificate's frame reads."""

    x: np.ndarray
    u: np.ndarray
    row_family: np.ndarray


@register
@dataclass(frozen=True, eq=False)
class KKTPoint:
    """A tree QP as stated, the right-hand side solved and a primal-dual point of it.

    Attributes
    ----------
    P, A, G : scipy.sparse.csc_matrix
        Hessian (full, symmetric), equality and inequality matrices, shapes (n, n),
        (m_eq, n), (m_in, n).
    q : ndarray, shape (n,)
    b : ndarray, shape (m_eq,)
        The equality right-hand side that was solved (the initial state in it).
    h : ndarray, shape (m_in,)
    lb, ub : ndarray, shape (n,)
    offset : float
        Constant :math:`c_0` of the stated cost.
    x_index, u_index : ndarray of int
        Variable indices of every state and input (:class:`~msmpc.qp.QPIndex` ``x``, ``u``).
    slack_index : ndarray of int, shape (n_slack,)
    row_family : ndarray of str, shape (m_in,)
    z, y, lam, mu : ndarray
        Primal point and the multipliers of the equality rows, inequality rows and bounds.
    """

    P: Any
    q: np.ndarray
    A: Any
    b: np.ndarray
    G: Any
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    offset: float
    x_index: np.ndarray
    u_index: np.ndarray
    slack_index: np.ndarray
    row_family: np.ndarray
    z: np.ndarray
    y: np.ndarray
    lam: np.ndarray
    mu: np.ndarray

    def __repr__(self) -> str:
        return (
            f"KKTPoint(n_variables={self.z.size}, n_equalities={self.b.size}, "
            f"n_inequalities={self.h.size})"
        )

    @classmethod
    def of(cls, qp: Any, b: np.ndarray, z, y, lam, mu) -> KKTPoint:
        """Take the point ``(z, y, lam, mu)`` of the :class:`~msmpc.qp.TreeQP` ``qp``."""
        idx = qp.index
        return cls(
            P=qp.P, q=qp.q, A=qp.A, b=b, G=qp.G, h=qp.h, lb=qp.lb, ub=qp.ub,
            offset=float(qp.offset), x_index=idx.x, u_index=idx.u, slack_index=idx.slack,
            row_family=np.asarray(idx.row_family), z=z, y=y, lam=lam, mu=mu,
        )  # fmt: skip

    @property
    def index(self) -> Any:
        """The unit-group information of the certificate's frame.

        An object with the fields ``x``, ``u`` and ``row_family`` of
        :class:`~msmpc.qp.QPIndex` — what :func:`msmpc.qp.kkt_residuals` reads of a QP's index.
        """
        return _UnitIndex(self.x_index, self.u_index, self.row_family)

    def residuals(self) -> KKTResiduals:
        """Recompute the relative KKT residuals (:func:`msmpc.qp.kkt_residuals`)."""
        return kkt_residuals(self, self.b, self.z, self.y, self.lam, self.mu)

    def objective(self) -> float:
        r"""Evaluate :math:`\tfrac12 z^\top P z + q^\top z + c_0` at the point."""
        return float(0.5 * self.z @ (self.P @ self.z) + self.q @ self.z + self.offset)

    def check(self, where: str = "KKTPoint") -> None:
        """Raise :class:`~msmpc.errors.ValidationError` unless every shape fits the QP's.

        Used on points read from files: a point that does not fit its QP is refused, never
        evaluated.
        """
        n = _square(self.P, f"{where}.P")
        m_eq, m_in = _rows(self.A, n, f"{where}.A"), _rows(self.G, n, f"{where}.G")
        for name, size in (("q", n), ("lb", n), ("ub", n), ("z", n), ("mu", n),
                           ("b", m_eq), ("y", m_eq), ("h", m_in), ("lam", m_in),
                           ("row_family", m_in)):  # fmt: skip
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.shape != (size,):
                raise ValidationError(
                    f"{where}.{name} has shape {np.shape(arr)}, the QP needs ({size},)"
                )
        for name in ("x_index", "u_index", "slack_index"):
            arr = getattr(self, name)
            ok = isinstance(arr, np.ndarray) and arr.dtype.kind in "iu"
            if not ok or (arr.size and (arr.min() < 0 or arr.max() >= n)):
                raise ValidationError(
                    f"{where}.{name} must hold variable indices in [0, {n}); got "
                    f"{'dtype ' + str(arr.dtype) if isinstance(arr, np.ndarray) else arr!r}"
                )


def _square(M: Any, where: str) -> int:
    if not sp.issparse(M) or M.shape[0] != M.shape[1]:
        raise ValidationError(f"{where} must be a square sparse matrix, got {type(M).__name__}")
    return int(M.shape[0])


def _rows(M: Any, n: int, where: str) -> int:
    if not sp.issparse(M) or M.shape[1] != n:
        raise ValidationError(
            f"{where} must be a sparse matrix with {n} columns, got "
            f"{getattr(M, 'shape', type(M).__name__)}"
        )
    return int(M.shape[0])
