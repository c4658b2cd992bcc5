"""piqp (native, cached) against other qpsolvers backends on random feasible instances."""

import pytest
from conftest import random_problem

import msmpc

BACKENDS = {
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "osqp": {
        "eps_abs": 1e-10,
        "eps_rel": 1e-10,
        "max_iter": 200000,
        "polishing": True,
        "raise_error": False,
    },
    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0},
    "piqp": {},  # the qpsolvers path of PIQP, as a check of the native path
}


def _available(name):
    import qpsolvers

    return name in qpsolvers.available_solvers


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("robust_horizon", [None, 2, "full"])
@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_backends_agree_with_native_piqp(seed, robust_horizon, backend):
    if not _available(backend):
        pytest.skip(f"{backend} not installed")
    prob, x0 = random_problem(seed, robust_horizon=robust_horizon, x_min=-1.5, x_max=1.5)
    ref = msmpc.solve(prob, x0)
    assert ref.is_optimal(1e-6)
    qp = msmpc.qp.assemble(prob)
    b = qp.with_initial_state(x0)
    sol = msmpc.solvers.solve_qp(qp, b, solver=backend, solver_options=BACKENDS[backend])
    assert sol.status == "optimal"
    obj = qp.objective(sol.z)
    assert obj == pytest.approx(ref.objective, rel=1e-6, abs=1e-8)
    # through the high-level entry point too, with certificates from our own residuals
    plan = msmpc.solve(prob, x0, solver=backend, solver_options=BACKENDS[backend], decompose=False)
    assert plan.primal_residual < 1e-6
    assert plan.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-8)


def test_at_least_two_other_backends_installed():
    others = [b for b in ("clarabel", "osqp", "proxqp") if _available(b)]
    assert len(others) >= 2, others
