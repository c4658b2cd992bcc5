"""Models: linear and nonlinear systems, and the uncertainty sets of their parameters.

The lowest layer: imports nothing of msmpc but the root utilities.
"""

from .collocation import COLLOCATION_SCHEMES as COLLOCATION_SCHEMES
from .nonlinear import DIFFERENTIATION_METHODS as DIFFERENTIATION_METHODS
from .nonlinear import IVP_METHODS as IVP_METHODS
from .nonlinear import LINEARIZATION_METHODS as LINEARIZATION_METHODS
from .nonlinear import STEP_MAPS as STEP_MAPS
from .nonlinear import ContinuousPlant as ContinuousPlant
from .nonlinear import NonlinearSystem as NonlinearSystem
from .nonlinear import parameter_values as parameter_values
from .systems import DISCRETIZATION_METHODS as DISCRETIZATION_METHODS
from .systems import DiscreteSystem as DiscreteSystem
from .systems import LinearSystem as LinearSystem
from .systems import StageSystems as StageSystems
from .uncertainty import Box as Box
from .uncertainty import Polytope as Polytope

__all__ = [
    "COLLOCATION_SCHEMES",
    "DIFFERENTIATION_METHODS",
    "DISCRETIZATION_METHODS",
    "IVP_METHODS",
    "LINEARIZATION_METHODS",
    "STEP_MAPS",
    "Box",
    "ContinuousPlant",
    "DiscreteSystem",
    "LinearSystem",
    "NonlinearSystem",
    "Polytope",
    "StageSystems",
    "parameter_values",
]
