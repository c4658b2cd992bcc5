"""Equilibration: a problem in other units is solved to the same plan, in physical units."""

import numpy as np
import pytest
from conftest import random_problem
from rescale import rescaled

import msmpc
from msmpc.qp import equilibration as eq
from msmpc.qp.certificate import CERTIFICATE_TOL, farkas_residual
from msmpc.solvers.certified import solve_qp

BACKENDS = ["piqp", "clarabel", "highs"]


def step(problem, x0):
    qp = msmpc.qp.assemble(problem)
    return msmpc.qp.step_qp(qp, msmpc.qp.step_data(problem, x0))


def rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


@pytest.fixture(scope="module")
def base():
    problem, x0 = random_problem(1, robust_horizon=2)
    return problem, x0, {s: msmpc.solve(problem, x0, solver=s) for s in BACKENDS}


@pytest.mark.parametrize("solver", BACKENDS)
@pytest.mark.parametrize("what", ["sx", "su", "sc"])
@pytest.mark.parametrize("k", [-8, -4, 4, 8])
def test_units_round_trip(base, solver, what, k):
    problem, x0, plans = base
    scale = {what: 10.0**k}
    scaled, y0 = rescaled(problem, x0, **scale)
    plan = msmpc.solve(scaled, y0, solver=solver)
    assert plan.status == "optimal"
    su, sx, sc = scale.get("su", 1.0), scale.get("sx", 1.0), scale.get("sc", 1.0)
    assert rel(plan.u / su, plans[solver].u) < 1e-6
    assert rel(plan.x / sx, plans[solver].x) < 1e-6
    assert plan.objective == pytest.approx(sc * plans[solver].objective, rel=1e-6)
    # multipliers in physical units: the KKT conditions of the scaled problem as stated hold
    assert plan.is_optimal(1e-6)


def test_cost_scaling_scales_the_multipliers_exactly(base):
    problem, x0, _ = base
    scaled, y0 = rescaled(problem, x0, sc=1e-6)
    qp, qp_s = step(problem, x0), step(scaled, y0)
    sol, sol_s = solve_qp(qp, qp.b), solve_qp(qp_s, qp_s.b)
    size = np.abs(sol.y).max()
    assert np.abs(sol_s.y * 1e6 - sol.y).max() < 1e-5 * size
    assert np.abs(sol_s.mu * 1e6 - sol.mu).max() < 1e-5 * size


def test_scaling_is_exact_in_floating_point():
    problem, x0 = random_problem(2, robust_horizon=1)
    scaled, y0 = rescaled(problem, x0, sx=1e6)
    qp = step(scaled, y0)
    factors = eq.equilibrate(qp)
    for arr in (factors.d, factors.e, factors.f, np.array([factors.cost])):
        mantissa, _ = np.frexp(arr)
        assert np.all(mantissa == 0.5)  # powers of two
    sigma = factors.magnitude(qp, qp.b)
    scaled_qp, scaled_b = factors.scale(qp, qp.b, sigma)
    np.testing.assert_array_equal(scaled_b * sigma / factors.e, qp.b)
    np.testing.assert_array_equal(scaled_qp.lb * factors.d * sigma, qp.lb)


def test_an_equilibration_is_computed_once_per_set_of_matrices():
    # a fallback chain equilibrates one QP for several solves: the second call returns the
    # first's factors, which are those of a fresh computation; other matrices, other ones
    problem, x0 = random_problem(3, robust_horizon=1)
    qp = step(problem, x0)
    first = eq.equilibrate(qp)
    assert eq.equilibrate(qp) is first
    fresh = eq._equilibrated(qp, eq.RUIZ_ITERATIONS, None)
    for a, b in [(first.d, fresh.d), (first.e, fresh.e), (first.f, fresh.f),
                 (first.P.data, fresh.P.data), (first.A.data, fresh.A.data)]:  # fmt: skip
        np.testing.assert_array_equal(a, b)
    assert first.cost == fresh.cost
    other = step(rescaled(problem, x0, sx=1e6)[0], x0)
    assert eq.equilibrate(other) is not first
    assert eq.equilibrate(qp, iterations=eq.RUIZ_ITERATIONS + 1) is not first
    assert eq.equilibrate(qp, like=first) is not first  # a start is a computation of its own


def test_a_state_component_shares_one_factor_across_stages_and_scenarios():
    problem, x0 = random_problem(3, n_scenarios=3, robust_horizon=1)
    scaled, y0 = rescaled(problem, x0, sx=1e5)
    qp = step(scaled, y0)
    factors = eq.equilibrate(qp)
    d_x = factors.d[qp.index.x]  # (S, N+1, nx)
    assert np.all(d_x == d_x[:1, :1, :])


def test_well_scaled_problems_reach_piqp_unchanged(sasa_problem):
    assert eq.is_well_scaled(step(sasa_problem(horizon=40), [0.0, 0.0]))
    problem, x0 = random_problem(0)
    assert eq.is_well_scaled(step(problem, x0))
    for scale in ({"sx": 1e6}, {"su": 1e-6}, {"sc": 1e-6}):
        assert not eq.is_well_scaled(step(*rescaled(problem, x0, **scale)))


