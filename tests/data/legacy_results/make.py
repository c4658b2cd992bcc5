"""Write the result files of tests/test_storage_legacy.py with msmpc before its layered layout.

Run from a checkout of commit fc75b8c (the flat layout, type keys like ``msmpc.plan.Plan``):

    git worktree add /tmp/old fc75b8c && cd /tmp/old
    python /path/to/tests/data/legacy_results/make.py /path/to/tests/data/legacy_results
"""

import pathlib
import sys

import numpy as np

sys.path.insert(0, ".")
import msmpc
from msmpc import experiments as ex
from msmpc import simulations as sims

out = pathlib.Path(sys.argv[1])
out.mkdir(parents=True, exist_ok=True)
sys_ = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
prob = msmpc.MultiStageProblem(
    [sys_],
    horizon=5,
    stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=np.eye(1)),
    u_min=-1.0,
    u_max=1.0,
)
plan = msmpc.solve(prob, [1.0, 0.0])
plan.save(out / "plan.npz")
res = msmpc.closed_loop(sys_, msmpc.MPC(prob), [1.0, 0.0], steps=4)
res.save(out / "closed_loop.npz")
camp = ex.run_closed_loops(lambda: msmpc.MPC(prob), [sys_, sys_], [[1.0, 0.0], [0.5, 0.0]], steps=3)
camp.save(out / "campaign.npz")


def simulate(params, x0):
    t = np.linspace(0.0, 1.0, 5)
    return t, np.exp(-params[:, :1, None] * t[None, :, None]) * x0[:, None, :]


sc = sims.run_simulations(simulate, np.array([[1.0], [2.0]]), np.array([1.0, 0.5]), seed=3)
sc.save(out / "simulation_campaign.npz")
print(sorted(p.name for p in out.iterdir()))
