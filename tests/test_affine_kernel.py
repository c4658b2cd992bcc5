"""The condensed step kernel against the controller's general path, step by step."""

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import random_problem

import msmpc
from msmpc.errors import InfeasibleError, ShapeError, ValidationError
from msmpc.solvers.affine_kernel import AffineKernel

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import oscillating_masses as om

pytest.importorskip("daqp")


def _x_kernels(ctrl):
    """The x-only kernels of a controller, keyed (remaining horizon, has u_prev)."""
    return {(r, has_u): k for (r, _), h in ctrl.horizons.items() for has_u, k in h.kernels.items()}


def _data_kernel_keys(ctrl):
    """(remaining horizon, has u_prev, data signature) of every data kernel."""
    return [(r, *key) for (r, _), h in ctrl.horizons.items() for key in h.data_kernels]


def _drop_kernels(ctrl):
    for h in ctrl.horizons.values():
        h.kernels.clear()
        h.data_kernels.clear()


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
                    _drop_kernels(ctrl)  # every step on the general path
                u = ctrl.step(x)
                out[name].append((u.copy(), ctrl.last_plan))
                x = plant[0] @ x + plant[1] @ u
                if perturb is not None:
                    x = x + perturb(k)
    return fast, general, out


def _stepped(prob, plant, x0, steps, **kw):
    """A controller after ``steps`` closed-loop steps from ``x0`` (its kernels built)."""
    ctrl = msmpc.MPC(prob, **kw)
    x = np.array(x0, dtype=float)
    for _ in range(steps):
        x = plant[0] @ x + plant[1] @ ctrl.step(x)
    return ctrl, x


def _assert_twins(fast, general, out):
    assert _x_kernels(fast) or _data_kernel_keys(fast)  # the fast controller had kernels to run on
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
    assert _x_kernels(fast)
    assert all(-2.0 <= u[0] <= 2.0 for u, _ in out["fast"])


def test_kernel_with_rate_terms_and_scenarios_equals_the_general_path():
    prob = om.build_problem(robust_horizon=2)  # R_delta: u_prev is a parameter of the map
    fast, general, out = _twin_loops(
        prob, (om.A, om.B), om.initial_state(), 25, initial_input=np.zeros(1)
    )
    _assert_twins(fast, general, out)
    assert (om.HORIZON, True) in _x_kernels(fast)
    assert all(abs(u[0]) <= 0.5 for u, _ in out["fast"])


def test_kernel_in_shrinking_mode_across_resets():
    prob, x0 = random_problem(4, n_scenarios=3, horizon=8, robust_horizon=2, x_min=-1.0,
                              x_max=1.0)  # fmt: skip
    fast, general, out = _twin_loops(
        prob, (prob.A[0, 0], prob.B[0, 0]), x0, 8, resets=2, mode="shrinking"
    )
    _assert_twins(fast, general, out)
    assert len(_x_kernels(fast)) == 8  # one per horizon length, used after the first loop


def test_soft_constraints_take_no_kernel_and_every_step_is_certified():
    # soft slacks make the condensed Hessian singular: DAQP's proximal iterations end near the
    # minimiser, so no kernel certifies them in absolute terms (issue 22) — every step takes
    # the general path, certified in full, and the slack is still recorded
    prob, plant = _spring_mass(soft_state=True, x_min=[-np.inf, -0.3], x_max=[np.inf, 0.3])
    fast, _general, out = _twin_loops(prob, plant, [1.8, 0.0], 30, solver="daqp")
    assert not _x_kernels(fast) and not _data_kernel_keys(fast)
    for (u_f, plan_f), (u_g, plan_g) in zip(out["fast"], out["general"], strict=True):
        np.testing.assert_allclose(u_f, u_g, rtol=0, atol=1e-12)
        assert plan_f.is_optimal() and plan_g.is_optimal()
    slacks = [r.max_slack for r in fast.records]
    assert max(slacks) > 1e-3  # the soft velocity limit is violated and said so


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
    assert _x_kernels(raising)
    with pytest.raises(InfeasibleError):
        raising.step(np.array([3.0, 0.0, 0.0, 0.0]))


