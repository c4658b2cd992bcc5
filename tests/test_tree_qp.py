import numpy as np
import pytest
import scipy.sparse as sp
from conftest import random_problem

import msmpc


def test_dimensions_and_index_map(sasa_problem):
    prob = sasa_problem(robust_horizon=3, horizon=20)
    qp = msmpc.qp.assemble(prob)
    S, N, nx, nu = 4, 20, 2, 1
    assert qp.n_variables == S * ((N + 1) * nx + N * nu)
    assert qp.n_equalities == S * nx + S * N * nx + 3 * 3 * nu  # init + dynamics + NA pairs
    assert qp.n_inequalities == 0  # bounds go to lb/ub
    idx = qp.index
    assert idx.x.shape == (S, N + 1, nx) and idx.u.shape == (S, N, nu)
    allidx = np.concatenate([idx.x.ravel(), idx.u.ravel()])
    assert np.unique(allidx).size == allidx.size == qp.n_variables
    assert sp.isspmatrix_csc(qp.P) or sp.issparse(qp.P)
    assert abs(qp.P - qp.P.T).max() == 0
    # non-anticipativity rows: exactly the pairs the tree implies
    np.testing.assert_array_equal(idx.nonanticipativity_pairs, prob.tree.nonanticipativity_pairs())


def test_nonanticipativity_rows_chain_each_node():
    prob, _ = random_problem(0, robust_horizon=2)
    qp = msmpc.qp.assemble(prob)
    idx = qp.index
    for (k, s, t), rows in zip(idx.nonanticipativity_pairs, idx.nonanticipativity_rows):
        block = qp.A[rows].toarray()
        expected = np.zeros_like(block)
        expected[np.arange(prob.nu), idx.u[s, k]] = 1.0
        expected[np.arange(prob.nu), idx.u[t, k]] = -1.0
        np.testing.assert_array_equal(block, expected)


def test_dynamics_rows_hold_at_solution(sasa_problem):
    prob = sasa_problem(robust_horizon=1, horizon=30)
    plan = msmpc.solve(prob, [0.0, 0.03])
    for s in range(4):
        pred = np.einsum("kij,kj->ki", prob.A[s], plan.x[s, :-1]) + np.einsum(
            "kij,kj->ki", prob.B[s], plan.u[s]
        )
        np.testing.assert_allclose(plan.x[s, 1:], pred, atol=1e-10)
        np.testing.assert_allclose(plan.x[s, 0], [0.0, 0.03], atol=1e-12)


def test_sparsity_pattern_independent_of_values(sasa_problem):
    """Same structure, other parameter values -> identical CSC patterns (enables update())."""
    a = msmpc.qp.assemble(sasa_problem(robust_horizon=1, horizon=15))
    v = msmpc.Box(lower=[2.0, 0.8], upper=[4.0, 1.2]).vertices()
    systems = [
        msmpc.LinearSystem([[0, 1], [-k / J, 0]], [[0], [1 / J]]).discretize(1 / 15) for k, J in v
    ]
    b = msmpc.qp.assemble(
        msmpc.MultiStageProblem(
            systems=systems,
            horizon=15,
            robust_horizon=1,
            terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
            u_min=-1.0,
            u_max=1.0,
            terminal_x_max=np.column_stack([1.0 / v[:, 0], np.full(4, np.inf)]),
        )
    )
    for name in ("P", "A", "G"):
        ma, mb = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(ma.indptr, mb.indptr)
        np.testing.assert_array_equal(ma.indices, mb.indices)


def test_workspace_updates_instead_of_setup(sasa_problem):
    prob = sasa_problem(robust_horizon=1, horizon=15)
    qp = msmpc.qp.assemble(prob)
    ws = msmpc.solvers.PIQPWorkspace()
    s1 = ws.solve(qp, qp.with_initial_state([0.0, 0.0]))
    s2 = ws.solve(qp, qp.with_initial_state([0.0, 0.05]))
    assert (ws.n_setups, ws.n_updates) == (1, 1)
    fresh = msmpc.solve(prob, [0.0, 0.05])
    assert qp.objective(s2.z) == pytest.approx(fresh.objective, rel=1e-9)
    assert s1.status == s2.status == "optimal"
    # another design with the same structure: still an update, not a setup
    other = msmpc.qp.assemble(sasa_problem(robust_horizon=1, horizon=15, u_max=0.8))
    s3 = ws.solve(other, other.with_initial_state([0.0, 0.0]))
    assert ws.n_setups == 1 and ws.n_updates == 2 and s3.status == "optimal"
    # a different structure triggers a new setup
    other = msmpc.qp.assemble(sasa_problem(robust_horizon=2, horizon=15))
    ws.solve(other, other.b)
    assert ws.n_setups == 2


def test_soft_constraints_record_slack(sasa_problem):
    # terminal bound xi1(N) <= -1 is unreachable hard; soft it is feasible and the slack says by how much
    hard = sasa_problem(robust_horizon=1, horizon=20, terminal_x_max=[-1.0, np.inf])
    with pytest.raises(msmpc.InfeasibleError) as info:
        msmpc.solve(hard, [0.0, 0.0])
    assert "INFEASIBLE" in info.value.status
    soft = hard.with_options(soft_terminal=True, soft_penalty=100.0)
    plan = msmpc.solve(soft, [0.0, 0.0])
    assert plan.soft_constraints_active()
    viol = plan.x[:, -1, 0] - (-1.0)
    owners = plan.slack_owner
    for s in range(4):
        row = np.flatnonzero((owners[:, 0] == s) & (owners[:, 2] == 0) & (owners[:, 3] == 1))
        assert plan.slack[row[0]] == pytest.approx(max(viol[s], 0.0), abs=1e-7)


