"""A QP solver's answer in msmpc's sign convention (see :func:`msmpc.certificate.kkt_residuals`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["QPSolution", "variable_values"]


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Raw solver output in msmpc's sign convention (see :func:`msmpc.plan.kkt_residuals`)."""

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


def variable_values(sol: Any, indices: Any) -> np.ndarray:
    """QP variable values of a solution (a condensed one without recovering every state)."""
    if hasattr(sol, "variable"):  # condensed or reduced: no state recovery needed
        return sol.variable(indices)
    return sol.z[indices]
