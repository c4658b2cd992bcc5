r"""Nonlinear models, their linearisations, and continuous true plants.

A :class:`NonlinearSystem` is :math:`\dot x = f(x, u, p)` (continuous, ``dt=None``) or
:math:`x^+ = f(x, u, p)` (discrete, sampling time ``dt``), with ``f`` written with numpy.
:meth:`NonlinearSystem.linearize` returns the affine :class:`~msmpc.model.DiscreteSystem`
that is exact at the point :math:`(\bar x, \bar u)`:

.. math::
    A = \partial f/\partial x, \quad B = \partial f/\partial u, \quad
    c = f(\bar x, \bar u, p) - A \bar x - B \bar u,

discretised for a continuous ``f`` by the exact zero-order hold of this affine model
(``method="zoh"``, what ``LinearSystem(A, B, c=c).discretize(dt, "zoh")`` gives), or by
differentiating ``f`` integrated with classical Runge-Kutta (``method="rk4"``: the
Jacobians of the RK4 step map, and :math:`c` so that the affine model reproduces the RK4 step
at the point exactly), or by differentiating ``f``'s orthogonal-collocation step
(``method="collocation"``, do-mpc's discretisation: :mod:`msmpc.model.collocation`, with
Jacobians from the implicit-function theorem).  ``"rk4"``, ``"collocation"`` and ``"euler"``
linearise a step map :math:`F(x, u, p)` exactly (its value and Jacobians at the point), so
successive linearisation iterated to a fixed point solves the NLP with those dynamics;
``"zoh"`` is the exact flow of each linearisation instead.  :meth:`NonlinearSystem.discretize`
returns the step map itself as a discrete model.

Jacobians
---------
* ``"complex-step"`` — :math:`\partial f/\partial z_i = \operatorname{Im} f(z + i h e_i)/h`
  with :math:`h = 10^{-20}\max(1, |z_i|)`: no subtraction, so the result is exact to
  rounding (relative error ~1e-15) for any ``f`` built from analytic numpy operations
  (``+ - * / ** exp log sin ...``); ``abs``, ``max``, comparisons or ``float()`` casts break it.
* ``"central"`` — :math:`(f(z + h e_i) - f(z - h e_i)) / 2h` with
  :math:`h = \epsilon^{1/3}\max(1, |z_i|)`: error ~ :math:`\epsilon^{2/3} \approx 4\cdot
  10^{-11}` relative to the scale of ``f``'s third derivative.
* ``"auto"`` (default) — complex step if, at the first linearisation point, it runs on
  complex inputs and agrees with central differences (to 1e-5 relative; this catches
  ``abs``/``max``/casts that would make it wrong silently), central differences otherwise.
* a user ``jacobian(x, u, p) -> (A, B)`` replaces both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import KW_ONLY, dataclass, field
from typing import Any

import numpy as np

from .._validation import as_array, check_choice, check_finite, keywords_checked, positive_int
from ..errors import ModelError, ShapeError, ValidationError
from ._differentiation import (
    batch_jacobians,
    central_jacobian,
    complex_jacobian,
    complex_step_works,
    user_jacobian,
)
from .collocation import collocation_map
from .systems import DiscreteSystem, LinearSystem, check_dt, collocation_options

__all__ = [
    "DIFFERENTIATION_METHODS",
    "IVP_METHODS",
    "LINEARIZATION_METHODS",
    "STEP_MAPS",
    "ContinuousPlant",
    "NonlinearSystem",
    "parameter_values",
]

#: Ways of computing the Jacobians of ``f``.
DIFFERENTIATION_METHODS = ("auto", "complex-step", "central")
#: ``solve_ivp`` methods a :class:`ContinuousPlant` may use.
IVP_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
#: Discretisations of a continuous ``f``'s linearisation.
LINEARIZATION_METHODS = ("zoh", "rk4", "euler", "collocation")
#: Discretisations of a continuous ``f`` itself (:meth:`NonlinearSystem.discretize`).
STEP_MAPS = ("rk4", "collocation")


@keywords_checked
@dataclass(frozen=True, eq=False)
class NonlinearSystem:
    r"""Nonlinear model :math:`\dot x = f(x, u, p)` or :math:`x^+ = f(x, u, p)`.

    Parameters
    ----------
    f : callable
        ``f(x, u, p) -> (nx,)``; ``p`` is ``None`` when ``n_params == 0``.
    nx, nu : int
        Numbers of states and inputs (>= 1).
    n_params : int
        Number of (uncertain) parameters ``p``.
    dt : float, optional
        ``None`` (default): ``f`` is the continuous-time right-hand side.  A number: ``f``
        is the discrete map over one sampling time ``dt``.
    jacobian : callable, optional
        ``jacobian(x, u, p) -> (A, B)``, the analytic :math:`\partial f/\partial x` (nx, nx)
        and :math:`\partial f/\partial u` (nx, nu).
    differentiation : {"auto", "complex-step", "central"}
        How Jacobians are computed without ``jacobian`` (see the module docstring).
    """

    f: Callable[..., Any]
    nx: int
    nu: int
    n_params: int = 0
    _: KW_ONLY
    dt: float | None = None
    jacobian: Callable[..., Any] | None = None
    differentiation: str = "auto"
    _complex_ok: list = field(init=False, repr=False, default_factory=list)
    _batch_ok: list = field(init=False, repr=False, default_factory=list)

    def __post_init__(self) -> None:
        if not callable(self.f):
            raise ValidationError(f"f must be callable f(x, u, p), got {type(self.f).__name__}")
        if self.jacobian is not None and not callable(self.jacobian):
            raise ValidationError(
                f"jacobian must be callable jacobian(x, u, p) -> (A, B), got "
                f"{type(self.jacobian).__name__}"
            )
        object.__setattr__(self, "nx", positive_int("nx", self.nx))
        object.__setattr__(self, "nu", positive_int("nu", self.nu))
        object.__setattr__(self, "n_params", positive_int("n_params", self.n_params, minimum=0))
        if self.dt is not None:
            object.__setattr__(self, "dt", check_dt(self.dt))
        check_choice("differentiation", self.differentiation, DIFFERENTIATION_METHODS)

    @property
    def is_continuous(self) -> bool:
        """Whether ``f`` is a continuous-time right-hand side (``dt is None``)."""
        return self.dt is None

    # -- evaluation ---------------------------------------------------------------------
    def _point(self, x: Any, u: Any, p: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        x = check_finite("x", as_array("x", x)).reshape(-1)
        u = check_finite("u", as_array("u", u)).reshape(-1)
        if x.shape != (self.nx,):
            raise ShapeError(f"x must have shape ({self.nx},), got {x.shape}")
        if u.shape != (self.nu,):
            raise ShapeError(f"u must have shape ({self.nu},), got {u.shape}")
        return x, u, self.parameters_of(p)

    def parameters_of(self, p: Any) -> np.ndarray | None:
        """Return ``p`` validated as this model's parameter vector (None without any).

        Parameters
        ----------
        p : array_like (n_params,) or None
            The parameter values to check.
        """
        if self.n_params == 0:
            if p is not None and np.size(p):
                raise ValidationError("p was given but the model has n_params = 0")
            return None
        if p is None:
            raise ValidationError(f"the model has n_params = {self.n_params}: pass p")
        p = check_finite("p", as_array("p", p)).reshape(-1)
        if p.shape != (self.n_params,):
            raise ShapeError(f"p must have shape ({self.n_params},), got {p.shape}")
        return p

    def _call(self, x, u, p, *, complex_ok: bool = False) -> np.ndarray:
        try:
            out = self.f(x, u, p)
        except Exception as exc:  # the user's function: report it as the model's failure
            raise ModelError(f"f(x, u, p) raised {type(exc).__name__}: {exc}") from exc
        if out is None:
            raise ModelError(f"f(x, u, p) returned None; it must return shape ({self.nx},)")
        out = np.asarray(out)
        if out.size != self.nx:
            raise ModelError(f"f(x, u, p) returned shape {out.shape}, expected ({self.nx},)")
        out = out.reshape(self.nx)
        if not complex_ok:
            if out.dtype.kind not in "fiub":
                raise ModelError(f"f(x, u, p) returned {out.dtype} values, expected real numbers")
            out = out.astype(float)
        if not np.all(np.isfinite(out)):
            raise ModelError(f"f(x, u, p) is not finite at x={x}, u={u}, p={p}: {out}")
        return out

    def evaluate(self, x: Any, u: Any, p: Any = None) -> np.ndarray:
        """Return ``f(x, u, p)``, checked: shape (nx,), finite.

        Parameters
        ----------
        x : array_like (nx,)
            State.
        u : array_like (nu,)
            Input.
        p : array_like (n_params,), optional
            Parameters (required when the model has any).
        """
        return self._call(*self._point(x, u, p))

    # -- Jacobians ----------------------------------------------------------------------
    def jacobians(self, x: Any, u: Any, p: Any = None) -> tuple[np.ndarray, np.ndarray]:
        r"""Return :math:`(\partial f/\partial x,\; \partial f/\partial u)` at (x, u, p).

        Parameters
        ----------
        x : array_like (nx,)
            State.
        u : array_like (nu,)
            Input.
        p : array_like (n_params,), optional
            Parameters (required when the model has any).
        """
        x, u, p = self._point(x, u, p)
        self._call(x, u, p)  # shape and finiteness of f first, with its own message
        return self._jacobians_of(self._bound(p), x, u, p)

    def _jacobians_of(self, fun, x, u, p, *, of_f: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Return the Jacobians of ``fun(x, u)``.

        ``fun`` is ``f`` itself (``of_f``: a user Jacobian applies) or another map built
        from it (the RK4 step).
        """
        if self.jacobian is not None and of_f:
            return user_jacobian(self.jacobian, x, u, p, self.nx, self.nu)
        z = np.concatenate([x, u])
        if self._use_complex(fun, z):
            J = complex_jacobian(fun, z, self.nx)
        else:
            J = central_jacobian(fun, z, self.nx)
        if not np.all(np.isfinite(J)):
            raise ModelError(f"the Jacobian of f is not finite at x={x}, u={u}")
        return J[:, : self.nx], J[:, self.nx :]

    def _use_complex(self, fun, z) -> bool:
        if self.differentiation != "auto":
            return self.differentiation == "complex-step"
        if not self._complex_ok:  # decided once, on the first Jacobian
            self._complex_ok.append(complex_step_works(fun, z, self.nx))
        return self._complex_ok[0]

    # -- discretisation -------------------------------------------------------------------
    def step_length(self, dt: Any) -> float:
        """Return the discretisation step: ``dt`` (checked) if continuous, else the own one.

        Parameters
        ----------
        dt : float or None
            The sampling time asked for (required for a continuous model).
        """
        if self.is_continuous:
            if dt is None:
                raise ValidationError(
                    "this NonlinearSystem is continuous (dt=None): pass dt= to discretise "
                    "its linearisation"
                )
            return check_dt(dt)
        if dt is not None and check_dt(dt) != self.dt:
            raise ValidationError(
                f"this NonlinearSystem is discrete with dt={self.dt}; got dt={dt}"
            )
        assert self.dt is not None  # a discrete model has its step
        return float(self.dt)

    def rk4_step(self, x: Any, u: Any, p: Any = None, *, dt: Any, substeps: int = 1) -> Any:
        """One classical Runge-Kutta step of a continuous ``f`` over ``dt`` (u held).

        Parameters
        ----------
        x : array_like (nx,)
            State at the start of the step.
        u : array_like (nu,)
            Input held over the step.
        p : array_like (n_params,), optional
            Parameters.
        dt : float
            Step length, > 0.
        substeps : int
            Runge-Kutta substeps within ``dt``.
        """
        if not self.is_continuous:
            raise ValidationError("rk4_step integrates a continuous model (dt=None)")
        x, u, p = self._point(x, u, p)
        return _rk4(lambda xx, uu: self._call(xx, uu, p), x, u, check_dt(dt), substeps)

    def linearize(
        self,
        x: Any,
        u: Any,
        p: Any = None,
        *,
        dt: Any = None,
        method: str = "zoh",
        substeps: int = 1,
        degree: int | None = None,
        scheme: str | None = None,
    ) -> DiscreteSystem:
        r"""Affine discrete model exact at :math:`(\bar x, \bar u)` (see the module docstring).

        Parameters
        ----------
        x, u : array_like, shapes (nx,), (nu,)
            The linearisation point.
        p : array_like, shape (n_params,), optional
            Parameter values (required when ``n_params > 0``).
        dt : float, optional
            Sampling time for a continuous model (required there); a discrete model
            uses its own (a different value is an error).
        method : {"zoh", "rk4", "euler", "collocation"}
            Discretisation of a continuous model; ignored for a discrete one.
        substeps : int
            RK4 sub-steps or collocation finite elements per sampling time.
        degree : int, optional
            Collocation points per element (``method="collocation"``; default 2).
        scheme : {"radau", "legendre"}, optional
            Collocation points (``method="collocation"``; default ``"radau"``).

        Returns
        -------
        DiscreteSystem
            With ``c`` such that ``A x̄ + B ū + c`` equals the (discretised) model's step
            from the point.
        """
        check_choice("method", method, LINEARIZATION_METHODS)
        tableau, elements = collocation_options(method, degree, scheme, substeps)
        h = self.step_length(dt)
        x, u, p = self._point(x, u, p)
        f0 = self._call(x, u, p)
        if tableau is not None and self.is_continuous:
            x1, Jx, Ju = collocation_map(
                _batch_model(self, [p]), x[None], u[None], h / elements, tableau, elements
            )
            A, B = Jx[0], Ju[0]
            return DiscreteSystem(A, B, c=x1[0] - A @ x - B @ u, dt=h, method="collocation")
        if not self.is_continuous:
            A, B = self._jacobians_of(self._bound(p), x, u, p)
            c = f0 - A @ x - B @ u
            return DiscreteSystem(A, B, c=c, dt=h, method="given")
        if method == "rk4":
            substeps = positive_int("substeps", substeps)
            f = self._bound(p)
            A, B = self._jacobians_of(
                lambda xx, uu: _rk4(f, xx, uu, h, substeps), x, u, p, of_f=False
            )
            c = _rk4(lambda xx, uu: self._call(xx, uu, p), x, u, h, substeps) - A @ x - B @ u
            return DiscreteSystem(A, B, c=c, dt=h, method="rk4")
        A, B = self._jacobians_of(self._bound(p), x, u, p)
        c = f0 - A @ x - B @ u
        return LinearSystem(A, B, c=c).discretize(h, method)

    def _bound(self, p):
        """``f`` with ``p`` fixed, as a map of (x, u)."""
        f = self.f
        return lambda xx, uu: f(xx, uu, p)

    def linearize_many(
        self,
        x: Any,
        u: Any,
        parameters: Any = None,
        *,
        dt: Any = None,
        method: str = "zoh",
        substeps: int = 1,
        degree: int | None = None,
        scheme: str | None = None,
    ) -> list[DiscreteSystem]:
        """:meth:`linearize` at many points at once: x (n, nx), u (n, nu), p (n, n_params).

        When ``f`` accepts column-stacked arguments — ``f(X, U, P)`` with X (nx, m) returning
        (nx, m), as any ``f`` written with elementwise numpy operations on ``x[i]`` does —
        every function value and Jacobian column of all points comes from one call (tried
        once and checked against a single-point call; otherwise point by point), the
        zero-order holds are one batched matrix exponential, and the collocation steps of
        all points are one batched Newton solve.  Same results as :meth:`linearize` per
        point (``"rk4"`` goes point by point).  :meth:`linearize_arrays` returns the same
        models as stacked arrays.

        Parameters
        ----------
        x : array_like (n, nx)
            Linearisation states.
        u : array_like (n, nu)
            Linearisation inputs.
        parameters : array_like (n, n_params), optional
            Parameters of each point.
        dt : float, optional
            Sampling time of a continuous model.
        method : {"zoh", "rk4", "euler", "collocation"}
            Discretisation of each linearisation.
        substeps, degree, scheme
            As in :meth:`linearize`.
        """
        options = dict(dt=dt, method=method, substeps=substeps, degree=degree, scheme=scheme)
        batched = _batched_linearization(self, x, u, parameters, **options)
        if isinstance(batched, list):
            return batched
        A, B, c, label = batched
        h = self.step_length(dt)
        return [DiscreteSystem.from_trusted(A[i], B[i], c[i], h, label) for i in range(len(A))]

    def linearize_arrays(self, x: Any, u: Any, parameters: Any = None, *, dt: Any = None,
                         method: str = "zoh", substeps: int = 1, degree: int | None = None,
                         scheme: str | None = None) -> tuple[np.ndarray, ...]:  # fmt: skip
        r"""Return the models of :meth:`linearize_many` as stacked, read-only arrays.

        Point ``i``'s step is :math:`x^+ \approx A_i x + B_i u + c_i`, exact at
        :math:`(x_i, u_i)`.  No model object is built (the per-iteration path of
        :class:`~msmpc.SuccessiveLinearizationMPC`).

        Parameters
        ----------
        x, u, parameters, dt, method, substeps, degree, scheme
            As in :meth:`linearize_many` (``parameters`` may be one vector for all points).

        Returns
        -------
        A : ndarray (n, nx, nx)
        B : ndarray (n, nx, nu)
        c : ndarray (n, nx)
        """
        options = dict(dt=dt, method=method, substeps=substeps, degree=degree, scheme=scheme)
        batched = _batched_linearization(self, x, u, parameters, **options)
        return _stacked(batched, self.nx) if isinstance(batched, list) else batched[:3]

    def discretize(
        self,
        dt: Any,
        method: str = "collocation",
        *,
        substeps: int = 1,
        degree: int | None = None,
        scheme: str | None = None,
    ) -> NonlinearSystem:
        r"""Return the discrete model :math:`x^+ = F(x, u, p)` of this one over ``dt``.

        Its ``f`` is the step map (the collocation step of :mod:`msmpc.model.collocation`,
        or ``substeps`` classical Runge-Kutta steps), its ``jacobian`` the map's exact
        Jacobians (implicit-function theorem for collocation, complex step or central
        differences through RK4), so :meth:`linearize` of the result equals
        ``linearize(..., method=method)`` of this model.

        Parameters
        ----------
        dt : float
            Sampling time, > 0.
        method : {"collocation", "rk4"}
            The step map.
        substeps : int
            Finite elements (collocation, do-mpc's ``collocation_ni``) or RK4 steps per
            sampling time.
        degree, scheme
            Collocation degree (default 2) and points (default ``"radau"``).
        """
        if not self.is_continuous:
            raise ValidationError("discretize needs a continuous model (dt=None)")
        check_choice("method", method, STEP_MAPS)
        h = check_dt(dt)
        collocation_options(method, degree, scheme, substeps)  # validated now, not per call
        options = dict(dt=h, method=method, substeps=substeps, degree=degree, scheme=scheme)
        return _step_map(self, options)

    def _batch_jacobians(self, X, U, P):
        complex_ok = self._use_complex(self._bound(P[0]), np.concatenate([X[0], U[0]]))
        return batch_jacobians(self.f, X, U, P, complex_ok, self.nx)

    def linearize_scenarios(
        self, x: Any, u: Any, parameters: Any = None, **kwargs: Any
    ) -> list[DiscreteSystem]:
        """One :meth:`linearize` per parameter realisation (see :func:`parameter_values`).

        Parameters
        ----------
        x : array_like (nx,)
            Linearisation state.
        u : array_like (nu,)
            Linearisation input.
        parameters : Box, Polytope or array_like (n, n_params), optional
            The realisations (:func:`~msmpc.model.parameter_values`).
        **kwargs
            Passed to :meth:`linearize` (``dt``, ``method``).
        """
        values = parameter_values(parameters, self.n_params)
        return [self.linearize(x, u, None if p is None else p, **kwargs) for p in values]


