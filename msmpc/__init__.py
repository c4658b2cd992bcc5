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

Importing :mod:`msmpc` loads only this namespace and :mod:`msmpc.errors`; each name below is
imported on first use (:pep:`562`), so ``import msmpc`` stays cheap and a script pays for
scipy.sparse, the solvers and the engine only as it reaches them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._version import __version__ as __version__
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

if TYPE_CHECKING:  # the names of the lazy table, for type checkers and IDEs
    from .control.estimation import ExtendedKalmanFilter as ExtendedKalmanFilter
    from .control.estimation import KalmanFilter as KalmanFilter
    from .control.estimation import LinearMeasurement as LinearMeasurement
    from .control.mhe import MovingHorizonEstimator as MovingHorizonEstimator
    from .control.mpc import MPC as MPC
    from .control.mpc import StepRecord as StepRecord
    from .control.offset_free import OffsetFreeMPC as OffsetFreeMPC
    from .control.open_loop import solve as solve
    from .control.plan import Plan as Plan
    from .control.successive_linearization import (
        SuccessiveLinearizationMPC as SuccessiveLinearizationMPC,
    )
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

#: The lazily imported names of the user API and the module each comes from.
_LAZY = {
    "ExtendedKalmanFilter": "msmpc.control.estimation",
    "KalmanFilter": "msmpc.control.estimation",
    "LinearMeasurement": "msmpc.control.estimation",
    "MovingHorizonEstimator": "msmpc.control.mhe",
    "MPC": "msmpc.control.mpc",
    "StepRecord": "msmpc.control.mpc",
    "OffsetFreeMPC": "msmpc.control.offset_free",
    "solve": "msmpc.control.open_loop",
    "Plan": "msmpc.control.plan",
    "SuccessiveLinearizationMPC": "msmpc.control.successive_linearization",
    "ClosedLoopResult": "msmpc.experiments.loop",
    "closed_loop": "msmpc.experiments.loop",
    "ContinuousPlant": "msmpc.model.nonlinear",
    "NonlinearSystem": "msmpc.model.nonlinear",
    "DiscreteSystem": "msmpc.model.systems",
    "LinearSystem": "msmpc.model.systems",
    "Box": "msmpc.model.uncertainty",
    "Polytope": "msmpc.model.uncertainty",
    "LinearConstraint": "msmpc.problem.costs",
    "QuadraticCost": "msmpc.problem.costs",
    "MultiStageProblem": "msmpc.problem.multistage",
    "ScenarioTree": "msmpc.problem.tree",
    "available_solvers": "msmpc.solvers.registry",
    "load": "msmpc.storage",
}

#: The layers and root utilities, reachable as attributes (``msmpc.qp.assemble``).
_SUBMODULES = frozenset(
    {"model", "problem", "qp", "solvers", "control", "experiments", "errors", "io",
     "progress", "executors", "storage", "plotting"}
)  # fmt: skip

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
    "MovingHorizonEstimator",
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


def __getattr__(name: str) -> Any:
    """Import a name of the user API (or a layer) on first use."""
    module = _LAZY.get(name)
    if module is not None:
        value = getattr(importlib.import_module(module), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"msmpc.{name}")
    else:
        raise AttributeError(f"module 'msmpc' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__) | _SUBMODULES)
