"""Nonlinear models: Jacobians, linearisation, continuous plants, successive linearisation MPC."""

import functools
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

import msmpc
import msmpc.experiments
from msmpc.model.nonlinear import _batch_expm

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import cstr


def _f(x, u, p):
    return np.array([np.sin(x[0]) * x[1] + u[0] ** 2, np.exp(x[1]) * p[0] - x[0] * u[1]])


def _analytic(x, u, p):
    A = np.array([[np.cos(x[0]) * x[1], np.sin(x[0])], [-u[1], np.exp(x[1]) * p[0]]])
    B = np.array([[2 * u[0], 0.0], [0.0, -x[0]]])
    return A, B


X, U, P = np.array([0.3, 0.7]), np.array([0.2, -1.1]), np.array([1.5])

OSC_A = np.array([[0.0, 1.0], [-2.0, -0.3]])
OSC_GAINS = np.array([[0.8], [1.2]])
OSC_PROBLEM = dict(
    horizon=10, robust_horizon=1, u_min=-1.0, u_max=1.0,
    stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]], R_delta=[[0.05]]),
    terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)),
)  # fmt: skip


def _oscillator(nonlinearity, x, u, p):
    """An oscillator with uncertain input gain p, plus ``nonlinearity * sin(x_1)``."""
    return OSC_A @ x + np.array([0.0, p[0]]) * u[0] + np.array([0.0, nonlinearity * np.sin(x[0])])


@pytest.mark.parametrize(
    ("differentiation", "tol"), [("auto", 1e-13), ("complex-step", 1e-13), ("central", 1e-8)]
)
def test_jacobians_match_analytic(differentiation, tol):
    model = msmpc.NonlinearSystem(_f, 2, 2, 1, differentiation=differentiation)
    A, B = model.jacobians(X, U, P)
    A_ref, B_ref = _analytic(X, U, P)
    assert np.abs(A - A_ref).max() <= tol * np.abs(A_ref).max()
    assert np.abs(B - B_ref).max() <= tol * np.abs(A_ref).max()


def test_auto_falls_back_to_central_when_f_is_not_complex_safe():
    def f(x, u, p):  # np.abs of a complex number is real: the complex step cannot pass it
        return np.array([np.abs(x[0]) * x[0] + u[0]])

    model = msmpc.NonlinearSystem(f, 1, 1)
    A, B = model.jacobians([2.0], [0.0])
    assert model._complex_ok == [False]
    assert abs(A[0, 0] - 4.0) < 1e-8 and abs(B[0, 0] - 1.0) < 1e-8


def test_user_jacobian_is_used():
    model = msmpc.NonlinearSystem(_f, 2, 2, 1, jacobian=lambda x, u, p: _analytic(x, u, p))
    A, B = model.jacobians(X, U, P)
    np.testing.assert_array_equal(A, _analytic(X, U, P)[0])
    np.testing.assert_array_equal(B, _analytic(X, U, P)[1])
    sys_d = model.linearize(X, U, P, dt=0.1)
    A_ref, B_ref = _analytic(X, U, P)
    c = _f(X, U, P) - A_ref @ X - B_ref @ U
    ref = msmpc.LinearSystem(A_ref, B_ref, c=c).discretize(0.1, "zoh")
    np.testing.assert_allclose(sys_d.A, ref.A, rtol=0, atol=1e-15)


def test_zoh_linearisation_is_the_exact_zoh_of_the_affine_model():
    model = msmpc.NonlinearSystem(_f, 2, 2, 1)
    d = model.linearize(X, U, P, dt=0.05, method="zoh")
    A, B = model.jacobians(X, U, P)
    c = _f(X, U, P) - A @ X - B @ U
    ref = msmpc.LinearSystem(A, B, c=c).discretize(0.05, "zoh")
    for got, want in ((d.A, ref.A), (d.B, ref.B), (d.c, ref.c)):
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-15)
    # exact at the point: a continuous-time affine model through (x, u) matches f there
    np.testing.assert_allclose(A @ X + B @ U + c, _f(X, U, P), rtol=1e-14)


