"""Kalman filters, estimator-in-the-loop simulation, offset-free tracking."""

import numpy as np
import pytest

import msmpc
from msmpc.control.offset_free import disturbance_model, steady_state_target

SYS = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 0.95]], [[0.005], [0.1]])
C = np.array([[1.0, 0.0]])
QW = np.diag([1e-4, 4e-4])
RV = np.array([[1e-2]])


def test_scalar_steady_state_gain_is_the_analytic_one():
    # x+ = a x + w, y = x + v: the prior variance solves P = a^2 P - a^2 P^2/(P + r) + q
    a, q, r = 0.9, 0.5, 2.0
    kf = msmpc.KalmanFilter(msmpc.DiscreteSystem([[a]], [[1.0]]), [[q]], [[r]], [[1.0]],
                            steady_state=True)  # fmt: skip
    # P^2 + (r - a^2 r - q) P - q r = 0, positive root
    bq = r - a * a * r - q
    P = (-bq + np.sqrt(bq * bq + 4 * q * r)) / 2
    np.testing.assert_allclose(kf.gain, [[P / (P + r)]], rtol=1e-12)


def test_steady_state_gain_solves_the_dare_and_time_varying_converges_to_it():
    steady = msmpc.KalmanFilter(SYS, QW, RV, C, steady_state=True)
    P = steady.P_prior
    A = SYS.A
    residual = A @ P @ A.T - A @ P @ C.T @ np.linalg.solve(C @ P @ C.T + RV, C @ P @ A.T) + QW - P
    assert np.abs(residual).max() < 1e-12 * np.abs(P).max()
    np.testing.assert_allclose(steady.gain, P @ C.T @ np.linalg.inv(C @ P @ C.T + RV))
    varying = msmpc.KalmanFilter(SYS, QW, RV, C, P0=np.eye(2))
    for _ in range(2000):
        varying.update([0.0], [0.0])
    np.testing.assert_allclose(varying.gain, steady.gain, rtol=1e-6)


def test_filter_estimate_equals_the_batch_least_squares_estimate():
    """x̂_{k|k} is the last state of the weighted least-squares fit of a short window."""
    rng = np.random.default_rng(1)
    k, x0_mean, P0 = 6, np.array([0.5, -0.2]), np.diag([0.3, 0.2])
    us = rng.standard_normal((k + 1, 1))
    ys = rng.standard_normal((k + 1, 1)) * 0.3
    kf = msmpc.KalmanFilter(SYS, QW, RV, C, x0=x0_mean, P0=P0)
    for j in range(k + 1):
        est = kf.update(ys[j], us[j])
    # unknowns x_0..x_k; residuals weighted by the inverse square roots of the covariances
    n = 2 * (k + 1)
    rows, rhs = [], []

    def add(block_cols, value, cov):
        W = np.linalg.inv(np.linalg.cholesky(cov))
        row = np.zeros((block_cols[0][1].shape[0], n))
        for j, M in block_cols:
            row[:, 2 * j : 2 * j + 2] += M
        rows.append(W @ row)
        rhs.append(W @ value)

    add([(0, np.eye(2))], x0_mean, P0)
    for j in range(k):
        add([(j + 1, np.eye(2)), (j, -SYS.A)], SYS.B @ us[j], QW)
    for j in range(k + 1):
        add([(j, C)], ys[j], RV)
    sol = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    np.testing.assert_allclose(est, sol[-2:], rtol=1e-9, atol=1e-12)


def test_ekf_of_a_linear_model_is_the_kalman_filter():
    model = msmpc.NonlinearSystem(lambda x, u, p: SYS.A @ x + SYS.B @ u, 2, 1, dt=0.1)
    ekf = msmpc.ExtendedKalmanFilter(model, QW, RV, C, x0=[1.0, 0.0])
    kf = msmpc.KalmanFilter(SYS, QW, RV, C, x0=[1.0, 0.0])
    rng = np.random.default_rng(2)
    for _ in range(20):
        y, u = rng.standard_normal(1), rng.standard_normal(1)
        np.testing.assert_allclose(ekf.update(y, u), kf.update(y, u), atol=1e-12)
    np.testing.assert_allclose(ekf.P_prior, kf.P_prior, atol=1e-12)


