"""The compiled certificate (``msmpc.qp._kkt_kernels``) against the numpy one.

Both compute the same residuals step for step; they may differ only where a sum of many
terms is taken in another order (the duality gap, :math:`z^\\top P z`).  Compared on the
random trees of the fuzz run (both branchings, soft and general rows, rate terms,
disturbances) in the units of ``tests/test_rescaling.py``, at their optimum and at
points that are wrong in every way a certificate must see, and on the reduced path's
view; large QPs take the compiled path by default once numba is loaded, and a one-shot
solve in a process without numba never imports it.
"""

import numpy as np
import pytest
from fuzz_trees import draw_case
from rescale import rescaled_instance
from test_vocabulary import random_instance

import msmpc
from msmpc.qp import certificate
from msmpc.qp.assembly import assemble
from msmpc.qp.stepping import step_data, step_qp
from msmpc.solvers.certified import solve_qp

pytest.importorskip("numba")

UNITS = [(1.0, 1.0, 1.0), (1e8, 1.0, 1.0), (1.0, 1e-8, 1.0), (1.0, 1.0, 1e-8),
         (1e6, 1e8, 1e-8)]  # fmt: skip


def _cases(n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        kw = draw_case(rng)
        out.append((kw.pop("seed"), kw))
    return out


def _instance(seed, kw, units):
    problem, _, data = random_instance(seed, **kw)
    problem, data = rescaled_instance(problem, data, *units)
    qp = step_qp(assemble(problem), step_data(problem, data["x0"], u_prev=data["u_prev"],
                                              x_ref=data["x_ref"], u_ref=data["u_ref"]))  # fmt: skip
    return qp


def _both(qp, b, z, y, lam, mu):
    frame = certificate.qp_frame(qp)
    plain = certificate.residuals_in(frame, qp, b, z, y, lam, mu, compiled=False)
    fast = certificate.residuals_in(frame, qp, b, z, y, lam, mu, compiled=True)
    return plain, fast


def _agree(plain, fast):
    for a, c in zip((plain.primal, plain.dual, plain.complementarity),
                    (fast.primal, fast.dual, fast.complementarity), strict=True):  # fmt: skip
        if np.isinf(a) or np.isnan(a):
            assert np.isinf(c) or np.isnan(c), (plain, fast)
        else:
            assert c == pytest.approx(a, rel=1e-10, abs=1e-300), (plain, fast)
    assert plain.holds(1e-6) == fast.holds(1e-6)


def _wrong_points(qp, sol, rng):
    """The optimum, then points a certificate must judge: perturbed, off bounds, bad signs."""
    z, y, lam, mu = sol.z, sol.y, sol.lam, sol.mu
    yield z, y, lam, mu
    yield z + 1e-4 * rng.normal(size=z.size) * (np.abs(z) + 1e-3), y, lam, mu
    yield z, y * (1 + 1e-3 * rng.normal(size=y.size)), lam, mu
    yield z, y, -lam - 1e-3, mu
    yield z, y, lam, -mu + 1e-3 * rng.normal(size=mu.size)
    fin = np.isfinite(qp.ub)
    off = z.copy()
    off[fin] = qp.ub[fin] + 1e-2 * (1 + np.abs(qp.ub[fin]))
    yield off, y, lam, mu
    yield np.zeros_like(z), np.zeros_like(y), np.zeros_like(lam), np.zeros_like(mu)


@pytest.mark.parametrize("units", UNITS)
def test_compiled_residuals_equal_numpys_on_random_trees(units):
    rng = np.random.default_rng(7)
    seen = {"rows": 0, "optimal": 0}
    for seed, kw in _cases(12, 2512):
        qp = _instance(seed, kw, units)
        sol = solve_qp(qp, qp.b, solver="piqp")
        if sol.status != "optimal":
            continue
        seen["optimal"] += 1
        seen["rows"] += qp.h.size > 0
        for point in _wrong_points(qp, sol, rng):
            _agree(*_both(qp, qp.b, *point))
    assert seen["optimal"] >= 8 and seen["rows"] >= 4  # the draws cover rows and optima


def test_compiled_residuals_see_what_numpys_see():
    qp = _instance(*_cases(1, 5)[0], (1.0, 1.0, 1.0))
    sol = solve_qp(qp, qp.b, solver="piqp")
    plain, fast = _both(qp, qp.b, sol.z, sol.y, sol.lam, sol.mu)
    assert fast.holds(1e-6) and plain.holds(1e-6)
    bad = sol.z.copy()
    bad[qp.index.u[0, 0, 0]] += 0.1
    plain, fast = _both(qp, qp.b, bad, sol.y, sol.lam, sol.mu)
    assert not fast.holds(1e-6) and fast.primal == pytest.approx(plain.primal, rel=1e-12)
    nan = sol.z.copy()
    nan[0] = np.nan
    assert not _both(qp, qp.b, nan, sol.y, sol.lam, sol.mu)[1].holds(1e-6)
    inf_mu = sol.mu.copy()
    inf_mu[-1] = np.inf
    plain, fast = _both(qp, qp.b, sol.z, sol.y, sol.lam, inf_mu)
    assert fast.primal == fast.dual == fast.complementarity == np.inf
    assert plain.primal == plain.dual == plain.complementarity == np.inf


def test_a_feasibility_problem_is_judged_on_its_rows_alone():
    sys_ = msmpc.LinearSystem([[0, 1], [0, 0]], [[0], [1]]).discretize(0.1)
    prob = msmpc.MultiStageProblem([sys_, sys_], horizon=5, robust_horizon=1, u_min=-1,
                                   u_max=1, x_max=[2.0, 2.0])  # fmt: skip
    qp = step_qp(assemble(prob), step_data(prob, [1.0, 0.0]))
    z = np.zeros(qp.n_variables)
    z[qp.index.u.ravel()] = 5.0
    plain, fast = _both(qp, qp.b, z, np.zeros(qp.b.size), np.zeros(qp.h.size), np.zeros(z.size))
    assert fast.dual == fast.complementarity == 0.0 and fast.primal > 1e-3
    _agree(plain, fast)


def test_the_reduced_paths_view_is_judged_alike():
    from msmpc.qp.reduced import reduce_qp
    from msmpc.solvers.reduced_piqp import ReducedWorkspace

    prob = msmpc.MultiStageProblem(
        [msmpc.LinearSystem([[0, 1], [0, 0]], [[0], [k]]).discretize(0.1) for k in (0.8, 1.2)],
        horizon=12, robust_horizon=2, u_min=-1, u_max=1, x_max=[1.2, 0.4],
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)),
    )  # fmt: skip
    qp = step_qp(assemble(prob), step_data(prob, [1.0, -0.5]))
    sol = ReducedWorkspace(reduce_qp(qp), {}).solve(qp, qp.b)
    assert sol.status == "optimal"
    view, frame = sol.kkt_view()
    rng = np.random.default_rng(1)
    points = [(sol.v, sol.y_v, sol.lam_g, sol.mu_v),
              (sol.v + 1e-3 * rng.normal(size=sol.v.size), sol.y_v, sol.lam_g, sol.mu_v),
              (sol.v, sol.y_v, sol.lam_g, -sol.mu_v)]  # fmt: skip
    for z, y, lam, mu in points:
        plain = certificate.residuals_in(frame, view, sol.b_eq, z, y, lam, mu, compiled=False)
        fast = certificate.residuals_in(frame, view, sol.b_eq, z, y, lam, mu, compiled=True)
        _agree(plain, fast)


