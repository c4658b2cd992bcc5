"""SQP iterations of SuccessiveLinearizationMPC: theory, an independent NLP solver, do-mpc."""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

import msmpc
from msmpc.control.successive_linearization import SuccessiveLinearizationMPC

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import cstr  # noqa: E402

H = 0.2
N = 6
GAINS = np.array([[0.8], [1.25]])
U_MAX = 2.0
X0 = np.array([1.2, 0.0])


def pendulum(x, u, p):
    """A discrete pendulum step (semi-implicit Euler), gain p on the torque."""
    v = x[1] + H * (-np.sin(x[0]) - 0.2 * x[1] + p[0] * u[0])
    return np.array([x[0] + H * v, v])


def pendulum_controller(**options):
    model = msmpc.NonlinearSystem(pendulum, 2, 1, 1, dt=H)
    systems = model.linearize_scenarios(np.zeros(2), np.zeros(1), GAINS)
    problem = msmpc.MultiStageProblem(
        systems=systems, horizon=N, robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=np.diag([2.0, 0.2]), R=[[0.5]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([20.0, 2.0])),
        u_min=-U_MAX, u_max=U_MAX,
    )  # fmt: skip
    return SuccessiveLinearizationMPC(model, problem, parameters=GAINS, initial_input=[0.0],
                                      **options)  # fmt: skip


def independent_nlp(x0):
    """The same robust NLP written out and solved by SLSQP: (u_0 shared, objective)."""
    S = len(GAINS)

    def unpack(v):
        u = v.reshape(S, N)
        u[:, 0] = v[0]  # u_0 shared: the first entry of scenario 0 decides it
        return u

    def rollout(u, s):
        xs = [x0]
        for k in range(N):
            xs.append(pendulum(xs[-1], u[s, k : k + 1], GAINS[s]))
        return np.array(xs)

    def cost(v):
        u, total = unpack(v), 0.0
        for s in range(S):
            xs = rollout(u, s)
            stage = np.sum(2.0 * xs[:N, 0] ** 2 + 0.2 * xs[:N, 1] ** 2 + 0.5 * u[s] ** 2)
            total += 0.5 * (stage + 20.0 * xs[N, 0] ** 2 + 2.0 * xs[N, 1] ** 2) / S
        return total

    res = minimize(cost, np.zeros(S * N), method="SLSQP", bounds=[(-U_MAX, U_MAX)] * (S * N),
                   options={"ftol": 1e-15, "maxiter": 1000})  # fmt: skip
    assert res.success, res.message
    return res.x[0], res.fun


@pytest.mark.parametrize("x0", [X0, np.array([2.0, 0.0])])  # u_0 inside / on its bound
def test_fixed_point_is_the_optimum_of_the_nlp_solved_independently(x0):
    ctrl = pendulum_controller(iterations="converge", tol=1e-10, max_iterations=60)
    u = ctrl.step(x0)
    record = ctrl.sqp_records[-1]
    assert record.converged and record.defect < 1e-12
    u_ref, objective = independent_nlp(x0)
    assert abs(u[0] - u_ref) < 1e-6
    plan = ctrl.mpc.last_plan
    assert plan.is_optimal()
    assert abs(plan.objective - objective) < 1e-9 * max(1.0, abs(objective))
    # the real-time iteration (one QP) is not there: the iterations did something
    rti = pendulum_controller()
    rti.step(x0)
    assert rti.mpc.last_plan.objective - objective > 1e-6


def test_a_linear_model_converges_at_the_second_qp_to_the_linear_mpc():
    lin = msmpc.LinearSystem([[0.0, 1.0], [-2.0, -0.3]], [[0.0], [1.0]], c=[0.0, 0.1])
    model = msmpc.NonlinearSystem(lambda x, u, p: lin.A @ x + lin.B @ u + lin.c, 2, 1)
    kwargs = dict(horizon=8, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
                  u_min=-0.5, u_max=0.5)  # fmt: skip
    exact = lin.discretize(0.1, "collocation")
    ctrl = SuccessiveLinearizationMPC(
        model, msmpc.MultiStageProblem(systems=[exact], **kwargs), dt=0.1,
        method="collocation", iterations="converge", initial_input=[0.0],
    )  # fmt: skip
    reference = msmpc.MPC(msmpc.MultiStageProblem(systems=[exact], **kwargs), solver="piqp")
    x = np.array([1.0, -0.5])
    for _ in range(3):
        u, u_ref = ctrl.step(x), reference.step(x)
        np.testing.assert_allclose(u, u_ref, atol=1e-8)
        x = exact.step(x, u)
    assert [r.qp_solves for r in ctrl.sqp_records] == [2, 1 + 1, 2]
    assert all(r.converged for r in ctrl.sqp_records)


