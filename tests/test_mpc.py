import numpy as np
import pytest
from conftest import sasa_systems

import msmpc


def nominal(k=3.0, dt=1 / 99):
    return msmpc.LinearSystem(A=[[0, 1], [-k, 0]], B=[[0], [1.0]]).discretize(dt=dt, method="zoh")


def test_shrinking_closed_loop_snippet(sasa_problem):
    problem = sasa_problem(robust_horizon=1, horizon=99)
    ctrl = msmpc.MPC(problem, mode="shrinking")
    res = msmpc.closed_loop(nominal(), ctrl, x0=[0.0, 0.0], steps=99)
    assert res.x.shape == (100, 2) and res.u.shape == (99, 1)
    assert all(s == "optimal" for s in res.status) and res.n_fallbacks == 0
    assert np.all(np.abs(res.u) <= 1 + 1e-8)
    # true plant k = 3 lies inside the box: every vertex bound 1/k_v <= 1/2.4, and the last
    # step's prediction must be the true plant's final state
    assert 0.2 < res.x[-1, 0] < 1 / 2.4
    x, u = res  # unpacks like a tuple
    assert x is res.x and u is res.u
    # second run reuses structure: no new PIQP setup
    setups = sum(ws.n_setups for ws in ctrl.workspaces.values())
    res2 = msmpc.closed_loop(nominal(), ctrl, x0=[0.0, 0.0], steps=99)
    assert sum(ws.n_setups for ws in ctrl.workspaces.values()) == setups
    np.testing.assert_allclose(res2.x, res.x, atol=1e-10)


def test_first_step_applies_shared_control(sasa_problem):
    problem = sasa_problem(robust_horizon=1, horizon=30)
    ctrl = msmpc.MPC(problem, mode="shrinking")
    u0 = ctrl.step(np.array([0.0, 0.0]))
    plan = msmpc.solve(problem, [0.0, 0.0])
    np.testing.assert_allclose(u0, plan.u[0, 0], atol=1e-7)
    assert ctrl.last_plan.is_optimal(1e-6)


def test_one_scenario_closed_loop_on_exact_model_follows_open_loop_plan():
    """Bellman: shrinking MPC on the exact model reproduces the open-loop optimum."""
    sys = nominal(3.0, dt=0.05)
    prob = msmpc.MultiStageProblem(
        systems=[sys],
        horizon=20,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=np.eye(1) * 0.1),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2) * 10),
        u_min=-1.0,
        u_max=1.0,
    )
    x0 = [1.0, 0.0]
    plan = msmpc.solve(prob, x0)
    res = msmpc.closed_loop(sys, msmpc.MPC(prob, mode="shrinking"), x0, steps=20)
    np.testing.assert_allclose(res.u, plan.u[0], atol=1e-6)
    np.testing.assert_allclose(res.x, plan.x[0], atol=1e-6)


def test_receding_mode_regulates(sasa_vertices):
    systems = sasa_systems(sasa_vertices, dt=0.05)
    prob = msmpc.MultiStageProblem(
        systems=systems,
        horizon=20,
        robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0]), R=np.eye(1) * 0.01),
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0])),
        u_min=-1.0,
        u_max=1.0,
    )
    res = msmpc.closed_loop(
        nominal(3.0, dt=0.05), msmpc.MPC(prob, mode="receding"), [0.3, 0.0], steps=80
    )
    assert np.linalg.norm(res.x[-1]) < 1e-2
    assert len(res.status) == 80


def test_infeasible_step_raises_with_status(sasa_problem):
    prob = sasa_problem(robust_horizon=1, horizon=20, terminal_x_max=[-1.0, np.inf])
    ctrl = msmpc.MPC(prob, mode="shrinking")
    with pytest.raises(msmpc.InfeasibleError, match="MPC step 0") as info:
        msmpc.closed_loop(nominal(dt=1 / 20), ctrl, [0.0, 0.0], steps=20)
    assert info.value.status == "PIQP_PRIMAL_INFEASIBLE"


def test_soften_fallback_is_recorded(sasa_problem):
    prob = sasa_problem(robust_horizon=1, horizon=20, terminal_x_max=[-1.0, np.inf])
    ctrl = msmpc.MPC(prob, mode="shrinking", on_infeasible="soften")
    res = msmpc.closed_loop(nominal(dt=1 / 20), ctrl, [0.0, 0.0], steps=20)
    assert res.n_fallbacks == 20 and res.fallback.all()
    assert all(r.max_slack > 0 for r in ctrl.records)


def test_shared_workspaces_between_controllers(sasa_problem):
    a = msmpc.MPC(sasa_problem(robust_horizon=1, horizon=30), mode="shrinking")
    msmpc.closed_loop(nominal(dt=1 / 30), a, [0.0, 0.0], steps=30)
    setups = sum(ws.n_setups for ws in a.workspaces.values())
    b = msmpc.MPC(
        sasa_problem(robust_horizon=1, horizon=30, u_max=0.9),
        mode="shrinking",
        workspaces=a.workspaces,
    )
    res = msmpc.closed_loop(nominal(dt=1 / 30), b, [0.0, 0.0], steps=30)
    assert sum(ws.n_setups for ws in b.workspaces.values()) == setups
    assert np.max(res.u) <= 0.9 + 1e-8
    fresh = msmpc.closed_loop(
        nominal(dt=1 / 30),
        msmpc.MPC(sasa_problem(robust_horizon=1, horizon=30, u_max=0.9), mode="shrinking"),
        [0.0, 0.0],
        steps=30,
    )
    np.testing.assert_allclose(res.x, fresh.x, atol=1e-9)


