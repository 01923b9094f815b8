"""Verification touches: grazing pokes that test the band's claim before a tolerance stop.

When the whole 95 % band lies within the tolerance τ of the predicted surface, the model
claims that the object's surface lies within τ of its prediction everywhere. A line tangent to
the predicted surface at distance τ outside it passes through space the model believes
empty, beside the part it predicts: a poke along it that meets the object farther than τ from
the predicted surface shows the claim false there (a wall or a rim the view did not show and
the model closed off smoothly). ``StopCriteria.verify_touches`` of them, each passing, are
asked of a run before it stops as converged (docs/BENCHMARKS.md, part 26, "verification
touches").

The lines start from, and contacts are measured against, the fine predicted surface of the
run's result (:func:`gpatlas.gp.surface.extract_surface`), not the band check's coarse grid:
on a thin object (a spoon, 2.3 cm cells) that grid has a few dozen vertices on part of it, and
its first-order distance |μ| / ‖∇μ‖ reads a contact 4 cm beyond the predicted surface as 1 mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from gpatlas.actions import Poke
from gpatlas.gp.surface import SurfaceParams, extract_surface

__all__ = ["VerificationSurface", "grazing_poke", "verification_error_m",
           "verification_surface"]

#: ‖∇μ‖ (per metre) below which a surface point has no usable normal.
_MIN_GRADIENT_PER_M = 1e-9
#: Area samples of the predicted surface: lines start among them, contacts are measured
#: against them (about 1 mm apart on a 30 cm spoon).
SAMPLES = 20000


@dataclass(frozen=True)
class VerificationSurface:
    """The predicted surface a round of verification touches is measured against.

    Attributes
    ----------
    samples : (s, 3) float
        Points uniform over the surface's area, metres (empty: no predicted surface).
    """

    samples: np.ndarray

    def distance(self, points) -> np.ndarray:
        """(n,) metres from each of ``points`` (n, 3) to the nearest sample."""
        return cKDTree(self.samples).query(np.asarray(points, dtype=float).reshape(-1, 3))[0]


def verification_surface(model, params: SurfaceParams | None = None) -> VerificationSurface:
    """The predicted surface of ``model`` (fitted), sampled for verification."""
    mesh = extract_surface(model, params, variance=False)
    if len(mesh.faces) == 0:
        return VerificationSurface(np.zeros((0, 3)))
    return VerificationSurface(trimesh.sample.sample_surface(mesh, SAMPLES, seed=0)[0])


def grazing_poke(model, surface: VerificationSurface, tolerance_m: float,
                 rng: np.random.Generator, far_fraction: float = 1.0) -> Poke | None:
    """A poke along a random line tangent to the predicted surface, ``tolerance_m`` outside.

    A point is drawn uniformly over the predicted surface, or over the ``far_fraction`` of it
    farthest from the model's surface data (camera and touch points), projected onto μ = 0 by
    one Newton step, moved ``tolerance_m`` along the outward normal ∇μ/‖∇μ‖; the poke aims at
    that point along a uniformly random direction perpendicular to the normal.

    Parameters
    ----------
    model : ShapeModel (fitted)
    surface : VerificationSurface
        Of ``model`` (:func:`verification_surface`).
    tolerance_m : float
    rng : numpy.random.Generator
    far_fraction : float in [0, 1]
        1: anywhere; 0: the farthest point. Smaller: lines beside where the model extrapolates
        most.

    Returns
    -------
    Poke or None
        None when there is no predicted surface or the drawn point has no usable normal.
    """
    starts = _farthest_from_data(model, surface.samples, far_fraction)
    if len(starts) == 0:
        return None
    point = starts[rng.integers(len(starts))][None, :]
    grad = model.gradient(point)[0]
    norm = float(np.linalg.norm(grad))
    if norm <= _MIN_GRADIENT_PER_M:
        return None
    normal = grad / norm
    on_surface = point[0] - float(model.value(point)[0]) / norm * normal
    tangent = rng.normal(size=3)
    tangent -= (tangent @ normal) * normal
    length = float(np.linalg.norm(tangent))
    if length <= 1e-12:  # a draw along the normal (probability 0): any perpendicular
        tangent = np.cross(normal, np.eye(3)[int(np.argmin(np.abs(normal)))])
        length = float(np.linalg.norm(tangent))
    return Poke(on_surface + tolerance_m * normal, tangent / length)


def _farthest_from_data(model, points: np.ndarray, fraction: float) -> np.ndarray:
    """The ``fraction`` of ``points`` (at least one) farthest from the surface data."""
    if fraction >= 1.0 or len(points) == 0:
        return points
    distance = cKDTree(model.surface_points_).query(points)[0]
    keep = max(1, int(np.ceil(fraction * len(points))))
    return points[np.argsort(distance)[-keep:]]


def verification_error_m(surface: VerificationSurface, contacts) -> float:
    """How far the farthest contact lies from the predicted surface (metres; 0 without
    contacts: the grazing line met nothing, as the model predicts; inf without a predicted
    surface).

    Parameters
    ----------
    surface : VerificationSurface
        Of the model before the touch's update.
    contacts : (n, 3) float, metres
    """
    contacts = np.asarray(contacts, dtype=float).reshape(-1, 3)
    if len(contacts) == 0:
        return 0.0
    if len(surface.samples) == 0:
        return float("inf")
    return float(np.max(surface.distance(contacts)))
