"""Problems: the scenario tree, costs and constraints, the multi-stage problem, prediction.

Imports only :mod:`msmpc.model` and the root utilities.
"""

from ._resolve import OBJECTIVES as OBJECTIVES
from .costs import LinearConstraint as LinearConstraint
from .costs import QuadraticCost as QuadraticCost
from .multistage import MAX_PROBLEM_BYTES as MAX_PROBLEM_BYTES
from .multistage import MultiStageProblem as MultiStageProblem
from .prediction import prediction_matrices as prediction_matrices
from .prediction import stacked_terminal_map as stacked_terminal_map
from .prediction import terminal_map as terminal_map
from .tree import BRANCHINGS as BRANCHINGS
from .tree import RobustHorizon as RobustHorizon
from .tree import ScenarioTree as ScenarioTree

__all__ = [
    "BRANCHINGS",
    "MAX_PROBLEM_BYTES",
    "OBJECTIVES",
    "LinearConstraint",
    "MultiStageProblem",
    "QuadraticCost",
    "RobustHorizon",
    "ScenarioTree",
    "prediction_matrices",
    "stacked_terminal_map",
    "terminal_map",
]
