"""The linear-MPC vocabulary against an independent formulation and against theory."""

import numpy as np
import pytest
from conftest import random_affine_systems
from reference_qp import Spec, solve_reference

import msmpc


def random_instance(seed, robust_horizon=1, branching="delayed", n_sys=2, N=5, **features):
    """A random feasible problem with every feature on, as (msmpc problem, Spec, data)."""
    rng = np.random.default_rng(seed)
    nx, nu, nw = 3, 2, 1
    A, B, c, E = random_affine_systems(rng, n_sys, nx, nu, nw)
    W = np.array([[-1.0], [1.0]]) if features.get("disturbance", True) else None
    M = rng.normal(size=(nx, nx))
    Q = M @ M.T + 0.2 * np.eye(nx)
    R = np.eye(nu) * rng.uniform(0.2, 1.0)
    S = 0.05 * rng.normal(size=(nx, nu))
    Rd = np.eye(nu) * 0.3
    q, rl = rng.normal(size=nx), rng.normal(size=nu)
    QN = 2.0 * np.eye(nx)
    u_max = np.tile([1.0, 1.2], (N, 1)) + 0.2 * rng.random((N, nu))
    u_min = -u_max
    x_max = np.full((N, nx), 3.0)
    x_max[:, 0] = np.linspace(3.0, 2.0, N)
    x_min = -np.full((N, nx), 3.0)
    F = rng.normal(size=(2, nx))
    G = rng.normal(size=(2, nu))
    mixed = msmpc.LinearConstraint(F, G, lower=[-2.0, -np.inf], upper=[2.0, 1.5], name="mixed")
    state_row = msmpc.LinearConstraint(F[:1], None, upper=[1.0], soft=True, name="soft_state")
    H = np.vstack([np.eye(nx), -np.eye(nx)])
    h = np.full(2 * nx, 2.5)
    du = np.array([0.6, 0.8])
    ch = features.get("control_horizon")
    spec = Spec(
        A=A, B=B, c=c, E=E, W=W, N=N,
        r={None: 0, "full": N}.get(robust_horizon, robust_horizon),
        stagewise=branching == "stagewise",
        Q=Q, R=R, S=S, Rd=Rd, q=q, rl=rl, QN=QN,
        u_min=u_min, u_max=u_max, x_min=x_min, x_max=x_max,
        rows=[(F, G, np.array([-2.0, -np.inf]), np.array([2.0, 1.5]), False),
              (F[:1], None, np.array([-np.inf]), np.array([1.0]), True)],
        terminal_H=H, terminal_h=h, du_min=-du, du_max=du, control_horizon=ch,
    )  # fmt: skip
    systems = [msmpc.DiscreteSystem(A[i], B[i], c=c[i], E=E[i]) for i in range(n_sys)]
    problem = msmpc.MultiStageProblem(
        systems=systems,
        horizon=N,
        robust_horizon=robust_horizon,
        branching=branching,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=R, S=S, R_delta=Rd, q=q, r=rl),
        terminal_cost=msmpc.QuadraticCost(Q=QN),
        u_min=u_min,
        u_max=u_max,
        x_min=x_min[None],  # (1, N, nx): per stage, unambiguous whatever S
        x_max=x_max[None],
        disturbance=msmpc.Box([-1.0], [1.0]) if W is not None else None,
        constraints=[mixed, state_row],
        terminal_set=msmpc.Polytope(H, h),
        du_min=-du,
        du_max=du,
        control_horizon=ch,
    )
    data = dict(
        x0=0.3 * rng.normal(size=nx),
        x_ref=0.5 * rng.normal(size=(N + 1, nx)),
        u_ref=0.2 * rng.normal(size=(N, nu)),
        u_prev=0.3 * rng.normal(size=nu),
    )
    return problem, spec, data


