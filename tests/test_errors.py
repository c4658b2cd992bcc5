"""Every bad input raises the library error, with a message naming the argument."""

import numpy as np
import pytest

import msmpc

SYS = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)


def problem(**kw):
    opts = dict(systems=[SYS, SYS], horizon=5, robust_horizon=1, u_min=-1, u_max=1)
    opts.update(kw)
    return msmpc.MultiStageProblem(**opts)


CASES = [
    (
        "A not square",
        lambda: msmpc.LinearSystem(A=[[0, 1]], B=[[0]]),
        msmpc.ShapeError,
        r"A must be square.*\(1, 2\)",
    ),
    (
        "B rows",
        lambda: msmpc.LinearSystem(A=np.eye(2), B=[[0], [1], [2]]),
        msmpc.ShapeError,
        r"B must have shape \(2, nu\).*\(3, 1\)",
    ),
    (
        "NaN in A",
        lambda: msmpc.LinearSystem(A=[[np.nan, 0], [0, 1]], B=[[0], [1]]),
        msmpc.ValidationError,
        "A contains NaN",
    ),
    (
        "inf in B",
        lambda: msmpc.DiscreteSystem(A=np.eye(2), B=[[np.inf], [1]]),
        msmpc.ValidationError,
        "B contains NaN or inf",
    ),
    (
        "dt zero",
        lambda: msmpc.LinearSystem(np.eye(2), [[0], [1]]).discretize(0.0),
        msmpc.ValidationError,
        "dt must be",
    ),
    (
        "dt negative",
        lambda: msmpc.LinearSystem(np.eye(2), [[0], [1]]).discretize(-0.1),
        msmpc.ValidationError,
        "dt must be",
    ),
    (
        "dt nan",
        lambda: msmpc.LinearSystem(np.eye(2), [[0], [1]]).discretize(np.nan),
        msmpc.ValidationError,
        "dt must be",
    ),
    (
        "bad method",
        lambda: msmpc.LinearSystem(np.eye(2), [[0], [1]]).discretize(0.1, "rk4"),
        msmpc.ValidationError,
        "method must be one of",
    ),
    (
        "empty box",
        lambda: msmpc.Box(lower=[1.0, 0.0], upper=[0.0, 1.0]),
        msmpc.ValidationError,
        r"empty Box.*dimension\(s\) \[0\]",
    ),
    (
        "box shapes",
        lambda: msmpc.Box(lower=[1.0], upper=[2.0, 3.0]),
        msmpc.ShapeError,
        "equal shape",
    ),
    (
        "box nan",
        lambda: msmpc.Box(lower=[np.nan], upper=[1.0]),
        msmpc.ValidationError,
        "lower contains NaN",
    ),
    (
        "negative std",
        lambda: msmpc.Box.from_std([0.0], [-1.0]),
        msmpc.ValidationError,
        "std must be >= 0",
    ),
    ("horizon 0", lambda: problem(horizon=0), msmpc.ValidationError, "horizon must be >= 1"),
    (
        "robust horizon > N",
        lambda: problem(robust_horizon=6),
        msmpc.ValidationError,
        r"robust_horizon must lie in \[0, horizon=5\], got 6",
    ),
    (
        "robust horizon < 0",
        lambda: problem(robust_horizon=-1),
        msmpc.ValidationError,
        "robust_horizon must lie in",
    ),
    (
        "robust horizon str",
        lambda: problem(robust_horizon="half"),
        msmpc.ValidationError,
        "robust_horizon must be None",
    ),
    (
        "robust horizon float",
        lambda: problem(robust_horizon=1.5),
        msmpc.ValidationError,
        "robust_horizon must be None",
    ),
    (
        "branching",
        lambda: problem(branching="random"),
        msmpc.ValidationError,
        "branching must be one of",
    ),
    (
        "objective",
        lambda: problem(objective="mean"),
        msmpc.ValidationError,
        "objective must be one of",
    ),
    (
        "worst with quadratic",
        lambda: problem(objective="worst", stage_cost=msmpc.QuadraticCost(Q=np.eye(2))),
        msmpc.ValidationError,
        "objective='worst' needs linear costs",
    ),
    (
        "u bounds shape",
        lambda: problem(u_min=[-1, -1]),
        msmpc.ShapeError,
        r"u_min must be a scalar or have shape \(1,\) or \(5, 1\) per stage, got \(2,\)",
    ),
    (
        "u bounds empty",
        lambda: problem(u_min=1.0, u_max=0.0),
        msmpc.ValidationError,
        "u_min > u_max",
    ),
    ("u bound nan", lambda: problem(u_max=np.nan), msmpc.ValidationError, "u_max contains NaN"),
    (
        "terminal shape",
        lambda: problem(terminal_x_max=np.ones((3, 2))),
        msmpc.ShapeError,
        r"terminal_x_max must be a scalar or have shape \(2,\) or \(2, 2\), got \(3, 2\)",
    ),
    (
        "Q shape",
        lambda: problem(stage_cost=msmpc.QuadraticCost(Q=np.eye(3))),
        msmpc.ShapeError,
        r"stage_cost.Q must have shape \(2, 2\)",
    ),
    (
        "Q indefinite",
        lambda: msmpc.QuadraticCost(Q=-np.eye(2)),
        msmpc.ValidationError,
        "positive semidefinite",
    ),
    (
        "Q asymmetric",
        lambda: msmpc.QuadraticCost(Q=[[1, 1], [0, 1]]),
        msmpc.ValidationError,
        "symmetric",
    ),
    (
        "terminal R",
        lambda: problem(terminal_cost=msmpc.QuadraticCost(R=np.eye(1))),
        msmpc.ValidationError,
        "terminal cost",
    ),
    (
        "continuous system",
        lambda: problem(systems=[msmpc.LinearSystem(np.eye(2), [[0], [1]])]),
        msmpc.ValidationError,
        r"continuous-time: call .discretize",
    ),
    ("no systems", lambda: problem(systems=[]), msmpc.ValidationError, "non-empty sequence"),
    (
        "mixed sizes",
        lambda: problem(systems=[SYS, msmpc.DiscreteSystem(np.eye(3), np.ones((3, 1)))]),
        msmpc.ShapeError,
        r"systems\[1\] has \(nx, nu\)",
    ),
    (
        "soft penalty",
        lambda: problem(soft_penalty=0.0),
        msmpc.ValidationError,
        "soft_penalty must be",
    ),
    (
        "stagewise r0",
        lambda: problem(branching="stagewise", robust_horizon=None),
        msmpc.ValidationError,
        "stagewise' needs robust_horizon >= 1",
    ),
    (
        "tree not power",
        lambda: msmpc.ScenarioTree(5, 4, 2, branching="stagewise"),
        msmpc.ValidationError,
        r"n_scenarios = b\*\*2",
    ),
    (
        "x0 shape",
        lambda: msmpc.solve(problem(), [0.0]),
        msmpc.ShapeError,
        r"x0 must have shape \(2,\) or, per scenario, \(2, 2\); got \(1,\)",
    ),
    (
        "x0 nan",
        lambda: msmpc.solve(problem(), [0.0, np.nan]),
        msmpc.ValidationError,
        "x0 contains NaN",
    ),
    (
        "unknown solver",
        lambda: msmpc.solve(problem(), [0.0, 0.0], solver="gurobi9"),
        msmpc.SolverNotFoundError,
        "solver 'gurobi9' is not available",
    ),
    (
        "unknown piqp option",
        lambda: msmpc.solve(
            problem(), [0.0, 0.0], solver="piqp", solver_options={"eps_absolute": 1e-9}
        ),
        msmpc.UnknownOptionError,
        r"PIQP has no setting\(s\) \['eps_absolute'\]",
    ),
    (
        "unknown option under auto",
        lambda: msmpc.solve(problem(), [0.0, 0.0], solver_options={"eps_absolute": 1e-9}),
        msmpc.UnknownOptionError,
        r"solver_options \['eps_absolute'\] are not settings of piqp or daqp",
    ),
    (
        "unknown kkt solver",
        lambda: msmpc.solvers.PIQPWorkspace(kkt_solver="magic"),
        msmpc.UnknownOptionError,
        "kkt_solver must be one of",
    ),
    (
        "bad decompose",
        lambda: msmpc.solve(problem(), [0.0, 0.0], decompose="yes"),
        msmpc.UnknownOptionError,
        "decompose must be",
    ),
    (
        "decompose coupled",
        lambda: msmpc.solve(problem(), [0.0, 0.0], decompose=True),
        msmpc.UnknownOptionError,
        "decompose=True needs a decoupled tree",
    ),
    (
        "unknown kwarg",
        lambda: msmpc.solve(problem(), [0.0, 0.0], tolerance=1e-3),
        TypeError,
        "tolerance",
    ),
    ("unknown problem kwarg", lambda: problem(robust_horizn=1), TypeError, "robust_horizn"),
    (
        "mpc mode",
        lambda: msmpc.MPC(problem(), mode="moving"),
        msmpc.ValidationError,
        "mode must be one of",
    ),
    (
        "mpc olmc",
        lambda: msmpc.MPC(problem(robust_horizon=None)),
        msmpc.ValidationError,
        "robust horizon must be >= 1",
    ),
    (
        "mpc on_infeasible",
        lambda: msmpc.MPC(problem(), on_infeasible="ignore"),
        msmpc.ValidationError,
        "on_infeasible must be one of",
    ),
    (
        "mpc x shape",
        lambda: msmpc.MPC(problem()).step([0.0, 0.0, 0.0]),
        msmpc.ShapeError,
        r"x must have shape \(2,\), got \(3,\)",
    ),
    (
        "steps zero",
        lambda: msmpc.closed_loop(SYS, msmpc.MPC(problem()), [0, 0], 0),
        msmpc.ValidationError,
        "steps must be >= 1",
    ),
    (
        "steps > shrinking horizon",
        lambda: msmpc.closed_loop(SYS, msmpc.MPC(problem(), mode="shrinking"), [0, 0], 6),
        msmpc.ValidationError,
        "exceeds the shrinking horizon 5",
    ),
    (
        "trapezoidal plant",
        lambda: msmpc.closed_loop(
            msmpc.LinearSystem(np.eye(2), [[0], [1]]).discretize(0.1, "trapezoidal"),
            msmpc.MPC(problem()),
            [0, 0],
            2,
        ),
        msmpc.ValidationError,
        "causal plant",
    ),
    ("weights", lambda: problem(weights=[1.0, 1.0]), msmpc.ValidationError, "sum to 1"),
    (
        "sample n",
        lambda: msmpc.Box([0.0], [1.0]).sample(0),
        msmpc.ValidationError,
        "n must be >= 1",
    ),
    (
        "contains shape",
        lambda: msmpc.Box([0.0, 0.0], [1.0, 1.0]).contains([1.0, 2.0, 3.0]),
        msmpc.ShapeError,
        r"points must have shape \(2,\)",
    ),
]


