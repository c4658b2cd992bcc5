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
QP (:func:`msmpc.qp.assemble`) stays the general path; condensing pays off when only a few
stages carry constraints (e.g. terminal conditions only).
"""

from __future__ import annotations

import numpy as np

from .._validation import as_array, check_finite, positive_int
from ..errors import ShapeError, ValidationError
from .multistage import MultiStageProblem

__all__ = ["prediction_matrices", "stacked_terminal_map", "terminal_map"]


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
    B_next = problem.B_next if problem.n_controls == problem.horizon + 1 else None
    return _backward_terminal(problem.A, problem.B, B_next)


def stacked_terminal_map(
    A: np.ndarray, B: np.ndarray, B_next: np.ndarray | None = None, *, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    r""":func:`terminal_map` of S systems given as stacked arrays (no problem object).

    Parameters
    ----------
    A : ndarray, shape (S, nx, nx) or (S, N, nx, nx)
        Time-invariant (one matrix per system) or per stage.
    B, B_next : ndarray, shape (S, nx, nu) or (S, N, nx, nu)
        ``B_next`` (trapezoidal :math:`u_{k+1}` term) optional; with it the controls are
        :math:`u_0 \dots u_N`.
    horizon : int
        N.

    Returns
    -------
    Phi, Gamma : as :func:`terminal_map`.
    """
    N = positive_int("horizon", horizon)

    def staged(M, name):
        M = check_finite(name, as_array(name, M))
        if M.ndim == 3:
            return np.broadcast_to(M[:, None], (M.shape[0], N, *M.shape[1:]))
        if M.ndim != 4 or M.shape[1] != N:
            raise ValidationError(f"{name} must have shape (S, nx, .) or (S, {N}, nx, .)")
        return M

    A, B = staged(A, "A"), staged(B, "B")
    B_next = None if B_next is None else staged(B_next, "B_next")
    S, _, nx, _ = A.shape
    if A.shape[2:] != (nx, nx) or B.shape[:3] != (S, N, nx):
        raise ShapeError(
            f"A {A.shape} must be (S, nx, nx) per stage and B (S, nx, nu); got B {B.shape}"
        )
    if B_next is not None and B_next.shape != B.shape:
        raise ShapeError(f"B_next must have the shape of B {B.shape}, got {B_next.shape}")
    return _backward_terminal(A, B, B_next)


def _backward_terminal(A, B, B_next):
    r"""Terminal map by the backward products :math:`M_k = A_{N-1} \cdots A_{k+1}`.

    :math:`x_N = M_{-1} x_0 + \sum_k M_k (B_k u_k + B^+_k u_{k+1})` with :math:`M_{N-1} = I`,
    :math:`M_{k-1} = M_k A_k`: O(N) small products instead of the forward recursion's
    O(N·n_controls).
    """
    S, N, nx, _ = A.shape
    nu = B.shape[-1]
    nc = N + 1 if B_next is not None else N
    M = np.broadcast_to(np.eye(nx), (S, nx, nx)).copy()
    Gamma = np.zeros((S, nx, nc, nu))
    for k in range(N - 1, -1, -1):
        Gamma[:, :, k, :] += M @ B[:, k]
        if B_next is not None:
            Gamma[:, :, k + 1, :] += M @ B_next[:, k]
        M = M @ A[:, k]
    return M, Gamma.reshape(S, nx, nc * nu)
