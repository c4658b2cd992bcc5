r"""State elimination (condensing) of a multi-stage problem, vectorised over scenarios.

For every scenario the dynamics
:math:`x_{k+1} = A_k x_k + B_k u_k + B^+_k u_{k+1}` give the states as an affine map of the
initial state and the stacked controls :math:`U = (u_0, \dots, u_{n_c-1})`:

.. math::  x_k = S^x_k\,x_0 + S^u_k\,U, \qquad
           S^x_{k+1} = A_k S^x_k,\quad
           S^u_{k+1} = A_k S^u_k + B_k E_k + B^+_k E_{k+1},

with :math:`E_k` selecting :math:`u_k` from :math:`U`.  The recursion runs once over the
stages with every scenario in one batched matrix product, so thousands of scenarios (for
instance Monte Carlo samples treated as an OLMC tree) condense in one pass.  The sparse tree
QP (:func:`msmpc.assemble`) stays the general path; condensing pays off when only a few
stages carry constraints (e.g. terminal conditions only).
"""

from __future__ import annotations

import numpy as np

from .errors import ValidationError
from .problem import MultiStageProblem

__all__ = ["prediction_matrices", "terminal_map"]


def _recursion(problem: MultiStageProblem, keep_all: bool):
    S, N, nx, nu = problem.n_scenarios, problem.horizon, problem.nx, problem.nu
    nc = problem.n_controls
    trapezoidal = nc == N + 1
    Sx = np.broadcast_to(np.eye(nx), (S, nx, nx)).copy()
    Su = np.zeros((S, nx, nc, nu))
    out_x, out_u = ([Sx.copy()], [Su.copy()]) if keep_all else (None, None)
    for k in range(N):
        A = problem.A[:, k]
        Sx = A @ Sx
        Su = np.einsum("sij,sjcm->sicm", A, Su)
        Su[:, :, k, :] += problem.B[:, k]
        if trapezoidal:
            Su[:, :, k + 1, :] += problem.B_next[:, k]
        if keep_all:
            out_x.append(Sx)
            out_u.append(Su.copy())
    if keep_all:
        return np.stack(out_x, axis=1), np.stack(out_u, axis=1)
    return Sx, Su


def prediction_matrices(problem: MultiStageProblem) -> tuple[np.ndarray, np.ndarray]:
    r"""All-stage prediction matrices.

    Returns
    -------
    Sx : ndarray, shape (S, N+1, nx, nx)
    Su : ndarray, shape (S, N+1, nx, n_controls, nu)
        :math:`x^s_k = S^x[s,k]\,x^s_0 + \sum_{c} S^u[s,k,:,c,:]\,u^s_c`.
    """
    if not isinstance(problem, MultiStageProblem):
        raise ValidationError(f"problem must be a MultiStageProblem, got {type(problem).__name__}")
    return _recursion(problem, keep_all=True)


def terminal_map(problem: MultiStageProblem) -> tuple[np.ndarray, np.ndarray]:
    r"""Terminal-state map only (memory O(S·nx·n_controls)).

    Returns
    -------
    Phi : ndarray, shape (S, nx, nx)
    Gamma : ndarray, shape (S, nx, n_controls * nu)
        :math:`x^s_N = \Phi_s x^s_0 + \Gamma_s\,\mathrm{vec}(u^s)` with controls stacked
        stage-major.
    """
    if not isinstance(problem, MultiStageProblem):
        raise ValidationError(f"problem must be a MultiStageProblem, got {type(problem).__name__}")
    Sx, Su = _recursion(problem, keep_all=False)
    S, nx = Sx.shape[:2]
    return Sx, Su.reshape(S, nx, -1)