def test_rk4_linearisation_reproduces_the_rk4_step_at_the_point():
    model = msmpc.NonlinearSystem(_f, 2, 2, 1)
    d = model.linearize(X, U, P, dt=0.05, method="rk4", substeps=3)
    x_next = model.rk4_step(X, U, P, dt=0.05, substeps=3)
    np.testing.assert_allclose(d.A @ X + d.B @ U + d.c, x_next, rtol=1e-14)
    # its Jacobian against a central difference of the RK4 map
    h = 1e-6
    col = (
        model.rk4_step(X + np.array([h, 0.0]), U, P, dt=0.05, substeps=3)
        - model.rk4_step(X - np.array([h, 0.0]), U, P, dt=0.05, substeps=3)
    ) / (2 * h)
    np.testing.assert_allclose(d.A[:, 0], col, rtol=1e-7)


def test_linear_f_gives_the_linear_system_exactly():
    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    B = np.array([[0.0], [0.5]])
    c = np.array([0.01, -0.02])
    model = msmpc.NonlinearSystem(lambda x, u, p: A @ x + B @ u + c, 2, 1, dt=0.1)
    d = model.linearize([3.0, -1.0], [0.7])
    np.testing.assert_allclose(d.A, A, rtol=0, atol=1e-15)
    np.testing.assert_allclose(d.B, B, rtol=0, atol=1e-15)
    np.testing.assert_allclose(d.c, c, rtol=0, atol=1e-14)


def test_linear_f_through_successive_linearisation_gives_the_linear_plans():
    """A linear model run by SuccessiveLinearizationMPC = MPC on the linear problem."""
    model = msmpc.NonlinearSystem(functools.partial(_oscillator, 0.0), 2, 1, 1)
    gains, kwargs, Ac = OSC_GAINS, OSC_PROBLEM, OSC_A
    linear = [msmpc.LinearSystem(Ac, [[0.0], [g]]).discretize(0.1) for g in gains[:, 0]]
    reference = msmpc.MPC(msmpc.MultiStageProblem(linear, **kwargs), initial_input=[0.0])
    problem = msmpc.MultiStageProblem(
        model.linearize_scenarios([1.0, 1.0], [0.3], gains, dt=0.1), **kwargs
    )
    sl = msmpc.SuccessiveLinearizationMPC(
        model, problem, parameters=gains, dt=0.1, initial_input=[0.0]
    )
    plant = msmpc.LinearSystem(Ac, [[0.0], [1.0]]).discretize(0.1)
    a = msmpc.closed_loop(plant, reference, [1.0, 0.0], 15)
    b = msmpc.closed_loop(plant, sl, [1.0, 0.0], 15)
    np.testing.assert_allclose(b.u, a.u, atol=1e-7)
    np.testing.assert_allclose(b.x, a.x, atol=1e-7)
    ws = sl.mpc.workspaces[(10, False)]
    assert ws.n_setups == 1 and ws.n_updates >= 14  # new matrices, same factorisation pattern


@pytest.mark.parametrize("differentiation", ["auto", "central"])
def test_linearize_many_equals_linearize(differentiation):
    model = msmpc.NonlinearSystem(cstr.rhs, 4, 2, 2, differentiation=differentiation)
    params = cstr.parameter_grid()
    x = np.tile(cstr.X0, (9, 1)) + np.linspace(0, 1, 9)[:, None]
    u = np.tile([20.0, -1000.0], (9, 1))
    many = model.linearize_many(x, u, params, dt=cstr.DT)
    for i, p in enumerate(params):
        one = model.linearize(x[i], u[i], p, dt=cstr.DT)
        for got, want in ((many[i].A, one.A), (many[i].B, one.B), (many[i].c, one.c)):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    assert model._batch_ok == [True]


