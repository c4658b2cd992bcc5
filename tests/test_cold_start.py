"""Set-up paths that must give bitwise (or 1e-12) the answers of the general ones.

* the condensed path's state elimination by the dynamics' forward recursion against one
  sparse LU of the state block (the formulation it replaces), on every feature;
* the elimination shared by QPs with one equality matrix (with and without ``u_prev``);
* problem-level references against the same references given at every step.
"""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from conftest import random_problem
from test_vocabulary import CASES, random_instance

import msmpc
from msmpc.errors import ShapeError
from msmpc.qp import assemble
from msmpc.qp import condensed as cond
from msmpc.qp.stepping import step_data, step_qp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import rotating_masses as rm

SMALL_CASES = [c for c in CASES if c != ("full", "stagewise")]


def _lu_state_map(qp):
    """``T``, ``Z`` from one sparse LU of the state block (written from the module docstring)."""
    free, group = cond.free_variables(qp)
    idx = qp.index
    n, nw = qp.n_variables, free.size
    x_vars = idx.x.ravel()
    n_x = idx.initial_rows.size + idx.dynamics_rows.size
    rows = qp.A[:n_x]
    members = np.flatnonzero(group >= 0)
    E = sp.csc_matrix((np.ones(members.size), (members, group[members])), shape=(n, nw))
    A_w = (rows @ E).toarray()
    sol = spla.splu(rows[:, x_vars].tocsc()).solve(np.hstack([-A_w, np.eye(n_x)]))
    T, Z = E.toarray(), np.zeros((n, n_x))
    T[x_vars], Z[x_vars] = sol[:, :nw], sol[:, nw:]
    return T, Z


def _trees():
    yield assemble(rm.build_problem(1, 6))
    for seed in range(2):
        for rh, branching in SMALL_CASES:
            for soft in (False, True):
                problem = random_instance(seed, rh, branching, soft=soft)[0]
                yield assemble(problem)
        for rh in (None, 1, 2, "full"):
            yield assemble(random_problem(seed, robust_horizon=rh)[0])


def test_the_recursion_is_the_lu_elimination_on_every_feature():
    count = 0
    for qp in _trees():
        free, group = cond.free_variables(qp)
        T, Z, blocks = cond._state_map(qp, free, group)
        assert blocks is not None  # assembled dynamics are always a recursion
        T, Z = T.toarray(), Z.toarray()
        T_ref, Z_ref = _lu_state_map(qp)
        np.testing.assert_allclose(T, T_ref, rtol=0, atol=1e-12 * max(1, np.abs(T_ref).max()))
        np.testing.assert_allclose(Z, Z_ref, rtol=0, atol=1e-12 * max(1, np.abs(Z_ref).max()))
        count += 1
    assert count >= 20


