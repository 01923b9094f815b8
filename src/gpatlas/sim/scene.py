"""A simulated in-hand scene: the object held by a gripper above a table, seen by a camera.

:func:`make_in_hand_scene` places a simple parallel gripper (a palm and two fingers, as
:class:`~gpatlas.geometry.OrientedBox` es) around the object, a table below it and a
little clutter on the table, and joins everything into one triangle mesh whose faces carry a
part label (:data:`PART_NAMES`). :meth:`InHandScene.capture` renders it with the simulated
depth camera: the scene cloud and the ground-truth part of every point, the input of the
segmentation (paper Algorithm 1).

Frames and units: everything is in metres in the frame of the object mesh as given (the
ground truth the probes and metrics use is never moved). The grasp is horizontal: the grasp
axis ``a`` (fingers on ``+a`` and ``-a``) has azimuth ``SceneParams.grasp_azimuth_deg``; the
hand comes from ``-b`` with ``b = (sin φ, -cos φ, 0)`` (the palm is on the ``-b`` side, the
camera looks from around ``+b``). Each finger's inner face sits ``finger_penetration`` inside
the object's outermost surface (along ``a``) within the finger's footprint, found by casting
a grid of rays, so the fingers touch the object from two sides and hide part of it.

The hand and the table obstruct the probes: :mod:`gpatlas.sim.obstruction` (the geometry)
and :mod:`gpatlas.sim.obstructed` (:class:`~gpatlas.sim.obstructed.ObstructedProbe`).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import numpy as np
import trimesh

from gpatlas._params import (
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    Integer,
    Ordered,
    Params,
    Real,
    param,
)
from gpatlas.geometry import OrientedBox
from gpatlas.sim.camera import CameraParams, DepthCamera
from gpatlas.sim.raycast import RayCaster

__all__ = [
    "PART_CLUTTER",
    "PART_GRIPPER",
    "PART_NAMES",
    "PART_OBJECT",
    "PART_TABLE",
    "InHandScene",
    "SceneParams",
    "make_in_hand_scene",
]

PART_OBJECT, PART_GRIPPER, PART_TABLE, PART_CLUTTER = 0, 1, 2, 3
#: Name of each part label (index = label).
PART_NAMES = ("object", "gripper", "table", "clutter")
#: Rays start this far outside the object's bounding box when measuring the grasp.
_RAY_OFFSET = 1.0
#: Icosphere subdivisions of spherical clutter.
_SPHERE_SUBDIVISIONS = 2


@dataclass(frozen=True)
class SceneParams(Params):
    """Parameters of the simulated in-hand scene (metres, degrees).

    Parameters
    ----------
    grasp_azimuth_deg : float
        Azimuth of the grasp axis ``a`` (the fingers are on ``±a``); the palm is on the
        ``-b`` side, ``b = (sin φ, -cos φ, 0)``. The default (90°) grasps along ``y`` with the
        palm on ``-x``.
    grasp_height_fraction : float
        Height of the grasp within the object's vertical extent, in [0, 1].
    finger_length : float
        Finger extent along ``b``, from the palm's front face towards the camera side.
    finger_thickness : float
        Finger extent along the grasp axis ``a``.
    finger_width : float
        Finger extent along ``z``.
    finger_penetration : float
        How far each finger's inner face lies inside the object's outermost surface.
    palm_thickness : float
        Palm extent along ``b``.
    palm_height : float
        Palm extent along ``z``.
    palm_gap : float
        Gap between the palm's front face and the object.
    grasp_rays : int
        Rays per side of the grid used to find the object's surface under a finger or the palm.
    table_gap : float
        The table plane is this far below the object's lowest point (the object is held).
    table_half_extent : float
        Half the edge of the square table, centred under the object.
    table_thickness : float
        Thickness of the table slab.
    n_clutter : int
        Number of clutter objects (boxes and spheres) on the table.
    clutter_size_min, clutter_size_max : float
        Range of clutter edge lengths / diameters.
    clutter_gap : float
        Horizontal gap between the clutter and the workspace ball around the object.
    clutter_azimuth_spread_deg : float
        Clutter lies behind the object as seen from the camera, its azimuth (about the object)
        within ± this of the camera's horizontal viewing direction, so that it is in view.
    workspace_margin : float
        The workspace ball (object bounding-box centre) has radius = farthest object vertex
        + this margin: clutter is placed outside it.
    camera_distance : float
        Eye distance from the object's bounding-box centre.
    camera_elevation_deg : float
        Elevation of the eye above the horizontal.
    camera_azimuth_spread_deg : float
        The eye's azimuth is uniform within ± this of the ``+b`` direction (facing the palm
        from the front).
    image_width, image_height : int
        Camera resolution (one ray per pixel).
    fov_deg : float
        Horizontal field of view.
    depth_noise_std : float
        Standard deviation of the depth noise along each ray.
    depth_noise_correlated_std, depth_noise_correlation_px : float
        The camera's spatially correlated depth error (see
        :class:`~gpatlas.sim.camera.CameraParams`; 0: none).
    flying_pixel_fraction, flying_pixel_spread_m, flying_pixel_jump_m : float
        The camera's flying pixels at depth edges (see
        :class:`~gpatlas.sim.camera.CameraParams`; fraction 0: none).
    """

    grasp_azimuth_deg: float = param(90.0, Real())
    grasp_height_fraction: float = param(0.5, FRACTION)
    finger_length: float = param(0.08, POSITIVE)
    finger_thickness: float = param(0.03, POSITIVE)
    finger_width: float = param(0.03, POSITIVE)
    finger_penetration: float = param(0.002, NON_NEGATIVE)
    palm_thickness: float = param(0.05, POSITIVE)
    palm_height: float = param(0.06, POSITIVE)
    palm_gap: float = param(0.01, NON_NEGATIVE)
    grasp_rays: int = param(16, Integer(low=2))
    table_gap: float = param(0.07, POSITIVE)
    table_half_extent: float = param(0.4, POSITIVE)
    table_thickness: float = param(0.02, POSITIVE)
    n_clutter: int = param(3, Integer(low=0))
    clutter_size_min: float = param(0.02, POSITIVE)
    clutter_size_max: float = param(0.05, POSITIVE)
    clutter_gap: float = param(0.02, NON_NEGATIVE)
    clutter_azimuth_spread_deg: float = param(40.0, Real())
    workspace_margin: float = param(0.02, NON_NEGATIVE)
    camera_distance: float = param(0.6, POSITIVE)
    camera_elevation_deg: float = param(35.0, Real(-90, 90, closed="neither"))
    camera_azimuth_spread_deg: float = param(60.0, Real())
    image_width: int = param(160, Integer(low=1))
    image_height: int = param(120, Integer(low=1))
    fov_deg: float = param(40.0, Real(0, 180, closed="neither"))
    depth_noise_std: float = param(0.001, NON_NEGATIVE)
    depth_noise_correlated_std: float = param(0.0, NON_NEGATIVE)
    depth_noise_correlation_px: float = param(8.0, POSITIVE)
    flying_pixel_fraction: float = param(0.0, FRACTION)
    flying_pixel_spread_m: float = param(0.05, POSITIVE)
    flying_pixel_jump_m: float = param(0.01, POSITIVE)

    _relations = (Ordered("finger_penetration", "finger_thickness", strict=True),
                  Ordered("clutter_size_min", "clutter_size_max"))

    def camera_params(self) -> CameraParams:
        """The :class:`~gpatlas.sim.camera.CameraParams` of the scene camera."""
        return CameraParams(width=self.image_width, height=self.image_height,
                            fov_deg=self.fov_deg, depth_noise_std=self.depth_noise_std,
                            depth_noise_correlated_std=self.depth_noise_correlated_std,
                            depth_noise_correlation_px=self.depth_noise_correlation_px,
                            flying_pixel_fraction=self.flying_pixel_fraction,
                            flying_pixel_spread_m=self.flying_pixel_spread_m,
                            flying_pixel_jump_m=self.flying_pixel_jump_m,
                            distance=self.camera_distance)


@dataclass(frozen=True, eq=False)
class InHandScene:
    """An object held by a gripper above a table with clutter (see :func:`make_in_hand_scene`).

    Attributes
    ----------
    object_mesh : trimesh.Trimesh
        The held object (ground truth), unchanged from the input.
    gripper_boxes : tuple of OrientedBox
        Palm first, then the ``+a`` and ``-a`` fingers: the robot geometry the robot knows
        from its state (exactly the rendered gripper).
    table_z : float
        Height of the table's top plane.
    scene_mesh : trimesh.Trimesh
        Object, gripper, table and clutter in one mesh (parts in that order).
    face_labels : (f,) int
        Part label (:data:`PART_NAMES` index) of every face of ``scene_mesh``.
    workspace_center : (3,) float
        The object's bounding-box centre (where the hand holds it).
    workspace_radius : float
        Radius of a ball around ``workspace_center`` holding the whole object; the clutter is
        outside it (pass both to ``SegmentParams`` as the workspace).
    eye, target : (3,) float
        The camera viewpoint drawn for this scene.
    params : SceneParams
    """

    object_mesh: trimesh.Trimesh
    gripper_boxes: tuple[OrientedBox, ...]
    table_z: float
    scene_mesh: trimesh.Trimesh
    face_labels: np.ndarray
    workspace_center: np.ndarray
    workspace_radius: float
    eye: np.ndarray
    target: np.ndarray
    params: SceneParams

    @functools.cached_property
    def caster_(self) -> RayCaster:
        """Ray caster of :attr:`scene_mesh` (built on first use)."""
        return RayCaster(self.scene_mesh)

    def capture(self, rng: np.random.Generator, eye=None, target=None):
        """Render the scene with the depth camera (no downsampling).

        Parameters
        ----------
        rng : numpy.random.Generator
            Draws the depth noise.
        eye, target : (3,) float, optional
            Override the scene's viewpoint.

        Returns
        -------
        points : (n, 3) float
            The scene cloud, metres.
        labels : (n,) int
            Ground-truth part of every point (``labels == PART_OBJECT``: the object's points).
        """
        eye = self.eye if eye is None else eye
        target = self.target if target is None else target
        points, face = DepthCamera(self.params.camera_params()).raycast(
            self.caster_, eye, target, rng)
        return points, self.face_labels[face]

    def boxes_dict(self) -> dict:
        """The gripper boxes as JSON-ready ``{"boxes": [...]}`` (the ``--boxes`` file format)."""
        return {"boxes": [b.to_dict() for b in self.gripper_boxes]}


# ----------------------------------------------------------------------------- construction


def _grasp_frame(azimuth_deg: float):
    phi = np.radians(azimuth_deg)
    a = np.array([np.cos(phi), np.sin(phi), 0.0])
    b = np.array([np.sin(phi), -np.cos(phi), 0.0])
    return a, b, np.column_stack([b, a, [0.0, 0.0, 1.0]])  # box axes (b, a, z), det +1


def _extreme_along(caster: RayCaster, direction, u_axis, u_range, z_range, n, start):
    """Smallest coordinate along ``direction`` of the mesh inside a footprint.

    Rays along ``direction`` from the plane ``start`` (a coordinate along ``direction``,
    outside the mesh) over an n×n grid of (u, z) in the footprint; their first hits are the
    mesh's first surface along ``direction``. Also uses the vertices inside the footprint.
    Returns NaN when nothing of the mesh is in the footprint.
    """
    u = np.linspace(*u_range, n)
    z = np.linspace(*z_range, n)
    uu, zz = (g.ravel() for g in np.meshgrid(u, z))
    origins = (start * direction + uu[:, None] * u_axis + zz[:, None] * np.array([0, 0, 1.0]))
    t, _, face = caster.first_hits(origins, np.broadcast_to(direction, origins.shape))
    best = np.min(start + t[face >= 0]) if np.any(face >= 0) else np.inf
    v = caster.mesh.vertices
    vu, vz = v @ u_axis, v[:, 2]
    inside = (vu >= u_range[0]) & (vu <= u_range[1]) & (vz >= z_range[0]) & (vz <= z_range[1])
    if np.any(inside):
        best = min(best, float(np.min(v[inside] @ direction)))
    return best if np.isfinite(best) else np.nan


def _box(frame, b_range, a_range, z_range) -> OrientedBox:
    lo = np.array([b_range[0], a_range[0], z_range[0]])
    hi = np.array([b_range[1], a_range[1], z_range[1]])
    return OrientedBox(frame @ ((lo + hi) / 2), hi - lo, frame)


def _gripper(mesh: trimesh.Trimesh, p: SceneParams) -> list[OrientedBox]:
    """Palm and two fingers around ``mesh`` (see the module docstring)."""
    a, b, frame = _grasp_frame(p.grasp_azimuth_deg)
    caster = RayCaster(mesh)
    v = mesh.vertices
    lo_z, hi_z = mesh.bounds[:, 2]
    z_g = lo_z + p.grasp_height_fraction * (hi_z - lo_z)
    va, vb = v @ a, v @ b
    t = p.finger_thickness
    far_a = (va.min() - _RAY_OFFSET, va.max() + _RAY_OFFSET)
    far_b = vb.min() - _RAY_OFFSET
    # palm: in front of the object's nearest point (along +b) within the palm's footprint
    palm_z = (z_g - p.palm_height / 2, z_g + p.palm_height / 2)
    nearest = _extreme_along(caster, b, a, (va.min() - t, va.max() + t), palm_z,
                             p.grasp_rays, far_b)
    b_front = (vb.min() if np.isnan(nearest) else nearest) - p.palm_gap
    # fingers: touch the object's outermost points along ±a within the finger footprint
    b_range = (b_front, b_front + p.finger_length)
    finger_z = (z_g - p.finger_width / 2, z_g + p.finger_width / 2)
    top = -_extreme_along(caster, -a, b, b_range, finger_z, p.grasp_rays, -far_a[1])
    bottom = _extreme_along(caster, a, b, b_range, finger_z, p.grasp_rays, far_a[0])
    if np.isnan(top) or np.isnan(bottom):
        raise ValueError(
            f"the grasp misses the object: no surface between the fingers at height {z_g:.4g} m "
            f"(grasp_height_fraction={p.grasp_height_fraction}, grasp_azimuth_deg="
            f"{p.grasp_azimuth_deg}, finger_length={p.finger_length})")
    pen = p.finger_penetration
    plus = (top - pen, top - pen + t)
    minus = (bottom + pen - t, bottom + pen)
    palm = _box(frame, (b_front - p.palm_thickness, b_front), (minus[0], plus[1]), palm_z)
    return [palm, _box(frame, b_range, plus, finger_z), _box(frame, b_range, minus, finger_z)]


def _box_mesh(box: OrientedBox) -> trimesh.Trimesh:
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = box.rotation, box.center
    return trimesh.creation.box(extents=box.size, transform=transform)


def _clutter(p: SceneParams, center_xy, table_z, r_min, view_az, rng) -> list[trimesh.Trimesh]:
    """Boxes and spheres on the table, outside ``r_min`` of the object, behind it in view."""
    r_max = p.table_half_extent - np.sqrt(2) * p.clutter_size_max
    r_min = r_min + p.clutter_gap + np.sqrt(2) * p.clutter_size_max
    if p.n_clutter == 0:
        return []
    if r_min > r_max:
        warnings.warn(f"no room for clutter on the table (needs {r_min:.3g} m from the object, "
                      f"table allows {r_max:.3g} m): scene made without clutter", stacklevel=3)
        return []
    parts = []
    for _ in range(p.n_clutter):
        size = rng.uniform(p.clutter_size_min, p.clutter_size_max)
        r = np.sqrt(rng.uniform(r_min**2, r_max**2))
        ang = view_az + np.radians(rng.uniform(-1.0, 1.0) * p.clutter_azimuth_spread_deg)
        xy = center_xy + r * np.array([np.cos(ang), np.sin(ang)])
        if rng.random() < 0.5:
            ext = rng.uniform(p.clutter_size_min, size, 3)
            part = trimesh.creation.box(extents=ext)
            part.apply_transform(trimesh.transformations.rotation_matrix(
                rng.uniform(0, np.pi), [0, 0, 1]))
            part.apply_translation([xy[0], xy[1], table_z + ext[2] / 2])
        else:
            part = trimesh.creation.icosphere(_SPHERE_SUBDIVISIONS, radius=size / 2)
            part.apply_translation([xy[0], xy[1], table_z + size / 2])
        parts.append(part)
    return parts


def make_in_hand_scene(object_mesh: trimesh.Trimesh, params: SceneParams | None,
                       rng: np.random.Generator) -> InHandScene:
    """Hold ``object_mesh`` in a simulated gripper above a table with clutter.

    Parameters
    ----------
    object_mesh : trimesh.Trimesh
        The object in metres (any mesh; watertightness is not required). Not modified.
    params : SceneParams or None
        None: the defaults.
    rng : numpy.random.Generator
        Draws the camera azimuth and the clutter.

    Returns
    -------
    InHandScene

    Raises
    ------
    ValueError
        If the fingers' footprint misses the object.
    """
    if not isinstance(object_mesh, trimesh.Trimesh) or len(object_mesh.faces) == 0:
        raise ValueError(f"object_mesh must be a non-empty trimesh.Trimesh, got {object_mesh!r}")
    p = SceneParams() if params is None else params
    if not isinstance(p, SceneParams):
        raise TypeError(f"params must be a SceneParams, got {type(p).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    boxes = _gripper(object_mesh, p)
    center = object_mesh.bounds.mean(axis=0)
    radius = float(np.linalg.norm(object_mesh.vertices - center, axis=1).max()
                   + p.workspace_margin)
    table_z = float(object_mesh.bounds[0, 2] - p.table_gap)
    table = trimesh.creation.box(
        extents=[2 * p.table_half_extent, 2 * p.table_half_extent, p.table_thickness])
    table.apply_translation([center[0], center[1], table_z - p.table_thickness / 2])
    # camera: around +b (the side away from the palm), at the given elevation
    _, b, _ = _grasp_frame(p.grasp_azimuth_deg)
    az = np.arctan2(b[1], b[0]) + np.radians(rng.uniform(-1.0, 1.0)
                                             * p.camera_azimuth_spread_deg)
    el = np.radians(p.camera_elevation_deg)
    eye = center + p.camera_distance * np.array(
        [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    clutter = _clutter(p, center[:2], table_z, radius, az + np.pi, rng)
    parts = [(object_mesh, PART_OBJECT)] + [(_box_mesh(b), PART_GRIPPER) for b in boxes]
    parts += [(table, PART_TABLE)] + [(c, PART_CLUTTER) for c in clutter]
    scene = trimesh.util.concatenate([m for m, _ in parts])
    labels = np.concatenate([np.full(len(m.faces), k, dtype=np.int64) for m, k in parts])
    for arr in (labels, center, eye):
        arr.setflags(write=False)
    return InHandScene(object_mesh=object_mesh, gripper_boxes=tuple(boxes), table_z=table_z,
                       scene_mesh=scene, face_labels=labels, workspace_center=center,
                       workspace_radius=radius, eye=eye, target=center, params=p)
