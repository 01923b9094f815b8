"""Ray casting and the simulated depth camera."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from gpatlas.sim.camera import CameraParams, DepthCamera, look_at
from gpatlas.sim.objects import builtin_objects, make_object
from gpatlas.sim.raycast import RayCaster

RADIUS = 0.1


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)


@pytest.fixture(scope="module")
def mug():
    return make_object("mug")


# --- RayCaster -------------------------------------------------------------------------------


def _random_rays(rng, n, spread=0.08, distance=0.5):
    origins = rng.normal(size=(n, 3))
    origins *= distance / np.linalg.norm(origins, axis=1, keepdims=True)
    targets = rng.uniform(-spread, spread, (n, 3)) + np.array([0.0, 0.0, 0.05])
    return origins, targets - origins


def test_first_hits_is_the_nearest_of_all_hits(mug):
    # Slow reference twin: every hit along each ray (trimesh, multiple_hits), nearest kept.
    rng = np.random.default_rng(0)
    origins, dirs = _random_rays(rng, 3000)
    caster = RayCaster(mug)
    t, points, face = caster.first_hits(origins, dirs)
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    every = trimesh.ray.ray_pyembree.RayMeshIntersector(mug)
    loc, ray, _ = every.intersects_location(origins, unit, multiple_hits=True)
    dist = np.einsum("ij,ij->i", loc - origins[ray], unit[ray])
    ref = np.full(len(origins), np.inf)
    np.minimum.at(ref, ray, dist)
    hit = np.isfinite(ref)
    assert hit.sum() > 500 and (~hit).sum() > 100
    np.testing.assert_array_equal(np.isfinite(t), hit)
    np.testing.assert_allclose(t[hit], ref[hit], atol=1e-9)
    assert np.all(face[~hit] == -1) and np.all(np.isnan(points[~hit]))
    np.testing.assert_allclose(points[hit], origins[hit] + t[hit, None] * unit[hit], atol=1e-12)
    # multiple hits along a ray are common here (walls), so "first" was really tested
    assert np.bincount(ray).max() >= 4


def test_first_hits_match_pure_numpy_intersector():
    # Independent twin: trimesh's pure-numpy ray-triangle code on a small two-part mesh.
    mesh = trimesh.util.concatenate([
        trimesh.creation.icosphere(subdivisions=2, radius=0.05),
        trimesh.creation.box(extents=[0.2, 0.2, 0.02]).apply_translation([0, 0, -0.08]),
    ])
    rng = np.random.default_rng(4)
    origins, dirs = _random_rays(rng, 400, spread=0.1)
    t, _, _ = RayCaster(mesh).first_hits(origins, dirs)
    slow = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    loc, ray, _ = slow.intersects_location(origins, dirs, multiple_hits=True)
    ref = np.full(len(origins), np.inf)
    np.minimum.at(ref, ray, np.linalg.norm(loc - origins[ray], axis=1))
    hit = np.isfinite(ref)
    assert hit.sum() > 100
    np.testing.assert_array_equal(np.isfinite(t), hit)
    np.testing.assert_allclose(t[hit], ref[hit], atol=1e-9)


def test_first_hits_points_on_hit_face_and_max_distance(sphere):
    rng = np.random.default_rng(1)
    origins, dirs = _random_rays(rng, 2000)
    caster = RayCaster(sphere)
    t, points, face = caster.first_hits(origins, dirs)
    hit = face >= 0
    closest = trimesh.triangles.closest_point(sphere.triangles[face[hit]], points[hit])
    np.testing.assert_allclose(closest, points[hit], atol=1e-9)
    # outside-in rays hit the front face (normal against the ray)
    cos = np.einsum("ij,ij->i", sphere.face_normals[face[hit]], dirs[hit])
    assert np.all(cos < 0)
    cut = float(np.median(t[hit]))
    t2, _, face2 = caster.first_hits(origins, dirs, max_distance=cut)
    assert np.all(t2[np.isfinite(t2)] <= cut)
    np.testing.assert_array_equal(np.isfinite(t2), np.isfinite(t) & (t <= cut))
    assert np.all(face2[~np.isfinite(t2)] == -1)


def test_fallback_without_embree_warns_once_and_agrees(monkeypatch):
    import sys

    from gpatlas.sim import raycast

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    rng = np.random.default_rng(6)
    origins, dirs = _random_rays(rng, 700, spread=0.05)  # more than one fallback chunk
    fast = RayCaster(mesh).first_hits(origins, dirs)
    monkeypatch.setitem(sys.modules, "trimesh.ray.ray_pyembree", None)  # import -> ImportError
    monkeypatch.setattr(raycast, "_WARNED_NO_EMBREE", False)
    with pytest.warns(UserWarning, match="embreex"):
        caster = RayCaster(mesh)
    assert caster.backend == "triangle"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        RayCaster(mesh)  # no second warning
    slow = caster.first_hits(origins, dirs)
    np.testing.assert_array_equal(fast[2], slow[2])
    np.testing.assert_allclose(fast[0], slow[0], atol=1e-12)


def test_first_hits_validation(sphere):
    caster = RayCaster(sphere)
    t, p, f = caster.first_hits(np.zeros((0, 3)), np.zeros((0, 3)))
    assert t.shape == (0,) and p.shape == (0, 3) and f.shape == (0,)
    with pytest.raises(ValueError, match="zero-length"):
        caster.first_hits([[0, 0, 1.0]], [[0, 0, 0.0]])
    with pytest.raises(ValueError, match="same shape"):
        caster.first_hits([[0, 0, 1.0]], [[0, 0, 1.0], [1, 0, 0]])
    with pytest.raises(ValueError, match="max_distance"):
        caster.first_hits([[0, 0, 1.0]], [[0, 0, 1.0]], max_distance=0)
    with pytest.raises(ValueError, match="Trimesh"):
        RayCaster("not a mesh")


def test_first_hits_on_a_large_mesh_use_embree_and_agree_with_the_fallback():
    # Speed is measured in benchmarks, not here; this checks the fast backend is the one
    # used on a large mesh and that it finds the same first hits as trimesh's pure-numpy one.
    mesh = trimesh.creation.icosphere(subdivisions=6, radius=0.1)  # 82k faces
    mesh = trimesh.util.concatenate([mesh, mesh.copy().apply_translation([0.05, 0, 0])])
    caster = RayCaster(mesh)
    origins, dirs = _random_rays(np.random.default_rng(2), 100_000)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t, _, _ = caster.first_hits(origins, dirs)
    assert caster.backend == "embree"
    assert np.isfinite(t).mean() > 0.5
    few = slice(0, 200)
    reference = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    locations, index_ray, _ = reference.intersects_location(origins[few], dirs[few])
    t_ref = np.full(200, np.inf)
    np.minimum.at(t_ref, index_ray, np.einsum("ij,ij->i", locations - origins[few][index_ray],
                                               dirs[few][index_ray]))
    np.testing.assert_allclose(t[few], t_ref, atol=1e-9)


# --- camera ----------------------------------------------------------------------------------


def test_look_at_frames():
    for eye in ([1.0, 2.0, 0.5], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]):
        rot = look_at(eye, [0.0, 0.0, 0.0])
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rot[:, 2], -np.asarray(eye) / np.linalg.norm(eye))
        # right = forward x up: a left-handed (right, up, forward) frame
        np.testing.assert_allclose(rot[:, 0], np.cross(rot[:, 2], rot[:, 1]), atol=1e-12)
    assert look_at([1.0, 2.0, 0.5], [0, 0, 0])[2, 1] > 0  # image up has a +z component
    with pytest.raises(ValueError, match="coincide"):
        look_at([1, 1, 1], [1, 1, 1])


def test_raycast_sees_only_the_near_side(sphere):
    cam = DepthCamera(CameraParams(depth_noise_std=0.0))
    rng = np.random.default_rng(3)
    for eye in ([0.6, 0.0, 0.0], [0.3, -0.4, 0.3], [0.0, 0.0, 0.6]):  # last: along -z
        eye = np.array(eye)
        points, face = cam.raycast(sphere, eye, [0, 0, 0], rng)
        assert len(points) > 500
        assert np.all(np.isfinite(points))
        assert np.all(points @ eye > 0)  # dot(p - c, eye - c) > 0
        # on the surface (the faceted mesh is within 1e-4 of the analytic sphere)
        assert np.all(np.abs(np.linalg.norm(points, axis=1) - RADIUS) < 1e-4)
        closest = trimesh.triangles.closest_point(sphere.triangles[face], points)
        np.testing.assert_allclose(closest, points, atol=1e-9)


def test_raycast_depth_noise_is_along_the_ray(sphere):
    cam = DepthCamera(CameraParams(depth_noise_std=0.002))
    eye = np.array([0.0, -0.6, 0.0])
    clean, face = DepthCamera(CameraParams(depth_noise_std=0.0)).raycast(
        sphere, eye, [0, 0, 0], np.random.default_rng(0))
    noisy, face2 = cam.raycast(sphere, eye, [0, 0, 0], np.random.default_rng(0))
    np.testing.assert_array_equal(face, face2)
    delta = noisy - clean
    ray = (clean - eye) / np.linalg.norm(clean - eye, axis=1, keepdims=True)
    along = np.einsum("ij,ij->i", delta, ray)
    np.testing.assert_allclose(delta, along[:, None] * ray, atol=1e-12)
    assert np.std(along) == pytest.approx(0.002, rel=0.15)


def test_correlated_depth_error_is_added_after_the_independent_noise(sphere):
    # The independent part draws first, so the views without the correlated error (every
    # campaign before it existed) are reproduced; the rest of the offset is that error, along
    # the ray, at each hit pixel.
    eye = np.array([0.0, -0.6, 0.0])
    params = CameraParams(depth_noise_std=0.001, depth_noise_correlated_std=0.003)
    plain, face = DepthCamera(CameraParams(depth_noise_std=0.001)).raycast(
        sphere, eye, [0, 0, 0], np.random.default_rng(4))
    noisy, face2 = DepthCamera(params).raycast(sphere, eye, [0, 0, 0], np.random.default_rng(4))
    np.testing.assert_array_equal(face, face2)
    twin = np.random.default_rng(4)
    twin.normal(size=len(face))  # the independent part
    error = DepthCamera(params).correlated_depth_error(twin)
    directions = DepthCamera(params).pixel_directions(eye, [0, 0, 0])
    hit = RayCaster(sphere).first_hits(np.broadcast_to(eye, directions.shape), directions)[2] >= 0
    assert hit.sum() == len(face)
    np.testing.assert_allclose(noisy - plain, error[hit, None] * directions[hit], atol=1e-12)
    assert np.std(error) > 0.001


def test_correlated_depth_error_has_the_stated_std_and_correlation_everywhere():
    # Statistical: 3000 draws; every pixel's std, the corners' included (no border inflation),
    # and the correlation exp(-d^2 / (4 px^2)) between pixels d apart, within sampling error.
    cam = DepthCamera(CameraParams(width=40, height=30, depth_noise_correlated_std=0.002,
                                   depth_noise_correlation_px=5.0))
    rng = np.random.default_rng(11)
    draws = np.array([cam.correlated_depth_error(rng).reshape(30, 40) for _ in range(3000)])
    std = draws.std(axis=0)
    # the std of a std estimate from n normal draws is about std / sqrt(2 n): 1.3 % here
    assert np.all(np.abs(std / 0.002 - 1) < 0.06), (std.min(), std.max())
    for (r0, c0), (r1, c1) in (((15, 20), (15, 25)), ((0, 0), (0, 10)), ((29, 39), (22, 39))):
        d2 = (r1 - r0) ** 2 + (c1 - c0) ** 2
        rho = np.corrcoef(draws[:, r0, c0], draws[:, r1, c1])[0, 1]
        assert rho == pytest.approx(np.exp(-d2 / (4 * 5.0 ** 2)), abs=0.06)
    assert abs(draws.mean()) < 0.0002


def test_flying_pixels_lie_behind_the_edges_only():
    # A step image: the left half at 0.50 m, the right at 0.58 m (a jump of 8 cm), the last
    # column missing. Edges: the left column at the step (deeper neighbour) and the column
    # beside the misses; every other pixel, and every miss, is left alone.
    cam = DepthCamera(CameraParams(width=8, height=6, flying_pixel_fraction=1.0,
                                   flying_pixel_spread_m=0.05, flying_pixel_jump_m=0.01))
    depth = np.full((6, 8), 0.50)
    depth[:, 4:] = 0.58
    depth[:, 7] = np.inf
    offsets = cam.flying_pixel_offsets(depth.ravel(), np.random.default_rng(2)).reshape(6, 8)
    edge = np.zeros((6, 8), dtype=bool)
    edge[:, 3] = edge[:, 6] = True
    assert np.all(offsets[~edge] == 0)
    # behind the step: up to the spread (5 cm < the 8 cm jump); beside the misses: the spread
    assert np.all((offsets[edge] > 0) & (offsets[edge] <= 0.05))
    small_jump = depth.copy()
    small_jump[:, 4:7] = 0.505  # 5 mm: below the edge threshold
    offsets = cam.flying_pixel_offsets(small_jump.ravel(), np.random.default_rng(2))
    assert np.count_nonzero(offsets.reshape(6, 8)[:, :6]) == 0


def test_flying_pixel_fraction_is_the_share_of_edge_pixels_mixed():
    # Statistical: 3 draws of 2 x 400 edge pixels beside misses at fraction 0.3. The share
    # mixed lies in the binomial 99.9 % band (± 3.3 sd); the offsets are uniform to the spread.
    cam = DepthCamera(CameraParams(width=3, height=400, flying_pixel_fraction=0.3,
                                   flying_pixel_spread_m=0.04))
    depth = np.array([0.5, np.inf, 0.5])[None].repeat(400, axis=0)
    offsets = np.concatenate([cam.flying_pixel_offsets(depth.ravel(), np.random.default_rng(s))
                              for s in range(3)])
    mixed = offsets[offsets > 0]
    n = 3 * 2 * 400
    assert abs(len(mixed) / n - 0.3) < 3.3 * np.sqrt(0.3 * 0.7 / n)
    assert mixed.max() <= 0.04 and abs(np.mean(mixed) - 0.02) < 0.003


def test_flying_pixels_are_drawn_last_and_move_points_along_their_rays(sphere):
    # The views without flying pixels (every campaign before them) are reproduced: the same
    # pixels, the same noise; the mixed ones, at the sphere's silhouette only, moved back
    # along their rays by at most the spread.
    eye = np.array([0.0, -0.6, 0.0])
    base = CameraParams(depth_noise_std=0.001)
    plain, face = DepthCamera(base).raycast(sphere, eye, [0, 0, 0], np.random.default_rng(4))
    flying = DepthCamera(CameraParams(depth_noise_std=0.001, flying_pixel_fraction=0.5))
    mixed, face2 = flying.raycast(sphere, eye, [0, 0, 0], np.random.default_rng(4))
    np.testing.assert_array_equal(face, face2)
    delta = mixed - plain
    moved = np.linalg.norm(delta, axis=1) > 0
    assert 0 < moved.sum() < 0.2 * len(face)
    ray = (plain - eye) / np.linalg.norm(plain - eye, axis=1, keepdims=True)
    along = np.einsum("ij,ij->i", delta, ray)
    np.testing.assert_allclose(delta, along[:, None] * ray, atol=1e-12)
    assert np.all(along[moved] > 0) and along.max() <= 0.05 + 1e-12
    # the silhouette: the moved points' rays graze the sphere (normal nearly across the ray)
    normals = plain / np.linalg.norm(plain, axis=1, keepdims=True)
    grazing = np.abs(np.einsum("ij,ij->i", normals, ray))
    assert np.median(grazing[moved]) < np.percentile(grazing, 25)


def test_raycast_occlusion_and_face_index(sphere):
    # A plate between the eye and the sphere hides it completely; face_index tells the parts.
    plate = trimesh.creation.box(extents=[0.5, 0.5, 0.01]).apply_translation([0, 0, 0.3])
    scene = trimesh.util.concatenate([sphere, plate])
    n_sphere = len(sphere.faces)
    cam = DepthCamera(CameraParams(depth_noise_std=0.0))
    points, face = cam.raycast(RayCaster(scene), [0, 0, 0.6], [0, 0, 0],
                               np.random.default_rng(0))
    assert len(points) > 0 and np.all(face >= n_sphere)
    np.testing.assert_allclose(points[:, 2], 0.305, atol=1e-9)
    # from the side both parts are visible and labelled correctly
    points, face = cam.raycast(scene, [0.6, 0.0, 0.15], [0, 0, 0.15], np.random.default_rng(0))
    on_sphere = face < n_sphere
    assert on_sphere.any() and (~on_sphere).any()
    assert np.all(np.abs(np.linalg.norm(points[on_sphere], axis=1) - RADIUS) < 1e-4)


def test_raycast_accepts_mesh_or_caster(sphere):
    cam = DepthCamera()
    a, fa = cam.raycast(sphere, [0.5, 0.2, 0.3], [0, 0, 0], np.random.default_rng(5))
    b, fb = cam.raycast(RayCaster(sphere), [0.5, 0.2, 0.3], [0, 0, 0], np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(fa, fb)


def test_capture_sphere_far_side_never_seen(sphere):
    cam = DepthCamera()
    for seed in range(5):
        rng = np.random.default_rng(seed)
        eye, _ = DepthCamera().default_viewpoint(sphere, np.random.default_rng(seed))
        cloud = cam.capture(sphere, rng)
        assert 150 <= len(cloud) <= 700
        assert np.all(cloud @ eye > 0)
        elevation = np.degrees(np.arcsin(eye[2] / np.linalg.norm(eye)))
        assert 20 <= elevation <= 50
        assert np.linalg.norm(eye) == pytest.approx(0.6)


@pytest.mark.parametrize("name", builtin_objects())
def test_capture_builtin_objects(name):
    mesh = make_object(name)
    caster = RayCaster(mesh)
    cam = DepthCamera()
    for seed in (0, 1):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            cloud = cam.capture(caster, np.random.default_rng(seed))
        assert 150 <= len(cloud) <= 700, len(cloud)
        # voxel centroids of noisy (1 mm) surface points stay close to the surface
        _, dist, _ = trimesh.proximity.closest_point(mesh, cloud[::4])
        assert np.median(dist) < 0.001
        assert np.max(dist) < 0.004
    again = cam.capture(caster, np.random.default_rng(1))
    np.testing.assert_array_equal(cloud, again)
    other = cam.capture(caster, np.random.default_rng(2))
    assert other.shape != cloud.shape or not np.allclose(other, cloud)


def test_capture_explicit_viewpoint_and_adaptation(mug):
    cam = DepthCamera(CameraParams(depth_noise_std=0.0, min_points=50, max_points=80))
    cloud = cam.capture(mug, np.random.default_rng(0), eye=[0.4, -0.3, 0.3])
    assert 50 <= len(cloud) <= 80
    # the raw hits lie on the mesh; downsampling only averages them
    raw, _ = cam.raycast(mug, [0.4, -0.3, 0.3], mug.bounds.mean(axis=0),
                         np.random.default_rng(0))
    assert len(raw) > 80
    lo, hi = raw.min(axis=0), raw.max(axis=0)
    assert np.all(cloud >= lo - 1e-12) and np.all(cloud <= hi + 1e-12)


def test_capture_too_few_pixels_warns(sphere):
    cam = DepthCamera(CameraParams(distance=20.0))
    with pytest.warns(UserWarning, match="min_points"):
        cloud = cam.capture(sphere, np.random.default_rng(0))
    assert 0 < len(cloud) < 150


def test_camera_params_validation():
    with pytest.raises(ValueError, match="min_points"):
        CameraParams(min_points=800, max_points=700)
    with pytest.raises(ValueError, match="fov_deg"):
        CameraParams(fov_deg=180)
    with pytest.raises(ValueError, match="depth_noise_std"):
        CameraParams(depth_noise_std=-1)
    with pytest.raises(ValueError, match="depth_noise_correlated_std"):
        CameraParams(depth_noise_correlated_std=-0.001)
    with pytest.raises(ValueError, match="flying_pixel_fraction"):
        CameraParams(flying_pixel_fraction=1.5)
    with pytest.raises(ValueError, match="flying_pixel_spread_m"):
        CameraParams(flying_pixel_spread_m=0)
    with pytest.raises(ValueError, match="depth_noise_correlation_px"):
        CameraParams(depth_noise_correlation_px=0)
    with pytest.raises(ValueError, match="width"):
        CameraParams(width=0)
    with pytest.raises(ValueError, match="voxel_size"):
        CameraParams(voxel_size=0.1)
