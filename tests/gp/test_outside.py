"""Free space as the inequality f(x) > 0 (gpatlas.gp.outside): the truncated moments against
scipy's truncated normal, the site against the moments it must reproduce, and the model's
update against both."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import truncnorm

from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.outside import outside_site, truncated_moments
from gpatlas.gp.shape import SOURCES, GPParams, ShapeModel


def _cavities(seed=0, n=200):
    """Means −6 to 3 standard deviations from 0, standard deviations 2–30 (× 1e-3)."""
    rng = np.random.default_rng(seed)
    sd = rng.uniform(2e-3, 3e-2, n)
    return rng.uniform(-6.0, 3.0, n) * sd, sd**2


def test_truncated_moments_match_scipy():
    mean, var = _cavities()
    sd = np.sqrt(var)
    m_hat, v_hat = truncated_moments(mean, var)
    ref = truncnorm(-mean / sd, np.inf, loc=mean, scale=sd)
    np.testing.assert_allclose(m_hat, ref.mean(), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(v_hat, ref.var(), rtol=1e-6, atol=1e-15)


def test_the_site_times_the_cavity_has_the_truncated_moments():
    mean, var = _cavities(seed=1)
    site_mean, site_var = outside_site(mean, var, min_precision=1e-12)
    post_var = 1.0 / (1.0 / var + 1.0 / site_var)  # product of two Gaussians
    post_mean = post_var * (mean / var + site_mean / site_var)
    m_hat, v_hat = truncated_moments(mean, var)
    np.testing.assert_allclose(post_var, v_hat, rtol=1e-8)
    np.testing.assert_allclose(post_mean, m_hat, rtol=1e-8, atol=1e-14)
    assert np.all(site_mean > 0)  # every site says "outside"


def test_points_already_outside_add_nothing():
    site_mean, site_var = outside_site(np.array([8.0, 0.0]), np.array([1.0, 1.0]))
    assert np.isinf(site_var[0]) and site_mean[0] == 0.0
    assert np.isfinite(site_var[1])


def test_deep_inside_the_site_stays_finite():
    site_mean, site_var = outside_site(np.array([-40.0]), np.array([1.0]))
    assert np.isfinite(site_mean[0]) and 0 < site_var[0] < 1e-3 and site_mean[0] > 0


@pytest.mark.parametrize("variance", [0.0, -1.0, np.nan])
def test_bad_variance_is_refused(variance):
    with pytest.raises(ValueError, match="variances > 0"):
        outside_site(np.array([0.0]), np.array([variance]))


CENTRE, RADIUS = np.array([0.1, -0.2, 0.3]), 0.05


def _sphere_model(label):
    cloud = CENTRE + RADIUS * fibonacci_sphere(400)
    return ShapeModel(GPParams(hyperparameters="fixed", free_space_label=label)).fit(cloud)


def test_the_model_update_is_the_site():
    """One free-space point on the predicted surface: afterwards the GP's mean and variance
    there are the cavity's truncated moments (amplitude fixed, so the update is exact)."""
    model = _sphere_model("inequality")
    x = CENTRE + np.array([[RADIUS * 1.02, 0.0, 0.0]])
    mean, var = model.value_and_variance(x)
    assert model.add_free_space(x, [0.0]) == 1
    after_mean, after_var = model.value_and_variance(x)
    m_hat, v_hat = truncated_moments(mean, var)
    np.testing.assert_allclose(after_mean, m_hat, rtol=1e-6)
    np.testing.assert_allclose(after_var, v_hat, rtol=1e-6)


def test_a_point_far_outside_is_not_added():
    model = ShapeModel(GPParams(free_space_label="inequality")).fit(
        CENTRE + RADIUS * fibonacci_sphere(400))
    n = model.n_points_
    far = model.frame_.to_metres(np.array([[1.4, 0.0, 0.0]]))  # inside the free-space radius
    assert model.value(far)[0] > 4 * np.sqrt(model.variance(far)[0])
    assert model.add_free_space(far, [0.0]) == 0 and model.n_points_ == n


def test_renormalise_keeps_the_free_space_as_sites():
    """A refit in a new frame adds the free-space points again, each as its site against the
    refitted model (the stored targets are not clearances)."""
    model = _sphere_model("inequality")
    x = CENTRE + np.array([[RADIUS * 1.02, 0.0, 0.0], [0.0, RADIUS * 1.03, 0.0]])
    assert model.add_free_space(x, [0.0, 0.0]) == 2
    model.add_surface(CENTRE + np.array([[0.0, 0.0, -RADIUS]]) * 1.001)
    model.renormalise()
    free = model.sources_ == SOURCES.index("free")
    assert np.count_nonzero(free) == 2
    assert np.all(model.gp_.y_[free] > 0)


def test_an_inside_point_is_the_mirror_site():
    """add_inside at a point just inside the sphere: the GP there ends with the moments of
    its belief truncated to f < 0 (the mirror of the free-space site)."""
    model = _sphere_model("clearance")  # inside points are sites whatever the free-space label
    x = CENTRE + np.array([[0.0, 0.0, -RADIUS * 0.97]])
    mean, var = model.value_and_variance(x)
    assert model.add_inside(x) == 1 and model.counts_()["inside"] == 1
    after_mean, after_var = model.value_and_variance(x)
    m_hat, v_hat = truncated_moments(-mean, var)
    np.testing.assert_allclose(after_mean, -m_hat, rtol=1e-6)
    np.testing.assert_allclose(after_var, v_hat, rtol=1e-6)
