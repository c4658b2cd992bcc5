"""Orthogonal collocation: tableau theory, Padé limits, linear = nonlinear path, do-mpc's map."""

import sys
import warnings
from math import factorial
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import pade

import msmpc
from msmpc.model.collocation import collocation_tableau, linear_collocation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import cstr  # noqa: E402

DEGREES = (1, 2, 3, 4)


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
@pytest.mark.parametrize("degree", DEGREES)
def test_tableau_meets_the_order_conditions_and_casadis_points(degree, scheme):
    t = collocation_tableau(degree, scheme)
    order = 2 * degree - 1 if scheme == "radau" else 2 * degree
    for k in range(1, order + 1):  # quadrature order: sum_i b_i c_i^(k-1) = 1/k
        assert abs(t.b @ t.points ** (k - 1) - 1.0 / k) < 1e-13
    for k in range(1, degree + 1):  # stage order: sum_j a_ij c_j^(k-1) = c_i^k / k
        np.testing.assert_allclose(t.a @ t.points ** (k - 1), t.points**k / k, atol=1e-13)
    if scheme == "radau":
        assert t.points[-1] == 1.0
    ca = pytest.importorskip("casadi")
    np.testing.assert_allclose(t.points, np.array(ca.collocation_points(degree, scheme)),
                               atol=1e-14)  # fmt: skip


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
@pytest.mark.parametrize("degree", DEGREES)
def test_one_element_on_a_scalar_ode_is_the_pade_approximant_of_exp(degree, scheme):
    """Radau IIA: the (d-1, d) Padé approximant of e^z; Gauss-Legendre: the (d, d) one."""
    m = degree if scheme == "legendre" else degree - 1
    taylor = [1.0 / factorial(k) for k in range(m + degree + 1)]
    p, q = pade(taylor, degree, m)
    t = collocation_tableau(degree, scheme)
    for z in (-1e3, -7.0, -0.5, 0.3, 1.5):
        a_d, _ = linear_collocation(np.array([[z]]), np.zeros((1, 1)), 1.0, t, 1)
        assert a_d[0, 0] == pytest.approx(p(z) / q(z), rel=1e-10, abs=1e-14)


STIFF = msmpc.LinearSystem(
    np.array([[0.0, 1.0, 0.0], [-4.0, -0.4, 4.0], [0.0, 0.0, -100.0]]),
    np.array([[0.0], [0.0], [100.0]]),
    c=[0.1, 0.0, 0.0],
)


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_linear_closed_form_equals_the_nonlinear_newton_path(scheme):
    model = msmpc.NonlinearSystem(lambda x, u, p: STIFF.A @ x + STIFF.B @ u + STIFF.c, 3, 1)
    x, u = np.array([0.3, -1.0, 2.0]), np.array([0.7])
    for degree, substeps in ((1, 1), (2, 1), (3, 4)):
        opts = dict(degree=degree, scheme=scheme, substeps=substeps)
        lin = STIFF.discretize(0.1, "collocation", **opts)
        nl = model.linearize(x, u, dt=0.1, method="collocation", **opts)
        np.testing.assert_allclose(nl.A, lin.A, atol=1e-12)
        np.testing.assert_allclose(nl.B, lin.B, atol=1e-12)
        np.testing.assert_allclose(nl.step(x, u), lin.step(x, u), atol=1e-12)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_more_elements_converge_to_the_exact_flow_at_order_2d_minus_1(degree):
    exact = STIFF.discretize(0.2, "zoh")
    errors = [
        np.abs(STIFF.discretize(0.2, "collocation", degree=degree, substeps=n).A - exact.A).max()
        for n in (8, 16)
    ]
    assert errors[0] / errors[1] > 0.8 * 2 ** (2 * degree - 1)


def test_discretized_model_is_the_step_map_with_its_exact_jacobian():
    model = cstr.model()
    step = model.discretize(cstr.DT, "collocation", substeps=2)
    assert not step.is_continuous and step.dt == cstr.DT
    x, u, p = cstr.X0, np.array([20.0, -2000.0]), np.array([1.05, 0.9])
    lin = model.linearize(x, u, p, dt=cstr.DT, method="collocation", substeps=2)
    np.testing.assert_allclose(step.evaluate(x, u, p), lin.step(x, u), rtol=1e-14)
    A, _ = step.jacobians(x, u, p)
    for i, e in enumerate(np.eye(4)):  # central differences of the map itself
        h = 1e-5 * max(1.0, abs(x[i]))
        fd = (step.evaluate(x + h * e, u, p) - step.evaluate(x - h * e, u, p)) / (2 * h)
        np.testing.assert_allclose(A[:, i], fd, rtol=1e-6, atol=1e-9)
    batch = model.linearize_many(np.tile(x, (3, 1)), np.tile(u, (3, 1)), np.tile(p, (3, 1)),
                                 dt=cstr.DT, method="collocation", substeps=2)  # fmt: skip
    for sys_ in batch:
        np.testing.assert_allclose(sys_.A, lin.A, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(sys_.c, lin.c, rtol=1e-13, atol=1e-12)


def test_reproduces_do_mpcs_collocation_predictions_on_its_cstr():
    """do-mpc's CSTR (Radau, degree 2, one element): its IPOPT predictions are our map."""
    pytest.importorskip("do_mpc")
    import nonlinear as peer  # benchmarks/nonlinear.py: do-mpc's template_model / template_mpc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mpc = peer.build_dompc()
        mpc.x0, mpc.u0 = cstr.X0, cstr.U0
        mpc.set_initial_guess()
        mpc.make_step(cstr.X0.reshape(-1, 1))
    opt = mpc.opt_x_num  # scaled as do-mpc's example scales T_R, T_K, F, Q_dot
    x_scale, u_scale = np.array([1.0, 1.0, 100.0, 100.0]), cstr.U_SCALING
    step = cstr.model().discretize(cstr.DT)  # collocation, radau, degree 2, one element
    for s, p in enumerate(cstr.parameter_grid()):  # do-mpc's scenario s is grid row s
        node = [0] + [s] * cstr.HORIZON
        predicted = np.array([np.ravel(opt["_x", k, node[k], -1]) * x_scale
                              for k in range(cstr.HORIZON + 1)])  # fmt: skip
        x = predicted[0]
        for k in range(cstr.HORIZON):
            x = step.evaluate(x, np.ravel(opt["_u", k, node[k]]) * u_scale, p)
            np.testing.assert_allclose(x, predicted[k + 1], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: STIFF.discretize(0.1, "collocation", degree=0), "degree must be"),
        (lambda: STIFF.discretize(0.1, "collocation", degree=10), "at most 9"),
        (lambda: STIFF.discretize(0.1, "collocation", scheme="gauss"), "scheme"),
        (lambda: STIFF.discretize(0.1, "zoh", degree=3), "collocation' only"),
        (lambda: STIFF.discretize(0.1, "zoh", substeps=3), "collocation' only"),
        (lambda: cstr.model().discretize(cstr.DT, "zoh"), "method"),
        (lambda: cstr.model().discretize(cstr.DT).discretize(cstr.DT), "continuous model"),
        (
            lambda: cstr.model().linearize(cstr.X0, cstr.U0, [1, 1], dt=cstr.DT, degree=2),
            "collocation' only",
        ),
    ],
)
def test_bad_collocation_options_are_named(call, message):
    with pytest.raises(msmpc.ValidationError, match=message):
        call()
