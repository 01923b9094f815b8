"""Surface extraction from a shape model: marching cubes of the GP mean, in metres.

The mean is needed exactly only where f = 0 can pass: :func:`band_values` evaluates it on a
coarse grid first, then on the fine grid only in the coarse cells the level set may cross (a
narrow band), through the thin-plate fast path (:mod:`gpatlas.gp.thin_plate`).
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.interpolate import RegularGridInterpolator
from scipy.ndimage import maximum_filter
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from gpatlas._params import NON_NEGATIVE, POSITIVE, Integer, Params, param
from gpatlas._validate import NumericalWarning, positive
from gpatlas.geometry import spread_indices
from gpatlas.gp.thin_plate import mean_function

__all__ = ["SurfaceParams", "active_cells", "band_values", "extract_surface", "grid_values",
           "mean_level_set", "vertex_variance", "zero_level_points"]

#: Grid steps of the passes of :func:`band_values`, and the margin of
#: :func:`active_cells`.
_BAND_STEPS = (4, 2, 1)
_BAND_MARGIN = 1.0
#: Faces whose normals vote on the winding of an extracted mesh.
_WINDING_FACES = 2000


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


def _grid_points(axes) -> np.ndarray:
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def grid_values(model, params: SurfaceParams | None = None):
    """GP mean on a regular grid in the normalised frame (every grid point).

    Returns
    -------
    values : (r, r, r) float
    axes : list of three (r,) float arrays (normalised coordinates)
    """
    params = params or SurfaceParams()
    axes = _grid_axes(model, params)
    values = model.gp_.predict(_grid_points(axes), return_variance=False)
    return values.reshape((params.resolution,) * 3), axes


def _level_indices(r: int, step: int) -> np.ndarray:
    """Grid indices of a pass at ``step``: every ``step``-th, and the last (so the passes'
    grids are nested)."""
    return np.unique(np.r_[np.arange(0, r, step), r - 1])


def _cell_corners(values: np.ndarray, reduce) -> np.ndarray:
    """``reduce`` (np.minimum or np.maximum) of the 8 corners of every cell of a grid."""
    k = values.shape
    out = values[:-1, :-1, :-1]
    for c in ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 1, 1)):
        out = reduce(out, values[c[0]:k[0] - 1 + c[0], c[1]:k[1] - 1 + c[1],
                                 c[2]:k[2] - 1 + c[2]])
    return out


def active_cells(values: np.ndarray) -> np.ndarray:
    """Cells of a grid of mean values (k, k, k) that the zero level set may cross: their
    corners change sign, or their smallest |f| is within ``_BAND_MARGIN`` times the largest
    change of f along a grid edge at their corners or their neighbours' (f would have to
    bend that much inside: thin walls between two surfaces do). Returns (k−1, k−1, k−1)."""
    lo, hi = _cell_corners(values, np.minimum), _cell_corners(values, np.maximum)
    smallest = np.minimum(np.abs(lo), np.abs(hi))
    change = np.zeros_like(values)  # largest |Δf| along the grid edges at each vertex
    for axis in range(3):
        edge = np.abs(np.diff(values, axis=axis))
        before = [slice(None)] * 3
        after = [slice(None)] * 3
        before[axis], after[axis] = slice(None, -1), slice(1, None)
        change[tuple(before)] = np.maximum(change[tuple(before)], edge)
        change[tuple(after)] = np.maximum(change[tuple(after)], edge)
    near = maximum_filter(_cell_corners(change, np.maximum), size=3, mode="nearest")
    return ((lo <= 0) & (hi >= 0)) | (smallest <= _BAND_MARGIN * near)


def _corner_points(cells: np.ndarray) -> np.ndarray:
    """Grid points (k, k, k) at the corners of the marked cells (k−1, k−1, k−1)."""
    k = tuple(n + 1 for n in cells.shape)
    points = np.zeros(k, dtype=bool)
    for c in itertools.product((0, 1), repeat=3):
        points[c[0]:k[0] - 1 + c[0], c[1]:k[1] - 1 + c[1], c[2]:k[2] - 1 + c[2]] |= cells
    return points


def band_values(model, params: SurfaceParams | None = None):
    """The GP mean on the grid of :func:`grid_values`, exact only where the zero level set
    can pass; elsewhere coarser values interpolated, which have the mean's sign there, so
    marching cubes at 0 gives the same mesh.

    Passes at the grid steps ``_BAND_STEPS`` (4, 2, 1): the first evaluates every 4th grid
    point, each next one only the corners of its cells that lie in cells of the previous
    pass the level set may cross (:func:`active_cells`).

    Returns
    -------
    values : (r, r, r) float
    axes : list of three (r,) float arrays (normalised coordinates)
    exact : (r, r, r) bool
        Where ``values`` is the exact mean.
    """
    params = params or SurfaceParams()
    axes = _grid_axes(model, params)
    r = params.resolution
    mean = mean_function(model.gp_)
    values = exact = prev_idx = prev_axes = active = allowed = None
    for step in _BAND_STEPS:
        idx = _level_indices(r, step)
        level_axes = [a[idx] for a in axes]
        points = _grid_points(level_axes)
        if values is None:
            exact = np.ones((len(idx),) * 3, dtype=bool)
            level_values = np.empty(len(points))
        else:
            # Cells of this pass inside the previous pass's active cells (each finer cell
            # lies in one coarser cell along every axis), and their corners.
            parent = np.searchsorted(prev_idx, idx[:-1], side="right") - 1
            allowed = active[np.ix_(parent, parent, parent)]
            exact = _corner_points(allowed)
            level_values = RegularGridInterpolator(prev_axes, values)(points)
        flat = exact.reshape(-1)
        level_values[flat] = mean(points[flat])
        values = level_values.reshape(exact.shape)
        if step > 1:
            active = active_cells(values)
            if step != _BAND_STEPS[0]:
                active &= allowed
        prev_idx, prev_axes = idx, level_axes
    return values, axes, exact


def mean_level_set(model, params: SurfaceParams | None = None, *, band: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Marching cubes of the GP mean at 0, in the normalised frame, without variances.

    With ``band`` the mean is evaluated on :func:`band_values`' narrow band (the same
    surface, a fraction of the cost), else at every grid point (:func:`grid_values`).

    Returns
    -------
    vertices : (v, 3) float
        Normalised coordinates.
    faces : (f, 3) int
        As scikit-image returns them (not yet oriented; empty when f does not cross 0).
    """
    values, axes = band_values(model, params)[:2] if band else grid_values(model, params)
    if not (values.min() < 0.0 < values.max()):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    spacing = tuple(float(a[1] - a[0]) for a in axes)
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=spacing)
    return verts + np.array([a[0] for a in axes]), faces


