"""Small geometric helpers used by several stages (no dependency on the rest of gpatlas)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from gpatlas._validate import as_points, positive

__all__ = ["ellipsoid_view", "fibonacci_sphere", "unit_rows", "voxel_downsample"]


def voxel_downsample(points, voxel_size: float) -> np.ndarray:
    """Replace the points in each cubic voxel of edge ``voxel_size`` by their centroid.

    Parameters
    ----------
    points : (n, 3) float
    voxel_size : float
        Voxel edge length, same unit as ``points``.

    Returns
    -------
    (m, 3) float, m <= n, in order of first occurrence of each voxel.
    """
    pts = as_points(points, "points")
    size = positive(voxel_size, "voxel_size")
    if pts.shape[0] == 0:
        return pts
    keys = np.floor(pts / size).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((first.shape[0], 3))
    np.add.at(sums, inverse, pts)
    counts = np.bincount(inverse, minlength=first.shape[0])[:, None]
    centroids = sums / counts
    return centroids[np.argsort(first)]


def unit_rows(v: np.ndarray, eps: float = 1e-300) -> tuple[np.ndarray, np.ndarray]:
    """Return (v / |v|, |v|) row-wise; rows with |v| < eps are returned unchanged."""
    norms = np.linalg.norm(v, axis=-1)
    safe = np.where(norms < eps, 1.0, norms)
    return v / safe[..., None], norms


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (golden-angle spiral)."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = np.pi * (1.0 + 5.0**0.5) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def ellipsoid_view(rng: np.random.Generator, n: int, axes=(0.12, 0.08, 0.06),
                   noise: float = 5e-4, max_offset: float = 0.0) -> np.ndarray:
    """A synthetic partial view: noisy points on the half of a randomly posed ellipsoid that
    faces a random viewpoint (for tests and benchmarks of the model and the planner).

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Number of points.
    axes : (3,) float
        Semi-axes (metres).
    noise : float
        Standard deviation of the isotropic Gaussian noise (metres).
    max_offset : float
        If > 0, the view is shifted by a uniform random vector in [-max_offset, max_offset]³.

    Returns
    -------
    (n, 3) float
    """
    axes = np.asarray(axes, dtype=float)
    d = unit_rows(rng.normal(size=(8 * n, 3)))[0]
    normals = unit_rows(d / axes)[0]
    view = unit_rows(rng.normal(size=(1, 3)))[0][0]
    visible = np.flatnonzero(normals @ view > 0.1)
    pick = rng.choice(visible, n, replace=False)
    rot = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    points = (d[pick] * axes + rng.normal(scale=noise, size=(n, 3))) @ rot.T
    if max_offset > 0:
        points += rng.uniform(-max_offset, max_offset, 3)
    return points
