r"""What every solver returns and every workspace is: status words, ``QPSolution``, Protocols.

Sign convention (that of :func:`msmpc.qp.kkt_residuals`): for
:math:`\min \tfrac12 z^\top P z + q^\top z` s.t. :math:`Az = b`, :math:`Gz \le h`,
:math:`lb \le z \le ub`, stationarity reads
:math:`Pz + q + A^\top y + G^\top \lambda + \mu = 0` with :math:`\lambda \ge 0` and
:math:`\mu` positive on upper, negative on lower bounds.

Every answer — :class:`QPSolution` of the sparse and qpsolvers paths,
:class:`~msmpc.solvers.CondensedSolution` of DAQP, :class:`~msmpc.qp.ReducedSolution` of
the reduced path — satisfies :class:`Solution`; every cached backend satisfies
:class:`Workspace`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "FAILED",
    "INACCURATE",
    "INFEASIBLE",
    "MAX_ITER",
    "OPTIMAL",
    "SETTLED",
    "STATUSES",
    "UNBOUNDED",
    "QPSolution",
    "Solution",
    "Workspace",
]

#: Certified: the full KKT conditions hold to the certificate's tolerance.
OPTIMAL = "optimal"
#: A checked Farkas certificate of infeasibility.
INFEASIBLE = "infeasible"
#: A checked direction of unbounded descent.
UNBOUNDED = "unbounded"
#: The caller's iteration or time budget ran out.
MAX_ITER = "max_iter"
#: Called optimal by the backend, rejected by the certificate.
INACCURATE = "inaccurate"
#: Anything else (a verdict that did not check out, a backend error).
FAILED = "failed"
#: Every status word a solution can carry.
STATUSES = (OPTIMAL, INFEASIBLE, UNBOUNDED, MAX_ITER, INACCURATE, FAILED)
#: The final ones: no fallback solves again.
SETTLED = (OPTIMAL, INFEASIBLE, UNBOUNDED)


@runtime_checkable
class Solution(Protocol):
    """An answer of any backend: primal-dual values, a status word, timings.

    ``variable(indices)`` gives QP variable values without recovering the whole primal
    (a condensed or reduced answer recovers states on demand).
    """

    status: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int

    @property
    def z(self) -> np.ndarray: ...  # noqa: D102

    @property
    def y(self) -> np.ndarray: ...  # noqa: D102

    @property
    def lam(self) -> np.ndarray: ...  # noqa: D102

    @property
    def mu(self) -> np.ndarray: ...  # noqa: D102

    def variable(self, indices: Any) -> np.ndarray: ...  # noqa: D102


@runtime_checkable
class Workspace(Protocol):
    """A backend set up once and then updated: ``solve(qp, b)`` and its counters."""

    n_setups: int
    n_updates: int

    def solve(self, qp: Any, b: np.ndarray) -> Any: ...  # noqa: D102


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Raw solver output in msmpc's sign convention (see :func:`msmpc.qp.kkt_residuals`)."""

    z: np.ndarray
    y: np.ndarray
    lam: np.ndarray
    mu: np.ndarray
    status: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int
    attempts: tuple[str, ...] = ()

    def variable(self, indices: Any) -> np.ndarray:
        """Return the values of the QP variables ``indices`` (any index array shape)."""
        return self.z[indices]
