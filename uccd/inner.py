r"""The OLMC inner optimal-control LP of the SASA problem, built from msmpc objects.

For one realisation :math:`(k, J, \xi_{2,0})` the inner problem is

.. math::
    \max_{u,\xi}\ \xi_1(t_f) \quad\text{s.t.}\quad \text{dynamics},\ |u| \le u_{max},\
    \xi(0) = (0, \xi_{2,0}),\ \xi_2(t_f) = 0,\ k_{stat}\,\xi_1(t_f) \le u_{max},

transcribed on ``nt`` grid points (``nt - 1`` intervals) with trapezoidal defects (DTQP "TR",
controls on the grid points) or ZOH.  :math:`k_{stat}` is the realised k (CCD, WCR) or the
mean :math:`\mu_k` (SE-UCCD).  It is a one-scenario :class:`msmpc.MultiStageProblem` with
terminal cost :math:`-\xi_1(t_f)`; :class:`InnerLP` keeps one PIQP workspace so that
thousands of solves share one factorisation structure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

import msmpc
from msmpc.solvers.certified import solve_qp

from .perturbation import current as current_perturbation
from .sasa import SASAPlant, sasa_system

__all__ = ["InnerLP", "InnerSolution", "switching_time"]


def switching_time(t: np.ndarray, u: np.ndarray) -> float:
    """First time the control crosses zero from + to − (linear interpolation); NaN if none."""
    u = np.asarray(u, dtype=float).ravel()
    t = np.asarray(t, dtype=float)[: u.size]
    idx = np.flatnonzero((u[:-1] > 0) & (u[1:] <= 0))
    if idx.size == 0:
        return float("nan")
    i = idx[0]
    return float(t[i] + (t[i + 1] - t[i]) * u[i] / (u[i] - u[i + 1]))


@dataclass(frozen=True, eq=False)
class InnerSolution:
    """Result of one inner LP: objective ξ1(tf), trajectories and switching time."""

    objective: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    t_switch: float
    status: str
    k: float
    J: float
    xi20: float

    @property
    def ok(self) -> bool:
        """Whether the LP was solved to optimality."""
        return self.status == "optimal"


class InnerLP:
    """Reusable SASA inner LP (see module docstring).

    Parameters
    ----------
    nt : int
        Number of time points (>= 3); the step is ``tf / (nt - 1)``.
    method : {"trapezoidal", "zoh", "euler"}
    plant : SASAPlant
    solver, solver_options
        Passed to :func:`msmpc.solvers.solve_qp`; PIQP (default) reuses one workspace.
    equilibrate : bool
        Passed to :func:`msmpc.solvers.solve_qp`.  Off by default: the SASA LPs are in well-scaled
        units (states and inputs of order one), but a stiff realisation's terminal bound
        ``u_max / k`` is small enough for msmpc's scaling check to equilibrate them, which
        costs a third of an SE study and changes nothing — raw and equilibrated solves
        agree to 1e-6 relative for k up to 200 (``tests/test_uccd_inner.py``).
    """

    def __init__(
        self,
        nt: int = 100,
        method: str = "trapezoidal",
        plant: SASAPlant | None = None,
        *,
        solver: str = "piqp",
        solver_options: dict[str, Any] | None = None,
        equilibrate: bool = False,
    ) -> None:
        if isinstance(nt, bool) or not isinstance(nt, (int, np.integer)) or nt < 3:
            raise msmpc.ValidationError(f"nt must be an integer >= 3, got {nt!r}")
        self.nt = int(nt)
        self.method = method
        self.plant = plant or SASAPlant()
        self.solver = solver
        defaults = current_perturbation().piqp_options if solver == "piqp" else {}
        self.solver_options = {**defaults, **(solver_options or {})}
        if not isinstance(equilibrate, (bool, np.bool_)):
            raise msmpc.ValidationError(f"equilibrate must be True or False, got {equilibrate!r}")
        self.equilibrate = bool(equilibrate)
        self.workspace = (
            msmpc.solvers.PIQPWorkspace(**self.solver_options) if solver == "piqp" else None
        )
        self.t = np.linspace(0.0, self.plant.tf, self.nt)
        self.n_solves = 0
        self.n_failed = 0

    def problem(self, k: float, J: float, k_stationary: float) -> msmpc.MultiStageProblem:
        """Build the one-scenario msmpc problem for stiffness ``k``, inertia ``J``."""
        if not np.isfinite(k_stationary) or k_stationary <= 0:
            raise msmpc.ValidationError(f"k_stationary must be > 0, got {k_stationary!r}")
        h = self.plant.tf / (self.nt - 1)
        umax = self.plant.u_max
        return msmpc.MultiStageProblem(
            systems=[sasa_system(k, J).discretize(h, self.method)],
            horizon=self.nt - 1,
            terminal_cost=msmpc.QuadraticCost(q=[-1.0, 0.0]),
            u_min=-umax,
            u_max=umax,
            terminal_x_min=[-np.inf, 0.0],
            terminal_x_max=[umax / k_stationary, 0.0],
        )

    def solve(
        self, k: float, J: float = 1.0, xi20: float = 0.0, k_stationary: float | None = None
    ) -> InnerSolution:
        """Solve for one realisation; ``k_stationary`` defaults to ``k``."""
        k_stat = k if k_stationary is None else k_stationary
        like = self.workspace.last_qp if self.workspace is not None else None
        qp = msmpc.qp.assemble(self.problem(k, J, k_stat), like=like)  # same structure: reuse CSC
        sol = solve_qp(
            qp,
            qp.with_initial_state(np.array([0.0, xi20])),
            solver=self.solver,
            solver_options=self.solver_options,
            workspace=self.workspace,
            equilibrate=self.equilibrate,
        )
        self.n_solves += 1
        if sol.status != "optimal":
            self.n_failed += 1
            nan = np.full((self.nt, 2), np.nan)
            return InnerSolution(
                -np.inf, self.t, nan, nan[:, :1], np.nan, sol.solver_status, k, J, xi20
            )
        x = sol.z[qp.index.x[0]]
        u = sol.z[qp.index.u[0]]
        return InnerSolution(
            objective=float(x[-1, 0]),
            t=self.t,
            x=x,
            u=u,
            t_switch=switching_time(self.t, u),
            status="optimal",
            k=float(k),
            J=float(J),
            xi20=float(xi20),
        )
