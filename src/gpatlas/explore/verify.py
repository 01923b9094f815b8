"""Verification touches: grazing pokes that test the band's claim before a tolerance stop.

When the whole 95 % band lies within the tolerance τ of the predicted surface, the model
claims that the object's surface lies within τ of its prediction everywhere. A line tangent to
the predicted surface at distance τ outside it passes through space the model believes
empty, beside the part it predicts: a poke along it that meets the object farther than τ from
the predicted surface shows the claim false there (a wall or a rim the view did not show and
the model closed off smoothly). Measured on the runs that stopped at 10 mm, such lines find
the missed part of most false stops and pass nearly every honest one (docs/BENCHMARKS.md,
"verification touches"). ``StopCriteria.verify_touches`` of them, each passing, are asked of a
run before it stops as converged.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from gpatlas.actions import Poke
from gpatlas.gp.band import BandCheck, surface_distance

__all__ = ["grazing_poke", "verification_error_m"]

#: ‖∇μ‖ (per metre) below which a surface vertex has no usable normal.
_MIN_GRADIENT_PER_M = 1e-9


def grazing_poke(model, check: BandCheck, tolerance_m: float, rng: np.random.Generator,
                 far_fraction: float = 1.0) -> Poke | None:
    """A poke along a random line tangent to the predicted surface, ``tolerance_m`` outside.

    A vertex of the check's predicted surface is drawn uniformly (the marching-cubes vertices
    are spread about evenly over the surface) from the ``far_fraction`` of them farthest from
    the model's surface data (camera and touch points), projected onto μ = 0 by one Newton
    step, moved ``tolerance_m`` along the outward normal ∇μ/‖∇μ‖; the poke aims at that point
    along a uniformly random direction perpendicular to the normal.

    Parameters
    ----------
    model : ShapeModel (fitted)
    check : BandCheck
        The band check of ``model`` (its ``surface``).
    tolerance_m : float
    rng : numpy.random.Generator
    far_fraction : float in [0, 1]
        1: any vertex; 0: the farthest one. Smaller: lines beside where the model
        extrapolates most, where the false stops' missed parts lie (docs/BENCHMARKS.md,
        part 26).

    Returns
    -------
    Poke or None
        None when the predicted surface has no vertex with a usable normal.
    """
    surface = _farthest_from_data(model, check.surface, far_fraction)
    if len(surface) == 0:
        return None
    vertex = surface[rng.integers(len(surface))][None, :]
    grad = model.gradient(vertex)[0]
    norm = float(np.linalg.norm(grad))
    if norm <= _MIN_GRADIENT_PER_M:
        return None
    normal = grad / norm
    on_surface = vertex[0] - float(model.value(vertex)[0]) / norm * normal
    tangent = rng.normal(size=3)
    tangent -= (tangent @ normal) * normal
    length = float(np.linalg.norm(tangent))
    if length <= 1e-12:  # a draw along the normal (probability 0): any perpendicular
        tangent = np.cross(normal, np.eye(3)[int(np.argmin(np.abs(normal)))])
        length = float(np.linalg.norm(tangent))
    return Poke(on_surface + tolerance_m * normal, tangent / length)


def _farthest_from_data(model, vertices: np.ndarray, fraction: float) -> np.ndarray:
    """The ``fraction`` of ``vertices`` (at least one) farthest from the surface data."""
    if fraction >= 1.0 or len(vertices) == 0:
        return vertices
    distance = cKDTree(model.surface_points_).query(vertices)[0]
    keep = max(1, int(np.ceil(fraction * len(vertices))))
    return vertices[np.argsort(distance)[-keep:]]


def verification_error_m(model, check: BandCheck, contacts) -> float:
    """How far the farthest contact lies from the predicted surface (metres; 0 without
    contacts: the grazing line met nothing, as the model predicts).

    Parameters
    ----------
    model : ShapeModel (fitted), before the touch's update
    check : BandCheck of ``model``
    contacts : (n, 3) float, metres
    """
    contacts = np.asarray(contacts, dtype=float).reshape(-1, 3)
    if len(contacts) == 0:
        return 0.0
    return float(np.max(surface_distance(model, check.surface, contacts)))
