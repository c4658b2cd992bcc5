"""Values-only re-assembly and the sliced shrink give bitwise what a fresh build gives."""

import dataclasses

import numpy as np
import pytest
from test_vocabulary import random_instance

import msmpc

ARRAYS = ("q", "b", "h", "lb", "ub")


def assert_same_qp(a, b):
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("P", "A", "G"):
        ma, mb = getattr(a, name), getattr(b, name)
        assert ma.shape == mb.shape, name
        for part in ("data", "indices", "indptr"):
            np.testing.assert_array_equal(getattr(ma, part), getattr(mb, part), err_msg=name)
    assert a.offset == b.offset


def other_design(problem, scale):
    """Same structure, other dynamics values and bound values (finiteness kept)."""

    def scaled(d):
        return msmpc.DiscreteSystem(d.A * scale, d.B * (2 - scale), c=d.c, E=d.E)

    lo, up = problem.input_bounds
    return problem.with_options(
        systems=[scaled(d) for d in problem.systems],
        u_max=up * scale,
        u_min=lo * scale,
    )


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize(
    "robust_horizon, branching, extra",
    [
        (None, "delayed", {}),
        (1, "delayed", {}),
        (2, "delayed", {"control_horizon": 3}),
        ("full", "delayed", {}),
        (2, "stagewise", {}),
        (1, "delayed", {"disturbance": False}),
    ],
)
def test_values_only_reassembly_is_bitwise_a_fresh_assembly(seed, robust_horizon, branching, extra):
    N = 3 if branching == "stagewise" else 5
    first, _, _ = random_instance(seed, robust_horizon, branching, N=N, **extra)
    second = other_design(first, 0.9)
    assert second.structure_key == first.structure_key
    reused = msmpc.qp.assemble(second, like=msmpc.qp.assemble(first))
    assert_same_qp(reused, msmpc.qp.assemble(second))
    # and the online data path on top of it
    d = msmpc.qp.step_data(second, np.full(second.nx, 0.1), u_prev=np.zeros(second.nu))
    assert_same_qp(msmpc.qp.step_qp(reused, d), msmpc.qp.step_qp(msmpc.qp.assemble(second), d))


def test_soft_and_worst_problems_reuse_exactly(sasa_problem):
    soft = sasa_problem(horizon=20, soft_terminal=True, x_max=[2.0, 3.0], soft_state=True)
    other = soft.with_options(x_max=[1.5, 2.5])
    assert_same_qp(msmpc.qp.assemble(other, like=msmpc.qp.assemble(soft)), msmpc.qp.assemble(other))
    worst = msmpc.MultiStageProblem(
        systems=soft.systems, horizon=20, robust_horizon="full", objective="worst",
        terminal_cost=msmpc.QuadraticCost(q=[-1.0, 0.0]), u_min=-1, u_max=1,
    )  # fmt: skip
    w2 = worst.with_options(u_max=0.8, u_min=-0.8)
    assert_same_qp(msmpc.qp.assemble(w2, like=msmpc.qp.assemble(worst)), msmpc.qp.assemble(w2))


def test_a_different_structure_is_assembled_from_scratch(sasa_problem):
    a = sasa_problem(horizon=20)
    b = a.with_options(stage_cost=msmpc.QuadraticCost(R=[[1.0]]))
    assert a.structure_key != b.structure_key
    assert_same_qp(msmpc.qp.assemble(b, like=msmpc.qp.assemble(a)), msmpc.qp.assemble(b))


def test_sliced_shrink_equals_the_validated_reconstruction():
    problem, _, _ = random_instance(2, 2, N=6, control_horizon=4)
    for start in (1, 3, 5):
        fast = problem.shrink(start)
        changes = {f.name: getattr(fast, f.name) for f in dataclasses.fields(fast) if f.init}
        slow = msmpc.MultiStageProblem(**changes)  # full validation from the same arguments
        for name in ("A", "B", "B_next", "c", "held_controls", "n_controls", "horizon"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
        for prop in ("input_bounds", "state_bounds", "terminal_bounds", "rate_bounds"):
            for x, y in zip(getattr(fast, prop), getattr(slow, prop)):
                np.testing.assert_array_equal(x, y, err_msg=prop)
        assert fast.structure_key == slow.structure_key
        assert_same_qp(msmpc.qp.assemble(fast), msmpc.qp.assemble(slow))


def test_shrinking_mpc_results_unchanged_by_reuse(sasa_problem):
    prob = sasa_problem(horizon=30)
    plant = msmpc.LinearSystem([[0, 1], [-3.0, 0]], [[0], [1.0]]).discretize(1 / 30)
    shared = {}
    first = msmpc.closed_loop(
        plant, msmpc.MPC(prob, mode="shrinking", workspaces=shared), [0, 0], 30
    )
    other = prob.with_options(u_max=0.9, u_min=-0.9)
    reused = msmpc.closed_loop(
        plant, msmpc.MPC(other, mode="shrinking", workspaces=shared), [0, 0], 30
    )
    fresh = msmpc.closed_loop(plant, msmpc.MPC(other, mode="shrinking"), [0, 0], 30)
    # PIQP's update() and a fresh setup() take different arithmetic paths: equal to ~1e-12
    np.testing.assert_allclose(reused.x, fresh.x, rtol=0, atol=1e-10)
    assert not np.allclose(first.x, reused.x)
