"""A simulated depth camera: the initial partial view of an object.

A pinhole camera casts one ray through every pixel centre and keeps the first hit, so only the
surface facing the camera (and not occluded by other parts) is ever seen. Depth noise is added
along each ray: independent per pixel, and optionally a smooth error shared by neighbouring
pixels, as a real depth camera's (its residual calibration and multipath errors are correlated
over many pixels; voxel downsampling averages the independent part away, not this one), and
optionally flying pixels: at a depth edge (a silhouette, or a part occluding another) a real
time-of-flight or stereo pixel mixes the near and the far surface and returns a depth between
them, a veil of points behind the edge that lies on no surface.
:meth:`DepthCamera.capture` then voxel-downsamples the cloud and, if needed, adapts the voxel
size so that the number of points lands in the range of the paper's initial views (150-700
points).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from gpatlas._params import Integer, Ordered, Params, Real, param
from gpatlas._validate import as_points
from gpatlas.geometry import voxel_downsample
from gpatlas.sim.raycast import RayCaster, as_caster

__all__ = ["CameraParams", "DepthCamera", "look_at"]

#: When the viewing direction is this close to +-z (|cos|), the up vector becomes +y.
_UP_PARALLEL_COS = 0.999
#: The correlated depth error's Gaussian kernel is cut at this many standard deviations.
_KERNEL_TRUNCATE = 4.0


@dataclass(frozen=True)
class CameraParams(Params):
    """Parameters of the simulated depth camera.

    Parameters
    ----------
    width, height : int
        Image size in pixels (one ray per pixel).
    fov_deg : float
        Horizontal field of view, degrees (the vertical one follows from the aspect ratio).
    depth_noise_std : float
        Standard deviation of the Gaussian depth noise along each ray, independent per pixel,
        metres.
    depth_noise_correlated_std : float
        Standard deviation of a second, spatially correlated depth error along each ray, metres
        (0: none): white noise on the image smoothed by a Gaussian of
        ``depth_noise_correlation_px`` pixels, scaled to this standard deviation at every
        pixel (:meth:`DepthCamera.correlated_depth_error`).
    depth_noise_correlation_px : float
        Standard deviation, in pixels, of the Gaussian that smooths the correlated error (its
        correlation between two pixels ``d`` apart is ``exp(-d**2 / (4 * px**2))``).
    flying_pixel_fraction : float
        Share of the edge pixels that return a mixed depth (0: none). An edge pixel is a hit
        whose 4-neighbour misses, or lies deeper by more than ``flying_pixel_jump_m``
        (:meth:`DepthCamera.flying_pixel_offsets`).
    flying_pixel_spread_m : float
        A mixed pixel lies behind its true depth by a uniform amount up to the edge's depth
        jump, and at most this far (the only bound where the neighbour sees nothing), metres.
    flying_pixel_jump_m : float
        The smallest depth jump to a neighbour that makes an edge, metres.
    voxel_size : float
        Initial voxel edge for downsampling, metres.
    distance : float
        Distance of the eye from the object's bounding-box centre (default viewpoints), metres.
    min_points, max_points : int
        Target range for the number of points returned by :meth:`DepthCamera.capture`.
    elevation_min_deg, elevation_max_deg : float
        Range of the elevation of random default viewpoints above the horizontal, degrees.
    max_voxel_iterations : int
        How many times :meth:`DepthCamera.capture` may adapt the voxel size.
    voxel_size_min, voxel_size_max : float
        Bounds on the adapted voxel size, metres.
    """

    width: int = param(96, Integer(low=1))
    height: int = param(72, Integer(low=1))
    fov_deg: float = param(30.0, Real(0, 180, closed="neither"))
    depth_noise_std: float = param(0.001, Real(low=0))
    depth_noise_correlated_std: float = param(0.0, Real(low=0))
    depth_noise_correlation_px: float = param(8.0, Real(low=0, closed="neither"))
    flying_pixel_fraction: float = param(0.0, Real(0, 1))
    flying_pixel_spread_m: float = param(0.05, Real(low=0, closed="neither"))
    flying_pixel_jump_m: float = param(0.01, Real(low=0, closed="neither"))
    voxel_size: float = param(0.005, Real(low=0, closed="neither"))
    distance: float = param(0.6, Real(low=0, closed="neither"))
    min_points: int = param(150, Integer(low=1))
    max_points: int = param(700, Integer(low=1))
    elevation_min_deg: float = param(20.0, Real(-90, 90))
    elevation_max_deg: float = param(50.0, Real(-90, 90))
    max_voxel_iterations: int = param(12, Integer(low=0))
    voxel_size_min: float = param(0.0005, Real(low=0, closed="neither"))
    voxel_size_max: float = param(0.05, Real(low=0, closed="neither"))

    _relations = (Ordered("min_points", "max_points"),
                  Ordered("voxel_size_min", "voxel_size", "voxel_size_max"),
                  Ordered("elevation_min_deg", "elevation_max_deg"))


def look_at(eye, target) -> np.ndarray:
    """Camera-to-world rotation whose columns are (right, up, forward).

    ``right = forward x up`` (so the frame is left-handed, like an image seen from behind the
    camera: column index grows to the right, row index grows downwards).

    ``forward`` points from ``eye`` to ``target``; ``up`` is as close to +z as possible (+y
    when looking along +-z).

    Returns
    -------
    (3, 3) float
    """
    eye = as_points(eye, "eye", allow_empty=False)[0]
    target = as_points(target, "target", allow_empty=False)[0]
    forward = target - eye
    dist = np.linalg.norm(forward)
    if dist < 1e-12:
        raise ValueError(f"eye {eye.tolist()} and target {target.tolist()} coincide")
    forward /= dist
    up_hint = np.array([0.0, 0.0, 1.0])
    if abs(forward @ up_hint) > _UP_PARALLEL_COS:
        up_hint = np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up_hint)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.column_stack([right, up, forward])


class DepthCamera:
    """A pinhole depth camera that sees first ray hits only.

    Parameters
    ----------
    params : CameraParams
    """

    def __init__(self, params: CameraParams | None = None):
        self.params = CameraParams() if params is None else params
        if not isinstance(self.params, CameraParams):
            raise ValueError(f"params must be a CameraParams, got {type(params).__name__}")

    def pixel_directions(self, eye, target) -> np.ndarray:
        """Unit ray directions through every pixel centre, row-major.

        Returns
        -------
        (height * width, 3) float
        """
        p = self.params
        rotation = look_at(eye, target)
        half_w = np.tan(np.radians(p.fov_deg) / 2)
        half_h = half_w * p.height / p.width
        u = ((np.arange(p.width) + 0.5) / p.width * 2 - 1) * half_w
        v = (1 - (np.arange(p.height) + 0.5) / p.height * 2) * half_h
        uu, vv = np.meshgrid(u, v)
        cam = np.column_stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
        cam /= np.linalg.norm(cam, axis=1, keepdims=True)
        return cam @ rotation.T

    def raycast(self, mesh_or_caster, eye, target, rng: np.random.Generator):
        """Cast one ray per pixel from ``eye`` towards ``target`` and keep the first hits.

        Parameters
        ----------
        mesh_or_caster : trimesh.Trimesh or RayCaster
            What the camera sees (pass a :class:`RayCaster` to reuse it across calls).
        eye, target : (3,) float
            Camera position and the point it looks at, metres.
        rng : numpy.random.Generator
            Draws the depth noise: the independent part, then the correlated one, then the
            flying pixels, so that a camera without the later parts draws the same numbers as
            before they existed.

        Returns
        -------
        points : (n, 3) float
            Noisy hit points (n = number of pixels that hit the mesh), metres.
        face_index : (n,) int
            The mesh face each point's ray hit.
        """
        caster: RayCaster = as_caster(mesh_or_caster)
        eye = as_points(eye, "eye", allow_empty=False)[0]
        directions = self.pixel_directions(eye, target)
        origins = np.broadcast_to(eye, directions.shape)
        t, _, face = caster.first_hits(origins, directions)
        hit = face >= 0
        depth = t[hit]
        if self.params.depth_noise_std > 0:
            depth = depth + rng.normal(0.0, self.params.depth_noise_std, depth.shape[0])
        if self.params.depth_noise_correlated_std > 0:
            depth = depth + self.correlated_depth_error(rng)[hit]
        if self.params.flying_pixel_fraction > 0:
            depth = depth + self.flying_pixel_offsets(t, rng)[hit]
        points = eye + depth[:, None] * directions[hit]
        return points, face[hit]

    def correlated_depth_error(self, rng: np.random.Generator) -> np.ndarray:
        """One draw of the smooth depth error of every pixel, row-major, metres.

        White noise on the image, padded by the kernel's radius so that every pixel is an
        interior one (a reflecting border would double the variance in the corners), smoothed
        by :func:`scipy.ndimage.gaussian_filter` (``depth_noise_correlation_px``) and divided
        by the smoothing's gain on white noise (the root sum of squares of its 2-D kernel, the
        square of its 1-D kernel's, taken from the filter's response to an impulse), so that
        every pixel's error has standard deviation ``depth_noise_correlated_std``.

        Returns
        -------
        (height * width,) float
        """
        p = self.params
        sigma = p.depth_noise_correlation_px
        radius = int(_KERNEL_TRUNCATE * sigma + 0.5)
        white = rng.standard_normal((p.height + 2 * radius, p.width + 2 * radius))
        smooth = ndimage.gaussian_filter(white, sigma, radius=radius)
        smooth = smooth[radius:radius + p.height, radius:radius + p.width]
        impulse = np.zeros(2 * radius + 1)
        impulse[radius] = 1.0
        weights = ndimage.gaussian_filter1d(impulse, sigma, radius=radius)
        gain = float(np.sum(weights ** 2))
        return (p.depth_noise_correlated_std / gain * smooth).ravel()

    def flying_pixel_offsets(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """How far behind its true depth each pixel's return lies, row-major, metres.

        Edge pixels (a hit with a 4-neighbour that misses, ``inf``, or lies deeper by more than
        ``flying_pixel_jump_m``) are each mixed with probability ``flying_pixel_fraction``;
        a mixed pixel lies behind by U(0, min(jump, ``flying_pixel_spread_m``)), the jump
        being to its deepest neighbour. Every other offset is 0.

        Parameters
        ----------
        depth : (height * width,) float
            True first-hit depth of every pixel, ``inf`` where the ray misses.
        rng : numpy.random.Generator

        Returns
        -------
        (height * width,) float
        """
        p = self.params
        image = np.asarray(depth, dtype=float).reshape(p.height, p.width)
        padded = np.pad(image, 1, constant_values=-np.inf)  # the border has no neighbour
        deepest = np.max([padded[:-2, 1:-1], padded[2:, 1:-1],
                          padded[1:-1, :-2], padded[1:-1, 2:]], axis=0)
        with np.errstate(invalid="ignore"):
            jump = deepest - image  # inf where a neighbour misses, nan on a miss
        edge = np.isfinite(image) & (jump > p.flying_pixel_jump_m)
        mixed = edge & (rng.random(image.shape) < p.flying_pixel_fraction)
        offsets = np.zeros(image.shape)
        reach = np.minimum(jump[mixed], p.flying_pixel_spread_m)
        offsets[mixed] = rng.uniform(0.0, 1.0, int(mixed.sum())) * reach
        return offsets.ravel()

    def default_viewpoint(self, mesh, rng: np.random.Generator):
        """A random eye in the upper hemisphere around the bounding-box centre.

        Azimuth is uniform; elevation is uniform in [elevation_min_deg, elevation_max_deg].

        Returns
        -------
        eye, target : (3,) float
        """
        p = self.params
        target = np.asarray(mesh.bounds, dtype=float).mean(axis=0)
        azimuth = rng.uniform(0.0, 2 * np.pi)
        elevation = np.radians(rng.uniform(p.elevation_min_deg, p.elevation_max_deg))
        direction = np.array([np.cos(elevation) * np.cos(azimuth),
                              np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
        return target + p.distance * direction, target

    def capture(self, mesh, rng: np.random.Generator, eye=None, target=None) -> np.ndarray:
        """The initial view: raycast, then voxel-downsample into [min_points, max_points].

        Parameters
        ----------
        mesh : trimesh.Trimesh or RayCaster
        rng : numpy.random.Generator
            Draws the default viewpoint (when ``eye`` is None) and then the depth noise.
        eye, target : (3,) float, optional
            Override the viewpoint. ``target`` defaults to the bounding-box centre.

        Returns
        -------
        (m, 3) float
            The cloud, metres. If the mesh shows fewer than ``min_points`` pixels (or the voxel
            size cannot be adapted into the range within ``max_voxel_iterations``), the best
            cloud found is returned with a warning.
        """
        caster = as_caster(mesh)
        if eye is None:
            eye, default_target = self.default_viewpoint(caster.mesh, rng)
            target = default_target if target is None else target
        elif target is None:
            target = np.asarray(caster.mesh.bounds, dtype=float).mean(axis=0)
        raw, _ = self.raycast(caster, eye, target, rng)
        return self._adapt_downsample(raw)

    def _adapt_downsample(self, raw: np.ndarray) -> np.ndarray:
        p = self.params
        if raw.shape[0] < p.min_points:
            warnings.warn(
                f"DepthCamera: only {raw.shape[0]} pixels hit the object, fewer than "
                f"min_points={p.min_points}; returning them without downsampling "
                "(move the camera closer or raise the resolution)", stacklevel=3)
            return raw
        size = p.voxel_size
        target = np.sqrt(p.min_points * p.max_points)
        cloud = voxel_downsample(raw, size)
        lo, hi = p.voxel_size_min, p.voxel_size_max
        for _ in range(p.max_voxel_iterations):
            n = cloud.shape[0]
            if p.min_points <= n <= p.max_points:
                return cloud
            # A surface seen at voxel size s gives ~ area / s^2 points: rescale towards the
            # geometric middle of the range, within a bracket that shrinks as we go.
            if n > p.max_points:
                lo = size
            else:
                hi = size
            proposal = size * np.sqrt(max(n, 1) / target)
            size = float(proposal) if lo < proposal < hi else float(np.sqrt(lo * hi))
            cloud = voxel_downsample(raw, size)
        if not p.min_points <= cloud.shape[0] <= p.max_points:
            warnings.warn(
                f"DepthCamera: {cloud.shape[0]} points after {p.max_voxel_iterations} voxel "
                f"size adaptations (last voxel size {size:.4g} m), outside "
                f"[{p.min_points}, {p.max_points}]", stacklevel=3)
        return cloud
