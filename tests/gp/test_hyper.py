"""Type-II maximum likelihood (gpatlas.gp.hyper): the log marginal likelihood against
scikit-learn's and a dense multivariate-normal density, its gradient against finite
differences, and the estimate against known values on data drawn from the GP."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from gpatlas.gp.hyper import MarginalLikelihood, fit_hyperparameters, unit_kernel
from gpatlas.gp.kernels import make_kernel, pairwise_distances

KERNELS = ("thin_plate", "squared_exponential", "matern52")


def _data(rng, n=40):
    X = rng.uniform(-0.6, 0.6, size=(n, 3))
    sources = np.arange(n) % 3
    return X, sources


@pytest.mark.parametrize("name", KERNELS)
def test_unit_kernel_matches_the_kernels_and_its_scale_derivative(name):
    r = np.linspace(0.0, 1.2, 50)
    scale = 1.7 if name == "thin_plate" else 0.4
    value, d = unit_kernel(name, scale, r)
    key = {"R": scale} if name == "thin_plate" else {"length_scale": scale}
    np.testing.assert_allclose(value, make_kernel(name, **key).value(r.copy()), rtol=1e-12)
    h = 1e-6
    up, _ = unit_kernel(name, scale * np.exp(h), r)
    down, _ = unit_kernel(name, scale * np.exp(-h), r)
    np.testing.assert_allclose(d, (up - down) / (2 * h), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("name", KERNELS)
def test_lml_equals_the_dense_gaussian_density(name):
    rng = np.random.default_rng(1)
    X, sources = _data(rng)
    y = rng.normal(scale=0.3, size=len(X))
    noise = {0: 1e-2, 1: 3e-3, 2: 5e-2}
    scale = 2.5 if name == "thin_plate" else 0.5
    lik = MarginalLikelihood(X, y, sources, name, noise, learn=(0, 1))
    lml, _ = lik(lik.vector(0.3, scale))
    kappa, _ = unit_kernel(name, scale, pairwise_distances(X, X))
    K = 0.3 * kappa + np.diag([noise[c] for c in sources])
    assert lml == pytest.approx(multivariate_normal(np.zeros(len(y)), K).logpdf(y), rel=1e-10)


@pytest.mark.parametrize("name", KERNELS)
def test_lml_gradient_matches_finite_differences(name):
    rng = np.random.default_rng(2)
    X, sources = _data(rng)
    y = rng.normal(scale=0.3, size=len(X))
    lik = MarginalLikelihood(X, y, sources, name, {0: 1e-2, 1: 3e-3, 2: 5e-2}, learn=(0, 1, 2))
    theta = lik.vector(0.7, 2.4 if name == "thin_plate" else 0.35)
    _, grad = lik(theta)
    h = 1e-6
    for j in range(len(theta)):
        e = np.zeros_like(theta)
        e[j] = h
        numeric = (lik(theta + e)[0] - lik(theta - e)[0]) / (2 * h)
        assert grad[j] == pytest.approx(numeric, rel=1e-5, abs=1e-6), j


def test_lml_and_gradient_agree_with_scikit_learn():
    sk = pytest.importorskip("sklearn.gaussian_process")
    kernels = pytest.importorskip("sklearn.gaussian_process.kernels")
    rng = np.random.default_rng(3)
    X, _ = _data(rng, 50)
    y = np.sin(3 * X[:, 0]) + 0.1 * rng.normal(size=len(X))
    kernel = (kernels.ConstantKernel(0.8) * kernels.RBF(0.4)
              + kernels.WhiteKernel(0.02))
    gpr = sk.GaussianProcessRegressor(kernel, alpha=0.0, optimizer=None).fit(X, y)
    ref, ref_grad = gpr.log_marginal_likelihood(gpr.kernel_.theta, eval_gradient=True)
    lik = MarginalLikelihood(X, y, np.zeros(len(X), int), "squared_exponential", {0: 0.02},
                             learn=(0,))
    lml, grad = lik(lik.vector(0.8, 0.4))
    assert lml == pytest.approx(ref, rel=1e-10)
    np.testing.assert_allclose(grad, ref_grad, rtol=1e-8)  # same order: a, ℓ, σ²


def test_estimate_recovers_amplitude_and_per_source_noise():
    rng = np.random.default_rng(5)
    n = 600
    X = rng.uniform(-1, 1, size=(n, 3))
    sources = (np.arange(n) % 2)
    true_noise = {0: 4e-3, 1: 4e-4}
    kappa, _ = unit_kernel("squared_exponential", 0.5, pairwise_distances(X, X))
    K = 2.0 * kappa + np.diag([true_noise[c] for c in sources])
    y = np.linalg.cholesky(K) @ rng.normal(size=n)
    lik = MarginalLikelihood(X, y, sources, "squared_exponential", {0: 1e-2, 1: 1e-2},
                             learn=(0, 1))
    fit = fit_hyperparameters(lik, 1.0, 0.3, {"amplitude": (1e-4, 1e2), "scale": (0.05, 5.0),
                                              "noise": (1e-6, 1.0)}, max_iterations=200)
    assert fit.status == "converged", fit.message
    assert fit.amplitude == pytest.approx(2.0, rel=0.5)
    assert fit.scale == pytest.approx(0.5, rel=0.15)
    assert fit.noise[0] == pytest.approx(4e-3, rel=0.35)
    assert fit.noise[1] == pytest.approx(4e-4, rel=0.6)
    assert fit.log_likelihood >= lik(lik.vector(2.0, 0.5, true_noise))[0] - 1e-6


def test_estimate_backs_off_where_the_thin_plate_matrix_is_indefinite():
    rng = np.random.default_rng(6)
    X, sources = _data(rng, 60)
    y = np.linalg.norm(X, axis=1) - 0.5
    span = float(pairwise_distances(X, X).max())
    lik = MarginalLikelihood(X, y, sources, "thin_plate", {0: 1e-3, 1: 1e-3, 2: 1e-3},
                             learn=(0,))
    fit = fit_hyperparameters(lik, 1.0, 2 * span, {"amplitude": (1e-6, 1e2),
                                                   "scale": (0.2 * span, 10 * span),
                                                   "noise": (1e-8, 1.0)})
    assert np.isfinite(fit.log_likelihood) and fit.status in ("converged", "iterations")
    assert fit.log_likelihood >= lik(lik.vector(1.0, 2 * span))[0]
    bad = MarginalLikelihood(X, y, sources, "thin_plate", {0: 0.0, 1: 0.0, 2: 0.0})
    failed = fit_hyperparameters(bad, 1.0, 0.05 * span, {"amplitude": (1e-6, 1e2),
                                                         "scale": (0.01 * span, 0.1 * span),
                                                         "noise": (1e-8, 1.0)})
    assert failed.status == "failed" and failed.log_likelihood == -np.inf
    assert "not positive definite" in failed.message