CASES = [
    (rh, br)
    for rh in (None, 0, 1, 2, "full")
    for br in ("delayed", "stagewise")
    if not (br == "stagewise" and rh in (None, 0))
]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("robust_horizon, branching", CASES)
def test_every_term_matches_independent_formulation(seed, robust_horizon, branching):
    N = 3 if branching == "stagewise" else 5  # stagewise "full": 4**N scenarios
    problem, spec, data = random_instance(seed, robust_horizon, branching, N=N)
    plan = msmpc.solve(problem, **data)
    assert plan.is_optimal(1e-6)
    obj, u, _x = solve_reference(spec, data["x0"], data["x_ref"], data["u_ref"], data["u_prev"])
    assert plan.objective == pytest.approx(obj, rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(plan.u, u, atol=2e-5)
    # the stated cost, evaluated from the definition, equals the QP objective (+ penalties)
    penalty = problem.soft_penalty * plan.slack.sum()
    assert plan.weights @ plan.scenario_costs + penalty == pytest.approx(
        plan.objective, rel=1e-9, abs=1e-9
    )


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("robust_horizon", [1, 2, "full"])
def test_control_horizon_matches_independent_formulation(seed, robust_horizon):
    problem, spec, data = random_instance(seed, robust_horizon, control_horizon=2)
    plan = msmpc.solve(problem, **data)
    obj, _u, _ = solve_reference(spec, data["x0"], data["x_ref"], data["u_ref"], data["u_prev"])
    assert plan.objective == pytest.approx(obj, rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(plan.u[:, 2:], plan.u[:, 1:2].repeat(3, axis=1), atol=1e-8)


def test_other_backend_agrees_on_full_vocabulary():
    problem, _, data = random_instance(7, 2)
    ref = msmpc.solve(problem, **data)
    other = msmpc.solve(
        problem,
        **data,
        solver="clarabel",
        solver_options={"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    )
    assert other.objective == pytest.approx(ref.objective, rel=1e-6)


# --- theory -------------------------------------------------------------------------------
SYS = msmpc.LinearSystem([[0, 1], [-2.0, -0.3]], [[0], [1.0]])


def base_problem(**kw):
    opts = dict(
        systems=[SYS.discretize(0.1)],
        horizon=12,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=5 * np.eye(2)),
        u_min=-1.0,
        u_max=1.0,
        x_min=-4.0,
        x_max=4.0,
    )
    opts.update(kw)
    return msmpc.MultiStageProblem(**opts)


def test_single_disturbance_vertex_is_the_nominal_affine_problem():
    E, w = np.array([[0.0], [1.0]]), 0.4
    with_set = base_problem(
        systems=[msmpc.DiscreteSystem(*_ab(), E=E)], disturbance=msmpc.Box([w], [w])
    )
    nominal = base_problem(systems=[msmpc.DiscreteSystem(*_ab(), c=E[:, 0] * w)])
    a, b = msmpc.solve(with_set, [1.0, 0.0]), msmpc.solve(nominal, [1.0, 0.0])
    assert with_set.n_scenarios == 1
    np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    assert a.objective == pytest.approx(b.objective, rel=1e-10)


def _ab():
    d = SYS.discretize(0.1)
    return d.A, d.B


def test_affine_term_equals_augmented_state_formulation():
    c = np.array([0.05, -0.2])
    A, B = _ab()
    affine = base_problem(systems=[msmpc.DiscreteSystem(A, B, c=c)], x_min=None, x_max=None)
    Aa = np.block([[A, c[:, None]], [np.zeros((1, 2)), np.ones((1, 1))]])
    Ba = np.vstack([B, [[0.0]]])
    Qa = np.zeros((3, 3))
    Qa[:2, :2] = np.eye(2)
    QN = np.zeros((3, 3))
    QN[:2, :2] = 5 * np.eye(2)
    augmented = base_problem(
        systems=[msmpc.DiscreteSystem(Aa, Ba)],
        stage_cost=msmpc.QuadraticCost(Q=Qa, R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=QN),
        x_min=None,
        x_max=None,
    )
    a = msmpc.solve(affine, [1.0, 0.0])
    b = msmpc.solve(augmented, [1.0, 0.0, 1.0])
    np.testing.assert_allclose(a.u, b.u, atol=1e-8)
    np.testing.assert_allclose(a.x, b.x[:, :, :2], atol=1e-8)


def test_zoh_of_affine_ode_matches_simulation():
    from scipy.integrate import solve_ivp

    sys_c = msmpc.LinearSystem([[0, 1], [-2.0, -0.3]], [[0], [1.0]], c=[0.1, -0.5], E=[[0], [2]])
    d = sys_c.discretize(0.2, "zoh")
    x, u, w = np.array([0.3, -0.1]), np.array([0.7]), np.array([0.25])
    sol = solve_ivp(
        lambda t, z: sys_c.A @ z + sys_c.B @ u + sys_c.c + sys_c.E @ w,
        (0, 0.2),
        x,
        rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(d.step(x, u, w=w), sol.y[:, -1], atol=1e-10)


def test_control_horizon_N_is_no_blocking():
    a = msmpc.solve(base_problem(control_horizon=12), [1.0, 0.0])
    b = msmpc.solve(base_problem(), [1.0, 0.0])
    np.testing.assert_allclose(a.u, b.u, atol=1e-9)


def test_move_blocking_holds_inputs_within_blocks():
    plan = msmpc.solve(base_problem(move_blocking=[2, 3, 7]), [1.0, 0.0])
    u = plan.u[0, :, 0]
    assert np.allclose(u[0:2], u[0]) and np.allclose(u[2:5], u[2]) and np.allclose(u[5:], u[5])


def test_rate_penalty_to_zero_reproduces_plain_answer():
    plain = msmpc.solve(base_problem(), [1.0, 0.0])
    small = base_problem(stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]], R_delta=[[1e-12]]))
    tiny = msmpc.solve(small, [1.0, 0.0], u_prev=[0.3])
    np.testing.assert_allclose(tiny.u, plain.u, atol=1e-6)


def test_zero_reference_is_todays_cost():
    plain = msmpc.solve(base_problem(), [1.0, 0.0])
    ref = msmpc.solve(base_problem(), [1.0, 0.0], x_ref=np.zeros(2), u_ref=np.zeros(1))
    assert ref.objective == plain.objective
    np.testing.assert_array_equal(ref.u, plain.u)


def test_setpoint_objective_includes_constant_terms():
    prob = base_problem(x_min=None, x_max=None, u_min=None, u_max=None)
    x_ref = np.array([0.5, 0.0])
    u_ss = np.array([1.0])  # steady input: 2 * 0.5 = u
    plan = msmpc.solve(prob, x_ref, x_ref=x_ref, u_ref=u_ss)
    # starting at the steady state, tracking the steady input costs nothing
    assert abs(plan.objective) < 1e-10
    np.testing.assert_allclose(plan.u[0, :, 0], 1.0, atol=1e-7)


def test_rate_bounds_hold_against_previous_input():
    prob = base_problem(du_min=-0.1, du_max=0.1)
    plan = msmpc.solve(prob, [2.0, 0.0], u_prev=[0.5])
    steps = np.diff(np.concatenate([[0.5], plan.u[0, :, 0]]))
    assert np.all(np.abs(steps) <= 0.1 + 1e-7)
    free = msmpc.solve(prob, [2.0, 0.0])  # no u_prev: no k = 0 limit
    assert np.all(np.abs(np.diff(free.u[0, :, 0])) <= 0.1 + 1e-7)


def test_robust_horizon_monotone_with_full_vocabulary():
    objs = []
    for rh in (None, 1, 2, "full"):
        problem, _, data = random_instance(4, rh, N=3)
        objs.append(msmpc.solve(problem, **data).objective)
    assert all(a <= b + 1e-7 for a, b in zip(objs, objs[1:])), objs


def test_scenario_count_and_order_with_disturbance():
    problem, _, _ = random_instance(0, 1)
    assert problem.n_scenarios == 4  # 2 systems x 2 disturbance vertices
    # scenario s = i * n_w + j: offsets of scenario 1 use system 0, vertex w = +1
    E0 = problem.resolved.dynamics.E[0, 0]
    np.testing.assert_allclose(problem.c[1, 0] - problem.c[0, 0], E0 @ [2.0], atol=1e-12)
    stagewise, _, _ = random_instance(0, 2, "stagewise")
    assert stagewise.n_scenarios == 16


# --- online data ------------------------------------------------------------------------
def _qp_arrays(qp):
    return [qp.P.data, qp.P.indices, qp.q, qp.A.data, qp.b, qp.G.data, qp.h, qp.lb, qp.ub]


@pytest.mark.parametrize("options, exact", [({"preconditioner_iter": 0}, True), ({}, False)])
def test_online_update_is_a_fresh_assembly(options, exact):
    problem, _, data = random_instance(3, 1)
    mpc = msmpc.MPC(problem, solver_options=options)
    x0 = data["x0"]
    mpc.step(x0, u_prev=data["u_prev"])  # first step: a set-up
    for k in range(3):
        x = x0 * (0.5 + 0.2 * k)
        x_ref = data["x_ref"] * (1 + k)
        u_prev = data["u_prev"] * (1 - 0.3 * k)
        online = dict(u_prev=u_prev, x_ref=x_ref, u_ref=data["u_ref"])
        mpc.step(x, **online)
        updated_qp = mpc.last_step().qp
        fresh_qp = msmpc.qp.step_qp(
            msmpc.qp.assemble(problem), msmpc.qp.step_data(problem, x, **online)
        )
        for a, b in zip(_qp_arrays(updated_qp), _qp_arrays(fresh_qp)):
            np.testing.assert_array_equal(a, b)  # the data path is exact
        fresh = msmpc.solve(problem, x, **online, solver_options=options)
        if exact:  # without PIQP's re-computed preconditioner the solve is bitwise too
            np.testing.assert_array_equal(mpc.last_plan.z, fresh.z)
        else:  # PIQP's update() re-scales its data: agreement at rounding level
            np.testing.assert_allclose(mpc.last_plan.z, fresh.z, rtol=0, atol=1e-10)
    ws = next(iter(mpc.workspaces.values()))
    assert ws.n_setups == 1 and ws.n_updates >= 3


def test_online_bounds_and_disturbance_update():
    problem, _, data = random_instance(5, 1)
    lo, up = problem.input_bounds
    new = {"u_max": up * 0.5, "u_min": lo * 0.5}
    mpc = msmpc.MPC(problem)
    u = mpc.step(data["x0"], bounds=new, disturbance_bounds=([-0.5], [0.5]))
    fresh = msmpc.solve(problem, data["x0"], bounds=new, disturbance_bounds=([-0.5], [0.5]))
    np.testing.assert_array_equal(u, np.clip(fresh.u[0, 0], lo[0] * 0.5, up[0] * 0.5))
    assert np.all(np.abs(fresh.u) <= np.abs(up) * 0.5 + 1e-6)


def test_mpc_uses_last_applied_input_as_u_prev():
    prob = base_problem(du_min=-0.05, du_max=0.05)
    mpc = msmpc.MPC(prob)
    u0 = mpc.step([2.0, 0.0])
    u1 = mpc.step([1.9, -0.1])
    assert abs(u1[0] - u0[0]) <= 0.05 + 1e-7


def test_shrinking_mode_slices_whole_horizon_reference():
    prob = base_problem()
    x_ref = np.column_stack([np.linspace(0, 1, 13), np.zeros(13)])
    mpc = msmpc.MPC(prob, mode="shrinking")
    mpc.step([0.0, 0.0], x_ref=x_ref)
    mpc.step([0.0, 0.0], x_ref=x_ref)
    tail = msmpc.solve(prob.shrink(1), [0.0, 0.0], x_ref=x_ref[1:], u_prev=mpc.records and None)
    assert mpc.last_plan.objective == pytest.approx(tail.objective, rel=1e-9)


def test_closed_loop_records_reference_and_disturbance():
    prob = base_problem()
    plant = msmpc.DiscreteSystem(*_ab(), E=[[0.0], [0.1]])
    ref = np.column_stack([np.r_[np.zeros(20), np.full(30, 0.5)], np.zeros(50)])
    res = msmpc.closed_loop(
        plant,
        msmpc.MPC(prob),
        [0.0, 0.0],
        40,
        reference=ref,
        disturbance=lambda k: np.array([0.2 if k > 25 else 0.0]),
    )
    assert res.x_ref.shape == (40, 2) and res.disturbance.shape == (40, 1)
    np.testing.assert_array_equal(res.x_ref[:, 0], ref[:40, 0])
    assert abs(res.x[5, 0]) < 1e-9  # change not yet in the 12-step preview
    assert res.x[-1, 0] > 0.3  # follows the new setpoint


BAD = [
    ("c shape", lambda: msmpc.DiscreteSystem(np.eye(2), [[0], [1]], c=[1.0]), r"c must have shape \(2,\)"),
    ("E rows", lambda: msmpc.DiscreteSystem(np.eye(2), [[0], [1]], E=[[1.0]]), r"E must have shape \(2, nw\)"),
    ("c nan", lambda: msmpc.LinearSystem(np.eye(2), [[0], [1]], c=[np.nan, 0]), "c contains NaN"),
    ("disturbance without E", lambda: base_problem(disturbance=msmpc.Box([0.0], [1.0])), "no system has a disturbance matrix E"),
    ("disturbance type", lambda: base_problem(disturbance=[0, 1]), "disturbance must be a Box"),
    ("constraint rows", lambda: msmpc.LinearConstraint(np.ones((2, 2)), np.ones((3, 1)), upper=1), "must have the same rows"),
    ("constraint lower > upper", lambda: msmpc.LinearConstraint(np.ones((1, 2)), lower=2, upper=1), "lower > upper"),
    ("constraint no bound", lambda: msmpc.LinearConstraint(np.ones((1, 2))), "has no finite bound"),
    ("constraint F cols", lambda: base_problem(constraints=[msmpc.LinearConstraint(np.ones((1, 3)), upper=1)]), r"F must have shape \(1, 2\)"),
    ("constraint stages", lambda: base_problem(constraints=[msmpc.LinearConstraint(np.ones((1, 2)), upper=1, stages=[0])]), r"stages must lie in \[1, 12\]"),
    ("terminal set dim", lambda: base_problem(terminal_set=msmpc.Box([0.0], [1.0]).to_polytope()), "terminal_set\\[0\\] has dimension 1"),
    ("terminal set count", lambda: base_problem(terminal_set=[msmpc.Box([0, 0], [1, 1]).to_polytope()] * 2), "sequence of 1 Polytope"),
    ("rate excludes zero", lambda: base_problem(du_min=0.1, du_max=0.5), "du_min <= 0 <= du_max"),
    ("rate nan", lambda: base_problem(du_max=np.nan), "du_max contains NaN"),
    ("control horizon", lambda: base_problem(control_horizon=13), r"control_horizon must lie in \[1, horizon=12\]"),
    ("blocking sum", lambda: base_problem(move_blocking=[2, 3]), "summing to horizon=12"),
    ("blocking and horizon", lambda: base_problem(move_blocking=[12], control_horizon=3), "not both"),
    ("tv bound shape", lambda: base_problem(u_max=np.ones((3, 1))), r"u_max must be a scalar or have shape \(1,\) or \(12, 1\)"),
    ("x_ref length", lambda: msmpc.solve(base_problem(), [0, 0], x_ref=np.zeros((5, 2))), r"x_ref must have shape \(2,\) or \(13, 2\)"),
    ("u_ref nan", lambda: msmpc.solve(base_problem(), [0, 0], u_ref=[np.nan]), "u_ref contains NaN"),
    ("u_prev shape", lambda: msmpc.solve(base_problem(), [0, 0], u_prev=[1.0, 2.0]), r"u_prev must have shape \(1,\)"),
    ("bounds key", lambda: msmpc.solve(base_problem(), [0, 0], bounds={"umax": 1}), "unknown key"),
    ("bounds finiteness", lambda: msmpc.solve(base_problem(), [0, 0], bounds={"u_max": np.inf}), "changes which entries are finite"),
    ("too many scenarios", lambda: base_problem(systems=[SYS.discretize(0.1)] * 4, robust_horizon=9, branching="stagewise"), "262144 scenarios.*max_scenarios=100000"),
    ("cross term dims", lambda: base_problem(stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[1.0]], S=np.ones((1, 1)))), r"stage_cost.S must have shape \(2, 1\)"),
    ("worst with R_delta", lambda: base_problem(objective="worst", stage_cost=msmpc.QuadraticCost(R_delta=[[1.0]])), "objective='worst' needs linear costs"),
    ("indefinite large scale", lambda: msmpc.QuadraticCost(Q=np.diag([1e12, -1.0])), "smallest eigenvalue is -1"),
]  # fmt: skip


