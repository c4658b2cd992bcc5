"""Closed-loop tracking investigations: integrator against solve_ivp, sampling, statistics."""

import numpy as np
import pytest
import scipy.integrate

import msmpc
from uccd.closed_loop import (
    Reference,
    closed_loop_stats,
    plant_samples,
    settling_time,
    simulate_tracking,
)
from uccd.formulations import deterministic_ccd
from uccd.sasa import SASAUncertainty


@pytest.fixture(scope="module")
def det_ref():
    sol = deterministic_ccd(40).solution
    return Reference(sol.t, sol.u[:, 0], sol.x[:, 1])


def _radau(ref, k, J, xi20, t_end):
    def rhs(t, y):
        if t <= 1.0:
            ur, vr = ref.at(t)
            u = np.clip(ur + 1e6 * (vr - y[1]), -1, 1)
        else:
            u = np.clip(k * y[0] - 1e6 * y[1], -1, 1)
        return [y[1], (-k * y[0] + u) / J]

    sol = scipy.integrate.solve_ivp(
        rhs, (0, t_end), [0.0, xi20], method="Radau", rtol=1e-10, atol=1e-12, max_step=2e-3
    )
    assert sol.status == 0
    return sol.y[:, -1]


@pytest.mark.parametrize("k, J, xi20", [(3.0, 0.9, 0.02), (3.6, 1.2, -0.03)])
def test_bdf2_exact_saturation_matches_radau(det_ref, k, J, xi20):
    t, x = simulate_tracking(det_ref, [k], [J], [xi20], t_end=1.5, dt=1e-4)
    ref = _radau(det_ref, k, J, xi20, 1.5)
    np.testing.assert_allclose(x[-1, 0], ref, atol=2e-4)
    assert t[-1] == pytest.approx(1.5)


def test_second_order_convergence_in_smooth_phase(det_ref):
    x1 = [
        simulate_tracking(det_ref, [3.0], [1.0], [0.0], t_end=0.9, dt=dt)[1][-1, 0, 0]
        for dt in (4e-4, 2e-4, 1e-4)
    ]
    assert abs(x1[1] - x1[2]) < abs(x1[0] - x1[1])


def test_settling_time_definition():
    t = np.linspace(0, 2, 201)
    v = np.where(t < 1.0, 1.0, 0.0)[:, None] * np.ones((1, 2))
    np.testing.assert_allclose(settling_time(t, v, 0.02), 1.0, atol=0.011)


def test_plant_samples_seeded_and_correlated():
    unc = SASAUncertainty()
    a = plant_samples(3.0, "stochastic", "independent", 500, 3, unc)
    b = plant_samples(3.0, "stochastic", "independent", 500, 3, unc)
    np.testing.assert_array_equal(a[0], b[0])
    c = plant_samples(3.0, "crisp", "paper-correlated", 500, 3, unc)
    np.testing.assert_allclose((c[0] - 3.0) / 0.2, (c[1] - 1.0) / 0.15)
    assert np.all(np.abs(c[0] - 3.0) <= 0.6 + 1e-12)
    with pytest.raises(msmpc.ValidationError, match="unknown samples"):
        plant_samples(3.0, "gaussian", "independent", 5, 0, unc)


def test_stats_and_bad_input(det_ref):
    st = closed_loop_stats(
        "DET",
        "stochastic",
        det_ref,
        [3.3, 3.2, 3.4],
        [1.0, 1.1, 0.9],
        [0.0, 0.01, -0.01],
        t_end=2.0,
        dt=2e-4,
    )
    assert st.n == 3 and 0.25 < st.mean < 0.32 and st.std > 0
    assert {"system", "samples", "mean", "std", "t_settle"} <= set(st.as_row())
    with pytest.raises(msmpc.ValidationError, match="J > 0"):
        simulate_tracking(det_ref, [3.0], [0.0], [0.0])
    with pytest.raises(msmpc.ShapeError):
        simulate_tracking(det_ref, [3.0, 2.0], [1.0], [0.0])
    with pytest.raises(msmpc.ValidationError, match="dt"):
        simulate_tracking(det_ref, [3.0], [1.0], [0.0], dt=0.0)


def _bdf2_by_the_formulas(ref, k, J, xi20, dt, t_end, k_d=1e6):
    """The BDF2 step written out from the module's formulas (no buffers, no skipped terms)."""
    x1, x2 = np.zeros_like(k), xi20.copy()
    p1, p2 = x1.copy(), x2.copy()
    for step in range(1, round(t_end / dt) + 1):
        t = step * dt
        a1, a2, c = (
            (x1, x2, dt) if step == 1 else ((4 * x1 - p1) / 3, (4 * x2 - p2) / 3, 2 * dt / 3)
        )
        hold = t > 1.0
        g1 = k if hold else np.zeros_like(k)
        g0 = 0.0 if hold else sum(np.multiply((1.0, k_d), ref.at(t)))
        c_j = c / J
        free = (a2 + c_j * g0 + c_j * (g1 - k) * a1) / (1.0 + c * c_j * (k - g1) + c_j * k_d)
        u = g0 + g1 * (a1 + c * free) - k_d * free
        sat = (a2 - c_j * k * a1) / (1.0 + c * c_j * k)
        shift = c_j / (1.0 + c * c_j * k)
        new2 = np.where(u < -1, sat - shift, np.where(u > 1, sat + shift, free))
        p1, p2, x1, x2 = x1, x2, a1 + c * new2, new2
    return np.stack([x1, x2], axis=-1)


