r"""Linear systems: continuous time, and their discretisations.

A :class:`LinearSystem` is :math:`\dot x = A x + B u + c + E w` (affine term :math:`c`,
additive disturbance :math:`w`).  :meth:`LinearSystem.discretize` returns a
:class:`DiscreteSystem` in the general one-step form

.. math::  x_{k+1} = A_d\,x_k + B_d\,u_k + B^{+}_d\,u_{k+1} + c_d + E_d\,w_k,

with :math:`w` held constant over the step,
which covers zero-order hold and forward Euler (:math:`B^{+}_d = 0`) as well as the
trapezoidal / first-order-hold "TR" defects of direct transcription, whose controls live on
the :math:`N+1` grid points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import KW_ONLY, dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from .._validation import as_array, check_choice, check_finite, keywords_checked, positive_int
from ..errors import ShapeError, ValidationError
from .collocation import CollocationTableau, collocation_tableau, linear_collocation

__all__ = ["DISCRETIZATION_METHODS", "DiscreteSystem", "LinearSystem", "StageSystems"]

#: Discretisation methods understood by :meth:`LinearSystem.discretize`.
DISCRETIZATION_METHODS = ("zoh", "trapezoidal", "foh", "euler", "collocation")


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _kept(arr: np.ndarray) -> np.ndarray:
    """``arr`` itself if already a read-only float array (e.g. a view of one), else a copy."""
    if isinstance(arr, np.ndarray) and arr.dtype == float and not arr.flags.writeable:
        return arr
    return _frozen(arr)


def _optional_matrix(name: str, value: Any, rows: int, vector: bool) -> np.ndarray | None:
    """Validate an optional affine vector ``c`` (rows,) or matrix ``E`` (rows, nw)."""
    if value is None:
        return None
    arr = check_finite(name, as_array(name, value))
    if vector:
        if arr.shape != (rows,):
            raise ShapeError(f"{name} must have shape ({rows},), got {arr.shape}")
        return arr
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2 or arr.shape[0] != rows or arr.shape[1] == 0:
        raise ShapeError(f"{name} must have shape ({rows}, nw) with nw >= 1, got {arr.shape}")
    return arr


def _matrices(A: Any, B: Any, names: tuple[str, str] = ("A", "B")) -> tuple[np.ndarray, ...]:
    a = check_finite(names[0], as_array(names[0], A, ndim=2))
    b = as_array(names[1], B)
    if b.ndim == 1:  # a single-input column given flat
        b = b.reshape(-1, 1)
    check_finite(names[1], b)
    if b.ndim != 2:
        raise ShapeError(f"{names[1]} must be 2-dimensional, got shape {b.shape}")
    if a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ShapeError(f"{names[0]} must be square and non-empty, got shape {a.shape}")
    if b.shape[0] != a.shape[0] or b.shape[1] == 0:
        raise ShapeError(
            f"{names[1]} must have shape ({a.shape[0]}, nu) with nu >= 1 to match "
            f"{names[0]} {a.shape}, got {b.shape}"
        )
    return a, b


@keywords_checked
@dataclass(frozen=True, eq=False)
class DiscreteSystem:
    r"""Discrete-time system :math:`x_{k+1} = A x_k + B u_k + B_{next} u_{k+1} + c + E w_k`.

    Parameters
    ----------
    A : array_like, shape (nx, nx)
        State transition matrix.
    B : array_like, shape (nx, nu)
        Input matrix of the control at the start of the step.
    B_next : array_like, shape (nx, nu), optional
        Input matrix of the control at the end of the step (first-order hold / trapezoidal
        transcription).  ``None`` (default) means zero: a zero-order-hold type system.
    c : array_like, shape (nx,), optional
        Affine term (keyword only; ``None`` = zero), e.g. gravity or a linearisation offset.
    E : array_like, shape (nx, nw), optional
        Disturbance input matrix (keyword only; ``None`` = no disturbance input).  The
        disturbance values come from the problem's ``disturbance`` set (or are passed to
        :meth:`step`).
    dt : float, optional
        Sampling time the system was obtained with (informative; ``None`` if unknown).
    method : str
        How it was obtained (``"zoh"``, ``"trapezoidal"``, ``"euler"`` or ``"given"``).
    """

    A: np.ndarray
    B: np.ndarray
    B_next: np.ndarray | None = None
    _: KW_ONLY
    c: np.ndarray | None = None
    E: np.ndarray | None = None
    dt: float | None = None
    method: str = "given"
    nx: int = field(init=False)
    nu: int = field(init=False)

    def __post_init__(self) -> None:
        a, b = _matrices(self.A, self.B)
        c = _optional_matrix("c", self.c, a.shape[0], vector=True)
        e = _optional_matrix("E", self.E, a.shape[0], vector=False)
        object.__setattr__(self, "c", None if c is None or not np.any(c) else _frozen(c))
        object.__setattr__(self, "E", None if e is None else _frozen(e))
        object.__setattr__(self, "A", _frozen(a))
        object.__setattr__(self, "B", _frozen(b))
        if self.B_next is not None:
            bn = check_finite("B_next", as_array("B_next", self.B_next))
            if bn.ndim == 1:
                bn = bn.reshape(-1, 1)
            if bn.shape != b.shape:
                raise ShapeError(f"B_next must have the shape of B {b.shape}, got {bn.shape}")
            object.__setattr__(self, "B_next", None if not np.any(bn) else _frozen(bn))
        if self.dt is not None:
            check_dt(self.dt)
        object.__setattr__(self, "nx", a.shape[0])
        object.__setattr__(self, "nu", b.shape[1])

    @classmethod
    def from_trusted(cls, A, B, c, dt: float | None, method: str) -> DiscreteSystem:
        """Build from arrays already checked (finite, shapes (nx, nx), (nx, nu), (nx,)).

        Internal fast path of batched linearisation: skips the constructor's validation.
        """
        obj = object.__new__(cls)
        vars(obj).update(  # a frozen dataclass without slots: its fields live in __dict__
            A=_kept(A), B=_kept(B), B_next=None,
            c=_kept(c) if c is not None and c.any() else None, E=None,
            dt=dt, method=method, nx=A.shape[0], nu=B.shape[1],
        )  # fmt: skip
        return obj

    @property
    def nw(self) -> int:
        """Number of disturbance inputs (0 without ``E``)."""
        return 0 if self.E is None else self.E.shape[1]

    @property
    def uses_next_control(self) -> bool:
        """Whether the step depends on :math:`u_{k+1}` (first-order hold / trapezoidal)."""
        return self.B_next is not None

    def step(self, x: Any, u: Any, u_next: Any = None, w: Any = None) -> np.ndarray:
        """Advance one step from ``x`` with ``u`` (``u_next`` if needed, disturbance ``w``).

        Parameters
        ----------
        x : array_like (nx,)
            State.
        u : array_like (nu,)
            Input over the step.
        u_next : array_like (nu,), optional
            The next input, for a first-order-hold term :math:`B^+ u_{k+1}`.
        w : array_like (nw,), optional
            Additive disturbance through ``E``.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float).reshape(self.nu)
        out = self.A @ x + self.B @ u
        if self.c is not None:
            out = out + self.c
        if w is not None:
            if self.E is None:
                raise ValidationError("a disturbance w was given but this system has no E")
            out = out + self.E @ np.asarray(w, dtype=float).reshape(self.nw)
        if self.B_next is not None:
            if u_next is None:
                raise ValidationError(
                    f"this {self.method} system depends on the next control: pass u_next"
                )
            out = out + self.B_next @ np.asarray(u_next, dtype=float).reshape(self.nu)
        return out


