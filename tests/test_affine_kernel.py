"""The condensed step kernel against the controller's general path, step by step."""

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import random_problem

import msmpc
from msmpc.affine_kernel import AffineKernel
from msmpc.errors import InfeasibleError, ShapeError, ValidationError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import oscillating_masses as om

pytest.importorskip("daqp")


def _spring_mass(N=20, **kw):
    sys_ = msmpc.LinearSystem([[0.0, 1.0], [-2.0, -0.4]], [[0.0], [1.0]]).discretize(0.1, "zoh")
    Q = np.diag([20.0, 1.0])
    opts = dict(
        stage_cost=msmpc.QuadraticCost(Q=Q, R=[[0.1]]),
        terminal_cost=msmpc.QuadraticCost(Q=10 * Q),
        u_min=-2.0,
        u_max=2.0,
        x_min=[-np.inf, -1.5],
        x_max=[np.inf, 1.5],
    )
    opts.update(kw)
    return msmpc.MultiStageProblem(systems=[sys_], horizon=N, **opts), (sys_.A, sys_.B)


def _twin_loops(prob, plant, x0, steps, *, resets=1, perturb=None, **kw):
    """Run a controller on its kernels and a twin forced onto the general path."""
    fast, general = msmpc.MPC(prob, **kw), msmpc.MPC(prob, **kw)
    out = {"fast": [], "general": []}
    for _ in range(resets + 1):
        for name, ctrl in (("fast", fast), ("general", general)):
            ctrl.reset()
            x = np.array(x0, dtype=float)
            for k in range(steps):
                if name == "general":
                    ctrl._kernels.clear()  # every step on the general path
                u = ctrl.step(x)
                out[name].append((u.copy(), ctrl.last_plan))
                x = plant[0] @ x + plant[1] @ u
                if perturb is not None:
                    x = x + perturb(k)
    return fast, general, out


