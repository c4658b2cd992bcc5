"""Limit cases and theory: OLMC = independent solves, OLSC = one control, monotonicity,
one scenario = nominal MPC, unconstrained LQ = discrete Riccati."""

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from conftest import random_problem

import msmpc


def test_olmc_equals_independent_scenario_solves(sasa_problem):
    problem = sasa_problem(robust_horizon=None, horizon=40)
    joint = msmpc.solve(problem, x0=[0.0, 0.0], decompose=False)
    split = msmpc.solve(problem, x0=[0.0, 0.0], decompose=True)
    singles = [msmpc.solve(problem.scenario(s), x0=[0.0, 0.0]) for s in range(problem.n_scenarios)]
    expected = sum(w * p.objective for w, p in zip(problem.tree.weights, singles))
    assert joint.objective == pytest.approx(expected, rel=1e-7, abs=1e-9)
    assert split.objective == pytest.approx(expected, rel=1e-7, abs=1e-9)
    # the SASA optimum is not unique in u (LP-like cost): compare each scenario's cost
    for s, single in enumerate(singles):
        assert joint.scenario_costs[s] == pytest.approx(single.objective, rel=1e-6, abs=1e-8)
        assert split.scenario_costs[s] == pytest.approx(single.objective, rel=1e-7, abs=1e-9)
    assert split.is_optimal(1e-6) and joint.is_optimal(1e-6)


def test_olmc_strictly_convex_controls_match_independent_solves():
    prob, x0 = random_problem(7, n_scenarios=4, robust_horizon=None)
    joint = msmpc.solve(prob, x0, decompose=False)
    split = msmpc.solve(prob, x0)
    for s in range(prob.n_scenarios):
        single = msmpc.solve(prob.scenario(s), x0)
        np.testing.assert_allclose(joint.u[s], single.u[0], atol=1e-6)
        np.testing.assert_allclose(split.u[s], single.u[0], atol=1e-9)


def test_robust_horizon_zero_is_olmc(sasa_problem):
    a = msmpc.solve(sasa_problem(robust_horizon=None, horizon=30), x0=[0.0, 0.0])
    b = msmpc.solve(sasa_problem(robust_horizon=0, horizon=30), x0=[0.0, 0.0])
    assert a.objective == pytest.approx(b.objective, rel=1e-9)


def test_olsc_shares_every_control(sasa_problem):
    plan = msmpc.solve(
        sasa_problem(robust_horizon="full", horizon=30, terminal_x_max=None), x0=[0.0, 0.0]
    )
    np.testing.assert_allclose(plan.u, np.broadcast_to(plan.u[:1], plan.u.shape), atol=1e-7)
    # ... while the states still differ per scenario
    assert np.ptp(plan.x[:, -1, 0]) > 1e-3


def test_msc_shares_exactly_the_robust_horizon(sasa_problem):
    plan = msmpc.solve(sasa_problem(robust_horizon=3, horizon=30), x0=[0.0, 0.05])
    np.testing.assert_allclose(
        plan.u[:, :3], np.broadcast_to(plan.u[:1, :3], plan.u[:, :3].shape), atol=1e-7
    )
    assert np.max(np.ptp(plan.u[:, 3:, 0], axis=0)) > 1e-2  # free afterwards


@pytest.mark.parametrize("branching", ["delayed"])
def test_objective_monotone_in_robust_horizon(sasa_problem, branching):
    N = 30
    objs = []
    for r in [None, 0, 1, 2, 5, 10, 20, "full"]:
        prob = sasa_problem(robust_horizon=r, horizon=N, terminal_x_max=None)
        objs.append(msmpc.solve(prob, x0=[0.0, 0.02]).objective)
    assert all(b >= a - 1e-7 for a, b in zip(objs, objs[1:])), objs
    assert objs[-1] > objs[0] + 1e-3  # the trade-off is real on this problem


def test_monotone_random_instances():
    for seed in range(4):
        objs = []
        for r in [None, 1, 3, "full"]:
            prob, x0 = random_problem(seed, robust_horizon=r)
            objs.append(msmpc.solve(prob, x0).objective)
        assert all(b >= a - 1e-7 for a, b in zip(objs, objs[1:])), (seed, objs)


def _dense_nominal_mpc(A, B, Q, R, QN, N, x0, u_min, u_max):
    """Independent single-plant MPC: condensed QP in the controls, solved by scipy."""
    nx, nu = B.shape
    # x = Sx x0 + Su u
    Sx = np.vstack([np.linalg.matrix_power(A, k) for k in range(N + 1)])
    Su = np.zeros(((N + 1) * nx, N * nu))
    for k in range(1, N + 1):
        for j in range(k):
            Su[k * nx : (k + 1) * nx, j * nu : (j + 1) * nu] = (
                np.linalg.matrix_power(A, k - 1 - j) @ B
            )
    Qbar = scipy.linalg.block_diag(*([Q] * N + [QN]))
    Rbar = scipy.linalg.block_diag(*([R] * N))
    H = Su.T @ Qbar @ Su + Rbar
    f = Su.T @ Qbar @ Sx @ x0
    res = scipy.optimize.minimize(
        lambda u: 0.5 * u @ H @ u + f @ u,
        np.zeros(N * nu),
        jac=lambda u: H @ u + f,
        bounds=[(u_min, u_max)] * (N * nu),
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000},
    )
    const = 0.5 * x0 @ Sx.T @ Qbar @ Sx @ x0
    return res.x.reshape(N, nu), res.fun + const