def _step_map(model: NonlinearSystem, options: dict) -> NonlinearSystem:
    """Return the discrete model with f and Jacobian of ``model.linearize(..., **options)``."""

    def step(x, u, p):
        return model.linearize(x, u, p, **options).step(x, u)

    def jacobian(x, u, p):
        lin = model.linearize(x, u, p, **options)
        return lin.A, lin.B

    return NonlinearSystem(step, model.nx, model.nu, model.n_params, dt=options["dt"],
                           jacobian=jacobian)  # fmt: skip


def _batched_linearization(model: NonlinearSystem, x, u, parameters, *, dt, method, substeps,
                           degree, scheme):  # fmt: skip
    """Return ``(A, B, c, method label)`` of all points at once, or the per-point models."""
    check_choice("method", method, LINEARIZATION_METHODS)
    tableau, elements = collocation_options(method, degree, scheme, substeps)
    h = model.step_length(dt)
    X = _points("x", x, model.nx)
    U = _points("u", u, model.nu)
    n = X.shape[0]
    P = _broadcast_parameters(parameters, model.n_params, n)
    if U.shape[0] != n:
        raise ShapeError(f"x has {n} points but u has {U.shape[0]}")
    if tableau is not None and model.is_continuous:
        x1, A, B = collocation_map(_batch_model(model, P), X, U, h / elements, tableau,
                                   elements)  # fmt: skip
        c, label = x1 - np.einsum("nij,nj->ni", A, X) - np.einsum("nij,nj->ni", B, U), method
    elif method == "rk4" or model.jacobian is not None or not _takes_columns(model, X, U, P):
        return [model.linearize(X[i], U[i], P[i], dt=dt, method=method, substeps=substeps)
                for i in range(n)]  # fmt: skip
    else:
        A, B, f0 = model._batch_jacobians(X, U, P)
        c = f0 - np.einsum("nij,nj->ni", A, X) - np.einsum("nij,nj->ni", B, U)
        label = "given"
        if model.is_continuous:
            (A, B, c), label = _batch_discretize(A, B, c, h, method), method
    for arr in (A, B, c):  # models built on them keep read-only views, not copies
        arr.setflags(write=False)
    return A, B, c, label


