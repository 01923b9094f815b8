"""Command-line contract: --help everywhere, exit code 2 with one line on bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from gpatlas.cli import app
from gpatlas.perception.io import write_cloud

runner = CliRunner()


def _sphere_cloud(path, n=300, radius=0.05, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    write_cloud(path, radius * d + [0.4, 0.0, 0.1])
    return path


def _bad(args):
    result = runner.invoke(app, args)
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = [line for line in result.output.strip().splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    return lines[0]


@pytest.mark.parametrize("command", ["fit", "plan", "explore", "objects"])
def test_every_command_has_help(command):
    result = runner.invoke(app, [command, "--help"])
    assert result.exit_code == 0
    assert "Usage" in result.output


def test_explore_unknown_object_lists_the_valid_ones(tmp_path):
    line = _bad(["explore", "--object", "teapot", "--out", str(tmp_path / "r")])
    assert "teapot" in line and "mug" in line and "bowl" in line


def test_explore_missing_mesh_file(tmp_path):
    line = _bad(["explore", "--mesh", str(tmp_path / "nope.stl"), "--out", str(tmp_path / "r")])
    assert "nope.stl" in line


def test_explore_millimetre_mesh_given_as_metres(tmp_path):
    import trimesh

    mesh_file = tmp_path / "cup_mm.stl"
    trimesh.creation.cylinder(radius=40.0, height=90.0).export(mesh_file)  # millimetres
    line = _bad(["explore", "--mesh", str(mesh_file), "--out", str(tmp_path / "r")])
    assert "cup_mm.stl" in line and "--units mm" in line
    assert not (tmp_path / "r").exists()


def test_explore_wrong_units(tmp_path):
    line = _bad(["explore", "--object", "mug", "--units", "cm", "--out", str(tmp_path / "r")])
    assert "cm" in line


@pytest.mark.parametrize("value", ["0", "-0.5"])
def test_explore_non_positive_variance_target(tmp_path, value):
    line = _bad(["explore", "--object", "mug", "--max-variance", value,
                 "--out", str(tmp_path / "r")])
    assert "max-variance" in line


def test_explore_unknown_strategy(tmp_path):
    line = _bad(["explore", "--object", "mug", "--strategy", "psychic",
                 "--out", str(tmp_path / "r")])
    assert "psychic" in line and "atlas-slide" in line


def test_explore_takes_the_flying_pixel_rule_with_the_camera_position(tmp_path):
    cloud = _sphere_cloud(tmp_path / "view.xyz")
    args = ["explore", "--object", "mug", "--initial-cloud", str(cloud), "--out",
            str(tmp_path / "r"), "--flying-jump", "10mm"]
    assert "needs the camera's position: give --camera-at" in _bad(args)  # an XYZ file
    assert "--camera-at must be 3 finite" in _bad([*args, "--camera-at", "0", "nan", "1"])
    assert not (tmp_path / "r").exists()


def test_explore_needs_a_run_folder():
    line = _bad(["explore", "--object", "mug"])
    assert "--out DIR" in line and "--resume DIR" in line


def test_explore_resumes_in_its_own_folder(tmp_path):
    line = _bad(["explore", "--resume", str(tmp_path / "a"), "--out", str(tmp_path / "b")])
    assert "differ" in line and "--resume" in line


def test_explore_resume_without_a_log(tmp_path):
    line = _bad(["explore", "--resume", str(tmp_path)])
    assert "session.sqlite" in line and "no session log" in line


def test_fit_writes_a_mesh_of_the_cloud(tmp_path):
    cloud = _sphere_cloud(tmp_path / "sphere.pcd")
    out = tmp_path / "surface.ply"
    result = runner.invoke(app, ["fit", "--cloud", str(cloud), "--out", str(out),
                                 "--resolution", "32"])
    assert result.exit_code == 0, result.output
    import trimesh

    mesh = trimesh.load(out)
    r = np.linalg.norm(mesh.vertices - [0.4, 0.0, 0.1], axis=1)
    assert abs(np.median(r) - 0.05) < 0.002


def test_fit_bad_cloud_file(tmp_path):
    bad = tmp_path / "cloud.pcd"
    bad.write_text("this is not a pcd file\n")
    line = _bad(["fit", "--cloud", str(bad), "--out", str(tmp_path / "s.ply")])
    assert "cloud.pcd" in line
    assert not (tmp_path / "s.ply").exists()


def test_plan_json_contract(tmp_path):
    rng = np.random.default_rng(1)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    half = 0.05 * d[d[:, 0] > 0] + [0.4, 0.0, 0.1]  # only one side seen
    cloud = tmp_path / "half.xyz"
    write_cloud(cloud, half)
    result = runner.invoke(app, ["plan", "--cloud", str(cloud), "--json", "--seed", "2"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["status"] == "solution"
    points = np.asarray(data["path"]["points"])
    normals = np.asarray(data["path"]["normals"])
    assert points.shape[1] == 3 and normals.shape == points.shape
    assert len(data["path"]["variances"]) == len(points) == len(data["path"]["radii"])
    assert data["path"]["variances"][-1] > 0.1 * data["amplitude"]  # V_max is relative
    # The path is in the cloud's frame (metres), near the sphere.
    r = np.linalg.norm(points - [0.4, 0.0, 0.1], axis=1)
    assert np.all(np.abs(r - 0.05) < 0.02)
    assert {"n_charts", "time_s"} <= data.keys()


def test_plan_rejects_non_positive_target(tmp_path):
    cloud = _sphere_cloud(tmp_path / "s.xyz")
    _bad(["plan", "--cloud", str(cloud), "--max-variance", "0"])


@pytest.mark.parametrize("command", ["plan", "explore", "benchmark"])
def test_the_variance_target_option_keeps_its_old_name_as_an_alias(tmp_path, command):
    result = runner.invoke(app, [command, "--help"], terminal_width=200)
    assert result.exit_code == 0
    assert "--variance-target" in result.output and "--max-variance" in result.output
    cloud = _sphere_cloud(tmp_path / "s.xyz")
    args = {"plan": ["--cloud", str(cloud)],
            "explore": ["--object", "mug", "--out", str(tmp_path / "r")],
            "benchmark": ["--objects", "mug", "--out", str(tmp_path / "c")]}[command]
    line = _bad([command, *args, "--variance-target", "-0.5"])
    assert "StopCriteria.variance_target must be > 0, got -0.5" in line  # one validator
    assert not (tmp_path / "r").exists() and not (tmp_path / "c").exists()


@pytest.mark.parametrize("command", ["explore", "benchmark", "plan", "fit"])
def test_a_bad_set_option_is_refused_before_anything_is_written(tmp_path, command):
    cloud = _sphere_cloud(tmp_path / "s.xyz")
    args = {"explore": ["--object", "mug", "--out", str(tmp_path / "r")],
            "benchmark": ["--objects", "mug", "--out", str(tmp_path / "c")],
            "plan": ["--cloud", str(cloud), "--out", str(tmp_path / "p.json")],
            "fit": ["--cloud", str(cloud), "--out", str(tmp_path / "f.ply")]}[command]
    line = _bad([command, *args, "--set", "gp.noise_camera=0"])
    assert "--set: GPParams.noise_camera must be > 0, got 0" in line
    assert not any((tmp_path / n).exists() for n in ("r", "c", "p.json", "f.ply"))


def test_plan_and_fit_use_the_set_option(tmp_path):
    cloud = _sphere_cloud(tmp_path / "s.xyz")
    plans = {}
    for noise in ("0.001", "0.0001"):
        result = runner.invoke(app, ["plan", "--cloud", str(cloud), "--json", "--set",
                                     f"gp.noise_camera={noise}"])
        assert result.exit_code == 0, result.output
        plans[noise] = json.loads(result.output.strip().splitlines()[-1])
    assert plans["0.001"]["amplitude"] != plans["0.0001"]["amplitude"]  # another model
    vertices = {}
    for extra in ([], ["--set", "surface.resolution=20"]):
        result = runner.invoke(app, ["fit", "--cloud", str(cloud), "--out",
                                     str(tmp_path / "f.ply"), *extra])
        assert result.exit_code == 0, result.output
        vertices[len(extra)] = json.loads(result.output.strip().splitlines()[-1])["vertices"]
    assert 0 < vertices[2] < vertices[0] / 4  # a 20³ grid instead of the preset's 64³


def test_plan_solves_for_the_variance_target_under_either_name(tmp_path):
    rng = np.random.default_rng(1)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cloud = tmp_path / "half.xyz"
    write_cloud(cloud, 0.05 * d[d[:, 0] > 0] + [0.4, 0.0, 0.1])
    plans = {}
    for flag in ("--variance-target", "--max-variance"):
        result = runner.invoke(app, ["plan", "--cloud", str(cloud), "--json", "--seed", "2",
                                     flag, "0.3"])
        assert result.exit_code == 0, result.output
        plans[flag] = json.loads(result.output)
        plans[flag].pop("time_s")
    assert plans["--variance-target"] == plans["--max-variance"]
    assert "variance target 0.3" in plans["--variance-target"]["message"]


def _fresh_python(code: str) -> str:
    """stdout of ``code`` in a new interpreter (this one has imported everything already)."""
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, env=env).stdout


def test_objects_prints_the_stored_sizes_without_building_a_mesh():
    from gpatlas.sim.catalogue import CATALOGUE, describe

    out = _fresh_python(
        "import sys\nfrom gpatlas.cli import app\n"
        "try:\n    app(['objects'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('manifold3d', 'trimesh', 'numpy', 'scipy', 'plotly', "
        "'matplotlib') if m in sys.modules))")
    lines = out.strip().splitlines()
    assert lines[:-1] == [describe(name) for name in sorted(CATALOGUE)]
    assert lines[-1] == "[]"  # nothing heavy imported


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one CPU: BLAS has one thread anyway")
def test_the_single_blas_thread_reaches_libraries_loaded_after_the_callback():
    out = _fresh_python(
        "from gpatlas.cli import main\nmain()\nimport scipy.linalg\n"
        "from threadpoolctl import threadpool_info\n"
        "print(max(i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'))")
    assert out.strip() == "1"


def test_a_run_without_a_report_imports_no_plotting_library():
    out = _fresh_python(
        "import sys\nimport gpatlas.cli, gpatlas.eval.run, gpatlas.eval.benchmark, "
        "gpatlas.eval.options\n"
        "print(sorted(m for m in ('plotly', 'matplotlib') if m in sys.modules))")
    assert out.strip() == "[]"



def test_normals_option_sets_the_probe_and_explorer_and_is_kept_for_a_resume():
    from gpatlas.cli import _benchmark_command
    from gpatlas.eval.options import ExploreOptions

    options = ExploreOptions(object_name="bowl", normals=True)
    preset = options.run_spec().preset
    assert preset.probe.report_normals and preset.explorer.use_normals
    plain = ExploreOptions(object_name="bowl").run_spec().preset
    assert not plain.probe.report_normals and not plain.explorer.use_normals
    assert ExploreOptions(**options.to_dict()) == options  # what the log stores and reads
    assert _benchmark_command({"seeds": "0", "normals": ""}).endswith("--seeds 0 --normals")
    assert "--normals" not in _benchmark_command({"seeds": "0", "normals": None})


def test_benchmark_command_repeats_the_set_option():
    from gpatlas.cli import _benchmark_command

    command = _benchmark_command({"seeds": "0", "set": ["gp.noise_camera=1e-5", "a.b=x y"]})
    assert command.endswith("--seeds 0 --set gp.noise_camera=1e-5 --set 'a.b=x y'")
