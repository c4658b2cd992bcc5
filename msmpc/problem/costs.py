r"""Costs and constraints of a multi-stage problem.

A stage cost :math:`\ell(x,u) = \tfrac12 x^\top Q x + \tfrac12 u^\top R u + x^\top S u + q^\top x
+ r^\top u` (plus input-change and output terms), a terminal cost :math:`\ell_N(x)`; a
constraint :math:`\ell \le F x_k + G u_k \le \upsilon` on chosen stages and scenarios.
"""

from __future__ import annotations

from dataclasses import KW_ONLY, dataclass
from typing import Any

import numpy as np

from .._validation import as_array, broadcast_bound, check_finite, keywords_checked
from ..errors import ShapeError, ValidationError

__all__ = ["LinearConstraint", "QuadraticCost"]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _check_psd(name: str, m: np.ndarray) -> None:
    r"""Raise unless ``m`` is symmetric positive semidefinite, naming the failing eigenvalue.

    The tolerance is the rounding level of a symmetric eigen-solve,
    :math:`10\,n\,\epsilon \max|m|`; an eigenvalue below minus that cannot come from
    rounding, however large the matrix's scale (``diag(1e12, -1)`` is rejected).
    """
    scale = float(np.abs(m).max(initial=0.0))
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * max(1.0, scale)):
        raise ValidationError(f"{name} must be symmetric (max |{name} - {name}.T| too large)")
    if not m.size or scale == 0.0:
        return
    eig = np.linalg.eigvalsh(0.5 * (m + m.T))
    tol = 10.0 * m.shape[0] * np.finfo(float).eps * scale
    if eig[0] < -tol:
        raise ValidationError(
            f"{name} must be positive semidefinite (convex cost): its smallest eigenvalue is "
            f"{eig[0]:.6g} (tolerance {tol:.3g}, largest entry {scale:.3g})"
        )