def test_unusual_or_bad_states_take_the_validating_path():
    prob, _ = _spring_mass()
    ctrl = msmpc.MPC(prob)
    ctrl.step(np.array([1.0, 0.0]))
    assert _x_kernels(ctrl)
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
    ctrl, x = _stepped(prob, plant, [1.8, 0.0], 3)
    kernel = next(iter(_x_kernels(ctrl).values()))
    assert isinstance(kernel, AffineKernel)
    assert kernel.run(np.append(x, 1.0), tol=-1.0) is None  # nothing passes a negative tolerance
    assert kernel.run(np.append(x, 1.0), tol=1e-6) is not None


def test_update_systems_drops_the_kernels():
    prob, plant = _spring_mass()
    ctrl = msmpc.MPC(prob)
    ctrl.step(np.array([1.0, 0.0]))
    assert _x_kernels(ctrl)
    ctrl.update_systems([msmpc.DiscreteSystem(plant[0], 1.1 * plant[1])])
    assert not _x_kernels(ctrl)
    u = ctrl.step(np.array([1.0, 0.0]))
    ref = msmpc.MPC(prob.with_systems([msmpc.DiscreteSystem(plant[0], 1.1 * plant[1])]))
    np.testing.assert_allclose(u, ref.step(np.array([1.0, 0.0])), atol=1e-10)


def _data_twins(prob, plant, x0, steps, data_for, **kw):
    """Step a controller with data on its kernels and a twin forced onto the general path."""
    fast, general = msmpc.MPC(prob, **kw), msmpc.MPC(prob, **kw)
    out = {"fast": [], "general": []}
    for name, ctrl in (("fast", fast), ("general", general)):
        x = np.array(x0, dtype=float)
        for k in range(steps):
            if name == "general":
                _drop_kernels(ctrl)
            u = ctrl.step(x, **data_for(k))
            out[name].append((u.copy(), ctrl.last_plan))
            x = plant[0] @ x + plant[1] @ u
    return fast, general, out


def test_data_kernel_steps_equal_the_general_path():
    prob = om.build_problem(robust_horizon=2)

    def data_for(k):
        ref = np.zeros((om.HORIZON + 1, 4))
        ref[:, 0] = 0.3 * np.sin(0.3 * k)  # a moving reference window
        u_max = np.full(1, 0.5 if k % 7 else 0.05)  # and a bound that tightens now and then
        return {"x_ref": ref, "u_ref": np.zeros(1), "bounds": {"u_max": u_max, "u_min": -0.5}}

    fast, general, out = _data_twins(
        prob, (om.A, om.B), om.initial_state(), 30, data_for, initial_input=np.zeros(1)
    )
    _assert_twins(fast, general, out)
    data_keys = [k for k in _data_kernel_keys(fast) if len(k) == 3]
    assert data_keys, "a data kernel was built"
    for k, (u, _) in enumerate(out["fast"]):
        assert -0.5 - 1e-15 <= u[0] <= (0.5 if k % 7 else 0.05)  # the step's own bound


def _warm_data_controller(steps=3):
    """An oscillating-masses controller that has built its data kernel; (ctrl, ref, x)."""
    prob = om.build_problem()
    ctrl = msmpc.MPC(prob, initial_input=np.zeros(1))
    ref = np.zeros((om.HORIZON + 1, 4))
    x = om.initial_state()
    for _ in range(steps):
        x = om.A @ x + om.B @ ctrl.step(x, x_ref=ref, bounds={"u_max": np.full(1, 0.5)})
    assert any(len(k) == 3 for k in _data_kernel_keys(ctrl))
    return prob, ctrl, ref, x