@pytest.mark.parametrize("method", ["zoh", "euler", "collocation", "rk4"])
def test_linearize_arrays_are_linearize_many_stacked(method):
    model = msmpc.NonlinearSystem(cstr.rhs, 4, 2, 2)
    params = cstr.parameter_grid()
    x = np.tile(cstr.X0, (9, 1)) + np.linspace(0, 1, 9)[:, None]
    u = np.tile([20.0, -1000.0], (9, 1))
    many = model.linearize_many(x, u, params, dt=cstr.DT, method=method)
    A, B, c = model.linearize_arrays(x, u, params, dt=cstr.DT, method=method)
    assert A.shape == (9, 4, 4) and B.shape == (9, 4, 2) and c.shape == (9, 4)
    assert not (A.flags.writeable or B.flags.writeable or c.flags.writeable)
    for i, m in enumerate(many):
        assert m.method == method
        np.testing.assert_array_equal(A[i], m.A)
        np.testing.assert_array_equal(B[i], m.B)
        np.testing.assert_array_equal(c[i], np.zeros(4) if m.c is None else m.c)
        # and the model is exact at its point: A x + B u + c is the step map there
        step = model.linearize(x[i], u[i], params[i], dt=cstr.DT, method=method)
        np.testing.assert_allclose(A[i] @ x[i] + B[i] @ u[i] + c[i],
                                   step.A @ x[i] + step.B @ u[i] + step.c, rtol=1e-9)  # fmt: skip


def test_linearize_arrays_of_a_discrete_model():
    model = msmpc.NonlinearSystem(lambda x, u, p: 0.9 * x + np.sin(x) * u[0], 2, 1, dt=0.5)
    x, u = np.array([[0.1, 0.2], [0.3, -0.4]]), np.array([[1.0], [2.0]])
    A, B, c = model.linearize_arrays(x, u)
    for i in range(2):
        one = model.linearize(x[i], u[i])
        np.testing.assert_allclose(A[i], one.A, rtol=1e-13)
        np.testing.assert_allclose(B[i], one.B, rtol=1e-13)
        np.testing.assert_allclose(A[i] @ x[i] + B[i] @ u[i] + c[i], model.evaluate(x[i], u[i]))


def test_batched_linearisation_checks_the_parameters_once():
    model = msmpc.NonlinearSystem(cstr.rhs, 4, 2, 2)
    x, u = np.tile(cstr.X0, (3, 1)), np.tile([20.0, -1000.0], (3, 1))
    _bad(lambda: model.linearize_arrays(x, u, dt=cstr.DT), "n_params = 2: pass parameters")
    _bad(lambda: model.linearize_arrays(x, u, np.ones((2, 2)), dt=cstr.DT),
         r"parameters must have shape \(3, 2\) or \(2,\)", msmpc.ShapeError)  # fmt: skip
    _bad(lambda: model.linearize_many(x, u, [[1.0, np.nan]], dt=cstr.DT), "parameters contains NaN")
    one = model.linearize_arrays(x, u, [1.0, 1.0], dt=cstr.DT)  # one vector for every point
    np.testing.assert_array_equal(one[0][0], one[0][2])
    free = msmpc.NonlinearSystem(lambda x, u, p: -x, 2, 1)
    _bad(lambda: free.linearize_many(np.zeros((2, 2)), np.zeros((2, 1)), [[1.0], [2.0]], dt=0.1),
         "n_params = 0")  # fmt: skip


def test_batch_expm_matches_scipy():
    rng = np.random.default_rng(3)
    for scale in (1e-3, 0.4, 3.0, 20.0):
        M = rng.standard_normal((4, 6, 6)) * scale
        got = _batch_expm(M)
        for i in range(4):
            want = scipy.linalg.expm(M[i])
            assert np.abs(got[i] - want).max() <= 1e-12 * np.abs(want).max()


def test_continuous_plant_matches_the_exact_solution_of_a_linear_ode():
    A = np.array([[0.0, 1.0], [-4.0, -0.2]])
    B = np.array([[0.0], [1.0]])
    plant = msmpc.ContinuousPlant(lambda x, u, p: A @ x + B @ u, 0.3)
    exact = msmpc.LinearSystem(A, B).discretize(0.3, "zoh")
    x, u = np.array([1.0, -0.5]), np.array([0.7])
    np.testing.assert_allclose(plant(x, u, 0), exact.step(x, u), rtol=1e-7, atol=1e-9)


def test_continuous_plant_noise_is_seeded_per_step():
    plant = msmpc.ContinuousPlant(lambda x, u, p: -x, 0.1, process_noise=[0.1, 0.2], seed=4)
    a = plant([1.0, 1.0], [0.0], 7)
    assert np.array_equal(a, plant([1.0, 1.0], [0.0], 7))
    assert not np.array_equal(a, plant([1.0, 1.0], [0.0], 8))


