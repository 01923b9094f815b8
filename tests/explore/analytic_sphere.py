"""The analytic sphere of the explore tests: its partial view, the ray's entry point, and a
poke probe (the free-space and sliding probe of test_session builds on ``ray_entry``)."""

from __future__ import annotations

import numpy as np

from gpatlas.actions import Observation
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


class SpherePoke:
    """Analytic ray-sphere poke from 5 cm before its target; with ``normals`` it also reports
    the exact outward normal at the contact."""

    name = "analytic"

    def __init__(self, centre, radius: float, normals: bool = False):
        self.centre, self.radius, self.normals = np.asarray(centre), radius, normals

    def execute(self, action):
        start = action.target - 0.05 * action.direction
        t = ray_entry(start, action.direction, self.centre, self.radius)
        if not np.isfinite(t):
            return Observation(status="no_contact")
        hit = (start + t * action.direction)[None]
        if not self.normals:
            return Observation(contacts=hit)
        return Observation(contacts=hit, contact_normals=(hit - self.centre) / self.radius)
