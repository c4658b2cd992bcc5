"""What a closed loop drives: the :class:`Controller` Protocol.

:func:`~msmpc.closed_loop` and the campaigns of :mod:`msmpc.experiments` accept any object
with ``step(x, **data) -> u``; msmpc's controllers (:class:`~msmpc.MPC`,
:class:`~msmpc.SuccessiveLinearizationMPC`, :class:`~msmpc.OffsetFreeMPC`) are such objects,
and so is a user's own policy.  A :class:`Resettable` controller is reset before each loop.
The loop also reads, when present, ``problem`` (a
:class:`~msmpc.MultiStageProblem`: shapes, references sliced to ``remaining_horizon``,
constraint violations), ``mode``, ``initial_input``, ``measurement`` and ``records``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller", "Resettable"]


@runtime_checkable
class Controller(Protocol):
    """A feedback law: the input to apply, shape (nu,), at measured state ``x``.

    ``data`` are the step's keyword data a closed loop passes (``x_ref``, ``u_ref``,
    ``u_prev``, ...); a controller takes those it knows.
    """

    def step(self, x: Any, **data: Any) -> np.ndarray: ...  # noqa: D102


@runtime_checkable
class Resettable(Protocol):
    """A controller with state between steps, set back to its start by ``reset()``."""

    def reset(self) -> None: ...  # noqa: D102