def _assert_twins(fast, general, out):
    assert fast._kernels  # the fast controller had kernels to run on
    for (u_f, plan_f), (u_g, plan_g) in zip(out["fast"], out["general"], strict=True):
        np.testing.assert_allclose(u_f, u_g, rtol=0, atol=1e-12)
        assert plan_f.status == plan_g.status == "optimal"
        assert plan_f.objective == pytest.approx(plan_g.objective, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(plan_f.x, plan_g.x, atol=1e-10)
        assert plan_f.is_optimal(1e-6)
    rec_f = [(r.status, r.iterations, r.fallback, r.solver) for r in fast.records]
    rec_g = [(r.status, r.iterations, r.fallback, r.solver) for r in general.records]
    assert rec_f == rec_g


def test_kernel_steps_equal_the_general_path_receding():
    prob, plant = _spring_mass()
    fast, general, out = _twin_loops(prob, plant, [1.8, 0.0], 40)
    _assert_twins(fast, general, out)
    assert fast._kernels
    assert all(-2.0 <= u[0] <= 2.0 for u, _ in out["fast"])


def test_kernel_with_rate_terms_and_scenarios_equals_the_general_path():
    prob = om.build_problem(robust_horizon=2)  # R_delta: u_prev is a parameter of the map
    fast, general, out = _twin_loops(
        prob, (om.A, om.B), om.initial_state(), 25, initial_input=np.zeros(1)
    )
    _assert_twins(fast, general, out)
    assert (om.HORIZON, True) in fast._kernels
    assert all(abs(u[0]) <= 0.5 for u, _ in out["fast"])


def test_kernel_in_shrinking_mode_across_resets():
    prob, x0 = random_problem(4, n_scenarios=3, horizon=8, robust_horizon=2, x_min=-1.0,
                              x_max=1.0)  # fmt: skip
    fast, general, out = _twin_loops(
        prob, (prob.A[0, 0], prob.B[0, 0]), x0, 8, resets=2, mode="shrinking"
    )
    _assert_twins(fast, general, out)
    assert len(fast._kernels) == 8  # one per horizon length, used after the first loop


def test_kernel_with_user_soft_constraints_records_the_slack():
    prob, plant = _spring_mass(soft_state=True, x_min=[-np.inf, -0.3], x_max=[np.inf, 0.3])
    fast, general, out = _twin_loops(prob, plant, [1.8, 0.0], 30, solver="daqp")
    _assert_twins(fast, general, out)
    slacks = [r.max_slack for r in fast.records]
    assert max(slacks) > 1e-3  # the soft velocity limit is violated and said so
    assert slacks == pytest.approx([r.max_slack for r in general.records], abs=1e-12)


def test_infeasible_step_leaves_the_kernel_for_the_policy_and_comes_back():
    prob = om.build_problem().with_options(x_max=[0.5, 10.0, 4.0, 10.0])
    kicks = {6: np.array([1.0, 0.0, 0.0, 0.0])}  # knocked outside x1 <= 0.5 at step 7
    x0 = np.array([0.3, 0.0, 0.0, 0.0])
    fast, general, out = _twin_loops(
        prob, (om.A, om.B), x0, 20, perturb=lambda k: kicks.get(k, 0.0),
        on_infeasible="soften", initial_input=np.zeros(1),
    )  # fmt: skip
    _assert_twins(fast, general, out)
    fallbacks = [r.stage for r in fast.records if r.fallback]
    assert fallbacks == [7]  # then back on the kernel
    assert [r.solver for r in fast.records][8:] == ["daqp"] * 12
    raising = msmpc.MPC(prob, initial_input=np.zeros(1))
    x = x0
    for _ in range(3):
        x = om.A @ x + om.B @ raising.step(x)
    assert raising._kernels
    with pytest.raises(InfeasibleError):
        raising.step(np.array([3.0, 0.0, 0.0, 0.0]))


def test_unusual_or_bad_states_take_the_validating_path():
    prob, _ = _spring_mass()
    ctrl = msmpc.MPC(prob)
    ctrl.step(np.array([1.0, 0.0]))
    assert ctrl._kernels
    u_list = ctrl.step([0.9, 0.1])  # a list: validated and converted, same answer
    ctrl2 = msmpc.MPC(prob)
    ctrl2.step(np.array([1.0, 0.0]))
    np.testing.assert_allclose(u_list, ctrl2.step(np.array([0.9, 0.1])), atol=1e-12)
    with pytest.raises(ValidationError, match="x"):
        ctrl.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValidationError, match="x"):
        ctrl.step(np.array([np.inf, 0.0]))
    with pytest.raises(ShapeError, match=r"\(2,\)"):
        ctrl.step(np.zeros(3))


def test_certificate_tolerance_is_read_at_every_step():
    prob, plant = _spring_mass()
    ctrl = msmpc.MPC(prob)
    x = np.array([1.8, 0.0])
    for _ in range(3):
        x = plant[0] @ x + plant[1] @ ctrl.step(x)
    kernel = next(iter(ctrl._kernels.values()))
    assert isinstance(kernel, AffineKernel)
    assert kernel.run(np.append(x, 1.0), tol=-1.0) is None  # nothing passes a negative tolerance
    assert kernel.run(np.append(x, 1.0), tol=1e-6) is not None


def test_update_systems_drops_the_kernels():
    prob, plant = _spring_mass()
    ctrl = msmpc.MPC(prob)
    ctrl.step(np.array([1.0, 0.0]))
    assert ctrl._kernels
    ctrl.update_systems([msmpc.DiscreteSystem(plant[0], 1.1 * plant[1])])
    assert not ctrl._kernels
    u = ctrl.step(np.array([1.0, 0.0]))
    ref = msmpc.MPC(prob.with_systems([msmpc.DiscreteSystem(plant[0], 1.1 * plant[1])]))
    np.testing.assert_allclose(u, ref.step(np.array([1.0, 0.0])), atol=1e-10)
