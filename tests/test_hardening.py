"""Certificates that never lie, and bad input that never leaks (issue: hardening)."""

import time

import numpy as np
import pytest

import msmpc

SYS = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)


def problem(**kw):
    opts = dict(
        systems=[SYS, SYS],
        horizon=5,
        robust_horizon=1,
        u_min=-1,
        u_max=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[1.0]]),
    )
    opts.update(kw)
    return msmpc.MultiStageProblem(**opts)


# --- wrong answers that look right ---------------------------------------------------------
def test_huge_initial_state_is_called_optimal_only_when_right():
    # x0 = 1e20 with |u| <= 1: in units where x0 = 1 the same problem is well posed, so an
    # "optimal" plan must be that problem's optimum (relative certificate, issue 22)
    from rescale import rescaled

    plan = msmpc.solve(problem(), [1e20, 0.0], raise_on_failure=False)
    same, x0 = rescaled(problem(), [1e20, 0.0], sx=1e-20)
    ref = msmpc.solve(same, x0)
    assert plan.is_optimal() == (plan.status == "optimal")
    if plan.status == "optimal":
        np.testing.assert_allclose(plan.u0, ref.u0, rtol=1e-6, atol=1e-9)
        assert plan.objective == pytest.approx(ref.objective, rel=1e-6)
        np.testing.assert_allclose(msmpc.MPC(problem()).step([1e20, 0.0]), ref.u0, atol=1e-9)


def test_mpc_never_applies_an_input_outside_its_bounds():
    mpc = msmpc.MPC(problem(u_min=-0.3, u_max=0.3))
    for x in ([5.0, 0.0], [-5.0, 1.0], [0.1, 0.0]):
        u = mpc.step(x)
        assert -0.3 <= u[0] <= 0.3


@pytest.mark.parametrize("solver", ["piqp", "tree", "highs", "clarabel", "osqp"])
def test_unbounded_qp_is_reported_by_every_backend(solver):
    if solver not in msmpc.available_solvers():
        pytest.skip(f"{solver} not installed")
    unbounded = msmpc.MultiStageProblem(
        systems=[SYS], horizon=5, stage_cost=msmpc.QuadraticCost(r=[1.0])
    )  # an input with no bound and no quadratic weight, a linear cost
    with pytest.raises(msmpc.UnboundedError):
        msmpc.solve(unbounded, [0.0, 0.0], solver=solver)


@pytest.mark.parametrize("solver", ["piqp", "tree", "highs", "clarabel", "osqp"])
def test_infeasible_qp_is_reported_by_every_backend(solver):
    if solver not in msmpc.available_solvers():
        pytest.skip(f"{solver} not installed")
    infeasible = problem(terminal_x_min=[3.0, -np.inf])  # unreachable with |u| <= 1
    with pytest.raises(msmpc.InfeasibleError) as info:
        msmpc.solve(infeasible, [0.0, 0.0], solver=solver)
    if solver in ("piqp", "clarabel"):  # certificates with multipliers name the culprit
        assert "x[scenario 0, stage 5, component 0]" in str(info.value)


def test_unbounded_point_with_huge_objective_does_not_pass_the_certificate():
    unbounded = msmpc.MultiStageProblem(
        systems=[SYS], horizon=5, stage_cost=msmpc.QuadraticCost(r=[1.0])
    )
    plan = msmpc.solve(unbounded, [0.0, 0.0], raise_on_failure=False)
    assert not plan.is_optimal()


def test_indefinite_cost_of_large_scale_is_rejected():
    with pytest.raises(msmpc.ValidationError, match="smallest eigenvalue is -1"):
        msmpc.QuadraticCost(Q=np.diag([1e12, -1.0]))
    msmpc.QuadraticCost(Q=np.diag([1e12, 0.0]))  # PSD of large scale is fine
    M = np.random.default_rng(0).normal(size=(6, 3))
    msmpc.QuadraticCost(Q=1e8 * M @ M.T)  # rank-deficient Gram matrix: rounding only


