"""Closed-loop campaigns, robust-horizon comparisons and saved results."""

import dataclasses
import functools
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse

import msmpc
from msmpc.errors import ShapeError, ValidationError
from msmpc.experiments import campaigns as ex

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import oscillating_masses as om

PLANTS = [msmpc.DiscreteSystem(om.A, g * om.B) for g in np.linspace(0.8, 1.2, 6)]
MAKE = functools.partial(msmpc.MPC, om.build_problem(), initial_input=np.zeros(1))
STEPS = 15


def _draw_w(i, rng):  # module level: picklable for the process pool and Dask
    return 0.01 * rng.standard_normal((STEPS, 4))


def _disturbed_make():
    prob = om.build_problem()
    return msmpc.MPC(prob, initial_input=np.zeros(1))


def _plants_with_e():
    return [msmpc.DiscreteSystem(om.A, g * om.B, E=np.eye(4)) for g in np.linspace(0.8, 1.2, 6)]


def _assert_same(a, b):
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(va):  # a plan's KKTPoint
            _assert_same(va, vb)
        elif scipy.sparse.issparse(va):
            assert (va != vb).nnz == 0 and va.shape == vb.shape, f.name
        elif isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and va.shape == vb.shape, f.name
            np.testing.assert_array_equal(va, vb, err_msg=f.name)
        elif f.name != "settings":
            assert va == vb, f.name


def test_campaign_equals_loop_by_loop_closed_loops():
    camp = ex.run_closed_loops(MAKE, PLANTS, om.initial_state(), STEPS, batch_size=4)
    assert camp.x.shape == (6, STEPS + 1, 4) and camp.u.shape == (6, STEPS, 1)
    for i, plant in enumerate(PLANTS):
        ref = msmpc.closed_loop(plant, MAKE(), om.initial_state(), STEPS)
        # a reused controller (reset, its workspaces kept) gives the fresh one's loop, up to
        # the rounding of a DAQP update against a set-up
        np.testing.assert_allclose(camp.x[i], ref.x, rtol=0, atol=1e-12)
        cost = ex.trajectory_cost(MAKE().problem, camp.x[i], camp.u[i], np.zeros(1))
        assert camp.cost[i] == pytest.approx(cost, rel=1e-12)
    assert camp.status == ("ok",) * 6 and np.all(camp.violation == 0.0)


def test_trajectory_cost_of_an_open_loop_plan_is_its_objective():
    prob = om.build_problem(gains=(1.0,))  # S = 1: the plan is one trajectory
    x0 = om.initial_state()
    plan = msmpc.solve(prob, x0, u_prev=np.zeros(1))
    cost = ex.trajectory_cost(prob, plan.x[0], plan.u[0], np.zeros(1))
    assert cost == pytest.approx(plan.objective, rel=1e-9)


def test_results_do_not_depend_on_batching_or_executor():
    plants = _plants_with_e()
    kwargs = dict(disturbances=_draw_w, seed=7)
    serial = ex.run_closed_loops(_disturbed_make, plants, om.initial_state(), STEPS, **kwargs)
    batched = ex.run_closed_loops(
        _disturbed_make, plants, om.initial_state(), STEPS, batch_size=1, **kwargs
    )
    with ProcessPoolExecutor(2) as pool:
        parallel = ex.run_closed_loops(
            _disturbed_make, plants, om.initial_state(), STEPS, executor=pool, **kwargs
        )
    np.testing.assert_array_equal(serial.x, parallel.x)  # same batches: bitwise the same
    np.testing.assert_array_equal(serial.cost, parallel.cost)
    np.testing.assert_allclose(serial.x, batched.x, rtol=0, atol=1e-12)  # same disturbances
    again = ex.run_closed_loops(_disturbed_make, plants, om.initial_state(), STEPS, **kwargs)
    np.testing.assert_array_equal(serial.x, again.x)  # the seed fixes the disturbances
    other_seed = ex.run_closed_loops(
        _disturbed_make, plants, om.initial_state(), STEPS, disturbances=_draw_w, seed=8
    )
    assert not np.array_equal(serial.x, other_seed.x)


