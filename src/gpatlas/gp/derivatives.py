"""Covariances of value and directional-derivative observations of a GP with an isotropic
kernel.

An observation row is a point x with a direction e (3,): e = 0 observes the value f(x), a
unit e observes the directional derivative e · ∇f(x). With κ, γ = κ'/r and η = γ'/r of the
kernel (:mod:`gpatlas.gp.kernels`) and d = x − y,

    cov(f(x), f(y))          = κ(r)
    cov(e·∇f(x), f(y))       = γ(r) e·d
    cov(f(x), e'·∇f(y))      = −γ(r) e'·d
    cov(e·∇f(x), e'·∇f(y))   = −(γ(r) e·e' + η(r) (e·d)(e'·d)).

Because e = 0 on value rows, the four cases are one expression with v = [e = 0]:

    v v' κ + v' γ (e·d) − v γ (e'·d) − γ e·e' − η (e·d)(e'·d),

whose e·d terms are GEMMs (e·d = e·x − e·y). :func:`combine` evaluates it from given κ, γ, η
blocks (the likelihood uses it also on their scale derivatives: the expression is linear in
them); the slow, obviously-correct twin is :mod:`gpatlas.gp.derivative_reference`.
"""

from __future__ import annotations

import numpy as np

from gpatlas.gp.kernels import Kernel, pairwise_distances

__all__ = ["as_directions", "combine", "cross_gradient", "joint_covariance"]

#: How far from 1 the norm of a derivative row's direction may be.
UNIT_TOLERANCE = 1e-6


def as_directions(directions, n: int, name: str = "directions") -> np.ndarray:
    """Validate observation directions: ``None`` (all value rows) or (n, 3) finite rows, each
    zero or of unit norm (to ``UNIT_TOLERANCE``). Returns a new (n, 3) float array."""
    if directions is None:
        return np.zeros((n, 3))
    E = np.array(directions, dtype=float)
    if E.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3), got {np.shape(directions)}")
    bad = np.flatnonzero(~np.all(np.isfinite(E), axis=1))
    if bad.size:
        raise ValueError(f"{name} row {bad[0]} is not finite: {E[bad[0]].tolist()}")
    norm = np.linalg.norm(E, axis=1)
    bad = np.flatnonzero((norm != 0) & (np.abs(norm - 1.0) > UNIT_TOLERANCE))
    if bad.size:
        raise ValueError(f"{name} row {bad[0]} must be zero (a value observation) or a unit "
                         f"vector (a derivative observation), got {E[bad[0]].tolist()} of "
                         f"norm {norm[bad[0]]:.6g}")
    return E


def _along(E: np.ndarray, X: np.ndarray) -> np.ndarray:
    """e_i · x_i per row."""
    return np.einsum("ij,ij->i", E, X)


def combine(kappa, gamma, eta, X1, E1, X2, E2=None) -> np.ndarray:
    """The joint covariance of rows (X1, E1) and (X2, E2) from kernel blocks.

    Parameters
    ----------
    kappa, gamma, eta : (n1, n2) float
        κ, γ, η of the kernel (or any quantity linear like them, e.g. their derivatives in
        a hyperparameter) at the rows' pairwise distances. ``kappa`` is overwritten with
        the result.
    X1 : (n1, 3) float
    E1 : (n1, 3) float
        Directions, zero rows for value observations.
    X2 : (n2, 3) float
    E2 : (n2, 3) float or None
        None: value observations only (queries).

    Returns
    -------
    (n1, n2) float
        ``kappa``, overwritten.
    """
    v1 = ~np.any(E1 != 0, axis=1)
    ed1 = _along(E1, X1)[:, None] - E1 @ X2.T  # e_i · (x_i − x_j)
    out = kappa
    if E2 is None:
        out *= v1[:, None]
        out += gamma * ed1
        return out
    v2 = ~np.any(E2 != 0, axis=1)
    ed2 = X1 @ E2.T - _along(E2, X2)[None, :]  # e_j · (x_i − x_j)
    out *= v1[:, None] & v2[None, :]
    out += gamma * (ed1 * v2[None, :] - v1[:, None] * ed2 - E1 @ E2.T)
    out -= eta * ed1 * ed2
    return out


def joint_covariance(kernel: Kernel, X1, E1, X2, E2=None) -> np.ndarray:
    """cov(row_i, row_j) of rows (X1, E1) and (X2, E2) under ``kernel``, (n1, n2); see
    :func:`combine`."""
    r = pairwise_distances(X1, X2)
    gamma = kernel.grad_factor(r)
    eta = kernel.hessian_factor(r) if E2 is not None else None
    return combine(kernel.value(r), gamma, eta, X1, E1, X2, E2)


def cross_gradient(kernel: Kernel, X, E, Xq, W) -> np.ndarray:
    """Σ_i W_ic ∇_q cov(row_i, f(q_c)) over derivative rows (X, E), at every query, (c, 3).

    With d = x_i − q, ∇_q [γ(r) e·d] = −γ(r) e − η(r) (e·d) d.

    Parameters
    ----------
    X, E : (p, 3) float
        Derivative rows (unit E).
    Xq : (c, 3) float
    W : (p, c) float
        Weights (α per row, or β per row and query).
    """
    r = pairwise_distances(X, Xq)
    gamma = kernel.grad_factor(r)
    eta = kernel.hessian_factor(r)
    ed = _along(E, X)[:, None] - E @ Xq.T
    U = W * eta * ed  # (p, c)
    gamma *= W
    return U.sum(axis=0)[:, None] * Xq - U.T @ X - gamma.T @ E