def _zoh(A: np.ndarray, extra: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(A_d, G_d)`` of the exact hold of every column of ``extra``."""
    nx, n_in = A.shape[0], extra.shape[1]
    aug = np.zeros((nx + n_in, nx + n_in))
    aug[:nx, :nx] = A * h
    aug[:nx, nx:] = extra * h
    with np.errstate(all="ignore"):
        phi = scipy.linalg.expm(aug)
    if not np.all(np.isfinite(phi)):
        raise ValidationError(
            f"zoh discretisation overflows for dt={h}: exp(A dt) is not finite; use a smaller dt"
        )
    return phi[:nx, :nx], phi[:nx, nx:]


def _trapezoidal(
    A: np.ndarray, extra: np.ndarray, h: float, nu: int
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(A_d, G_d)`` of the trapezoidal defect (inputs h/2, c and E h, held)."""
    nx = A.shape[0]
    m = np.eye(nx) - 0.5 * h * A
    if np.linalg.cond(m) > 1e12:
        raise ValidationError(
            f"trapezoidal discretisation is singular for dt={h}: I - dt/2 A is not invertible"
        )
    a_d = np.linalg.solve(m, np.eye(nx) + 0.5 * h * A)
    scale = np.concatenate([np.full(nu, 0.5 * h), np.full(extra.shape[1] - nu, h)])
    return a_d, np.linalg.solve(m, extra * scale)


def collocation_options(
    method: str, degree: Any, scheme: Any, substeps: Any
) -> tuple[CollocationTableau | None, int]:
    """``(tableau, elements)`` of ``method="collocation"``; ``(None, 1)`` for another method.

    ``degree`` and ``scheme`` belong to collocation only: given with another method they are
    an error rather than ignored.
    """
    if method != "collocation":
        if degree is not None or scheme is not None:
            raise ValidationError(
                f"degree and scheme apply to method='collocation' only, not {method!r}"
            )
        return None, 1
    tableau = collocation_tableau(
        2 if degree is None else degree, "radau" if scheme is None else scheme
    )
    return tableau, positive_int("substeps", 1 if substeps is None else substeps)


def check_dt(dt: Any) -> float:
    if (
        isinstance(dt, bool)
        or not isinstance(dt, (int, float, np.integer, np.floating))
        or not np.isfinite(float(dt))
        or dt <= 0
    ):
        raise ValidationError(f"dt must be a finite number > 0, got {dt!r}")
    return float(dt)


@keywords_checked
@dataclass(frozen=True, eq=False)
class LinearSystem:
    r"""Continuous-time affine system :math:`\dot x = A x + B u + c + E w`.

    Parameters
    ----------
    A : array_like, shape (nx, nx)
    B : array_like, shape (nx, nu)
    c : array_like, shape (nx,), optional
        Constant affine term (keyword only).
    E : array_like, shape (nx, nw), optional
        Disturbance input matrix (keyword only).
    """

    A: np.ndarray
    B: np.ndarray
    _: KW_ONLY
    c: np.ndarray | None = None
    E: np.ndarray | None = None

    def __post_init__(self) -> None:
        a, b = _matrices(self.A, self.B)
        object.__setattr__(self, "A", _frozen(a))
        object.__setattr__(self, "B", _frozen(b))
        c = _optional_matrix("c", self.c, a.shape[0], vector=True)
        e = _optional_matrix("E", self.E, a.shape[0], vector=False)
        object.__setattr__(self, "c", None if c is None else _frozen(c))
        object.__setattr__(self, "E", None if e is None else _frozen(e))

    @property
    def nx(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return self.B.shape[1]

    def discretize(
        self,
        dt: float,
        method: str = "zoh",
        *,
        degree: int | None = None,
        scheme: str | None = None,
        substeps: int | None = None,
    ) -> DiscreteSystem:
        r"""Discretise with step ``dt``.

        Parameters
        ----------
        dt : float
            Step size, > 0.
        method : {"zoh", "trapezoidal", "foh", "euler", "collocation"}
            * ``"zoh"`` — exact for piecewise-constant input:
              :math:`\exp\!\left(\begin{smallmatrix}A & B\\ 0 & 0\end{smallmatrix} dt\right)
              = \left(\begin{smallmatrix}A_d & B_d\\ 0 & I\end{smallmatrix}\right)`,
              with :math:`B` augmented by the columns :math:`c` and :math:`E` (affine term and
              disturbance held constant over the step) to give :math:`c_d, E_d`.
            * ``"trapezoidal"`` (alias ``"foh"``) — the DTQP "TR" defect
              :math:`x_{k+1}-x_k = \tfrac{h}{2}(A x_k + B u_k + A x_{k+1} + B u_{k+1})`,
              solved for :math:`x_{k+1}`: with :math:`M = I - \tfrac h2 A`,
              :math:`A_d = M^{-1}(I + \tfrac h2 A)`, :math:`B_d = B^+_d = M^{-1}\tfrac h2 B`,
              :math:`c_d = M^{-1} h c`, :math:`E_d = M^{-1} h E` (c, w constant over the step).
            * ``"euler"`` — :math:`A_d = I + hA`, :math:`B_d = hB`, :math:`c_d = hc`,
              :math:`E_d = hE`.
            * ``"collocation"`` — orthogonal collocation on ``substeps`` finite elements
              with the collocation states eliminated
              (:func:`~msmpc.model.collocation.linear_collocation`): the map do-mpc's
              ``state_discretization="collocation"`` imposes; ZOH is the exact flow of a
              linear model, collocation its approximation of order 2d − 1 (Radau).
        degree : int, optional
            Collocation points per element (``"collocation"`` only; default 2, do-mpc's
            ``collocation_deg``).
        scheme : {"radau", "legendre"}, optional
            Collocation points (default ``"radau"``, do-mpc's ``collocation_type``).
        substeps : int, optional
            Finite elements per step (default 1, do-mpc's ``collocation_ni``).

        Returns
        -------
        DiscreteSystem
        """
        h = check_dt(dt)
        check_choice("method", method, DISCRETIZATION_METHODS)
        if method != "collocation" and substeps is not None:
            raise ValidationError(f"substeps applies to method='collocation' only, not {method!r}")
        tableau, n_elements = collocation_options(method, degree, scheme, substeps)
        nx = self.nx
        # inputs held constant over the step: [u; 1; w] (only the parts that exist)
        parts = [self.B] + ([self.c[:, None]] if self.c is not None else [])
        extra = np.column_stack(parts + ([self.E] if self.E is not None else []))
        if method == "zoh":
            a_d, b_all, b_next = *_zoh(self.A, extra, h), None
        elif method == "euler":
            a_d, b_all, b_next = np.eye(nx) + h * self.A, h * extra, None
        elif tableau is not None:
            a_d, b_all = linear_collocation(self.A, extra, h / n_elements, tableau, n_elements)
            b_next = None
        else:
            a_d, b_all = _trapezoidal(self.A, extra, h, self.nu)
            b_next = b_all[:, : self.nu]
            method = "trapezoidal"
        nu = self.nu
        n_c = 0 if self.c is None else 1
        return DiscreteSystem(
            a_d,
            b_all[:, :nu],
            B_next=b_next,
            c=None if self.c is None else b_all[:, nu],
            E=None if self.E is None else b_all[:, nu + n_c :],
            dt=h,
            method=method,
        )


class StageSystems(Sequence):
    r"""The N time-varying affine systems of one scenario, held as stacked arrays.

    Item ``k`` is the :class:`DiscreteSystem` :math:`x_{k+1} = A_k x_k + B_k u_k + c_k`
    (built on access, on read-only views of the arrays).  Anywhere a sequence of N
    :class:`DiscreteSystem` is taken (``MultiStageProblem(systems=...)``,
    :meth:`~msmpc.control.MPC.update_systems`) this is one, and the problem takes its arrays
    as they are instead of stacking N objects — the per-iteration path of successive
    linearisation.

    Parameters
    ----------
    A : array_like (N, nx, nx)
    B : array_like (N, nx, nu)
    c : array_like (N, nx), optional
        Affine terms (zero without).
    dt : float, optional
        Sampling time.
    method : str
        How the systems were obtained (:attr:`DiscreteSystem.method`).
    """

    def __init__(self, A: Any, B: Any, c: Any = None, *, dt: float | None = None,
                 method: str = "given") -> None:  # fmt: skip
        a = _kept(check_finite("A", as_array("A", A)))
        b = _kept(check_finite("B", as_array("B", B)))
        if a.ndim != 3 or a.shape[1] != a.shape[2] or a.shape[0] == 0:
            raise ShapeError(f"A must have shape (N, nx, nx) with N >= 1, got {a.shape}")
        if b.ndim != 3 or b.shape[:2] != a.shape[:2]:
            raise ShapeError(f"B must have shape {(a.shape[0], a.shape[1], 'nu')}, got {b.shape}")
        cv = np.zeros(a.shape[:2]) if c is None else check_finite("c", as_array("c", c))
        if cv.shape != a.shape[:2]:
            raise ShapeError(f"c must have shape {a.shape[:2]}, got {cv.shape}")
        if dt is not None:
            check_dt(dt)
        self.A, self.B, self.c = a, b, _kept(cv)
        self.dt, self.method = dt, method
        self.nx, self.nu = a.shape[1], b.shape[2]

    def __len__(self) -> int:
        return self.A.shape[0]

    def __getitem__(self, k: Any) -> Any:
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        if not isinstance(k, (int, np.integer)) or not -len(self) <= k < len(self):
            raise IndexError(f"stage {k!r} out of range for {len(self)} stages")
        return DiscreteSystem.from_trusted(self.A[k], self.B[k], self.c[k], self.dt, self.method)
