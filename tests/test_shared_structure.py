"""Shared tree-QP structure: controllers of equal problems share it and keep their numbers."""

import sys
from pathlib import Path

import numpy as np

import msmpc
from msmpc.control import shared_structure

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import oscillating_masses as om


def msc_problem(horizon=30):
    """The README's MSC problem (4 (k, J) vertices, robust horizon 1, terminal cost only)."""
    vertices = msmpc.Box(lower=[2.4, 0.55], upper=[3.6, 1.45]).vertices()
    systems = [
        msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(1 / horizon, "zoh")
        for k, j in vertices
    ]
    return msmpc.MultiStageProblem(
        systems=systems, horizon=horizon, robust_horizon=1,
        terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
        u_min=-1.0, u_max=1.0,
        terminal_x_max=np.column_stack([1.0 / vertices[:, 0], np.full(4, np.inf)]),
    )  # fmt: skip


def plant(k, j, horizon=30):
    return msmpc.LinearSystem([[0, 1], [-k / j, 0]], [[0], [1 / j]]).discretize(1 / horizon, "zoh")


def run(controller, true_plant, steps=30):
    res = msmpc.closed_loop(true_plant, controller, [0.0, 0.0], steps)
    return res.x, res.u, [(r.iterations, r.solver) for r in controller.records]


def test_second_controller_shares_the_structure_and_keeps_its_numbers():
    shared_structure.clear()
    first = msmpc.MPC(msc_problem(), mode="shrinking")
    run(first, plant(3.1, 1.2))
    second = msmpc.MPC(msc_problem(), mode="shrinking")  # an equal problem, built anew
    shared = run(second, plant(2.7, 0.8))
    assert second.horizons[(30, False)].qp is first.horizons[(30, False)].qp
    reduced = [
        (k, h.reduction[2]) for k, h in second.horizons.items() if h.reduction and h.reduction[2]
    ]
    assert reduced and all(r.reduced is first.horizons[k].reduction[2].reduced for k, r in reduced)
    shared_structure.clear()
    alone = run(msmpc.MPC(msc_problem(), mode="shrinking"), plant(2.7, 0.8))  # own structure
    np.testing.assert_array_equal(shared[0], alone[0])
    np.testing.assert_array_equal(shared[1], alone[1])
    assert shared[2] == alone[2]


def test_condensed_controllers_share_and_keep_their_numbers():
    shared_structure.clear()
    a = msmpc.MPC(om.build_problem(), initial_input=np.zeros(1))
    msmpc.closed_loop(msmpc.DiscreteSystem(om.A, om.B), a, om.initial_state(), 15)
    b = msmpc.MPC(om.build_problem(), initial_input=np.zeros(1))
    x_shared = msmpc.closed_loop(msmpc.DiscreteSystem(om.A, 1.1 * om.B), b, om.initial_state(),
                                 15).x  # fmt: skip
    shared_structure.clear()
    c = msmpc.MPC(om.build_problem(), initial_input=np.zeros(1))
    x_alone = msmpc.closed_loop(msmpc.DiscreteSystem(om.A, 1.1 * om.B), c, om.initial_state(),
                                15).x  # fmt: skip
    np.testing.assert_array_equal(x_shared, x_alone)


def test_what_is_not_shared():
    shared_structure.clear()
    prob = msc_problem(10)
    a = msmpc.MPC(prob, mode="shrinking")
    b = msmpc.MPC(prob)  # another mode: another key
    a.step(np.zeros(2))
    b.step(np.zeros(2))
    assert a.horizons[(10, False)].qp is not b.horizons[(10, False)].qp
    c = msmpc.MPC(prob, mode="shrinking")
    c.update_systems(prob.systems)  # re-linearised: its own QPs from now on
    c.step(np.zeros(2))
    assert c.horizons[(10, False)].qp is not a.horizons[(10, False)].qp
    stepped = msmpc.MPC(prob, mode="shrinking")  # data on every step: a stepped QP, own reduction
    stepped.step(np.zeros(2), x_ref=np.full(2, 0.1))
    hit = stepped.horizons[(10, False)].reduction
    assert hit is None or hit[1] is not a.horizons[(10, False)].qp  # its reduction: its own
    assert shared_structure.problem_key(lambda: 0, "receding") is None  # unpicklable: not shared


def test_the_store_keeps_the_last_problems_and_a_bounded_size(monkeypatch):
    shared_structure.clear()
    keys = [shared_structure.problem_key(msc_problem(h), "receding") for h in (5, 6, 7)]
    assert len(set(keys)) == 3
    for k in keys:
        shared_structure.remember(k, "marker", k, 10)
    assert shared_structure.lookup(keys[0], "marker") is None  # the oldest is dropped
    assert [shared_structure.lookup(k, "marker") for k in keys[1:]] == keys[1:]
    monkeypatch.setattr(shared_structure, "MAX_ENTRIES", 25)
    shared_structure.remember(keys[2], "big", 1, 10)  # 30 entries in all: not kept
    assert shared_structure.lookup(keys[2], "big", "absent") == "absent"
    shared_structure.clear()
    assert shared_structure.lookup(keys[2], "marker") is None


def test_controllers_built_in_threads_share_safely():
    """Threads building controllers of several problems at once (a threaded Dask worker)."""
    from concurrent.futures import ThreadPoolExecutor

    shared_structure.clear()
    problems = [msc_problem(h) for h in (6, 7, 8)]

    def loop(i):
        ctrl = msmpc.MPC(problems[i % 3], mode="shrinking")
        return msmpc.closed_loop(plant(3.0, 1.0, 6 + i % 3), ctrl, [0.0, 0.0], 6 + i % 3).x

    with ThreadPoolExecutor(4) as pool:
        xs = list(pool.map(loop, range(12)))
    for i in range(3, 12):  # the same problem gives the same loop, whatever was shared
        np.testing.assert_array_equal(xs[i], xs[i % 3])