def test_ekf_tracks_a_nonlinear_pendulum():
    def f(x, u, p):
        return np.array([x[1], -9.81 * np.sin(x[0]) - 0.2 * x[1] + u[0]])

    model = msmpc.NonlinearSystem(f, 2, 1)
    plant = msmpc.ContinuousPlant(model, 0.02)
    meas = msmpc.LinearMeasurement([[1.0, 0.0]], noise=0.01, seed=3)
    ekf = msmpc.ExtendedKalmanFilter(model, 1e-6, 1e-4, [[1.0, 0.0]], dt=0.02, x0=[0.0, 0.0])
    x = np.array([1.0, 0.0])
    errors = []
    for k in range(300):
        est = ekf.correct(meas(x, None, k))
        errors.append(abs(est[1] - x[1]))
        ekf.predict([0.0])
        x = plant(x, [0.0], k)
    assert np.mean(errors[-50:]) < 0.05 * np.mean(errors[:5]) + 0.02


def test_closed_loop_with_estimator_records_estimates_and_measurements():
    problem = msmpc.MultiStageProblem(
        [SYS], 10, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)), u_min=-1, u_max=1,
    )  # fmt: skip
    kf = msmpc.KalmanFilter(SYS, QW, RV, C, steady_state=True)
    noisy = msmpc.LinearMeasurement(C, noise=0.05, seed=7)
    res = msmpc.closed_loop(SYS, msmpc.MPC(problem), [1.0, 0.0], 40, estimator=kf,
                            measurement=noisy)  # fmt: skip
    assert res.x_estimate.shape == (40, 2) and res.y.shape == (40, 1)
    assert np.abs(res.x[-1]).max() < 0.2
    again = msmpc.closed_loop(SYS, msmpc.MPC(problem), [1.0, 0.0], 40, estimator=kf,
                              measurement=lambda x, k: noisy(x, None, k))  # fmt: skip
    np.testing.assert_array_equal(again.x, res.x)  # reset estimator, same seeded noise
    exact = msmpc.closed_loop(SYS, msmpc.MPC(problem), [1.0, 0.0], 5, estimator=kf,
                              measurement=lambda x: C @ x)  # fmt: skip
    assert exact.y.shape == (5, 1)


def test_offset_free_tracking_has_zero_steady_state_error():
    """Constant unmeasured input disturbance, plant gain between the two scenarios."""
    base = [
        msmpc.LinearSystem([[0.0, 1.0], [-1.0, -0.5]], [[0.0], [k]]).discretize(0.2)
        for k in (0.8, 1.2)
    ]
    problem = msmpc.MultiStageProblem(
        base, 15, robust_horizon=1, u_min=-3, u_max=3,
        stage_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0]), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0])),
    )  # fmt: skip
    plant = msmpc.LinearSystem(
        [[0.0, 1.0], [-1.0, -0.5]], [[0.0], [1.05]], E=[[0.0], [1.0]]
    ).discretize(0.2)
    w = np.full((400, 1), 0.3)
    for kind in ("input", "output"):
        ctrl = msmpc.OffsetFreeMPC(problem, [[1.0, 0.0]], [0.5], kind=kind)
        res = msmpc.closed_loop(plant, ctrl, [0.0, 0.0], 400, estimator=ctrl.estimator,
                                disturbance=w)  # fmt: skip
        assert abs(res.x[-1, 0] - 0.5) < 1e-6, kind
        assert np.all(np.abs(res.u) <= 3 + 1e-12)
    plain = msmpc.closed_loop(plant, msmpc.MPC(problem), [0.0, 0.0], 400,
                              reference=[0.5, 0.0], disturbance=w)  # fmt: skip
    assert abs(plain.x[-1, 0] - 0.5) > 1e-2  # without the disturbance model: an offset


def test_target_calculation_meets_the_reference_and_respects_bounds():
    model = disturbance_model(SYS, C, kind="input")
    x_s, u_s = steady_state_target(model, [0.3], [0.05])
    np.testing.assert_allclose(C @ x_s, [0.3], atol=1e-9)
    A_aug, B_aug = model.augmented.A, model.augmented.B
    z = np.concatenate([x_s, [0.05]])
    np.testing.assert_allclose(A_aug @ z + B_aug @ u_s, z, atol=1e-9)  # a steady state
    stable = msmpc.DiscreteSystem([[0.5]], [[1.0]])
    bounded = disturbance_model(stable, [[1.0]], kind="input")
    x_b, u_b = steady_state_target(bounded, [10.0], [0.0], u_min=-1.0, u_max=1.0)
    assert u_b[0] == pytest.approx(1.0) and x_b[0] == pytest.approx(2.0)  # closest reachable