def vertex_variance(model, vertices_u: np.ndarray, at_most: int | None = None
                    ) -> np.ndarray:
    """GP variance at surface vertices (normalised frame): at every vertex, or exactly at
    ``at_most`` evenly spaced ones and, at the others, that of the nearest of those (the
    variance changes over the distance between training points, not between neighbouring
    vertices)."""
    if at_most is None or len(vertices_u) <= at_most:
        return model.gp_.predict(vertices_u)[1]
    pick = spread_indices(len(vertices_u), at_most)
    exact = model.gp_.predict(vertices_u[pick])[1]
    _, nearest = cKDTree(vertices_u[pick]).query(vertices_u)
    return exact[nearest]


def extract_surface(model, params: SurfaceParams | None = None, *,
                    variance: bool | int = True) -> trimesh.Trimesh:
    """Marching-cubes mesh of f = 0, in metres, with per-vertex variance.

    The mean is evaluated on a narrow band around f = 0 (:func:`band_values`).

    Parameters
    ----------
    model : ShapeModel (fitted)
    params : SurfaceParams, optional
    variance : bool or int
        True: the GP variance at every vertex; an int k: exactly at k evenly spaced
        vertices, the others get the nearest one's (:func:`vertex_variance`); False: none.

    Returns
    -------
    trimesh.Trimesh
        Vertices in metres; ``mesh.vertex_attributes["variance"]`` holds the GP variance at
        each vertex (absent with ``variance=False``). Empty (no faces, with a warning) when f
        does not cross 0 on the grid.
    """
    if not isinstance(variance, bool) and (not isinstance(variance, int | np.integer)
                                           or variance < 1):
        raise ValueError(f"variance must be True, False or a vertex count >= 1, got "
                         f"{variance!r}")
    verts_u, faces = mean_level_set(model, params, band=True)
    if len(faces) == 0:
        warnings.warn("the GP mean does not cross 0 on the extraction grid: empty surface",
                      NumericalWarning, stacklevel=2)
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    # marching_cubes orients faces towards increasing values (outside, f > 0) for
    # scikit-image's convention of "gradient descent" order; fix winding so normals point out.
    mesh = trimesh.Trimesh(model.frame_.to_metres(verts_u), faces, process=False)
    if len(mesh.faces):
        # A vote of evenly spaced faces (marching cubes orients them all alike), in the
        # normalised frame through the fast mean.
        pick = np.unique(np.linspace(0, len(mesh.faces) - 1, _WINDING_FACES).astype(int))
        centre = model.frame_.to_normalised(mesh.triangles_center[pick])
        mean = mean_function(model.gp_)
        outside = mean(centre + 1e-3 * mesh.face_normals[pick]) > mean(centre)
        if np.mean(outside) < 0.5:
            # Not mesh.invert(): trimesh 5.2 flips the faces there but keeps stale cached
            # face normals (its setter validates them against the not-yet-flipped faces).
            mesh = trimesh.Trimesh(mesh.vertices, np.ascontiguousarray(mesh.faces[:, ::-1]),
                                   process=False)
    if variance is not False:
        at_most = None if variance is True else int(variance)
        mesh.vertex_attributes["variance"] = vertex_variance(model, verts_u, at_most)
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
    grid = _grid_points(axes).reshape(*values.shape, 3)
    return model.frame_.to_metres(grid[np.abs(values) <= tol])