def test_data_kernel_leaves_empty_and_bad_data_to_the_general_path():
    prob, ctrl, ref, x = _warm_data_controller()
    with pytest.raises(ValidationError, match="lower bound exceeds"):
        ctrl.step(x, x_ref=ref, bounds={"u_max": np.full(1, -0.6)})  # below u_min = -0.5
    bad = ref.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValidationError, match="x_ref"):
        ctrl.step(x, x_ref=bad, bounds={"u_max": np.full(1, 0.5)})
    twin = msmpc.MPC(prob, initial_input=np.zeros(1))
    twin.applied_input = ctrl.applied_input
    u_list = ctrl.step(x, x_ref=ref.tolist(), bounds={"u_max": [0.5]})  # lists: general path
    u_twin = twin.step(x, x_ref=ref, bounds={"u_max": np.full(1, 0.5)})
    np.testing.assert_allclose(u_list, u_twin, atol=1e-10)
    no_rates = msmpc.MPC(prob.with_options(stage_cost=msmpc.QuadraticCost(Q=2 * np.eye(4),
                                                                          R=[[0.02]])))  # fmt: skip
    for _ in range(2):
        no_rates.step(x, x_ref=ref)
    assert any(len(k) == 3 for k in _data_kernel_keys(no_rates))
    with pytest.raises(ShapeError, match="u_prev"):  # unused without rate terms, still checked
        no_rates.step(x, x_ref=ref, u_prev=np.zeros(3))


def test_data_kernel_never_accepts_what_the_general_path_rejects():
    _, ctrl, ref, x = _warm_data_controller(2)
    with pytest.raises(ValidationError, match="unknown key"):
        ctrl.step(x, x_ref=ref, bounds={"u_maxx": np.full(1, 0.5)})
    with pytest.raises(ShapeError, match="x_ref"):
        ctrl.step(x, x_ref=np.zeros((om.HORIZON + 2, 4)), bounds={"u_max": np.full(1, 0.5)})
    with pytest.raises(ValidationError, match="finite"):  # inf where the problem is finite
        ctrl.step(x, x_ref=ref, bounds={"u_max": np.full(1, np.inf)})
    u = ctrl.step(x, x_ref=ref, bounds={"u_max": np.full(1, 0.5)})  # and it still works
    assert abs(u[0]) <= 0.5


def _saturated(N=20):
    """A double integrator pushed far: its input bound is active over the whole horizon."""
    sys_ = msmpc.LinearSystem([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]]).discretize(0.05, "zoh")
    prob = msmpc.MultiStageProblem(
        systems=[sys_], horizon=N, stage_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0]),
        R=[[0.1]]), terminal_cost=msmpc.QuadraticCost(Q=np.diag([10.0, 1.0])),
        u_min=-0.5, u_max=0.5, x_ref=[5.0, 0.0],
    )  # fmt: skip
    return prob, (sys_.A, sys_.B)


def test_shift_keeps_daqps_working_set_after_a_short_solve():
    from msmpc.solvers.daqp_backend import KEEP_ITERATIONS

    prob, plant = _saturated()
    fast, general, out = _twin_loops(prob, plant, [0.0, 0.0], 40)
    _assert_twins(fast, general, out)  # the kernel keeps exactly when the general path does
    saturated = [r.iterations for r, (u, _) in zip(fast.records, out["fast"][-40:], strict=True)
                 if u[0] == 0.5]  # fmt: skip
    assert len(saturated) >= 8 and max(saturated[2:]) == 1  # kept: no stage to add back
    ws = fast.daqp_workspace
    assert ws.keeps(ws.last_active[0]) == (ws.last_iterations <= KEEP_ITERATIONS)
    x = np.array([0.0, 0.0])
    for k in range(40):  # every step is the optimum: a cold solve of the same QP agrees
        u = out["fast"][k][0]
        cold = msmpc.solve(prob, x, solver="piqp").u[0, 0]
        np.testing.assert_allclose(u, cold, atol=1e-7)
        x = plant[0] @ x + plant[1] @ u


