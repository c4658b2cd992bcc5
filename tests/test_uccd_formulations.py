"""uccd formulations on small grids, against theory (continuous optimum, symmetry, limits)."""

import numpy as np
import pytest

import msmpc
from uccd.formulations import (
    MSCEvaluator,
    continuous_ccd_optimum,
    deterministic_ccd,
    msc_wcr_problem,
    olmc_wcr,
    olsc_wcr,
)
from uccd.inner import InnerLP, switching_time
from uccd.sasa import SASAUncertainty, sasa_system


def test_sasa_model_and_sets():
    sys_ = sasa_system(3.0, 2.0)
    np.testing.assert_allclose(sys_.A, [[0, 1], [-1.5, 0]])
    np.testing.assert_allclose(sys_.B, [[0], [0.5]])
    unc = SASAUncertainty()
    off = unc.offsets()
    assert off.shape == (8, 3)
    np.testing.assert_allclose(np.unique(off[:, 1]), [0.55, 1.45])
    np.testing.assert_allclose(np.unique(off[:, 2]), [-0.09, 0.09])
    assert unc.kj_offsets().shape == (4, 2)
    assert unc.scaled(0.0).offsets().shape == (1, 3)  # degenerate box: the nominal point
    assert unc.mu_k_min == pytest.approx(0.6)
    with pytest.raises(msmpc.ValidationError, match="s_f"):
        unc.scaled(-1.0)
    with pytest.raises(msmpc.ValidationError, match="J > 0"):
        sasa_system(1.0, 0.0)


def test_continuous_optimum_is_the_active_stationary_condition():
    c = continuous_ccd_optimum()
    # an independent numerical maximisation over k lands on the analytic active condition
    assert c["numerical_max_mu_k"] == pytest.approx(c["mu_k"], rel=1e-6)
    assert c["numerical_max_objective"] == pytest.approx(c["objective"], rel=1e-7)
    assert c["objective"] == pytest.approx(1.0 / c["mu_k"], rel=1e-12)  # k xi1(tf) = u_max active
    theta = np.sqrt(c["mu_k"]) * c["t_switch"]
    assert np.cos(theta) == pytest.approx(0.25, abs=1e-6)


def test_ccd_tr_converges_to_continuous_optimum():
    c = continuous_ccd_optimum()
    errs = []
    for nt in (20, 40, 80):
        r = deterministic_ccd(nt)
        errs.append(abs(r.objective - c["objective"]))
        assert r.objective <= c["objective"] + 1e-9  # TR with these bounds under-reaches
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 2e-4


def test_ccd_nt100_matches_paper_within_stated_tolerance():
    r = deterministic_ccd(100)
    # paper: 0.301 / 3.326 (3 significant digits); t_switch 0.727 is the first grid point u <= 0
    assert abs(r.objective - 0.301) < 5e-4
    assert abs(r.mu_k - 3.326) < 5e-4
    assert r.t_switch_grid == pytest.approx(72 / 99)


def test_inner_lp_certificates_and_bang_bang():
    lp = InnerLP(40)
    sol = lp.solve(3.3)
    assert sol.ok and sol.x[-1, 1] == pytest.approx(0.0, abs=1e-8)
    assert 3.3 * sol.x[-1, 0] <= 1.0 + 1e-8
    assert np.all(np.abs(sol.u) <= 1 + 1e-8)
    assert 0.6 < sol.t_switch < 0.8
    assert lp.workspace.n_setups == 1
    lp.solve(4.0, 1.2, 0.05)
    assert lp.workspace.n_setups == 1  # same structure, data updated only


def test_switching_time_interpolates():
    t = np.linspace(0, 1, 5)
    assert switching_time(t, [1, 1, 0.5, -0.5, -1]) == pytest.approx(0.625)
    assert np.isnan(switching_time(t, [1, 1, 1, 1, 1]))