@pytest.mark.parametrize("solver", ["piqp", "clarabel", "highs"])
def test_tiny_input_gain_is_not_called_infeasible(solver):
    plant = msmpc.DiscreteSystem(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [1e-12]]))
    problem = msmpc.MultiStageProblem(
        systems=[plant],
        horizon=30,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=np.eye(1) * 1e-24),
        u_min=-1e12,
        u_max=1e12,
        x_min=-10.0,
        x_max=10.0,
    )
    plan = msmpc.solve(problem, [1.0, 0.0], solver=solver)
    assert plan.status == "optimal" and plan.is_optimal(1e-6)
    assert np.abs(plan.u).max() <= 1e12


@pytest.mark.parametrize("solver", ["piqp", "clarabel"])
def test_exploding_states_are_not_called_infeasible(solver):
    plant = msmpc.DiscreteSystem(1.5 * np.eye(2), np.array([[1.0], [0.5]]))
    problem = msmpc.MultiStageProblem(
        systems=[plant],
        horizon=100,
        stage_cost=msmpc.QuadraticCost(Q=1e-30 * np.eye(2), R=np.eye(1)),
        u_min=-1.0,
        u_max=1.0,
    )
    assert eq.state_growth(step(problem, [1.0, 1.0])) == pytest.approx(100 * np.log2(1.5), 0.01)
    plan = msmpc.solve(problem, [1.0, 1.0], solver=solver, raise_on_failure=False)
    assert plan.status in ("optimal", "failed")
    if plan.status == "failed":
        assert "grow by 2^" in plan.solver_status
        with pytest.raises(msmpc.SolverError) as err:
            msmpc.solve(problem, [1.0, 1.0], solver=solver)
        assert not isinstance(err.value, msmpc.InfeasibleError)


def test_infeasible_problems_stay_infeasible_with_a_confirmed_certificate():
    plant = msmpc.DiscreteSystem(np.eye(2), np.array([[1.0], [0.0]]))
    problem = msmpc.MultiStageProblem(
        systems=[plant],
        horizon=5,
        u_min=-0.1,
        u_max=0.1,
        terminal_x_min=[5.0, -1.0],
        terminal_x_max=[6.0, 1.0],
    )
    qp = step(problem, [0.0, 0.0])
    for solver in ("piqp", "clarabel"):
        sol = solve_qp(qp, qp.b, solver=solver)
        assert sol.status == "infeasible"
    residual, margin = farkas_residual(qp, qp.b, solve_qp(qp, qp.b))
    assert residual <= CERTIFICATE_TOL and margin > 0


def test_bounds_met_within_tolerance_are_met_exactly():
    problem, x0 = random_problem(4, robust_horizon=1)
    scaled, y0 = rescaled(problem, x0, su=1e8)
    plan = msmpc.solve(scaled, y0, solver="clarabel")
    lo, up = scaled.input_bounds
    assert np.all(plan.u >= lo[None]) and np.all(plan.u <= up[None])
    assert np.isclose(np.abs(plan.u).max(), 1e8, rtol=1e-9)  # some input at its bound


def test_equilibrate_false_hands_the_qp_over_unchanged():
    problem, x0 = random_problem(5)
    scaled, y0 = rescaled(problem, x0, sc=1e-8)
    qp = step(scaled, y0)
    raw = solve_qp(qp, qp.b, equilibrate=False)
    fixed = solve_qp(qp, qp.b)
    reference = msmpc.solve(problem, x0).u
    u_raw, u_fixed = raw.z[qp.index.u], fixed.z[qp.index.u]
    assert rel(u_fixed, reference) < 1e-6 < rel(u_raw, reference)  # the 6 % error


@pytest.mark.parametrize("mode", ["receding", "shrinking"])
def test_mpc_in_other_units_applies_the_same_inputs(mode):
    problem, x0 = random_problem(6, robust_horizon=1)
    plant = problem.systems[0]
    base = msmpc.closed_loop(plant, msmpc.MPC(problem, mode=mode), x0, 5)
    scaled, y0 = rescaled(problem, x0, sx=1e6, su=1e-4)
    ctrl = msmpc.MPC(scaled, mode=mode)
    loop = msmpc.closed_loop(scaled.systems[0], ctrl, y0, 5)
    assert ctrl._steps.well_scaled == {False: False}  # checked once, and scaled
    np.testing.assert_allclose(loop.u / 1e-4, base.u, atol=1e-6 * np.abs(base.u).max())
    np.testing.assert_allclose(loop.x / 1e6, base.x, atol=1e-6 * np.abs(base.x).max())


def test_bad_arguments_raise_clear_errors():
    problem, x0 = random_problem(7)
    qp = step(problem, x0)
    for fn in (eq.equilibrate, eq.is_well_scaled, eq.state_growth):
        with pytest.raises(msmpc.ValidationError, match="TreeQP"):
            fn(qp.P)
    with pytest.raises(msmpc.ValidationError, match="iterations"):
        eq.equilibrate(qp, iterations=0)
    with pytest.raises(msmpc.ValidationError, match="like"):
        eq.equilibrate(qp, like="previous")
    with pytest.raises(msmpc.ValidationError, match="equilibrate"):
        solve_qp(qp, qp.b, equilibrate="yes")
