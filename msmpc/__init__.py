"""msmpc — multi-stage (scenario-tree) robust MPC for linear systems with polytopic uncertainty.

Data flow: :class:`LinearSystem` → :meth:`~LinearSystem.discretize` → per-scenario
:class:`DiscreteSystem` (from the vertices of a :class:`Box` / :class:`Polytope`) →
:class:`MultiStageProblem` (with its :class:`ScenarioTree`) → :func:`solve` → a certified
:class:`Plan`; :class:`MPC` and :func:`closed_loop` run it in receding or shrinking horizon.
Nonlinear models enter as :class:`NonlinearSystem` (linearised per scenario, and every step
by :class:`SuccessiveLinearizationMPC`), true plants as :class:`ContinuousPlant`; state
estimation by :class:`KalmanFilter` / :class:`ExtendedKalmanFilter`, offset-free tracking
by :class:`OffsetFreeMPC`; ``result.save(path)`` / :func:`load` store results.

This namespace is the user API.  The engine room is public under its layer, each a
subpackage that imports only from itself, the layers below and the root utilities
(:mod:`~msmpc.errors`, :mod:`~msmpc.io`, :mod:`~msmpc.progress`, :mod:`~msmpc.executors`,
:mod:`~msmpc.storage`, :mod:`~msmpc.plotting`):

``model`` < ``problem`` < ``qp`` < ``solvers`` < ``control`` < ``experiments``

* :mod:`msmpc.model` — systems and uncertainty sets;
* :mod:`msmpc.problem` — the tree, costs and constraints, the problem, prediction matrices;
* :mod:`msmpc.qp` — :func:`~msmpc.qp.assemble` a :class:`~msmpc.qp.TreeQP`, per-step data,
  the condensed / reduced / equilibrated transforms, the KKT certificate;
* :mod:`msmpc.solvers` — PIQP, reduced PIQP, DAQP and its affine kernel, any qpsolvers
  backend, the ``auto`` rule and the certified fallback chain (the registry:
  :func:`available_solvers`);
* :mod:`msmpc.control` — plans, MPC, successive linearisation, offset-free, estimation;
* :mod:`msmpc.experiments` — closed loops, campaigns, robust-horizon comparisons.
"""

from ._version import __version__ as __version__
from .control.estimation import ExtendedKalmanFilter as ExtendedKalmanFilter
from .control.estimation import KalmanFilter as KalmanFilter
from .control.estimation import LinearMeasurement as LinearMeasurement
from .control.mpc import MPC as MPC
from .control.mpc import StepRecord as StepRecord
from .control.offset_free import OffsetFreeMPC as OffsetFreeMPC
from .control.open_loop import solve as solve
from .control.plan import Plan as Plan
from .control.successive_linearization import (
    SuccessiveLinearizationMPC as SuccessiveLinearizationMPC,
)
from .errors import InfeasibleError as InfeasibleError
from .errors import ModelError as ModelError
from .errors import MSMPCError as MSMPCError
from .errors import OutputError as OutputError
from .errors import ShapeError as ShapeError
from .errors import SolverError as SolverError
from .errors import SolverNotFoundError as SolverNotFoundError
from .errors import UnboundedError as UnboundedError
from .errors import UnknownOptionError as UnknownOptionError
from .errors import ValidationError as ValidationError
from .experiments.loop import ClosedLoopResult as ClosedLoopResult
from .experiments.loop import closed_loop as closed_loop
from .model.nonlinear import ContinuousPlant as ContinuousPlant
from .model.nonlinear import NonlinearSystem as NonlinearSystem
from .model.systems import DiscreteSystem as DiscreteSystem
from .model.systems import LinearSystem as LinearSystem
from .model.uncertainty import Box as Box
from .model.uncertainty import Polytope as Polytope
from .problem.costs import LinearConstraint as LinearConstraint
from .problem.costs import QuadraticCost as QuadraticCost
from .problem.multistage import MultiStageProblem as MultiStageProblem
from .problem.tree import ScenarioTree as ScenarioTree
from .solvers.registry import available_solvers as available_solvers
from .storage import load as load

__all__ = [
    "MPC",
    "Box",
    "ClosedLoopResult",
    "ContinuousPlant",
    "DiscreteSystem",
    "ExtendedKalmanFilter",
    "InfeasibleError",
    "KalmanFilter",
    "LinearConstraint",
    "LinearMeasurement",
    "LinearSystem",
    "MSMPCError",
    "ModelError",
    "MultiStageProblem",
    "NonlinearSystem",
    "OffsetFreeMPC",
    "OutputError",
    "Plan",
    "Polytope",
    "QuadraticCost",
    "ScenarioTree",
    "ShapeError",
    "SolverError",
    "SolverNotFoundError",
    "StepRecord",
    "SuccessiveLinearizationMPC",
    "UnboundedError",
    "UnknownOptionError",
    "ValidationError",
    "available_solvers",
    "closed_loop",
    "load",
    "solve",
]
