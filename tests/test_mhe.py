"""Moving horizon estimation: the Kalman filter, batch least squares, an independent QP."""

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

import msmpc

A = np.array([[1.0, 0.1], [-0.2, 0.95]])
B = np.array([[0.0], [0.1]])
SYSTEM = msmpc.DiscreteSystem(A, B, c=[0.01, 0.0])
C = np.array([[1.0, 0.0]])
D = np.array([[0.3]])
Q_W = np.diag([1e-3, 2e-3])
R_V = np.array([[0.05]])
X0, P0 = np.array([0.5, 0.0]), 0.3 * np.eye(2)


def data(steps: int, seed: int = 0):
    """Inputs, measurements (with D u) and true states of a noisy run."""
    rng = np.random.default_rng(seed)
    x, us, ys, xs = np.array([1.0, 0.0]), [], [], []
    for k in range(steps):
        u = np.array([np.sin(0.7 * k)])
        xs.append(x)
        ys.append(C @ x + D @ u + rng.normal(0.0, 0.2, 1))
        us.append(u)
        x = SYSTEM.step(x, u) + rng.normal(0.0, 0.03, 2)
    return np.array(us), np.array(ys), np.array(xs)


def run(estimator, us, ys):
    """``correct(y_k, u_k)`` then ``predict(u_k)``: every estimate."""
    out = []
    for u, y in zip(us, ys, strict=True):
        out.append(estimator.correct(y, u))
        estimator.predict(u)
    return np.array(out)


@pytest.mark.parametrize("Q_w", [Q_W, np.diag([0.0, 2e-3])])  # definite, and singular
def test_without_bounds_and_with_the_filter_arrival_cost_it_is_the_kalman_filter(Q_w):
    us, ys, _ = data(30)
    kf = msmpc.KalmanFilter(SYSTEM, Q_w, R_V, C, D, x0=X0, P0=P0)
    mhe = msmpc.MovingHorizonEstimator(SYSTEM, 6, C, R_V, D, Q_w=Q_w, x0=X0, P0=P0)
    np.testing.assert_allclose(run(mhe, us, ys), run(kf, us, ys), atol=1e-9)
    assert [r.window for r in mhe.records][:8] == [0, 1, 2, 3, 4, 5, 6, 6]


def batch_least_squares(us, ys, T):
    """Full information from x_0: min over (x_0, w) of the weighted sum, written out."""
    n_w = 2 * T
    rows, rhs = [], []
    Li = np.linalg.inv(np.linalg.cholesky(P0))
    rows.append(np.hstack([Li, np.zeros((2, n_w))]))
    rhs.append(Li @ X0)
    Lq = np.linalg.inv(np.linalg.cholesky(Q_W))
    for k in range(T):
        block = np.zeros((2, 2 + n_w))
        block[:, 2 + 2 * k : 4 + 2 * k] = Lq
        rows.append(block)
        rhs.append(np.zeros(2))
    # x_k = A^k x_0 + sum A^(k-1-j) (B u_j + c + w_j)
    Rw = 1.0 / np.sqrt(R_V[0, 0])
    for k in range(T + 1):
        Mx = np.zeros((2, 2 + n_w))
        Mx[:, :2] = np.linalg.matrix_power(A, k)
        known = np.zeros(2)
        for j in range(k):
            Ak = np.linalg.matrix_power(A, k - 1 - j)
            Mx[:, 2 + 2 * j : 4 + 2 * j] = Ak
            known += Ak @ (B @ us[j] + SYSTEM.c)
        rows.append(Rw * (C @ Mx))
        rhs.append(Rw * (ys[k] - D @ us[k] - C @ known))
    v = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    x = np.linalg.matrix_power(A, T) @ v[:2]
    for j in range(T):
        x = x + np.linalg.matrix_power(A, T - 1 - j) @ (
            B @ us[j] + SYSTEM.c + v[2 + 2 * j : 4 + 2 * j]
        )
    return x


def test_while_the_window_holds_everything_it_is_the_batch_least_squares_estimate():
    us, ys, _ = data(8)
    mhe = msmpc.MovingHorizonEstimator(SYSTEM, 10, C, R_V, D, Q_w=Q_W, x0=X0, P0=P0)
    estimates = run(mhe, us, ys)
    for T in range(8):
        np.testing.assert_allclose(estimates[T], batch_least_squares(us, ys, T), atol=1e-10)


