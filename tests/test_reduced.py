"""The reduced QP (unobserved states eliminated) against the tree QP and an independent one."""

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import random_affine_systems
from reference_qp import Spec, solve_reference

import msmpc
from msmpc.control.plan import Plan
from msmpc.errors import InfeasibleError, SolverError, ValidationError
from msmpc.qp.certificate import certify
from msmpc.qp.reduced import observed_states, reduce_qp
from msmpc.qp.stepping import step_data, step_qp
from msmpc.solvers.auto import prefers_reduced, reduction_pays
from msmpc.solvers.reduced_piqp import ReducedWorkspace

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from sasa_closed_loop import build as msc_problem


def terminal_instance(seed, robust_horizon=1, branching="delayed", N=6, soft=False):
    """A random terminal-cost tree (input costs, rates, rows on inputs only), and its Spec."""
    rng = np.random.default_rng(seed)
    nx, nu, n_sys = 3, 2, 2
    A, B, c, E = random_affine_systems(rng, n_sys, nx, nu, 1)
    R = np.eye(nu) * rng.uniform(0.05, 0.3)
    Rd = 0.2 * np.eye(nu)
    rl = 0.1 * rng.normal(size=nu)
    M = rng.normal(size=(nx, nx))
    QN = M @ M.T + np.eye(nx)
    u_max = np.tile([1.0, 1.2], (N, 1))
    G_in = rng.normal(size=(1, nu))
    H = np.vstack([np.eye(nx), -np.eye(nx)])
    h = np.full(2 * nx, 1.5)
    du = np.array([0.5, 0.7])
    spec = Spec(
        A=A, B=B, c=c, E=E, W=np.array([[-1.0], [1.0]]), N=N,
        r={None: 0, "full": N}.get(robust_horizon, robust_horizon),
        stagewise=branching == "stagewise", Q=np.zeros((nx, nx)), R=R, Rd=Rd, rl=rl, QN=QN,
        u_min=-u_max, u_max=u_max,
        rows=[(np.zeros((1, nx)), G_in, np.array([-1.0]), np.array([1.0]), False)],
        terminal_H=H, terminal_h=h, du_min=-du, du_max=du,
    )  # fmt: skip
    problem = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(A[i], B[i], c=c[i], E=E[i]) for i in range(n_sys)],
        horizon=N, robust_horizon=robust_horizon, branching=branching,
        stage_cost=msmpc.QuadraticCost(R=R, R_delta=Rd, r=rl),
        terminal_cost=msmpc.QuadraticCost(Q=QN), u_min=-u_max, u_max=u_max,
        disturbance=msmpc.Box([-1.0], [1.0]),
        constraints=[msmpc.LinearConstraint(None, G_in, lower=[-1.0], upper=[1.0])],
        terminal_set=msmpc.Polytope(H, h), du_min=-du, du_max=du, soft_terminal=soft,
    )  # fmt: skip
    return problem, spec, 0.4 * rng.normal(size=nx), 0.2 * rng.normal(size=nu)


