"""Controllers: open-loop solves and plans, MPC, linearisation, offset-free, estimation.

The open-loop :func:`solve` and its :class:`Plan`, :class:`MPC`, successive linearisation,
offset-free tracking and state estimation (Kalman filters, moving horizon estimation).

Imports only :mod:`msmpc.solvers` and the layers below it.
"""

from .controller import Controller as Controller
from .controller import Resettable as Resettable
from .estimation import ExtendedKalmanFilter as ExtendedKalmanFilter
from .estimation import KalmanFilter as KalmanFilter
from .estimation import LinearMeasurement as LinearMeasurement
from .mhe import MovingHorizonEstimator as MovingHorizonEstimator
from .mpc import MPC as MPC
from .mpc import StepRecord as StepRecord
from .offset_free import DisturbanceModel as DisturbanceModel
from .offset_free import OffsetFreeMPC as OffsetFreeMPC
from .offset_free import disturbance_model as disturbance_model
from .offset_free import steady_state_target as steady_state_target
from .open_loop import solve as solve
from .plan import Plan as Plan
from .successive_linearization import SuccessiveLinearizationMPC as SuccessiveLinearizationMPC

__all__ = [
    "MPC",
    "Controller",
    "DisturbanceModel",
    "ExtendedKalmanFilter",
    "KalmanFilter",
    "LinearMeasurement",
    "MovingHorizonEstimator",
    "OffsetFreeMPC",
    "Plan",
    "Resettable",
    "StepRecord",
    "SuccessiveLinearizationMPC",
    "disturbance_model",
    "solve",
    "steady_state_target",
]