def independent_qp(mhe, us, ys, T, x_max):
    """The window problem in the original variables (states and noises, dynamics as
    equalities), solved by Clarabel: the filter's arrival prior at s is recomputed too."""
    N = mhe.horizon
    s = max(0, T - N)
    kf = msmpc.KalmanFilter(SYSTEM, Q_W, R_V, C, D, x0=X0, P0=P0)
    for k in range(s):  # the prior at s: the filter run to s
        kf.correct(ys[k], us[k])
        kf.predict(us[k])
    xbar, Pbar = kf.x_prior, kf.P_prior
    M, nx = T - s, 2
    n = nx * (M + 1) + nx * M  # x_s..x_T, w_s..w_{T-1}
    Pi, Qi, Ri = np.linalg.inv(Pbar), np.linalg.inv(Q_W), np.linalg.inv(R_V)
    H, f = np.zeros((n, n)), np.zeros(n)
    H[:nx, :nx] += Pi
    f[:nx] -= Pi @ xbar
    for j in range(M):
        w = slice(nx * (M + 1) + nx * j, nx * (M + 1) + nx * (j + 1))
        H[w, w] += Qi
    for j in range(M + 1):
        xk = slice(nx * j, nx * (j + 1))
        H[xk, xk] += C.T @ Ri @ C
        f[xk] -= C.T @ Ri @ (ys[s + j] - D @ us[s + j])
    Aeq, beq = np.zeros((nx * M, n)), np.zeros(nx * M)
    for j in range(M):
        r = slice(nx * j, nx * (j + 1))
        Aeq[r, nx * (j + 1) : nx * (j + 2)] = np.eye(nx)
        Aeq[r, nx * j : nx * (j + 1)] = -A
        Aeq[r, nx * (M + 1) + nx * j : nx * (M + 1) + nx * (j + 1)] = -np.eye(nx)
        beq[r] = B @ us[s + j] + SYSTEM.c
    ub = np.full(n, np.inf)
    for j in range(M + 1):
        ub[nx * j : nx * (j + 1)] = x_max
    z = qpsolvers.solve_qp(sp.csc_matrix(H), f, A=sp.csc_matrix(Aeq), b=beq, lb=np.full(n, -np.inf), ub=ub, solver="clarabel",
                           tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)  # fmt: skip
    return z[nx * M : nx * (M + 1)]


def test_with_active_bounds_it_equals_an_independent_qp():
    us, ys, _ = data(16, seed=3)
    x_max = np.array([0.8, 0.35])  # below what the data suggest: active at many steps
    mhe = msmpc.MovingHorizonEstimator(SYSTEM, 5, C, R_V, D, Q_w=Q_W, x0=X0, P0=P0,
                                       x_max=x_max)  # fmt: skip
    estimates = run(mhe, us, ys)
    assert sum(r.active > 0 for r in mhe.records) >= 5
    assert np.all(estimates <= x_max + 1e-9)
    for T in (2, 7, 15):
        np.testing.assert_allclose(estimates[T], independent_qp(mhe, us, ys, T, x_max),
                                   atol=1e-7)  # fmt: skip


def test_an_unknown_parameter_is_estimated_and_its_bound_holds():
    def f(x, u, p):
        return np.array([p[0] * x[0] + 0.2 * np.sin(x[1]), 0.9 * x[1] + u[0]])

    model = msmpc.NonlinearSystem(f, 2, 1, 1, dt=0.1)
    rng = np.random.default_rng(1)
    x, us, ys = np.array([1.0, 0.0]), [], []
    for k in range(25):  # noise-free data of a = 0.8
        u = np.array([np.cos(0.5 * k)])
        us.append(u)
        ys.append(x.copy())
        x = f(x, u, [0.8])
    del rng
    options = dict(R_v=1e-4 * np.eye(2), p=[0.5], estimate=[0], x0=[1.0, 0.0], P_p=[1.0],
                   iterations=20, tol=1e-12)  # fmt: skip
    mhe = msmpc.MovingHorizonEstimator(model, 8, np.eye(2), **options)
    run(mhe, us, ys)
    assert mhe.theta_estimate[0] == pytest.approx(0.8, abs=1e-6)
    assert mhe.records[-1].converged
    capped = msmpc.MovingHorizonEstimator(model, 8, np.eye(2), p_max=[0.7], **options)
    run(capped, us, ys)
    assert capped.theta_estimate[0] == pytest.approx(0.7, abs=1e-9)
    assert capped.records[-1].active >= 1


