"""Free space as what it is: an inequality, f(x) > 0, not a measured value of f.

A probe that passed through x says only that x lies outside the object. The GP's belief about
f(x) before that is the cavity N(μ, v). Conditioned on f(x) > 0 it is a truncated normal with
mean and variance (α = μ / √v, λ = φ(α) / Φ(α))

    m̂ = μ + √v λ,        v̂ = v (1 − λ (λ + α)).

Assumed-density filtering replaces the step likelihood by the Gaussian *site*
N(f(x); m_s, s²) whose product with the cavity has exactly those moments:

    1 / s² = 1 / v̂ − 1 / v,        m_s = s² (m̂ / v̂ − μ / v).

The site is an ordinary noisy observation (target m_s, noise variance s²) in the units of f:
a point the model already puts well outside gets a site so weak it adds nothing; a point on
the predicted surface (α = 0) gets m_s ≈ 1.26 √v with s² ≈ 0.57 v; a point deep inside a
phantom lid (α = −2) is pulled to m_s ≈ 0.68 √v with s² ≈ 0.13 v. No label asks f for a
slope it does not have (the clearance labels did: docs/BENCHMARKS.md, "Free-space
evidence"), and no label uses the true distance to the object.
"""

from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr

__all__ = ["outside_site", "truncated_moments"]

_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)
#: Smallest truncated/cavity variance ratio used (reached only for α < −10 or so).
_MIN_SHRINK = 1e-6


def truncated_moments(mean, variance) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of N(mean, variance) conditioned on a value > 0.

    Parameters
    ----------
    mean, variance : (n,) float
        The cavity; ``variance`` > 0.

    Returns
    -------
    mean, variance : (n,) float
    """
    mean = np.asarray(mean, dtype=float)
    sd = np.sqrt(np.asarray(variance, dtype=float))
    alpha = mean / sd
    # λ = φ(α)/Φ(α) in logs: Φ(α) underflows for α ≪ 0, where λ → −α.
    lam = np.exp(-0.5 * alpha**2 - _LOG_SQRT_2PI - log_ndtr(alpha))
    shrink = np.clip(1.0 - lam * (lam + alpha), 0.0, 1.0)
    return mean + sd * lam, sd**2 * shrink


def outside_site(mean, variance, min_precision: float = 1e-3
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The Gaussian site of the observation f(x) > 0 against the cavity N(mean, variance).

    Parameters
    ----------
    mean, variance : (n,) float
        The GP's mean and (latent, absolute) variance of f at the free-space points before
        the observation; ``variance`` > 0.
    min_precision : float
        Sites whose precision is below this fraction of the cavity's (the point is already
        confidently outside) are returned with an infinite variance: they add nothing.

    Returns
    -------
    site_mean, site_variance : (n,) float
        The target and noise variance of the equivalent noisy observation of f(x), in the
        units of f (``site_variance`` inf where negligible).
    """
    mean = np.asarray(mean, dtype=float)
    variance = np.asarray(variance, dtype=float)
    if np.any(~(variance > 0)) or not np.all(np.isfinite(mean)):
        raise ValueError("outside_site needs finite means and variances > 0, got min "
                         f"variance {np.min(variance) if variance.size else None!r}")
    m_hat, v_hat = truncated_moments(mean, variance)
    # v̂/v ≥ _MIN_SHRINK keeps the site finite where α ≪ 0 (1 − λ(λ + α) cancels there).
    v_hat = np.maximum(v_hat, _MIN_SHRINK * variance)
    relative_precision = variance / v_hat - 1.0  # ≥ 0: truncation never widens a normal
    weak = relative_precision <= min_precision
    site_var = variance / np.where(weak, 1.0, relative_precision)
    site_mean = site_var * (m_hat / v_hat - mean / variance)
    return np.where(weak, 0.0, site_mean), np.where(weak, np.inf, site_var)
