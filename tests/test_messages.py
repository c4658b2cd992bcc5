"""Where a new user stumbled (issue 27): each message names the argument and what to do."""

import numpy as np
import pytest

import msmpc

SYS = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]])
DSYS = SYS.discretize(0.1)


def problem(**kw):
    opts = dict(horizon=5, u_min=-1, u_max=1,
                stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[1.0]]))  # fmt: skip
    opts.update(kw)
    return msmpc.MultiStageProblem([DSYS], **opts)


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda: problem(u_mn=-1),
            r"MultiStageProblem\(\) got an unknown keyword 'u_mn'; "
            r"did you mean 'u_min'",
        ),
        (lambda: msmpc.MPC(problem(), solvr="piqp"), r"did you mean 'solver'\?"),
        (lambda: msmpc.solve(problem(), [0.5, 0.0], solvr="piqp"), r"solve\(\) .* 'solver'"),
        (lambda: msmpc.QuadraticCost(Q=np.eye(2), RR=1.0), r"did you mean 'R'\?"),
        (
            lambda: msmpc.closed_loop(DSYS, msmpc.MPC(problem()), [0.5, 0.0], step=3),
            r"did you mean 'steps'\?",
        ),
        (lambda: msmpc.LinearSystem(A=[[0.0]], b=[[1.0]]), r"did you mean 'B'\?"),
        (lambda: msmpc.ScenarioTree(n_scenario=2), r"ScenarioTree\(\) got an unknown keyword"),
    ],
)
def test_a_misspelt_keyword_names_the_closest_ones(call, match):
    with pytest.raises(msmpc.UnknownOptionError, match=match) as info:
        call()
    assert isinstance(info.value, TypeError)  # still a TypeError, as Python's own
    assert "its keywords:" in str(info.value)


def test_a_misspelt_keyword_keeps_working_signatures_and_pickling():
    import inspect
    import pickle

    assert "u_min" in inspect.signature(msmpc.MultiStageProblem).parameters
    assert pickle.loads(pickle.dumps(msmpc.solve)) is msmpc.solve
    assert pickle.loads(pickle.dumps(problem())).horizon == 5


def test_empty_bounds_say_where():
    u_min = np.array([[-1.0], [-1.0], [2.0], [-1.0], [-1.0]])
    with pytest.raises(
        msmpc.ValidationError,
        match=r"u_min > u_max at stage 2, component 0 "
        r"\(2 > 1\).*1 entries like it",
    ):
        problem(u_min=u_min)


def test_an_infeasible_open_loop_suggests_what_solve_has():
    tight = problem(x_min=[1.0, -1.0], x_max=[2.0, 1.0])
    with pytest.raises(msmpc.InfeasibleError) as info:
        msmpc.solve(tight, [0.0, 0.0])
    assert "soft_state=True" in str(info.value) and "on_infeasible" not in str(info.value)
    with pytest.raises(msmpc.InfeasibleError, match="on_infeasible='soften'"):
        msmpc.MPC(tight).step([0.0, 0.0])  # the controller has that option


def test_a_scalar_weight_is_the_block_of_one_input():
    cost = msmpc.QuadraticCost(Q=np.eye(2), R=0.1)
    assert cost.R.shape == (1, 1) and cost.R[0, 0] == 0.1
    plan = msmpc.solve(problem(stage_cost=cost), [0.5, 0.0])
    same = msmpc.solve(problem(stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]])),
                       [0.5, 0.0])  # fmt: skip
    np.testing.assert_array_equal(plan.u, same.u)
    with pytest.raises(msmpc.ShapeError, match=r"pass e\.g\. 2 \* np\.eye\(2\)"):
        problem(stage_cost=msmpc.QuadraticCost(Q=2.0, R=0.1))


def test_a_continuous_plant_gets_the_discretize_hint():
    with pytest.raises(msmpc.ValidationError, match=r"plant\.discretize\(dt\)"):
        msmpc.closed_loop(SYS, msmpc.MPC(problem()), [0.5, 0.0], steps=3)
    f = msmpc.NonlinearSystem(lambda x, u, p: np.array([x[1], -3 * x[0] + u[0]]), nx=2, nu=1)
    with pytest.raises(msmpc.ValidationError, match=r"msmpc\.ContinuousPlant\(plant, dt\)"):
        msmpc.closed_loop(f, msmpc.MPC(problem()), [0.5, 0.0], steps=3)
