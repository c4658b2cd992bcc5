"""The solver registry, the auto rule of solve(), and the Protocols every answer, workspace and
controller satisfies."""

import numpy as np
import pytest

import msmpc
from msmpc.control import Controller, Resettable
from msmpc.qp import ReducedSolution
from msmpc.solvers import (
    CondensedSolution,
    DAQPWorkspace,
    PIQPWorkspace,
    ReducedWorkspace,
    registry,
)
from msmpc.solvers.solution import SETTLED, STATUSES, QPSolution, Solution, Workspace


def _spring(horizon=10, terminal_only=False):
    system = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
    if terminal_only:
        costs = {"terminal_cost": msmpc.QuadraticCost(Q=np.diag([0.0, 1.0]), q=[-1.0, 0.0])}
    else:
        costs = {"stage_cost": msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]])}
    return msmpc.MultiStageProblem([system], horizon, u_min=-1.0, u_max=1.0, **costs)


def test_the_registry_lists_the_native_paths_and_every_qpsolvers_backend():
    import qpsolvers

    names = msmpc.available_solvers()
    assert names == sorted(names)
    assert {"piqp", "daqp"} <= set(names)
    assert set(qpsolvers.available_solvers) <= set(names)
    assert registry.backend("piqp").family == registry.NATIVE
    assert registry.backend("daqp").family == registry.NATIVE
    assert registry.check_solver("auto") == "auto"
    with pytest.raises(msmpc.SolverNotFoundError, match=r"'gurobi9' is not available.*auto"):
        registry.check_solver("gurobi9")
    with pytest.raises(msmpc.SolverNotFoundError):
        registry.check_solver("auto", allow_auto=False)
    # is_native knows the native paths alone (without importing qpsolvers' list)
    assert registry.is_native("piqp") and registry.is_native("daqp")
    assert not registry.is_native("clarabel") and not registry.is_native("auto")
    assert registry.is_native("tree") == ("tree" in names)
    with pytest.raises(msmpc.ValidationError, match="name must be"):
        registry.is_native(None)


def test_a_registered_backend_is_known_to_every_solver_argument_and_names_are_unique():
    entry = registry.Backend("my-tree-solver", registry.NATIVE, "a test entry")
    try:
        registry.register_backend(entry)
        assert "my-tree-solver" in msmpc.available_solvers()
        assert registry.check_solver("my-tree-solver") == "my-tree-solver"
        with pytest.raises(msmpc.ValidationError, match="registered already"):
            registry.register_backend(entry)
    finally:
        registry._BACKENDS.pop("my-tree-solver", None)
    with pytest.raises(msmpc.ValidationError, match="registered already"):
        registry.register_backend(registry.Backend("piqp", registry.NATIVE, "again"))
    with pytest.raises(msmpc.ValidationError, match="family"):
        registry.register_backend(registry.Backend("x", "compiled", "no such family"))


def test_solve_defaults_to_auto_condensed_for_small_strictly_convex_qps_else_sparse():
    small = msmpc.solve(_spring(), [1.0, 0.0])
    assert small.solver == "daqp" and small.is_optimal()
    singular = msmpc.solve(_spring(terminal_only=True), [0.0, 0.0])  # a singular Hessian
    assert singular.solver == "piqp" and singular.is_optimal()
    for plan, prob, x0 in ((small, _spring(), [1.0, 0.0]),
                           (singular, _spring(terminal_only=True), [0.0, 0.0])):  # fmt: skip
        forced = msmpc.solve(prob, x0, solver="piqp")
        np.testing.assert_allclose(plan.u, forced.u, atol=1e-6)
        assert plan.objective == pytest.approx(forced.objective, rel=1e-7, abs=1e-9)
    # options restrict auto to the backend that knows them
    assert msmpc.solve(_spring(), [1.0, 0.0], solver_options={"eps_abs": 1e-9}).solver == "piqp"


def test_every_answer_is_a_solution_every_cached_backend_a_workspace():
    qp = msmpc.qp.step_qp(msmpc.qp.assemble(_spring()), msmpc.qp.step_data(_spring(), [1.0, 0.0]))
    piqp_ws, daqp_ws = PIQPWorkspace(), DAQPWorkspace()
    answers = [piqp_ws.solve(qp, qp.b), daqp_ws.solve(qp, qp.b)]
    assert isinstance(answers[0], QPSolution) and isinstance(answers[1], CondensedSolution)
    reduced_ws = ReducedWorkspace(msmpc.qp.reduce_qp(qp), {})
    answers.append(reduced_ws.solve(qp, qp.b))
    assert isinstance(answers[2], ReducedSolution)
    for ws in (piqp_ws, daqp_ws, reduced_ws):
        assert isinstance(ws, Workspace) and ws.n_setups == 1
    u0 = qp.index.u[0, 0]
    for sol in answers:
        assert isinstance(sol, Solution) and sol.status in STATUSES and sol.status in SETTLED
        np.testing.assert_allclose(sol.variable(u0), answers[0].z[u0], atol=1e-6)
        np.testing.assert_allclose(sol.z, answers[0].z, atol=1e-6)


def test_msmpc_controllers_and_a_users_policy_are_controllers():
    mpc = msmpc.MPC(_spring())
    assert isinstance(mpc, Controller) and isinstance(mpc, Resettable)

    class Policy:
        def step(self, x, **data):
            return np.array([-0.5 * x[0]])

    assert isinstance(Policy(), Controller) and not isinstance(Policy(), Resettable)
    plant = msmpc.DiscreteSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
    res = msmpc.closed_loop(plant, Policy(), [1.0, 0.0], 5)
    np.testing.assert_allclose(res.u[0], [-0.5])
    with pytest.raises(msmpc.ValidationError, match=r"msmpc\.control\.Controller"):
        msmpc.closed_loop(plant, object(), [1.0, 0.0], 5)