@pytest.mark.parametrize("name, call, match", BAD, ids=[b[0] for b in BAD])
def test_bad_vocabulary_input_raises(name, call, match):
    with pytest.raises(msmpc.MSMPCError, match=match):
        call()


# --- outputs ------------------------------------------------------------------------------
def test_output_cost_with_identity_map_is_state_tracking():
    Qy = np.diag([3.0, 0.5])
    out = base_problem(
        stage_cost=msmpc.QuadraticCost(R=[[0.1]], C=np.eye(2), Q_y=Qy),
        terminal_cost=msmpc.QuadraticCost(C=np.eye(2), Q_y=5 * Qy),
    )
    state = base_problem(
        stage_cost=msmpc.QuadraticCost(Q=Qy, R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=5 * Qy),
    )
    ref = np.array([0.4, 0.0])
    a = msmpc.solve(out, [1.0, 0.0], y_ref=ref)
    b = msmpc.solve(state, [1.0, 0.0], x_ref=ref)
    np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    assert a.objective == pytest.approx(b.objective, rel=1e-10)


def test_output_cost_with_feedthrough_equals_hand_expanded_cost():
    C, D = np.array([[1.0, 0.5]]), np.array([[0.2]])
    Qy, qy, yr = np.array([[4.0]]), np.array([0.3]), 0.7
    out = base_problem(stage_cost=msmpc.QuadraticCost(R=[[0.1]], C=C, D=D, Q_y=Qy, q_y=qy))
    hand = base_problem(  # ½(Cx + Du − yr)ᵀQy(·) + qyᵀ(Cx + Du), written out by hand
        stage_cost=msmpc.QuadraticCost(
            Q=C.T @ Qy @ C,
            R=0.1 + D.T @ Qy @ D,
            S=C.T @ Qy @ D,
            q=C.T @ (qy - Qy @ [yr]),
            r=D.T @ (qy - Qy @ [yr]),
        )
    )
    a = msmpc.solve(out, [1.0, 0.0], y_ref=[yr])
    b = msmpc.solve(hand, [1.0, 0.0])
    np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    constant = 12 * 0.5 * Qy[0, 0] * yr**2  # the stated cost's constant over N = 12 stages
    assert a.objective == pytest.approx(b.objective + constant, rel=1e-9)
    assert a.scenario_costs[0] == pytest.approx(a.objective, rel=1e-9)


