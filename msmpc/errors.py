"""The msmpc exception hierarchy.

Every error the library raises on purpose derives from :class:`MSMPCError`, so callers can
catch the library's failures with one ``except`` clause while programming errors elsewhere
still propagate.  Input errors additionally derive from the matching built-in
(:class:`ValueError` / :class:`TypeError`) so that generic code keeps working.
"""

from __future__ import annotations

__all__ = [
    "InfeasibleError",
    "MSMPCError",
    "ModelError",
    "OutputError",
    "ShapeError",
    "SolverError",
    "SolverNotFoundError",
    "UnboundedError",
    "UnknownOptionError",
    "ValidationError",
]


class MSMPCError(Exception):
    """Base class of every error raised by msmpc (and uccd)."""


class ValidationError(MSMPCError, ValueError):
    """An argument has an invalid value (NaN/inf, out of range, inconsistent)."""


class ShapeError(ValidationError):
    """An array argument has the wrong shape; the message names it and both shapes."""


class UnknownOptionError(MSMPCError, TypeError):
    """An option or keyword argument name is not recognised."""


class SolverNotFoundError(MSMPCError, ValueError):
    """The requested QP solver is unknown or not installed."""


class OutputError(MSMPCError, OSError):
    """A result or figure could not be written (path missing, not writable, disk full)."""


class SolverError(MSMPCError):
    """The QP solver did not return an optimal solution.

    Attributes
    ----------
    status : str
        The solver's own status string (for example ``"PIQP_PRIMAL_INFEASIBLE"``).
    solver : str
        Name of the solver that failed.
    """

    def __init__(self, message: str, *, status: str, solver: str) -> None:
        super().__init__(message)
        self.status = status
        self.solver = solver


class InfeasibleError(SolverError):
    """The solver reported the QP (primal) infeasible."""


class UnboundedError(SolverError):
    """The solver reported the QP unbounded (dual infeasible): the cost can decrease forever."""


class ModelError(MSMPCError, ValueError):
    """A user model failed.

    ``f`` returned the wrong shape or a non-finite value, a Jacobian is not finite, or the
    simulation of a continuous plant did not succeed.
    """
