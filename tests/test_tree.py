import networkx as nx
import numpy as np
import pytest

import msmpc


def test_delayed_tree_sharing():
    tree = msmpc.ScenarioTree(4, horizon=5, robust_horizon=2)
    assert tree.groups(0) == ((0, 1, 2, 3),) and tree.groups(1) == ((0, 1, 2, 3),)
    assert tree.groups(2) == ((0,), (1,), (2,), (3,))
    assert tree.shares(1, 0, 3) and not tree.shares(2, 0, 3)
    assert isinstance(tree.graph, nx.DiGraph) and nx.is_arborescence(tree.graph)
    root = tree.graph.nodes[(0, 0)]
    assert root["stage"] == 0 and root["probability"] == pytest.approx(1.0)
    # 3 pairs per shared stage
    assert tree.nonanticipativity_pairs().shape == (6, 3)
    np.testing.assert_array_equal(tree.realization, np.repeat(np.arange(4)[:, None], 5, axis=1))


def test_same_structure_whatever_the_branching_is_called():
    delayed = msmpc.ScenarioTree(4, horizon=6, robust_horizon=1)
    stagewise = msmpc.ScenarioTree.stagewise(4, horizon=6, robust_horizon=1)
    assert delayed.branching != stagewise.branching
    assert delayed.same_structure(stagewise) and stagewise.same_structure(delayed)
    # a second shared stage, other weights, another horizon: other trees
    assert not msmpc.ScenarioTree(16, 6, 2).same_structure(msmpc.ScenarioTree.stagewise(4, 6, 2))
    weighted = msmpc.ScenarioTree(4, 6, 1, weights=[0.1, 0.2, 0.3, 0.4])
    assert not weighted.same_structure(delayed)
    assert not msmpc.ScenarioTree(4, 7, 1).same_structure(delayed)
    assert not msmpc.ScenarioTree(4, 6, "full").same_structure(delayed)
    # the sharing written out from the definition, not from the tree's own groups: stage 0
    # one node of all four scenarios, every later stage four nodes of one
    for tree in (delayed, stagewise):
        assert [tree.groups(k) for k in range(7)] == [((0, 1, 2, 3),)] + [
            ((0,), (1,), (2,), (3,))
        ] * 6
        np.testing.assert_array_equal(tree.realization, np.repeat(np.arange(4)[:, None], 6, 1))
    with pytest.raises(msmpc.ValidationError, match="compares two ScenarioTree"):
        delayed.same_structure("delayed")


def test_same_structure_means_the_same_qp():
    """Problems on two trees of the same structure assemble to the same QP, every tail too."""
    from conftest import random_problem

    from msmpc.qp import assemble

    problems = [random_problem(3, branching=b)[0] for b in ("delayed", "stagewise")]
    assert problems[0].tree.same_structure(problems[1].tree)
    for k in range(6):
        a, b = (assemble(p.shrink(k)) for p in problems)
        for name in ("P", "A", "G"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.shape == y.shape and (x != y).nnz == 0
        for name in ("q", "lb", "ub", "h"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_olmc_and_olsc_trees():
    assert msmpc.ScenarioTree(3, 4, None).is_decoupled
    assert msmpc.ScenarioTree(3, 4, 0).is_decoupled
    full = msmpc.ScenarioTree(3, 4, "full")
    assert all(full.groups(k) == ((0, 1, 2),) for k in range(5))
    assert full.shared_stages == 4


def test_stagewise_r2_four_vertices_has_16_scenarios_and_right_sharing():
    tree = msmpc.ScenarioTree.stagewise(4, horizon=6, robust_horizon=2)
    assert tree.n_scenarios == 16 and tree.n_realizations == 4
    assert tree.groups(0) == (tuple(range(16)),)
    assert tree.groups(1) == tuple(tuple(range(4 * i, 4 * i + 4)) for i in range(4))
    assert all(len(g) == 1 for g in tree.groups(2))
    # scenario s = 4 i0 + i1 uses realisation i0 then i1 (kept afterwards)
    np.testing.assert_array_equal(tree.realization[7], [1, 3, 3, 3, 3, 3])
    assert nx.is_arborescence(tree.graph)
    stage1 = [n for n, d in tree.graph.nodes(data=True) if d["stage"] == 1]
    assert len(stage1) == 4 and all(
        tree.graph.nodes[n]["probability"] == pytest.approx(0.25) for n in stage1
    )
    # same constructor through n_scenarios
    same = msmpc.ScenarioTree(16, 6, 2, branching="stagewise")
    assert same.groups(1) == tree.groups(1)


def test_stagewise_r1_equals_delayed_r1():
    a = msmpc.ScenarioTree(4, 6, 1, branching="stagewise")
    b = msmpc.ScenarioTree(4, 6, 1, branching="delayed")
    assert all(a.groups(k) == b.groups(k) for k in range(7))
    np.testing.assert_array_equal(a.realization, b.realization)


def test_stagewise_problem_shares_states_along_branches():
    v = msmpc.Box(lower=[2.4, 0.55], upper=[3.6, 1.45]).vertices()
    systems = [
        msmpc.LinearSystem([[0, 1], [-k / J, 0]], [[0], [1 / J]]).discretize(0.1) for k, J in v
    ]
    prob = msmpc.MultiStageProblem(
        systems=systems,
        horizon=10,
        robust_horizon=2,
        branching="stagewise",
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0, 10.0]), q=[-1.0, 0]),
        u_min=-1,
        u_max=1,
    )
    assert prob.n_scenarios == 16
    plan = msmpc.solve(prob, [0.0, 0.1])
    assert np.max(np.abs(plan.u[:, 0] - plan.u[0, 0])) < 1e-7
    for i0 in range(4):
        grp = slice(4 * i0, 4 * i0 + 4)
        assert np.max(np.abs(plan.u[grp, 1] - plan.u[4 * i0, 1])) < 1e-7
        assert (
            np.max(np.abs(plan.x[grp, 1] - plan.x[4 * i0, 1])) < 1e-9
        )  # same branch, same state  # same branch, same state
    # scenario 4 i + i never switches: it follows system i throughout
    np.testing.assert_array_equal(prob.tree.realization[5], np.ones(10, dtype=int))
    assert plan.is_optimal(1e-6)


def test_weights_validated_and_used():
    tree = msmpc.ScenarioTree(2, 3, 1, weights=[0.25, 0.75])
    assert tree.graph.nodes[(2, 1)]["probability"] == pytest.approx(0.75)
    with pytest.raises(msmpc.ValidationError, match="weights"):
        msmpc.ScenarioTree(2, 3, 1, weights=[0.5, 0.6])
    with pytest.raises(msmpc.ValidationError, match="weights"):
        msmpc.ScenarioTree(2, 3, 1, weights=[0.5])
