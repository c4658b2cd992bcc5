import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

import msmpc


def test_zoh_matches_matrix_exponential_and_integral():
    A = np.array([[0, 1], [-4.0, -0.2]])
    B = np.array([[0], [2.0]])
    d = msmpc.LinearSystem(A, B).discretize(0.1, "zoh")
    np.testing.assert_allclose(d.A, scipy.linalg.expm(A * 0.1), atol=1e-13)
    # B_d = ∫_0^h e^{As} ds B via a fine quadrature
    s = np.linspace(0, 0.1, 2001)
    integrand = np.array([scipy.linalg.expm(A * si) @ B for si in s])
    np.testing.assert_allclose(d.B, np.trapezoid(integrand, s, axis=0), atol=1e-8)
    assert d.B_next is None and not d.uses_next_control


def test_euler_and_trapezoidal_formulas():
    A = np.array([[0, 1], [-3.0, 0]])
    B = np.array([[0], [1.0]])
    e = msmpc.LinearSystem(A, B).discretize(0.05, "euler")
    np.testing.assert_allclose(e.A, np.eye(2) + 0.05 * A)
    t = msmpc.LinearSystem(A, B).discretize(0.05, "trapezoidal")
    M = np.eye(2) - 0.025 * A
    np.testing.assert_allclose(M @ t.A, np.eye(2) + 0.025 * A, atol=1e-14)
    np.testing.assert_allclose(M @ t.B, 0.025 * B, atol=1e-14)
    np.testing.assert_allclose(t.B_next, t.B)
    assert msmpc.LinearSystem(A, B).discretize(0.05, "foh").uses_next_control
    x1 = t.step([1.0, 0.0], [0.5], u_next=[0.2])
    np.testing.assert_allclose(
        M @ x1,
        (np.eye(2) + 0.025 * A) @ [1.0, 0.0] + 0.025 * B @ (np.array([0.5]) + np.array([0.2])),
    )
    with pytest.raises(msmpc.ValidationError, match="u_next"):
        t.step([1.0, 0.0], [0.5])


def test_box_vertices_contains_sample():
    box = msmpc.Box(lower=[2.4, 0.55], upper=[3.6, 1.45])
    np.testing.assert_allclose(box.vertices(), [[2.4, 0.55], [2.4, 1.45], [3.6, 0.55], [3.6, 1.45]])
    assert box.contains([3.0, 1.0]) and not box.contains([3.7, 1.0])
    np.testing.assert_array_equal(box.contains([[3.0, 1.0], [0.0, 0.0]]), [True, False])
    a, b = box.sample(100, seed=3), box.sample(100, seed=3)
    np.testing.assert_array_equal(a, b)
    assert np.all(box.contains(a))
    crisp = msmpc.Box.from_std([3.0, 1.0, 0.0], [0.2, 0.15, 0.03], k_s=3.0)
    np.testing.assert_allclose(crisp.lower, [2.4, 0.55, -0.09])
    assert crisp.vertices().shape == (8, 3)
    assert msmpc.Box([1.0, 2.0], [1.0, 3.0]).vertices().shape == (2, 2)  # degenerate dim


def test_polytope_vertices_via_scipy():
    tri = msmpc.Polytope(H=[[-1, 0], [0, -1], [1, 1]], h=[0, 0, 1])
    np.testing.assert_allclose(tri.vertices(), [[0, 0], [0, 1], [1, 0]], atol=1e-12)
    box = msmpc.Box([-1.0, 0.0, 2.0], [1.0, 0.5, 3.0])
    np.testing.assert_allclose(box.to_polytope().vertices(), box.vertices(), atol=1e-12)
    pts = tri.sample(200, seed=1)
    assert pts.shape == (200, 2) and np.all(tri.contains(pts))
    np.testing.assert_array_equal(pts, tri.sample(200, seed=1))


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(0.1, 3)), min_size=1, max_size=4))
def test_box_polytope_round_trip(bounds):
    lo = np.array([b[0] for b in bounds])
    up = lo + np.array([b[1] for b in bounds])
    box = msmpc.Box(lo, up)
    verts = box.to_polytope().vertices()
    np.testing.assert_allclose(verts, box.vertices(), atol=1e-9)
    assert np.all(box.to_polytope().contains(box.sample(20, seed=0)))