@pytest.mark.parametrize("name, call, exc, match", CASES, ids=[c[0] for c in CASES])
def test_bad_input_raises(name, call, exc, match):
    with pytest.raises(exc, match=match) as info:
        call()
    if exc is not TypeError:
        assert isinstance(info.value, msmpc.MSMPCError)


def test_error_hierarchy():
    assert issubclass(msmpc.ShapeError, msmpc.ValidationError)
    assert issubclass(msmpc.ValidationError, ValueError)
    assert issubclass(msmpc.InfeasibleError, msmpc.SolverError)
    assert issubclass(msmpc.UnknownOptionError, TypeError)
    for cls in (
        msmpc.ValidationError,
        msmpc.SolverError,
        msmpc.UnknownOptionError,
        msmpc.SolverNotFoundError,
    ):
        assert issubclass(cls, msmpc.MSMPCError)


def test_no_solver_call_with_bad_data_crashes_nothing():
    """A QP with NaN data is refused before PIQP ever sees it (PIQP may crash otherwise)."""
    qp = msmpc.qp.assemble(problem())
    b = qp.with_initial_state([0.0, 0.0])
    b[0] = np.nan
    ws = msmpc.solvers.PIQPWorkspace()
    with pytest.raises(msmpc.SolverError, match="b contains NaN"):
        ws.solve(qp, b)
    # and the workspace still works afterwards
    assert ws.solve(qp, qp.with_initial_state([0.0, 0.0])).status == "optimal"
