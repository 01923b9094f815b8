"""Surface extraction from a shape model: marching cubes of the GP mean, in metres."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from gpatlas._params import NON_NEGATIVE, POSITIVE, Integer, Params, param
from gpatlas._validate import NumericalWarning, positive

__all__ = ["SurfaceParams", "extract_surface", "grid_values", "zero_level_points"]


@dataclass(frozen=True)
class SurfaceParams(Params):
    """Grid used to extract the zero level set.

    Parameters
    ----------
    resolution : int
        Grid points per axis.
    margin : float
        The grid is the cube around the surface data (normalised frame), enlarged by this
        fraction on every side.
    max_half_width : float
        Never look farther than this from the frame origin (normalised; the prior sphere is
        at 2 in the ``paper`` preset).
    """

    resolution: int = param(64, Integer(8, 512))
    margin: float = param(0.25, NON_NEGATIVE)
    max_half_width: float = param(1.9, POSITIVE)


def _grid_axes(model, params: SurfaceParams) -> list[np.ndarray]:
    u = model.frame_.to_normalised(model.surface_points_)
    lo, hi = u.min(axis=0), u.max(axis=0)
    pad = params.margin * float(np.max(hi - lo))
    lo = np.maximum(lo - pad, -params.max_half_width)
    hi = np.minimum(hi + pad, params.max_half_width)
    return [np.linspace(lo[i], hi[i], params.resolution) for i in range(3)]


def grid_values(model, params: SurfaceParams | None = None):
    """GP mean on a regular grid in the normalised frame.

    Returns
    -------
    values : (r, r, r) float
    axes : list of three (r,) float arrays (normalised coordinates)
    """
    params = params or SurfaceParams()
    axes = _grid_axes(model, params)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = model.gp_.predict(grid, return_variance=False)
    return values.reshape((params.resolution,) * 3), axes


def mean_level_set(model, params: SurfaceParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of the GP mean at 0, in the normalised frame, without variances.

    Returns
    -------
    vertices : (v, 3) float
        Normalised coordinates.
    faces : (f, 3) int
        As scikit-image returns them (not yet oriented; empty when f does not cross 0).
    """
    values, axes = grid_values(model, params)
    if not (values.min() < 0.0 < values.max()):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    spacing = tuple(float(a[1] - a[0]) for a in axes)
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=spacing)
    return verts + np.array([a[0] for a in axes]), faces


def extract_surface(model, params: SurfaceParams | None = None) -> trimesh.Trimesh:
    """Marching-cubes mesh of f = 0, in metres, with per-vertex variance.

    Parameters
    ----------
    model : ShapeModel (fitted)
    params : SurfaceParams, optional

    Returns
    -------
    trimesh.Trimesh
        Vertices in metres; ``mesh.vertex_attributes["variance"]`` holds the GP variance at
        each vertex. Empty (no faces, with a warning) when f does not cross 0 on the grid.
    """
    verts_u, faces = mean_level_set(model, params)
    if len(faces) == 0:
        warnings.warn("the GP mean does not cross 0 on the extraction grid: empty surface",
                      NumericalWarning, stacklevel=2)
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    variance = model.gp_.predict(verts_u)[1]
    # marching_cubes orients faces towards increasing values (outside, f > 0) for
    # scikit-image's convention of "gradient descent" order; fix winding so normals point out.
    mesh = trimesh.Trimesh(model.frame_.to_metres(verts_u), faces, process=False)
    if len(mesh.faces):
        probe = mesh.triangles_center + 1e-3 * model.frame_.scale * mesh.face_normals
        if np.mean(model.value(probe) > model.value(mesh.triangles_center)) < 0.5:
            # Not mesh.invert(): trimesh 5.2 flips the faces there but keeps stale cached
            # face normals (its setter validates them against the not-yet-flipped faces).
            mesh = trimesh.Trimesh(mesh.vertices, np.ascontiguousarray(mesh.faces[:, ::-1]),
                                   process=False)
    mesh.vertex_attributes["variance"] = variance
    return mesh


def zero_level_points(model, params: SurfaceParams | None = None,
                      tol: float = 0.01) -> np.ndarray:
    """Grid points with |f| ≤ ``tol``, in metres (how the paper sampled its reconstruction).

    Returns
    -------
    (n, 3) float
    """
    positive(tol, "tol")
    values, axes = grid_values(model, params)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return model.frame_.to_metres(grid[np.abs(values) <= tol])
