"""Result files written before the layered layout still load, as today's types, same values.

The files in tests/data/legacy_results were written by msmpc at commit fc75b8c (flat modules:
type keys ``msmpc.plan.Plan``, ``msmpc.simulate.ClosedLoopResult``, ...) by
``tests/data/legacy_results/make.py``; :data:`msmpc.storage.LEGACY_TYPES` maps those keys.
"""

import pathlib

import numpy as np
import pytest

import msmpc
from msmpc.experiments import CampaignResult, SimulationCampaignResult
from msmpc.storage import LEGACY_TYPES

DATA = pathlib.Path(__file__).resolve().parent / "data" / "legacy_results"


def _problem():
    system = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
    cost = msmpc.QuadraticCost(Q=np.eye(2), R=np.eye(1))
    return system, msmpc.MultiStageProblem(
        [system], horizon=5, stage_cost=cost, u_min=-1.0, u_max=1.0
    )


def test_a_plan_written_before_the_move_loads_with_the_values_solved_today():
    plan = msmpc.load(DATA / "plan.npz")
    # written before plans kept their QP: the saved "optimal" cannot be re-certified
    assert type(plan) is msmpc.Plan and plan.status == "unverified" and not plan.is_optimal()
    assert "saved as 'optimal'" in plan.solver_status
    _, prob = _problem()
    today = msmpc.solve(prob, [1.0, 0.0], solver="piqp")
    np.testing.assert_allclose(plan.u, today.u, atol=1e-7)
    np.testing.assert_allclose(plan.objective, today.objective, rtol=1e-9)


def test_a_closed_loop_written_before_the_move_loads_and_replays():
    res = msmpc.load(DATA / "closed_loop.npz")
    assert type(res) is msmpc.ClosedLoopResult
    system, prob = _problem()
    again = msmpc.closed_loop(system, msmpc.MPC(prob), [1.0, 0.0], steps=4)
    np.testing.assert_allclose(res.x, again.x, atol=1e-7)


@pytest.mark.parametrize(
    "name, cls",
    [("campaign.npz", CampaignResult), ("simulation_campaign.npz", SimulationCampaignResult)],
)
def test_campaign_files_written_before_the_move_load_as_todays_types(name, cls):
    res = msmpc.load(DATA / name)
    assert type(res) is cls
    assert np.isfinite(res.x).all()


def test_every_legacy_key_names_a_type_that_exists_today():
    import importlib

    for old, new in LEGACY_TYPES.items():
        module, _, qualname = new.rpartition(".")
        assert getattr(importlib.import_module(module), qualname).__name__ == old.rsplit(".")[-1]
