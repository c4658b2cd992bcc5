"""OLMC-SE: batched condensed inner LPs against the sparse LP, propagation, executors."""

import numpy as np
import pytest

import msmpc
from uccd.inner import InnerLP
from uccd.sasa import SASAPlant
from uccd.stochastic import SEObjective, olmc_se, se_nodes, solve_samples


def _task(mu, k, J, xi, backend, nt=30, traj=False):
    return (
        mu,
        np.asarray(k, float),
        np.asarray(J, float),
        np.asarray(xi, float),
        nt,
        1.0,
        backend,
        traj,
    )


@pytest.mark.parametrize("backend", ["highs", "piqp-dense"])
def test_condensed_batch_matches_sparse_lp(backend):
    pytest.importorskip("highspy") if backend == "highs" else None
    rng = np.random.default_rng(3)
    k = 2.5 + 0.2 * rng.standard_normal(12)
    J = 1.0 + 0.15 * rng.standard_normal(12)
    xi = 0.03 * rng.standard_normal(12)
    sol = solve_samples(_task(2.5, k, J, xi, backend, traj=True))
    lp = InnerLP(30)
    ref = [lp.solve(k[i], J[i], xi[i], k_stationary=2.5) for i in range(12)]
    np.testing.assert_allclose(sol.objective, [r.objective for r in ref], atol=1e-7)
    assert sol.ok.all()
    # trajectories satisfy the TR dynamics and the terminal conditions
    np.testing.assert_allclose(sol.x[:, -1, 1], 0.0, atol=1e-7)
    assert np.all(2.5 * sol.x[:, -1, 0] <= 1 + 1e-7)
    np.testing.assert_allclose(sol.x[:, -1, 0], sol.objective, atol=1e-9)


def test_nodes_and_sampling_options():
    z, w = se_nodes("gpc", q=3)
    assert z.shape == (27, 3) and w.sum() == pytest.approx(1.0)
    zi, wi = se_nodes("mcs", n_samples=100, seed=1)
    assert wi is None and zi.shape == (100, 3) and abs(np.corrcoef(zi.T)[0, 1]) < 0.3
    zc, _ = se_nodes("mcs", n_samples=100, sampling="paper-correlated", seed=1)
    np.testing.assert_array_equal(zc[:, 0], zc[:, 2])
    np.testing.assert_array_equal(
        se_nodes("mcs", n_samples=50, seed=5)[0], se_nodes("mcs", n_samples=50, seed=5)[0]
    )
    zs, _ = se_nodes("mcs", n_samples=64, sampling="sobol", seed=2)
    assert zs.shape == (64, 3)
    import msmpc

    with pytest.raises(msmpc.ValidationError, match="sampling must be one of"):
        se_nodes("mcs", sampling="correlated")
    with pytest.raises(msmpc.ValidationError, match="method must be"):
        se_nodes("pce")


def test_gpc_mean_is_quadrature_mean_and_smooth_in_mu_k():
    z, w = se_nodes("gpc", q=4)
    obj = SEObjective(z, w, nt=30)
    a, b = obj.evaluate(2.5), obj.evaluate(2.5001)
    assert abs(a.mean - b.mean) < 1e-4  # deterministic, smooth: common nodes for every design
    sol = obj.solve(2.5)
    assert a.mean == pytest.approx(w @ sol.objective, rel=1e-12)


def test_failed_samples_are_counted_not_dropped():
    # a control bound too small to stop the initial velocity: those LPs are infeasible
    z = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0]])
    obj = SEObjective(z, None, nt=20, plant=SASAPlant(u_max=0.01))
    ev = obj.evaluate(2.0)
    assert ev.n_failed >= 1 and ev.mean == -np.inf


def test_process_pool_gives_identical_results():
    from concurrent.futures import ProcessPoolExecutor

    z, _ = se_nodes("mcs", n_samples=300, seed=4)
    serial = SEObjective(z, None, nt=30, batch_size=50).solve(2.7)
    with ProcessPoolExecutor(2) as ex:
        par = SEObjective(z, None, nt=30, batch_size=50, executor=ex).solve(2.7)
    np.testing.assert_array_equal(serial.objective, par.objective)


