"""Exact Gaussian-process regression with a growable Cholesky factor.

The GP has a zero prior mean (as the original GPIS), a fixed kernel, and a per-point noise
variance on the diagonal. ``update`` appends points by extending the factor

    L = [[L11, 0], [L21, L22]],  L21 = K21 L11⁻ᵀ,  L22 = chol(K22 + Σ2 − L21 L21ᵀ),

which costs O(N² k) for k new points instead of O(N³) for a refit. The factor lives in a
column-major buffer with spare capacity, and every solve works on its leading block in place
(see ``_blas``), so an append never copies the N×N factor. ``fit`` allocates exactly N
(and writes the kernel straight into the buffer); ``update`` grows it by half when exhausted.

A training row may also observe a directional derivative e · ∇f(x) instead of f(x)
(``directions``; the covariances are in :mod:`gpatlas.gp.derivatives`). Such rows are few (a
contact normal gives two or three), so they take a simpler path: the value kernel is written
as before and the derivative rows' entries are overwritten (a (p, n) block for p derivative
rows). With no derivative row, every routine runs exactly its value-only code.
"""

from __future__ import annotations

import mmap
import warnings

import numpy as np
from scipy.linalg import solve_triangular

from gpatlas._validate import NumericalWarning, as_points, positive
from gpatlas.gp._blas import potrf_lower, trsm_left_lower
from gpatlas.gp.derivatives import as_directions, cross_gradient, joint_covariance
from gpatlas.gp.kernels import Kernel, ThinPlate, pairwise_distances

__all__ = ["ExactGP", "NotPositiveDefiniteError"]

#: Smallest factor buffer (points): small fits get room for a few updates.
_MIN_CAPACITY = 64
#: Scratch of the column blocks in which ``fit`` writes the kernel and a growing buffer is
#: copied (4 MiB: small beside the factor, large enough for long BLAS calls).
_COLUMN_BLOCK_BYTES = 2**22
#: Factor buffers at least this large are mapped lazily (``_zeros_lazily``).
_LAZY_BYTES = 2**24


class NotPositiveDefiniteError(ValueError):
    """The covariance matrix could not be factorised even with the largest allowed jitter."""