def test_dask_local_cluster_gives_the_serial_campaign():
    distributed = pytest.importorskip("distributed")
    serial = ex.run_closed_loops(MAKE, PLANTS, om.initial_state(), STEPS)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        from msmpc.executors import executor_for

        with executor_for(scheduler=cluster.scheduler_address) as pool:
            dist = ex.run_closed_loops(MAKE, PLANTS, om.initial_state(), STEPS, executor=pool)
    np.testing.assert_array_equal(serial.x, dist.x)
    assert dist.settings["executor"] != "in-process"


def _strict_make():
    prob = om.build_problem().with_options(x_max=[0.5, 10.0, 4.0, 10.0])
    return msmpc.MPC(prob)  # on_infeasible="raise"


def test_failed_loops_are_kept_and_reported():
    x0s = np.array([[0.1, 0, 0, 0], [3.0, 0, 0, 0], [0.0, 0.2, 0, 0]])  # the second: infeasible
    camp = ex.run_closed_loops(_strict_make, PLANTS[:3], x0s, 5)
    assert camp.status[0] == "ok" and camp.status[2] == "ok"
    assert camp.status[1].startswith("failed:") and "infeasib" in camp.status[1].lower()
    assert np.isnan(camp.x[1]).all() and np.isfinite(camp.x[0]).all()
    assert camp.summary()["failed"] == 1 and camp.table()[1]["status"] == camp.status[1]


def test_compare_robust_horizons_rows_and_theory():
    prob = om.build_problem()
    res = ex.compare_robust_horizons(
        prob, [None, 1, 2, "full"], PLANTS[:3], om.initial_state(), 10, initial_input=np.zeros(1)
    )
    rows = {r["robust_horizon"]: r for r in res.rows}
    assert rows[None]["status"].startswith("not applicable")
    keys = {"robust_horizon", "n_scenarios", "cost_mean", "cost_max", "violation_max",
            "infeasible_steps", "step_time_median"}  # fmt: skip
    for r in (1, 2, "full"):
        assert keys <= set(rows[r]) and rows[r]["status"] == "ok"
    # sharing more controls can only raise the optimal open-loop tree objective
    objs = [rows[r]["open_loop_objective"] for r in (1, 2, "full")]
    assert objs[0] <= objs[1] + 1e-9 <= objs[2] + 2e-9
    assert "| robust_horizon |" in res.to_markdown()


def test_results_round_trip_bitwise(tmp_path):
    prob, _, data = _soft_instance()
    plan = msmpc.solve(prob, **data)
    loop = msmpc.closed_loop(
        msmpc.DiscreteSystem(om.A, om.B, E=np.eye(4)), MAKE(), om.initial_state(), 5,
        disturbance=np.full((5, 4), 0.01), reference=np.zeros(4),
    )  # fmt: skip
    camp = ex.run_closed_loops(MAKE, PLANTS[:2], om.initial_state(), 4)
    cmp_ = ex.compare_robust_horizons(om.build_problem(), [1], PLANTS[:2], om.initial_state(), 3)
    for i, obj in enumerate((plan, loop, camp, cmp_)):
        path = obj.save(tmp_path / f"r{i}")
        assert path.suffix == ".npz"
        back = msmpc.load(path)
        assert type(back) is type(obj)
        _assert_same(obj, back)
    assert msmpc.load(tmp_path / "r3.npz").settings == cmp_.settings


def _soft_instance():
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_vocabulary import random_instance

    return random_instance(2, 1)  # with a soft constraint: slacks in the plan


def test_load_refuses_bad_files_clearly(tmp_path):
    with pytest.raises(ValidationError, match="no such file"):
        msmpc.load(tmp_path / "absent.npz")
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    with pytest.raises(ValidationError, match="not a readable msmpc result"):
        msmpc.load(junk)
    good = ex.run_closed_loops(MAKE, PLANTS[:1], om.initial_state(), 3).save(tmp_path / "ok")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:200])  # truncated: an interrupted copy
    with pytest.raises(ValidationError):
        msmpc.load(cut)
    plain = tmp_path / "plain.npz"
    np.savez(plain, a=np.zeros(3))
    with pytest.raises(ValidationError, match="not an msmpc result"):
        msmpc.load(plain)
    with pytest.raises(ValidationError, match="cannot save"):
        msmpc.storage.save(object(), tmp_path / "x")