def _stacked(models: list, nx: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(A, B, c)`` of point-by-point models, stacked and read-only."""
    arrays = (
        np.array([m.A for m in models]),
        np.array([m.B for m in models]),
        np.array([np.zeros(nx) if m.c is None else m.c for m in models]),
    )
    for arr in arrays:
        arr.setflags(write=False)
    return arrays


def _batch_model(model: NonlinearSystem, P: list) -> Any:
    """``fun(X, U, owner, jacobians) -> (f, f_x, f_u)`` on rows, the parameters ``P[owner]``.

    One column-stacked call of ``f`` for every row (and Jacobian column) when ``f`` takes
    them (see :meth:`NonlinearSystem.linearize_many`), else row by row (also with a user
    Jacobian).
    """
    P_rows = None if P[0] is None else np.array(P, dtype=float)

    def fun(X: np.ndarray, U: np.ndarray, owner: np.ndarray, jacobians: bool):
        rows: Any = [None] * len(owner) if P_rows is None else P_rows[owner]
        columns = _takes_columns(model, X[:1], U[:1], rows[:1])
        if columns and not jacobians:
            Pm = None if P_rows is None else rows.T
            out = np.asarray(model.f(X.T, U.T, Pm), dtype=float)
            if out.shape != (model.nx, X.shape[0]) or not np.all(np.isfinite(out)):
                raise ModelError("f is not finite (or not of shape (nx, m)) at a stage point")
            return out.T, None, None
        if columns and model.jacobian is None:
            A, B, f0 = model._batch_jacobians(X, U, rows)
            return f0, A, B
        f0 = np.array([model._call(X[i], U[i], rows[i]) for i in range(len(rows))])
        if not jacobians:
            return f0, None, None
        pairs = [model._jacobians_of(model._bound(rows[i]), X[i], U[i], rows[i])
                 for i in range(len(rows))]  # fmt: skip
        return f0, np.array([a for a, _ in pairs]), np.array([b for _, b in pairs])

    return fun


def _takes_columns(model: NonlinearSystem, X, U, P) -> bool:
    """Whether ``f`` takes column-stacked points (decided once, checked on one point)."""
    if not model._batch_ok:
        ok = False
        try:
            Pm = None if P[0] is None else np.stack(P[:1], axis=1)
            out = np.asarray(model.f(X[:1].T, U[:1].T, Pm))
            ok = out.shape == (model.nx, 1) and np.allclose(
                out[:, 0], model._call(X[0], U[0], P[0]), rtol=1e-14, atol=0.0
            )
        except Exception:
            ok = False
        model._batch_ok.append(ok)
    return model._batch_ok[0]


def _points(name: str, value: Any, width: int) -> np.ndarray:
    """Points as rows (n, width); a single (width,) point is one row."""
    arr = check_finite(name, as_array(name, value))
    if arr.ndim == 1 and arr.size == width:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != width or arr.shape[0] == 0:
        raise ShapeError(f"{name} must have shape (n, {width}), got {arr.shape}")
    return arr


def _broadcast_parameters(parameters: Any, n_params: int, n: int) -> list:
    """Each point's parameter vector (n_params,), checked once for all points (None without)."""
    if n_params == 0:
        if parameters is not None and np.size(parameters):
            raise ValidationError("parameters were given but the model has n_params = 0")
        return [None] * n
    if parameters is None:
        raise ValidationError(f"the model has n_params = {n_params}: pass parameters")
    values = check_finite("parameters", as_array("parameters", parameters))
    if values.size not in (n_params, n * n_params):
        raise ShapeError(
            f"parameters must have shape ({n}, {n_params}) or ({n_params},), got {values.shape}"
        )
    return list(np.broadcast_to(values.reshape(-1, n_params), (n, n_params)))


def _batch_discretize(A, B, c, h: float, method: str):
    """Zero-order hold (or Euler) of n affine models at once: one batched ``expm``."""
    n, nx, nu = B.shape
    if method == "euler":
        return np.eye(nx) + h * A, h * B, h * c
    k = nx + nu + 1
    M = np.zeros((n, k, k))
    M[:, :nx, :nx] = A * h
    M[:, :nx, nx : nx + nu] = B * h
    M[:, :nx, -1] = c * h
    with np.errstate(all="ignore"):
        phi = _batch_expm(M)
    if not np.all(np.isfinite(phi)):
        raise ValidationError(f"zoh discretisation overflows for dt={h}; use a smaller dt")
    return phi[:, :nx, :nx], phi[:, :nx, nx : nx + nu], phi[:, :nx, -1]


#: Taylor order of :func:`_batch_expm` after scaling to norm <= 1/2: remainder
#: < 0.5**17 / 17! ~ 2e-20, far below rounding.
_EXPM_ORDER = 16


def _batch_expm(M: np.ndarray) -> np.ndarray:
    r"""Matrix exponentials of a stack (n, k, k): scaling and squaring of a Taylor series.

    Scaled by :math:`2^{-s}` to 1-norm at most 1/2, the order-16 Taylor polynomial (Horner
    form) is exact to rounding; then squared s times.  Vectorised over the stack (scipy's
    ``expm`` loops over it in Python).
    """
    norm = float(np.abs(M).sum(axis=-2).max()) if M.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    if not np.isfinite(norm) or s > 1000:
        return np.full_like(M, np.inf)
    X = M / 2.0**s
    eye = np.broadcast_to(np.eye(M.shape[-1]), M.shape)
    E = eye.copy()
    for j in range(_EXPM_ORDER, 0, -1):
        E = eye + (X @ E) / j
    for _ in range(s):
        E = E @ E
    return E


def _rk4(fun, x, u, h: float, substeps: int):
    s = h / substeps
    for _ in range(substeps):
        k1 = fun(x, u)
        k2 = fun(x + 0.5 * s * k1, u)
        k3 = fun(x + 0.5 * s * k2, u)
        k4 = fun(x + s * k3, u)
        x = x + (s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def parameter_values(parameters: Any, n_params: int) -> list[np.ndarray | None]:
    """Return the parameter realisations of a model: a list of (n_params,) arrays.

    ``parameters`` is a :class:`~msmpc.model.Box` / :class:`~msmpc.model.Polytope`
    (its vertices), an array (n, n_params) of values (e.g. do-mpc's grid of all
    combinations), or ``None`` for a model without parameters (one realisation, ``None``).
    """
    from .uncertainty import Box, Polytope

    if parameters is None:
        if n_params:
            raise ValidationError(
                f"the model has n_params = {n_params}: pass parameters (a Box, Polytope or "
                "an (n, n_params) array)"
            )
        return [None]
    if isinstance(parameters, (Box, Polytope)):
        values = parameters.vertices()
    else:
        values = check_finite("parameters", as_array("parameters", parameters))
        if values.ndim == 1 and n_params == 1:
            values = values[:, None]
        elif values.ndim == 1 and values.size == n_params:
            values = values[None, :]
    if values.ndim != 2 or values.shape[1] != n_params or values.shape[0] == 0:
        raise ShapeError(
            f"parameters must give (n, n_params={n_params}) values, got shape {values.shape}"
        )
    return [np.array(v) for v in values]


@keywords_checked
@dataclass(frozen=True, eq=False)
class ContinuousPlant:
    r"""A true plant :math:`\dot x = f(x, u, p)` simulated over each sampling time.

    ``plant(x, u, k)`` integrates from ``x`` over ``dt`` with ``u`` held (zero-order hold)
    by :func:`scipy.integrate.solve_ivp`, adds the process noise of step ``k`` if asked,
    and returns the next state; usable as the plant of :func:`~msmpc.experiments.closed_loop`.

    Parameters
    ----------
    f : callable or NonlinearSystem
        ``f(x, u, p)`` (a continuous :class:`NonlinearSystem` is used through its checks).
    dt : float
        Sampling time, > 0.
    p : array_like, optional
        The true parameter values.
    method : str
        ``solve_ivp`` method (``"RK45"``, ``"LSODA"``, ``"BDF"``, ...).
    rtol, atol : float
        ``solve_ivp`` tolerances.
    process_noise : array_like, optional
        Standard deviations (nx,) or covariance (nx, nx) of an additive Gaussian noise on
        the state after each step; the draw of step ``k`` depends on ``(seed, k)`` only,
        so runs are reproducible in any order.
    seed : int
    """

    f: Any
    dt: float
    p: Any = None
    _: KW_ONLY
    method: str = "RK45"
    rtol: float = 1e-8
    atol: float = 1e-10
    process_noise: Any = None
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "dt", check_dt(self.dt))
        if isinstance(self.f, NonlinearSystem):
            if not self.f.is_continuous:
                raise ValidationError("ContinuousPlant needs a continuous model (dt=None)")
            object.__setattr__(self, "p", self.f.parameters_of(self.p))
        elif not callable(self.f):
            raise ValidationError(f"f must be callable f(x, u, p), got {type(self.f).__name__}")
        elif self.p is not None:
            object.__setattr__(self, "p", check_finite("p", as_array("p", self.p)))
        for name in ("rtol", "atol"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not val > 0:
                raise ValidationError(f"{name} must be a number > 0, got {val!r}")
        check_choice("method", self.method, IVP_METHODS)
        if self.process_noise is not None:
            noise = check_finite("process_noise", as_array("process_noise", self.process_noise))
            if noise.ndim > 2 or (noise.ndim == 2 and noise.shape[0] != noise.shape[1]):
                raise ShapeError(
                    f"process_noise must be (nx,) std devs or an (nx, nx) covariance, got "
                    f"{noise.shape}"
                )
            if noise.ndim == 2:
                eigs = np.linalg.eigvalsh(0.5 * (noise + noise.T))
                tol = 1e-12 * max(float(np.abs(eigs).max(initial=0.0)), 1e-300)
                if not np.allclose(noise, noise.T, rtol=1e-10, atol=0.0) or eigs.min() < -tol:
                    raise ValidationError(
                        "process_noise as an (nx, nx) covariance must be symmetric positive "
                        f"semidefinite, got eigenvalues down to {eigs.min():.3g}; pass "
                        "standard deviations as an (nx,) vector for independent noise"
                    )
            elif (noise < 0).any():
                raise ValidationError(
                    f"process_noise standard deviations must be >= 0, got {noise.tolist()}"
                )
            object.__setattr__(self, "process_noise", noise)
        positive_int("seed", self.seed, minimum=0)

    def _rhs(self, u: np.ndarray):
        if isinstance(self.f, NonlinearSystem):
            model, p = self.f, self.p
            return lambda t, x: model._call(x, u, p)
        f, p = self.f, self.p

        def rhs(t, x):
            try:
                out = np.asarray(f(x, u, p), dtype=float).reshape(-1)
            except Exception as exc:  # the user's function: report it as the plant's failure
                raise ModelError(f"f(x, u, p) raised {type(exc).__name__}: {exc}") from exc
            if out.shape != x.shape or not np.all(np.isfinite(out)):
                # a NaN right-hand side would make solve_ivp shrink its step forever
                raise ModelError(f"f(x, u, p) returned {out} at x={x}, u={u} (t={t:.3g})")
            return out

        return rhs

    def __call__(self, x: Any, u: Any, k: int = 0) -> np.ndarray:
        """Return the state after one sampling time from ``x`` under input ``u``."""
        from scipy.integrate import solve_ivp

        x = check_finite("x", as_array("x", x)).reshape(-1)
        u = check_finite("u", as_array("u", u)).reshape(-1)
        try:
            sol = solve_ivp(
                self._rhs(u), (0.0, self.dt), x, method=self.method, rtol=self.rtol,
                atol=self.atol,
            )  # fmt: skip
        except ModelError as exc:
            raise ModelError(f"ContinuousPlant step {k}: {exc}") from exc
        except ValueError as exc:
            raise ModelError(f"ContinuousPlant step {k}: the ODE solve failed: {exc}") from exc
        if not sol.success:
            raise ModelError(f"ContinuousPlant step {k}: the ODE solve failed: {sol.message}")
        x_next = sol.y[:, -1]
        if x_next.shape != x.shape or not np.all(np.isfinite(x_next)):
            raise ModelError(f"ContinuousPlant step {k}: the state became {x_next}")
        if self.process_noise is not None:
            x_next = x_next + self._noise(k, x_next.size)
        return x_next

    def _noise(self, k: int, n: int) -> np.ndarray:
        noise = self.process_noise
        if noise.shape not in ((), (1,), (n,), (n, n)):
            raise ShapeError(
                f"process_noise has shape {noise.shape}, the state has {n} components: give "
                f"({n},) standard deviations or an ({n}, {n}) covariance"
            )
        rng = np.random.default_rng([self.seed, int(k)])
        if noise.ndim == 2:
            return rng.multivariate_normal(np.zeros(n), noise)
        return rng.standard_normal(n) * np.broadcast_to(noise, (n,))