@pytest.mark.parametrize("robust_horizon, expected", [(2, -0.96875), ("full", 0.0)])
def test_integer_robust_horizon_keeps_trapezoidal_last_control_free(robust_horizon, expected):
    # x' = ±u, TR with h = 0.5: x2 = x1 + (±u1 ± u2)/4; r = 2 shares u0, u1 only, so each
    # scenario sets its own u2 = ±1: x2 = 1/4 and ½x² − 4x = −0.96875; "full" ties u2 too
    systems = [
        msmpc.LinearSystem([[0.0]], [[b]]).discretize(0.5, "trapezoidal") for b in (1.0, -1.0)
    ]
    prob = msmpc.MultiStageProblem(
        systems=systems,
        horizon=2,
        robust_horizon=robust_horizon,
        u_min=-1,
        u_max=1,
        stage_cost=msmpc.QuadraticCost(R=[[1.0]]),
        terminal_cost=msmpc.QuadraticCost(Q=[[1.0]], q=[-4.0]),
    )
    assert msmpc.solve(prob, [0.0]).objective == pytest.approx(expected, abs=1e-7)


def test_certificate_is_absolute_on_bounds():
    plan = msmpc.solve(problem(), [0.5, 0.0])
    qp = msmpc.qp.assemble(problem())
    z = plan.z.copy()
    z[qp.index.u[0, 0, 0]] = 1.0 + 7e-5  # 7e-5 outside |u| <= 1
    sol = msmpc.solvers.solve_qp(qp, qp.with_initial_state([0.5, 0.0]))
    from msmpc.qp.certificate import certify

    bad = certify(qp, qp.with_initial_state([0.5, 0.0]), _replace_z(sol, z), 1e-6)
    assert bad.status == "inaccurate"


def _replace_z(sol, z):
    from dataclasses import replace

    return replace(sol, z=z)


# --- hangs and resource blow-ups ----------------------------------------------------------
def test_polytope_sample_in_12d_simplex_returns_fast_and_uniform():
    d = 12
    simplex = msmpc.Polytope(np.vstack([-np.eye(d), np.ones((1, d))]), np.r_[np.zeros(d), 1.0])
    t0 = time.perf_counter()
    pts = simplex.sample(4000, seed=3)
    assert time.perf_counter() - t0 < 5.0
    assert simplex.contains(pts, tol=1e-9).all()
    # uniform on the simplex: E[sum] = d / (d + 1), each coordinate ~ Beta(1, d)
    assert pts.sum(axis=1).mean() == pytest.approx(d / (d + 1), abs=0.01)
    assert pts[:, 0].mean() == pytest.approx(1 / (d + 1), abs=0.01)
    np.testing.assert_array_equal(pts, simplex.sample(4000, seed=3))  # seeded


@pytest.mark.parametrize("scale", [1e-14, 1e20])
def test_tiny_and_huge_polytopes_are_valid(scale):
    box = msmpc.Box([0.0, 0.0], [scale, scale]).to_polytope()
    np.testing.assert_allclose(box.bounding_box().upper, [scale, scale], rtol=1e-9)
    assert box.vertices().shape == (4, 2)


def test_highs_gets_a_time_limit():
    prob = problem(horizon=30)
    t0 = time.perf_counter()
    with pytest.raises(msmpc.SolverError):
        msmpc.solve(prob, [0.5, 0.0], solver="highs", solver_options={"time_limit": 1e-9})
    assert time.perf_counter() - t0 < 5.0


SIZE_CASES = [
    ("2**30 vertices", lambda: msmpc.Box([0] * 30, [1] * 30).vertices(), "2\\*\\*30"),
    ("4**20 stagewise", lambda: problem(systems=[SYS] * 4, horizon=25, robust_horizon=20, branching="stagewise"), "1099511627776 scenarios"),
    ("horizon 1e9", lambda: problem(horizon=10**9), "GiB"),
    ("sample 1e12", lambda: msmpc.Box([0.0], [1.0]).sample(10**12), "7450.6 GiB"),
    ("tree 1e9", lambda: msmpc.ScenarioTree(10**6, 10**4), "MAX_TREE_ENTRIES"),
]  # fmt: skip


