"""Vectorised simulation campaigns (msmpc.experiments.simulations): exact solutions, executors, storage."""

import dataclasses
import functools
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import msmpc
from msmpc.errors import ShapeError, ValidationError
from msmpc.executors import worker_count
from msmpc.experiments.simulations import SimulationCampaignResult, run_simulations, settling_time

T = np.linspace(0.0, 2.0, 41)


def decay(parameters, x0s, *, t=T):
    r"""Exact solution of :math:`\dot x = -a x` per plant (a = parameters[:, 0])."""
    a = parameters[:, 0]
    return t, x0s[:, None, :] * np.exp(-a[:, None, None] * t[None, :, None])


def decay_or_fail(parameters, x0s):
    """``decay``, but a batch holding a negative rate is refused (an unstable plant)."""
    if np.any(parameters[:, 0] < 0):
        raise ValidationError("negative decay rate")
    return decay(parameters, x0s)


def test_campaign_equals_the_exact_solution_for_any_batching():
    a = np.linspace(0.5, 3.0, 11)
    x0 = np.array([1.0, -2.0])
    res = run_simulations(decay, a, x0, seed=4, settings={"model": "decay"})
    exact = x0[None, None, :] * np.exp(-a[:, None, None] * T[None, :, None])
    np.testing.assert_allclose(res.x, exact, rtol=1e-15, atol=0)
    assert res.status == ("ok",) * 11 and res.seed == 4 and res.settings["model"] == "decay"
    for size in (1, 3, 11):
        np.testing.assert_array_equal(run_simulations(decay, a, x0, batch_size=size).x, res.x)
    with ProcessPoolExecutor(2) as pool:
        assert worker_count(pool) == 2
        parallel = run_simulations(decay, a, x0, executor=pool)
    np.testing.assert_array_equal(parallel.x, res.x)
    assert parallel.settings["batch_size"] == 6 and parallel.settings["executor"] != "in-process"
    np.testing.assert_array_equal(res.final, exact[:, -1])
    np.testing.assert_allclose(res.percentiles([50], state=0)[0], np.median(exact[:, :, 0], 0))


def test_settling_time_of_known_signals():
    t = np.linspace(0.0, 10.0, 1001)
    a = np.array([0.5, 1.0, 2.0])
    signal = np.exp(-a[None, :] * t[:, None])
    # |exp(-a t)| <= band from t = -ln(band) / a on (the peak is 1 at t = 0)
    np.testing.assert_allclose(settling_time(t, signal, 0.02), -np.log(0.02) / a, atol=0.011)
    assert settling_time(t, np.zeros_like(t), 0.02) == t[0]  # never leaves the band
    res = run_simulations(decay, a, [1.0], settings={})
    expected = settling_time(T, np.exp(-a[None, :] * T[:, None]), 0.1)
    np.testing.assert_array_equal(res.settling_time(0.1, state=0), expected)
    with pytest.raises(ShapeError, match="signal"):
        settling_time(t, signal[:10], 0.02)
    with pytest.raises(ValidationError, match="band"):
        settling_time(t, signal, -1.0)


def test_failed_batches_are_kept_and_counted():
    a = np.array([1.0, 2.0, -1.0, 3.0])
    res = run_simulations(decay_or_fail, a, [1.0], batch_size=2)
    assert res.status[:2] == ("ok", "ok")
    assert res.status[2:] == ("failed: negative decay rate",) * 2
    assert np.isnan(res.x[2:]).all() and np.isfinite(res.x[:2]).all()
    assert res.summary()["failed"] == 2 and np.isnan(res.settling_time(0.1, 0)[2:]).all()
    none = run_simulations(decay_or_fail, [-1.0], [1.0])
    assert none.t.size == 0 and none.x.shape == (1, 0, 1) and np.isnan(none.final).all()


class _Interrupting:
    """A simulator whose second batch is interrupted by Ctrl-C."""

    def __init__(self):
        self.calls = 0

    def __call__(self, parameters, x0s):
        self.calls += 1
        if self.calls == 2:
            raise KeyboardInterrupt
        return decay(parameters, x0s)


def test_ctrl_c_keeps_the_finished_batches(capsys):
    res = run_simulations(_Interrupting(), [1.0, 2.0, 3.0], [1.0], batch_size=1)
    assert res.status == ("ok", "interrupted", "interrupted")
    assert np.isfinite(res.x[0]).all() and np.isnan(res.x[1:]).all()
    assert "interrupted" in capsys.readouterr().err


