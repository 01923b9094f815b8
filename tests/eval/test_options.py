"""Tests for gpatlas.eval.options: what `gpatlas explore` decides, without the command line."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import trimesh

from gpatlas.eval.options import (
    FLAGS,
    ExploreOptions,
    explore_folder,
    load_target,
    parse_length,
    prepare_run,
    stop_with,
)
from gpatlas.eval.run import logged_run
from gpatlas.perception.io import write_cloud
from gpatlas.presets import get_preset

#: A run with no touch: the camera view, the fit, the surface and the metrics (about a second).
QUICK = {"max_touches": 0, "history_resolution": 0, "resolution": 16}


@pytest.fixture(scope="module")
def cup_mesh(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "cup.stl"
    trimesh.creation.cylinder(radius=0.04, height=0.09).export(path)
    return path


@pytest.fixture(scope="module")
def logged_folder(tmp_path_factory, cup_mesh):
    folder = tmp_path_factory.mktemp("run") / "cup"
    options = ExploreOptions(mesh=cup_mesh, strategy="random", seed=2, **QUICK)
    prepare_run(options, folder).run()
    return folder, options


@pytest.mark.parametrize(("changes", "message"), [
    ({"units": "cm"}, "--units must be m or mm, got 'cm'"),
    ({"variance_target": 0.0},
     r"--variance-target \(--max-variance\): StopCriteria.variance_target must be > 0, got 0.0"),
    ({"max_touches": -1}, "--max-touches must be >= 0, got -1"),
    ({"history_resolution": -2}, "--history-resolution must be >= 0, got -2"),
    ({"preset": "fastest"}, "unknown preset 'fastest'"),
    ({"object_name": None}, "give exactly one of --object NAME or --mesh FILE"),
    ({"mesh": "cup.stl"}, "give exactly one of --object NAME or --mesh FILE"),
    ({"settings": ("gp.noise_camera",)}, "--set must be KEY=VALUE .* got 'gp.noise_camera'"),
    ({"settings": ("gp.noise_camra=1e-5",)}, "--set: GPParams has no parameter 'noise_camra'"),
    ({"settings": ("gp.noise_camera=-1",)}, "--set: GPParams.noise_camera must be > 0, got -1"),
    ({"settings": ("gp.kernel=cubic",)}, "--set: GPParams.kernel must be one of .* 'cubic'"),
    ({"camera_at": (0, 0, 0), "initial_cloud": "view.xyz"},
     "--camera-at is the camera's position for --flying-jump"),
    ({"flying_jump": "10mm", "camera_at": (0.0, float("nan"), 1.0), "initial_cloud": "view.xyz"},
     r"--camera-at must be 3 finite coordinates, got \(0.0, nan, 1.0\)"),
    ({"flying_jump": "ten", "camera_at": (0, 0, 0), "initial_cloud": "view.xyz"}, "--flying-jump"),
    ({"flying_jump": "10mm", "camera_at": (0, 0, 0)}, "--flying-jump cleans --initial-cloud"),
])
def test_bad_options_are_refused_naming_the_flag(changes, message):
    with pytest.raises(ValueError, match=message):
        ExploreOptions(**{"object_name": "mug", **changes})


def test_every_option_has_a_flag():
    assert set(FLAGS) == set(ExploreOptions(object_name="mug").to_dict())


def test_run_spec_applies_the_overrides():
    spec = ExploreOptions(object_name="mug", preset="paper", variance_target=0.3, max_touches=5,
                          history_resolution=0, resolution=20, seed=4, probe="sphere").run_spec()
    paper = get_preset("paper")
    assert (spec.object_name, spec.seed, spec.probe, spec.strategy) == \
        ("mug", 4, "sphere", "atlas-slide")
    assert spec.preset.stop.variance_target == 0.3 and spec.preset.stop.max_touches == 5
    assert spec.preset.history_resolution == 0 and spec.preset.surface.resolution == 20
    assert spec.preset.gp == paper.gp and spec.preset.camera == paper.camera
    default = ExploreOptions(object_name="mug").run_spec().preset
    assert default.to_dict() == get_preset("default").to_dict()


def test_settings_change_the_preset_before_the_options():
    options = ExploreOptions(object_name="mug", tolerance="4mm", settings=(
        "gp.noise_camera=1e-5", "gp.kernel=matern52", "gp.length_scale_bounds=[0.1, 2]",
        "stop.tolerance_m=0.009", "explorer.use_free_space=false"))
    preset = options.run_spec().preset
    assert preset.gp.noise_camera == 1e-5 and preset.gp.kernel == "matern52"
    assert preset.gp.length_scale_bounds == (0.1, 2.0)
    assert preset.explorer.use_free_space is False
    assert preset.stop.tolerance_m == pytest.approx(0.004)  # --tolerance wins over --set
    others = get_preset("default").to_dict()
    changed = preset.to_dict()
    for group, name in (("gp", "noise_camera"), ("gp", "kernel"), ("gp", "length_scale_bounds"),
                        ("stop", "tolerance_m"), ("explorer", "use_free_space")):
        others[group].pop(name), changed[group].pop(name)
    assert changed == others  # nothing else moved
    assert ExploreOptions(**options.to_dict()) == options  # what the log stores and reads


def test_run_spec_validates_the_strategy():
    with pytest.raises(ValueError, match="psychic"):
        ExploreOptions(object_name="mug", strategy="psychic").run_spec()


def test_file_options_are_stored_as_absolute_paths(cup_mesh, monkeypatch):
    monkeypatch.chdir(cup_mesh.parent)
    options = ExploreOptions(mesh="cup.stl")
    assert options.mesh == str(cup_mesh.resolve())
    assert options.object_label == "cup"
    assert json.loads(json.dumps(options.to_dict())) == options.to_dict()


def test_explore_folder():
    assert str(explore_folder("a", None)) == "a"
    assert str(explore_folder(None, "b")) == "b"
    assert str(explore_folder("b", "b")) == "b"
    with pytest.raises(ValueError, match="give --out DIR"):
        explore_folder(None, None)
    with pytest.raises(ValueError, match="--out a and --resume b differ"):
        explore_folder("a", "b")


def test_load_target_refuses_a_millimetre_mesh_read_as_metres(tmp_path):
    path = tmp_path / "cup_mm.stl"
    trimesh.creation.cylinder(radius=40.0, height=90.0).export(path)
    with pytest.raises(ValueError, match=r"cup_mm\.stl: the object is .* --units mm"):
        load_target(mesh_file=path)
    name, mesh = load_target(mesh_file=path, units="mm")
    assert name == "cup_mm" and mesh.extents.max() == pytest.approx(0.09)
    with pytest.raises(ValueError, match="exactly one"):
        load_target("mug", path)


def test_the_log_holds_the_options_and_resuming_returns_them(logged_folder, cup_mesh,
                                                             monkeypatch):
    folder, options = logged_folder
    run = logged_run(folder)
    assert run["cli"] == options.to_dict()
    assert run["mesh_sha256"] is not None and run["spec"]["object"] == "cup"
    assert ExploreOptions.resumed(folder) == options
    # options given again are compared with the logged ones, paths after resolving
    monkeypatch.chdir(cup_mesh.parent)
    assert ExploreOptions.resumed(folder, {"seed": 2, "mesh": "cup.stl"}) == options


def test_resuming_with_other_options_is_refused_naming_each(logged_folder):
    folder, _ = logged_folder
    with pytest.raises(ValueError, match=r"refusing to resume with different options: "
                                         r"--seed 3 \(log: 2\); --strategy 'atlas-poke'"):
        ExploreOptions.resumed(folder, {"seed": 3, "strategy": "atlas-poke"})


def test_a_resume_compares_the_settings(logged_folder):
    folder, options = logged_folder
    assert options.settings == ()
    assert ExploreOptions.resumed(folder, {"settings": []}) == options
    with pytest.raises(ValueError, match=r"--set \['gp.noise_camera=1e-05'\] \(log: \[\]\)"):
        ExploreOptions.resumed(folder, {"settings": ["gp.noise_camera=1e-05"]})


def test_resuming_refuses_a_changed_mesh_file(tmp_path):
    mesh_file = tmp_path / "box.stl"
    trimesh.creation.box(extents=(0.06, 0.05, 0.04)).export(mesh_file)
    folder = tmp_path / "run"
    options = ExploreOptions(mesh=mesh_file, strategy="random", **QUICK)
    prepare_run(options, folder).run()
    trimesh.creation.box(extents=(0.06, 0.05, 0.05)).export(mesh_file)
    with pytest.raises(ValueError, match=r"box\.stl changed since the run began"):
        prepare_run(ExploreOptions.resumed(folder), folder, resume=True)


def test_a_log_of_another_writer_cannot_be_resumed_as_options(tmp_path):
    from gpatlas.eval.run import RunSpec, run_simulated
    from gpatlas.sim.objects import make_object

    spec = ExploreOptions(object_name="bowl", strategy="random", **QUICK).run_spec()
    run_simulated(RunSpec("bowl", "random", spec.preset), make_object("bowl"), tmp_path)
    with pytest.raises(ValueError, match="not written by `gpatlas explore`"):
        ExploreOptions.resumed(tmp_path)


@pytest.mark.filterwarnings("ignore:.*the initial view lies a median")  # a sphere, not a bowl
def test_the_initial_cloud_is_scaled_cleaned_and_reported(tmp_path):
    rng = np.random.default_rng(0)
    d = rng.normal(size=(400, 3))
    cloud = 40.0 * d / np.linalg.norm(d, axis=1, keepdims=True)  # millimetres
    cloud[:3] = cloud[3]  # duplicates, dropped with a warning
    path = tmp_path / "view.xyz"
    write_cloud(path, cloud)
    options = ExploreOptions(object_name="bowl", initial_cloud=path, units="mm")
    with pytest.warns(UserWarning, match=r"view\.xyz: kept \d+ of 400 points"):
        run = prepare_run(options, tmp_path / "run")
    assert run.initial_cloud.shape[0] < 400
    np.testing.assert_allclose(np.linalg.norm(run.initial_cloud, axis=1), 0.04)
    assert run.run_info["cli"] == options.to_dict() and run.run_info["mesh_sha256"] is None
    assert run.run_info["initial_cloud_cleaning"]["n_in"] == 400


def test_the_initial_cloud_loses_its_flying_pixels_and_a_resume_keeps_the_rule(
        tmp_path, flying_mug_view):
    path, eye = flying_mug_view
    rule = {"flying_jump": "10mm", "camera_at": tuple(eye)}
    flying = {}
    for name, extra in (("with", rule), ("without", {})):
        options = ExploreOptions(object_name="mug", initial_cloud=path, units="mm", **extra,
                                 **QUICK)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # what the cleaning dropped
            run = prepare_run(options, tmp_path / name)
            run.run()
        flying[name] = run.run_info["initial_cloud_cleaning"]["flying"]
    assert flying["with"] > 10 and flying["without"] == 0
    resumed = ExploreOptions.resumed(tmp_path / "with", rule)
    assert (resumed.flying_jump, resumed.camera_at) == (rule["flying_jump"], rule["camera_at"])
    with pytest.raises(ValueError, match="--camera-at"):
        ExploreOptions.resumed(tmp_path / "with", {"camera_at": (0.0, 0.0, 0.0)})


def test_explore_warns_when_the_initial_cloud_is_not_on_the_object(tmp_path):
    from gpatlas.sim.objects import make_object

    view = trimesh.sample.sample_surface(make_object("bowl"), 400, seed=0)[0]
    for name, points, warned in (("on.xyz", view, False),
                                 ("off.xyz", view + np.array([0.0, 0.0, 0.5]), True)):
        write_cloud(tmp_path / name, points)
        options = ExploreOptions(object_name="bowl", initial_cloud=tmp_path / name)
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            prepare_run(options, tmp_path / name.replace(".xyz", ""))
        off = [str(w.message) for w in said if "lies a median" in str(w.message)]
        assert len(off) == warned, (name, off)
    assert off[0].startswith(f"{tmp_path / 'off.xyz'}: the initial view lies a median 4")


@pytest.mark.parametrize(("text", "metres"), [("3mm", 0.003), ("3 mm", 0.003), ("0.3cm", 0.003),
                                              ("0.003", 0.003), ("0.003m", 0.003), (0.004, 0.004),
                                              ("2.5e-3", 0.0025)])
def test_tolerances_are_read_in_metres(text, metres):
    assert parse_length(text) == pytest.approx(metres)


@pytest.mark.parametrize("text", ["3 inches", "mm", "-3mm", "", "3mmm"])
def test_a_bad_tolerance_names_the_option(text):
    with pytest.raises(ValueError, match="--tolerance must be a length such as 3mm"):
        parse_length(text)


def test_the_goal_options():
    stop = get_preset("default").stop
    assert stop.tolerance_m == 0.005 and stop.goal().is_tolerance
    paper = get_preset("paper").stop
    assert paper.tolerance_m is None and paper.goal().describe() == "variance target 0.1"
    tol = stop_with(stop, tolerance="4mm")
    assert tol.tolerance_m == pytest.approx(0.004) and tol.goal().is_tolerance
    # a variance target given makes V_max the goal again
    back = stop_with(tol, variance_target=0.2)
    assert back.tolerance_m is None and back.goal().describe() == "variance target 0.2"
    with pytest.raises(ValueError, match="either --tolerance or --variance-target"):
        stop_with(stop, variance_target=0.2, tolerance="3mm")
    with pytest.raises(ValueError, match=r"--tolerance: StopCriteria.tolerance_m must be"):
        stop_with(stop, tolerance="0mm")
    spec = ExploreOptions(object_name="mug", tolerance="3mm").run_spec()
    assert spec.preset.stop.tolerance_m == pytest.approx(0.003)
