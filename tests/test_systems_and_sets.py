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
