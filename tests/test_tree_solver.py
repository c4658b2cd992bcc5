"""The tree interior point (solver="tree"): node form, Newton steps, answers and hand-overs."""

from __future__ import annotations

import gc
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import rotating_masses as rm
from fuzz_trees import draw_case
from reference_qp import solve_reference
from rescale import rescaled_instance
from test_rescaling import UNITS
from test_vocabulary import random_instance

import msmpc
from msmpc.qp import step_data, step_qp
from msmpc.qp.node_form import node_form, node_form_reason
from msmpc.solvers import TreeWorkspace
from msmpc.solvers import _tree_kernels as kernels
from msmpc.solvers._node_scaling import node_scaling
from msmpc.solvers._tree_layout import tree_layout
from msmpc.solvers.auto import auto_backend

pytestmark = pytest.mark.skipif("tree" not in msmpc.available_solvers(), reason="no numba")


def _dense_node_qp(form, vec):
    """The node QP written out densely from its blocks (an independent reading of them)."""
    n = form.n_entries
    H = np.zeros((n, n))
    eq_rows, eq_rhs, rows, rhs = [], [], [], []
    for k in range(form.n_nodes):
        o, nv, nx, p = form.off_v[k], form.nv[k], form.nxt[k], form.parent[k]
        H[o : o + nv, o : o + nv] = form.H[form.off_H[k] : form.off_H[k + 1]].reshape(nv, nv)
        for i in range(nx):
            row = np.zeros(n)
            row[o + i] = 1.0
            if p >= 0:
                kp = form.nv[p]
                E = form.E[form.off_E[k] : form.off_E[k + 1]].reshape(nx, kp)
                row[form.off_v[p] : form.off_v[p] + kp] -= E[i]
            eq_rows.append(row)
            eq_rhs.append(vec.e[o + i])
        m = form.off_r[k + 1] - form.off_r[k]
        C = form.C[form.off_C[k] : form.off_C[k + 1]].reshape(m, nv)
        for r in range(m):
            row = np.zeros(n)
            row[o : o + nv] = C[r]
            rows.append(row)
            rhs.append(vec.d[form.off_r[k] + r])
    for j in range(form.bpos.size):
        row = np.zeros(n)
        row[form.bpos[j]] = form.bsgn[j]
        rows.append(row)
        rhs.append(vec.beta[j])
    return H, vec.g, np.array(rows), np.array(rhs), np.array(eq_rows), np.array(eq_rhs)


def _stepped(seed, **case):
    problem, spec, data = random_instance(seed, **case)
    x0 = data.pop("x0")
    qp = step_qp(msmpc.qp.assemble(problem), step_data(problem, x0, **data))
    return problem, spec, data, x0, qp


FEATURE_CASES = [
    dict(seed=11, robust_horizon=1, branching="delayed", n_sys=2, N=5, disturbance=True),
    dict(seed=12, robust_horizon=2, branching="delayed", n_sys=2, N=4, disturbance=True),
    dict(seed=13, robust_horizon="full", branching="delayed", n_sys=2, N=3, disturbance=False),
    dict(seed=14, robust_horizon=1, branching="stagewise", n_sys=2, N=3, disturbance=True),
    dict(seed=15, robust_horizon=2, branching="stagewise", n_sys=1, N=3, disturbance=True),
]


@pytest.mark.parametrize("case", FEATURE_CASES)
def test_node_form_is_the_tree_qp(case):
    # every feature on (affine terms, disturbance vertices, mixed and soft rows, terminal
    # set, rate limits and weights): the node QP, written out densely and solved by
    # Clarabel, has the tree QP's minimiser and objective
    case = dict(case)
    _, _, _, _, qp = _stepped(case.pop("seed"), **case)
    form = node_form(qp)
    assert form is not None, node_form_reason(qp)
    H, g, G, h, A, b = _dense_node_qp(form, form.vectors(qp, qp.b))
    v = qpsolvers.solve_qp(sp.csc_matrix(H), g, sp.csc_matrix(G), h, sp.csc_matrix(A), b,
                           solver="clarabel", tol_gap_abs=1e-11, tol_gap_rel=1e-11,
                           tol_feas=1e-11)  # fmt: skip
    ref = msmpc.solvers.solve_qp(qp, qp.b, solver="piqp")
    assert abs(0.5 * v @ H @ v + g @ v + qp.offset - qp.objective(ref.z)) <= 1e-6 * max(
        1.0, abs(qp.objective(ref.z))
    )
    np.testing.assert_allclose(form.primal(v), ref.z, atol=1e-5)