def test_it_drops_into_closed_loop_where_a_kalman_filter_does():
    problem = msmpc.MultiStageProblem(
        systems=[SYSTEM], horizon=10, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        u_min=-1.0, u_max=1.0,
    )  # fmt: skip
    measurement = msmpc.LinearMeasurement(C, D, noise=[0.2], seed=4)
    loops = {}
    for name, est in {
        "kf": msmpc.KalmanFilter(SYSTEM, Q_W, R_V, C, D, x0=X0, P0=P0),
        "mhe": msmpc.MovingHorizonEstimator(SYSTEM, 4, C, R_V, D, Q_w=Q_W, x0=X0, P0=P0),
    }.items():
        loops[name] = msmpc.closed_loop(SYSTEM, msmpc.MPC(problem), [1.0, 0.0], 15,
                                        estimator=est, measurement=measurement)  # fmt: skip
    np.testing.assert_allclose(loops["mhe"].x, loops["kf"].x, atol=1e-9)
    np.testing.assert_allclose(loops["mhe"].u, loops["kf"].u, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        (dict(horizon=0), msmpc.ValidationError, "horizon"),
        (dict(arrival="smoothing"), msmpc.ValidationError, "arrival"),
        (dict(R_v=[[0.0]]), msmpc.ValidationError, "positive definite"),
        (dict(x_max=[1.0, 2.0, 3.0]), msmpc.ShapeError, "x_max"),
        (dict(Q_w=None, w_max=1.0), msmpc.ValidationError, "give Q_w"),
        (dict(estimate=[0]), msmpc.ValidationError, "NonlinearSystem only"),
        (dict(tol=2.0), msmpc.ValidationError, "tol"),
        (dict(smoothing=True), msmpc.UnknownOptionError, "smoothing"),
    ],
)
def test_bad_options_are_named(kwargs, error, message):
    options = dict(model=SYSTEM, horizon=5, C=C, R_v=R_V, Q_w=Q_W)
    options.update(kwargs)
    with pytest.raises(error, match=message):
        msmpc.MovingHorizonEstimator(**options)


def test_the_protocol_order_is_checked():
    mhe = msmpc.MovingHorizonEstimator(SYSTEM, 5, C, R_V, Q_w=Q_W)
    mhe.correct([0.1])
    with pytest.raises(msmpc.ValidationError, match="predict"):
        mhe.correct([0.2])
    with pytest.raises(msmpc.ShapeError, match="y must have shape"):
        msmpc.MovingHorizonEstimator(SYSTEM, 5, C, R_V).correct([0.1, 0.2])


def test_do_mpcs_mhe_example_gives_the_same_estimates():
    """do-mpc's rotating masses MHE (Θ1 estimated, measured inputs, its weights and bounds)."""
    pytest.importorskip("do_mpc")
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import mhe_vs_dompc as peer

    steps = 16
    x_ms, theta_ms, _, mhe = peer.run_msmpc(steps)
    x_dm, theta_dm, _ = peer.run_dompc(steps, ipopt_tol=1e-12)
    np.testing.assert_allclose(x_ms, x_dm, atol=1e-7)
    np.testing.assert_allclose(theta_ms, theta_dm, rtol=1e-6)
    assert all(r.converged for r in mhe.records[peer.HORIZON :])
    assert abs(theta_ms[-1] - peer.THETA_TRUE) < 0.1 * peer.THETA_TRUE  # and it is estimated


def test_offset_free_mpc_with_a_moving_horizon_estimate():
    """Without bounds: the time-varying filter's closed loop; with d_max: the bound holds."""
    base = [msmpc.LinearSystem([[0.0, 1.0], [-1.0, -0.5]], [[0.0], [k]]).discretize(0.2)
            for k in (0.8, 1.2)]  # fmt: skip
    problem = msmpc.MultiStageProblem(
        base, 15, robust_horizon=1, u_min=-3, u_max=3,
        stage_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0]), R=[[0.1]]),
    )  # fmt: skip
    plant = msmpc.LinearSystem([[0.0, 1.0], [-1.0, -0.5]], [[0.0], [1.05]],
                               E=[[0.0], [1.0]]).discretize(0.2)  # fmt: skip
    w = np.full((60, 1), 0.3)
    loops = {}
    for name, options in {"kf": dict(steady_state=False), "mhe": dict(mhe_horizon=6),
                          "capped": dict(mhe_horizon=6, d_max=0.1)}.items():  # fmt: skip
        ctrl = msmpc.OffsetFreeMPC(problem, [[1.0, 0.0]], [0.5], **options)
        loops[name] = (ctrl, msmpc.closed_loop(plant, ctrl, [0.0, 0.0], 60,
                                               estimator=ctrl.estimator, disturbance=w))  # fmt: skip
    np.testing.assert_allclose(loops["mhe"][1].x, loops["kf"][1].x, atol=1e-8)
    assert abs(loops["mhe"][1].x[-1, 0] - 0.5) < 1e-3  # offset-free
    capped = loops["capped"][0].estimator
    assert capped.x_estimate[2] <= 0.1 + 1e-9 and capped.records[-1].active >= 1
    with pytest.raises(msmpc.ValidationError, match="give mhe_horizon"):
        msmpc.OffsetFreeMPC(problem, [[1.0, 0.0]], [0.5], d_max=0.1)