def test_one_scenario_tree_is_nominal_mpc():
    sys = msmpc.LinearSystem(A=[[0, 1], [-2.0, -0.3]], B=[[0], [1.0]]).discretize(0.1)
    Q, R, N = np.diag([10.0, 1.0]), np.array([[0.5]]), 25
    x0 = np.array([1.0, -0.5])
    for r in [None, 1, "full"]:
        prob = msmpc.MultiStageProblem(
            systems=[sys],
            horizon=N,
            robust_horizon=r,
            stage_cost=msmpc.QuadraticCost(Q=Q, R=R),
            terminal_cost=msmpc.QuadraticCost(Q=Q),
            u_min=-1.0,
            u_max=1.0,
        )
        plan = msmpc.solve(prob, x0)
        u_ref, obj_ref = _dense_nominal_mpc(sys.A, sys.B, Q, R, Q, N, x0, -1.0, 1.0)
        np.testing.assert_allclose(plan.u[0], u_ref, atol=1e-5)
        assert plan.objective == pytest.approx(obj_ref, rel=1e-8)


def test_unconstrained_lq_matches_riccati():
    sys = msmpc.LinearSystem(
        A=[[0, 1, 0], [0, 0, 1], [-1.0, -2.0, -0.5]], B=[[0, 0], [1, 0], [0, 1.0]]
    ).discretize(0.05)
    Q, R = np.diag([3.0, 1.0, 0.5]), np.diag([0.2, 0.4])
    P_inf = scipy.linalg.solve_discrete_are(sys.A, sys.B, Q, R)
    K = np.linalg.solve(R + sys.B.T @ P_inf @ sys.B, sys.B.T @ P_inf @ sys.A)
    x0 = np.array([1.0, -2.0, 0.5])
    prob = msmpc.MultiStageProblem(
        systems=[sys, sys],
        horizon=15,
        robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=R),
        terminal_cost=msmpc.QuadraticCost(Q=P_inf),
    )
    plan = msmpc.solve(prob, x0)
    # terminal weight P_inf makes the finite horizon exact: u_k = -K x_k and J = ½ x0ᵀ P x0
    np.testing.assert_allclose(plan.u[0, 0], -K @ x0, atol=1e-7)
    np.testing.assert_allclose(plan.u[1, 5], -K @ plan.x[1, 5], atol=1e-7)
    assert plan.objective == pytest.approx(0.5 * x0 @ P_inf @ x0, rel=1e-8)


def test_plan_certificates(sasa_problem):
    plan = msmpc.solve(sasa_problem(robust_horizon=1, horizon=50), x0=[0.0, 0.0])
    assert plan.is_optimal(1e-6)
    assert plan.primal_residual < 1e-8 and plan.dual_residual < 1e-6 and plan.complementarity < 1e-6
    # scenario costs combine to the objective
    assert plan.objective == pytest.approx(plan.weights @ plan.scenario_costs, rel=1e-9)
    # every terminal bound holds
    v = msmpc.Box(lower=[2.4, 0.55], upper=[3.6, 1.45]).vertices()
    assert np.all(plan.x[:, -1, 0] <= 1.0 / v[:, 0] + 1e-8)


def test_worst_case_objective_epigraph():
    prob, x0 = random_problem(
        3,
        stage_cost=msmpc.QuadraticCost(q=[1.0, -0.5, 0.2]),
        terminal_cost=msmpc.QuadraticCost(q=[0.3, 0.3, -1.0]),
        objective="worst",
    )
    plan = msmpc.solve(prob, x0)
    assert plan.objective == pytest.approx(plan.scenario_costs.max(), rel=1e-7, abs=1e-7)
    expected = msmpc.solve(prob.with_options(objective="expected"), x0)
    assert plan.objective >= expected.objective - 1e-7  # max >= mean
    # OLMC worst case = worst of the independent optima
    olmc = prob.with_options(robust_horizon=None)
    singles = [msmpc.solve(olmc.scenario(s), x0).objective for s in range(olmc.n_scenarios)]
    assert msmpc.solve(olmc, x0).objective == pytest.approx(max(singles), rel=1e-7, abs=1e-7)


def test_trapezoidal_controls_on_grid_points():
    sys = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(
        0.01, method="trapezoidal"
    )
    prob = msmpc.MultiStageProblem(
        systems=[sys],
        horizon=100,
        terminal_cost=msmpc.QuadraticCost(q=[-1.0, 0.0]),
        u_min=-1,
        u_max=1,
        terminal_x_min=[-np.inf, 0.0],
        terminal_x_max=[1 / 3.0, 0.0],
    )
    plan = msmpc.solve(prob, [0.0, 0.0])
    assert plan.u.shape == (1, 101, 1)
    # TR defects hold exactly
    h = 0.01
    A, B = np.array([[0, 1], [-3.0, 0]]), np.array([[0], [1.0]])
    x, u = plan.x[0], plan.u[0]
    d = x[1:] - x[:-1] - h / 2 * (x[:-1] @ A.T + u[:-1] @ B.T + x[1:] @ A.T + u[1:] @ B.T)
    assert np.max(np.abs(d)) < 1e-9
    # bang-bang optimum of the SASA problem near xi1(tf) ~ 0.3
    assert 0.25 < plan.x[0, -1, 0] <= 1 / 3.0 + 1e-9
