"""The command line on the real-robot path (issue #13): one-line usage errors, run folders
that refuse to be clobbered or shared, sensor clouds, surfaces and reports from a log."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gpatlas.cli import app

runner = CliRunner()


def _bad(args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = [line for line in result.output.strip().splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    return lines[0]


def _ok(args) -> str:
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


# ------------------------------------------------------------------ usage errors
@pytest.mark.parametrize(("args", "expected"), [
    (["fit", "--bogus"], "No such option: --bogus"),
    (["fit", "--cloud"], "'--cloud' requires an argument"),
    (["fit", "--out", "x.ply"], "Missing option '--cloud'"),
    (["teleport"], "No such command 'teleport'"),
    (["explore", "--seed", "abc", "--out", "r"], "Invalid value for '--seed'"),
])
def test_usage_errors_are_one_line(args, expected):
    line = _bad(args)
    assert line.startswith("gpatlas: error: ") and expected in line


def test_no_arguments_still_shows_the_help():
    result = runner.invoke(app, [])
    assert "Usage" in result.output and "explore" in result.output


# ------------------------------------------------------------------ run folders
def test_out_at_a_file_or_under_a_file_is_one_line(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    assert "exists and is not a folder" in _bad(["explore", "--object", "mug", "--out", f])
    assert f"{f} is a file, not a folder" in _bad(["explore", "--object", "mug", "--out",
                                                   f / "run"])
    assert f.read_text() == "x"


def test_out_in_a_read_only_folder_is_one_line(tmp_path, monkeypatch):
    import gpatlas.folders.run as run_folder

    # (root may write anywhere, so the check is made to see a read-only folder)
    monkeypatch.setattr(run_folder, "_writable", lambda folder: False)
    (tmp_path / "ro").mkdir()
    assert "folder is not writable" in _bad(["explore", "--object", "mug", "--out",
                                             tmp_path / "ro"])


def test_os_errors_are_one_line(tmp_path, monkeypatch):
    def denied(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", denied)
    line = _bad(["explore", "--object", "mug", "--out", tmp_path / "new" / "run"])
    assert line == f"gpatlas: error: {tmp_path / 'new' / 'run'}: Permission denied"


def test_a_fresh_out_into_a_run_folder_is_refused(tmp_path):
    (tmp_path / "session.sqlite").write_bytes(b"")
    line = _bad(["explore", "--object", "mug", "--out", tmp_path])
    assert "holds a run already" in line and "--resume" in line and "--overwrite" in line
    assert "--overwrite replaces a run" in _bad(["explore", "--resume", tmp_path,
                                                 "--overwrite"])


QUICK = ["explore", "--object", "mug", "--max-touches", "1", "--history-resolution", "0",
         "--resolution", "16", "--no-report"]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("quick") / "run"
    _ok([*QUICK, "--out", folder])
    return folder


def test_overwrite_replaces_the_run(quick_run, tmp_path):
    import shutil

    folder = tmp_path / "run"
    shutil.copytree(quick_run, folder)
    (folder / "frames.npz").write_bytes(b"stale")  # a file the new run does not write
    _ok([*QUICK, "--out", folder, "--overwrite", "--seed", "1"])
    assert not (folder / "frames.npz").exists()
    assert json.loads((folder / "result.json").read_text())["seed"] == 1


HOLDER = textwrap.dedent("""
    import sys, time
    from gpatlas.explore.session import lock_session
    lock = lock_session(sys.argv[1])
    print("locked", flush=True)
    time.sleep(120)
""")


def test_a_second_resume_of_a_folder_in_use_exits_2(quick_run):
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(quick_run / "session.sqlite")],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        line = _bad(["explore", "--resume", quick_run])
        assert f"{quick_run}: in use by process {proc.pid}" in line
        line = _bad([*QUICK, "--out", quick_run, "--overwrite"])
        assert f"in use by process {proc.pid}" in line
        assert (quick_run / "result.json").exists()  # nothing was replaced
    finally:
        proc.kill()
        proc.wait()
