"""Where the surface may be: the GP's 95 % band and the surface uncertainty in metres.

Near the predicted surface μ = 0, first order in the perturbation, the zero level set of
μ + ε (|ε| ≤ z σ_f) moves along the normal by ε / ‖∇μ‖, so

    σ_s(x) = σ_f(x) / ‖∇μ(x)‖

is how far (in metres) the surface can move (:func:`surface_sigma`). That alone cannot see a
surface the model has not imagined: where μ ≈ 0 but far from μ = 0 (a flat, uncertain region
beside a partial view) the real object may lie, and σ_s on the predicted surface says nothing
about it. The band

    B = {x : |μ(x)| ≤ z σ_f(x)}

is the set where the surface may be. Its boundary lies on the level sets μ − z σ_f = 0 and
μ + z σ_f = 0; :func:`band_check` extracts both by marching cubes over the workspace and
measures how far each of their vertices lies from the predicted surface (the smaller of the
distance to the nearest vertex of μ = 0 and the first-order distance |μ| / ‖∇μ‖). The shape is
known within a tolerance τ when every boundary vertex lies within τ: the band is thin and
attached to the predicted surface everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from gpatlas._params import Integer, Params, Real, param
from gpatlas.gp.regression import NotPositiveDefiniteError

__all__ = ["BandCheck", "BandParams", "band_check", "band_check_everywhere", "surface_sigma"]

#: Normal quantile of a two-sided 95 % interval.
Z95 = 1.959963984540054
#: ‖∇μ‖ below this (per normalised unit) counts as flat: the first-order distance is infinite.
_FLAT_GRADIENT = 1e-12


def surface_sigma(model, points) -> np.ndarray:
    """σ_s = σ_f / ‖∇μ‖ at ``points``: the first-order standard deviation of the surface's
    position along its normal, in metres.

    Parameters
    ----------
    model : ShapeModel (fitted)
    points : (n, 3) float, metres
        Meant for points on or near the predicted surface.

    Returns
    -------
    (n,) float
        Metres; inf where the gradient vanishes.
    """
    _, var = model.value_and_variance(points)
    grad = np.linalg.norm(model.gradient(points), axis=1)  # per metre
    with np.errstate(divide="ignore"):
        return np.where(grad > _FLAT_GRADIENT, np.sqrt(np.maximum(var, 0.0)) / grad, np.inf)


@dataclass(frozen=True)
class BandParams(Params):
    """Grid of :func:`band_check`.

    Parameters
    ----------
    resolution : int
        Grid points per axis over the workspace cube.
    half_width : float
        The workspace cube is [−half_width, half_width]³ in the model's normalised frame (the
        first view lies within 1 / frame_scale_factor of the origin; the prior sphere is at 2).
    z : float
        Half-width of the band in standard deviations (1.96: 95 %).
    bound_rows : int
        σ_f is first bounded from above by the GP given only this many of its training rows
        (evenly spaced in arrival order), and evaluated exactly only where that bound leaves
        the band possible: the same boundary, at a fraction of the cost once the model is
        large (5–8× less at 1,900–2,900 points; docs/BENCHMARKS.md, "band check").
    """

    resolution: int = param(32, Integer(low=8, high=256))
    half_width: float = param(1.5, Real(low=0, closed="neither"))
    z: float = param(Z95, Real(low=0, closed="neither"))
    bound_rows: int = param(256, Integer(low=1))


@dataclass(frozen=True, eq=False)
class BandCheck:
    """The band's boundary and how far it lies from the predicted surface.

    Attributes
    ----------
    surface : (v, 3) float
        Vertices of the predicted surface μ = 0 on the check's grid, metres.
    boundary : (b, 3) float
        Vertices of the band's boundary (μ ∓ z σ_f = 0), metres.
    distance_m : (b,) float
        Distance of each boundary vertex from the predicted surface, metres.
    approach : (b, 3) float
        −∇μ/‖∇μ‖ at each boundary vertex (zero where μ is flat): how a probe coming from
        outside would pass through it — into the predicted object, so it also crosses the
        predicted surface (before an inner boundary vertex, after an outer one).
    """

    surface: np.ndarray
    boundary: np.ndarray
    distance_m: np.ndarray
    approach: np.ndarray

    @property
    def max_distance_m(self) -> float:
        """How far the surface may lie from the prediction (inf without a prediction)."""
        if len(self.surface) == 0:
            return float("inf")
        return float(np.max(self.distance_m)) if len(self.distance_m) else 0.0

    def within(self, tolerance_m: float) -> bool:
        """True when the whole band lies within ``tolerance_m`` of the predicted surface."""
        return self.max_distance_m <= tolerance_m


def _level_vertices(values: np.ndarray, axes) -> np.ndarray:
    if not (values.min() < 0.0 < values.max()):
        return np.zeros((0, 3))
    spacing = tuple(float(a[1] - a[0]) for a in axes)
    verts = marching_cubes(values, level=0.0, spacing=spacing)[0]
    return verts + np.array([a[0] for a in axes])


def _sd_bound(model, grid: np.ndarray, rows: int) -> np.ndarray:
    """σ_f at ``grid`` (normalised) bounded from above: the posterior's given ``rows`` of
    the model's training rows, or the prior's when there are not more rows than that (or
    those rows cannot be factorised)."""
    gp = model.gp_
    if gp.n_ > rows:
        try:
            sub = gp.conditioned_on(np.unique(np.linspace(0, gp.n_ - 1, rows).round()))
            return np.sqrt(np.maximum(sub.predict(grid)[1], 0.0))
        except NotPositiveDefiniteError:
            pass
    return np.full(len(grid), np.sqrt(model.prior_variance_))


def _sign_changes(values: np.ndarray) -> np.ndarray:
    """Grid points with a neighbour (along an axis) of the other sign (zero counts as +)."""
    positive = values >= 0
    out = np.zeros(values.shape, dtype=bool)
    for axis in range(values.ndim):
        change = np.diff(positive, axis=axis)
        head = [slice(None)] * values.ndim
        tail = [slice(None)] * values.ndim
        head[axis], tail[axis] = slice(None, -1), slice(1, None)
        out[tuple(head)] |= change
        out[tuple(tail)] |= change
    return out


def band_check(model, params: BandParams | None = None) -> BandCheck:
    """Extract the band's boundary over the workspace and measure it (see the module notes).

    The variance is evaluated only where the boundary can pass: σ_f is bounded from above,
    by the GP given ``bound_rows`` of its rows (else by the prior's), and evaluated exactly at
    the grid points with |μ| ≤ z · bound, at their grid neighbours, and where μ changes sign
    between neighbours. Every grid edge on which μ ∓ z σ_f changes sign has both ends there
    (one end with |μ| ≤ z σ_f, or else μ changes sign along it); elsewhere the bound gives
    μ ∓ z σ_f its sign. So the boundary is the one the exact σ_f everywhere gives.

    Parameters
    ----------
    model : ShapeModel (fitted)
    params : BandParams, optional

    Returns
    -------
    BandCheck
    """
    p = params or BandParams()
    grid, shape = _grid(p)
    mu = model.value(model.frame_.to_metres(grid))
    sd = _sd_bound(model, grid, p.bound_rows)
    maybe = binary_dilation((np.abs(mu) <= p.z * sd).reshape(shape), iterations=1)
    near = (maybe | _sign_changes(mu.reshape(shape))).reshape(-1)
    if np.any(near):
        sd[near] = np.sqrt(np.maximum(model.variance(model.frame_.to_metres(grid[near])), 0.0))
    return _measure(model, mu, sd, p)


def band_check_everywhere(model, params: BandParams | None = None) -> BandCheck:
    """The slow reference twin of :func:`band_check`: σ_f evaluated at every grid point."""
    p = params or BandParams()
    grid, _ = _grid(p)
    mu, var = model.value_and_variance(model.frame_.to_metres(grid))
    return _measure(model, mu, np.sqrt(np.maximum(var, 0.0)), p)


def _axis(p: BandParams) -> np.ndarray:
    return np.linspace(-p.half_width, p.half_width, p.resolution)


def _grid(p: BandParams) -> tuple[np.ndarray, tuple]:
    """The check's grid points (normalised, (r³, 3)) and its shape (r, r, r)."""
    axis = _axis(p)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid, (p.resolution,) * 3


def _measure(model, mu: np.ndarray, sd: np.ndarray, p: BandParams) -> BandCheck:
    """The band's boundary from μ and σ_f on the grid, and its distances."""
    frame = model.frame_
    axes, shape = [_axis(p)] * 3, (p.resolution,) * 3
    surface = frame.to_metres(_level_vertices(mu.reshape(shape), axes))
    boundary = np.vstack([_level_vertices((mu - p.z * sd).reshape(shape), axes),
                          _level_vertices((mu + p.z * sd).reshape(shape), axes)])
    boundary = frame.to_metres(boundary)
    if len(boundary) == 0 or len(surface) == 0:
        return BandCheck(surface, boundary, np.full(len(boundary), np.inf),
                         np.zeros_like(boundary))
    value = model.value(boundary)
    grad = model.gradient(boundary)
    norm = np.linalg.norm(grad, axis=1)
    flat = norm <= _FLAT_GRADIENT * frame.scale
    with np.errstate(divide="ignore", invalid="ignore"):
        first_order = np.where(flat, np.inf, np.abs(value) / norm)
        approach = np.where(flat[:, None], 0.0, -grad / norm[:, None])
    nearest = cKDTree(surface).query(boundary)[0]
    return BandCheck(surface, boundary, np.minimum(nearest, first_order), approach)
