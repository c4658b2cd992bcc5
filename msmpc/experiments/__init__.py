"""Experiments: closed loops, campaigns, robust-horizon comparisons, simulations, tables.

The top layer.
"""

from .campaigns import LOST_PREFIX as LOST_PREFIX
from .campaigns import NOT_RUN as NOT_RUN
from .campaigns import SAMPLING_METHODS as SAMPLING_METHODS
from .campaigns import SETTLING_BAND as SETTLING_BAND
from .campaigns import VIOLATION_TOL as VIOLATION_TOL
from .campaigns import CampaignResult as CampaignResult
from .campaigns import CloudPickled as CloudPickled
from .campaigns import ComparisonResult as ComparisonResult
from .campaigns import compare_robust_horizons as compare_robust_horizons
from .campaigns import portable as portable
from .campaigns import run_closed_loops as run_closed_loops
from .campaigns import sample_parameters as sample_parameters
from .campaigns import trajectory_cost as trajectory_cost
from .campaigns import tree_size as tree_size
from .loop import ClosedLoopResult as ClosedLoopResult
from .loop import closed_loop as closed_loop
from .simulations import SimulationCampaign as SimulationCampaign
from .simulations import SimulationCampaignResult as SimulationCampaignResult
from .simulations import run_simulation_campaigns as run_simulation_campaigns
from .simulations import run_simulations as run_simulations
from .simulations import settling_time as settling_time
from .tables import markdown_table as markdown_table
from .tables import write_csv as write_csv

__all__ = [
    "LOST_PREFIX",
    "NOT_RUN",
    "SAMPLING_METHODS",
    "SETTLING_BAND",
    "VIOLATION_TOL",
    "CampaignResult",
    "ClosedLoopResult",
    "CloudPickled",
    "ComparisonResult",
    "SimulationCampaign",
    "SimulationCampaignResult",
    "closed_loop",
    "compare_robust_horizons",
    "markdown_table",
    "portable",
    "run_closed_loops",
    "run_simulation_campaigns",
    "run_simulations",
    "sample_parameters",
    "settling_time",
    "trajectory_cost",
    "tree_size",
    "write_csv",
]
