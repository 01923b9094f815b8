"""Hyperparameters from the data: type-II maximum likelihood for the shape model's GP.

The model is ``y ~ N(0, K)`` with ``K = a · κ_s(‖x_i − x_j‖) + diag(σ²_{src(i)})``: a kernel of
unit amplitude and scale ``s`` (the thin-plate support radius R, or the length-scale ℓ of the
squared-exponential and Matérn 5/2 kernels), an amplitude ``a``, and one noise variance per
observation source (camera, touch, …). The log marginal likelihood

    log p(y) = −½ yᵀ K⁻¹ y − ½ log |K| − n/2 log 2π

and its gradient in the log-parameters (Rasmussen & Williams, eq. 5.9)

    ∂ log p / ∂θ_j = ½ tr((α αᵀ − K⁻¹) ∂K/∂θ_j),  α = K⁻¹ y,

are exact (O(n³): the shape model has at most a few thousand points; it re-estimates every
few touches, warm-started from the previous estimate). Written ``K = a (κ_s + diag ρ)`` with
noise-to-signal ratios ρ, the best amplitude has a closed form for given (s, ρ), and
:func:`fit_hyperparameters` maximises the resulting profile over (s, ρ) with L-BFGS-B inside
bounds; a parameter vector whose K cannot be factorised scores as impossible, so the optimiser
backs off (the thin-plate kernel is not positive definite for R below the data's span).

Rows may observe directional derivatives (``directions``, :mod:`gpatlas.gp.derivatives`): K
is then the joint covariance, built by :func:`~gpatlas.gp.derivatives.combine` from κ, γ, η,
and ∂K/∂ log s by the same (linear) expression from their scale derivatives
(:func:`unit_derivative_factors`). A derivative row belongs to a source code like any other
row, so it gets its own noise by being given its own code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve
from scipy.linalg.lapack import dpotri
from scipy.optimize import minimize

from gpatlas.gp.derivatives import as_directions, combine
from gpatlas.gp.kernels import pairwise_distances

__all__ = ["HyperFit", "MarginalLikelihood", "fit_hyperparameters", "unit_derivative_factors",
           "unit_kernel"]

_LOG_2PI = float(np.log(2 * np.pi))
_SQRT5 = float(np.sqrt(5.0))


def _lower_inverse(lower: np.ndarray) -> np.ndarray:
    """The lower triangle of K⁻¹ (zeros above), from the lower Cholesky factor held in
    ``lower``'s lower triangle (LAPACK potri: a third of the work of solving against the
    identity)."""
    inv, info = dpotri(lower, lower=1)
    if info != 0:
        raise LinAlgError(f"potri failed (info {info})")
    return np.tril(inv)


def _inverse(lower: np.ndarray) -> np.ndarray:
    """K⁻¹ (both triangles) from the lower Cholesky factor (see :func:`_lower_inverse`)."""
    inv = _lower_inverse(lower)
    return inv + np.tril(inv, -1).T


def unit_kernel(name: str, scale: float, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """κ_s(r) of unit amplitude and its derivative ∂κ/∂ log s.

    Parameters
    ----------
    name : str
        ``thin_plate`` (κ = 2r³ − 3sr² + s³), ``squared_exponential`` (exp(−r²/2s²)) or
        ``matern52`` ((1 + √5 r/s + 5r²/3s²) exp(−√5 r/s)).
    scale : float
        R or ℓ.
    r : (...) float
        Distances.

    Returns
    -------
    value, d_log_scale : arrays of r's shape
    """
    if name == "thin_plate":
        R = scale
        return 2 * r**3 - 3 * R * r**2 + R**3, R * (3 * R**2 - 3 * r**2)
    if name == "squared_exponential":
        q = (r / scale) ** 2
        value = np.exp(-0.5 * q)
        return value, value * q
    if name == "matern52":
        t = _SQRT5 * r / scale
        e = np.exp(-t)
        return (1 + t + t * t / 3) * e, (t * t / 3) * (1 + t) * e
    raise ValueError(f"unknown kernel {name!r}; choose thin_plate, squared_exponential or "
                     f"matern52")


def unit_derivative_factors(name: str, scale: float, r: np.ndarray):
    """γ = κ'/r and η = γ'/r of the unit kernel, and their derivatives in log s.

    Parameters
    ----------
    name, scale, r : as for :func:`unit_kernel`.

    Returns
    -------
    gamma, d_gamma, eta, d_eta : arrays of r's shape
        For the thin-plate kernel η = 6/r is returned as 0 at r = 0, where it multiplies
        d dᵀ = 0 (see :meth:`gpatlas.gp.kernels.ThinPlate.hessian_factor`).
    """
    if name == "thin_plate":
        R = scale
        eta = np.divide(6.0, r, out=np.zeros_like(r, dtype=float), where=r > 0)
        return 6.0 * (r - R), np.full_like(r, -6.0 * R, dtype=float), eta, np.zeros_like(eta)
    if name == "squared_exponential":
        q = (r / scale) ** 2
        value = np.exp(-0.5 * q)
        s2, s4 = scale**2, scale**4
        return -value / s2, value * (2.0 - q) / s2, value / s4, value * (q - 4.0) / s4
    if name == "matern52":
        t = _SQRT5 * r / scale
        e = np.exp(-t)
        g, h = 5.0 / (3.0 * scale**2), 25.0 / (3.0 * scale**4)
        return -g * (1 + t) * e, -g * (t * t - 2.0 * (1 + t)) * e, h * e, h * (t - 4.0) * e
    raise ValueError(f"unknown kernel {name!r}; choose thin_plate, squared_exponential or "
                     f"matern52")


class MarginalLikelihood:
    """The log marginal likelihood as a function of the log-parameters.

    Parameters
    ----------
    X : (n, 3) float
    y : (n,) float
    sources : (n,) int
        Source code of every point (any small non-negative integers).
    kernel : str
        See :func:`unit_kernel`.
    noise : dict of int -> float
        Noise variance of every source code present.
    learn : tuple of int
        The source codes whose noise variance is a parameter (the others stay fixed).
    directions : (n, 3) float or None
        Zero rows for value observations, unit e for observations of e · ∇f(x) (y then holds
        that directional derivative); None: all value observations.

    The parameter vector is ``[log a, log s, log σ²_c for c in learn]``.
    """

    def __init__(self, X, y, sources, kernel: str, noise: dict, learn: tuple = (),
                 directions=None):
        self.X = np.array(X, dtype=float)
        self.D = pairwise_distances(X, X)
        self.E = as_directions(directions, len(self.X))
        self._derivative = bool(np.any(self.E != 0))
        self.y = np.asarray(y, dtype=float)
        self.sources = np.asarray(sources)
        self.kernel = kernel
        self.noise = {int(k): float(v) for k, v in noise.items()}
        missing = set(np.unique(self.sources).tolist()) - set(self.noise)
        if missing:
            raise ValueError(f"no noise variance given for source code(s) {sorted(missing)}")
        self.learn = tuple(int(c) for c in learn)

    def _covariance(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """The unit-amplitude covariance of the rows and its derivative in log s."""
        kappa, dkappa = unit_kernel(self.kernel, s, self.D)
        if self._derivative:
            gamma, dgamma, eta, deta = unit_derivative_factors(self.kernel, s, self.D)
            kappa = combine(kappa, gamma, eta, self.X, self.E, self.X, self.E)
            dkappa = combine(dkappa, dgamma, deta, self.X, self.E, self.X, self.E)
        return kappa, dkappa

    def vector(self, amplitude: float, scale: float, noise: dict | None = None) -> np.ndarray:
        """The log-parameter vector of these values."""
        noise = self.noise if noise is None else noise
        return np.log([amplitude, scale, *(noise[c] for c in self.learn)])

    def unpack(self, theta) -> tuple[float, float, dict]:
        """``(amplitude, scale, noise per source)`` from a log-parameter vector."""
        values = np.exp(np.asarray(theta, dtype=float))
        noise = dict(self.noise)
        noise.update(zip(self.learn, values[2:].tolist(), strict=True))
        return float(values[0]), float(values[1]), noise

    def __call__(self, theta) -> tuple[float, np.ndarray]:
        """``(log p(y), gradient)``; raises ``LinAlgError`` when K is not positive definite."""
        a, s, noise = self.unpack(theta)
        kappa, dkappa = self._covariance(s)
        diag = np.array([noise[c] for c in self.sources.tolist()])
        K = a * kappa
        K[np.diag_indices_from(K)] += diag
        factor = cho_factor(K, lower=True, check_finite=False)
        alpha = cho_solve(factor, self.y, check_finite=False)
        n = len(self.y)
        lml = -0.5 * self.y @ alpha - np.sum(np.log(np.diag(factor[0]))) - 0.5 * n * _LOG_2PI
        W = np.outer(alpha, alpha) - _inverse(factor[0])
        grad = [0.5 * np.sum(W * (a * kappa)), 0.5 * np.sum(W * (a * dkappa))]
        Wd = np.diag(W)
        grad += [0.5 * noise[c] * np.sum(Wd[self.sources == c]) for c in self.learn]
        return float(lml), np.asarray(grad)

    def profile(self, theta) -> tuple[float, float, np.ndarray]:
        """The likelihood maximised over the amplitude in closed form.

        Here the covariance is ``K = a (κ_s + diag ρ)``: ``noise`` is read as noise-to-signal
        ratios ρ, and ``theta = [log s, log ρ_c for c in learn]``. For fixed (s, ρ) the best
        amplitude is ``a* = yᵀ C⁻¹ y / n`` with ``C = κ_s + diag ρ``, and by the envelope
        theorem the gradient of the profile is the full gradient at ``a*``.

        Returns
        -------
        amplitude : float
            a*.
        log_likelihood : float
            log p(y) at (a*, s, ρ).
        gradient : (len(theta),) float
        """
        theta = np.asarray(theta, dtype=float)
        s = float(np.exp(theta[0]))
        ratios = dict(self.noise)
        ratios.update(zip(self.learn, np.exp(theta[1:]).tolist(), strict=True))
        kappa, dkappa = self._covariance(s)
        C = kappa.copy()
        C[np.diag_indices_from(C)] += np.array([ratios[c] for c in self.sources.tolist()])
        factor = cho_factor(C, lower=True, check_finite=False)
        alpha = cho_solve(factor, self.y, check_finite=False)
        n = len(self.y)
        a = float(self.y @ alpha) / n
        lml = -0.5 * n * (1.0 + np.log(a) + _LOG_2PI) - np.sum(np.log(np.diag(factor[0])))
        # W = ααᵀ/a − C⁻¹ as in __call__, without forming it: with M symmetric,
        # Σ(C⁻¹ ∘ M) = 2 Σ(tril C⁻¹ ∘ M) − Σ diag C⁻¹ · diag M.
        lower_inv = _lower_inverse(factor[0])
        inv_diag = np.diag(lower_inv)
        Wd = alpha ** 2 / a - inv_diag
        trace = 2.0 * np.einsum("ij,ij->", lower_inv, dkappa) - inv_diag @ np.diag(dkappa)
        grad = [0.5 * (alpha @ dkappa @ alpha / a - trace)]
        grad += [0.5 * ratios[c] * np.sum(Wd[self.sources == c]) for c in self.learn]
        return a, float(lml), np.asarray(grad)


@dataclass(frozen=True)
class HyperFit:
    """The result of :func:`fit_hyperparameters`.

    Attributes
    ----------
    amplitude, scale : float
    ratios : dict of int -> float
        Noise-to-signal ratio ρ per source code (learned and fixed): the noise variance of a
        source is ``amplitude · ρ``.
    log_likelihood : float
        At the estimate (``-inf`` when ``status`` is ``"failed"``).
    status : str
        ``"converged"``, ``"iterations"`` (the iteration limit was reached; the best point so
        far is returned) or ``"failed"`` (no parameter vector could be evaluated: the start
        values are returned, with the amplitude 1).
    message : str
    iterations : int
    """

    amplitude: float
    scale: float
    ratios: dict
    log_likelihood: float
    status: str
    message: str
    iterations: int


#: An objective value that marks a parameter vector whose covariance cannot be factorised.
_IMPOSSIBLE = 1e300


def fit_hyperparameters(likelihood: MarginalLikelihood, scale: float,
                        scale_bounds: tuple[float, float], ratio_bounds: dict, *,
                        max_iterations: int = 50) -> HyperFit:
    """Maximise the profile likelihood (:meth:`MarginalLikelihood.profile`) over the kernel
    scale and the learned noise ratios, inside bounds, from the given start.

    Parameters
    ----------
    likelihood : MarginalLikelihood
        Its ``noise`` holds the start (and the fixed) noise-to-signal ratios.
    scale : float
        Start value of the kernel scale.
    scale_bounds : (lo, hi)
    ratio_bounds : dict of int -> (lo, hi)
        Bounds of every learned source's ratio (a sensor's stated noise gives the lower one).
    max_iterations : int
        L-BFGS-B iteration limit (warm starts need few).

    Returns
    -------
    HyperFit
    """
    box = [scale_bounds] + [ratio_bounds[c] for c in likelihood.learn]
    log_box = [(float(np.log(lo)), float(np.log(hi))) for lo, hi in box]
    theta0 = np.log([scale, *(likelihood.noise[c] for c in likelihood.learn)])
    theta0 = np.clip(theta0, [b[0] for b in log_box], [b[1] for b in log_box])

    # Each evaluation is one O(n³) factorisation and inverse; L-BFGS-B evaluates its start
    # again and the result needs the amplitude at the optimum, so evaluations are kept (a
    # warm start at the optimum then costs one instead of three).
    evaluated: dict[bytes, tuple[float, float, np.ndarray]] = {}

    def evaluate(theta) -> tuple[float, float, np.ndarray]:
        key = np.asarray(theta, dtype=float).tobytes()
        if key not in evaluated:
            try:
                evaluated[key] = likelihood.profile(theta)
            except LinAlgError:  # not positive definite here: as good as impossible
                evaluated[key] = (1.0, -_IMPOSSIBLE, np.zeros_like(theta))
        return evaluated[key]

    def objective(theta):
        _, lml, grad = evaluate(theta)
        return -lml, -grad

    def result(theta, value, status, message, iterations) -> HyperFit:
        ratios = dict(likelihood.noise)
        ratios.update(zip(likelihood.learn, np.exp(theta[1:]).tolist(), strict=True))
        a = evaluate(theta)[0] if value < _IMPOSSIBLE else 1.0
        lml = -float(value) if value < _IMPOSSIBLE else -np.inf
        return HyperFit(a, float(np.exp(theta[0])), ratios, lml, status, message, iterations)

    start_value, _ = objective(theta0)
    if start_value >= _IMPOSSIBLE:
        return result(theta0, start_value, "failed",
                      "the covariance is not positive definite at the start values", 0)
    res = minimize(objective, theta0, jac=True, method="L-BFGS-B", bounds=log_box,
                   options={"maxiter": int(max_iterations)})
    if res.fun > start_value:  # never worse than the start
        return result(theta0, start_value, "iterations", str(res.message), int(res.nit))
    return result(res.x, res.fun, "converged" if res.success else "iterations",
                  str(res.message), int(res.nit))