@pytest.mark.parametrize("case", FEATURE_CASES)
def test_riccati_newton_step_solves_the_dense_kkt_system(case):
    case = dict(case)
    _, _, _, _, qp = _stepped(case.pop("seed"), **case)
    form = node_form(qp)
    H, _, G, _, A, _ = _dense_node_qp(form, form.vectors(qp, qp.b))
    rng = np.random.default_rng(0)
    n = form.n_entries
    lay = tree_layout(form)
    W_r, W_b = rng.uniform(0.1, 2.0, form.row_of.size), rng.uniform(0.1, 2.0, form.bpos.size)
    M, Pm, S, Q, acc, tmp, *vectors = kernels.new_work(lay.kernel, lay.max_lanes, lay.max_nv)
    kernels._factor(lay.kernel, W_r, W_b, 0.0, M, Pm, S, Q, acc)
    is_x = np.zeros(n, dtype=bool)
    for k in range(form.n_nodes):
        is_x[form.off_v[k] : form.off_v[k] + form.nxt[k]] = True
    ghat, re = rng.normal(size=n), np.zeros(n)
    re[is_x] = rng.normal(size=is_x.sum())
    dv, dpi = np.zeros(n), np.zeros(n)
    _, dv_b, dpi_b, mm, tv, pv, _ = vectors
    kernels._solve(lay.kernel, M, Pm, lay.to_batched(ghat), lay.to_batched(re), dv_b, dpi_b, mm,
                   tv, pv, acc, tmp)  # fmt: skip
    dv, dpi = lay.to_flat(dv_b), lay.to_flat(dpi_b)
    K = np.block([[H + G.T @ np.diag(np.concatenate([W_r, W_b])) @ G, A.T],
                  [A, np.zeros((A.shape[0], A.shape[0]))]])  # fmt: skip
    exact = np.linalg.solve(K, np.concatenate([-ghat, re[is_x]]))
    np.testing.assert_allclose(dv, exact[:n], atol=1e-9 * max(1.0, np.abs(exact).max()))
    np.testing.assert_allclose(dpi[is_x], exact[n:], atol=1e-9 * max(1.0, np.abs(exact).max()))


@pytest.mark.parametrize("case", FEATURE_CASES)
def test_predicted_residuals_are_the_residuals_after_the_step(case):
    # the Newton direction zeroes the linearised residuals: a step of length alpha leaves
    # (1 - alpha) of each, and of stationarity also -alpha * delta * dv (the direction
    # solves the system regularised by delta, taken large here so that the term shows)
    case = dict(case)
    _, _, _, _, qp = _stepped(case.pop("seed"), **case)
    form = node_form(qp)
    lay = tree_layout(form)
    L, vec = lay.kernel, form.vectors(qp, qp.b)
    data = (lay.to_batched(vec.g), lay.to_batched(vec.e), vec.d, vec.beta)
    n_v, m_r, m_b = L[8][-1], L[22][-1], L[19].size
    work = kernels.new_work(L, lay.max_lanes, lay.max_nv)
    iw = kernels.inequality_work(m_r, m_b)
    delta = 1e-4 * lay.hessian_scale
    it = (np.zeros(n_v), np.zeros(n_v), np.ones(m_r), np.ones(m_r), np.ones(m_b), np.ones(m_b))
    res = (np.zeros(n_v), np.zeros(n_v), np.zeros(m_r), np.zeros(m_b))
    mu0, _ = kernels._initial_point(L, data, it, res, work, kernels.start_work(L), delta)
    norms = np.zeros(2)
    for _ in range(4):
        kernels._residuals(L, data, it, res, norms, work[4], work[5], work[12])
        mu = (it[2] @ it[3] + it[4] @ it[5]) / (m_r + m_b)
        alpha = kernels._predictor_corrector(L, it, res, work, iw, mu, mu0, delta)
        assert 0.0 < alpha <= 1.0
        predicted = tuple(r.copy() for r in res)
        kernels._predict(predicted, alpha, delta, work[7])
        kernels._residuals(L, data, it, res, norms, work[4], work[5], work[12])
        delta_term = np.abs(alpha * delta * work[7]).max()
        for p, r, size in zip(predicted, res, (norms[0], norms[1], norms[1], norms[1]),
                              strict=True):  # fmt: skip
            np.testing.assert_allclose(p, r, rtol=0.0, atol=1e-9 * max(size, 1e-300))
        assert delta_term > 10 * 1e-9 * norms[0]  # the delta term is more than rounding


