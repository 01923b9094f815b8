"""Built-in household objects: valid volumes of the right size, with their features."""

from __future__ import annotations

import numpy as np
import pytest

from gpatlas.sim import objects
from gpatlas.sim.objects import builtin_objects, load_object, make_object
from gpatlas.sim.raycast import RayCaster

NAMES = builtin_objects()
REQUIRED = {"bowl", "mug", "jug", "pot", "ladle", "kettle", "container", "funnel"}


def test_names_sorted_and_complete():
    assert NAMES == tuple(sorted(NAMES))
    assert REQUIRED <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_object_is_a_valid_volume_in_metres(name):
    mesh = make_object(name)
    assert mesh.is_watertight
    assert mesh.is_volume
    assert mesh.volume > 0
    ext = mesh.extents
    assert 0.08 <= ext.max() <= 0.30, ext
    assert ext.min() >= 0.07, ext
    lo, hi = mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-12)
    assert 5_000 <= len(mesh.faces) <= 60_000
    assert len(mesh.split(only_watertight=False)) == 1


# Euler number 0 = genus 1: a handle loop (mug, jug, kettle), a hanging hole (pot), or the
# through-hole of a funnel. A deleted handle would give 2.
@pytest.mark.parametrize("name, euler", [
    ("bowl", 2), ("ladle", 2), ("container", 2),
    ("mug", 0), ("jug", 0), ("pot", 0), ("kettle", 0), ("funnel", 0),
])
def test_topology_shows_handles_and_holes(name, euler):
    assert make_object(name).euler_number == euler


@pytest.mark.parametrize("name", ["bowl", "mug", "jug", "pot", "ladle", "funnel"])
def test_thin_walled_objects_are_concave(name):
    mesh = make_object(name)
    assert mesh.volume < 0.3 * mesh.convex_hull.volume


@pytest.mark.parametrize("name, z, thickness", [
    ("mug", 0.05, 0.005), ("pot", 0.05, 0.004), ("jug", 0.06, 0.005), ("funnel", 0.03, 0.004),
])
def test_wall_thickness(name, z, thickness):
    # Find the axis (objects are re-centred on their bounding box) from the inner wall along
    # +-x, then cast along +-y (away from handles and spouts in the x-z plane): the first hit
    # is the inner wall, the next one (from just past it) the outer wall.
    mesh = make_object(name)
    caster = RayCaster(mesh)
    start = np.array([[0.0, 0.0, z], [0.0, 0.0, z]])
    _, p_x, f_x = caster.first_hits(start, [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    assert np.all(f_x >= 0)
    axis = np.array([p_x[:, 0].mean(), 0.0, z])
    dirs = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    _, p_in, f_in = caster.first_hits(np.vstack([axis, axis]), dirs)
    assert np.all(f_in >= 0)
    t_out, _, f_out = caster.first_hits(p_in + 1e-7 * dirs, dirs)
    assert np.all(f_out >= 0)
    # the wall is offset along the profile normal; these walls are close to vertical
    assert np.all(np.abs(t_out - thickness) < 0.0005), t_out


def test_deterministic():
    for name in ("mug", "kettle", "funnel"):
        a = objects._to_trimesh(objects._BUILDERS[name](), name)
        b = make_object(name)
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)


def test_make_object_returns_a_copy():
    mesh = make_object("bowl")
    mesh.apply_translation([1.0, 0.0, 0.0])
    assert make_object("bowl").bounds[0, 2] == pytest.approx(0.0)
    assert abs(make_object("bowl").bounds.mean(axis=0)[0]) < 1e-9


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError, match="teapot") as info:
        make_object("teapot")
    for name in NAMES:
        assert name in str(info.value)


def test_load_object_builtin_and_errors(tmp_path):
    mesh = load_object("mug")
    assert mesh.is_volume and len(mesh.faces) == len(make_object("mug").faces)
    with pytest.raises(ValueError, match="neither a built-in"):
        load_object(tmp_path / "missing.stl")


def test_load_object_from_file(tmp_path):
    pytest.importorskip("gpatlas.perception.io")
    path = tmp_path / "mug.stl"
    make_object("mug").apply_scale(1000.0).export(path)  # millimetres on disk
    mesh = load_object(path, units="mm")
    np.testing.assert_allclose(mesh.extents, make_object("mug").extents, rtol=1e-5)


def test_the_catalogue_lists_the_built_objects():
    from gpatlas.sim.catalogue import CATALOGUE

    assert tuple(sorted(CATALOGUE)) == NAMES
    for name in NAMES:
        mesh = make_object(name)
        *extents, faces = CATALOGUE[name]
        fresh = (*np.round(mesh.extents, 6).tolist(), len(mesh.faces))
        assert faces == len(mesh.faces), f"update gpatlas.sim.catalogue: {name!r}: {fresh}"
        np.testing.assert_allclose(extents, mesh.extents, rtol=0, atol=1e-6,
                                   err_msg=f"update gpatlas.sim.catalogue: {name!r}: {fresh}")