@keywords_checked
@dataclass(frozen=True, eq=False)
class QuadraticCost:
    r"""Quadratic stage or terminal cost with references and an input-change term.

    Stage cost, for :math:`k = 0..N-1` (:math:`\tilde x = x_k - x_{ref,k}`,
    :math:`\tilde u = u_k - u_{ref,k}`):

    .. math::
        \ell_k = \tfrac12 \tilde x^\top Q \tilde x + \tfrac12 \tilde u^\top R \tilde u
        + \tilde x^\top S \tilde u + q^\top x_k + r^\top u_k
        + \tfrac12 (u_k - u_{k-1})^\top R_\Delta (u_k - u_{k-1}),

    where the :math:`k = 0` input-change term uses the previously applied input
    :math:`u_{-1}` and is present only when it is given (``u_prev``).  Terminal cost:
    :math:`\tfrac12 (x_N - x_{ref,N})^\top Q (x_N - x_{ref,N}) + q^\top x_N` (only ``Q`` and
    ``q``).  References default to zero, which gives the plain quadratic cost.

    Every field is optional (``None`` = zero).  ``Q``, ``R``, ``R_delta`` must be symmetric
    positive semidefinite and the joint matrix :math:`[Q, S; S^\top, R]` too; a scalar
    ``Q``, ``R`` or ``R_delta`` is the 1 x 1 block of a single state or input
    (``R=0.1`` for one input).

    Output cost: with ``Q_y`` or ``q_y`` and the output map ``C`` (and, for a stage cost,
    ``D``), the term :math:`\tfrac12 (y - y_{ref})^\top Q_y (y - y_{ref}) + q_y^\top y` with
    :math:`y = C x + D u` is added (``y_ref`` is online data like ``x_ref``); output
    constraints are :class:`LinearConstraint` rows with ``F = C``, ``G = D``.

    Parameters
    ----------
    Q : array_like (nx, nx) or float, optional
        State weight (the terminal cost's only matrix).
    R : array_like (nu, nu) or float, optional
        Input weight (stage costs only).
    q, r : array_like (nx,) and (nu,), optional
        Linear terms on the states and inputs (not on their deviations).
    S : array_like (nx, nu), optional
        Cross weight of state and input deviations.
    R_delta : array_like (nu, nu) or float, optional
        Weight of the input change :math:`u_k - u_{k-1}` (stage costs only).
    C, D : array_like (ny, nx) and (ny, nu), optional
        The output map :math:`y = C x + D u` of the output terms (``D``: stage costs).
    Q_y : array_like (ny, ny), optional
        Output weight.
    q_y : array_like (ny,), optional
        Linear term on the outputs.
    """

    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    q: np.ndarray | None = None
    r: np.ndarray | None = None
    S: np.ndarray | None = None
    R_delta: np.ndarray | None = None
    C: np.ndarray | None = None
    D: np.ndarray | None = None
    Q_y: np.ndarray | None = None
    q_y: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._validate_own_terms()
        self._validate_output_terms()

    def _validate_own_terms(self) -> None:
        for name in ("Q", "R", "R_delta"):
            val = getattr(self, name)
            if val is None:
                continue
            if np.ndim(val) == 0 and isinstance(val, (int, float, np.number)):
                val = [[val]]  # a scalar weight of a single state or input: a 1 x 1 block
            m = check_finite(name, as_array(name, val, ndim=2))
            if m.shape[0] != m.shape[1]:
                raise ShapeError(f"{name} must be square, got shape {m.shape}")
            _check_psd(name, m)
            object.__setattr__(self, name, _frozen(m))
        if self.S is not None:
            S = check_finite("S", as_array("S", self.S, ndim=2))
            object.__setattr__(self, "S", _frozen(S))
            if (
                self.Q is not None
                and self.R is not None
                and S.shape
                == (
                    self.Q.shape[0],
                    self.R.shape[0],
                )
            ):
                _check_psd("[[Q, S], [S.T, R]]", np.block([[self.Q, S], [S.T, self.R]]))
        for name in ("q", "r"):
            val = getattr(self, name)
            if val is not None:
                object.__setattr__(
                    self, name, _frozen(check_finite(name, as_array(name, val, ndim=1)))
                )

    def _validate_output_terms(self) -> None:
        """Validate ``C, D, Q_y, q_y`` and store the expanded matrices the QP uses."""
        out = {}
        for name, vector in (("C", False), ("D", False), ("Q_y", False), ("q_y", True)):
            val = getattr(self, name)
            if val is not None:
                arr = check_finite(name, as_array(name, val, ndim=1 if vector else 2))
                out[name] = _frozen(arr)
                object.__setattr__(self, name, out[name])
        if ("Q_y" in out or "q_y" in out) and "C" not in out and "D" not in out:
            raise ValidationError("an output cost (Q_y, q_y) needs the output map C and/or D")
        ny = next((out[n].shape[0] for n in ("C", "D", "Q_y", "q_y") if n in out), 0)
        for name in ("C", "D"):
            if name in out and out[name].shape[0] != ny:
                raise ShapeError(f"{name} must have {ny} rows (outputs), got {out[name].shape}")
        if "Q_y" in out:
            if out["Q_y"].shape != (ny, ny):
                raise ShapeError(f"Q_y must have shape ({ny}, {ny}), got {out['Q_y'].shape}")
            _check_psd("Q_y", out["Q_y"])
        if "q_y" in out and out["q_y"].shape != (ny,):
            raise ShapeError(f"q_y must have shape ({ny},), got {out['q_y'].shape}")
        object.__setattr__(self, "_ny", ny if ("Q_y" in out or "q_y" in out) else 0)

    @property
    def n_outputs(self) -> int:
        """Number of outputs of the output cost (0 without one)."""
        return self._ny  # type: ignore[attr-defined]

    def expanded(self, nx: int, nu: int | None) -> dict[str, np.ndarray | None]:
        r"""Return the cost as the QP sees it: ``Q, R, S, q, r`` with the output terms folded in.

        :math:`Q + C^\top Q_y C`, :math:`R + D^\top Q_y D`, :math:`S + C^\top Q_y D`,
        :math:`q + C^\top q_y`, :math:`r + D^\top q_y` (``None`` where a term is absent).

        Parameters
        ----------
        nx : int
            Number of states.
        nu : int or None
            Number of inputs (None for a terminal cost).
        """
        Q, R, S, q, r = self.Q, self.R, self.S, self.q, self.r
        if not self.n_outputs:
            return {"Q": Q, "R": R, "S": S, "q": q, "r": r}
        C = self.C if self.C is not None else np.zeros((self.n_outputs, nx))
        D = self.D if self.D is not None else np.zeros((self.n_outputs, nu or 0))

        def add(a, b):
            return b if a is None else a + b

        if self.Q_y is not None:
            Q = add(Q, C.T @ self.Q_y @ C)
            if nu is not None and self.D is not None:
                R = add(R, D.T @ self.Q_y @ D)
                S = add(S, C.T @ self.Q_y @ D)
        if self.q_y is not None:
            q = add(q, C.T @ self.q_y)
            if nu is not None and self.D is not None:
                r = add(r, D.T @ self.q_y)
        return {"Q": Q, "R": R, "S": S, "q": q, "r": r}

    @property
    def is_linear(self) -> bool:
        """True when there is no quadratic term (Q, R, S, R_delta and Q_y zero)."""
        return all(
            m is None or not np.any(m) for m in (self.Q, self.R, self.S, self.R_delta, self.Q_y)
        )

    def check_dims(self, name: str, nx: int, nu: int | None) -> None:
        """Raise :class:`ShapeError` unless the fields fit ``nx`` states and ``nu`` inputs.

        Parameters
        ----------
        name : str
            The cost's name in messages (``"stage_cost"``).
        nx : int
            Number of states.
        nu : int or None
            Number of inputs (None for a terminal cost).
        """
        dims = {"Q": (nx, nx), "q": (nx,)}
        if nu is not None:
            dims |= {"R": (nu, nu), "r": (nu,), "S": (nx, nu), "R_delta": (nu, nu)}
        for field_name, shape in dims.items():
            val = getattr(self, field_name)
            if val is not None and val.shape != shape:
                hint = ""
                if val.shape == (1, 1) and len(shape) == 2 and shape[0] == shape[1]:
                    hint = (f" (a scalar weight is a 1 x 1 block; for {shape[0]} components "
                            f"pass e.g. {val[0, 0]:g} * np.eye({shape[0]}))")  # fmt: skip
                raise ShapeError(
                    f"{name}.{field_name} must have shape {shape}, got {val.shape}{hint}"
                )
        if nu is None and any(
            getattr(self, f) is not None for f in ("R", "r", "S", "R_delta", "D")
        ):
            raise ValidationError(
                f"{name} is a terminal cost: it takes only Q, q (and the output terms C, Q_y, q_y)"
            )
        if self.C is not None and self.C.shape[1] != nx:
            raise ShapeError(
                f"{name}.C must have shape ({self.C.shape[0]}, {nx}), got {self.C.shape}"
            )
        if nu is not None and self.D is not None and self.D.shape[1] != nu:
            raise ShapeError(
                f"{name}.D must have shape ({self.D.shape[0]}, {nu}), got {self.D.shape}"
            )
        if nu is not None and self.S is not None and (self.Q is None or self.R is None):
            _check_psd(
                f"{name} joint matrix [[Q, S], [S.T, R]]",
                np.block(
                    [
                        [np.zeros((nx, nx)) if self.Q is None else self.Q, self.S],
                        [self.S.T, np.zeros((nu, nu)) if self.R is None else self.R],
                    ]
                ),
            )