def test_stagewise_tree_has_do_mpcs_nodes_and_a_delayed_root_decides_the_shared_inputs():
    qp = msmpc.qp.assemble(rm.build_problem(2, horizon=6))
    form = node_form(qp, qp.with_initial_state(rm.X0))
    # stage k of do-mpc's tree has min(9**k, 81) nodes
    assert form.n_nodes == sum(min(9**k, 81) for k in range(7))
    # rate terms carry the parent's input: 2 carried + 8 states + 2 inputs
    assert form.nv[form.stage == 3].tolist() == [12] * 81
    prob, x0 = msmpc.MultiStageProblem(
        systems=[msmpc.DiscreteSystem(np.eye(2) * a, [[0.0], [1.0]]) for a in (0.9, 1.1)],
        horizon=4, robust_horizon=2, stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[1.0]]),
        u_min=-1.0, u_max=1.0,
    ), np.array([1.0, -1.0])  # fmt: skip
    qp = msmpc.qp.assemble(prob)
    form = node_form(qp, qp.with_initial_state(x0))
    root = np.flatnonzero(form.parent < 0)
    assert root.size == 1 and form.nv[root[0]] - form.nxt[root[0]] == 2  # u_0 and u_1
    plan = msmpc.solve(prob, x0, solver="tree")
    assert plan.solver_status.startswith("tree: converged")
    np.testing.assert_allclose(plan.u, msmpc.solve(prob, x0, solver="piqp").u, atol=1e-7)


def test_batched_layout_groups_a_stages_nodes_and_maps_back_exactly():
    qp = msmpc.qp.assemble(rm.build_problem(2, horizon=6))
    form = node_form(qp, qp.with_initial_state(rm.X0))
    lay = tree_layout(form)
    assert tree_layout(form) is lay  # built once per form
    start, ns, bk, bnx = lay.kernel[0], lay.kernel[1], lay.kernel[2], lay.kernel[3]
    # one batch per stage here (every node of a stage has the same sizes): 1, 9, 81, ... nodes
    assert ns.tolist() == [min(9**k, 81) for k in range(7)]
    for b in range(ns.size):
        nodes = np.arange(start[b], start[b + 1])
        assert np.unique(form.stage[nodes]).size == 1
        assert set(form.nv[nodes]) == {bk[b]} and set(form.nxt[nodes]) == {bnx[b]}
    # entry i of lane t at offset + i * lanes + t: a permutation, undone by to_flat
    assert np.array_equal(np.sort(lay.perm), np.arange(form.n_entries))
    v = np.random.default_rng(0).normal(size=form.n_entries)
    assert np.array_equal(lay.to_flat(lay.to_batched(v)), v)
    b2 = 2  # stage 2: node t's vector entries sit t apart, one lane of 81
    n = start[b2] + 5
    flat = np.arange(form.off_v[n], form.off_v[n + 1])
    assert np.array_equal(lay.perm[flat], lay.kernel[8][b2] + np.arange(bk[b2]) * 81 + 5)
    # a stage that branches has no direct parent map; one that continues the chains has
    direct = lay.kernel[13]
    assert direct.tolist() == [0, 0, 0, 1, 1, 1, 1]


def test_random_trees_agree_with_the_independent_formulation_and_piqp():
    rng = np.random.default_rng(24)
    by_tree = eligible = checked = 0
    for _ in range(30):
        case = draw_case(rng)
        kw = dict(case)
        problem, spec, data = random_instance(kw.pop("seed"), **kw)
        try:
            plan = msmpc.solve(problem, solver="tree", **data)
        except msmpc.InfeasibleError:
            with pytest.raises(msmpc.InfeasibleError):
                msmpc.solve(problem, solver="piqp", **data)
            continue
        obj, _, _ = solve_reference(spec, data["x0"], data["x_ref"], data["u_ref"], data["u_prev"])
        assert abs(plan.objective - obj) <= 1e-6 * max(1.0, abs(obj)), case
        np.testing.assert_allclose(plan.u, msmpc.solve(problem, solver="piqp", **data).u,
                                   atol=1e-5)  # fmt: skip
        assert plan.is_optimal(1e-6)
        checked += 1
        qp = msmpc.qp.assemble(problem)
        if node_form_reason(qp) is None:  # not blocked: the answer should be the tree's own
            eligible += 1
            by_tree += plan.solver_status.startswith("tree: converged")
    assert checked >= 20 and eligible >= 10 and by_tree >= 0.9 * eligible