def test_bad_campaign_input_raises():
    with pytest.raises(ValidationError, match="non-empty list"):
        ex.run_closed_loops(MAKE, [], om.initial_state(), 3)
    with pytest.raises(ShapeError, match="x0s"):
        ex.run_closed_loops(MAKE, PLANTS, np.zeros((2, 4)), 3)
    with pytest.raises(ShapeError, match="disturbances"):
        ex.run_closed_loops(MAKE, PLANTS, om.initial_state(), 3, disturbances=np.zeros((6, 2, 4)))
    with pytest.raises(ValidationError, match="seed"):
        ex.run_closed_loops(MAKE, PLANTS, om.initial_state(), 3, seed=-1)
    with pytest.raises(ShapeError, match="plants\\[1\\]"):
        ex.run_closed_loops(MAKE, [PLANTS[0], msmpc.DiscreteSystem(np.eye(2), np.ones((2, 1)))],
                            om.initial_state(), 3)  # fmt: skip
    with pytest.raises(ValidationError, match="shrinking horizon"):
        shrink = functools.partial(msmpc.MPC, om.build_problem(), mode="shrinking")
        ex.run_closed_loops(shrink, PLANTS, om.initial_state(), 30)
    with pytest.raises(ValidationError, match="robust_horizons"):
        ex.compare_robust_horizons(om.build_problem(), [], PLANTS, om.initial_state(), 3)


def test_campaign_and_comparison_figures(tmp_path):
    camp = ex.run_closed_loops(MAKE, PLANTS, om.initial_state(), 8)
    camp.plot(tmp_path / "campaign.png")
    cmp_ = ex.compare_robust_horizons(om.build_problem(), [1, 2], PLANTS[:2], om.initial_state(), 4)
    cmp_.plot(tmp_path / "comparison.png")
    camp.to_csv(tmp_path / "campaign.csv")
    assert (tmp_path / "campaign.png").stat().st_size > 10_000
    assert (tmp_path / "comparison.png").stat().st_size > 5_000
    assert (tmp_path / "campaign.csv").read_text().startswith("loop,status,cost")


def test_experiments_page_code_runs(tmp_path, monkeypatch):
    import re
    import runpy

    page = (Path(__file__).resolve().parents[1] / "docs" / "experiments.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", page, flags=re.S)
    assert blocks
    monkeypatch.chdir(tmp_path)
    script = tmp_path / "page.py"
    script.write_text("\n".join(blocks))
    runpy.run_path(str(script), run_name="__main__")
    assert (tmp_path / "comparison.png").exists() and (tmp_path / "comparison.npz").exists()


@pytest.mark.parametrize("method", ex.SAMPLING_METHODS)
def test_sampled_parameters_lie_in_the_set_and_follow_the_seed(method):
    box = msmpc.Box([0.8, 1.5], [1.5, 2.5])
    tri = msmpc.Polytope(H=np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), h=[1.0, 0.0, 0.0])
    for unc in (box, tri):
        pts = ex.sample_parameters(unc, 64, method=method, seed=5)
        assert np.all(unc.contains(pts))
        np.testing.assert_array_equal(pts, ex.sample_parameters(unc, 64, method=method, seed=5))
        if method != "vertices":
            assert pts.shape == (64, 2)
            other = ex.sample_parameters(unc, 64, method=method, seed=6)
            assert not np.array_equal(pts, other)
    with pytest.raises(ValidationError, match="method"):
        ex.sample_parameters(box, 3, method="latin")


class _Interrupting:
    """A controller factory 'interrupted' (Ctrl-C) at its third call: the campaign's probe,
    batch 1, then batch 2."""

    def __init__(self):
        self.calls = 0

    def __call__(self):
        self.calls += 1
        if self.calls == 3:
            raise KeyboardInterrupt
        return MAKE()


