"""The condensed DAQP path against the sparse PIQP path, theory and its own certificates."""

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import random_problem
from test_vocabulary import CASES, random_instance

import msmpc
from msmpc.errors import InfeasibleError, UnknownOptionError, ValidationError
from msmpc.qp.condensed import (
    condense_qp,
    condensed_bytes,
    condenses_positive_definite,
    singular_by_count,
)
from msmpc.qp.stepping import step_data, step_qp
from msmpc.solvers.auto import condensed_size, prefers_condensed
from msmpc.solvers.daqp_backend import DAQPWorkspace

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import oscillating_masses as om

pytest.importorskip("daqp")

SMALL_CASES = [c for c in CASES if c != ("full", "stagewise")]  # 1024 scenarios: too big


def _assert_same_plan(plan, ref, atol=1e-4):
    assert plan.status == "optimal"
    assert plan.objective == pytest.approx(ref.objective, rel=1e-7, abs=1e-8)
    np.testing.assert_allclose(plan.u[:, 0], ref.u[:, 0], atol=atol)
    # the condensed plan is a full plan of the sparse QP: its own KKT certificates hold
    assert plan.primal_residual < 1e-9
    assert plan.dual_residual < 1e-8
    assert plan.complementarity < 1e-8


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("robust_horizon, branching", SMALL_CASES)
@pytest.mark.parametrize("soft", [False, True])
def test_condensed_equals_sparse_on_full_vocabulary(seed, robust_horizon, branching, soft):
    problem, _, data = random_instance(seed, robust_horizon, branching)
    if soft:
        problem = problem.with_options(soft_state=True, soft_terminal=True)
    ref = msmpc.solve(problem, **data, solver="piqp")
    plan = msmpc.solve(problem, **data, solver="daqp")
    _assert_same_plan(plan, ref)


@pytest.mark.parametrize("robust_horizon", [None, 1, 2, "full"])
def test_condensed_with_move_blocking_and_strict_convexity(robust_horizon):
    problem, _, data = random_instance(1, robust_horizon, control_horizon=2)
    ref = msmpc.solve(problem, **data, solver="piqp")
    _assert_same_plan(msmpc.solve(problem, **data, solver="daqp"), ref)
    strict, x0 = random_problem(3, robust_horizon=robust_horizon, x_min=-1.5, x_max=1.5)
    plan = msmpc.solve(strict, x0, solver="daqp")
    _assert_same_plan(plan, msmpc.solve(strict, x0, solver="piqp"), atol=1e-6)
    np.testing.assert_allclose(plan.z, msmpc.solve(strict, x0, solver="piqp").z, atol=1e-6)


def test_condensed_sizes_are_counted_before_condensing():
    for seed, rh in ((0, 1), (1, 2), (2, None)):
        problem, _, data = random_instance(seed, rh, control_horizon=3)
        qp = step_qp(msmpc.qp.assemble(problem), step_data(problem, **data))
        cq = condense_qp(qp)
        assert condensed_size(qp) == (cq.n_variables, cq.n_rows)
        assert condensed_bytes(qp) > 8 * cq.T.size


def test_unconstrained_nominal_is_riccati():
    rng = np.random.default_rng(5)
    A, B = rng.normal(size=(3, 3)) * 0.5, rng.normal(size=(3, 2))
    Q, R, QN, N = np.eye(3), 0.5 * np.eye(2), 3 * np.eye(3), 12
    prob = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(A, B)], horizon=N,
        stage_cost=msmpc.QuadraticCost(Q=Q, R=R), terminal_cost=msmpc.QuadraticCost(Q=QN),
    )  # fmt: skip
    P = QN
    for _ in range(N):  # backward Riccati recursion to the first stage's gain
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
    x0 = rng.normal(size=3)
    ctrl = msmpc.MPC(prob)
    u = ctrl.step(x0)
    assert ctrl.records[-1].solver == "daqp"  # auto picks the condensed path here
    np.testing.assert_allclose(u, -K @ x0, atol=1e-10)


def _loop(ctrl, x0, steps, plant):
    A, B = plant
    x, us = np.asarray(x0, float), []
    for _ in range(steps):
        u = ctrl.step(x)
        us.append(u)
        x = A @ x + B @ u
    return np.array(us)


