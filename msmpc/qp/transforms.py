r"""The QP transforms as one family: where each applies, the way there and the way back.

A backend rarely solves the tree QP as assembled.  It solves a *transformed* QP — scaled,
with states eliminated, or laid out on the tree's nodes — and its answer is mapped back.
Every transform of :mod:`msmpc.qp` has the same three methods (:class:`QPTransform`):

``applies_to(qp, b)``
    Whether the way there and back is exact for this QP's per-step data (the transform is
    built for the QP's matrices; its vectors may change from step to step).
``forward(qp, b)``
    The pair ``(transformed QP, its right-hand side)``, the QP in the form the next step
    reads.
``inverse(qp, b, point)``
    A primal-dual point of the transformed QP mapped back to a point of ``qp`` — primal
    *and* multipliers, in :func:`msmpc.qp.kkt_residuals`' sign convention — so the tree
    QP's certificate judges it.

The members, each built for one QP by its function (:data:`TRANSFORMS` by name):

* **equilibrate** — :func:`~msmpc.qp.equilibrate` gives an :class:`~msmpc.qp.Equilibration`;
  ``forward`` is the scaled :class:`~msmpc.qp.TreeQP` and right-hand side; it applies to a
  QP of its QP's shapes.
* **reduce** — :func:`~msmpc.qp.reduce_qp` gives a :class:`~msmpc.qp.ReducedQP`; ``forward``
  is a :class:`StandardQP` in the inputs and the observed states; it applies while no cost
  falls on an eliminated state.
* **condense** — :func:`~msmpc.qp.condense_qp` gives a :class:`~msmpc.qp.CondensedQP`;
  ``forward`` is a dense :class:`StandardQP` in the inputs alone; it always applies (a QP
  solver of it needs its Hessian positive definite).
* **node form** — :func:`~msmpc.qp.node_form.node_form` gives a
  :class:`~msmpc.qp.node_form.NodeForm`; ``forward`` is a
  :class:`~msmpc.qp.node_form.NodeQP`; it applies while the scenarios it merges start alike.

Equilibration maps a tree QP to a tree QP, so it composes with any other:
:func:`solve_through` runs a chain such as ``("equilibrate", "reduce")`` — equilibrate,
reduce the scaled QP, solve the result, map the answer back through both — with any
solver of the final form (e.g. :func:`msmpc.solvers.piqp_backend.solve_standard`).  The
controllers' fast paths are the cached forms of such chains: ``ReducedWorkspace`` is
reduce → PIQP, ``DAQPWorkspace`` condense → DAQP, ``TreeWorkspace`` node form → Riccati
interior point, and :func:`msmpc.solvers.solve_qp` equilibrate → any backend.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import ValidationError
from ._standard import PrimalDual, QPTransform, StandardQP, with_point
from .assembly import TreeQP

__all__ = [
    "TRANSFORMS",
    "PrimalDual",
    "QPTransform",
    "StandardQP",
    "build_transform",
    "solve_through",
    "with_point",
]


def _equilibrate(qp: TreeQP, b: np.ndarray) -> Any:
    from .equilibration import equilibrate

    return equilibrate(qp)


def _reduce(qp: TreeQP, b: np.ndarray) -> Any:
    from .reduced import reduce_qp

    return reduce_qp(qp)


def _condense(qp: TreeQP, b: np.ndarray) -> Any:
    from .condensed import condense_qp

    return condense_qp(qp)


def _node_form(qp: TreeQP, b: np.ndarray) -> Any:
    from .node_form import node_form, node_form_reason

    form = node_form(qp, b)
    if form is None:
        raise ValidationError(f"the QP has no node form: {node_form_reason(qp, b)}")
    return form


#: The family by name: each entry builds its transform for a QP and right-hand side.
TRANSFORMS: dict[str, Callable[[TreeQP, np.ndarray], Any]] = {
    "equilibrate": _equilibrate,
    "reduce": _reduce,
    "condense": _condense,
    "node_form": _node_form,
}


def build_transform(name: str, qp: TreeQP, b: np.ndarray) -> QPTransform:
    """Build the transform ``name`` (a key of :data:`TRANSFORMS`) for ``qp`` and ``b``."""
    if name not in TRANSFORMS:
        raise ValidationError(f"unknown QP transform {name!r}; the family is {sorted(TRANSFORMS)}")
    return TRANSFORMS[name](qp, b)


def solve_through(
    chain: Sequence[str],
    qp: TreeQP,
    b: np.ndarray,
    solve: Callable[[Any, np.ndarray], Any],
) -> Any:
    """Solve ``qp`` through a chain of transforms and map the answer back through all.

    Parameters
    ----------
    chain : sequence of str
        Names of :data:`TRANSFORMS`, applied in order; every one but the last must map a
        tree QP to a tree QP (only ``"equilibrate"`` does).
    qp, b : TreeQP, ndarray
        The tree QP and its equality right-hand side.
    solve : callable
        ``solve(transformed, b_transformed)`` solves the last form (a :class:`TreeQP` with
        an empty chain) and returns a point with ``z, y, lam, mu`` (a
        :class:`~msmpc.solvers.QPSolution` keeps its status and timings through the way
        back).

    Returns
    -------
    The answer of ``solve`` mapped back to ``qp``: certify it with
    :func:`msmpc.qp.certify` or :func:`msmpc.qp.kkt_residuals`.
    """
    if isinstance(chain, str):
        raise ValidationError(f"chain must be a sequence of transform names, got {chain!r}")
    trail = []
    current, rhs = qp, b
    for position, name in enumerate(chain):
        if not isinstance(current, TreeQP):
            raise ValidationError(
                f"transform {name!r} needs a tree QP, but {chain[position - 1]!r} made a "
                f"{type(current).__name__}: only 'equilibrate' may come before another"
            )
        transform = build_transform(name, current, rhs)
        if not transform.applies_to(current, rhs):
            raise ValidationError(f"transform {name!r} does not apply to this QP's data")
        trail.append((transform, current, rhs))
        current, rhs = transform.forward(current, rhs)
    point = solve(current, rhs)
    for transform, source, source_b in reversed(trail):
        point = transform.inverse(source, source_b, point)
    return point
