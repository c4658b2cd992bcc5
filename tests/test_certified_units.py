"""The repros of issue 22: wrong answers the units a user chooses used to get certified."""

import importlib

import numpy as np
import pytest
from rescale import rescaled

import msmpc
from msmpc.qp.assembly import assemble
from msmpc.qp.certificate import kkt_residuals, recession_residual
from msmpc.qp.stepping import step_data, step_qp

solve_module = importlib.import_module("msmpc.solvers.certified")

SOLVE_PATHS = [
    s for s in ("piqp", "daqp", "tree", "clarabel", "osqp") if s in msmpc.available_solvers()
]
MPC_PATHS = ["auto", "piqp", "daqp", "tree"]


def oscillator(**bounds):
    def osc(k):
        A = np.array([[0.0, 1.0], [-k, -0.1]])
        return msmpc.LinearSystem(A, np.array([[0.0], [1.0]])).discretize(0.1)

    return msmpc.MultiStageProblem(
        [osc(1.0), osc(2.0)], horizon=5, robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)), **bounds,
    )  # fmt: skip


X0 = np.array([0.1, -0.05])


@pytest.fixture(scope="module")
def reference():
    return msmpc.solve(oscillator(u_min=-1.0, u_max=1.0), X0, solver="clarabel")


@pytest.mark.parametrize("solver", SOLVE_PATHS)
@pytest.mark.parametrize("exponent", [3, 5, 7, 9, 12, 20, 30])
@pytest.mark.parametrize("where", ["u_min", "x_max", "both"])
def test_inactive_huge_bounds_leave_the_plan_unchanged(reference, solver, exponent, where):
    big = 10.0**exponent
    bounds = {"u_min": -1.0, "u_max": 1.0}
    if where in ("u_min", "both"):
        bounds["u_min"] = -big
    if where in ("x_max", "both"):
        bounds["x_max"], bounds["x_min"] = big, -big
    plan = msmpc.solve(oscillator(**bounds), X0, solver=solver)
    assert plan.status == "optimal" and plan.is_optimal()
    assert plan.objective == pytest.approx(reference.objective, rel=1e-6)
    np.testing.assert_allclose(plan.u0, reference.u0, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("solver", MPC_PATHS)
@pytest.mark.parametrize("exponent", [3, 7, 12, 30])
def test_mpc_applies_the_same_control_with_huge_inactive_bounds(reference, solver, exponent):
    # the repro: u_min = -1e7 made MPC(auto) apply u = -13.52 instead of 0.0145
    big = 10.0**exponent
    for bounds in ({"u_min": -big, "u_max": 1.0}, {"u_min": -1.0, "u_max": 1.0, "x_max": big}):
        u = msmpc.MPC(oscillator(**bounds), solver=solver).step(X0)
        np.testing.assert_allclose(u, reference.u0, rtol=1e-5, atol=1e-9)


def unstable_tree(trial):
    """An open-loop unstable 2-scenario OLSC tree, N = 17, R > 0: bounded, strictly convex."""
    rng = np.random.default_rng(0)
    for _ in range(trial + 1):
        systems = []
        for _ in range(2):
            A = rng.normal(size=(2, 2))
            A *= rng.uniform(1.2, 2.0) / max(abs(np.linalg.eigvals(A)))
            systems.append(msmpc.DiscreteSystem(A, rng.normal(size=(2, 1))))
        cost = msmpc.QuadraticCost(
            R=np.eye(1) * rng.uniform(0.01, 1), q=rng.normal(size=2) * rng.uniform(0.1, 10)
        )
        x0 = rng.normal(size=2)
    return msmpc.MultiStageProblem(systems, horizon=17, robust_horizon="full", stage_cost=cost), x0


@pytest.mark.parametrize("trial", [0, 1])
def test_false_unboundedness_verdict_is_checked_and_the_tree_solved(trial):
    problem, x0 = unstable_tree(trial)
    qp = step_qp(msmpc.qp.assemble(problem), step_data(problem, x0))
    raw = solve_module._solve_qp(qp, qp.b, "piqp", {}, None, True)
    assert raw.status == "unbounded"  # PIQP's own verdict on this bounded tree
    residual, margin = recession_residual(qp, solve_module.recession_direction(qp))
    assert residual > 1e-6 or margin <= 1e-6  # no direction of recession: not confirmed
    ref = msmpc.solve(problem, x0, solver="clarabel")
    for plan in (msmpc.solve(problem, x0), msmpc.solve(problem, x0, solver="piqp")):
        assert plan.status == "optimal"
        assert plan.objective == pytest.approx(ref.objective, rel=1e-9)
    # the states grow by 2^12 over the horizon: Clarabel's controls, certified to 4e-11,
    # are 3e-5 off the exact active-set minimiser, which the fallback chain returns
    exact = msmpc.solve(problem, x0, solver="daqp")
    np.testing.assert_allclose(plan.u0, exact.u0, rtol=1e-9)
    np.testing.assert_allclose(msmpc.MPC(problem).step(x0), exact.u0, rtol=1e-9)


def test_true_unboundedness_is_confirmed_with_a_direction_of_recession():
    sys_ = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)
    problem = msmpc.MultiStageProblem(
        systems=[sys_], horizon=5, stage_cost=msmpc.QuadraticCost(r=[1.0])
    )
    qp = step_qp(msmpc.qp.assemble(problem), step_data(problem, [0.0, 0.0]))
    residual, margin = recession_residual(qp, solve_module.recession_direction(qp))
    assert residual <= 1e-6 and margin > 1e-6
    with pytest.raises(msmpc.UnboundedError):
        msmpc.solve(problem, [0.0, 0.0])