def test_cstr_successive_linearisation_closed_loop_is_feasible():
    ctrl = cstr.build_controller()
    res = msmpc.closed_loop(cstr.true_plant(), ctrl, cstr.X0, 6, reference=cstr.x_reference())
    assert set(res.status) == {"optimal"}
    assert np.all(res.u >= cstr.U_MIN) and np.all(res.u <= cstr.U_MAX)
    assert len(ctrl.linearize_time) == 6
    traj = cstr.build_controller("trajectory")
    res_t = msmpc.closed_loop(cstr.true_plant(), traj, cstr.X0, 3, reference=cstr.x_reference())
    assert set(res_t.status) == {"optimal"}
    # per-stage models along the last plan shifted by one stage, one sequence per scenario
    seqs = traj.problem.systems
    assert len(seqs) == 9 and all(len(seq) == cstr.HORIZON for seq in seqs)
    before = traj.mpc.last_step()
    traj.mpc.update_systems(traj._systems_along_plan())
    xs = before.solution.variable(before.qp.index.x)
    us = before.solution.variable(before.qp.index.u)
    for s, p in ((0, traj.parameters[0]), (8, traj.parameters[8])):
        for k, node in ((0, 1), (7, 8), (cstr.HORIZON - 1, cstr.HORIZON - 1)):
            want = traj.model.linearize(xs[s, node], us[s, node], p, dt=cstr.DT)
            got = traj.problem.systems[s][k]
            np.testing.assert_allclose(got.A, want.A, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(got.B, want.B, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(got.c, want.c, rtol=1e-9, atol=1e-9)


def test_dynamics_offset_equals_the_problem_with_that_affine_term():
    base = msmpc.LinearSystem([[0.0, 1.0], [-1.0, -0.5]], [[0.0], [1.0]]).discretize(0.2)
    offset = np.array([0.05, -0.02])
    kw = dict(
        horizon=8, u_min=-1, u_max=1, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)),
    )  # fmt: skip
    shifted = msmpc.DiscreteSystem(base.A, base.B, c=offset)
    a = msmpc.MPC(msmpc.MultiStageProblem([base], **kw)).step([1.0, 0.0], dynamics_offset=offset)
    b = msmpc.MPC(msmpc.MultiStageProblem([shifted], **kw)).step([1.0, 0.0])
    np.testing.assert_allclose(a, b, atol=1e-8)


def _bad(call, match, error=msmpc.MSMPCError):
    with pytest.raises(error, match=match):
        call()


def test_bad_models_give_clear_errors():
    wrong = msmpc.NonlinearSystem(lambda x, u, p: np.zeros(3), 2, 1)
    _bad(lambda: wrong.linearize([0, 0], [0], dt=0.1), r"shape \(3,\)", msmpc.ModelError)
    nan = msmpc.NonlinearSystem(lambda x, u, p: np.array([np.nan, 0.0]), 2, 1)
    _bad(lambda: nan.evaluate([0, 0], [0]), "not finite", msmpc.ModelError)
    none = msmpc.NonlinearSystem(lambda x, u, p: None, 2, 1)
    _bad(lambda: none.evaluate([0, 0], [0]), "None", msmpc.ModelError)
    bad_jac = msmpc.NonlinearSystem(
        lambda x, u, p: x, 2, 1, jacobian=lambda x, u, p: (np.full((2, 2), np.inf), np.ones(2))
    )
    _bad(lambda: bad_jac.jacobians([0, 0], [0]), "not finite", msmpc.ModelError)
    raising = msmpc.NonlinearSystem(lambda x, u, p: 1 / 0, 2, 1)
    _bad(lambda: raising.evaluate([0, 0], [0]), "ZeroDivisionError", msmpc.ModelError)
    ok = msmpc.NonlinearSystem(lambda x, u, p: -x, 2, 1)
    _bad(lambda: ok.linearize([0, 0], [0]), "continuous.*pass dt")
    _bad(lambda: ok.linearize([0, 0], [0], dt=-1.0), "dt must be")
    _bad(lambda: ok.linearize([0, 0, 0], [0], dt=0.1), r"x must have shape \(2,\)")
    _bad(lambda: msmpc.NonlinearSystem(lambda x, u, p: x, 2, 1, dt=0), "dt must be")
    _bad(lambda: msmpc.NonlinearSystem("f", 2, 1), "f must be callable")
    _bad(lambda: msmpc.NonlinearSystem(lambda x, u, p: x, 0, 1), "nx must be")
    _bad(lambda: ok.evaluate([0, 0], [0], p=[1.0]), "n_params = 0")
    _bad(lambda: msmpc.NonlinearSystem(_f, 2, 2, 1).evaluate(X, U), "pass p")
    _bad(lambda: ok.linearize_many(np.zeros((3, 3)), np.zeros((3, 1)), dt=0.1), r"\(n, 2\)")
    _bad(lambda: ok.linearize_many(np.zeros((3, 2)), np.zeros((2, 1)), dt=0.1), "3 points")


