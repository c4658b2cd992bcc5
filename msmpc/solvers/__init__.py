"""Solvers of tree QPs: one module per backend, the ``auto`` rule and the certified chain.

Imports only :mod:`msmpc.qp` and the layers below it.
"""

from .affine_kernel import AffineKernel as AffineKernel
from .certified import available_solvers as available_solvers
from .certified import polish as polish
from .certified import settle as settle
from .certified import solve_certified as solve_certified
from .certified import solve_qp as solve_qp
from .daqp_backend import AffineData as AffineData
from .daqp_backend import CondensedSolution as CondensedSolution
from .daqp_backend import DAQPWorkspace as DAQPWorkspace
from .daqp_backend import affine_data as affine_data
from .piqp_backend import PIQPWorkspace as PIQPWorkspace
from .reduced_piqp import ReducedWorkspace as ReducedWorkspace
from .solution import QPSolution as QPSolution
from .tree_ipm import TreeWorkspace as TreeWorkspace

__all__ = [
    "AffineData",
    "AffineKernel",
    "CondensedSolution",
    "DAQPWorkspace",
    "PIQPWorkspace",
    "QPSolution",
    "ReducedWorkspace",
    "TreeWorkspace",
    "affine_data",
    "available_solvers",
    "polish",
    "settle",
    "solve_certified",
    "solve_qp",
]