def test_qpmpc_double_integrator_with_a_tiny_input_weight():
    # qpmpc's own example: input weight 1e-8 — forced PIQP used to stop 0.13 from the minimiser
    T, N = 0.1, 16
    sys_ = msmpc.DiscreteSystem(np.array([[1, T], [0, 1.0]]), np.array([[T * T / 2], [T]]))
    problem = msmpc.MultiStageProblem(
        [sys_], horizon=N, stage_cost=msmpc.QuadraticCost(R=[[1e-8]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)), u_min=-1, u_max=1,
    )  # fmt: skip
    x_ref = np.tile([0.2, 0.0], (N + 1, 1))
    exact = msmpc.solve(problem, [0.0, 0.0], x_ref=x_ref, solver="daqp")
    assert exact.unique is True  # strictly convex, if barely
    for solver in SOLVE_PATHS:
        plan = msmpc.solve(problem, [0.0, 0.0], x_ref=x_ref, solver=solver)
        assert plan.is_optimal()
        assert plan.objective == pytest.approx(exact.objective, rel=1e-6)
        if solver != "osqp":  # first-order: 3e-4 off in u at a residual of 1e-8 (below)
            np.testing.assert_allclose(plan.u, exact.u, atol=1e-5)
        # the residuals bound the objective; on this ill-conditioned QP (condition ~1e8) the
        # controls need the active set's exact solve
        polished = msmpc.solve(problem, [0.0, 0.0], x_ref=x_ref, solver=solver, polish=True)
        assert polished.is_optimal()
        np.testing.assert_allclose(polished.u, exact.u, atol=1e-7)


@pytest.mark.parametrize("solver", SOLVE_PATHS)
def test_singular_input_hessian_is_flagged_and_certified_honestly(solver):
    # a second input without weight and without effect: the minimiser is not unique;
    # whatever is called optimal must reach the optimal value, and the plan says so
    sys_ = msmpc.DiscreteSystem(
        np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0, 0.0], [0.1, 0.0]])
    )
    problem = msmpc.MultiStageProblem(
        [sys_, sys_], horizon=6, robust_horizon=2,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=np.diag([1.0, 0.0])),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)), u_min=-0.5, u_max=0.5,
    )  # fmt: skip
    ref = msmpc.solve(problem, [1.0, -0.5], solver="clarabel")
    plan = msmpc.solve(problem, [1.0, -0.5], solver=solver, raise_on_failure=False)
    assert plan.unique is False
    assert plan.is_optimal() == (plan.status == "optimal")
    if plan.status == "optimal":
        assert plan.objective == pytest.approx(ref.objective, rel=1e-6)


def test_status_and_certificate_never_disagree_in_other_units():
    sys_ = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)
    base = msmpc.MultiStageProblem(
        systems=[sys_, sys_], horizon=8, robust_horizon=1, u_min=-1, u_max=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.5]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)),
    )  # fmt: skip
    ref = msmpc.solve(base, [0.8, 0.0], solver="clarabel")
    for sx, su, sc in [(1e8, 1e-8, 1e-8), (1e-6, 1e8, 1e8), (1.0, 1.0, 1e-8)]:
        problem, x0 = rescaled(base, [0.8, 0.0], sx=sx, su=su, sc=sc)
        for solver in SOLVE_PATHS:
            plan = msmpc.solve(problem, x0, solver=solver, raise_on_failure=False)
            assert plan.is_optimal() == (plan.status == "optimal")
            if plan.status == "optimal":
                np.testing.assert_allclose(plan.u0 / su, ref.u0, rtol=1e-5)
        mpc = msmpc.MPC(problem)
        np.testing.assert_allclose(mpc.step(x0) / su, ref.u0, rtol=1e-5)
        record = mpc.records[-1]
        assert record.status == "optimal"