CASES = [(1, "delayed"), (2, "delayed"), ("full", "delayed"), (1, "stagewise"), (2, "stagewise")]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("robust_horizon, branching", CASES)
@pytest.mark.parametrize("soft", [False, True])
def test_reduced_solution_matches_the_independent_formulation(
    seed, robust_horizon, branching, soft
):
    N = 4 if branching == "stagewise" else 6
    problem, spec, x0, u_prev = terminal_instance(seed, robust_horizon, branching, N, soft)
    qp = step_qp(msmpc.qp.assemble(problem), step_data(problem, x0, u_prev=u_prev))
    red = reduce_qp(qp)
    assert red.applies_to(qp) and prefers_reduced(qp)
    assert red.observed.size == qp.index.x.shape[0] * 3  # the terminal states
    # PIQP's default 1e-8 leaves some undecided constraints the certificate refuses (the
    # controller then asks the full QP): a tight reduced solve, judged on the reduced rows
    # and, mapped back, on the tree QP's own KKT conditions
    tight = {"eps_abs": 1e-12, "eps_rel": 1e-12, "eps_duality_gap_abs": 1e-12}
    sol = ReducedWorkspace(red, tight).solve(qp, qp.b)
    judged = certify(qp, qp.b, sol, 1e-5)
    assert judged.status == "optimal"
    plan = Plan.from_solution(problem, qp, qp.b, judged, "piqp", tol=1e-5)
    assert plan.is_optimal()
    assert plan.dual_residual < 1e-7 and plan.complementarity < 1e-5  # the tree QP's own KKT
    obj, u, _ = solve_reference(spec, x0, u_prev=u_prev)
    assert plan.objective == pytest.approx(obj, rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(plan.u, u, atol=2e-5)


@pytest.mark.parametrize("soft", [False, True])
def test_auto_solves_the_paper_msc_tree_reduced_with_the_same_closed_loop(soft):
    problem, plant = msc_problem(30)
    problem = problem.with_options(soft_terminal=soft)
    runs, ctrls = {}, {}
    for solver in ("auto", "piqp"):
        ctrls[solver] = ctrl = msmpc.MPC(problem, mode="shrinking", solver=solver)
        runs[solver] = msmpc.closed_loop(plant, ctrl, [0.0, 0.0], 30)
        assert ctrl.last_plan.is_optimal(1e-6)
    np.testing.assert_allclose(runs["auto"].x, runs["piqp"].x, atol=1e-6)
    np.testing.assert_allclose(runs["auto"].u, runs["piqp"].u, atol=1e-5)
    reduced = [k for k, h in ctrls["auto"].horizons.items() if h.reduction and h.reduction[2]]
    assert len(reduced) >= 20  # the long tails; the short ones are condensed
    assert {r.solver for r in ctrls["auto"].records} <= {"piqp", "daqp"}
    assert not any(
        h.reduction for h in ctrls["piqp"].horizons.values()
    )  # solver="piqp" solves the tree QP as assembled


def test_the_paper_msc_tree_keeps_its_terminal_states():
    problem, _ = msc_problem(30)
    qp = msmpc.qp.assemble(problem)
    assert observed_states(qp).size == 4 * 2  # the terminal states of the 4 scenarios
    red = reduce_qp(qp)
    assert prefers_reduced(qp) and reduction_pays(qp, red)
    assert red.eliminated.size == 4 * 30 * 2 - 8 + 4 * 2  # x_0..x_{N-1} per scenario
    assert red.n_variables == red.n_w + 8


def test_reduced_answer_maps_back_to_a_full_solution():
    problem, _ = msc_problem(20)
    qp = msmpc.qp.assemble(problem)
    b = qp.with_initial_state(np.array([0.05, -0.1]))
    sol = ReducedWorkspace(reduce_qp(qp), {}).solve(qp, b)
    v = sol.v
    full = msmpc.solvers.solve_qp(qp, b, solver="clarabel",
                          solver_options={"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10})  # fmt: skip
    assert sol.status == "optimal"
    assert qp.objective(sol.z) == pytest.approx(qp.objective(full.z), rel=1e-7, abs=1e-9)
    np.testing.assert_allclose(qp.A @ sol.z, b, atol=1e-9)  # the states are the dynamics'
    plan = Plan.from_solution(problem, qp, b, sol, "piqp")
    assert plan.primal_residual < 1e-9 and plan.dual_residual < 1e-7
    np.testing.assert_allclose(v[-8:], sol.z[np.sort(qp.index.x[:, -1].ravel())], atol=1e-7)


def test_fully_observed_problems_are_not_reduced():
    prob, _ = msc_problem(10)
    staged = prob.with_options(stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]))
    qp = msmpc.qp.assemble(staged)
    assert observed_states(qp).size == qp.index.x.size  # a stage cost on x_0..x_N
    assert not prefers_reduced(qp)


def test_an_eliminated_state_with_a_linear_term_is_left_to_the_full_qp():
    problem, _ = msc_problem(10)
    qp = msmpc.qp.assemble(problem)
    red = reduce_qp(qp)
    assert red.applies_to(qp)
    q = qp.q.copy()
    q[red.eliminated[3]] = 1.0
    from dataclasses import replace

    assert not red.applies_to(replace(qp, q=q))


def test_infeasible_and_unbounded_verdicts_come_from_the_full_qp():
    problem, _ = msc_problem(20)
    x0 = np.array([0.0, 0.0])
    tight = problem.with_options(terminal_x_max=np.full((4, 2), -0.5))  # x_N <= -0.5: no
    for solver in ("auto", "piqp"):
        with pytest.raises(InfeasibleError):
            msmpc.MPC(tight, solver=solver).step(x0)
    soft = msmpc.MPC(tight, on_infeasible="soften")
    soft.step(x0)
    assert soft.records[-1].fallback
    free = problem.with_options(u_min=None, u_max=None, terminal_x_max=None,
                                terminal_cost=msmpc.QuadraticCost(q=[1.0, 0.0]))  # fmt: skip
    for solver in ("auto", "piqp"):
        with pytest.raises(SolverError, match="unbounded"):
            msmpc.MPC(free, solver=solver).step(x0)


def test_bad_input_to_the_reduction_raises():
    with pytest.raises(ValidationError, match="TreeQP"):
        observed_states("not a qp")
    with pytest.raises(ValidationError, match="TreeQP"):
        reduce_qp(np.zeros(3))


def test_reduced_certificate_judges_the_recovered_states_and_clips_rounding():
    problem, _ = msc_problem(20)
    qp = msmpc.qp.assemble(problem)
    b = qp.with_initial_state(np.array([0.0, 0.0]))
    sol = ReducedWorkspace(reduce_qp(qp), {}).solve(qp, b)
    assert sol.certified(1e-6).status == "optimal"
    from dataclasses import replace

    v = sol.v.copy()
    v[0] = 1.0 + 5e-7  # an input 5e-7 above |u| <= 1: rounding, clipped onto the bound
    near = replace(sol, v=v).certified(1e-6)
    assert near.status == "optimal" and near.w[0] == 1.0
    v[0] = 1.0 + 1e-3  # beyond the tolerance: demoted, the tree QP decides
    assert replace(sol, v=v).certified(1e-6).status == "inaccurate"
    v = sol.v.copy()
    v[-1] += 1.0  # the solver's own terminal state is not what is judged
    assert replace(sol, v=v).certified(1e-6).status == "optimal"
    w_bad = sol.v.copy()
    w_bad[1:20] = 1.0  # inputs that push x_N past its bound x1 <= 1/k
    assert replace(sol, v=w_bad).certified(1e-6).status == "inaccurate"


def test_a_piqp_setting_of_the_wrong_type_is_a_clear_error_on_the_reduced_path():
    from msmpc.errors import UnknownOptionError

    problem, _ = msc_problem(10)
    with pytest.raises(UnknownOptionError, match="eps_abs"):
        msmpc.MPC(problem, solver_options={"eps_abs": "tight"}).step(np.zeros(2))


def test_bad_input_to_the_reduced_workspace_and_the_kernel_raises():
    from msmpc.solvers import AffineKernel, DAQPWorkspace

    with pytest.raises(ValidationError, match="ReducedQP"):
        ReducedWorkspace("qp", {})
    problem, _ = msc_problem(10)
    with pytest.raises(ValidationError, match="dict"):
        ReducedWorkspace(reduce_qp(msmpc.qp.assemble(problem)), ["eps_abs"])
    with pytest.raises(ValidationError, match="AffineData"):
        AffineKernel(DAQPWorkspace(), "data", np.zeros(1), np.zeros(1))