@pytest.mark.parametrize("name, call, match", SIZE_CASES, ids=[c[0] for c in SIZE_CASES])
def test_impossible_sizes_raise_before_allocating(name, call, match):
    t0 = time.perf_counter()
    with pytest.raises(msmpc.ValidationError, match=match):
        call()
    assert time.perf_counter() - t0 < 2.0


# --- errors that leak or mislead ------------------------------------------------------------
LEAKS = [
    ("dt string", lambda: SYS.__class__, None),
    ("dt str", lambda: msmpc.LinearSystem([[0]], [[1]]).discretize("0.1"), "dt must be a finite number"),
    ("k_s str", lambda: msmpc.Box.from_std([0], [1], k_s="3"), "k_s must be a finite number"),
    ("soft_penalty str", lambda: problem(soft_penalty="1e4"), "soft_penalty must be a finite number"),
    ("weights str", lambda: problem(weights="ab"), "weights must be numeric"),
    ("B None", lambda: msmpc.LinearSystem(A=np.eye(2), B=None), "B must be a numeric array, got None"),
    ("x0 None", lambda: msmpc.solve(problem(), None), "x0 must be a numeric array, got None"),
    ("complex A", lambda: msmpc.LinearSystem(A=1j * np.eye(2), B=[[0], [1]]), "A must be real"),
    ("int too large", lambda: msmpc.LinearSystem(A=[[10**400]], B=[[1]]), "too large for a float"),
    ("expm overflow", lambda: msmpc.LinearSystem([[1.0]], [[1]]).discretize(1e6), "overflows for dt"),
    ("solve non-problem", lambda: msmpc.solve("problem", [0.0]), "problem must be a MultiStageProblem"),
    ("MPC non-problem", lambda: msmpc.MPC(object()), "problem must be a MultiStageProblem"),
    ("piqp option type", lambda: msmpc.solve(problem(), [0, 0], solver_options={"eps_abs": "x"}), "wrong type"),
    ("osqp option type", lambda: msmpc.solve(problem(), [0, 0], solver="osqp", solver_options={"eps_abs": "x"}), "osqp rejected its options"),
    ("osqp empty bounds", lambda: msmpc.solve(problem(x_max=[0.5, 1.0], terminal_x_min=[0.6, -1.0]), [0, 0], solver="osqp"), "bounds are empty by intersection"),
    ("plant input size", lambda: msmpc.closed_loop(msmpc.DiscreteSystem(np.eye(2), np.ones((2, 2))), msmpc.MPC(problem()), [0, 0], 2), "the plant takes \\(2,\\)"),
    ("plant returns None", lambda: msmpc.closed_loop(lambda x, u, k: None, msmpc.MPC(problem()), [0, 0], 2), "returned None"),
    ("plant wrong shape", lambda: msmpc.closed_loop(lambda x, u, k: np.zeros(3), msmpc.MPC(problem()), [0, 0], 2), "shape \\(3,\\)"),
    ("controller without step", lambda: msmpc.closed_loop(SYS, object(), [0, 0], 2), "must have a step"),
]  # fmt: skip
LEAKS = [c for c in LEAKS if c[2] is not None]


@pytest.mark.parametrize("name, call, match", LEAKS, ids=[c[0] for c in LEAKS])
def test_bad_input_gets_a_library_error(name, call, match):
    with pytest.raises(msmpc.MSMPCError, match=match):
        call()


def test_soften_when_bounds_are_empty_by_intersection():
    prob = problem(x_max=[0.5, 1.0], terminal_x_min=[0.6, -np.inf])  # x_N in [0.6, 0.5]
    with pytest.raises(
        msmpc.InfeasibleError,
        match=r"MPC step 0: the bounds are empty.*x\[scenario 0, stage 5, component 0\].*on_infeasible='soften'",
    ):
        msmpc.MPC(prob).step([0.0, 0.0])
    mpc = msmpc.MPC(prob, on_infeasible="soften")
    u = mpc.step([0.0, 0.0])
    assert mpc.records[-1].fallback and np.abs(u).max() <= 1.0


