"""msmpc — multi-stage (scenario-tree) robust MPC for linear systems with polytopic uncertainty.

Data flow: :class:`LinearSystem` → :meth:`~LinearSystem.discretize` → per-scenario
:class:`DiscreteSystem` (from the vertices of a :class:`Box` / :class:`Polytope`) →
:class:`MultiStageProblem` (with its :class:`ScenarioTree`) → :func:`assemble` → :func:`solve`
→ :class:`Plan`; :class:`MPC` and :func:`closed_loop` run it in receding or shrinking horizon.
Small trees are solved condensed (:func:`condense_qp`, :class:`DAQPWorkspace`, a step on an
:class:`AffineKernel`), large ones sparse (:class:`PIQPWorkspace`) — without their unobserved
states when most states enter no cost or constraint (:func:`reduce_qp`);
``solver="auto"`` picks (:mod:`msmpc.solver_rule`); controllers of equal problems share
the assembled and reduced QPs (:mod:`msmpc.shared_structure`).
Nonlinear models enter as :class:`NonlinearSystem` (linearised per scenario, and every step
by :class:`SuccessiveLinearizationMPC`), true plants as :class:`ContinuousPlant`; state
estimation by :class:`KalmanFilter` / :class:`ExtendedKalmanFilter`, offset-free tracking
by :class:`OffsetFreeMPC`.  Plotting lives in :mod:`msmpc.plotting` and is not imported
here; campaigns of many closed loops and robust-horizon comparisons in
:mod:`msmpc.experiments`, campaigns of a vectorised simulator (loops you integrate
yourself) in :mod:`msmpc.simulations`; ``result.save(path)`` / :func:`load` store results
(:mod:`msmpc.storage`).
"""

from ._version import __version__ as __version__
from .active_set import CondensedSolution as CondensedSolution
from .active_set import DAQPWorkspace as DAQPWorkspace
from .affine_kernel import AffineKernel as AffineKernel
from .condense import prediction_matrices as prediction_matrices
from .condense import terminal_map as terminal_map
from .condensed import CondensedQP as CondensedQP
from .condensed import condense_qp as condense_qp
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
from .estimation import ExtendedKalmanFilter as ExtendedKalmanFilter
from .estimation import KalmanFilter as KalmanFilter
from .estimation import LinearMeasurement as LinearMeasurement
from .mpc import MPC as MPC
from .mpc import StepRecord as StepRecord
from .nonlinear import ContinuousPlant as ContinuousPlant
from .nonlinear import NonlinearSystem as NonlinearSystem
from .nonlinear_mpc import SuccessiveLinearizationMPC as SuccessiveLinearizationMPC
from .offset_free import OffsetFreeMPC as OffsetFreeMPC
from .online import StepData as StepData
from .online import step_data as step_data
from .online import step_qp as step_qp
from .open_loop import solve as solve
from .piqp_backend import PIQPWorkspace as PIQPWorkspace
from .plan import Plan as Plan
from .problem import LinearConstraint as LinearConstraint
from .problem import MultiStageProblem as MultiStageProblem
from .problem import QuadraticCost as QuadraticCost
from .reduced import ReducedQP as ReducedQP
from .reduced import reduce_qp as reduce_qp
from .simulate import ClosedLoopResult as ClosedLoopResult
from .simulate import closed_loop as closed_loop
from .solve import available_solvers as available_solvers
from .solve import solve_qp as solve_qp
from .storage import load as load
from .systems import DiscreteSystem as DiscreteSystem
from .systems import LinearSystem as LinearSystem
from .tree import ScenarioTree as ScenarioTree
from .tree_qp import QPIndex as QPIndex
from .tree_qp import TreeQP as TreeQP
from .tree_qp import assemble as assemble
from .uncertainty import Box as Box
from .uncertainty import Polytope as Polytope

__all__ = [
    "MPC",
    "AffineKernel",
    "Box",
    "ClosedLoopResult",
    "CondensedQP",
    "CondensedSolution",
    "ContinuousPlant",
    "DAQPWorkspace",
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
    "PIQPWorkspace",
    "Plan",
    "Polytope",
    "QPIndex",
    "QuadraticCost",
    "ReducedQP",
    "ScenarioTree",
    "ShapeError",
    "SolverError",
    "SolverNotFoundError",
    "StepData",
    "StepRecord",
    "SuccessiveLinearizationMPC",
    "TreeQP",
    "UnboundedError",
    "UnknownOptionError",
    "ValidationError",
    "__version__",
    "assemble",
    "available_solvers",
    "closed_loop",
    "condense_qp",
    "load",
    "prediction_matrices",
    "reduce_qp",
    "solve",
    "solve_qp",
    "step_data",
    "step_qp",
    "terminal_map",
]