@keywords_checked
@dataclass(frozen=True, eq=False)
class LinearConstraint:
    r"""Polytopic stage constraint :math:`\ell \le F x_k + G u_k \le \upsilon`.

    Parameters
    ----------
    F : array_like, shape (m, nx), optional
        State part (``None`` = zero; then ``G`` is required).
    G : array_like, shape (m, nu), optional
        Input part.  Rows with an input part apply at stages :math:`k = 0..N-1`; pure
        state rows (``G`` is ``None`` or zero) apply at :math:`k = 1..N`, like state bounds.
    lower, upper : float or array_like (m,), optional
        Row bounds (``None`` = unbounded on that side; at least one side finite somewhere).
    stages : sequence of int, optional
        Restrict to these stages (within the default range above).
    scenarios : sequence of int, optional
        Restrict to these scenarios (default: all).
    soft : bool
        Soften with non-negative slacks and the problem's exact L1 penalty.
    name : str
        Used in messages and slack records.
    """

    F: Any = None
    G: Any = None
    lower: Any = None
    upper: Any = None
    _: KW_ONLY
    stages: Any = None
    scenarios: Any = None
    soft: bool = False
    name: str = "constraint"

    def __post_init__(self) -> None:
        F = None if self.F is None else check_finite("F", as_array("F", self.F))
        G = None if self.G is None else check_finite("G", as_array("G", self.G))
        if F is not None and F.ndim == 1:
            F = F.reshape(1, -1)
        if G is not None and G.ndim == 1:
            G = G.reshape(1, -1)
        if F is None and G is None:
            raise ValidationError("LinearConstraint needs F, G or both")
        for nm, m in (("F", F), ("G", G)):
            if m is not None and (m.ndim != 2 or m.shape[0] == 0):
                raise ShapeError(f"LinearConstraint.{nm} must have shape (m, n), got {m.shape}")
        if F is not None and G is not None and F.shape[0] != G.shape[0]:
            raise ShapeError(
                f"LinearConstraint F {F.shape} and G {G.shape} must have the same rows"
            )
        if G is not None and not np.any(G):
            G = None
        m = (F if F is not None else G).shape[0]
        lo = broadcast_bound("LinearConstraint.lower", self.lower, (m,), -np.inf, [(m,)])
        up = broadcast_bound("LinearConstraint.upper", self.upper, (m,), np.inf, [(m,)])
        if np.any(lo > up):
            bad = np.flatnonzero(lo > up).tolist()
            raise ValidationError(f"LinearConstraint {self.name!r}: lower > upper in rows {bad}")
        if np.any(lo == np.inf) or np.any(up == -np.inf):
            raise ValidationError(
                f"LinearConstraint {self.name!r}: lower must not be +inf, upper not -inf"
            )
        if not np.any(np.isfinite(lo) | np.isfinite(up)):
            raise ValidationError(
                f"LinearConstraint {self.name!r} has no finite bound: give lower or upper"
            )
        if not isinstance(self.soft, (bool, np.bool_)):
            raise ValidationError(f"LinearConstraint.soft must be True or False, got {self.soft!r}")
        for nm, val in (("F", F), ("G", G), ("lower", lo), ("upper", up)):
            object.__setattr__(self, nm, None if val is None else _frozen(val))

    @property
    def n_rows(self) -> int:
        """Number of rows m."""
        return (self.F if self.F is not None else self.G).shape[0]

    @property
    def has_input(self) -> bool:
        """Whether the rows involve the input (then they apply at k = 0..N-1)."""
        return self.G is not None

    def resolve(self, nx: int, nu: int, n_scenarios: int, horizon: int):
        """Return ``(F, G, stages, scenarios)`` as full arrays, validated for the problem.

        Parameters
        ----------
        nx, nu : int
            Numbers of states and inputs.
        n_scenarios : int
            Number of scenarios S.
        horizon : int
            Horizon N.
        """
        m = self.n_rows
        F = np.zeros((m, nx)) if self.F is None else self.F
        G = np.zeros((m, nu)) if self.G is None else self.G
        if F.shape != (m, nx):
            raise ShapeError(
                f"constraint {self.name!r}: F must have shape ({m}, {nx}), got {F.shape}"
            )
        if G.shape != (m, nu):
            raise ShapeError(
                f"constraint {self.name!r}: G must have shape ({m}, {nu}), got {G.shape}"
            )
        default = range(horizon) if self.has_input else range(1, horizon + 1)
        stages = _index_set(f"constraint {self.name!r} stages", self.stages, default)
        scen = _index_set(f"constraint {self.name!r} scenarios", self.scenarios, range(n_scenarios))
        return F, G, stages, scen


def _index_set(name: str, value: Any, allowed: range) -> np.ndarray:
    """Sorted unique integer indices within ``allowed`` (``None`` = all of it)."""
    if value is None:
        return np.arange(allowed.start, allowed.stop)
    arr = np.atleast_1d(np.asarray(value))
    if arr.size == 0 or arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise ValidationError(f"{name} must be a non-empty sequence of integers, got {value!r}")
    if arr.min() < allowed.start or arr.max() >= allowed.stop:
        raise ValidationError(
            f"{name} must lie in [{allowed.start}, {allowed.stop - 1}], got {arr.tolist()}"
        )
    return np.unique(arr)