@pytest.mark.parametrize("robust_horizon", [1, 2, 3])
def test_oscillating_masses_loop_same_on_both_paths(robust_horizon):
    prob = om.build_problem(robust_horizon=robust_horizon)
    plant = (om.A, om.B)
    auto = msmpc.MPC(prob, initial_input=np.zeros(1))
    tight = {"eps_abs": 1e-11, "eps_rel": 1e-11}  # u is weakly determined (R_delta = 2e-4)
    piqp = msmpc.MPC(prob, initial_input=np.zeros(1), solver="piqp", solver_options=tight)
    u_auto = _loop(auto, om.initial_state(), 25, plant)
    u_piqp = _loop(piqp, om.initial_state(), 25, plant)
    assert {r.solver for r in auto.records} == {"daqp"}
    np.testing.assert_allclose(u_auto, u_piqp, atol=1e-6)
    assert np.abs(u_auto).max() <= 0.5  # never outside the input bounds
    plan = auto.last_plan
    assert plan.is_optimal(1e-8) and plan.dual_residual < 1e-9


def test_warm_start_never_changes_the_answer():
    prob = om.build_problem(robust_horizon=2)
    warm = msmpc.MPC(prob, initial_input=np.zeros(1), solver="daqp")
    u_warm = _loop(warm, om.initial_state(), 30, (om.A, om.B))
    cold_ws = DAQPWorkspace()
    x, u_prev = om.initial_state(), np.zeros(1)
    for k in range(30):
        qp = step_qp(msmpc.qp.assemble(prob), step_data(prob, x, u_prev=u_prev))
        sol = cold_ws.solve(qp, qp.b, warm_start="cold")
        u = sol.variable(qp.index.u[0, 0])
        np.testing.assert_allclose(u, u_warm[k], atol=1e-9)
        x, u_prev = om.A @ x + om.B @ u_warm[k], u_warm[k]
    assert np.mean([r.iterations for r in warm.records]) < 8  # the warm start does work


def test_shrinking_horizon_shift_across_tail_problems():
    prob, x0 = random_problem(4, n_scenarios=3, horizon=8, robust_horizon=2, x_min=-1.0,
                              x_max=1.0)  # fmt: skip
    plant = (prob.A[0, 0], prob.B[0, 0])
    daqp = msmpc.MPC(prob, mode="shrinking", solver="daqp")
    piqp = msmpc.MPC(prob, mode="shrinking", solver="piqp")
    np.testing.assert_allclose(_loop(daqp, x0, 8, plant), _loop(piqp, x0, 8, plant), atol=1e-6)
    assert daqp.daqp_workspace.n_setups == 8  # one condensation per horizon length, then updates


def test_infeasible_steps_follow_the_same_policy_on_both_paths():
    prob = om.build_problem().with_options(x_max=[0.5, 10.0, 4.0, 10.0])
    x0 = np.array([3.0, 0.0, 0.0, 0.0])  # far outside x1 <= 0.5: infeasible at first
    for solver in ("auto", "daqp", "piqp"):
        with pytest.raises(InfeasibleError):
            msmpc.MPC(prob, solver=solver).step(x0)
    outs = {}
    for solver in ("daqp", "piqp"):
        ctrl = msmpc.MPC(prob, solver=solver, on_infeasible="soften")
        outs[solver] = _loop(ctrl, x0, 6, (om.A, om.B))
        assert ctrl.records[0].fallback
    np.testing.assert_allclose(outs["daqp"], outs["piqp"], atol=1e-5)


def test_rank_deficient_terminal_cost_is_routed_to_piqp_and_solved_when_forced():
    kj = [(2.4, 0.55), (3.6, 1.45)]
    systems = [msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(0.05)
               for k, j in kj]  # fmt: skip
    prob = msmpc.MultiStageProblem(
        systems=systems, horizon=12, robust_horizon=1,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
        u_min=-1.0, u_max=1.0, terminal_x_max=[[1 / 2.4, np.inf], [1 / 3.6, np.inf]],
    )  # fmt: skip
    auto = msmpc.MPC(prob, mode="shrinking")
    auto.step(np.zeros(2))
    assert auto.records[-1].solver == "piqp"
    qp = msmpc.qp.assemble(prob)
    assert not condense_qp(qp).positive_definite
    ref = msmpc.solve(prob, np.zeros(2), solver="piqp")
    plan = msmpc.solve(prob, np.zeros(2), solver="daqp")  # DAQP's proximal iterations
    assert plan.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-8)
    assert plan.primal_residual < 1e-9