def _as_noise(noise, n: int) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(noise, dtype=float), (n,)).copy() if np.ndim(noise) == 0 \
        else np.asarray(noise, dtype=float).reshape(-1)
    if arr.shape[0] != n:
        raise ValueError(f"noise must be a scalar or have shape ({n},), got {np.shape(noise)}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"noise variances must be finite and >= 0, got min {arr.min()!r}")
    return arr


def _as_targets(y, n: int) -> np.ndarray:
    arr = np.asarray(y, dtype=float).reshape(-1)
    if arr.shape[0] != n:
        raise ValueError(f"y must have shape ({n},), got {np.shape(y)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("y contains NaN or inf")
    return arr


def _zeros_lazily(capacity: int) -> np.ndarray:
    """A zero (capacity, capacity) Fortran-ordered buffer whose pages get memory only when
    first written.

    numpy asks for transparent huge pages on large arrays (2 MiB pages hold dozens of
    columns, so writing the lower triangle would back the upper one too); an anonymous
    ``mmap`` has ordinary 4 KiB pages and is zero-filled by the kernel.
    """
    nbytes = 8 * capacity * capacity
    if nbytes < _LAZY_BYTES:
        return np.zeros((capacity, capacity), order="F")
    buffer = mmap.mmap(-1, nbytes)
    return np.frombuffer(buffer, dtype=np.float64).reshape((capacity, capacity), order="F")


class ExactGP:
    """Exact GP regression in 3-D with incremental updates.

    Parameters
    ----------
    kernel : Kernel, default ThinPlate(R=2)
    jitter_start : float
        First diagonal jitter tried, relative to the kernel's prior variance, when the
        factorisation fails.
    jitter_max : float
        Largest relative jitter tried (×10 steps) before raising ``NotPositiveDefiniteError``.
    chunk_bytes : int
        Memory bound for the blocks of cross-covariances alive during prediction.
    block_bytes : int
        Size of the cache-resident sub-blocks in which ``predict`` evaluates distances and
        kernel values (they are written once into the chunk's cross-covariance block).

    Attributes
    ----------
    X_ : (n, 3) float
        Training inputs (a view into the internal buffer).
    directions_ : (n, 3) float
        Zero rows for value observations, unit e for observations of e · ∇f(x).
    y_ : (n,) float
    noise_ : (n,) float
        Noise variances, including any jitter that had to be added.
    alpha_ : (n,) float
        (K + Σ)⁻¹ y, K the joint covariance of all rows.
    jitter_ : float
        The absolute jitter added to the diagonal so far (0 when none was needed).
    amplitude_ : float
        The covariance is ``amplitude_ · (k + Σ)``: the noise variances are relative to it,
        the mean does not depend on it, and the variance is multiplied by it (1 after
        ``fit``; :meth:`set_amplitude` changes it, e.g. to its maximum-likelihood value).
    """

    def __init__(self, kernel: Kernel | None = None, jitter_start: float = 1e-10,
                 jitter_max: float = 1e-4, chunk_bytes: int = 64 * 2**20,
                 block_bytes: int = 2**18):
        self.kernel = kernel
        self.jitter_start = jitter_start
        self.jitter_max = jitter_max
        self.chunk_bytes = chunk_bytes
        self.block_bytes = block_bytes

    # ------------------------------------------------------------------ state
    @property
    def kernel_(self) -> Kernel:
        return self.kernel if self.kernel is not None else ThinPlate()

    @property
    def n_(self) -> int:
        return self._n

    @property
    def X_(self) -> np.ndarray:
        return self._X[: self._n]

    @property
    def directions_(self) -> np.ndarray:
        return self._E[: self._n]

    @property
    def y_(self) -> np.ndarray:
        return self._y[: self._n]

    @property
    def noise_(self) -> np.ndarray:
        return self._noise[: self._n]

    @property
    def capacity_(self) -> int:
        return self._L.shape[0]

    def _allocate(self, capacity: int) -> None:
        """Buffers of ``capacity`` points, the current ones copied in.

        Only the factor's lower triangle is ever written (LAPACK's lower Cholesky and the
        triangular solves never read the upper one), and it is copied column block by column
        block: pages of the upper triangle are never touched, so the operating system never
        backs them with memory (about 4 bytes per entry of the N×N buffer, not 8).
        """
        capacity = -(-capacity // 8) * 8  # columns of whole cache lines (SIMD-aligned)
        L = _zeros_lazily(capacity)
        X = np.zeros((capacity, 3))
        E = np.zeros((capacity, 3))
        y = np.zeros(capacity)
        noise = np.zeros(capacity)
        z = np.zeros(capacity)
        n = getattr(self, "_n", 0)
        if n:
            for j, w in self._column_blocks(n):
                L[j:n, j:j + w] = self._L[j:n, j:j + w]
            X[:n], y[:n], noise[:n], z[:n] = self._X[:n], self._y[:n], self._noise[:n], \
                self._z[:n]
            E[:n] = self._E[:n]
        self._L, self._X, self._E, self._y, self._noise, self._z = L, X, E, y, noise, z

    @staticmethod
    def _column_blocks(n: int):
        """(first column, width) of the column blocks of the lower triangle of the leading
        n×n block, each (n − j, w) block at most ``_COLUMN_BLOCK_BYTES`` (a fixed size, so
        the fitted factor does not depend on ``block_bytes``)."""
        width = max(8, _COLUMN_BLOCK_BYTES // (8 * max(n, 1)))
        for j in range(0, n, width):
            yield j, min(width, n - j)

    def _ensure_capacity(self, needed: int) -> None:
        # Grow by half (not double): the buffer is the GP's whole memory, and growing costs
        # one O(N²) copy, amortised over the updates that fill the new room.
        if needed > self._L.shape[0]:
            self._allocate(max(needed, self._L.shape[0] + self._L.shape[0] // 2, _MIN_CAPACITY))

    def _write_covariance(self, n: int, jitter: float = 0.0) -> None:
        """k(X, X) + diag(noise + jitter) of the first ``n`` points, lower triangle, written
        straight into the factor buffer (no N×N temporary): distances and kernel values
        are computed one column block at a time in a small scratch array."""
        X, L = self._X[:n], self._L
        blocks = list(self._column_blocks(n))
        scratch = np.empty(max((n - j) * w for j, w in blocks))
        for j, w in blocks:
            D = scratch[: w * (n - j)].reshape(w, n - j)  # one column of the block per row
            pairwise_distances(X[j:j + w], X[j:], out=D)
            self.kernel_.value(D, out=L[j:n, j:j + w].T)
        derivative = self._derivative_rows(n)
        if derivative.size:
            self._write_derivative_rows(n, derivative)
        L[np.arange(n), np.arange(n)] += self._noise[:n] + jitter

    def _derivative_rows(self, n: int) -> np.ndarray:
        """Indices of the derivative observations among the first ``n`` rows."""
        return np.flatnonzero(np.any(self._E[:n] != 0, axis=1))

    def _write_derivative_rows(self, n: int, rows: np.ndarray) -> None:
        """Overwrite the entries of derivative ``rows`` (written as value rows) with their
        joint covariances, a few rows at a time ((g, n) blocks, g·n ≤ a column block)."""
        X, E, L = self._X[:n], self._E[:n], self._L
        group = max(1, _COLUMN_BLOCK_BYTES // (8 * n))
        for g in range(0, rows.size, group):
            idx = rows[g:g + group]
            C = joint_covariance(self.kernel_, X[idx], E[idx], X, E)  # (g, n)
            for a, i in enumerate(idx.tolist()):
                L[i, : i + 1] = C[a, : i + 1]  # row i left of the diagonal
                L[i:n, i] = C[a, i:]  # column i below it

    # ------------------------------------------------------------ factorise
    def _factorise_block(self, start: int, n: int, refill) -> None:
        """Factorise the Schur complement already written to ``_L[start:, start:]``.

        When LAPACK finds it not positive definite, ``refill(jitter)`` writes it again with
        ``jitter`` added to its diagonal (the factorisation overwrote it) and the escalating
        jitter is tried: the caller rebuilds the block rather than this keeping a copy (at
        ``fit`` the copy would be a second N×N array).
        """
        jitter = 0.0
        scale = self.kernel_.prior_variance
        while potrf_lower(self._L, start, n) != 0:
            jitter = scale * (self.jitter_start if jitter == 0 else jitter / scale * 10.0)
            if jitter > scale * self.jitter_max * (1 + 1e-9):
                raise NotPositiveDefiniteError(
                    f"covariance of {start + n} points is not positive definite even with "
                    f"jitter {scale * self.jitter_max:.3g}; for the thin-plate kernel use a "
                    f"larger R (R >= 1.5 x the largest distance between points)")
            refill(jitter)
        if jitter:
            warnings.warn(f"covariance not positive definite: added jitter {jitter:.3g} "
                          f"(relative {jitter / scale:.1e}) to {n} diagonal entries",
                          NumericalWarning, stacklevel=3)
            self._noise[start:start + n] += jitter
            self.jitter_ += jitter

    def fit(self, X, y, noise=1e-6, directions=None) -> ExactGP:
        """Fit to training points.

        Parameters
        ----------
        X : (n, 3) float
        y : (n,) float
            f(x_i) for a value row, e_i · ∇f(x_i) for a derivative row.
        noise : float or (n,) float
            Noise variance per row (a derivative row's in squared gradient units).
        directions : (n, 3) float or None
            e_i per row: zero for a value observation, a unit vector for a derivative
            observation. None: all value observations.

        Returns
        -------
        self
        """
        X = as_points(X, "X", allow_empty=False)
        n = X.shape[0]
        y = _as_targets(y, n)
        noise = _as_noise(noise, n)
        E = as_directions(directions, n)
        self._n = 0
        self._derivative = np.empty(0, dtype=np.intp)  # set by ``_update_alpha`` on success
        self.jitter_ = 0.0
        self.amplitude_ = 1.0
        self._L = None  # the old buffer is released before the new one is allocated
        self._allocate(max(n, _MIN_CAPACITY))  # no spare room: ``update`` grows it
        self._X[:n], self._y[:n], self._noise[:n], self._E[:n] = X, y, noise, E
        self._write_covariance(n)
        self._factorise_block(0, n, lambda jitter: self._write_covariance(n, jitter))
        self._n = n
        z = np.array(y.reshape(-1, 1), order="F")  # a copy: trsm works in place
        trsm_left_lower(self._L, n, z)
        self._z[:n] = z[:, 0]
        self._update_alpha()
        return self

    def update(self, X, y, noise=1e-6, directions=None) -> ExactGP:
        """Append rows, extending the Cholesky factor (O(n² k)); equals a refit.

        Parameters
        ----------
        X : (k, 3) float
        y : (k,) float
        noise : float or (k,) float
        directions : (k, 3) float or None
            As for :meth:`fit`.

        Returns
        -------
        self
        """
        if not hasattr(self, "_n"):
            return self.fit(X, y, noise, directions)
        X = as_points(X, "X")
        k = X.shape[0]
        if k == 0:
            return self
        y = _as_targets(y, k)
        noise = _as_noise(noise, k)
        E = as_directions(directions, k)
        n = self._n
        self._ensure_capacity(n + k)
        L = self._L
        if self._derivative.size or np.any(E != 0):
            K12 = np.asfortranarray(joint_covariance(self.kernel_, self._X[:n], self._E[:n],
                                                     X, E))
            K22 = joint_covariance(self.kernel_, X, E, X, E)
        else:
            K12 = np.asfortranarray(self.kernel_(self._X[:n], X))
            K22 = self.kernel_(X, X)
        # L21ᵀ = L11⁻¹ K12, written straight into the buffer's upper-right block as scratch.
        trsm_left_lower(L, n, K12)
        L[n:n + k, :n] = K12.T
        S = K22 - K12.T @ K12
        S[np.diag_indices(k)] += noise
        L[n:n + k, n:n + k] = S
        self._X[n:n + k], self._y[n:n + k], self._noise[n:n + k] = X, y, noise
        self._E[n:n + k] = E

        def refill(jitter):  # S is k×k, small: kept rather than rebuilt
            L[n:n + k, n:n + k] = S
            L[np.arange(n, n + k), np.arange(n, n + k)] += jitter

        self._factorise_block(n, k, refill)
        # z2 = L22⁻¹ (y2 − L21 z1): forward substitution restricted to the new rows.
        z_new = y - K12.T @ self._z[:n]
        self._n = n + k
        self._z[n:n + k] = z_new
        self._forward_block(n, k)
        self._update_alpha()
        return self

    def _forward_block(self, start: int, k: int) -> None:
        # Solve L22 w = z2 with the k×k block; tiny, so a compact copy is fine.
        L22 = np.tril(self._L[start:start + k, start:start + k])
        self._z[start:start + k] = solve_triangular(L22, self._z[start:start + k], lower=True)

    def _update_alpha(self) -> None:
        n = self._n
        B = np.asfortranarray(self._z[:n].reshape(-1, 1).copy())
        trsm_left_lower(self._L, n, B, transpose=True)
        self.alpha_ = B[:, 0]
        self._derivative = self._derivative_rows(n)
        # The weights of the value rows' kernel (derivative rows' entries are 0 there).
        self._value_alpha = self.alpha_
        if self._derivative.size:
            self._value_alpha = self.alpha_.copy()
            self._value_alpha[self._derivative] = 0.0

    # ---------------------------------------------------------------- predict
    def _chunks(self, m: int, arrays: int = 4):
        """Query ranges such that ``arrays`` (n, c) float arrays fit in ``chunk_bytes``."""
        step = max(64, int(self.chunk_bytes // (8 * max(self._n, 1) * arrays)))
        for start in range(0, m, step):
            yield slice(start, min(m, start + step))

    def _cross_covariance(self, Xq: np.ndarray, out: np.ndarray) -> np.ndarray:
        """k(X_, Xq) written into ``out``, an (n, c) Fortran-ordered block.

        Distances and kernel values are computed for ``block_bytes``-sized groups of queries
        in a small scratch array that stays in cache, so the large block is written once
        (no (n, c) temporaries, no C-to-Fortran copy before the triangular solve).
        """
        n, c = self._n, Xq.shape[0]
        X = self._X[:n]
        width = max(8, int(self.block_bytes // (8 * max(n, 1))))
        scratch = np.empty(min(width, c) * n)
        out_t = out.T  # (c, n), C-ordered: one query per row
        for j in range(0, c, width):
            w = min(width, c - j)
            D = scratch[: w * n].reshape(w, n)
            pairwise_distances(Xq[j:j + w], X, out=D)
            self.kernel_.value(D, out=out_t[j:j + w])
        return out

    def _derivative_cross(self, Xq: np.ndarray) -> np.ndarray:
        """cov(derivative row, f(q)) = γ(r) e·(x − q), (p, c)."""
        P = self._derivative
        return joint_covariance(self.kernel_, self._X[P], self._E[P], Xq)

    def _derivative_gradient(self, Xq: np.ndarray, W: np.ndarray) -> np.ndarray:
        """Σ over derivative rows of W ∇_q cov(row, f(q)), (c, 3); W (p, c) or (p, 1)."""
        P = self._derivative
        return cross_gradient(self.kernel_, self._X[P], self._E[P], Xq, W)

    def _check_fitted(self):
        if not hasattr(self, "alpha_"):
            raise RuntimeError("ExactGP is not fitted yet: call fit() first")

    def set_amplitude(self, amplitude: float) -> ExactGP:
        """Scale the whole covariance (kernel and noise) by ``amplitude`` (> 0); returns self."""
        self._check_fitted()
        self.amplitude_ = positive(amplitude, "amplitude")
        return self

    def conditioned_on(self, rows) -> ExactGP:
        """This GP given only its training ``rows`` (indices): the same kernel, noises (the
        jitter added so far included) and amplitude. Observing less never lowers the
        posterior variance, so the result's variance bounds this GP's from above everywhere
        (more jitter, if its own factorisation needs some, only loosens the bound).

        Parameters
        ----------
        rows : (m,) int
            Distinct indices of training rows.

        Returns
        -------
        ExactGP
            A new, fitted GP of m rows.
        """
        self._check_fitted()
        rows = np.asarray(rows, dtype=np.intp).reshape(-1)
        if rows.size == 0 or np.unique(rows).size != rows.size or rows.min() < 0 \
                or rows.max() >= self._n:
            raise ValueError(f"rows must be distinct indices in [0, {self._n}), got "
                             f"{rows.size} of them in [{rows.min(initial=0)}, "
                             f"{rows.max(initial=0)}]")
        sub = ExactGP(self.kernel, self.jitter_start, self.jitter_max, self.chunk_bytes,
                      self.block_bytes)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NumericalWarning)
            sub.fit(self.X_[rows], self.y_[rows], self.noise_[rows], self.directions_[rows])
        return sub.set_amplitude(self.amplitude_)

    def ml_amplitude(self) -> float:
        """The amplitude that maximises the marginal likelihood for this kernel and these
        relative noises: yᵀ (k + Σ)⁻¹ y / n (closed form)."""
        self._check_fitted()
        return float(self.y_ @ self.alpha_) / self._n

    @property
    def prior_variance_(self) -> float:
        """Variance before any data, ``amplitude_ · k(x, x)``: no posterior variance exceeds it."""
        return self.amplitude_ * self.kernel_.prior_variance

    def predict(self, Xq, return_variance: bool = True):
        """Posterior mean (and variance) at query points.

        Parameters
        ----------
        Xq : (m, 3) float

        Returns
        -------
        mean : (m,) float
        variance : (m,) float, only if ``return_variance``
            amplitude · (k(0) − k*ᵀ (K + Σ)⁻¹ k*), clipped at 0.
        """
        self._check_fitted()
        Xq = as_points(Xq, "Xq")
        m, n = Xq.shape[0], self._n
        mean = np.empty(m)
        var = np.empty(m) if return_variance else None
        chunks = list(self._chunks(m, arrays=2))
        # One work block reused by every chunk (freshly touched memory is slow).
        work = np.empty((n, chunks[0].stop - chunks[0].start if chunks else 0), order="F")
        for s in chunks:
            Ks = self._cross_covariance(Xq[s], work[:, : s.stop - s.start])  # (n, c)
            if self._derivative.size:
                Ks[self._derivative] = self._derivative_cross(Xq[s])
            np.matmul(self.alpha_, Ks, out=mean[s])
            if return_variance:
                trsm_left_lower(self._L, n, Ks)  # in place: Ks becomes L⁻¹ k*
                np.einsum("ij,ij->j", Ks, Ks, out=var[s])
        if return_variance:
            np.subtract(self.kernel_.prior_variance, var, out=var)
            np.maximum(var, 0.0, out=var)
            var *= self.amplitude_
            return mean, var
        return mean

    def gradient(self, Xq) -> np.ndarray:
        """Spatial gradient of the posterior mean, ∇f(x) = Σ_j α_j γ(r_j) (x − x_j), (m, 3)."""
        self._check_fitted()
        Xq = as_points(Xq, "Xq")
        out = np.empty((Xq.shape[0], 3))
        X = self._X[: self._n]
        for s in self._chunks(Xq.shape[0]):
            W = self.kernel_.grad_factor(pairwise_distances(Xq[s], X)) * self._value_alpha
            out[s] = W.sum(axis=1)[:, None] * Xq[s] - W @ X  # W: (c, n)
            if self._derivative.size:
                out[s] += self._derivative_gradient(
                    Xq[s], self.alpha_[self._derivative, None])
        return out

    def mean_and_gradient(self, Xq) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean (m,) and its gradient (m, 3) from one distance matrix.

        The fast path of the atlas' Newton projection (one call per iteration on a few
        points); equals ``predict(Xq, return_variance=False)`` and ``gradient(Xq)``.
        """
        self._check_fitted()
        Xq = as_points(Xq, "Xq")
        mean, out = np.empty(Xq.shape[0]), np.empty((Xq.shape[0], 3))
        X = self._X[: self._n]
        for s in self._chunks(Xq.shape[0]):
            r = pairwise_distances(Xq[s], X)  # (c, n)
            mean[s] = self.kernel_.value(r) @ self._value_alpha
            W = self.kernel_.grad_factor(r) * self._value_alpha
            out[s] = W.sum(axis=1)[:, None] * Xq[s] - W @ X
            if self._derivative.size:
                a = self.alpha_[self._derivative]
                mean[s] += a @ self._derivative_cross(Xq[s])
                out[s] += self._derivative_gradient(Xq[s], a[:, None])
        return mean, out

    def predict_full(self, Xq):
        """Mean, variance, mean gradient and variance gradient in one pass.

        Returns
        -------
        mean : (m,) float
        variance : (m,) float
        grad_mean : (m, 3) float
        grad_variance : (m, 3) float
            ∇V(x) = −2 Σ_j γ(r_j) β_j (x − x_j) with β = (K + Σ)⁻¹ k*.
        """
        self._check_fitted()
        Xq = as_points(Xq, "Xq")
        m, n = Xq.shape[0], self._n
        X = self._X[:n]
        k0 = self.kernel_.prior_variance
        mean, var = np.empty(m), np.empty(m)
        gmean, gvar = np.empty((m, 3)), np.empty((m, 3))
        for s in self._chunks(m):
            r = pairwise_distances(X, Xq[s])  # (n, c)
            Ks = self.kernel_.value(r)
            G = self.kernel_.grad_factor(r)
            P = self._derivative
            if P.size:
                Ks[P] = self._derivative_cross(Xq[s])
            mean[s] = self.alpha_ @ Ks
            beta = np.asfortranarray(Ks)
            trsm_left_lower(self._L, n, beta)
            var[s] = k0 - np.einsum("ij,ij->j", beta, beta)
            trsm_left_lower(self._L, n, beta, transpose=True)  # now (K + Σ)⁻¹ k*
            Wm = G * self._value_alpha[:, None]
            gmean[s] = Wm.sum(axis=0)[:, None] * Xq[s] - Wm.T @ X
            Wv = G * beta
            if P.size:  # the value-row formula must not see the derivative rows
                Wv[P] = 0.0
                gmean[s] += self._derivative_gradient(Xq[s], self.alpha_[P, None])
            gvar[s] = -2.0 * (Wv.sum(axis=0)[:, None] * Xq[s] - Wv.T @ X)
            if P.size:
                gvar[s] -= 2.0 * self._derivative_gradient(Xq[s], beta[P])
        np.maximum(var, 0.0, out=var)
        return mean, self.amplitude_ * var, gmean, self.amplitude_ * gvar