def test_soft_state_bounds_exact_penalty(sasa_problem):
    """A large enough L1 penalty recovers the hard solution exactly (exact penalty)."""
    hard = sasa_problem(robust_horizon=1, horizon=20, x_max=[0.2, np.inf])
    soft = hard.with_options(soft_state=True, soft_penalty=1e3)
    p_hard, p_soft = msmpc.solve(hard, [0, 0]), msmpc.solve(soft, [0, 0])
    assert p_soft.max_slack < 1e-7
    assert p_soft.objective == pytest.approx(p_hard.objective, rel=1e-6)


def test_time_varying_systems():
    N = 8
    seq = [msmpc.DiscreteSystem([[1.0, 0.1], [0, 1.0]], [[0], [0.1 * (1 + k)]]) for k in range(N)]
    prob = msmpc.MultiStageProblem(
        systems=[seq, seq[::-1]],
        horizon=N,
        robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=np.eye(1)),
    )
    plan = msmpc.solve(prob, [1.0, 0.0])
    for s, sq in enumerate([seq, seq[::-1]]):
        for k in range(N):
            np.testing.assert_allclose(
                plan.x[s, k + 1], sq[k].step(plan.x[s, k], plan.u[s, k]), atol=1e-10
            )
    tail = prob.shrink(3)
    assert tail.horizon == 5 and tail.A.shape[1] == 5
    np.testing.assert_allclose(tail.B[0, 0], seq[3].B)


def test_per_scenario_initial_states(sasa_problem):
    prob = sasa_problem(robust_horizon="full", horizon=20, terminal_x_max=None)
    x0 = np.array([[0.0, 0.05], [0.0, -0.05], [0.0, 0.0], [0.0, 0.02]])
    plan = msmpc.solve(prob, x0)
    np.testing.assert_allclose(plan.x[:, 0], x0, atol=1e-12)
    assert np.max(np.abs(plan.u - plan.u[:1])) < 1e-7


def test_stagewise_shrink_rebranches():
    v = msmpc.Box(lower=[2.4, 0.55], upper=[3.6, 1.45]).vertices()
    systems = [
        msmpc.LinearSystem([[0, 1], [-k / J, 0]], [[0], [1 / J]]).discretize(0.1) for k, J in v
    ]
    prob = msmpc.MultiStageProblem(
        systems=systems,
        horizon=10,
        robust_horizon=2,
        branching="stagewise",
        u_min=-1,
        u_max=1,
        terminal_x_max=np.column_stack([1 / v[:, 0], np.full(4, np.inf)]),
    )
    assert prob.shrink(5).n_scenarios == 16
    last = prob.shrink(9)
    assert last.n_scenarios == 4 and last.tree.shared_stages == 1
    np.testing.assert_allclose(last.terminal_bounds[1][:, 0], 1 / v[:, 0])


def test_assemble_like_reuses_structure_and_equals_fresh(sasa_problem):
    first = msmpc.qp.assemble(sasa_problem(robust_horizon=1, horizon=12))
    prob = sasa_problem(robust_horizon=1, horizon=12, u_max=0.7)
    fresh = msmpc.qp.assemble(prob)
    reused = msmpc.qp.assemble(prob, like=first)
    assert reused.csc_maps["A"] is first.csc_maps["A"]  # structure shared, values new
    for name in ("P", "A", "G"):
        assert (getattr(reused, name) != getattr(fresh, name)).nnz == 0
    np.testing.assert_array_equal(reused.ub, fresh.ub)
    # a different structure is detected and assembled from scratch
    other = msmpc.qp.assemble(sasa_problem(robust_horizon=3, horizon=12), like=first)
    assert other.csc_maps["A"] is not first.csc_maps["A"]
    assert abs(other.A - msmpc.qp.assemble(sasa_problem(robust_horizon=3, horizon=12)).A).max() == 0


def test_duplicate_triplets_are_summed():
    from msmpc.qp.assembly import _csc

    mat, cmap = _csc(np.array([0, 0, 1]), np.array([1, 1, 0]), np.array([1.0, 2.0, 5.0]), (2, 2))
    assert cmap is None and mat[0, 1] == 3.0 and mat[1, 0] == 5.0


@pytest.mark.parametrize("method", ["zoh", "trapezoidal"])
def test_condensing_reproduces_the_sparse_solution(method):
    v = msmpc.Box(lower=[2.4, 0.55], upper=[3.6, 1.45]).vertices()
    systems = [
        msmpc.LinearSystem([[0, 1], [-k / J, 0]], [[0], [1 / J]]).discretize(0.05, method)
        for k, J in v
    ]
    prob = msmpc.MultiStageProblem(
        systems=systems,
        horizon=20,
        robust_horizon=2,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=np.eye(1) * 0.1),
        u_min=-1,
        u_max=1,
    )
    x0 = np.array([[0.1, 0.0], [0.0, 0.2], [0.0, 0.0], [-0.1, 0.1]])
    plan = msmpc.solve(prob, x0)
    Sx, Su = msmpc.problem.prediction_matrices(prob)
    pred = np.einsum("skij,sj->ski", Sx, x0) + np.einsum("skicm,scm->ski", Su, plan.u)
    np.testing.assert_allclose(pred, plan.x, atol=1e-9)
    Phi, Gamma = msmpc.problem.terminal_map(prob)
    np.testing.assert_allclose(Phi @ x0[..., None], Sx[:, -1] @ x0[..., None], atol=1e-12)
    xN = np.einsum("sij,sj->si", Phi, x0) + np.einsum("sic,sc->si", Gamma, plan.u.reshape(4, -1))
    np.testing.assert_allclose(xN, plan.x[:, -1], atol=1e-9)
