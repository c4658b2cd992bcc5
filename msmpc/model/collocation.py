r"""Orthogonal collocation on finite elements: the step map of a continuous model.

A sampling time :math:`T` is split into ``substeps`` finite elements of length
:math:`h = T / n`.  On each element the state is the polynomial of degree ``degree`` = d
through :math:`x(t_0)` and the collocation points :math:`t_0 + c_i h`, :math:`i = 1..d`,
whose derivative equals :math:`f(x, u, p)` at the collocation points (the input is held over
the sampling time).  This is do-mpc's ``state_discretization="collocation"``
(``collocation_deg`` = d, ``collocation_type`` = ``"radau"`` or ``"legendre"``,
``collocation_ni`` = n) with the collocation states eliminated: the d collocation
conditions are solved for the stage derivatives :math:`K_i = f(X_i, u, p)`,

.. math::
    X_i = x_0 + h \sum_j a_{ij} K_j, \qquad x_1 = x_0 + h \sum_i b_i K_i,

with :math:`a_{ij} = \int_0^{c_i} \ell_j`, :math:`b_j = \int_0^1 \ell_j` over the Lagrange
basis :math:`\ell_j` of the points — the implicit Runge-Kutta form of the same polynomial
(Radau IIA of order 2d − 1 with :math:`c_d = 1`; Gauss-Legendre of order 2d, whose end state is
the polynomial extrapolated to 1).  On :math:`\dot x = \lambda x` one element multiplies by
the (d − 1, d) Padé approximant of :math:`e^{\lambda h}` (Radau) or the (d, d) one
(Legendre): both are A-stable, Radau also L-stable (its factor tends to 0 as
:math:`\lambda h \to -\infty`), which is why it suits stiff models.

For a linear model the map is linear and computed in closed form
(:func:`linear_collocation`); for a nonlinear one the stage equations are solved by Newton's
method (:func:`collocation_map`), batched over many points, and the Jacobians of the map come
from the implicit-function theorem on the converged stage equations (exact to the
Jacobians of ``f``).

When is ZOH better?  For a *linear* model with the input held, ``"zoh"`` is the exact
flow; collocation is an approximation of it of order 2d − 1 (Radau) in h.  Use collocation to
reproduce a do-mpc controller (its predictions are the collocation map, not the flow), or
for a nonlinear model where the collocation map is the NLP's own discretisation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from .._validation import check_choice, positive_int
from ..errors import ModelError, ValidationError

__all__ = [
    "COLLOCATION_SCHEMES",
    "MAX_COLLOCATION_DEGREE",
    "CollocationTableau",
    "collocation_map",
    "collocation_tableau",
    "linear_collocation",
]

#: The collocation points: Radau IIA (right end included) or Gauss-Legendre.
COLLOCATION_SCHEMES = ("radau", "legendre")
#: Highest degree accepted (the Vandermonde solve of the tableau stays accurate below it).
MAX_COLLOCATION_DEGREE = 9
_NEWTON_ITERATIONS = 60
_REFRESH = 6  # simplified-Newton iterations between Jacobian evaluations


@dataclass(frozen=True)
class CollocationTableau:
    r"""The implicit Runge-Kutta tableau of a collocation scheme.

    Attributes
    ----------
    degree : int
        d, the number of collocation points.
    scheme : str
        ``"radau"`` or ``"legendre"``.
    points : ndarray (d,)
        :math:`c_i \in (0, 1]`, increasing.
    a : ndarray (d, d)
        :math:`a_{ij} = \int_0^{c_i} \ell_j(\tau)\,d\tau`.
    b : ndarray (d,)
        :math:`b_j = \int_0^1 \ell_j(\tau)\,d\tau`.
    """

    degree: int
    scheme: str
    points: np.ndarray
    a: np.ndarray
    b: np.ndarray


def collocation_tableau(degree: int = 2, scheme: str = "radau") -> CollocationTableau:
    """Return the tableau of ``degree`` collocation points of ``scheme`` (cached).

    Parameters
    ----------
    degree : int
        Number of collocation points d, in 1..9 (do-mpc's ``collocation_deg``).
    scheme : {"radau", "legendre"}
        do-mpc's ``collocation_type``.
    """
    degree = positive_int("degree", degree)
    if degree > MAX_COLLOCATION_DEGREE:
        raise ValidationError(
            f"degree must be at most {MAX_COLLOCATION_DEGREE}, got {degree}: use more "
            "substeps (finite elements) instead of a higher degree"
        )
    check_choice("scheme", scheme, COLLOCATION_SCHEMES)
    return _tableau(degree, scheme)


@lru_cache(maxsize=32)
def _tableau(degree: int, scheme: str) -> CollocationTableau:
    leg = np.polynomial.legendre
    if scheme == "legendre":
        roots = leg.leggauss(degree)[0]
    else:  # Radau IIA: the roots of P_d - P_{d-1} on [-1, 1], which include +1
        coef = np.zeros(degree + 1)
        coef[degree], coef[degree - 1] = 1.0, -1.0
        roots = np.real(leg.legroots(coef))
        roots[-1] = 1.0
    c = np.sort(0.5 * (roots + 1.0))
    powers = np.arange(degree)
    lagrange = np.linalg.inv(c[:, None] ** powers)  # column j: coefficients of l_j
    a = (c[:, None] ** (powers + 1) / (powers + 1)) @ lagrange
    b = (1.0 / (powers + 1)) @ lagrange
    for arr in (c, a, b):
        arr.setflags(write=False)
    return CollocationTableau(degree, scheme, c, a, b)


def linear_collocation(
    A: np.ndarray, G: np.ndarray, h: float, tableau: CollocationTableau, substeps: int
) -> tuple[np.ndarray, np.ndarray]:
    r"""Return the collocation map of :math:`\dot x = A x + G v` (v held): ``(A_d, G_d)``.

    One element: with :math:`M = I_d \otimes I - h\, a \otimes A`,
    :math:`\Phi = I + h (b^\top \otimes I) M^{-1} (1_d \otimes A)` and
    :math:`\Gamma = h (b^\top \otimes I) M^{-1} (1_d \otimes G)`; ``substeps`` elements give
    :math:`A_d = \Phi^n`, :math:`G_d = \sum_{k<n} \Phi^k \Gamma`.

    Parameters
    ----------
    A : ndarray (nx, nx)
        The state matrix.
    G : ndarray (nx, m)
        The columns of every input held over the step (B, and c and E if present).
    h : float
        Element length (the sampling time over ``substeps``).
    tableau : CollocationTableau
        The scheme (:func:`collocation_tableau`).
    substeps : int
        Finite elements per sampling time.
    """
    nx, d = A.shape[0], tableau.degree
    M = np.eye(d * nx) - h * np.kron(tableau.a, A)
    if np.linalg.cond(M) > 1e12:
        raise ValidationError(
            f"collocation is singular for this step: I - h a⊗A is not invertible (h={h}); "
            "use more substeps"
        )
    rhs = np.hstack([np.tile(A, (d, 1)), np.tile(G, (d, 1))])
    K = np.linalg.solve(M, rhs)  # stage derivatives per unit x0 (first nx cols) and v
    weights = h * np.kron(tableau.b, np.eye(nx))
    phi = np.eye(nx) + weights @ K[:, :nx]
    gamma = weights @ K[:, nx:]
    a_d, g_d = np.eye(nx), np.zeros_like(gamma)
    for _ in range(positive_int("substeps", substeps)):
        a_d, g_d = phi @ a_d, phi @ g_d + gamma
    return a_d, g_d


#: ``fun(X, U, owner, jacobians) -> (f, f_x, f_u)`` on r rows: X (r, nx), U (r, nu),
#: ``owner`` (r,) the point each row belongs to (for its parameters) → f (r, nx),
#: ∂f/∂x (r, nx, nx), ∂f/∂u (r, nx, nu); the Jacobians are ``None`` unless ``jacobians``.
BatchModel = Callable[[np.ndarray, np.ndarray, np.ndarray, bool], tuple[Any, Any, Any]]


def collocation_map(
    fun: BatchModel,
    X: np.ndarray,
    U: np.ndarray,
    h: float,
    tableau: CollocationTableau,
    substeps: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Return the collocation step of m points at once: ``(x_next, ∂x⁺/∂x, ∂x⁺/∂u)``.

    Per element, (simplified) Newton on :math:`R(K) = K - f(x_0 + h (a \otimes I) K, u)` (all
    points together, each with its own :math:`(nd \times nd)` Newton matrix
    :math:`I - h\,[a_{ij} f_x(X_i)]`), from :math:`K_i = f(x_0, u)`, to a step below
    :math:`10^{-13}` of the state's scale.  Then, by the implicit-function theorem,
    :math:`\partial K/\partial x_0 = (I - h[a_{ij} f_x(X_i)])^{-1} [f_x(X_i)]`, likewise
    for u, and the elements are chained.

    Parameters
    ----------
    fun : callable
        ``fun(X, U, owner, jacobians) -> (f, f_x, f_u)`` evaluated at many rows at once
        (:data:`BatchModel`).
    X : ndarray (m, nx)
        States at the start of the step.
    U : ndarray (m, nu)
        Inputs held over the step.
    h : float
        Element length.
    tableau : CollocationTableau
        The scheme (:func:`collocation_tableau`).
    substeps : int
        Finite elements per step.
    """
    m, nx = X.shape
    nu, d = U.shape[1], tableau.degree
    a, b = tableau.a, tableau.b
    x0 = X
    Jx = np.broadcast_to(np.eye(nx), (m, nx, nx)).copy()
    Ju = np.zeros((m, nx, nu))
    U_stages = np.repeat(U, d, axis=0)
    for _ in range(substeps):
        K, fx, fu = _solve_stages(fun, x0, U_stages, h, a, m, nx, d)
        x1 = x0 + h * np.einsum("i,mix->mx", b, K)
        newton = _newton_matrix(fx, a, h, m, nx, d)
        rhs = np.concatenate([fx.reshape(m, d * nx, nx), fu.reshape(m, d * nx, nu)], axis=2)
        dK = np.linalg.solve(newton, rhs)  # (m, d*nx, nx+nu)
        step = h * np.einsum("i,mixk->mxk", b, dK.reshape(m, d, nx, nx + nu))
        ax, au = np.eye(nx) + step[:, :, :nx], step[:, :, nx:]
        Jx, Ju = ax @ Jx, ax @ Ju + au
        x0 = x1
    if not np.all(np.isfinite(x0)):
        raise ModelError("the collocation step is not finite at one of the points")
    return x0, Jx, Ju


def _solve_stages(fun, x0, U_stages, h, a, m, nx, d):
    """Solve the stage equations; return K (m, d, nx) and f_x, f_u at the solution.

    Simplified Newton: the Newton matrices of the first stage guess are reused (function
    values only) and refreshed every few iterations if the solve has not converged; the
    Jacobians at the converged stages are evaluated once, for the implicit-function theorem.
    """
    owner = np.repeat(np.arange(m), d)
    f0 = fun(x0, U_stages[::d], owner[::d], False)[0]
    K = np.repeat(f0[:, None, :], d, axis=1)
    scale = 1.0 + np.abs(x0).max(axis=1)  # (m,)
    newton = None
    for iteration in range(_NEWTON_ITERATIONS):
        stages = (x0[:, None, :] + h * np.einsum("ij,mjx->mix", a, K)).reshape(m * d, nx)
        refresh = iteration % _REFRESH == 0
        F, fx, _ = fun(stages, U_stages, owner, refresh)
        if refresh:
            newton = _newton_matrix(fx.reshape(m, d, nx, nx), a, h, m, nx, d)
        residual = (K - F.reshape(m, d, nx)).reshape(m, d * nx, 1)
        delta = np.linalg.solve(newton, residual).reshape(m, d, nx)
        K = K - delta
        if not np.all(np.isfinite(K)):
            break
        if np.all(h * np.abs(delta).max(axis=(1, 2)) <= 1e-13 * scale):
            stages = x0[:, None, :] + h * np.einsum("ij,mjx->mix", a, K)
            _, fx, fu = fun(stages.reshape(m * d, nx), U_stages, owner, True)
            return K, fx.reshape(m, d, nx, nx), fu.reshape(m, d, nx, -1)
    raise ModelError(
        f"the collocation equations did not converge in {_NEWTON_ITERATIONS} Newton "
        f"iterations (element length h={h}): use more substeps or a smaller dt"
    )


def _newton_matrix(fx, a, h, m, nx, d):
    """``I - h [a_ij f_x(X_i)]`` per point, (m, d*nx, d*nx)."""
    blocks = a[None, :, :, None, None] * fx[:, :, None, :, :]  # (m, d, d, nx, nx)
    return np.eye(d * nx) - h * blocks.transpose(0, 1, 3, 2, 4).reshape(m, d * nx, d * nx)