def test_balanced_node_form_is_the_same_qp_in_other_variables():
    _, _, _, _, qp = _stepped(**FEATURE_CASES[3])
    form = node_form(qp)
    rng = np.random.default_rng(5)
    d = 2.0 ** rng.integers(-20, 20, qp.n_variables)
    f = 2.0 ** rng.integers(-20, 20, qp.n_inequalities)
    sc = node_scaling(form, d, f, 2.0**-30)
    node_qp, _ = form.forward(qp, qp.b)
    H, g, C, h, Eq, e = _dense_node_qp(form, node_qp.vectors)
    Hs, gs, Cs, hs, Eqs, es = _dense_node_qp(sc.form, sc.forward(node_qp).vectors)
    S = np.diag(sc.s)
    # v = S v_hat: the cost times the cost factor, each row times its factor (exact: powers of 2)
    np.testing.assert_array_equal(Hs, 2.0**-30 * S @ H @ S)
    np.testing.assert_array_equal(gs, 2.0**-30 * S @ g)
    row_factor = np.concatenate([sc.f, 1.0 / sc.s[form.bpos]])
    np.testing.assert_array_equal(Cs, row_factor[:, None] * C @ S)
    np.testing.assert_array_equal(hs, row_factor * h)
    own = np.concatenate([form.off_v[k] + np.arange(form.nxt[k]) for k in range(form.n_nodes)])
    np.testing.assert_array_equal(Eqs, Eq @ S / sc.s[own][:, None])
    np.testing.assert_array_equal(es, e / sc.s[own])
    # a carried copy (an entry of no variable of its own) keeps its unit dynamics row
    copies = np.setdiff1d(np.arange(form.n_entries), form.zpos)
    rows = np.flatnonzero(np.isin(own, copies))
    assert rows.size and np.array_equal(Eqs[rows], Eq[rows])
    # the answer maps back: the same minimiser and multipliers with and without the change of
    # variables (mild factors: random ones of 2^±20 would make a badly scaled QP of it)
    mild = node_scaling(form, 2.0 ** rng.integers(-3, 4, qp.n_variables),
                        2.0 ** rng.integers(-3, 4, qp.n_inequalities), 0.25)  # fmt: skip
    solve = msmpc.solvers.tree_ipm.solve_node_qp
    point, direct = mild.inverse(solve(mild.forward(node_qp))), solve(node_qp)
    assert point.status == direct.status == "optimal"
    for name in ("z", "lam", "mu"):
        a, b = getattr(point, name), getattr(direct, name)
        np.testing.assert_allclose(a, b, atol=1e-7 * max(1.0, np.abs(b).max()))


def test_rescaled_trees_are_answered_by_the_tree_itself():
    # in any units the interior point stops where the certificate holds: before balanced
    # units only 42 of these 126 solves were the tree's own certified answers (the other
    # 84 went to PIQP; benchmarks/tree_solver.py --table units)
    rng = np.random.default_rng(2212)
    own = eligible = 0
    for _ in range(20):
        kw = dict(draw_case(rng))
        problem, _, data = random_instance(kw.pop("seed"), **kw)
        if node_form_reason(msmpc.qp.assemble(problem)) is not None:
            continue
        try:
            base = msmpc.solve(problem, solver="piqp", **data)
        except msmpc.InfeasibleError:
            continue
        for sx, su, sc in [(1.0, 1.0, 1.0), *UNITS]:
            new, d = rescaled_instance(problem, data, sx, su, sc)
            plan = msmpc.solve(new, solver="tree", **d)
            eligible += 1
            own += plan.solver_status.startswith("tree: converged")
            size = max(1.0, float(np.abs(base.u).max()))
            assert np.abs(plan.u / su - base.u).max() <= 1e-5 * size, (kw, sx, su, sc)
            assert abs(plan.objective / sc - base.objective) <= 1e-6 * max(1.0, abs(base.objective))
    assert eligible >= 100 and own == eligible


