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


@pytest.mark.parametrize("name", KERNELS)
def test_profile_is_the_likelihood_at_the_best_amplitude(name):
    rng = np.random.default_rng(4)
    X, sources = _data(rng)
    y = rng.normal(scale=0.3, size=len(X))
    ratios = {0: 1e-2, 1: 3e-3, 2: 5e-2}
    scale = 2.6 if name == "thin_plate" else 0.45
    lik = MarginalLikelihood(X, y, sources, name, ratios, learn=(0, 2))
    theta = np.log([scale, ratios[0], ratios[2]])
    a, lml, grad = lik.profile(theta)
    absolute = {c: a * r for c, r in ratios.items()}
    full, full_grad = MarginalLikelihood(X, y, sources, name, absolute, learn=(0, 2))(
        np.log([a, scale, absolute[0], absolute[2]]))
    assert lml == pytest.approx(full, rel=1e-10)
    # a* is the maximum along the amplitude with the ratios fixed (noise scales with a)
    scaled = [MarginalLikelihood(X, y, sources, name, {c: f * v for c, v in absolute.items()})(
        np.log([f * a, scale]))[0] for f in (0.9, 1.1)]
    assert max(scaled) < lml
    h = 1e-4  # the thin-plate matrix is ill-conditioned: a larger step, a 4th-order formula
    for j in range(len(theta)):
        e = np.zeros_like(theta)
        e[j] = h
        f = [lik.profile(theta + k * e)[1] for k in (-2, -1, 1, 2)]
        numeric = (f[0] - 8 * f[1] + 8 * f[2] - f[3]) / (12 * h)
        assert grad[j] == pytest.approx(numeric, rel=1e-5, abs=1e-6), j
    np.testing.assert_allclose(grad, full_grad[1:], rtol=1e-8, atol=1e-8)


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
    fit = fit_hyperparameters(lik, 0.3, (0.05, 5.0), {0: (1e-7, 1.0), 1: (1e-7, 1.0)},
                              max_iterations=200)
    assert fit.status == "converged", fit.message
    assert fit.amplitude == pytest.approx(2.0, rel=0.5)
    assert fit.scale == pytest.approx(0.5, rel=0.15)
    assert fit.amplitude * fit.ratios[0] == pytest.approx(4e-3, rel=0.35)
    assert fit.amplitude * fit.ratios[1] == pytest.approx(4e-4, rel=0.6)
    truth = lik.profile(np.log([0.5, 2e-3, 2e-4]))[1]
    assert fit.log_likelihood >= truth - 1e-6


def test_estimate_evaluates_each_parameter_vector_once():
    # One evaluation is an O(n³) factorisation and inverse: the start, L-BFGS-B's own first
    # evaluation of it and the amplitude at the optimum must not repeat it.
    rng = np.random.default_rng(4)
    X, sources = _data(rng, 50)
    y = np.linalg.norm(X, axis=1) - 0.5
    lik = MarginalLikelihood(X, y, sources, "squared_exponential", {0: 1e-2, 1: 1e-2, 2: 1e-2},
                             learn=(0, 1))
    seen = []
    profile = lik.profile
    lik.profile = lambda theta: seen.append(np.array(theta)) or profile(theta)
    bounds = {0: (1e-7, 1.0), 1: (1e-7, 1.0)}
    fit = fit_hyperparameters(lik, 0.3, (0.05, 5.0), bounds, max_iterations=200)
    assert fit.status == "converged" and len(seen) > 2
    assert len({t.tobytes() for t in seen}) == len(seen)
    assert fit.amplitude == profile(np.log([fit.scale, fit.ratios[0], fit.ratios[1]]))[0]


def test_estimate_respects_bounds_and_backs_off_where_the_thin_plate_is_indefinite():
    rng = np.random.default_rng(6)
    X, sources = _data(rng, 60)
    y = np.linalg.norm(X, axis=1) - 0.5
    span = float(pairwise_distances(X, X).max())
    lik = MarginalLikelihood(X, y, sources, "thin_plate", {0: 1e-3, 1: 1e-3, 2: 1e-3},
                             learn=(0,))
    fit = fit_hyperparameters(lik, 2 * span, (0.2 * span, 10 * span), {0: (1e-4, 1.0)})
    assert np.isfinite(fit.log_likelihood) and fit.status in ("converged", "iterations")
    assert fit.log_likelihood >= lik.profile(np.log([2 * span, 1e-3]))[1]
    assert 0.2 * span <= fit.scale <= 10 * span and 1e-4 <= fit.ratios[0] <= 1.0
    assert fit.ratios[1] == fit.ratios[2] == 1e-3  # not learned: kept
    bad = MarginalLikelihood(X, y, sources, "thin_plate", {0: 0.0, 1: 0.0, 2: 0.0})
    failed = fit_hyperparameters(bad, 0.05 * span, (0.01 * span, 0.1 * span), {})
    assert failed.status == "failed" and failed.log_likelihood == -np.inf
    assert "not positive definite" in failed.message


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_estimated_gp_is_calibrated_on_data_from_a_known_gp(seed):
    """Statistical acceptance: data drawn from a GP with known amplitude, length-scale and
    noise; with the estimated hyperparameters the 95 % predictive interval of held-out
    observations covers them at a rate inside the binomial band (3 sd) around 0.95."""
    from gpatlas.gp.kernels import make_kernel
    from gpatlas.gp.regression import ExactGP

    rng = np.random.default_rng(seed)
    n_train, n_test = 800, 600
    X = rng.uniform(-1, 1, size=(n_train + n_test, 3))
    kappa, _ = unit_kernel("squared_exponential", 0.5, pairwise_distances(X, X))
    noise = 0.01
    K = 1.5 * kappa + noise * np.eye(len(X))
    y = np.linalg.cholesky(K) @ rng.normal(size=len(X))
    train, test = slice(0, n_train), slice(n_train, None)
    lik = MarginalLikelihood(X[train], y[train], np.zeros(n_train, int), "squared_exponential",
                             {0: 0.1}, learn=(0,))
    fit = fit_hyperparameters(lik, 1.0, (0.05, 5.0), {0: (1e-6, 10.0)}, max_iterations=200)
    assert fit.status == "converged", fit.message
    assert fit.scale == pytest.approx(0.5, rel=0.1)
    assert fit.amplitude * fit.ratios[0] == pytest.approx(noise, rel=0.2)
    gp = ExactGP(make_kernel("squared_exponential", length_scale=fit.scale, variance=1.0))
    gp.fit(X[train], y[train], fit.ratios[0]).set_amplitude(fit.amplitude)
    mean, var = gp.predict(X[test])
    sd = np.sqrt(var + fit.amplitude * fit.ratios[0])  # of a new observation
    coverage = np.mean(np.abs(y[test] - mean) <= 1.959963984540054 * sd)
    band = 3 * np.sqrt(0.95 * 0.05 / n_test)
    assert abs(coverage - 0.95) <= band, coverage
