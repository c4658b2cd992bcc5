"""What a controller records of its steps: :class:`StepRecord` and the bounded :class:`StepLog`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["StepLog", "StepRecord"]


@dataclass(frozen=True)
class StepRecord:
    """What happened in one controller step.

    Attributes
    ----------
    stage : int
        The controller's step count when the step was taken (0 first).
    status, solver_status : str
        The certified status word and the backend's own status string.
    solve_time, setup_time : float
        Seconds in the backend's solve and in its setup / update.
    iterations : int
        Backend iterations (-1 when the backend does not report them).
    fallback : bool
        The step was solved again with soft constraints (``on_infeasible="soften"``).
    max_slack : float
        Largest soft-constraint slack of the applied plan (0 without soft constraints).
    solver : str
        The path that solved the step (``"piqp"``, ``"daqp"``, ``"tree"``, ...).
    attempts : tuple of str
        The solves of the certificate's fallback chain when the first answer was not
        certified (:func:`~msmpc.solvers.solve_certified`), each ``"backend[, scaling]:
        status"``; empty when the first answer was certified.
    """

    stage: int
    status: str
    solver_status: str
    solve_time: float
    setup_time: float
    iterations: int
    fallback: bool
    max_slack: float
    solver: str = "piqp"
    attempts: tuple[str, ...] = ()


class StepLog:
    """The step records of one run: the fields stored per step, records built on access.

    ``bounded`` (a receding controller): only the last ``max_records`` are kept, so a loop
    runs for days in constant memory; otherwise (shrinking: at most N steps) all.
    """

    def __init__(self, max_records: int, bounded: bool) -> None:
        self.max_records, self.bounded = max_records, bounded
        self._records: list[StepRecord] = []
        self._pending: list[tuple[Any, ...]] = []  # fields of records not built yet

    def add(self, fields: tuple[Any, ...]) -> None:
        """Store one step's :class:`StepRecord` fields (a frozen record costs microseconds)."""
        self._pending.append(fields)
        if len(self._pending) > 2 * self.max_records and self.bounded:
            del self._pending[: len(self._pending) - self.max_records]
            self._records.clear()  # older than every pending one

    @property
    def records(self) -> list[StepRecord]:
        """The records, oldest first."""
        if self._pending:
            keep = self._pending[-self.max_records :] if self.bounded else self._pending
            self._records.extend(StepRecord(*fields) for fields in keep)
            self._pending.clear()
            if self.bounded and len(self._records) > self.max_records:
                del self._records[: len(self._records) - self.max_records]
        return self._records

    def clear(self) -> None:
        """Forget every record (a new run)."""
        self._records, self._pending = [], []
