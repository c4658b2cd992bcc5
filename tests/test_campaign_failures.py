"""Campaigns that survive a dead worker and a failing plant (issue 22)."""

import functools
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import msmpc
from msmpc.experiments import campaigns as ex

SYS = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
PROBLEM = msmpc.MultiStageProblem(
    [SYS], horizon=5, u_min=-1, u_max=1,
    stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
)  # fmt: skip
MAKE = functools.partial(msmpc.MPC, PROBLEM)
X0 = [0.5, 0.0]


class Plant:
    """A plant callable that dies (os._exit), raises, or steps ``SYS``."""

    def __init__(self, fate="ok"):
        self.fate = fate

    def __call__(self, x, u, k):
        if k == 2 and self.fate == "die":
            os._exit(3)  # the worker process ends here, like a segfault or an OOM kill
        if k == 2 and self.fate == "raise":
            raise ValueError("sensor unplugged")
        return SYS.A @ x + SYS.B @ u


def test_a_dead_worker_costs_only_its_unfinished_loops():
    plants = [Plant(), Plant(), Plant(), Plant(), Plant("die")]
    reference = ex.run_closed_loops(MAKE, [Plant()] * 5, X0, 6, batch_size=1)
    with ProcessPoolExecutor(2) as pool:
        res = ex.run_closed_loops(MAKE, plants, X0, 6, executor=pool, batch_size=1)
    assert 4 in res.failures and "died" in res.failures[4]
    assert res.lost_to_dead_workers == len(res.failures)
    ok = [i for i, s in enumerate(res.status) if s == "ok"]
    assert set(ok) | set(res.failures) == set(range(5))
    for i in ok:  # every finished loop is kept, exactly
        np.testing.assert_array_equal(res.u[i], reference.u[i])
    with ProcessPoolExecutor(2) as fresh:  # a fresh pool, the broken plant mended
        again = res.rerun_failed(MAKE, [Plant()] * 5, X0, executor=fresh, batch_size=1)
    assert again.status == ("ok",) * 5 and not again.failures
    np.testing.assert_array_equal(again.u, reference.u)


def test_an_exception_in_one_plant_fails_that_loop_alone():
    plants = [Plant(), Plant("raise"), Plant()]
    res = ex.run_closed_loops(MAKE, plants, X0, 6, batch_size=3)
    assert res.status[0] == res.status[2] == "ok"
    assert "ValueError" in res.failures[1] and "sensor unplugged" in res.failures[1]
    assert np.isnan(res.cost[1]) and np.isfinite(res.cost[[0, 2]]).all()


def test_only_runs_the_chosen_loops_and_validates_them():
    res = ex.run_closed_loops(MAKE, [Plant()] * 3, X0, 4, only=[2])
    assert res.status == ("not run", "not run", "ok") and not res.failures
    with pytest.raises(msmpc.ValidationError, match="only"):
        ex.run_closed_loops(MAKE, [Plant()] * 3, X0, 4, only=[3])


def test_a_comparison_row_counts_the_loops_a_dead_worker_took():
    plants = [Plant(), Plant("die")]
    with ProcessPoolExecutor(2) as pool:
        comparison = ex.compare_robust_horizons(PROBLEM, [1], plants, X0, 6, executor=pool)
    (row,) = comparison.rows
    assert row["lost_loops"] >= 1 and row["failed"] >= row["lost_loops"]


def test_a_killed_dask_worker_costs_only_its_loops():
    """A real LocalCluster: the worker running loop 2 dies (os._exit), Dask's KilledWorker."""
    distributed = pytest.importorskip("distributed")
    import dask

    from msmpc.executors import executor_for

    plants = [Plant(), Plant(), Plant("die"), Plant()]
    reference = ex.run_closed_loops(MAKE, [Plant()] * 4, X0, 6, batch_size=1)
    # no retries: a loop that kills its worker is declared lost at its first death
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with (
            distributed.LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
            ) as cluster,
            executor_for(scheduler=cluster.scheduler_address) as pool,
        ):
            res = ex.run_closed_loops(MAKE, plants, X0, 6, executor=pool, batch_size=1)
            again = res.rerun_failed(MAKE, [Plant()] * 4, X0, executor=pool, batch_size=1)
    assert set(res.failures) == {2} and "KilledWorker" in res.failures[2]
    assert res.lost_to_dead_workers == 1
    for i in (0, 1, 3):  # every other loop finished, exactly as in-process
        np.testing.assert_array_equal(res.u[i], reference.u[i])
    assert again.status == ("ok",) * 4 and not again.failures  # the cluster lives on
    np.testing.assert_array_equal(again.u, reference.u)
