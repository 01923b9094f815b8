"""Simulated tactile probes: the only part of gpatlas that sees the true mesh.

Two probes execute :class:`~gpatlas.actions.Poke` and
:class:`~gpatlas.actions.Slide` actions against a mesh and answer with an
:class:`~gpatlas.actions.Observation`:

:class:`RayProbe`
    An infinitely thin probe: a ray (the paper's ray-mesh intersection).
:class:`SphereProbe`
    A spherical tip of radius ``tip_radius`` (the robot's 2 cm hemispherical tip). The sweep of
    the sphere along the approach line is computed *exactly* against every triangle near the
    line (face interiors, edges and vertices), so the stopped sphere touches the mesh to float64
    rounding. A bundle of Embree rays from the sphere's leading hemisphere only bounds the
    search.

Poke geometry (both probes). The probe's *tip* — the ray origin, or the leading point of the
sphere (centre + r * direction) — starts ``approach_distance`` before ``target`` along
``-direction`` and moves along ``direction`` for at most ``approach_distance + max_travel``:

* contact: ``contacts`` = the touched surface point (plus optional isotropic Gaussian noise);
  free-space points are tip positions every ``free_space_spacing`` from the start, keeping only
  those at least one spacing before the stop; their clearance is the distance from each point to
  the tip's stop position along the line;
* no contact: status ``"no_contact"``, free-space points along the whole travel, clearance =
  distance to the end of the travel.
* started inside: for a watertight, consistently wound mesh, a ray whose first hit is a back face
  (``normal . direction > 0``) started inside the object; the sphere started inside/in contact
  when it already overlaps the mesh. The contact is still reported (where the ray first hits,
  or the closest mesh point for the sphere), with the message ``"started inside"`` and *no*
  free-space points (they would lie inside the object). On non-watertight meshes the back-face
  test is not made.

Slide: the path through the waypoints is resampled (every ``slide_spacing`` metres, or — the
paper's scheme — ``slide_paper_interpolation`` evenly spaced points between consecutive
waypoints), directions are interpolated linearly and renormalised, and a poke is made at every
sample. All contacts go into one observation; free space only comes from the first sample's
approach (the probe then stays on the surface). Samples without contact are skipped and counted
in the message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gpatlas._params import NON_NEGATIVE, POSITIVE, Boolean, Integer, Params, Real, maybe, param
from gpatlas.actions import Observation, Poke, Probe, Slide  # Probe: re-export
from gpatlas.geometry import fibonacci_sphere
from gpatlas.sim.raycast import RayCaster, as_caster

__all__ = ["Probe", "ProbeParams", "RayProbe", "SphereProbe", "tilted_normals"]

#: Rays in the bundle that bounds the sphere sweep (spread over the leading hemisphere).
_SPHERE_BUNDLE_RAYS = 64
#: Slack (metres) added to the ray-bundle bound of the exact sphere sweep (float64 rounding).
_SWEEP_SLACK = 1e-9


@dataclass(frozen=True)
class ProbeParams(Params):
    """Parameters of the simulated probes (metres).

    Parameters
    ----------
    approach_distance : float
        How far before the target (along ``-direction``) the probe tip starts.
    max_travel : float
        How far past the target the probe moves before giving up.
    free_space_spacing : float
        Spacing of the free-space points recorded along the approach.
    contact_noise_std : float
        Standard deviation of isotropic Gaussian noise added to each contact point.
    tip_radius : float
        Radius of the :class:`SphereProbe` tip.
    slide_spacing : float
        Maximum distance between consecutive pokes along a slide.
    slide_paper_interpolation : int or None
        If set, use this many evenly spaced points between consecutive waypoints instead of
        ``slide_spacing`` (the paper used 4).
    report_normals : bool
        Report contact normals (the hit face's normal for the ray, centre minus contact for the
        sphere, the measured force direction for the MuJoCo probe), as a force/torque sensor
        would.
    normal_noise_deg : float
        Noise of the reported normals of the ray and sphere probes: each is tilted by a
        Gaussian tangent offset of this standard deviation per tangent axis (degrees, small
        angles). The MuJoCo probe's normals are noisy by physics (friction) instead.
    """

    approach_distance: float = param(0.05, POSITIVE)
    max_travel: float = param(0.15, NON_NEGATIVE)
    free_space_spacing: float = param(0.01, POSITIVE)
    contact_noise_std: float = param(0.0, NON_NEGATIVE)
    tip_radius: float = param(0.02, POSITIVE)
    slide_spacing: float = param(0.005, POSITIVE)
    slide_paper_interpolation: int | None = param(None, maybe(Integer(low=0)))
    report_normals: bool = param(False, Boolean())
    normal_noise_deg: float = param(0.0, Real(0, 90))

    @classmethod
    def paper(cls, **overrides) -> ProbeParams:
        """The paper's simulation settings: 4 interpolated pokes between slide waypoints
        (every value spelled out, so that a change of the defaults never changes them)."""
        return cls(**{"approach_distance": 0.05, "max_travel": 0.15, "free_space_spacing": 0.01,
                      "contact_noise_std": 0.0, "tip_radius": 0.02, "slide_spacing": 0.005,
                      "slide_paper_interpolation": 4, "report_normals": False,
                      "normal_noise_deg": 0.0, **overrides})

    @property
    def travel(self) -> float:
        """Total tip travel of one poke: ``approach_distance + max_travel``."""
        return self.approach_distance + self.max_travel


# --- shared helpers ------------------------------------------------------------------------


def tilted_normals(normals, std_deg, rng):
    """Unit normals tilted by Gaussian noise: ``normalise(n + t)`` with ``t`` in the tangent
    plane of ``n``, ``std_deg`` (degrees, as radians) per tangent axis; unchanged when 0.

    Parameters
    ----------
    normals : (k, 3) float
        Unit normals.
    std_deg : float
    rng : numpy.random.Generator

    Returns
    -------
    (k, 3) float
    """
    if std_deg == 0 or normals.shape[0] == 0:
        return normals
    g = rng.normal(0.0, np.radians(std_deg), normals.shape)
    g -= np.einsum("ij,ij->i", g, normals)[:, None] * normals  # tangent part only
    tilted = normals + g
    return tilted / np.linalg.norm(tilted, axis=1, keepdims=True)


def _touch_message(inside: int, missed: int, samples: int, slide: bool) -> str:
    """The observation's message, the same for every probe: samples that started inside the
    object, and for a slide the samples that found no contact."""
    messages = []
    if inside:
        messages.append(f"started inside at {inside} sample(s)" if slide else "started inside")
    if slide:
        messages.append(f"{missed} of {samples} slide samples found no contact (skipped)")
    return "; ".join(messages)


def _free_space(start, direction, stop, spacing, exclude_last):
    """Tip positions every ``spacing`` from ``start`` and their distance to ``stop``.

    With ``exclude_last``, points closer than one spacing to the stop are dropped.
    """
    limit = stop - spacing if exclude_last else stop
    if limit < 0:
        return np.zeros((0, 3)), np.zeros(0)
    s = np.arange(int(np.floor(limit / spacing + 1e-9)) + 1) * spacing
    return start + s[:, None] * direction, stop - s


def _slide_samples(waypoints, directions, params: ProbeParams):
    """Resample the waypoint path; returns (points (m, 3), unit directions (m, 3))."""
    if waypoints.shape[0] == 1:
        return waypoints.copy(), directions.copy()
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    if params.slide_paper_interpolation is not None:
        counts = np.full(seg.shape[0], params.slide_paper_interpolation + 1)
    else:
        counts = np.maximum(1, np.ceil(seg / params.slide_spacing - 1e-9).astype(int))
    index = np.repeat(np.arange(seg.shape[0]), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    frac = (np.arange(index.shape[0]) - first[index]) / counts[index]
    points = waypoints[index] + frac[:, None] * (waypoints[index + 1] - waypoints[index])
    blend = (1 - frac)[:, None] * directions[index] + frac[:, None] * directions[index + 1]
    norm = np.linalg.norm(blend, axis=1)
    degenerate = norm < 1e-9  # opposite directions: keep the segment's start direction
    blend = np.where(degenerate[:, None], directions[index], blend)
    blend /= np.where(degenerate, 1.0, norm)[:, None]
    return (np.vstack([points, waypoints[-1:]]), np.vstack([blend, directions[-1:]]))


class _BaseProbe:
    name = "base"

    def __init__(self, mesh, params: ProbeParams | None = None,
                 rng: np.random.Generator | None = None):
        if not isinstance(mesh, (trimesh.Trimesh, RayCaster)):
            raise ValueError(
                f"a probe needs a trimesh.Trimesh or RayCaster, got {type(mesh).__name__}")
        self.mesh = mesh
        self.params = ProbeParams() if params is None else params
        if not isinstance(self.params, ProbeParams):
            raise ValueError(f"params must be a ProbeParams, got {type(params).__name__}")
        noisy = [f"ProbeParams.{n} > 0" for n in ("contact_noise_std", "normal_noise_deg")
                 if getattr(self.params, n) > 0]
        if noisy and not isinstance(rng, np.random.Generator):
            raise ValueError(f"{' and '.join(noisy)} needs rng=numpy.random.Generator, "
                             f"got {rng!r}")
        self.rng = rng

    # fitted state, built on first use
    @property
    def caster_(self) -> RayCaster:
        if not hasattr(self, "_caster"):
            self._caster = as_caster(self.mesh)
            m = self._caster.mesh
            self._oriented = bool(m.is_watertight and m.is_winding_consistent)
        return self._caster

    def execute(self, action: Poke | Slide) -> Observation:
        """Execute a :class:`Poke` or :class:`Slide` and return what was felt."""
        if isinstance(action, Poke):
            return self._poke(action)
        if isinstance(action, Slide):
            return self._slide(action)
        raise ValueError(f"{type(self).__name__} cannot execute {type(action).__name__}; "
                         "expected Poke or Slide")

    # Subclasses implement _sweep(starts, directions) -> dict of arrays for m tip lines:
    #   stop (m,) tip travel at contact (inf: none), contact (m, 3), normal (m, 3),
    #   inside (m,) bool.

    def _noisy(self, contacts):
        std = self.params.contact_noise_std
        if std > 0 and contacts.shape[0]:
            return contacts + self.rng.normal(0.0, std, contacts.shape)
        return contacts

    def _observation_from_lines(self, starts, directions, sweep, slide: bool) -> Observation:
        p = self.params
        hit = np.isfinite(sweep["stop"])
        contacts = self._noisy(sweep["contact"][hit])
        normals = tilted_normals(sweep["normal"][hit], p.normal_noise_deg, self.rng) \
            if p.report_normals else None
        # free space from the first line only
        if sweep["inside"][0]:
            free, clearance = np.zeros((0, 3)), np.zeros(0)
        elif hit[0]:
            free, clearance = _free_space(starts[0], directions[0], sweep["stop"][0],
                                          p.free_space_spacing, exclude_last=True)
        else:
            free, clearance = _free_space(starts[0], directions[0], p.travel,
                                          p.free_space_spacing, exclude_last=False)
        return Observation(contacts=contacts, free_space=free, free_space_clearance=clearance,
                           contact_normals=normals,
                           status="contact" if np.any(hit) else "no_contact",
                           message=_touch_message(int(np.sum(sweep["inside"] & hit)),
                                                  int(np.sum(~hit)), hit.shape[0], slide))

    def _poke(self, action: Poke) -> Observation:
        d = action.direction[None, :]
        start = action.target[None, :] - self.params.approach_distance * d
        return self._observation_from_lines(start, d, self._sweep(start, d), slide=False)

    def _slide(self, action: Slide) -> Observation:
        points, dirs = _slide_samples(action.waypoints, action.directions, self.params)
        starts = points - self.params.approach_distance * dirs
        return self._observation_from_lines(starts, dirs, self._sweep(starts, dirs), slide=True)


class RayProbe(_BaseProbe):
    """A ray probe: contact is the first intersection of the approach line with the mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh or RayCaster
        The true object (any mesh; watertightness is only used for the "started inside" test).
    params : ProbeParams
    rng : numpy.random.Generator, optional
        Required when ``params.contact_noise_std > 0``.
    """

    name = "ray"

    def _sweep(self, starts, directions):
        caster = self.caster_
        t, points, face = caster.first_hits(starts, directions, max_distance=self.params.travel)
        hit = face >= 0
        normals = np.zeros_like(points)
        normals[hit] = caster.face_normals[face[hit]]
        facing = np.einsum("ij,ij->i", normals, directions)
        inside = hit & (facing > 0) if self._oriented else np.zeros_like(hit)
        if not self._oriented:  # orientation unknown: report the normal facing the probe
            normals[hit & (facing > 0)] *= -1
        return {"stop": t, "contact": points, "normal": normals, "inside": inside}


class SphereProbe(_BaseProbe):
    """A spherical tip of radius ``params.tip_radius`` swept along the approach line.

    The sphere's leading point (centre + r * direction) plays the role of the ray probe's tip:
    it starts ``approach_distance`` before the target. The stop position is exact: the earliest
    time the swept sphere touches any triangle (face interior, edge or vertex), computed in
    float64 for the triangles near the line.

    Parameters
    ----------
    mesh : trimesh.Trimesh or RayCaster
    params : ProbeParams
    rng : numpy.random.Generator, optional
        Required when ``params.contact_noise_std > 0``.
    """

    name = "sphere"

    def _prepare(self):
        if not hasattr(self, "_centroids"):
            mesh = self.caster_.mesh
            tri = mesh.triangles
            self._triangles = tri
            self._centroids = tri.mean(axis=1)
            self._bound = np.linalg.norm(tri - self._centroids[:, None], axis=2).max(axis=1)
            bundle = fibonacci_sphere(2 * _SPHERE_BUNDLE_RAYS)
            self._bundle = bundle[bundle[:, 2] > 0]  # leading hemisphere in local frame (+z)

    def stop_centres(self, action: Poke) -> np.ndarray:
        """Centre of the sphere when it stops (NaN if no contact), for inspection and tests."""
        d = action.direction[None, :]
        start = action.target[None, :] - self.params.approach_distance * d
        sweep = self._sweep(start, d)
        return (start - self.params.tip_radius * d + sweep["stop"][:, None] * d)[0]

    def _sweep(self, starts, directions):
        self._prepare()
        r = self.params.tip_radius
        m = starts.shape[0]
        centres = starts - r * directions
        s_up, s_hit, started_inside = self._ray_bounds(centres, directions)
        out = {"stop": np.full(m, np.inf), "contact": np.full((m, 3), np.nan),
               "normal": np.full((m, 3), np.nan), "inside": started_inside}
        for i in range(m):  # one vectorised exact sweep per approach line
            bound = min(s_up[i], self.params.travel)
            s, contact, overlap = self._sweep_one(centres[i], directions[i], bound)
            if not np.isfinite(s) and np.isfinite(s_hit[i, 0]):
                # rounding put the exact touch a hair past the bundle's bound: use the bundle
                s, contact = s_up[i], s_hit[i]
            if np.isfinite(s):
                centre = centres[i] + s * directions[i]
                out["stop"][i] = s
                out["contact"][i] = contact
                gap = np.linalg.norm(centre - contact)
                out["normal"][i] = (centre - contact) / gap if gap > 0 else -directions[i]
                out["inside"][i] |= overlap
        return out

    def _ray_bounds(self, centres, directions):
        """Embree rays for all lines at once.

        Returns
        -------
        s_up : (m,) float
            The sphere stops no later than this: a bundle of rays parallel to the direction
            from points of its leading hemisphere (each ray's hit is when that point of the
            sphere would touch); ``inf`` when no ray hits within ``travel``.
        s_hit : (m, 3) float
            The hit point of the ray that gives ``s_up`` (NaN if no ray hit within travel).
        inside : (m,) bool
            For an oriented watertight mesh, whether the centre starts inside the object (its
            ray's first hit is a back face).
        """
        r, travel = self.params.tip_radius, self.params.travel
        m, k = centres.shape[0], self._bundle.shape[0] + 1
        helper = np.where((np.abs(directions[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0],
                          [0.0, 1.0, 0.0])
        x = np.cross(helper, directions)
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        y = np.cross(directions, x)
        local = np.vstack([[0.0, 0.0, 1.0], self._bundle])  # (k, 3), pole first
        offsets = (local[None, :, 0:1] * x[:, None] + local[None, :, 1:2] * y[:, None]
                   + local[None, :, 2:3] * directions[:, None])  # (m, k, 3)
        origins = np.concatenate([(centres[:, None] + r * offsets).reshape(-1, 3), centres])
        dirs = np.concatenate([np.repeat(directions, k, axis=0), directions])
        t, points, face = self.caster_.first_hits(origins, dirs)
        bundle_t = np.where(t[: m * k] <= travel, t[: m * k], np.inf).reshape(m, k)
        first = np.argmin(bundle_t, axis=1)
        s_up = bundle_t[np.arange(m), first]
        s_hit = points[: m * k].reshape(m, k, 3)[np.arange(m), first]
        s_hit[~np.isfinite(s_up)] = np.nan
        inside = np.zeros(m, dtype=bool)
        if self._oriented:
            cf = face[m * k:]
            hit = cf >= 0
            inside[hit] = np.einsum("ij,ij->i", self.caster_.face_normals[cf[hit]],
                                    directions[hit]) > 0
        return s_up, s_hit, inside

    def _sweep_one(self, c0, d, s_up):
        """Earliest s in [0, s_up] where the sphere at c0 + s d touches the mesh.

        Returns ``(s, contact point, started overlapping)``; ``s = inf`` if no contact.
        """
        r = self.params.tip_radius
        g = self._centroids - c0
        along = np.clip(g @ d, 0.0, s_up + _SWEEP_SLACK)
        dist = np.linalg.norm(g - along[:, None] * d, axis=1)
        cand = np.flatnonzero(dist <= r + self._bound + 1e-9)
        if cand.size == 0:
            return np.inf, None, False
        tri = self._triangles[cand]
        # already overlapping at the start?
        closest = trimesh.triangles.closest_point(tri, np.broadcast_to(c0, (cand.size, 3)))
        gap = np.linalg.norm(closest - c0, axis=1)
        j = int(np.argmin(gap))
        if gap[j] < r - 1e-9:
            return 0.0, closest[j], True
        s_best, contact = _sphere_sweep_triangles(c0, d, r, tri, s_up + _SWEEP_SLACK)
        return s_best, contact, False


def _sphere_sweep_triangles(c0, d, r, tri, s_max):
    """Exact earliest touch of a sphere (radius r, centre c0 + s d, s in [0, s_max]).

    Tests every triangle's interior (plane at distance r, contact point inside the triangle),
    its edges (line at distance r, closest point inside the edge) and vertices (distance r).

    Returns
    -------
    s : float
        ``inf`` if nothing is touched.
    contact : (3,) float or None
    """
    best_s, best_p = np.inf, None

    # face interiors
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    area2 = np.linalg.norm(n, axis=1)
    ok = area2 > 1e-30
    n = n[ok] / area2[ok, None]
    a_, b_, c_ = a[ok], b[ok], c[ok]
    dist0 = np.einsum("ij,ij->i", c0 - a_, n)
    dn = n @ d
    side = np.where(dist0 >= 0, 1.0, -1.0)
    approaching = side * dn < -1e-15
    safe = np.where(approaching, dn, 1.0)
    s = (side * r - dist0) / safe
    q = c0 + s[:, None] * d - (side * r)[:, None] * n
    inside = approaching & (s >= 0) & (s <= s_max) & _in_triangle(q, a_, b_, c_, n)
    if np.any(inside):
        k = np.flatnonzero(inside)[np.argmin(s[inside])]
        best_s, best_p = s[k], q[k]

    # edges
    p0 = np.concatenate([a, b, c])
    e = np.concatenate([b - a, c - b, a - c])
    ee = np.einsum("ij,ij->i", e, e)
    ok = ee > 1e-30
    p0, e, ee = p0[ok], e[ok], ee[ok]
    m = c0 - p0
    m_perp = m - (np.einsum("ij,ij->i", m, e) / ee)[:, None] * e
    d_perp = d - (e @ d / ee)[:, None] * e
    qa = np.einsum("ij,ij->i", d_perp, d_perp)
    qb = 2 * np.einsum("ij,ij->i", m_perp, d_perp)
    qc = np.einsum("ij,ij->i", m_perp, m_perp) - r * r
    disc = qb * qb - 4 * qa * qc
    valid = (qa > 1e-15) & (disc >= 0) & (qc > 0)
    s = (-qb - np.sqrt(np.where(valid, disc, 0.0))) / (2 * np.where(valid, qa, 1.0))
    u = np.einsum("ij,ij->i", c0 + s[:, None] * d - p0, e) / ee
    valid &= (s >= 0) & (s <= s_max) & (u >= 0) & (u <= 1)
    if np.any(valid):
        k = np.flatnonzero(valid)[np.argmin(s[valid])]
        if s[k] < best_s:
            best_s, best_p = s[k], p0[k] + u[k] * e[k]

    # vertices
    v = tri.reshape(-1, 3)
    m = c0 - v
    md = m @ d
    qc = np.einsum("ij,ij->i", m, m) - r * r
    disc = md * md - qc
    valid = (disc >= 0) & (qc > 0)
    s = -md - np.sqrt(np.where(valid, disc, 0.0))
    valid &= (s >= 0) & (s <= s_max)
    if np.any(valid):
        k = np.flatnonzero(valid)[np.argmin(s[valid])]
        if s[k] < best_s:
            best_s, best_p = s[k], v[k].copy()
    return best_s, best_p


def _in_triangle(q, a, b, c, n):
    """Row-wise: is the point q (in the triangle's plane) inside triangle abc (normal n)?"""
    c1 = np.einsum("ij,ij->i", np.cross(b - a, q - a), n)
    c2 = np.einsum("ij,ij->i", np.cross(c - b, q - b), n)
    c3 = np.einsum("ij,ij->i", np.cross(a - c, q - c), n)
    return (c1 >= 0) & (c2 >= 0) & (c3 >= 0)
