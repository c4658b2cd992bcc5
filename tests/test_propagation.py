import math

import numpy as np
import pytest
import scipy.stats

import msmpc
from uccd.propagation import (
    Beta,
    Gamma,
    IndependentInputs,
    Normal,
    PolynomialChaos,
    Uniform,
    mc_estimate,
    sample,
    tensor_grid,
)

MARGINALS = [Normal(1.0, 0.5), Uniform(-2.0, 3.0), Gamma(2.5, 0.7), Beta(2.0, 3.5, -1.0, 2.0)]


@pytest.mark.parametrize("m", MARGINALS, ids=lambda m: type(m).__name__)
def test_bases_are_orthonormal_and_quadrature_integrates_probability(m):
    z, w = m.quadrature(12)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    psi = m.basis(5, z)
    np.testing.assert_allclose((psi * w) @ psi.T, np.eye(6), atol=1e-9)


@pytest.mark.parametrize(
    "m, dist",
    [
        (Normal(1.0, 0.5), scipy.stats.norm(1.0, 0.5)),
        (Uniform(-2.0, 3.0), scipy.stats.uniform(-2.0, 5.0)),
        (Gamma(2.5, 0.7), scipy.stats.gamma(2.5, scale=0.7)),
        (Beta(2.0, 3.5, -1.0, 2.0), scipy.stats.beta(2.0, 3.5, loc=-1.0, scale=3.0)),
    ],
    ids=["normal", "uniform", "gamma", "beta"],
)
def test_quadrature_moments_match_distribution(m, dist):
    z, w = m.quadrature(10)
    x = m.from_standard(z)
    assert w @ x == pytest.approx(dist.mean(), rel=1e-10)
    assert w @ (x - dist.mean()) ** 2 == pytest.approx(dist.var(), rel=1e-9)


def test_pce_exact_for_polynomials():
    inputs = IndependentInputs((Normal(0.0, 1.0), Uniform(0.0, 2.0), Normal(3.0, 0.2)))
    z, x, w = tensor_grid(inputs, 4)
    y = x[:, 0] ** 2 + 3 * x[:, 1] * x[:, 2]  # E = 1 + 3*1*3 = 10
    # Var: Var(x0^2) = 2; Var(3 x1 x2) = 9 (E[x1^2]E[x2^2] - 1*9) = 9((4/3)(9.04) - 9)
    var_exact = 2 + 9 * ((4 / 3) * (9 + 0.04) - 9)
    for trunc in ("tensor", "total"):
        pce = PolynomialChaos(inputs, 3, trunc).fit(z, w, y)
        assert pce.mean == pytest.approx(10.0, rel=1e-12)
        assert pce.var == pytest.approx(var_exact, rel=1e-10)
        zt = np.random.default_rng(1).standard_normal((5, 3))
        zt[:, 1] = np.clip(zt[:, 1], -1, 1)
        xt = inputs.from_standard(zt)
        np.testing.assert_allclose(
            pce.evaluate(zt), xt[:, 0] ** 2 + 3 * xt[:, 1] * xt[:, 2], atol=1e-9
        )
    assert PolynomialChaos(inputs, 8, "tensor").n_terms == 9**3
    assert PolynomialChaos(inputs, 8, "total").n_terms == math.comb(11, 3)


def test_array_outputs_propagate():
    inputs = IndependentInputs((Normal(0.0, 1.0),))
    z, x, w = tensor_grid(inputs, 6)
    t = np.linspace(0, 1, 7)
    y = x * t[None, :]  # y(t) = x t -> mean 0, var t^2
    pce = PolynomialChaos(inputs, 2).fit(z, w, y)
    np.testing.assert_allclose(pce.mean, 0.0, atol=1e-12)
    np.testing.assert_allclose(pce.var, t**2, atol=1e-12)


def test_monte_carlo_estimates_and_seeds():
    inputs = IndependentInputs((Normal(2.0, 0.3), Uniform(0.0, 1.0)))
    for method in ("random", "sobol", "lhs"):
        _, x1 = sample(inputs, 4096, method=method, seed=7)
        _, x2 = sample(inputs, 4096, method=method, seed=7)
        np.testing.assert_array_equal(x1, x2)
        est = mc_estimate(x1)
        assert abs(est.mean[0] - 2.0) < 5 * est.mean_se[0] + 1e-12
        assert est.var[0] == pytest.approx(0.09, rel=0.1)
        assert abs(est.mean[1] - 0.5) < 5 * est.mean_se[1] + 1e-12
    assert not np.array_equal(sample(inputs, 10, seed=1)[1], sample(inputs, 10, seed=2)[1])
    est = mc_estimate(np.arange(10.0))
    assert est.mean == 4.5 and est.var == pytest.approx(np.var(np.arange(10.0), ddof=1))
    assert est.mean_se == pytest.approx(np.sqrt(est.var / 10))


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda: IndependentInputs(
                (Normal(0, 1), Normal(0, 1)), correlation=[[1, 0.5], [0.5, 1]]
            ),
            "correlated inputs are not supported",
        ),
        (
            lambda: IndependentInputs((Normal(0, 1),), correlation=np.eye(2)),
            "correlation must have shape",
        ),
        (lambda: IndependentInputs(()), "non-empty"),
        (lambda: Normal(0.0, -1.0), "std >= 0"),
        (lambda: Uniform(1.0, 0.0), "lower < upper"),
        (lambda: Gamma(0.0), "shape must be"),
        (lambda: sample(IndependentInputs((Normal(0, 1),)), 0), "n must be"),
        (lambda: sample(IndependentInputs((Normal(0, 1),)), 4, method="halton"), "method must be"),
        (lambda: mc_estimate([1.0, np.nan]), "NaN"),
        (lambda: PolynomialChaos(IndependentInputs((Normal(0, 1),)), -1), "degree"),
        (lambda: PolynomialChaos(IndependentInputs((Normal(0, 1),)), 2, "sparse"), "truncation"),
        (lambda: tensor_grid(IndependentInputs((Normal(0, 1),)), [3, 3]), "q must be"),
    ],
)
def test_bad_inputs(call, match):
    with pytest.raises(msmpc.MSMPCError, match=match):
        call()