def test_the_badly_scaled_cstr_is_answered_by_the_tree_itself():
    # do-mpc's CSTR: heat input ~1e4, concentrations ~1, input-rate weights ~1e-7
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    import cstr

    ctrl = cstr.build_controller(linearization="current", method="collocation", iterations=2,
                                 solver="tree")  # fmt: skip
    res = msmpc.closed_loop(cstr.true_plant(1.05, 0.9), ctrl, cstr.X0, 5,
                            reference=cstr.x_reference())  # fmt: skip
    assert {r.solver for r in ctrl.mpc.records} == {"tree"}
    assert all(r.solver_status.startswith("tree: converged") for r in ctrl.mpc.records)
    ref = cstr.build_controller(linearization="current", method="collocation", iterations=2)
    again = msmpc.closed_loop(cstr.true_plant(1.05, 0.9), ref, cstr.X0, 5,
                              reference=cstr.x_reference())  # fmt: skip
    # the heat input's weight is 1e-7 of the concentration's: certified answers may differ in
    # it by 1e-4 relative while the cost and the states agree far more closely
    np.testing.assert_allclose(res.u, again.u, rtol=1e-4)
    np.testing.assert_allclose(res.x, again.x, rtol=1e-7)
    cost, cost_piqp = (cstr.closed_loop_cost(r.x, r.u) for r in (res, again))
    assert abs(cost - cost_piqp) <= 1e-7 * abs(cost_piqp)


def test_move_blocking_has_no_node_form_and_piqp_answers():
    problem, _, data = random_instance(3, robust_horizon=1, N=4, control_horizon=2)
    qp = msmpc.qp.assemble(problem)
    assert "blocking" in node_form_reason(qp)
    plan = msmpc.solve(problem, solver="tree", **data)
    assert plan.is_optimal() and "sparse PIQP" in plan.solver_status


def test_mpc_on_the_tree_path_gives_piqps_closed_loop():
    loops = {}
    for solver in ("tree", "piqp"):
        ctrl = msmpc.MPC(rm.build_problem(1, horizon=10), solver=solver, initial_input=np.zeros(2))
        loops[solver] = msmpc.closed_loop(rm.plant(), ctrl, rm.X0, 15)
        assert {r.solver for r in ctrl.records} == {solver}
    assert np.abs(loops["tree"].x - loops["piqp"].x).max() <= 1e-6


def test_a_controllers_alternating_qps_keep_their_node_forms():
    # the first step (no u_prev) and the later ones (a rate term on u_0 - u_prev) are two
    # QPs: every reset alternates them, and each node form is built once, not per loop
    ctrl = msmpc.MPC(rm.build_problem(1, horizon=6), solver="tree")
    loops = [msmpc.closed_loop(rm.plant(), ctrl, rm.X0, 5).x for _ in range(3)]
    ws = ctrl._steps.tree[(6, False)]
    assert (ws.n_setups, ws.n_updates) == (2, 13)
    assert {r.solver for r in ctrl.records} == {"tree"}
    assert all(np.array_equal(loops[0], x) for x in loops[1:])  # the same solves, bitwise


def test_controllers_of_one_shared_qp_share_its_node_forms():
    from msmpc.solvers.tree_ipm import shared_node_form

    loops, forms = [], []
    for _ in range(2):  # equal problems: the second controller takes the first's QPs
        ctrl = msmpc.MPC(rm.build_problem(1, horizon=6), solver="tree")
        loops.append(msmpc.closed_loop(rm.plant(), ctrl, rm.X0, 3).x)
        forms.append([e.form for e in ctrl._steps.tree[(6, False)]._forms])
    assert len(forms[1]) == 2 and all(a is b for a, b in zip(*forms, strict=True))
    assert np.array_equal(*loops)
    qp = ctrl.horizons[(6, False)].qp
    assert shared_node_form(qp, qp.with_initial_state(rm.X0)) in forms[0]
    other = msmpc.qp.assemble(rm.build_problem(1, horizon=6))  # equal, other matrices
    assert shared_node_form(other, other.with_initial_state(rm.X0)) not in forms[0]
    with pytest.raises(msmpc.ValidationError, match="TreeQP"):
        shared_node_form("not a qp", np.zeros(3))


