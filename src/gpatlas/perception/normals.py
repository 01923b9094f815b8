"""Surface normals of a camera cloud: the local plane of each point's neighbours, turned
towards the camera that saw it.

A depth camera sees a surface from its own side, so the outward normal of every point it
returns faces the camera: with the camera's position known (a robot knows it), the sign of
each normal is fixed without guessing. :func:`estimate_normals_reference` is the slow,
obviously-correct twin of :func:`estimate_normals`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from gpatlas._validate import as_points

__all__ = ["estimate_normals", "estimate_normals_reference"]


def _check(points, viewpoint, neighbours: int) -> tuple[np.ndarray, np.ndarray]:
    pts = as_points(points, "points", min_points=3)
    eye = as_points(viewpoint, "viewpoint", allow_empty=False)
    if eye.shape[0] != 1:
        raise ValueError(f"viewpoint must be one point (3,), got shape {np.shape(viewpoint)}")
    if isinstance(neighbours, bool) or int(neighbours) != neighbours or neighbours < 3:
        raise ValueError(f"neighbours must be an integer >= 3, got {neighbours!r}")
    return pts, eye[0]


def estimate_normals(points, viewpoint, neighbours: int = 12) -> np.ndarray:
    """Unit normals of a cloud seen from ``viewpoint``.

    Parameters
    ----------
    points : (n, 3) float, metres
        The cloud (n >= 3).
    viewpoint : (3,) float, metres
        The camera's position, in the cloud's frame.
    neighbours : int
        Points (itself included) whose covariance gives each point's plane.

    Returns
    -------
    (n, 3) float
        The eigenvector of the smallest eigenvalue of each neighbourhood's covariance,
        signed to face the viewpoint.
    """
    pts, eye = _check(points, viewpoint, neighbours)
    k = min(int(neighbours), len(pts))
    _, idx = cKDTree(pts).query(pts, k=k)
    nb = pts[idx]  # (n, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    normals = vectors[:, :, 0]  # eigh sorts the eigenvalues in ascending order
    flip = np.einsum("ij,ij->i", normals, eye - pts) < 0
    normals[flip] *= -1.0
    return normals


def estimate_normals_reference(points, viewpoint, neighbours: int = 12) -> np.ndarray:
    """Slow twin of :func:`estimate_normals`: neighbours by sorting all distances, one SVD
    per point."""
    pts, eye = _check(points, viewpoint, neighbours)
    k = min(int(neighbours), len(pts))
    out = np.empty_like(pts)
    for i, p in enumerate(pts):
        nb = pts[np.argsort(np.linalg.norm(pts - p, axis=1), kind="stable")[:k]]
        _, _, vt = np.linalg.svd(nb - nb.mean(axis=0))
        n = vt[-1]
        out[i] = n if n @ (eye - p) >= 0 else -n
    return out