def test_shrinking_stagewise_with_explicit_weights_runs_to_the_end():
    w = np.array([0.1, 0.2, 0.3, 0.4])
    prob = problem(robust_horizon=2, branching="stagewise", weights=w, horizon=4)
    res = msmpc.closed_loop(SYS, msmpc.MPC(prob, mode="shrinking"), [0.5, 0.0], 4)
    assert res.x.shape == (5, 2)


def test_fast_float_paths_keep_the_validation_semantics():
    """The float64 fast paths of as_array / check_finite: copies, overflow-safe, NaN-strict."""
    from msmpc._validation import as_array, check_finite

    a = np.array([1.0, 2.0])
    out = as_array("a", a)
    assert out is not a and out.base is None  # a copy, as for any other input
    out[0] = 5.0
    assert a[0] == 1.0
    with pytest.raises(msmpc.ShapeError, match="a must be 2-dimensional"):
        as_array("a", a, ndim=2)
    big = np.full((3, 2), 1e200)  # its square overflows; still finite
    assert check_finite("big", big) is big
    for bad in (np.nan, np.inf, -np.inf):
        arr = np.full((2, 3), 1e200)
        arr[1, 2] = bad
        with pytest.raises(
            msmpc.ValidationError, match=r"arr contains NaN or inf \(shape \(2, 3\)\)"
        ):
            check_finite("arr", arr)
    assert check_finite("empty", np.zeros((0, 2))).shape == (0, 2)


def test_step_data_and_step_qp_fast_construction_equal_the_dataclass_way():
    """StepData / TreeQP built without their __init__ are the same as built with it."""
    import dataclasses

    from msmpc.qp.stepping import StepData, step_data, step_qp

    prob = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 1.0]], [[0.0], [g]]) for g in (0.1, 0.2)],
        horizon=5, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]), u_min=-1.0, u_max=1.0,
    )  # fmt: skip
    qp = msmpc.qp.assemble(prob)
    data = step_data(prob, np.array([0.3, -0.1]), x_ref=np.array([0.1, 0.0]),
                     bounds={"u_max": np.full(1, 0.5)})  # fmt: skip
    assert type(data) is StepData
    rebuilt = StepData(**{f.name: getattr(data, f.name) for f in dataclasses.fields(StepData)})
    for f in dataclasses.fields(StepData):
        np.testing.assert_array_equal(getattr(data, f.name), getattr(rebuilt, f.name))
    assert data.x0.shape == (2, 2) and data.x_ref.shape == (6, 2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        data.x0 = None
    stepped = step_qp(qp, data)
    assert type(stepped) is type(qp) and stepped.template is qp.template
    with pytest.raises(dataclasses.FrozenInstanceError):
        stepped.q = None
    slow = dataclasses.replace(qp, q=stepped.q, b=stepped.b, lb=stepped.lb, ub=stepped.ub,
                               offset=stepped.offset, P=stepped.P, G=stepped.G, h=stepped.h)  # fmt: skip
    z = np.linspace(-1.0, 1.0, qp.n_variables)
    assert stepped.objective(z) == slow.objective(z)
    np.testing.assert_array_equal(stepped.ub, slow.ub)
    assert (stepped.ub[qp.index.u.ravel()] == 0.5).all()


def test_all_finite_is_exact_and_never_warns():
    """The hot-path finiteness check: overflowing sums and inf − inf decide correctly, silently."""
    from msmpc._validation import all_finite
    from msmpc.control.mpc import _measured_state

    assert all_finite(np.array([1.0, -2.0])) and all_finite(np.zeros(0))
    assert all_finite(np.full(4, 1e308))  # the sum overflows: checked entry by entry
    for bad in ([np.inf, -np.inf], [np.nan, 1.0], [1e308, np.inf], [-np.inf]):
        assert not all_finite(np.array(bad))
    huge = np.full(2, 1e200)  # its square overflows (the old x @ x check warned here)
    np.testing.assert_array_equal(_measured_state(huge, 2), huge)
    with pytest.raises(msmpc.ValidationError, match="x contains NaN or inf"):
        _measured_state(np.array([1.0, np.inf]), 2)
