"""The analytic sphere of the explore tests: its partial view and the ray's entry point, shared
by their probes (which differ in what they report: free space, slides, normals)."""

from __future__ import annotations

import numpy as np

from gpatlas.geometry import fibonacci_sphere


def sphere_cap(n: int, z_min: float, centre, radius: float) -> np.ndarray:
    """The points with z > ``z_min`` (unit sphere) of ``n`` spiral directions, on the sphere."""
    d = fibonacci_sphere(n)
    return np.asarray(centre) + radius * d[d[:, 2] > z_min]


def ray_entry(start, direction, centre, radius: float) -> float:
    """How far along the unit ``direction`` from ``start`` the ray enters the sphere (inf when
    it misses)."""
    oc = start - centre
    b = oc @ direction
    disc = b * b - (oc @ oc - radius**2)
    return -b - np.sqrt(disc) if disc >= 0 else np.inf