def test_olmc_wcr_pairs_share_total_stiffness_and_order_invariance():
    unc = SASAUncertainty()
    lp = InnerLP(20)
    res = olmc_wcr(unc, 20, lp=lp)
    rows = res.per_vertex
    for a in rows[:4]:
        b = next(r for r in rows[4:] if r["J"] == a["J"] and r["xi20"] == a["xi20"])
        assert a["k"] == pytest.approx(b["k"], abs=1e-5) and a["objective"] == pytest.approx(
            b["objective"], abs=1e-8
        )
    perm = np.random.default_rng(0).permutation(8)
    res_p = olmc_wcr(unc, 20, lp=lp, vertices=res.vertices[perm])
    for i, j in enumerate(perm):
        assert res_p.per_vertex[i]["objective"] == pytest.approx(rows[j]["objective"], abs=1e-9)
        assert res_p.per_vertex[i]["mu_k"] == pytest.approx(rows[j]["mu_k"], abs=1e-5)
    assert res_p.worst["objective"] == pytest.approx(res.worst["objective"], abs=1e-9)
    assert res_p.max_min["mu_k"] == pytest.approx(res.max_min["mu_k"], abs=1e-5)
    # one design for all vertices can only be worse than the per-vertex worst
    assert res.max_min["objective"] <= res.worst["objective"] + 1e-9
    # worst vertex: stiff inertia (J high) and negative initial velocity
    assert res.worst["J"] == pytest.approx(1.45) and res.worst["xi20"] == pytest.approx(-0.09)


def test_msc_with_one_scenario_equals_nominal_open_loop_optimum():
    """No uncertainty: one scenario, exact model -> closed loop = open-loop optimum (Bellman)."""
    unc = SASAUncertainty(sigma_k=0.0, sigma_J=0.0, sigma_xi20=0.0)
    prob = msc_wcr_problem(3.0, unc, nt=20)
    assert prob.n_scenarios == 1
    plan = msmpc.solve(prob, [0.0, 0.0])
    ev = MSCEvaluator(unc, nt=20).evaluate(3.0)
    np.testing.assert_allclose(ev.result.x, plan.x[0], atol=1e-6)
    assert ev.objective == pytest.approx(-plan.objective, abs=1e-6)


def test_open_loop_tree_monotone_in_robust_horizon():
    objs = []
    for r in [None, 0, 1, 2, 5, 10, "full"]:
        objs.append(
            msmpc.solve(msc_wcr_problem(3.0, nt=20, robust_horizon=r), [0.0, 0.0]).objective
        )
    assert all(b >= a - 1e-8 for a, b in zip(objs, objs[1:])), objs


def test_msc_closed_loop_handles_the_cliff_with_recorded_fallbacks():
    ev = MSCEvaluator(nt=20)
    results = [ev.evaluate(m) for m in np.linspace(0.8, 8.0, 7)]
    assert all(np.isfinite(r.objective) for r in results)
    assert all(r.n_fallbacks == r.result.n_fallbacks for r in results)
    assert ev.n_evaluations == 7


def test_olsc_is_one_control_with_relaxed_terminal_velocity():
    res = olsc_wcr(nt=20, mu_k=3.0)
    plan = res.plan
    assert np.max(np.abs(plan.u - plan.u[:1])) < 1e-7
    assert np.all(np.abs(plan.x[:, -1, 1]) <= 0.3 + 1e-7)
    assert res.objective == pytest.approx(plan.x[:, -1, 0].min(), abs=1e-7)


def test_robust_horizon_cases_on_the_same_tree_are_computed_once():
    from uccd.studies import _rows_of_cases, case_trees, same_tree_cases

    cases = [(1, "delayed", 30, True), (2, "delayed", 30, True), (1, "stagewise", 30, True),
             (2, "stagewise", 30, True), (1, "stagewise", 30, False), (None, "delayed", 30, False),
             (0, "delayed", 30, False)]  # fmt: skip
    source = same_tree_cases(cases, case_trees(cases))
    # stagewise r = 1 is the delayed r = 1 tree (4 scenarios), r = 0 is OLMC; stagewise
    # r = 2 has 16 scenarios; a case without the closed loop is not one with it
    assert source == [0, 1, 0, 3, 4, 5, 5]
    computed = {i: {"robust_horizon": cases[i][0] or "OLMC", "branching": cases[i][1],
                           "objective": float(i), "time_s": 1.0, "closed_loop_time_s": 2.0}
                for i in (0, 1, 3, 4, 5)}  # fmt: skip
    rows = _rows_of_cases(cases, source, computed)
    assert rows[2]["branching"] == "stagewise" and rows[2]["objective"] == 0.0
    assert rows[2]["same_tree_as"] == {"robust_horizon": 1, "branching": "delayed"}
    assert rows[2]["time_s"] == rows[2]["closed_loop_time_s"] == 0.0
    assert "same_tree_as" not in rows[0] and rows[0]["time_s"] == 1.0
    assert rows[6]["robust_horizon"] == 0 and rows[6]["objective"] == 5.0
    assert rows[6]["same_tree_as"] == {"robust_horizon": "OLMC", "branching": "delayed"}