def test_ctrl_c_keeps_the_finished_loops():
    camp = ex.run_closed_loops(_Interrupting(), PLANTS, om.initial_state(), 5, batch_size=2)
    assert camp.status[:2] == ("ok", "ok")
    assert set(camp.status[2:]) == {"interrupted"}
    assert np.isfinite(camp.x[:2]).all() and np.isnan(camp.x[2:]).all()


def test_bad_sampling_input_raises():
    with pytest.raises(ValidationError, match="Box or a Polytope"):
        ex.sample_parameters([0.0, 1.0], 5)
    with pytest.raises(ValidationError, match="n"):
        ex.sample_parameters(msmpc.Box([0.0], [1.0]), 0)
    assert np.isnan(ex.trajectory_cost(None, np.zeros((3, 2)), np.zeros((2, 1))))


def test_uccd_robust_horizon_campaign_is_msmpcs_comparison():
    """uccd's robust-horizon campaign is compare_robust_horizons on the MSC-WCR problem."""
    from uccd.formulations import msc_wcr_problem
    from uccd.sasa import SASAPlant, SASAUncertainty, sasa_system
    from uccd.studies import CAMPAIGN_SEED, robust_horizon_campaign

    nt, mu_k = 12, 3.35
    got = robust_horizon_campaign(mu_k, nt, fast=True)
    unc, N = SASAUncertainty(), nt - 1
    kj = unc.kj_offsets() + np.array([mu_k, 0.0])
    box = msmpc.Box(lower=kj.min(axis=0), upper=kj.max(axis=0))
    samples = ex.sample_parameters(box, 8, method="uniform", seed=CAMPAIGN_SEED)
    plants = [sasa_system(k, J).discretize(SASAPlant().tf / N, "zoh") for k, J in samples]
    want = ex.compare_robust_horizons(
        msc_wcr_problem(mu_k, unc, nt), [1, "full"], plants, [0.0, unc.mu_xi20], N,
        mode="shrinking", seed=CAMPAIGN_SEED,
    )  # fmt: skip
    keys = ("robust_horizon", "n_scenarios", "cost_mean", "cost_max", "violation_max")
    assert [[r[k] for k in keys] for r in got["rows"]] == [[r[k] for k in keys] for r in want.rows]
    assert [r["status"] for r in got["rows"]] == ["ok", "ok"] and got["plants"] == 8


def test_uccd_campaign_spread_is_the_campaign_again_on_piqp_at_each_tolerance():
    """Each row's spread is measured by independent reruns; the report prints it with a †."""
    from uccd.sections import _campaign_lines
    from uccd.studies import campaign_solver_options, robust_horizon_campaign

    nt, mu_k = 12, 3.35
    got = robust_horizon_campaign(mu_k, nt, fast=True)
    options = campaign_solver_options()
    assert [o["solver"] for o in options] == ["piqp"] * 3
    eps = [o["solver_options"]["eps_abs"] for o in options]
    assert eps == pytest.approx([1e-9, 1e-8, 1e-7])  # PIQP's default 1e-8, x0.1 and x10
    for row in got["rows"]:
        assert row["cost_mean_spread"] >= 0 and row["cost_max_spread"] >= 0
        lo, hi = row["fallback_range"]
        assert lo <= row["infeasible_steps"] <= hi
    lines = "\n".join(_campaign_lines(got))
    assert "PIQP alone at tolerances ×0.1, ×1, ×10" in lines
    wide = dict(got, rows=[dict(r, cost_mean_spread=3e-3) for r in got["rows"]])
    cells = "\n".join(_campaign_lines(wide))
    mean = got["rows"][0]["cost_mean"]
    assert f"| {mean:.2f} † |" in cells  # a 3e-3 spread leaves 2 decimals