def test_other_backend_in_closed_loop(sasa_problem):
    prob = sasa_problem(robust_horizon=1, horizon=15)
    a = msmpc.closed_loop(nominal(dt=1 / 15), msmpc.MPC(prob, mode="shrinking"), [0, 0], 15)
    b = msmpc.closed_loop(
        nominal(dt=1 / 15), msmpc.MPC(prob, mode="shrinking", solver="clarabel"), [0, 0], 15
    )
    np.testing.assert_allclose(a.x[-1], b.x[-1], atol=1e-5)


def test_callable_plant():
    sys = nominal(dt=0.05)
    prob = msmpc.MultiStageProblem(
        systems=[sys], horizon=10, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=np.eye(1))
    )
    res = msmpc.closed_loop(lambda x, u, k: sys.A @ x + sys.B @ u, msmpc.MPC(prob), [1.0, 0.0], 5)
    assert res.x.shape == (6, 2) and res.dt is None


def test_solve_step_takes_no_step_and_take_step_takes_it(sasa_problem):
    problem = sasa_problem(robust_horizon=1, horizon=20)
    ctrl, reference = msmpc.MPC(problem, solver="piqp"), msmpc.MPC(problem, solver="piqp")
    x = np.array([0.1, 0.0])
    last = ctrl.solve_step(x)
    again = ctrl.solve_step(x)  # nothing moved: the same step is solved again
    assert ctrl.stage == 0 and not ctrl.records and ctrl.applied_input is None
    np.testing.assert_allclose(again.solution.z, last.solution.z, atol=1e-12)
    u = ctrl.take_step(last)
    np.testing.assert_allclose(u, reference.step(x), atol=1e-10)
    assert ctrl.stage == 1 and len(ctrl.records) == 1 and ctrl.last_step() is last
    with pytest.raises(msmpc.UnknownOptionError, match="x_reff"):
        ctrl.solve_step(x, x_reff=[0.0, 0.0])
    with pytest.raises(msmpc.ValidationError, match="certified answer"):
        ctrl.take_step("not a step")


def test_a_trial_step_is_the_backends_answer_and_is_applied_only_once_certified(sasa_problem):
    from dataclasses import replace

    from msmpc.qp import kkt_residuals

    problem = sasa_problem(robust_horizon=1, horizon=20)
    ctrl, reference = msmpc.MPC(problem, solver="piqp"), msmpc.MPC(problem, solver="piqp")
    x = np.array([0.1, 0.0])
    trial = ctrl.trial_step(x)
    assert not trial.certified and trial.solution.status == "optimal"
    with pytest.raises(msmpc.ValidationError, match="certified answer"):
        ctrl.take_step(trial)
    certified = ctrl.certify_step(trial)
    assert certified.certified and ctrl.certify_step(certified) is certified
    sol = reference.solve_step(x).solution  # the same QP, the same PIQP solve, certified
    np.testing.assert_array_equal(certified.solution.z, sol.z)
    assert np.array_equal(ctrl.take_step(certified), reference.take_step(reference.solve_step(x)))
    # an answer the certificate rejects is not applied: the fallbacks answer its QP
    x = np.array([0.05, 0.01])
    trial = ctrl.trial_step(x)
    bad = replace(trial, solution=replace(trial.solution, z=trial.solution.z + 1e-3))
    fixed = ctrl.certify_step(bad)
    assert fixed.certified and fixed.solution.status == "optimal"
    assert "attempts" in fixed.solution.solver_status
    r = kkt_residuals(fixed.qp, fixed.b, fixed.solution.z, fixed.solution.y, fixed.solution.lam,
                      fixed.solution.mu)  # fmt: skip
    assert r.holds(ctrl.feasibility_tol)
    # the terminal-only cost has many minimisers: the same optimal value
    value = fixed.qp.objective(fixed.solution.z)
    assert value == pytest.approx(trial.qp.objective(trial.solution.z), rel=1e-7, abs=1e-9)
    with pytest.raises(msmpc.ValidationError, match="LastStep"):
        ctrl.certify_step("not a step")
    # a trial of an infeasible step is softened, and certified softened
    infeasible = sasa_problem(robust_horizon=1, horizon=20, terminal_x_max=[-1.0, np.inf])
    soft = msmpc.MPC(infeasible, solver="piqp", on_infeasible="soften")
    trial = soft.trial_step([0.0, 0.0])
    assert trial.fallback
    done = soft.certify_step(trial)
    assert done.certified and done.fallback and done.solution.status == "optimal"
    ref = msmpc.MPC(infeasible, solver="piqp", on_infeasible="soften").solve_step([0.0, 0.0])
    assert done.qp.objective(done.solution.z) == pytest.approx(
        ref.qp.objective(ref.solution.z), rel=1e-7, abs=1e-9)  # fmt: skip
    # the condensed path has no trial: its answers are certified as ever
    condensed = msmpc.MPC(problem.with_options(stage_cost=msmpc.QuadraticCost(R=[[1e-2]])))
    assert condensed.trial_step(x).certified
