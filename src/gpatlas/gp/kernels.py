"""Stationary covariance functions with their spatial gradients.

Every kernel here is isotropic, k(x, y) = κ(r) with r = ‖x − y‖, and its gradient has the
form ∂k/∂x = γ(r) · (x − y). Kernels therefore implement three scalar functions of r:
``value(r)`` = κ(r), ``grad_factor(r)`` = γ(r) = κ'(r) / r (finite at r = 0) and
``hessian_factor(r)`` = η(r) = γ'(r) / r, with which the mixed second derivative is

    ∂²k / ∂x_a ∂y_b = −(γ(r) δ_ab + η(r) d_a d_b),  d = x − y

(the covariance of two derivative observations, :mod:`gpatlas.gp.derivatives`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpatlas._params import POSITIVE, Params, param

__all__ = [
    "KERNELS",
    "Kernel",
    "Matern52",
    "SquaredExponential",
    "ThinPlate",
    "make_kernel",
    "pairwise_distances",
]


def pairwise_distances(X: np.ndarray, Y: np.ndarray, out: np.ndarray | None = None
                       ) -> np.ndarray:
    """Euclidean distances between the rows of ``X`` (n, 3) and ``Y`` (m, 3), as (n, m).

    Uses the expansion ‖x‖² + ‖y‖² − 2 x·y (the fast path for large sets), clipped at 0, as
    one GEMM of augmented coordinates [x, ‖x‖², 1]·[−2y, 1, ‖y‖²] written straight into a
    single (n, m) array (``out`` if given, any memory order): no (n, m) temporaries.
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    A = np.empty((X.shape[0], 5))
    A[:, :3] = X
    A[:, 3] = np.einsum("ij,ij->i", X, X)
    A[:, 4] = 1.0
    B = np.empty((5, Y.shape[0]))
    np.multiply(Y.T, -2.0, out=B[:3])
    B[3] = 1.0
    B[4] = np.einsum("ij,ij->i", Y, Y)
    sq = np.matmul(A, B, out=out)
    np.maximum(sq, 0.0, out=sq)
    return np.sqrt(sq, out=sq)


class Kernel:
    """Base class: subclasses define ``value(r)``, ``grad_factor(r)`` and
    ``hessian_factor(r)``.

    The scalar functions accept ``out``: an array of ``r``'s shape (not ``r`` itself) that
    receives the result without allocating (prediction evaluates them block by block).
    """

    name = "kernel"

    def value(self, r: np.ndarray, out: np.ndarray | None = None
              ) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def grad_factor(self, r: np.ndarray, out: np.ndarray | None = None
                    ) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def hessian_factor(self, r: np.ndarray, out: np.ndarray | None = None
                       ) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def prior_variance(self) -> float:
        """k(x, x) = κ(0)."""
        return float(self.value(np.zeros(1))[0])

    def __call__(self, X, Y) -> np.ndarray:
        """Covariance matrix k(X, Y), (n, m)."""
        return self.value(pairwise_distances(np.asarray(X, float), np.asarray(Y, float)))

    def gradient(self, X, Y) -> np.ndarray:
        """∂k(x_i, y_j)/∂x_i, shape (n, m, 3)."""
        X = np.asarray(X, float)
        Y = np.asarray(Y, float)
        g = self.grad_factor(pairwise_distances(X, Y))
        return g[:, :, None] * (X[:, None, :] - Y[None, :, :])

    def params(self) -> dict:
        return {"name": self.name, **self.__dict__}