def test_failed_ode_solve_is_a_model_error():
    blow_up = msmpc.ContinuousPlant(lambda x, u, p: x**3, 1.0, method="RK45")
    _bad(lambda: blow_up([10.0], [0.0], 3), "ContinuousPlant step 3", msmpc.ModelError)
    _bad(lambda: msmpc.ContinuousPlant(lambda x, u, p: x, 0.1, method="Euler"), "method")
    _bad(lambda: msmpc.ContinuousPlant(lambda x, u, p: x, -0.1), "dt must be")
    _bad(lambda: msmpc.ContinuousPlant(lambda x, u, p: x, 0.1, rtol=0), "rtol")
    nan_plant = msmpc.ContinuousPlant(lambda x, u, p: np.array([np.nan]), 0.1)
    _bad(lambda: nan_plant([1.0], [0.0], 0), "ContinuousPlant step 0", msmpc.ModelError)
    wrong_u = msmpc.ContinuousPlant(lambda x, u, p: np.array([x[1], u[1]]), 0.1)
    _bad(lambda: wrong_u([0.0, 0.0], [1.0], 0), "IndexError", msmpc.ModelError)
    noisy = msmpc.ContinuousPlant(lambda x, u, p: -x, 0.1, process_noise=[1.0, 2.0, 3.0])
    _bad(lambda: noisy([0.0, 0.0], [0.0], 0), "process_noise has shape", msmpc.ShapeError)


def test_successive_linearisation_bad_setup():
    m = cstr.model()
    problem = cstr.build_problem(
        m.linearize_scenarios(cstr.X0, cstr.U0, cstr.parameter_grid()[:3], dt=cstr.DT)
    )
    _bad(
        lambda: msmpc.SuccessiveLinearizationMPC(
            m, problem, parameters=cstr.parameter_grid(), dt=cstr.DT, initial_input=cstr.U0
        ),
        "3 systems but there are 9",
    )
    _bad(
        lambda: msmpc.SuccessiveLinearizationMPC(
            m, problem, parameters=cstr.parameter_grid()[:3], dt=cstr.DT, initial_input=None
        ),
        "initial_input",
    )
    _bad(
        lambda: msmpc.SuccessiveLinearizationMPC(
            m, problem, parameters=cstr.parameter_grid()[:3], dt=cstr.DT, initial_input=cstr.U0,
            linearization="sometimes",
        ),
        "linearization must be",
    )  # fmt: skip


def test_successive_linearisation_agrees_across_solver_paths():
    """Sparse PIQP, condensed DAQP and auto give the same nonlinear closed loop."""
    model = msmpc.NonlinearSystem(functools.partial(_oscillator, 0.1), 2, 1, 1)
    gains, kw = OSC_GAINS, OSC_PROBLEM
    plant = msmpc.ContinuousPlant(model, 0.1, p=[1.0])
    inputs = {}
    for solver in ("piqp", "daqp", "auto"):
        problem = msmpc.MultiStageProblem(
            model.linearize_scenarios([1.0, 1.0], [0.3], gains, dt=0.1), **kw
        )
        ctrl = msmpc.SuccessiveLinearizationMPC(
            model, problem, parameters=gains, dt=0.1, initial_input=[0.0], solver=solver
        )
        res = msmpc.closed_loop(plant, ctrl, [1.0, 0.0], 15)
        assert set(res.status) == {"optimal"}
        inputs[solver] = res.u
    np.testing.assert_allclose(inputs["daqp"], inputs["piqp"], atol=1e-6)
    np.testing.assert_allclose(inputs["auto"], inputs["piqp"], atol=1e-6)