def test_dense_and_sparse_maps_condense_alike(monkeypatch):
    """Small QPs build T and Z dense, large ones sparse: the same condensed QP either way."""
    count = 0
    for qp in _trees():
        free, group = cond.free_variables(qp)
        T, Z, _ = cond._dense_state_map(qp, free, group)
        T_ref, Z_ref = _lu_state_map(qp)
        np.testing.assert_allclose(T, T_ref, rtol=0, atol=1e-12 * max(1, np.abs(T_ref).max()))
        np.testing.assert_allclose(Z, Z_ref, rtol=0, atol=1e-12 * max(1, np.abs(Z_ref).max()))
        forms = []
        for limit in (0, 2**40):  # every QP sparse, then every QP dense
            monkeypatch.setattr(cond, "DENSE_MAPS_LIMIT", limit)
            forms.append(cond._condense(replace(qp, A=qp.A.copy())))  # its own elimination
        sparse, dense = forms
        assert sp.issparse(sparse.T) and not sp.issparse(dense.T)
        scale = max(1.0, np.abs(dense.H).max())
        np.testing.assert_allclose(sparse.H, dense.H, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(
            sparse.C, dense.C, rtol=0, atol=1e-12 * max(1, abs(dense.C).max())
        )
        K = np.asarray(dense.K)
        np.testing.assert_allclose(sparse.K.toarray(), K, rtol=0, atol=1e-12 * max(1, abs(K).max()))
        np.testing.assert_allclose(
            sparse.K_x0, dense.K_x0, rtol=0, atol=1e-12 * max(1, abs(K).max())
        )
        count += 1
    assert count >= 20


def test_rows_that_are_not_a_recursion_take_the_lu():
    qp = assemble(random_problem(0, robust_horizon=1)[0])
    row = int(qp.index.dynamics_rows[0, 1, 0])
    extra = sp.csc_matrix(([0.5], ([row], [int(qp.index.x[0, 0, 0])])), shape=qp.A.shape)
    odd = replace(qp, A=(qp.A + extra).tocsc())  # couples x_2 to x_0: no longer a recursion
    assert cond.state_recursion(odd) is None
    free, group = cond.free_variables(odd)
    T, Z, blocks = cond._state_map(odd, free, group)
    T_ref, Z_ref = _lu_state_map(odd)
    assert blocks is None
    np.testing.assert_allclose(T.toarray(), T_ref, atol=1e-13)
    np.testing.assert_allclose(Z.toarray(), Z_ref, atol=1e-13)


def test_condensed_blocks_products_equal_dense_products():
    qp = assemble(rm.build_problem(1, 5))
    cq = cond.condense_qp(qp)
    T, Z = _lu_state_map(qp)
    PT = qp.P @ T
    np.testing.assert_allclose(cq.H, 0.5 * (T.T @ PT + PT.T @ T), atol=1e-10)
    np.testing.assert_allclose(cq.K[: cq.n_variables].toarray(), PT.T @ Z, atol=1e-10)
    np.testing.assert_allclose(cq.K_init, cq.K[:, : cq.n_init].toarray(), atol=0)


def test_the_elimination_is_shared_by_qps_of_one_equality_matrix():
    prob = rm.build_problem(1, 5)
    qp = assemble(prob)
    with_u = step_qp(qp, step_data(prob, np.ones(prob.nx), u_prev=np.zeros(prob.nu)))
    assert with_u.A is qp.A and with_u.P is not qp.P  # the R_delta term at k = 0
    a, b = cond.condense_qp(qp), cond.condense_qp(with_u)
    assert a.T is b.T and a.Z is b.Z and not a.T.data.flags.writeable
    assert not np.array_equal(a.H, b.H)
    fresh = cond.condense_qp(assemble(prob))  # another A: its own elimination, equal values
    assert fresh.T is not a.T and (fresh.T != a.T).nnz == 0 and np.array_equal(fresh.H, a.H)


# ---- problem-level references ------------------------------------------------------------
def _tracking(**refs):
    s1 = msmpc.LinearSystem([[0, 1], [0, 0]], [[0], [1]]).discretize(0.1)
    s2 = msmpc.LinearSystem([[0, 1], [0, -0.3]], [[0], [1.2]]).discretize(0.1)
    cost = msmpc.QuadraticCost(Q=np.diag([1.0, 0.2]), R=[[0.1]], R_delta=[[0.5]],
                               S=[[0.01], [0.0]])  # fmt: skip
    return msmpc.MultiStageProblem(
        [s1, s2], horizon=10, robust_horizon=1, stage_cost=cost,
        terminal_cost=msmpc.QuadraticCost(Q=5 * np.eye(2)), u_min=-1, u_max=1, **refs,
    )  # fmt: skip


SCHEDULE = np.column_stack([np.linspace(0.0, 1.0, 11), np.zeros(11)])


@pytest.mark.parametrize("solver", ["auto", "piqp", "daqp", "tree"])
@pytest.mark.parametrize("refs", [dict(x_ref=[1.0, 0.0], u_ref=[0.1]),
                                  dict(x_ref=SCHEDULE)])  # fmt: skip
def test_problem_references_equal_the_same_references_at_every_step(solver, refs):
    if solver not in msmpc.available_solvers() and solver != "auto":
        pytest.skip(f"{solver} not installed")
    own, plain = _tracking(**refs), _tracking()
    a = msmpc.solve(own, [0.0, 0.0], solver=solver)
    b = msmpc.solve(plain, [0.0, 0.0], solver=solver, **refs)
    assert a.status == b.status == "optimal"
    assert a.objective == pytest.approx(b.objective, rel=1e-12)
    np.testing.assert_allclose(a.scenario_costs, b.scenario_costs, rtol=1e-12)
    np.testing.assert_allclose(a.u, b.u, atol=1e-12)


@pytest.mark.parametrize("mode", ["receding", "shrinking"])
@pytest.mark.parametrize("solver", ["auto", "piqp"])
def test_closed_loops_with_problem_references(mode, solver):
    own, plain = _tracking(x_ref=SCHEDULE), _tracking()
    c_own = msmpc.MPC(own, mode=mode, solver=solver, initial_input=[0.0])
    c_plain = msmpc.MPC(plain, mode=mode, solver=solver, initial_input=[0.0])
    x, A, B = np.zeros(2), own.A[0, 0], own.B[0, 0]
    for k in range(10):
        window = SCHEDULE[k:] if mode == "shrinking" else SCHEDULE
        u = c_own.step(x)
        np.testing.assert_allclose(u, c_plain.step(x, x_ref=window), atol=1e-12)
        x = A @ x + B @ u
    # a step's own reference replaces the problem's
    c_own.reset(), c_plain.reset()
    np.testing.assert_allclose(c_own.step(x, x_ref=[0.5, 0.0]), c_plain.step(x, x_ref=[0.5, 0.0]),
                               atol=1e-12)  # fmt: skip
    # closed_loop records the reference the problem set
    plant = msmpc.DiscreteSystem(A, B)
    res = msmpc.closed_loop(plant, msmpc.MPC(own, mode=mode), x0=[0.0, 0.0], steps=10)
    rows = SCHEDULE[:10] if mode == "shrinking" else np.repeat(SCHEDULE[:1], 10, axis=0)
    np.testing.assert_array_equal(res.x_ref, rows)


def test_a_shrinking_tail_takes_the_schedule_tail_and_like_reassembly_the_new_reference():
    own = _tracking(x_ref=SCHEDULE, u_ref=np.full((10, 1), 0.2))
    tail = own.shrink(3)
    np.testing.assert_array_equal(tail.references[0], SCHEDULE[3:])
    assert tail.references[1].shape == (7, 1)
    other = _tracking(x_ref=[0.3, 0.0])
    re = assemble(other, like=assemble(own))
    fresh = assemble(other)
    np.testing.assert_array_equal(re.q, fresh.q)
    assert re.offset == fresh.offset != 0.0


def test_constant_references_cost_nothing_per_step():
    # a constant target rides on the x-only kernel: the same arrays every step
    own = _tracking(x_ref=[1.0, 0.0])
    qp = assemble(own)
    d1, d2 = step_data(own, [0.1, 0.0]), step_data(own, [0.2, 0.0])
    assert step_qp(qp, d1).q is step_qp(qp, d2).q
    ctrl = msmpc.MPC(own, solver="daqp", initial_input=[0.0])
    for _ in range(3):
        ctrl.step(np.array([0.1, 0.0]))
    h = ctrl.horizons[(own.horizon, False)]
    assert h.kernels and not h.data_kernels  # the x-only kernel, no data kernel
    ctrl.reset()
    plain = msmpc.MPC(_tracking(), solver="daqp", initial_input=[0.0])
    np.testing.assert_allclose(ctrl.step(np.array([0.1, 0.0])),
                               plain.step(np.array([0.1, 0.0]), x_ref=[1.0, 0.0]), atol=1e-12)  # fmt: skip


@pytest.mark.parametrize("bad, error", [
    (dict(x_ref=[1.0, 0.0, 0.0]), "x_ref must have shape"),
    (dict(x_ref=np.zeros((5, 2))), r"x_ref must have shape \(2,\) or \(11, 2\)"),
    (dict(u_ref=[np.nan]), "u_ref"),
    (dict(x_ref="a"), "x_ref"),
])  # fmt: skip
def test_bad_problem_references_are_refused_at_construction(bad, error):
    with pytest.raises(msmpc.MSMPCError, match=error):
        _tracking(**bad)
    with pytest.raises(ShapeError):
        _tracking(x_ref=np.zeros((11, 3)))


def test_bad_input_to_the_new_public_helpers_raises():
    from msmpc.experiments.loop import own_reference

    with pytest.raises(msmpc.ValidationError, match="qp must be a TreeQP"):
        cond.state_recursion("not a qp")
    ctrl = msmpc.MPC(_tracking(x_ref=[1.0, 0.0]))
    np.testing.assert_array_equal(own_reference(ctrl, 3), [1.0, 0.0])
    assert own_reference(ctrl, 0, which=1) is None  # no u_ref on this problem
    for k, which in ((-1, 0), (0, 2), (1.5, 0), (True, 0)):
        with pytest.raises(msmpc.ValidationError, match="own_reference needs"):
            own_reference(ctrl, k, which)


def _same_partition(a, b):
    """Whether two labellings group the same elements together."""
    pairs = np.unique(np.column_stack([a, b]), axis=0)
    return np.unique(pairs[:, 0]).size == pairs.shape[0] == np.unique(pairs[:, 1]).size


@pytest.mark.parametrize("seed", range(6))
def test_union_find_components_are_csgraphs(seed):
    """``_components`` against scipy's connected components, on chains, stars and noise."""
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 300))
    m = int(rng.integers(0, 2 * n))
    a, b = rng.integers(0, n, m), rng.integers(0, n, m)
    if seed % 2:  # a long chain (non-anticipativity of many scenarios) in shuffled order
        perm = rng.permutation(n)
        a, b = np.r_[a, perm[:-1]], np.r_[b, perm[1:]]
    label = cond._components(n, a, b)
    _, ref = connected_components(sp.coo_matrix((np.ones(a.size), (a, b)), shape=(n, n)),
                                  directed=False)  # fmt: skip
    assert _same_partition(label, ref)
    assert np.all(label <= np.arange(n)) and np.all(label[label] == label)  # smallest member


@pytest.mark.parametrize("case", SMALL_CASES)
def test_tie_groups_are_the_tie_rows_components(case):
    """Each input's group: the connected component of the tie rows, read independently."""
    from scipy.sparse.csgraph import connected_components

    prob = random_instance(5, *case)[0]
    qp = assemble(prob)
    idx = qp.index
    n_x = idx.initial_rows.size + idx.dynamics_rows.size
    ties = qp.A[n_x:].tocsr()
    cols = [ties.indices[ties.indptr[i] : ties.indptr[i + 1]] for i in range(ties.shape[0])]
    edges = np.array([c for c in cols if c.size == 2]).reshape(-1, 2)
    n = qp.n_variables
    adj = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, ref = connected_components(adj, directed=False)
    free, group = cond.free_variables(qp)
    u = np.sort(idx.u.ravel())
    assert _same_partition(group[u], ref[u])
    assert np.array_equal(free[group[u]], [u[ref[u] == ref[v]].min() for v in u])