@dataclass(frozen=True)
class ThinPlate(Kernel, Params):
    """Thin-plate covariance of Williams & Fitzgibbon (2007): κ(r) = 2r³ − 3Rr² + R³.

    Parameters
    ----------
    R : float
        Support radius. κ decreases from R³ at r = 0 to 0 at r = R, with κ'(R) = 0.

    Notes
    -----
    For r > R the cubic grows again, and the matrix built from it is no longer guaranteed
    to be positive definite (MEASURED.md: R equal to the largest pairwise distance failed on
    noisy volumetric sets; R ≥ 1.5 × the largest distance fixed every set tried). We keep the
    original formula beyond R, as the original code did, so the ``paper`` preset reproduces
    it; the GP guards the factorisation (escalating jitter with a warning, then a clear error).
    The default shape-model preset chooses R large enough that no training distance exceeds it.
    """

    R: float = param(2.0, POSITIVE)
    name = "thin_plate"

    def value(self, r, out=None):
        R = self.R
        out = np.multiply(r, 2.0, out=out)  # (2r − 3R) r r + R³, in place
        out -= 3.0 * R
        out *= r
        out *= r
        out += R**3
        return out

    def grad_factor(self, r, out=None):
        # κ'(r) = 6r² − 6Rr, so κ'(r)/r = 6(r − R): no division, exact at r = 0.
        out = np.subtract(r, self.R, out=out)
        out *= 6.0
        return out

    def hessian_factor(self, r, out=None):
        """η(r) = γ'(r) / r = 6 / r for r > 0, and 0 at r = 0.

        η is unbounded at 0, but it only enters the Hessian as η(r) d dᵀ with ‖d‖ = r, whose
        entries are at most 6r → 0: the Hessian is continuous there, with the value 0 for that
        term, which is what returning 0 at r = 0 (where d = 0) gives.
        """
        r = np.asarray(r, dtype=float)
        out = np.empty_like(r) if out is None else out
        out[...] = 0.0
        np.divide(6.0, r, out=out, where=r > 0)
        return out

    def params(self) -> dict:
        return {"name": self.name, "R": self.R}


@dataclass(frozen=True)
class SquaredExponential(Kernel, Params):
    """κ(r) = σ² exp(−r² / (2ℓ²)).

    Parameters
    ----------
    length_scale : float
        ℓ, in the units of the inputs.
    variance : float
        σ², the prior variance.
    """

    length_scale: float = param(0.5, POSITIVE)
    variance: float = param(1.0, POSITIVE)
    name = "squared_exponential"

    def value(self, r, out=None):
        out = np.divide(r, self.length_scale, out=out)  # σ² exp(−(r/ℓ)²/2), in place
        np.square(out, out=out)
        out *= -0.5
        np.exp(out, out=out)
        out *= self.variance
        return out

    def grad_factor(self, r, out=None):
        out = self.value(r, out=out)
        out /= -self.length_scale**2
        return out

    def hessian_factor(self, r, out=None):
        # γ = −κ/ℓ², κ' = rγ, so γ' = rκ/ℓ⁴ and η = κ/ℓ⁴.
        out = self.value(r, out=out)
        out /= self.length_scale**4
        return out

    def params(self) -> dict:
        return {"name": self.name, "length_scale": self.length_scale, "variance": self.variance}


@dataclass(frozen=True)
class Matern52(Kernel, Params):
    """Matérn ν = 5/2: κ(r) = σ² (1 + √5 r/ℓ + 5r²/(3ℓ²)) exp(−√5 r/ℓ).

    Parameters
    ----------
    length_scale : float
    variance : float
    """

    length_scale: float = param(0.5, POSITIVE)
    variance: float = param(1.0, POSITIVE)
    name = "matern52"

    def value(self, r, out=None):
        s = np.sqrt(5.0) * r / self.length_scale
        out = np.add(1.0, s, out=out)
        out += s * s / 3.0
        out *= self.variance
        out *= np.exp(-s)
        return out

    def grad_factor(self, r, out=None):
        # κ'(r)/r = −σ² (5 / (3ℓ²)) (1 + s) e^{−s}, s = √5 r / ℓ.
        s = np.sqrt(5.0) * r / self.length_scale
        out = np.add(1.0, s, out=out)
        out *= -self.variance * 5.0 / (3.0 * self.length_scale**2)
        out *= np.exp(-s)
        return out

    def hessian_factor(self, r, out=None):
        # γ'(r) = −σ² (5/(3ℓ²)) (ds/dr) (e^{−s} − (1 + s) e^{−s}) = σ² (5/(3ℓ²)) (√5/ℓ) s e^{−s},
        # and s/r = √5/ℓ: η = σ² (25 / (3ℓ⁴)) e^{−s}.
        out = np.multiply(r, -np.sqrt(5.0) / self.length_scale, out=out)
        np.exp(out, out=out)
        out *= self.variance * 25.0 / (3.0 * self.length_scale**4)
        return out

    def params(self) -> dict:
        return {"name": self.name, "length_scale": self.length_scale, "variance": self.variance}


KERNELS = {"thin_plate": ThinPlate, "squared_exponential": SquaredExponential,
           "matern52": Matern52}


def make_kernel(name: str, **kwargs) -> Kernel:
    """Build a kernel by name (``thin_plate``, ``squared_exponential``, ``matern52``)."""
    try:
        cls = KERNELS[name]
    except KeyError:
        raise ValueError(f"unknown kernel {name!r}; choose one of {sorted(KERNELS)}") from None
    return cls(**kwargs)
