"""Chained non-anticipativity states the same QP as the star it replaced."""

import numpy as np
import pytest
from conftest import random_problem
from test_vocabulary import random_instance

import msmpc
from msmpc.errors import ValidationError


def solve_assembled(problem, x0, coupling, solver="piqp"):
    qp = msmpc.qp.assemble(problem, coupling=coupling)
    data = msmpc.qp.step_data(problem, x0)
    qp = msmpc.qp.step_qp(qp, data)
    sol = msmpc.solvers.solve_qp(qp, qp.b, solver=solver)
    return sol.status, sol.z[qp.index.u], sol.z[qp.index.x]


def test_chain_ties_consecutive_members_and_star_ties_the_first():
    tree = msmpc.ScenarioTree(4, 3, robust_horizon=2)
    chain, star = tree.nonanticipativity_pairs(), tree.nonanticipativity_pairs("star")
    assert chain.shape == star.shape == (3 * 2, 3)
    np.testing.assert_array_equal(chain[:3], [[0, 1, 0], [0, 2, 1], [0, 3, 2]])
    np.testing.assert_array_equal(star[:3], [[0, 1, 0], [0, 2, 0], [0, 3, 0]])
    with pytest.raises(ValidationError, match="coupling"):
        tree.nonanticipativity_pairs("shared")
    with pytest.raises(ValidationError, match="coupling"):
        msmpc.qp.assemble(random_problem(0)[0], coupling="tree")


def test_no_column_of_a_chained_qp_has_more_coupling_entries_than_two():
    problem, _ = random_problem(1, n_scenarios=6, robust_horizon=3)
    for coupling, most in (("chain", 2), ("star", 5)):
        qp = msmpc.qp.assemble(problem, coupling=coupling)
        rows = qp.index.nonanticipativity_rows.ravel()
        per_column = np.diff(qp.A[rows].tocsc().indptr)
        assert per_column.max() == most


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(
    "robust_horizon, branching", [(1, "delayed"), (2, "delayed"), ("full", "delayed"),
                                  (1, "stagewise"), (2, "stagewise")],
)  # fmt: skip
def test_chained_and_star_plans_agree(seed, robust_horizon, branching):
    N = 3 if branching == "stagewise" else 5
    problem, _, _ = random_instance(seed, robust_horizon, branching, N=N)
    x0 = np.full(problem.nx, 0.1)
    status, u_chain, x_chain = solve_assembled(problem, x0, "chain")
    status_star, u_star, x_star = solve_assembled(problem, x0, "star", solver="clarabel")
    assert status == status_star  # one draw (seed 3, full) is infeasible under both
    if status != "optimal":
        return
    np.testing.assert_allclose(u_chain, u_star, atol=2e-6)
    np.testing.assert_allclose(x_chain, x_star, atol=2e-6)
    for k in range(problem.n_controls):
        for grp in problem.tree.groups(k):
            assert np.ptp(u_chain[list(grp), k], axis=0).max() < 1e-8


def test_reassembly_respects_the_coupling():
    problem, _ = random_problem(2, robust_horizon=2)
    star = msmpc.qp.assemble(problem, coupling="star")
    again = msmpc.qp.assemble(problem, like=star)
    assert again.index.coupling == "chain"
    np.testing.assert_array_equal(
        again.index.nonanticipativity_pairs, problem.tree.nonanticipativity_pairs()
    )