def test_dask_local_cluster_gives_identical_results():
    distributed = pytest.importorskip("distributed")
    z, _ = se_nodes("mcs", n_samples=300, seed=4)
    serial = SEObjective(z, None, nt=30, batch_size=50).solve(2.7)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        from msmpc.executors import executor_for

        with executor_for(scheduler=cluster.scheduler_address) as ex:
            dist = SEObjective(z, None, nt=30, batch_size=50, executor=ex).solve(2.7)
            res = olmc_se("gpc", q=3, degree=2, nt=30, mu_k=2.5, executor=ex)
    np.testing.assert_array_equal(serial.objective, dist.objective)
    ref = olmc_se("gpc", q=3, degree=2, nt=30, mu_k=2.5)
    assert res.evaluation.mean == ref.evaluation.mean


def test_olmc_se_outer_loop_small():
    res = olmc_se("mcs", n_samples=200, nt=30, xatol=1e-3, seed=0)
    assert 1.5 < res.mu_k < 4.0 and 0.25 < res.evaluation.mean < 0.35
    assert res.evaluation.mean_se is not None and res.evaluation.n_failed == 0
    assert res.settings["seed"] == 0 and res.settings["n_nodes"] == 200


def test_two_row_lp_closed_form_matches_an_lp_solver():
    """The exact dual closed form against HiGHS (scipy.linprog) on random two-row LPs."""
    from scipy.optimize import linprog

    from uccd.stochastic import solve_two_row_lps

    rng = np.random.default_rng(0)
    n, m = 200, 10
    g, a = rng.standard_normal((n, m)), rng.standard_normal((n, m))
    beta, gamma = 2 * rng.standard_normal(n), 2 * rng.standard_normal(n)
    a[:5, 3] = 0.0  # variables outside the equality
    g[5:8] = 0.7 * a[5:8]  # every breakpoint tied
    beta[8] = 20.0  # infeasible equality
    value, u, ok = solve_two_row_lps(g, a, beta, gamma, 1.0)
    n_binding = 0
    for i in range(n):
        lp = linprog(-g[i], A_ub=g[i : i + 1], b_ub=[gamma[i]], A_eq=a[i : i + 1],
                     b_eq=[beta[i]], bounds=[(-1, 1)] * m, method="highs")  # fmt: skip
        assert ok[i] == (lp.status == 0), i
        if lp.status == 0:
            assert abs(-lp.fun - value[i]) <= 1e-9 * (1 + abs(value[i])), i
            assert abs(a[i] @ u[i] - beta[i]) <= 1e-9 and g[i] @ u[i] <= gamma[i] + 1e-9
            assert np.all(np.abs(u[i]) <= 1 + 1e-12)
            n_binding += bool(abs(value[i] - gamma[i]) < 1e-12)
    assert not ok[8] and n_binding > 10  # both regimes are exercised


def test_stacked_terminal_map_matches_the_forward_recursion():
    from msmpc.problem.prediction import _recursion, stacked_terminal_map

    rng = np.random.default_rng(1)
    for method in ("zoh", "trapezoidal"):
        systems = [
            msmpc.LinearSystem(
                0.4 * rng.standard_normal((3, 3)), rng.standard_normal((3, 2))
            ).discretize(0.1, method)
            for _ in range(3)
        ]
        problem = msmpc.MultiStageProblem(systems, 9)
        Sx, Su = _recursion(problem, keep_all=False)
        Phi, Gamma = msmpc.problem.terminal_map(problem)
        np.testing.assert_allclose(Phi, Sx, atol=1e-14)
        np.testing.assert_allclose(Gamma, Su.reshape(Gamma.shape), atol=1e-14)
        bn = np.array([s.B_next for s in systems]) if method == "trapezoidal" else None
        P2, G2 = stacked_terminal_map(
            np.array([s.A for s in systems]), np.array([s.B for s in systems]), bn, horizon=9
        )
        np.testing.assert_array_equal(P2, Phi)
        np.testing.assert_array_equal(G2, Gamma)


def test_dual_search_finds_the_design_of_the_lp_search():
    from uccd.stochastic import SEObjective, olmc_se, se_nodes

    z, w = se_nodes("mcs", n_samples=400, sampling="independent", seed=2)
    dual, lp = SEObjective(z, w, search="dual"), SEObjective(z, w, search="backend")
    for mu_k in (0.7, 1.8, 3.5, 5.5):
        assert abs(dual(mu_k) - lp(mu_k)) <= 1e-9
    a = olmc_se("mcs", n_samples=400, seed=2, xatol=1e-3)
    b = olmc_se("mcs", n_samples=400, seed=2, xatol=1e-3, search="backend")
    assert abs(a.mu_k - b.mu_k) <= 1e-6 and abs(a.evaluation.mean - b.evaluation.mean) <= 1e-9
    assert a.settings["search"] == "dual"