def test_dynamics_offset_against_the_independent_formulation():
    """Per-scenario offsets of one solve = the Clarabel reference QP with those affine terms."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from reference_qp import Spec, solve_reference

    rng = np.random.default_rng(5)
    A = [np.eye(2) + 0.1 * rng.standard_normal((2, 2)) for _ in range(2)]
    B = [rng.standard_normal((2, 1)) for _ in range(2)]
    offset = 0.1 * rng.standard_normal((2, 2))
    N, Q, R = 6, np.eye(2), np.array([[0.5]])
    problem = msmpc.MultiStageProblem(
        [msmpc.DiscreteSystem(A[i], B[i]) for i in range(2)], N, robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=R), terminal_cost=msmpc.QuadraticCost(Q=Q),
        u_min=-0.4, u_max=0.4,
    )  # fmt: skip
    x0 = np.array([1.0, -0.5])
    u = msmpc.MPC(problem, solver="piqp").step(x0, dynamics_offset=offset)
    spec = Spec(A=A, B=B, c=list(offset), E=None, W=None, N=N, r=1, Q=Q, R=R, QN=Q,
                u_min=np.full((N, 1), -0.4), u_max=np.full((N, 1), 0.4))  # fmt: skip
    _, u_ref, _ = solve_reference(spec, x0)
    np.testing.assert_allclose(u, u_ref[0, 0], atol=1e-6)


def test_bad_input_to_the_new_problem_and_condensing_helpers():
    from msmpc.model.nonlinear import parameter_values
    from msmpc.problem.prediction import stacked_terminal_map
    from msmpc.qp.equilibration import equilibrate

    one = msmpc.DiscreteSystem([[1.0]], [[1.0]])
    mpc = msmpc.MPC(msmpc.MultiStageProblem([one], 3))
    _bad(lambda: mpc.update_systems([msmpc.DiscreteSystem(np.eye(2), [[1.0], [0.0]])]),
         "same structure")  # fmt: skip
    _bad(lambda: mpc.update_systems([one, one]), "same structure")
    _bad(lambda: msmpc.MultiStageProblem([one], 3).with_systems("x"), "sequence")
    _bad(lambda: stacked_terminal_map(np.zeros((2, 2, 2)), np.zeros((2, 2, 1)), horizon=0),
         "horizon")  # fmt: skip
    _bad(lambda: stacked_terminal_map("a", np.zeros((2, 2, 1)), horizon=3), "A must be numeric")
    _bad(lambda: stacked_terminal_map(np.zeros((2, 2, 2)), np.zeros((3, 2, 1)), horizon=3),
         "B")  # fmt: skip
    _bad(lambda: parameter_values([[1.0, 2.0, 3.0]], 2), r"n_params=2")
    _bad(lambda: parameter_values(None, 2), "pass parameters")
    _bad(lambda: msmpc.experiments.tree_size("p"), "MultiStageProblem")
    small = msmpc.qp.assemble(msmpc.MultiStageProblem([one], 3))
    other = msmpc.qp.assemble(msmpc.MultiStageProblem([one], 4))
    _bad(lambda: equilibrate(small).rescaled(other), "same shapes")
    model = msmpc.NonlinearSystem(lambda x, u, p: -x, 1, 1)
    _bad(lambda: msmpc.ExtendedKalmanFilter(model, 1e-3, 1e-2, [[1.0]]), "pass dt")
    _bad(lambda: msmpc.ExtendedKalmanFilter(model, 1e-3, 1e-2, [[1.0]], dt=0.1, method="x"),
         "method")  # fmt: skip
    _bad(lambda: msmpc.ExtendedKalmanFilter("m", 1e-3, 1e-2, [[1.0]]), "NonlinearSystem")
    _bad(lambda: msmpc.ExtendedKalmanFilter(model, 1e-3, 0.0, [[1.0]], dt=0.1), "definite")