def test_large_qps_take_the_compiled_path_and_small_ones_numpy():
    import numba  # noqa: F401 - loaded, as the tree interior point loads it

    qp = _instance(*_cases(1, 5)[0], (1.0, 1.0, 1.0))
    entries = qp.P.nnz + qp.A.nnz + qp.G.nnz
    assert entries < certificate.COMPILED_MIN_ENTRIES
    assert not certificate.compiled_applies(qp)
    assert certificate.compiled_applies(qp, forced=True)
    dense = type("Dense", (), {"P": qp.P.toarray(), "A": qp.A, "G": qp.G})()
    assert not certificate.compiled_applies(dense, forced=True)  # CSC matrices only
    sys_ = msmpc.LinearSystem(0.1 * np.eye(6, k=1), np.eye(6)[:, :2]).discretize(0.1)
    big = msmpc.MultiStageProblem([sys_] * 5, horizon=30, robust_horizon=2, u_min=-1, u_max=1,
                                  stage_cost=msmpc.QuadraticCost(Q=np.eye(6), R=np.eye(2)),
                                  branching="stagewise")  # fmt: skip
    qp_big = assemble(big)
    assert qp_big.P.nnz + qp_big.A.nnz + qp_big.G.nnz >= certificate.COMPILED_MIN_ENTRIES
    assert certificate.compiled_applies(qp_big)


def test_a_one_shot_solve_never_imports_numba():
    import subprocess
    import sys

    code = (
        "import sys, numpy as np, msmpc\n"
        "s = msmpc.LinearSystem(0.1 * np.eye(6, k=1), np.eye(6)[:, :2]).discretize(0.1)\n"
        "p = msmpc.MultiStageProblem([s] * 5, horizon=30, robust_horizon=2, u_min=-1,"
        " u_max=1, branching='stagewise',"
        " stage_cost=msmpc.QuadraticCost(Q=np.eye(6), R=np.eye(2)))\n"
        "q = msmpc.qp.assemble(p)\n"
        "assert q.P.nnz + q.A.nnz + q.G.nnz >= 20000\n"
        "plan = msmpc.solve(p, np.ones(6), solver='piqp')\n"
        "assert plan.status == 'optimal'\n"
        "print('numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_bad_switches_raise_a_validation_error():
    qp = _instance(*_cases(1, 5)[0], (1.0, 1.0, 1.0))
    sol = solve_qp(qp, qp.b, solver="piqp")
    frame = certificate.qp_frame(qp)
    with pytest.raises(msmpc.ValidationError, match="compiled must be"):
        certificate.residuals_in(frame, qp, qp.b, sol.z, sol.y, sol.lam, sol.mu, compiled="yes")
    with pytest.raises(msmpc.ValidationError, match="forced must be"):
        certificate.compiled_applies(qp, forced=1)
    with pytest.raises(msmpc.ValidationError, match="P, A and G"):
        certificate.compiled_applies(object())