@pytest.mark.parametrize("robust_horizon", [1, 2])
def test_a_count_calls_singular_only_hessians_that_are_not_positive_definite(robust_horizon):
    # rank(T'PT) <= rank(P) <= the number of P's columns with an entry: with a terminal-only
    # cost, a horizon with more condensed inputs than that is singular, and condensing says so
    kj = [(2.4, 0.55), (3.6, 1.45)]
    systems = [msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(0.05)
               for k, j in kj]  # fmt: skip
    said = []
    for horizon in range(1, 9):
        prob = msmpc.MultiStageProblem(
            systems=systems, horizon=horizon, robust_horizon=min(robust_horizon, horizon),
            terminal_cost=msmpc.QuadraticCost(Q=np.diag([1.0, 200.0])), u_min=-1.0, u_max=1.0,
        )  # fmt: skip
        qp = msmpc.qp.assemble(prob)
        singular = singular_by_count(qp)
        if singular:
            assert not condense_qp(qp).positive_definite
        assert condenses_positive_definite(qp) == condense_qp(qp).positive_definite
        said.append(singular)
    assert said[0] is False and said[-1] is True  # short horizons: not by count; long: yes
    for seed in range(3):  # stage costs: never singular by count
        problem, _, _ = random_instance(seed, robust_horizon, "delayed")
        assert not singular_by_count(msmpc.qp.assemble(problem))


def test_the_count_and_the_test_take_only_a_tree_qp_and_a_callable():
    with pytest.raises(ValidationError, match="TreeQP"):
        singular_by_count("qp")
    with pytest.raises(ValidationError, match="TreeQP"):
        condenses_positive_definite(np.eye(2))
    problem, _, _ = random_instance(0, 1, "delayed")
    with pytest.raises(ValidationError, match="condense must be callable"):
        condenses_positive_definite(msmpc.qp.assemble(problem), condense=3)


def test_rule_sends_large_trees_to_piqp(sasa_problem):
    big, x0 = random_problem(0, horizon=200)  # 1196 condensed inputs
    assert not prefers_condensed(msmpc.qp.assemble(big))
    ctrl = msmpc.MPC(big)
    ctrl.step(x0)
    assert ctrl.records[-1].solver == "piqp"
    small, x0 = random_problem(0)
    assert prefers_condensed(msmpc.qp.assemble(small))
    paper = msmpc.MPC(sasa_problem(), mode="shrinking")  # the paper's MSC tree: singular H
    paper.step(np.zeros(2))
    assert paper.records[-1].solver == "piqp"


def test_forced_condensing_of_a_huge_tree_is_refused_clearly():
    problem, _, data = random_instance(0, "full", "stagewise")
    with pytest.raises(ValidationError, match=r"GiB of dense matrices.*solver='piqp'"):
        msmpc.solve(problem, **data, solver="daqp")


def test_unbounded_is_reported_on_the_condensed_path():
    prob = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem([[1.0]], [[1.0]])], horizon=3,
        stage_cost=msmpc.QuadraticCost(r=[1.0]),
    )  # fmt: skip
    with pytest.raises(msmpc.UnboundedError):
        msmpc.solve(prob, [0.0], solver="daqp")


def test_options_choose_and_validate_the_backend():
    prob, x0 = random_problem(1)
    with pytest.raises(UnknownOptionError, match="not settings of piqp or daqp"):
        msmpc.MPC(prob, solver_options={"no_such_option": 1})
    with pytest.raises(UnknownOptionError, match="DAQP has no setting"):
        DAQPWorkspace(eps_abs=1e-9)
    piqp_only = msmpc.MPC(prob, solver_options={"eps_abs": 1e-10})
    piqp_only.step(x0)
    assert piqp_only.records[-1].solver == "piqp"
    daqp_only = msmpc.MPC(prob, solver_options={"primal_tol": 1e-10})
    daqp_only.step(x0)
    assert daqp_only.records[-1].solver == "daqp"
    with pytest.raises(UnknownOptionError, match="warm_start"):
        DAQPWorkspace().solve(msmpc.qp.assemble(prob), msmpc.qp.assemble(prob).b, warm_start="hot")


def test_bad_input_to_the_condensed_path_raises():
    with pytest.raises(ValidationError, match="TreeQP"):
        condense_qp("not a qp")
    with pytest.raises(ValidationError, match="TreeQP"):
        prefers_condensed(np.zeros(3))
    from msmpc.qp.equilibration import is_well_scaled

    qp = msmpc.qp.assemble(random_problem(0)[0])
    with pytest.raises(ValidationError, match="cost_limit"):
        is_well_scaled(qp, cost_limit=0.5)
    with pytest.raises(UnknownOptionError, match="DAQP has no setting"):
        msmpc.solve(random_problem(0)[0], random_problem(0)[1], solver="daqp",
                    solver_options={"max_iter": 5})  # fmt: skip
