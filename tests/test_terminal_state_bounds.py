"""``terminal_state_bounds=False``: x_min/x_max bound x_1..x_{N-1} only (do-mpc's default)."""

import numpy as np
import pytest

import msmpc

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
N = 6
X0 = np.array([1.0, 0.0])
X_MAX = np.array([2.0, 2.0])


def problem(**kwargs) -> msmpc.MultiStageProblem:
    """A 2-scenario double integrator whose x_N bound binds: x_N,1 >= 0.95 against the cost."""
    options = dict(
        systems=[msmpc.DiscreteSystem(A, g * B) for g in (0.8, 1.2)],
        horizon=N,
        robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=10 * np.eye(2)),
        u_min=-1.0,
        u_max=1.0,
        x_min=[0.95, -2.0],
        x_max=X_MAX,
    )
    options.update(kwargs)
    return msmpc.MultiStageProblem(**options)


def per_stage_free_last(lo, up):
    """The same bounds written out per stage 1..N with an infinite last row."""
    lo_rows, up_rows = np.tile(lo, (N, 1)), np.tile(up, (N, 1))
    lo_rows[-1], up_rows[-1] = -np.inf, np.inf
    return lo_rows, up_rows


@pytest.mark.parametrize("solver", ["piqp", "tree", "auto"])
def test_switch_equals_per_stage_bounds_with_an_infinite_last_row(solver):
    free = msmpc.solve(problem(terminal_state_bounds=False), X0, solver=solver)
    lo, up = per_stage_free_last(np.array([0.95, -2.0]), X_MAX)
    written = msmpc.solve(problem(x_min=lo, x_max=up), X0, solver=solver)
    bounded = msmpc.solve(problem(), X0, solver=solver)
    assert free.is_optimal() and written.is_optimal() and bounded.is_optimal()
    np.testing.assert_allclose(free.u, written.u, atol=1e-7)
    np.testing.assert_allclose(free.x, written.x, atol=1e-7)
    # the bound was binding at x_N: freeing it lowers the optimum and x_N leaves the bound
    assert free.objective < bounded.objective - 1e-3
    assert free.x[:, -1, 0].max() < 0.95 - 1e-3 and bounded.x[:, -1, 0].min() >= 0.95 - 1e-7
    assert free.x[:, 1:-1, 0].min() >= 0.95 - 1e-7


def test_terminal_bounds_still_bound_x_N_and_the_switch_survives_shrink():
    prob = problem(terminal_state_bounds=False, terminal_x_min=[0.945, -2.0])
    plan = msmpc.solve(prob, X0)
    assert plan.is_optimal() and abs(plan.x[:, -1, 0].min() - 0.945) < 1e-6  # binds
    x_lo, x_up = prob.state_bounds
    assert np.all(np.isinf(x_lo[:, -1])) and np.all(np.isinf(x_up[:, -1]))
    assert np.all(x_lo[:, :-1, 0] == 0.95)
    tail = prob.shrink(2)
    assert tail.terminal_state_bounds is False
    assert np.all(np.isinf(tail.state_bounds[0][:, -1])) and tail.state_bounds[0][0, 0, 0] == 0.95


@pytest.mark.parametrize("bad", [0, "no", None, np.array([True])])
def test_the_switch_must_be_a_bool(bad):
    with pytest.raises(msmpc.ValidationError, match="terminal_state_bounds must be True or False"):
        problem(terminal_state_bounds=bad)
