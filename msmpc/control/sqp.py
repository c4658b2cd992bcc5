r"""Sequential quadratic programming on the tree QP: a nonlinear step iterated to the NLP optimum.

The nonlinear multi-stage problem of one step is

.. math::
    \min_z J(z) \quad\text{s.t.}\quad x^s_{k+1} = F(x^s_k, u^s_k, p^s),\; x^s_0 = x,
    \; \text{the (linear) bounds and constraints of the tree QP},

with :math:`J` the tree QP's quadratic cost and :math:`F` a step map whose Jacobians are exact
(``"collocation"``, ``"rk4"``, ``"euler"`` or a discrete model).  Iteration j linearises
:math:`F` at every node of the current iterate :math:`\bar z_j`,
:math:`F \approx A^s_k x + B^s_k u + c^s_k` with :math:`c = F(\bar x, \bar u) - A\bar x - B\bar u`,
and solves that tree QP (Gauss-Newton SQP: the QP's Hessian is the cost's, without the
constraints' curvature).  A fixed point satisfies the NLP's first-order (KKT) conditions: the
QP's stationarity with the Jacobians at the solution is the NLP's.

Globalisation — a backtracking line search on the exact L1 merit function

.. math::
    \phi_\mu(z) = J(z) + \mu \sum_{s,k} \lVert x^s_{k+1} - F(x^s_k, u^s_k, p^s) \rVert_1,
    \qquad \mu \ge 2 \lVert y \rVert_\infty

(:math:`y`: the QP's equality multipliers; :math:`\mu` never decreases within a step).  The
step :math:`\Delta = z^{QP} - \bar z` is accepted with the largest :math:`\alpha \in \{1, \tfrac12,
\dots\}` meeting Armijo's condition
:math:`\phi(\bar z + \alpha\Delta) \le \phi(\bar z) + 10^{-4} \alpha D` with
:math:`D = \nabla J(\bar z)^\top\Delta - \mu \lVert d(\bar z) \rVert_1` (the merit's
directional derivative bound), up to the merit's rounding :data:`MERIT_NOISE`.  Every
linear constraint holds along the segment (both ends satisfy it), so only the dynamics
defects :math:`d` enter the merit.

Convergence: the QP at the iterate returns the iterate, :math:`|\Delta_i| \le
\text{tol}\,(1 + |\bar z_i|)` for every variable.  The QPs are search directions, taken
as their backend's optimum before the certificate judges them
(:meth:`~msmpc.control.MPC.trial_step`); the control applied is the first input of the
last QP's answer once certified (:meth:`~msmpc.control.MPC.certify_step`: the certificate,
then the fallbacks of every step's answer where it fails); :class:`SQPRecord` says how far
that QP's linearisation point was from its (uncertified) solution.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "ARMIJO",
    "MAX_BACKTRACKS",
    "MERIT_NOISE",
    "Iterate",
    "SQPRecord",
    "defects",
    "trajectory",
]

#: Armijo's sufficient-decrease fraction of the merit line search.
ARMIJO = 1e-4
#: Halvings of the step before the line search gives up (and takes the smallest).
MAX_BACKTRACKS = 12
#: Relative rounding of the merit value: a trial within it of the Armijo target is accepted
#: (near the solution the predicted decrease falls below what the merit can resolve).
MERIT_NOISE = 1e-11


@dataclass(frozen=True)
class SQPRecord:
    r"""What the iterations of one step did.

    Attributes
    ----------
    qp_solves : int
        Tree QPs solved in the step (1 = real-time iteration).
    converged : bool
        Whether the last QP returned its own linearisation point (to ``tol``).
    step : float
        :math:`\max_i |\Delta_i| / (1 + |\bar z_i|)` of the last QP.
    defect : float
        :math:`\max |x_{k+1} - F(x_k, u_k)|` at the last linearisation point.
    step_lengths : tuple of float
        The line search's :math:`\alpha` per iteration after the first QP.
    """

    qp_solves: int
    converged: bool
    step: float
    defect: float
    step_lengths: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class Iterate:
    """A point of the iterations with the step map's linearisation there.

    Attributes
    ----------
    z : ndarray
        The tree QP's variables.
    systems : list of StageSystems
        Per scenario, the N linearisations at its (x_k, u_k).
    defect : ndarray (S, N, nx)
        :math:`x_{k+1} - F(x_k, u_k)` per scenario and stage.
    """

    z: np.ndarray
    systems: list
    defect: np.ndarray


def trajectory(index: Any, z: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the states (S, N+1, nx) and stage inputs (S, N, nu) of the QP vector ``z``.

    Parameters
    ----------
    index : QPIndex
        The tree QP's index (:attr:`~msmpc.qp.TreeQP.index`).
    z : ndarray
        The QP's variables.
    horizon : int
        N.
    """
    return z[index.x], z[index.u[:, :horizon]]


def defects(
    A: np.ndarray, B: np.ndarray, c: np.ndarray, xs: np.ndarray, us: np.ndarray
) -> np.ndarray:
    """Return :math:`x_{k+1} - (A x_k + B u_k + c)` per scenario and stage, (S, N, nx).

    With the linearisations taken at the points themselves, :math:`A x_k + B u_k + c` is
    :math:`F(x_k, u_k)`, so these are the step map's defects.

    Parameters
    ----------
    A, B, c : ndarray (S, N, nx, nx), (S, N, nx, nu), (S, N, nx)
        The linearisations at (xs[s, k], us[s, k]).
    xs : ndarray (S, N+1, nx)
        States.
    us : ndarray (S, N, nu)
        Stage inputs.
    """
    mapped = np.einsum("snij,snj->sni", A, xs[:, :-1]) + np.einsum("snij,snj->sni", B, us)
    return xs[:, 1:] - mapped - c