def test_a_tree_workspace_keeps_a_bounded_number_of_forms_for_live_matrices():
    from msmpc.solvers.tree_ipm import MAX_FORMS

    ws = TreeWorkspace()
    qps = [msmpc.qp.assemble(rm.build_problem(1, horizon=3 + i)) for i in range(MAX_FORMS + 1)]
    answers = [ws.solve(qp, qp.with_initial_state(rm.X0)).z for qp in qps]
    assert ws.n_setups == MAX_FORMS + 1
    again = ws.solve(qps[-1], qps[-1].with_initial_state(rm.X0))  # kept: updated
    assert (ws.n_setups, ws.n_updates) == (MAX_FORMS + 1, 1)
    assert np.array_equal(again.z, answers[-1])
    ws.solve(qps[0], qps[0].with_initial_state(rm.X0))  # the least recently used: dropped
    assert ws.n_setups == MAX_FORMS + 2
    # an equal QP of other matrix objects is not answered on a kept form (identity, held weakly)
    fresh = msmpc.qp.assemble(rm.build_problem(1, horizon=3))
    ws.solve(fresh, fresh.with_initial_state(rm.X0))
    assert ws.n_setups == MAX_FORMS + 3


def test_a_long_closed_loop_on_the_tree_path_keeps_flat_memory():
    sys_ = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
    prob = msmpc.MultiStageProblem(
        systems=[sys_, msmpc.DiscreteSystem(sys_.A, 1.2 * sys_.B)], horizon=8, robust_horizon=1,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]]), u_min=-1.0, u_max=1.0,
    )  # fmt: skip
    ctrl = msmpc.MPC(prob, solver="tree", max_records=100)
    plant = msmpc.DiscreteSystem(sys_.A, sys_.B)
    x = np.array([1.0, 0.0])
    tracemalloc.start()
    sizes = []
    for k in range(2000):
        x = plant.A @ x + plant.B @ ctrl.step(x) + 0.01 * np.sin(0.1 * k)
        if k in (500, 1999):
            gc.collect()  # retained memory, not garbage a later collection frees
            sizes.append(tracemalloc.get_traced_memory()[0])
    tracemalloc.stop()
    assert {r.solver for r in ctrl.records} == {"tree"}
    assert sizes[1] - sizes[0] < 200_000  # bytes: no growth with the number of steps


def test_infeasible_and_unbounded_trees_go_to_piqp_and_raise_what_it_raises():
    sys_ = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(0.1)
    bad = msmpc.MultiStageProblem([sys_], horizon=5, u_min=-1, u_max=1,
                                  stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[1.0]]),
                                  terminal_x_min=[3.0, -np.inf])  # fmt: skip
    with pytest.raises(msmpc.InfeasibleError):
        msmpc.solve(bad, [0.0, 0.0], solver="tree")
    free = msmpc.MultiStageProblem([sys_], horizon=5, stage_cost=msmpc.QuadraticCost(r=[1.0]))
    with pytest.raises(msmpc.UnboundedError):
        msmpc.solve(free, [0.0, 0.0], solver="tree")


def test_auto_takes_the_tree_for_wide_trees_only():
    # the rule of msmpc.solvers.auto (measured by benchmarks/tree_solver.py --table rule)
    big = msmpc.qp.assemble(rm.build_problem(2))  # 81 scenarios, 8 states
    assert auto_backend(big, tree=True) == "tree"  # a controller's fixed matrices
    assert auto_backend(big) == "piqp"  # a one-shot solve: the node form not reused
    small = msmpc.qp.assemble(rm.build_problem(1, horizon=5))  # condensed
    assert auto_backend(small) == "daqp"
    soft9 = msmpc.qp.assemble(rm.build_problem(1).with_options(soft_state=True))
    assert auto_backend(soft9, tree=True) == "piqp"  # 9 scenarios: parity, PIQP kept
    for S, taken in ((64, "piqp"), (256, "tree")):  # terminal-only: reduced up to 256
        assert auto_backend(msmpc.qp.assemble(_sasa_grid(S, 30)), tree=True) == taken
    cost = msmpc.QuadraticCost(Q=np.eye(2), R=1e-2 * np.eye(1))
    for S, taken in ((32, "piqp"), (64, "tree")):  # 2 states: from 64 scenarios on
        wide = _sasa_grid(S, 99).with_options(stage_cost=cost)
        assert auto_backend(msmpc.qp.assemble(wide), tree=True) == taken


