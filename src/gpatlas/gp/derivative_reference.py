"""Slow, obviously-correct twin of the GP with derivative observations: the joint covariance
built entry by entry from the four cases, and the posterior from a dense numpy solve.

Used by the tests against :class:`gpatlas.gp.regression.ExactGP`,
:mod:`gpatlas.gp.derivatives`, :mod:`gpatlas.gp.thin_plate` and :mod:`gpatlas.gp.hyper`.
The covariance formulas themselves are checked against finite differences of the kernel.
"""

from __future__ import annotations

import numpy as np

from gpatlas.gp.kernels import Kernel

__all__ = ["reference_covariance", "reference_log_likelihood", "reference_posterior"]

_AXES = np.eye(3)


def _entry(kernel: Kernel, x, e, y, e2) -> float:
    d = np.asarray(x, float) - np.asarray(y, float)
    r = np.array([np.linalg.norm(d)])
    kappa = kernel.value(r)[0]
    gamma = kernel.grad_factor(r)[0]
    eta = kernel.hessian_factor(r)[0]
    first, second = np.any(e != 0), np.any(e2 != 0)
    if not first and not second:
        return kappa  # cov(f(x), f(y))
    if first and not second:
        return gamma * (e @ d)  # cov(e·∇f(x), f(y)) = e · ∂k/∂x
    if second and not first:
        return -gamma * (e2 @ d)  # cov(f(x), e2·∇f(y)) = e2 · ∂k/∂y
    return -(gamma * (e @ e2) + eta * (e @ d) * (e2 @ d))  # eᵀ (∂²k/∂x∂y) e2


def reference_covariance(kernel: Kernel, X1, E1, X2, E2=None) -> np.ndarray:
    """cov(row_i, row_j), (n1, n2), one entry at a time (E2 None: value rows)."""
    X1, X2 = np.asarray(X1, float), np.asarray(X2, float)
    E1 = np.asarray(E1, float)
    E2 = np.zeros_like(X2) if E2 is None else np.asarray(E2, float)
    return np.array([[_entry(kernel, X1[i], E1[i], X2[j], E2[j]) for j in range(len(X2))]
                     for i in range(len(X1))])


def reference_posterior(kernel: Kernel, X, E, y, noise, Xq):
    """Posterior of f at value queries, by dense linear algebra.

    Returns
    -------
    mean : (m,) float
    variance : (m,) float
    grad_mean : (m, 3) float
        The posterior mean of ∇f(q): the mean of the three derivative rows (q, x̂/ŷ/ẑ).
    grad_variance : (m, 3) float
        ∇_q of the variance, −2 k*ᵀ K⁻¹ ∂k*/∂q with ∂k*/∂q_b = cov(rows, (q, e_b)).
    """
    X, E, Xq = np.asarray(X, float), np.asarray(E, float), np.asarray(Xq, float)
    K = reference_covariance(kernel, X, E, X, E) + np.diag(np.broadcast_to(noise, len(X)))
    alpha = np.linalg.solve(K, np.asarray(y, float))
    m = len(Xq)
    mean, var = np.empty(m), np.empty(m)
    gmean, gvar = np.empty((m, 3)), np.empty((m, 3))
    for c, q in enumerate(Xq):
        k = reference_covariance(kernel, X, E, q[None], None)[:, 0]
        dk = reference_covariance(kernel, X, E, np.repeat(q[None], 3, axis=0), _AXES)  # (n, 3)
        prior = reference_covariance(kernel, q[None], np.zeros((1, 3)), q[None], None)[0, 0]
        beta = np.linalg.solve(K, k)
        mean[c], var[c] = alpha @ k, prior - k @ beta
        gmean[c], gvar[c] = alpha @ dk, -2.0 * beta @ dk
    return mean, var, gmean, gvar


def reference_log_likelihood(kernel: Kernel, X, E, y, noise, amplitude: float = 1.0) -> float:
    """log N(y; 0, a K + diag(noise)) with the joint covariance K, by a dense determinant."""
    K = amplitude * reference_covariance(kernel, X, E, X, E) \
        + np.diag(np.broadcast_to(noise, len(X)))
    y = np.asarray(y, float)
    sign, logdet = np.linalg.slogdet(K)
    if sign <= 0:
        raise np.linalg.LinAlgError("covariance is not positive definite")
    return float(-0.5 * y @ np.linalg.solve(K, y) - 0.5 * logdet
                 - 0.5 * len(y) * np.log(2 * np.pi))