def test_compare_robust_horizons_takes_controller_options():
    """mpc_options reach every controller: forced PIQP equals auto's answers to tolerance."""
    prob = om.build_problem()
    args = (prob, [1, 2], PLANTS[:2], om.initial_state(), 5)
    base = ex.compare_robust_horizons(*args, initial_input=np.zeros(1))
    piqp = ex.compare_robust_horizons(
        *args, initial_input=np.zeros(1),
        mpc_options={"solver": "piqp", "solver_options": {"eps_abs": 1e-10, "eps_rel": 1e-10},
                     "feasibility_tol": 1e-7},
    )  # fmt: skip
    for a, b in zip(base.rows, piqp.rows, strict=True):
        assert b["cost_mean"] == pytest.approx(a["cost_mean"], rel=1e-6, abs=1e-9)
    with pytest.raises(msmpc.UnknownOptionError):
        ex.compare_robust_horizons(*args, mpc_options={"solvr": "piqp"})
    with pytest.raises(ValidationError, match="may not set"):
        ex.compare_robust_horizons(*args, mpc_options={"mode": "shrinking"})
    with pytest.raises(ValidationError, match="feasibility_tol"):
        ex.compare_robust_horizons(*args, mpc_options={"feasibility_tol": 2.0})
    with pytest.raises(ValidationError, match="must be a dict"):
        ex.compare_robust_horizons(*args, mpc_options=["piqp"])


def test_campaign_with_references_tracks_and_measures_from_them():
    """A setpoint campaign equals closed_loop with that reference; cost from the math."""
    h = 0.2
    A, B = np.array([[1.0, h], [0.0, 1.0]]), np.array([[h * h / 2], [h]])
    Q, R = np.diag([1.0, 0.1]), np.array([[0.1]])
    problem = msmpc.MultiStageProblem(
        [msmpc.DiscreteSystem(A, g * B) for g in (0.8, 1.2)], 10, robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=R), terminal_cost=msmpc.QuadraticCost(Q=10 * Q),
        u_min=-1.0, u_max=1.0,
    )  # fmt: skip
    plants = [msmpc.DiscreteSystem(A, g * B) for g in (0.9, 1.1)]
    ref, uref = np.array([1.0, 0.0]), np.array([0.05])
    make = functools.partial(msmpc.MPC, problem)
    camp = ex.run_closed_loops(make, plants, [0.0, 0.0], 25, x_ref=ref, u_ref=uref)
    for i, plant in enumerate(plants):  # the former names of x_ref / u_ref: the same loops
        res = msmpc.closed_loop(plant, make(), [0.0, 0.0], 25, reference=ref,
                                input_reference=uref)  # fmt: skip
        np.testing.assert_array_equal(camp.x[i], res.x)
        e, v = res.x - ref, res.u - uref
        cost = 0.5 * sum(e[k] @ Q @ e[k] + v[k] @ R @ v[k] for k in range(25))
        cost += 0.5 * e[25] @ (10 * Q) @ e[25]
        assert camp.cost[i] == pytest.approx(cost, rel=1e-12)
    assert np.all(camp.settling_step > 0) and camp.settings["reference"]
    regulation = ex.run_closed_loops(make, plants, [0.0, 0.0], 25)
    assert np.all(regulation.cost == 0.0)  # from the origin, no reference: nothing to do


def test_lambdas_run_on_worker_processes_by_cloudpickle():
    pytest.importorskip("cloudpickle")
    problem = msmpc.MultiStageProblem([msmpc.DiscreteSystem([[1.0]], [[1.0]])], 3)
    plants = [msmpc.DiscreteSystem([[1.0]], [[1.0]])] * 2
    kw = dict(x_ref=lambda k: np.array([1.0]))
    here = ex.run_closed_loops(lambda: msmpc.MPC(problem), plants, [0.0], 4, **kw)
    with ProcessPoolExecutor(1) as pool:  # as a user writes it: a lambda, a local reference
        there = ex.run_closed_loops(lambda: msmpc.MPC(problem), plants, [0.0], 4,
                                    executor=pool, **kw)  # fmt: skip
    assert there.status == ("ok", "ok")
    np.testing.assert_array_equal(there.u, here.u)