def _sasa_grid(S: int, N: int) -> msmpc.MultiStageProblem:
    """The paper's plant on a delayed tree of S stiffness values (terminal cost and bound)."""
    ks = np.linspace(2.4, 3.6, S)
    systems = [msmpc.LinearSystem([[0, 1], [-k, 0]], [[0], [1.0]]).discretize(1 / 99, "zoh")
               for k in ks]  # fmt: skip
    return msmpc.MultiStageProblem(
        systems=systems, horizon=N, robust_horizon=1,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
        u_min=-1.0, u_max=1.0,
        terminal_x_max=np.column_stack([1.0 / ks, np.full(S, np.inf)]),
    )  # fmt: skip


def test_auto_mpc_on_a_wide_tree_gives_piqps_closed_loop_by_the_tree():
    prob = rm.build_problem(2, horizon=8)
    loops = {}
    for solver in ("auto", "piqp"):
        ctrl = msmpc.MPC(prob, solver=solver, initial_input=np.zeros(2))
        loops[solver] = (msmpc.closed_loop(rm.plant(), ctrl, rm.X0, 4), ctrl)
    assert {r.solver for r in loops["auto"][1].records} == {"tree"}
    np.testing.assert_allclose(loops["auto"][0].x, loops["piqp"][0].x, atol=1e-6)
    # new matrices at every step (successive linearisation) would build a node form at
    # every step: auto's horizons go back to PIQP once the systems are updated
    ctrl = loops["auto"][1]
    ctrl.update_systems(prob.systems)
    ctrl.step(rm.X0)
    assert ctrl.records[-1].solver == "piqp"


def test_an_answer_the_certificate_rejects_is_solved_again_tighter_before_piqp():
    from msmpc.control._horizon import tree_solution
    from msmpc.qp.certificate import certify

    qp = msmpc.qp.assemble(rm.build_problem(1, horizon=8))
    b = qp.with_initial_state(rm.X0)
    loose = TreeWorkspace(eps_gap=1e-8)  # leaves a constraint undecided here
    first = certify(qp, b, loose.solve(qp, b), 1e-6)
    assert first.status == "inaccurate" and "complementarity" in first.solver_status
    workspaces = {}
    sol = tree_solution(workspaces, (8, False), qp, b, {"eps_gap": 1e-8}, 1e-6)
    assert sol.status == "optimal" and sol.iterations > first.iterations
    ref = msmpc.solvers.solve_qp(qp, b, solver="piqp")
    assert abs(qp.objective(sol.z) - qp.objective(ref.z)) <= 1e-7 * abs(qp.objective(ref.z))
    u0 = qp.index.u[0, 0]
    np.testing.assert_allclose(sol.z[u0], ref.z[u0], atol=1e-5)


def test_the_tree_rule_and_layout_take_only_their_own_types():
    from msmpc.solvers.auto import prefers_tree

    with pytest.raises(msmpc.ValidationError, match="TreeQP"):
        prefers_tree(np.zeros(3))
    with pytest.raises(msmpc.ValidationError, match="NodeForm"):
        tree_layout(msmpc.qp.assemble(rm.build_problem(1, horizon=3)))
    qp = msmpc.qp.assemble(rm.build_problem(1, horizon=3))
    with pytest.raises(msmpc.ValidationError, match="tighter"):
        TreeWorkspace().solve(qp, qp.with_initial_state(rm.X0), tighter="yes")


def test_tree_settings_are_checked():
    with pytest.raises(msmpc.UnknownOptionError, match="eps_abs"):
        TreeWorkspace(tolerance=1e-3)
    with pytest.raises(msmpc.ValidationError, match="max_iter"):
        TreeWorkspace(max_iter=0)
    with pytest.raises(msmpc.UnknownOptionError):
        msmpc.MPC(rm.build_problem(1, horizon=3), solver="tree", solver_options={"rho": 1.0})
    assert "tree" in msmpc.available_solvers()
    with pytest.raises(msmpc.ValidationError, match="TreeQP"):
        TreeWorkspace().solve("not a qp", np.zeros(2))
    with pytest.raises(msmpc.ValidationError, match="TreeQP"):
        node_form("not a qp")