def test_in_place_integrator_equals_the_formulas(det_ref):
    rng = np.random.default_rng(3)
    k, J, xi20 = rng.uniform(2.4, 3.6, 50), rng.uniform(0.55, 1.45, 50), rng.uniform(-0.1, 0.1, 50)
    _, x = simulate_tracking(det_ref, k, J, xi20, dt=1e-3, t_end=2.0)
    np.testing.assert_allclose(x[-1], _bdf2_by_the_formulas(det_ref, k, J, xi20, 1e-3, 2.0),
                               rtol=1e-12, atol=1e-15)  # fmt: skip


def _direct_stats(ref, k, J, xi20, **sim):
    """Table 4's statistics computed straight from one simulate_tracking call (no campaign)."""
    t, x = simulate_tracking(ref, k, J, xi20, **sim)
    final = x[-1, :, 0]
    return {
        "final": final,
        "mean": float(final.mean()),
        "std": float(final.std(ddof=1)),
        "t_settle": float(np.mean(settling_time(t, x[:, :, 1], 0.02))),
        "t_settle_paper_band": float(np.mean(settling_time(t, x[:, :, 1], 0.0002))),
        "percentiles": np.percentile(x[:, :, 0], [10, 50, 90], axis=1),
    }


def test_tracking_campaign_gives_the_direct_simulations_numbers_on_any_executor(det_ref):
    """The investigations on msmpc's simulation campaigns: the same numbers, bitwise."""
    from concurrent.futures import ProcessPoolExecutor

    k, J, xi20 = plant_samples(3.3, "stochastic", "independent", 30, 5, SASAUncertainty())
    sim = dict(t_end=1.6, dt=1e-3, record_every=10)
    direct = _direct_stats(det_ref, k, J, xi20, **sim)
    serial = closed_loop_stats("DET", "stochastic", det_ref, k, J, xi20, **sim)
    batched = closed_loop_stats("DET", "stochastic", det_ref, k, J, xi20, batch_size=7, **sim)
    with ProcessPoolExecutor(2) as pool:
        parallel = closed_loop_stats("DET", "stochastic", det_ref, k, J, xi20, executor=pool,
                                     **sim)  # fmt: skip
    for st in (serial, batched, parallel):
        np.testing.assert_array_equal(st.final, direct["final"])
        np.testing.assert_array_equal(st.percentiles_x1, direct["percentiles"])
        assert (st.mean, st.std, st.t_settle, st.t_settle_paper_band) == (
            direct["mean"], direct["std"], direct["t_settle"], direct["t_settle_paper_band"],
        )  # fmt: skip
        assert st.failed == 0 and st.as_row()["failed"] == 0


def test_tracking_simulator_starts_from_the_given_state(det_ref):
    from uccd.closed_loop import TrackingSimulator

    sim = TrackingSimulator(det_ref, (("dt", 1e-3), ("t_end", 0.5)))
    t, x = sim(np.array([[3.0, 1.0], [3.2, 0.9]]), np.array([[0.01, 0.0], [-0.02, 0.05]]))
    assert x.shape == (2, t.size, 2)
    np.testing.assert_array_equal(x[:, 0], [[0.01, 0.0], [-0.02, 0.05]])
    with pytest.raises(msmpc.ShapeError, match="TrackingSimulator"):
        sim(np.ones((2, 3)), np.zeros((2, 2)))
    from uccd.closed_loop import tracking_campaign

    with pytest.raises(msmpc.UnknownOptionError, match="tracking_campaign got unknown option"):
        tracking_campaign("DET", "crisp", det_ref, [3.0], [1.0], [0.0], step=1e-3)
    with pytest.raises(msmpc.ShapeError, match="xi10"):
        simulate_tracking(det_ref, [3.0, 3.1], [1.0, 1.0], [0.0, 0.0], xi10=[0.0, 0.1, 0.2])


def test_run_systems_gives_each_systems_direct_numbers(det_ref):
    """The study's pass (all systems' campaigns on shared workers) = each system alone."""
    from concurrent.futures import ProcessPoolExecutor

    from uccd.closed_loop import run_systems

    unc = SASAUncertainty()
    tasks = [
        ("DET-SYS", kind, "independent", det_ref, 3.3, 12, 4, unc, 2e-3)
        for kind in ("stochastic", "crisp")
    ]
    with ProcessPoolExecutor(2) as pool:
        stats = run_systems(tasks, pool)
    for task, st in zip(tasks, stats, strict=True):
        k, J, xi20 = plant_samples(3.3, task[1], "independent", 12, 4, unc)
        direct = _direct_stats(det_ref, k, J, xi20, dt=2e-3)
        assert (st.system, st.samples, st.n) == ("DET-SYS", task[1], 12)
        np.testing.assert_array_equal(st.final, direct["final"])
        assert (st.mean, st.t_settle) == (direct["mean"], direct["t_settle"])