def test_comparison_with_a_reference_drives_loops_and_open_loop():
    h = 0.2
    A, B = np.array([[1.0, h], [0.0, 1.0]]), np.array([[h * h / 2], [h]])
    problem = msmpc.MultiStageProblem(
        [msmpc.DiscreteSystem(A, g * B) for g in (0.8, 1.2)], 8, robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)), u_min=-1.0, u_max=1.0,
    )  # fmt: skip
    plants = [msmpc.DiscreteSystem(A, B)]
    ref = np.array([1.0, 0.0])
    cmp_ = ex.compare_robust_horizons(problem, [1, "full"], plants, [0.0, 0.0], 15, x_ref=ref)
    plan = msmpc.solve(problem, [0.0, 0.0], x_ref=ref)
    assert cmp_.rows[0]["open_loop_objective"] == pytest.approx(plan.objective, rel=1e-9)
    assert all(r["cost_mean"] > 0 for r in cmp_.rows) and cmp_.settings["reference"]


def test_output_feedback_campaign_equals_closed_loops_with_the_estimator():
    """make_estimator: each loop runs as closed_loop(..., estimator=, measurement=)."""
    import operator

    sys_ = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 0.95]], [[0.005], [0.1]])
    problem = msmpc.MultiStageProblem(
        [sys_], 10, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)), u_min=-1.0, u_max=1.0,
    )  # fmt: skip
    sensor = msmpc.LinearMeasurement([[1.0, 0.0]], noise=0.02, seed=3)
    make_kf = functools.partial(_kalman_for, sys_)
    plants = [sys_, msmpc.DiscreteSystem(sys_.A, 1.2 * sys_.B)]
    camp = ex.run_closed_loops(
        functools.partial(msmpc.MPC, problem), plants, [1.0, 0.0], 20, make_estimator=make_kf,
        measurement=sensor,
    )  # fmt: skip
    for i, plant in enumerate(plants):
        res = msmpc.closed_loop(plant, msmpc.MPC(problem), [1.0, 0.0], 20,
                                estimator=make_kf(None), measurement=sensor)  # fmt: skip
        np.testing.assert_array_equal(camp.x[i], res.x)
    assert camp.settings["estimator"]
    # an offset-free controller brings its own estimator
    offset_free = functools.partial(msmpc.OffsetFreeMPC, problem, [[1.0, 0.0]], [0.5])
    free = ex.run_closed_loops(offset_free, plants, [0.0, 0.0], 200,
                               make_estimator=operator.attrgetter("estimator"))  # fmt: skip
    assert free.status == ("ok", "ok") and np.all(np.abs(free.x[:, -1, 0] - 0.5) < 1e-3)
    with pytest.raises(msmpc.ValidationError, match="without make_estimator"):
        ex.run_closed_loops(functools.partial(msmpc.MPC, problem), plants, [1.0, 0.0], 2,
                            measurement=sensor)  # fmt: skip


def _kalman_for(system, controller):
    return msmpc.KalmanFilter(system, 1e-4, 4e-4, [[1.0, 0.0]], steady_state=True)


def test_references_have_one_spelling_and_the_former_names_still_work():
    plant = msmpc.DiscreteSystem([[1.0]], [[1.0]])
    problem = msmpc.MultiStageProblem([plant], 3, stage_cost=msmpc.QuadraticCost(Q=[[1.0]]))
    new = msmpc.closed_loop(plant, msmpc.MPC(problem), [0.0], 4, x_ref=[1.0])
    old = msmpc.closed_loop(plant, msmpc.MPC(problem), [0.0], 4, reference=[1.0])
    np.testing.assert_array_equal(new.x, old.x)
    assert np.abs(new.x[-1] - 1.0) < np.abs(new.x[0] - 1.0)  # the reference drove it
    with pytest.raises(msmpc.ValidationError, match="x_ref and reference"):
        msmpc.closed_loop(plant, msmpc.MPC(problem), [0.0], 4, x_ref=[1.0], reference=[1.0])
    with pytest.raises(msmpc.ValidationError, match="u_ref and input_reference"):
        ex.run_closed_loops(lambda: msmpc.MPC(problem), [plant], [0.0], 2, u_ref=[0.0],
                            input_reference=[0.0])  # fmt: skip
