"""First-hit ray casting against a triangle mesh (Embree through trimesh, when available).

Ray casting is the only way the simulator "sees" a mesh: the depth camera and the probes call
:meth:`RayCaster.first_hits` with all their rays at once.

Backends
--------
``"embree"``
    :class:`trimesh.ray.ray_pyembree.RayMeshIntersector` (needs the ``embreex`` package).
    Embree returns the closest hit of every ray (``rtcIntersect``); 100k rays against a
    ~100k-face mesh take a few hundredths of a second.
``"triangle"``
    trimesh's pure-numpy :class:`trimesh.ray.ray_triangle.RayMeshIntersector`, used (with a
    one-time warning) when ``embreex`` is missing. It is roughly 10^4 times slower, so rays are
    sent in chunks to bound memory.

Only the hit *triangle* is taken from the backend; the hit distance is recomputed in float64 as
the intersection of the ray with that triangle's plane, so points are accurate to float64
rounding rather than Embree's float32.
"""

from __future__ import annotations

import warnings

import numpy as np
import trimesh

from gpatlas._validate import as_points

__all__ = ["RayCaster", "as_caster"]

_WARNED_NO_EMBREE = False

#: Rays per call of the slow fallback backend (bounds its memory use).
_FALLBACK_CHUNK = 512

#: Below this |cos| between ray and face normal, the plane intersection is ill-conditioned and
#: the hit distance is taken from the projection of the face centroid on the ray instead.
_GRAZING_COS = 1e-9


def _make_intersector(mesh: trimesh.Trimesh):
    """Return ``(intersector, backend_name)``; warn once if Embree is unavailable."""
    global _WARNED_NO_EMBREE
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector  # needs embreex
    except ImportError:  # pragma: no cover - embreex is installed in the reference environment
        if not _WARNED_NO_EMBREE:
            warnings.warn(
                "embreex is not installed: falling back to trimesh's pure-numpy ray "
                "intersector, which is about 10^4 times slower (pip install embreex)",
                stacklevel=3,
            )
            _WARNED_NO_EMBREE = True
        from trimesh.ray.ray_triangle import RayMeshIntersector as Slow

        return Slow(mesh), "triangle"
    return RayMeshIntersector(mesh), "embree"


class RayCaster:
    """Vectorised first-hit ray casting against one triangle mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh to cast against (any mesh: watertightness is not required). It is held by
        reference; do not modify it while the caster is in use.

    Attributes
    ----------
    mesh : trimesh.Trimesh
    backend : str
        ``"embree"`` or ``"triangle"`` (the slow fallback).
    """

    def __init__(self, mesh: trimesh.Trimesh):
        if not isinstance(mesh, trimesh.Trimesh):
            raise ValueError(f"RayCaster needs a trimesh.Trimesh, got {type(mesh).__name__}")
        if len(mesh.faces) == 0:
            raise ValueError("RayCaster needs a mesh with at least one face, got an empty mesh")
        self.mesh = mesh
        self._intersector, self.backend = _make_intersector(mesh)

    @property
    def face_normals(self) -> np.ndarray:
        """(f, 3) float: unit face normals of :attr:`mesh` (zero for degenerate faces)."""
        return self.mesh.face_normals

    def first_hits(self, origins, directions, max_distance: float = np.inf):
        """Cast every ray once and return its first hit.

        Parameters
        ----------
        origins : (n, 3) float
            Ray origins.
        directions : (n, 3) float
            Ray directions (normalised here; zero vectors are rejected).
        max_distance : float
            Hits farther than this (along the unit direction) count as misses.

        Returns
        -------
        t : (n,) float
            Distance from the origin to the first hit along the unit direction, ``inf`` for a
            miss. Always ``>= 0``.
        points : (n, 3) float
            Hit points, NaN rows for misses.
        face_index : (n,) int
            Index of the hit face in ``mesh.faces``, ``-1`` for misses.
        """
        o = as_points(origins, "origins")
        d = as_points(directions, "directions")
        if o.shape != d.shape:
            raise ValueError(f"origins {o.shape} and directions {d.shape} must have the same shape")
        max_distance = float(max_distance)
        if not max_distance > 0:  # also rejects NaN
            raise ValueError(f"max_distance must be > 0, got {max_distance!r}")
        norms = np.linalg.norm(d, axis=1)
        if np.any(norms < 1e-12):
            raise ValueError(
                f"directions contains {int(np.sum(norms < 1e-12))} zero-length vector(s)")
        d = d / norms[:, None]
        n = o.shape[0]
        t = np.full(n, np.inf)
        points = np.full((n, 3), np.nan)
        face = np.full(n, -1, dtype=np.int64)
        if n == 0:
            return t, points, face

        face[:] = self._first_faces(o, d)
        hit = np.flatnonzero(face >= 0)
        if hit.size:
            th = self._plane_distance(o[hit], d[hit], face[hit])
            keep = th <= max_distance
            hit, th = hit[keep], th[keep]
            face[np.setdiff1d(np.flatnonzero(face >= 0), hit)] = -1
            t[hit] = th
            points[hit] = o[hit] + th[:, None] * d[hit]
        return t, points, face

    # -- internals -------------------------------------------------------------------------

    def _first_faces(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        if self.backend == "embree":
            return np.asarray(self._intersector.intersects_first(o, d), dtype=np.int64)
        out = np.full(o.shape[0], -1, dtype=np.int64)
        for start in range(0, o.shape[0], _FALLBACK_CHUNK):
            sl = slice(start, start + _FALLBACK_CHUNK)
            out[sl] = self._intersector.intersects_first(o[sl], d[sl])
        return out

    def _plane_distance(self, o: np.ndarray, d: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """Float64 distance along each ray to the plane of its hit face (clamped at 0)."""
        tri = self.mesh.triangles[faces]
        normal = self.mesh.face_normals[faces]
        denom = np.einsum("ij,ij->i", d, normal)
        num = np.einsum("ij,ij->i", tri[:, 0] - o, normal)
        grazing = np.abs(denom) < _GRAZING_COS
        safe = np.where(grazing, 1.0, denom)
        t = np.where(grazing, np.einsum("ij,ij->i", tri.mean(axis=1) - o, d), num / safe)
        return np.maximum(t, 0.0)


def as_caster(mesh_or_caster) -> RayCaster:
    """Return ``mesh_or_caster`` if it is a :class:`RayCaster`, else wrap the mesh in one."""
    if isinstance(mesh_or_caster, RayCaster):
        return mesh_or_caster
    return RayCaster(mesh_or_caster)
