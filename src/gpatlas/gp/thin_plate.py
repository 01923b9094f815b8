"""The posterior mean of a thin-plate GP at many points, with one pairwise pass instead of
the kernel's.

For κ(r) = 2r³ − 3Rr² + R³ the mean at q is

    f(q) = Σ_j α_j κ(‖q − x_j‖) = 2 Σ_j α_j r_j³ − 3R Σ_j α_j r_j² + R³ Σ_j α_j,

and with r_j² = ‖q‖² − 2 q·x_j + ‖x_j‖² the middle sum is ‖q‖² A₀ − 2 q·A₁ + A₂ with the
moments A₀ = Σ α_j, A₁ = Σ α_j x_j, A₂ = Σ α_j ‖x_j‖²: O(1) per query. Only Σ α_j r_j³
needs every pair, and r³ = r² · √r² costs two passes over the (query × point) block instead of
the five of κ. :func:`thin_plate_mean_reference` is the slow, obviously-correct twin.

A derivative row (x_i, e_i) (:mod:`gpatlas.gp.derivatives`) adds
α_i γ(r_i) e_i·(x_i − q) = 6 α_i (r_i − R)(e_i·x_i − e_i·q): its R part is again moments
(Σ α_i e_i·x_i and Σ α_i e_i, O(1) per query), its r part a pairwise pass over the derivative
rows only (few: a contact normal gives two or three).
"""

from __future__ import annotations

import numpy as np

from gpatlas.gp.derivative_reference import reference_covariance
from gpatlas.gp.derivatives import as_directions
from gpatlas.gp.kernels import ThinPlate, pairwise_distances

__all__ = ["mean_function", "thin_plate_mean", "thin_plate_mean_reference"]

#: Bytes of the (queries × points) blocks alive at once (kept near the cache's size).
_BLOCK_BYTES = 2**20


def thin_plate_mean(X: np.ndarray, alpha: np.ndarray, R: float, Xq: np.ndarray,
                    directions: np.ndarray | None = None) -> np.ndarray:
    """Σ_j α_j cov(row_j, f(q)) for the thin-plate κ of support ``R``, at every query q
    (Σ_j α_j κ(‖q − x_j‖) when every row is a value observation).

    Parameters
    ----------
    X : (n, 3) float
        Training inputs.
    alpha : (n,) float
        Their weights, (K + Σ)⁻¹ y.
    R : float
        The kernel's support radius.
    Xq : (m, 3) float
        Queries.
    directions : (n, 3) float or None
        The rows' directions (zero: value observation, unit: derivative observation); None:
        all value observations.

    Returns
    -------
    (m,) float
    """
    X = np.asarray(X, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    Xq = np.asarray(Xq, dtype=float)
    n, m = X.shape[0], Xq.shape[0]
    out = np.empty(m)
    if m == 0:
        return out
    derivative = None
    if directions is not None:
        E = as_directions(directions, n)
        derivative = np.flatnonzero(np.any(E != 0, axis=1))
        if derivative.size:
            alpha = alpha.copy()
            a_d, alpha[derivative] = alpha[derivative], 0.0  # the value pass skips them
        else:
            derivative = None
    x2 = np.einsum("ij,ij->i", X, X)
    q2 = np.einsum("ij,ij->i", Xq, Xq)
    a0, a1, a2 = alpha.sum(), alpha @ X, alpha @ x2
    # Squared distances as one GEMM of augmented coordinates [q, ‖q‖², 1]·[−2x, 1, ‖x‖²].
    B = np.empty((5, n))
    np.multiply(X.T, -2.0, out=B[:3])
    B[3], B[4] = 1.0, x2
    step = max(1, _BLOCK_BYTES // (8 * max(n, 1)))
    sq_block, r_block = np.empty((step, n)), np.empty((step, n))
    A = np.empty((step, 5))
    A[:, 4] = 1.0
    for s in range(0, m, step):
        c = min(step, m - s)
        A[:c, :3], A[:c, 3] = Xq[s:s + c], q2[s:s + c]
        sq = np.matmul(A[:c], B, out=sq_block[:c])
        np.maximum(sq, 0.0, out=sq)  # rounding can make a tiny distance negative
        r = np.sqrt(sq, out=r_block[:c])
        sq *= r  # r³
        np.matmul(sq, alpha, out=out[s:s + c])
    out *= 2.0
    out -= 3.0 * R * (q2 * a0 - 2.0 * (Xq @ a1) + a2)
    out += R**3 * a0
    if derivative is not None:
        X_d, E_d = X[derivative], E[derivative]
        ex = np.einsum("ij,ij->i", E_d, X_d)  # e_i · x_i
        for s in range(0, m, step):
            q = Xq[s:s + step]
            along = ex[None, :] - q @ E_d.T  # e_i · (x_i − q), (c, p)
            out[s:s + step] += 6.0 * ((pairwise_distances(q, X_d) * along) @ a_d)
        out -= 6.0 * R * (a_d @ ex - Xq @ (a_d @ E_d))
    return out


def thin_plate_mean_reference(X, alpha, R: float, Xq, directions=None) -> np.ndarray:
    """Slow twin of :func:`thin_plate_mean`: the kernel summed point by point (with
    derivative rows, their covariances entry by entry from the reference)."""
    kernel = ThinPlate(R=R)
    X = np.asarray(X, dtype=float)
    if directions is not None:
        return reference_covariance(kernel, X, directions, Xq).T @ np.asarray(alpha, float)
    return np.array([float(np.dot(alpha, kernel.value(np.linalg.norm(X - q, axis=1))))
                     for q in np.asarray(Xq, dtype=float)])


def mean_function(gp):
    """``mean(Xq) -> (m,)``: the posterior mean of a fitted ``ExactGP``, through
    :func:`thin_plate_mean` for a thin-plate kernel (the mean does not depend on the
    amplitude), else ``gp.predict(Xq, return_variance=False)``."""
    kernel = gp.kernel_
    if isinstance(kernel, ThinPlate):
        X, alpha, R, E = gp.X_, gp.alpha_, kernel.R, gp.directions_
        E = E if np.any(E != 0) else None  # value rows only: the plain pass
        return lambda Xq: thin_plate_mean(X, alpha, R, Xq, E)
    return lambda Xq: gp.predict(Xq, return_variance=False)