def test_results_round_trip_bitwise_with_a_table_and_a_figure(tmp_path):
    res = run_simulations(decay, np.linspace(0.5, 3.0, 9), [1.0, 0.5], seed=2)
    back = msmpc.load(res.save(tmp_path / "sims"))
    assert isinstance(back, SimulationCampaignResult)
    for name in ("t", "x", "parameters", "x0"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert (back.status, back.seed, back.settings) == (res.status, res.seed, res.settings)
    rows = res.table()
    assert len(rows) == 9 and rows[0]["x1_final"] == pytest.approx(0.5 * np.exp(-0.5 * 2.0))
    assert res.to_markdown().count("\n") == 10
    assert res.to_csv(tmp_path / "sims.csv").read_text().count("\n") == 10
    res.plot(path=tmp_path / "sims.png")
    assert (tmp_path / "sims.png").stat().st_size > 5000
    assert "plants=9" in repr(res)


def test_bad_input_gives_clear_errors():
    with pytest.raises(ValidationError, match="simulate must be a callable"):
        run_simulations(None, [1.0], [1.0])
    with pytest.raises(ShapeError, match="parameters must have shape"):
        run_simulations(decay, np.ones((0, 2)), [1.0])
    with pytest.raises(ValidationError, match="parameters"):
        run_simulations(decay, [np.nan], [1.0])
    with pytest.raises(ShapeError, match=r"x0s must have shape \(nx,\) or \(2, nx\)"):
        run_simulations(decay, [1.0, 2.0], np.ones((3, 1)))
    with pytest.raises(ValidationError, match="seed"):
        run_simulations(decay, [1.0], [1.0], seed=-1)
    with pytest.raises(ValidationError, match="batch_size"):
        run_simulations(decay, [1.0], [1.0], batch_size=0)
    with pytest.raises(ValidationError, match="settings must be a dict"):
        run_simulations(decay, [1.0], [1.0], settings=[1])
    with pytest.raises(ShapeError, match=r"simulate returned t \(41,\) and x"):
        run_simulations(lambda p, x: (T, np.ones((1, 3, 1))), [1.0], [1.0])
    with ProcessPoolExecutor(1) as pool:  # a lambda travels by cloudpickle
        there = run_simulations(lambda p, x: decay(p, x), [1.0], [1.0], executor=pool)
    np.testing.assert_array_equal(there.x, run_simulations(decay, [1.0], [1.0]).x)
    with pytest.raises(ValidationError, match="not finite and increasing"):
        run_simulations(lambda p, x: (np.zeros(41), decay(p, x)[1]), [1.0], [1.0])
    with pytest.raises(ValidationError, match=r"executor must be a concurrent\.futures\.Executor"):
        run_simulations(decay, [1.0], [1.0], executor="pool")
    with pytest.raises(ValidationError, match="band must be a number"):
        settling_time(T, np.ones(41), "2 %")
    res = run_simulations(functools.partial(decay, t=T[:5]), [1.0], [1.0])
    with pytest.raises(ValidationError, match=r"q must be percentiles in \[0, 100\]"):
        res.percentiles([50, 150], state=0)
    with pytest.raises(ValidationError, match="q must be numeric"):
        res.percentiles("median", state=0)
    with pytest.raises(ValidationError, match="out of range"):
        res.percentiles([50], state=1)
    with pytest.raises(ValidationError, match="integer index"):
        res.settling_time(0.1, state=0.5)


def test_dask_local_cluster_gives_the_serial_campaign():
    distributed = pytest.importorskip("distributed")
    a = np.linspace(0.5, 3.0, 7)
    serial = run_simulations(decay, a, [1.0, 2.0])
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        from msmpc.executors import executor_for

        with executor_for(scheduler=cluster.scheduler_address) as pool:
            assert worker_count(pool) == 2
            dist = run_simulations(decay, a, [1.0, 2.0], executor=pool)
    np.testing.assert_array_equal(serial.x, dist.x)
    assert dist.settings["batch_size"] == 4


def final_mean(result):
    """A reduction: the mean final state over the finished plants."""
    return result.final[result.ok].mean(axis=0)


def test_several_campaigns_in_one_pass_reduced_here_or_on_the_workers():
    from msmpc.experiments.simulations import SimulationCampaign, run_simulation_campaigns

    rates = [np.linspace(0.5, 1.0, 5), np.linspace(1.0, 3.0, 8), np.array([-1.0, 2.0])]
    campaigns = [
        SimulationCampaign(decay_or_fail, r, [1.0, 2.0], seed=i, settings={"name": f"c{i}"})
        for i, r in enumerate(rates)
    ]
    alone = [run_simulations(c.simulate, c.parameters, c.x0s, seed=c.seed) for c in campaigns]
    together = run_simulation_campaigns(campaigns)
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a.x, b.x)
        assert a.status == b.status
    assert [r.settings["name"] for r in together] == ["c0", "c1", "c2"]
    assert together[2].status == ("failed: negative decay rate",) * 2  # kept, not dropped
    reduced = run_simulation_campaigns(campaigns[:2], reduce=final_mean)
    with ProcessPoolExecutor(2) as pool:  # one batch each: reduced on the workers
        on_workers = run_simulation_campaigns(campaigns[:2], executor=pool, reduce=final_mean)
        split = [dataclasses.replace(c, batch_size=2) for c in campaigns[:2]]
        here = run_simulation_campaigns(split, executor=pool, reduce=final_mean)
    for r, w, h, a in zip(reduced, on_workers, here, alone, strict=False):
        np.testing.assert_array_equal(r, final_mean(a))
        np.testing.assert_array_equal(w, r)
        np.testing.assert_array_equal(h, r)
    with pytest.raises(ValidationError, match="list of SimulationCampaign"):
        run_simulation_campaigns(campaigns[0])
    with pytest.raises(ValidationError, match="non-empty list"):
        run_simulation_campaigns([])
    with pytest.raises(ValidationError, match="reduce must be a callable"):
        run_simulation_campaigns(campaigns, reduce=3)
    with ProcessPoolExecutor(1) as pool:  # a lambda reduce travels by cloudpickle
        counts = run_simulation_campaigns(campaigns, executor=pool, reduce=lambda r: r.n)
    assert counts == [c.n for c in run_simulation_campaigns(campaigns)]