def _bad(call, match):
    with pytest.raises(msmpc.MSMPCError, match=match):
        call()


def test_bad_estimation_input_gives_clear_errors():
    _bad(lambda: msmpc.KalmanFilter(SYS, QW, [[0.0]], C), "positive definite")
    _bad(lambda: msmpc.KalmanFilter(SYS, -QW, RV, C), "semidefinite")
    _bad(lambda: msmpc.KalmanFilter(SYS, QW, RV, [[1.0, 0.0, 0.0]]), r"C must have shape")
    _bad(lambda: msmpc.KalmanFilter("sys", QW, RV, C), "DiscreteSystem")
    undetectable = msmpc.DiscreteSystem([[1.1, 0.0], [0.0, 1.2]], [[1.0], [1.0]])
    _bad(lambda: msmpc.KalmanFilter(undetectable, 0.0 * QW, RV, C, steady_state=True),
         "stationary")  # fmt: skip
    kf = msmpc.KalmanFilter(SYS, QW, RV, C)
    _bad(lambda: kf.update([np.nan], [0.0]), "NaN")
    _bad(lambda: kf.update([0.0, 1.0], [0.0]), r"y must have shape \(1,\)")
    _bad(lambda: disturbance_model(msmpc.DiscreteSystem(np.eye(2), np.eye(2)), C, kind="input"),
         "not detectable")  # fmt: skip
    _bad(lambda: disturbance_model(SYS, C, Bd=np.ones((3, 1)), Cd=[[0.0]]), r"Bd must have")
    _bad(lambda: steady_state_target(disturbance_model(SYS, C), [1.0], [1.0, 2.0]), "d must have")
    _bad(lambda: msmpc.LinearMeasurement(C, D=[[1.0], [2.0]]), "D must have shape")
    _bad(lambda: msmpc.LinearMeasurement(C, D=[[1.0]])([0.0, 0.0], [1.0, 2.0]), "takes u")
    _bad(lambda: msmpc.closed_loop(SYS, msmpc.MPC(msmpc.MultiStageProblem([SYS], 3)), [0, 0], 2,
                                   measurement=lambda x: x), "without an estimator")  # fmt: skip
    _bad(lambda: msmpc.closed_loop(SYS, msmpc.MPC(msmpc.MultiStageProblem([SYS], 3)), [0, 0], 2,
                                   estimator=object()), "correct")  # fmt: skip


def test_nonlinear_page_code_runs(tmp_path, monkeypatch):
    import re
    import runpy
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "nonlinear.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", page, flags=re.S)
    assert len(blocks) == 7
    monkeypatch.chdir(tmp_path)
    script = tmp_path / "page.py"
    script.write_text("\n".join(blocks))
    env = runpy.run_path(str(script), run_name="__main__")
    assert abs(env["run"].x[-1, 0] - 0.5) < 1e-6  # offset-free
    assert np.abs(env["result"].x[-1]).max() < 0.05  # successive linearisation settles
    assert all(r.converged for r in env["sqp"].sqp_records)  # every SQP step converged
    assert np.abs(env["loop"].x_estimate[:, 1]).max() <= 0.5 + 1e-9  # the MHE's bound


def test_estimated_closed_loop_round_trips(tmp_path):
    kf = msmpc.KalmanFilter(SYS, QW, RV, C)
    mpc = msmpc.MPC(msmpc.MultiStageProblem([SYS], 5, stage_cost=msmpc.QuadraticCost(Q=np.eye(2))))
    res = msmpc.closed_loop(SYS, mpc, [1.0, 0.0], 4, estimator=kf)
    back = msmpc.load(res.save(tmp_path / "loop.npz"))
    np.testing.assert_array_equal(back.x_estimate, res.x_estimate)
    np.testing.assert_array_equal(back.y, res.y)