def test_the_keep_rule_and_a_moved_working_set():
    prob, plant = _saturated()
    ctrl, _ = _stepped(prob, plant, [0.0, 0.0], 5)
    ws = ctrl.daqp_workspace
    cq, lam = ws.last_active
    ws.record(cq, lam, 3)
    assert not ws.keeps(cq)  # a long solve: the shifted start
    ws.record(cq, lam, 1)
    assert ws.keeps(cq) and ws.kept_sense() is None  # DAQP holds the set as it left it
    ws.model_moved = True
    flags = ws.kept_sense()
    np.testing.assert_array_equal(flags, np.where(lam < 0, 3, np.where(lam > 0, 1, 0)))
    assert np.count_nonzero(flags) == np.count_nonzero(lam) > 0


def test_an_uncertified_kernel_run_leaves_the_next_solve_as_it_would_have_been():
    prob, plant = _saturated()
    ctrls = [msmpc.MPC(prob), msmpc.MPC(prob)]
    xs = [np.array([0.0, 0.0]), np.array([0.0, 0.0])]
    for k in range(12):
        if k >= 3:  # on one controller, a kernel run that is not taken moves DAQP's set
            kernel = next(iter(_x_kernels(ctrls[0]).values()))
            assert kernel.run(np.append(xs[0] + [0.3, -0.2], 1.0), tol=-1.0) is None
            assert ctrls[0].daqp_workspace.model_moved
        us = [c.step(x) for c, x in zip(ctrls, xs, strict=True)]
        np.testing.assert_allclose(us[0], us[1], rtol=0, atol=1e-12)
        assert ctrls[0].records[-1].iterations == ctrls[1].records[-1].iterations
        xs = [plant[0] @ x + plant[1] @ u for x, u in zip(xs, us, strict=True)]


def test_clip_input_equals_the_numpy_clip_and_keeps_inside_inputs():
    prob, plant = _spring_mass()
    ctrl, _ = _stepped(prob, plant, [1.8, 0.0], 3)
    kernel = next(iter(_x_kernels(ctrl).values()))
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.uniform(-3, 3, 40), [2.0, -2.0, 2.0 + 1e-15, -2.0 - 1e-15,
                                                      -0.0, np.inf, -np.inf, np.nan]])  # fmt: skip
    for v in values:
        u = np.array([v])
        expected = np.minimum(np.maximum(u, kernel.u_min), kernel.u_max)
        out = kernel.clip_input(u)
        assert out is u  # in place: the step's input
        assert np.array_equal(out, expected, equal_nan=True)
        assert np.signbit(out) == np.signbit(expected)


def test_fixed_bounds_go_to_daqp_once_and_again_after_another_solve():
    prob, plant = _saturated()
    fast, twin = msmpc.MPC(prob), msmpc.MPC(prob)
    x = np.array([0.0, 0.0])
    for k in range(12):
        _drop_kernels(twin)  # the twin's every step on the general path
        # a list takes the validating general path on the fast controller too (step 6)
        u = fast.step(list(x) if k == 6 else x)
        np.testing.assert_array_equal(u, twin.step(x))  # bit for bit
        assert fast.records[-1].iterations == twin.records[-1].iterations
        kernel = _x_kernels(fast).get((prob.horizon, False))
        if kernel is not None:
            assert kernel.fixed_bounds  # input bounds only: no parameter moves them
            assert kernel.entry.bounds_from is (None if k == 6 else kernel) or k < 1
        x = plant[0] @ x + plant[1] @ u


def test_a_reset_run_repeats_to_rounding_and_a_new_controller_bit_for_bit():
    prob, plant = _spring_mass()

    def run(ctrl):
        x, us = np.array([1.8, 0.0]), []
        for _ in range(30):
            us.append(ctrl.step(x).copy())
            x = plant[0] @ x + plant[1] @ us[-1]
        return np.array(us)

    ctrl = msmpc.MPC(prob)
    first = run(ctrl)
    ctrl.reset()
    np.testing.assert_allclose(run(ctrl), first, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(run(msmpc.MPC(prob)), first)