def test_the_residuals_do_not_change_with_the_units():
    sys_ = msmpc.LinearSystem(A=[[0, 1], [-3.0, 0]], B=[[0], [1.0]]).discretize(0.1)
    base = msmpc.MultiStageProblem(
        systems=[sys_], horizon=6, u_min=-1, u_max=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.5]]),
    )  # fmt: skip
    qp = step_qp(msmpc.qp.assemble(base), step_data(base, [0.8, 0.0]))
    sol = solve_module.solve_qp(qp, qp.b)
    z = sol.z + 1e-4 * np.random.default_rng(0).normal(size=sol.z.size)  # a wrong point
    res = kkt_residuals(qp, qp.b, z, sol.y, sol.lam, sol.mu)
    assert res.worst > 1e-5  # seen as wrong
    sx, su, sc = 2.0**20, 2.0**-30, 2.0**-25  # powers of two: the same point, exactly
    problem, x0 = rescaled(base, [0.8, 0.0], sx=sx, su=su, sc=sc)
    qp2 = step_qp(msmpc.qp.assemble(problem), step_data(problem, x0))
    idx = qp.index
    scale = np.ones(z.size)
    scale[idx.x.ravel()], scale[idx.u.ravel()] = sx, su
    # multipliers: y and mu scale with cost / variable unit (rows of x-units: sc / sx)
    y2 = sol.y * sc / sx
    mu2 = sol.mu * sc / scale
    res2 = kkt_residuals(qp2, qp2.b, z * scale, y2, sol.lam, mu2)
    for a, b in zip((res.primal, res.dual, res.complementarity),
                    (res2.primal, res2.dual, res2.complementarity), strict=True):  # fmt: skip
        assert b == pytest.approx(a, rel=1e-6, abs=1e-15)


@pytest.mark.parametrize("solver", SOLVE_PATHS)
def test_a_problem_without_cost_is_a_feasibility_problem(solver):
    # P = 0, q = 0: every feasible point is a minimiser and zero multipliers are exact,
    # so the certificate is primal feasibility alone (not a relative dual residual of 1)
    sys_ = msmpc.LinearSystem([[0, 1], [0, 0]], [[0], [1]]).discretize(0.1)
    prob = msmpc.MultiStageProblem([sys_, sys_], horizon=5, robust_horizon=1, u_min=-1, u_max=1,
                                   x_max=[2.0, 2.0])  # fmt: skip
    plan = msmpc.solve(prob, x0=[1.0, 0.0], solver=solver)
    assert plan.status == "optimal" and plan.is_optimal()
    assert plan.dual_residual == 0.0 and plan.complementarity == 0.0
    assert np.all(np.abs(plan.u) <= 1 + 1e-7) and np.all(plan.x <= 2 + 1e-7)
    u = msmpc.MPC(prob, solver=solver if solver in MPC_PATHS else "auto").step([1.0, 0.0])
    assert abs(u[0]) <= 1 + 1e-7
    # a point that violates a bound is not certified, cost or not
    qp = step_qp(msmpc.qp.assemble(prob), step_data(prob, [1.0, 0.0]))
    z = np.zeros(qp.n_variables)
    z[qp.index.u.ravel()] = 5.0
    res = kkt_residuals(qp, qp.b, z, np.zeros(qp.b.size), np.zeros(qp.h.size), np.zeros(z.size))
    assert res.primal > 1e-3 and res.dual == 0.0 and not res.holds(1e-6)


def test_the_backends_own_iteration_limit_is_solved_again():
    """Issue 26: PIQP stalls at its default iteration limit on the OLSC-WCR epigraph LP.

    An iteration limit the user did not set is not an answer: the certified path solves
    again (here PIQP on the equilibrated LP converges in under 20 iterations) and the plan
    agrees with an independent interior point (Clarabel); a limit the caller set is the
    caller's budget and is reported as it is.
    """
    from uccd.formulations import olsc_wcr_problem

    problem, x0 = olsc_wcr_problem(1.32)
    qp = step_qp(assemble(problem), step_data(problem, x0))
    raw = solve_module.solve_qp(qp, qp.b, solver="piqp", equilibrate=False)
    plan = msmpc.solve(problem, x0, solver="piqp")
    assert plan.status == "optimal"
    if raw.status == "max_iter":  # PIQP 0.6: the stall this test was written for
        assert "piqp: max_iter" in plan.solver_status
    reference = msmpc.solve(problem, x0, solver="clarabel")
    assert plan.objective == pytest.approx(reference.objective, rel=1e-6)
    budget = msmpc.solve(problem, x0, solver="piqp", solver_options={"max_iter": 3},
                         raise_on_failure=False)  # fmt: skip
    assert budget.status == "max_iter" and "attempts" not in budget.solver_status
