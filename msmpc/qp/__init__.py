"""Tree QPs: assembly, per-step data, transforms, certificates and diagnostics.

The transforms — equilibrated, reduced, condensed and node forms of a tree QP — are one
family (:mod:`msmpc.qp.transforms`): each says where it applies, maps the QP forward and
maps answers back, primal and multipliers, and they compose (:func:`solve_through`).

Imports only :mod:`msmpc.problem`, :mod:`msmpc.model` and the root utilities; no solver.
"""

from .assembly import QPIndex as QPIndex
from .assembly import TreeQP as TreeQP
from .assembly import assemble as assemble
from .certificate import FEASIBILITY_TOL as FEASIBILITY_TOL
from .certificate import KKTResiduals as KKTResiduals
from .certificate import certify as certify
from .certificate import kkt_residuals as kkt_residuals
from .condensed import CondensedQP as CondensedQP
from .condensed import condense_qp as condense_qp
from .diagnostics import describe_variable as describe_variable
from .diagnostics import raise_for_status as raise_for_status
from .equilibration import Equilibration as Equilibration
from .equilibration import equilibrate as equilibrate
from .equilibration import is_well_scaled as is_well_scaled
from .kkt_point import KKTPoint as KKTPoint
from .reduced import ReducedQP as ReducedQP
from .reduced import ReducedSolution as ReducedSolution
from .reduced import observed_states as observed_states
from .reduced import reduce_qp as reduce_qp
from .stepping import BOUND_KEYS as BOUND_KEYS
from .stepping import StepData as StepData
from .stepping import step_data as step_data
from .stepping import step_qp as step_qp
from .transforms import QPTransform as QPTransform
from .transforms import StandardQP as StandardQP
from .transforms import solve_through as solve_through

__all__ = [
    "BOUND_KEYS",
    "FEASIBILITY_TOL",
    "CondensedQP",
    "Equilibration",
    "KKTPoint",
    "KKTResiduals",
    "QPIndex",
    "QPTransform",
    "ReducedQP",
    "ReducedSolution",
    "StandardQP",
    "StepData",
    "TreeQP",
    "assemble",
    "certify",
    "condense_qp",
    "describe_variable",
    "equilibrate",
    "is_well_scaled",
    "kkt_residuals",
    "observed_states",
    "raise_for_status",
    "reduce_qp",
    "solve_through",
    "step_data",
    "step_qp",
]