def test_iterations_k_solves_k_qps_and_the_line_search_globalises():
    three = pendulum_controller(iterations=3)
    converge = pendulum_controller(iterations="converge")
    x = X0
    for _ in range(4):
        u = three.step(x)
        converge.step(x)
        x = pendulum(x, u, GAINS[0])
    assert [r.qp_solves for r in three.sqp_records] == [3] * 4
    assert all(r.converged for r in converge.sqp_records)
    # a map whose linearisation is poor away from the point: full steps raise the merit
    wavy = msmpc.NonlinearSystem(lambda x, u, p: x + 2 * np.sin(2 * p[0] * x) + u, 1, 1, 1,
                                 dt=1.0)  # fmt: skip
    values = np.array([[1.0], [1.1]])
    problem = msmpc.MultiStageProblem(
        systems=wavy.linearize_scenarios([0.0], [0.0], values), horizon=5, robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=[[1.0]], R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=[[10.0]]), u_min=-5.0, u_max=5.0,
    )  # fmt: skip
    ctrl = SuccessiveLinearizationMPC(wavy, problem, parameters=values, initial_input=[0.0],
                                      iterations="converge")  # fmt: skip
    ctrl.step([1.0])
    record = ctrl.sqp_records[-1]
    assert record.converged and record.defect < 1e-9 and min(record.step_lengths) < 1.0


def test_the_cstr_closed_loop_is_do_mpcs_nlp_closed_loop():
    """do-mpc's CSTR, its NLP solved by IPOPT to 1e-12: the same closed loop to 1e-5."""
    pytest.importorskip("do_mpc")
    import nonlinear as peer

    steps, plant = 6, cstr.true_plant(1.05, 0.9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        nlp = msmpc.closed_loop(plant, peer.DompcController(ipopt_tol=1e-12), cstr.X0, steps,
                                reference=cstr.x_reference())  # fmt: skip
    ctrl = cstr.build_controller("current", method="collocation", iterations="converge")
    sqp = msmpc.closed_loop(plant, ctrl, cstr.X0, steps, reference=cstr.x_reference())
    cost, peer_cost = (cstr.closed_loop_cost(r.x, r.u) for r in (sqp, nlp))
    assert abs(cost - peer_cost) <= 1e-5 * peer_cost
    np.testing.assert_allclose(sqp.x, nlp.x, rtol=1e-5, atol=1e-6)
    assert all(r.converged for r in ctrl.sqp_records)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (dict(iterations=0), "iterations must be"),
        (dict(iterations="forever"), "iterations must be"),
        (dict(iterations=2, tol=0.0), "tol must be"),
        (dict(iterations=2, max_iterations=0), "max_iterations must be"),
        (dict(iterations=2, linearization="fixed"), "never re-linearises"),
        (dict(iterations=2, method="zoh"), "solves no NLP"),
    ],
)
def test_bad_iteration_options_are_named(options, message):
    model = cstr.model()
    problem = cstr.build_problem(model.linearize_scenarios(cstr.X0, cstr.U0,
                                                           cstr.parameter_grid(), dt=cstr.DT))  # fmt: skip
    options = dict(dict(method="collocation", linearization="current"), **options)
    with pytest.raises(msmpc.ValidationError, match=message):
        SuccessiveLinearizationMPC(model, problem, parameters=cstr.parameter_grid(), dt=cstr.DT,
                                   initial_input=cstr.U0, **options)  # fmt: skip


def test_iterations_need_one_scenario_per_realisation_and_receding_mode():
    model = msmpc.NonlinearSystem(pendulum, 2, 1, 1, dt=H)
    systems = model.linearize_scenarios(np.zeros(2), np.zeros(1), GAINS)
    stagewise = msmpc.MultiStageProblem(systems=systems, horizon=N, robust_horizon=2,
                                        branching="stagewise", u_min=-1.0, u_max=1.0)  # fmt: skip
    with pytest.raises(msmpc.ValidationError, match="one scenario per parameter"):
        SuccessiveLinearizationMPC(model, stagewise, parameters=GAINS, initial_input=[0.0],
                                   iterations=2)  # fmt: skip
    delayed = msmpc.MultiStageProblem(systems=systems, horizon=N, robust_horizon=1)
    with pytest.raises(msmpc.ValidationError, match="receding mode only"):
        SuccessiveLinearizationMPC(model, delayed, parameters=GAINS, initial_input=[0.0],
                                   iterations=2, mode="shrinking")  # fmt: skip


def test_a_degenerate_tree_qp_is_certified_after_the_active_set_correction():
    """do-mpc's CSTR at the corner plant, step 3 of the collocation real-time iteration.

    A soft T_R bound and an input bound are weakly active (slack and multiplier both ~1e-5):
    every interior-point answer fails the complementarity test and the first polish guesses
    the input bound inactive and violates it; the corrected active set certifies, and the
    plan equals the vertex answer of an active-set solver.
    """
    ctrl = cstr.build_controller("current", method="collocation")
    plant, x = cstr.true_plant(1.05, 0.9), cstr.X0
    for k in range(4):  # the fourth step is the degenerate one
        x = plant(x, ctrl.step(x, x_ref=cstr.x_reference()), k)
    last = ctrl.mpc.last_step()
    assert "polished" in last.solution.solver_status
    prob, x3, u_prev = last.problem, last.x, last.online["u_prev"]
    plans = {
        solver: msmpc.solve(prob, x3, solver=solver, x_ref=cstr.x_reference(), u_prev=u_prev)
        for solver in ("piqp", "clarabel", "tree")
    }
    if "highs" in msmpc.solvers.available_solvers():
        plans["highs"] = msmpc.solve(prob, x3, solver="highs", x_ref=cstr.x_reference(),
                                     u_prev=u_prev)  # fmt: skip
    for solver, plan in plans.items():
        assert plan.is_optimal(), solver
        assert abs(plan.objective - plans["piqp"].objective) < 1e-12, solver
        np.testing.assert_allclose(plan.u[0, 0], plans["piqp"].u[0, 0], rtol=1e-7)