def test_output_constraint_is_a_linear_constraint():
    C, D = np.array([[1.0, 0.5]]), np.array([[0.2]])
    prob = base_problem(constraints=[msmpc.LinearConstraint(C, D, lower=-0.3, upper=0.3)])
    plan = msmpc.solve(prob, [0.2, 0.0])
    y = plan.x[0, :-1] @ C.T + plan.u[0] @ D.T
    assert np.all(np.abs(y) <= 0.3 + 1e-6)


OUTPUT_BAD = [
    ("Q_y without map", lambda: msmpc.QuadraticCost(Q_y=[[1.0]]), "needs the output map C"),
    ("C rows", lambda: msmpc.QuadraticCost(C=np.ones((2, 2)), Q_y=[[1.0]]), r"Q_y must have shape \(2, 2\)"),
    ("C cols", lambda: base_problem(stage_cost=msmpc.QuadraticCost(C=np.ones((1, 3)), Q_y=[[1.0]])), r"stage_cost.C must have shape \(1, 2\)"),
    ("Q_y indefinite", lambda: msmpc.QuadraticCost(C=np.ones((1, 2)), Q_y=[[-1.0]]), "Q_y must be positive semidefinite"),
    ("D in terminal", lambda: base_problem(terminal_cost=msmpc.QuadraticCost(D=[[1.0]], Q_y=[[1.0]])), "terminal cost"),
    ("y_ref without outputs", lambda: msmpc.solve(base_problem(), [0, 0], y_ref=[1.0]), "no cost of the problem has outputs"),
]  # fmt: skip


@pytest.mark.parametrize("name, call, match", OUTPUT_BAD, ids=[b[0] for b in OUTPUT_BAD])
def test_bad_output_input_raises(name, call, match):
    with pytest.raises(msmpc.MSMPCError, match=match):
        call()