@pytest.mark.parametrize(
    "H, h, match",
    [
        ([[1.0, 0], [-1.0, 0], [0, 1.0], [0, -1.0]], [1, -2, 1, 1], "empty"),
        ([[1.0, 0], [0, 1.0]], [1, 1], "unbounded"),
        ([[1.0, 0], [-1.0, 0], [0, 1.0]], [1, 1, 1], "unbounded"),
    ],
)
def test_bad_polytopes(H, h, match):
    with pytest.raises(msmpc.ValidationError, match=match):
        msmpc.Polytope(H=H, h=h)


def _stage_arrays(seed: int, S: int = 3, N: int = 6, nx: int = 2, nu: int = 1):
    rng = np.random.default_rng(seed)
    A = np.eye(nx) + 0.1 * rng.standard_normal((S, N, nx, nx))
    B = rng.standard_normal((S, N, nx, nu))
    c = 0.1 * rng.standard_normal((S, N, nx))
    return A, B, c


def _tv_problem(systems, N: int = 6) -> msmpc.MultiStageProblem:
    return msmpc.MultiStageProblem(
        systems=systems, horizon=N, robust_horizon=1, u_min=-1.0, u_max=1.0,
        x_min=-5.0, x_max=5.0,
        stage_cost=msmpc.QuadraticCost(Q=np.eye(2), R=[[0.1]], R_delta=[[0.2]]),
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(2)),
    )  # fmt: skip


def test_stage_systems_are_the_time_varying_systems_they_hold():
    A, B, c = _stage_arrays(0)
    held = [msmpc.model.StageSystems(A[s], B[s], c[s], dt=0.1) for s in range(3)]
    listed = [[msmpc.DiscreteSystem(A[s, k], B[s, k], c=c[s, k], dt=0.1) for k in range(6)]
              for s in range(3)]  # fmt: skip
    for s in range(3):
        assert len(held[s]) == 6 and held[s].nx == 2 and held[s].nu == 1
        for k in (0, 3, -1):
            one, want = held[s][k], listed[s][k]
            np.testing.assert_array_equal(one.A, want.A)
            np.testing.assert_array_equal(one.B, want.B)
            np.testing.assert_array_equal(one.c, want.c)
            assert one.dt == 0.1 and not one.A.flags.writeable
        assert len(held[s][1:4]) == 3
    # a problem of StageSystems is the problem of the same systems listed: the same QP
    qa = msmpc.qp.assemble(_tv_problem(held))
    qb = msmpc.qp.assemble(_tv_problem(listed))
    for name in ("P", "A", "G"):
        np.testing.assert_array_equal(getattr(qa, name).toarray(), getattr(qb, name).toarray())
    for name in ("q", "h", "lb", "ub"):
        np.testing.assert_array_equal(getattr(qa, name), getattr(qb, name))
    np.testing.assert_array_equal(qa.with_initial_state([1.0, -1.0]),
                                  qb.with_initial_state([1.0, -1.0]))  # fmt: skip
    # and MPC.update_systems takes them: the same plan as a controller built on them
    A2, B2, c2 = _stage_arrays(1)
    moved = [msmpc.model.StageSystems(A2[s], B2[s], c2[s], dt=0.1) for s in range(3)]
    ctrl = msmpc.MPC(_tv_problem(held), initial_input=[0.0], solver="piqp")
    ctrl.update_systems(moved)
    fresh = msmpc.MPC(_tv_problem(moved), initial_input=[0.0], solver="piqp")
    np.testing.assert_allclose(ctrl.step([1.0, -1.0]), fresh.step([1.0, -1.0]), atol=1e-9)


def test_stage_systems_refuse_bad_input():
    A, B, c = _stage_arrays(0)
    S = msmpc.model.StageSystems
    with pytest.raises(msmpc.ShapeError, match=r"A must have shape \(N, nx, nx\)"):
        S(A[0, 0], B[0], c[0])
    with pytest.raises(msmpc.ShapeError, match="B must have shape"):
        S(A[0], B[0, :3], c[0])
    with pytest.raises(msmpc.ShapeError, match=r"c must have shape \(6, 2\)"):
        S(A[0], B[0], c[0, :2])
    with pytest.raises(msmpc.ValidationError, match="NaN"):
        S(np.full_like(A[0], np.nan), B[0])
    with pytest.raises(msmpc.ValidationError, match="dt must be"):
        S(A[0], B[0], dt=-1.0)
    with pytest.raises(IndexError, match="out of range"):
        S(A[0], B[0])[6]
    with pytest.raises(msmpc.ValidationError, match="horizon=5"):
        _tv_problem([S(A[s], B[s], c[s]) for s in range(3)], N=5)
