"""End to end without Embree (ARM machines: Apple Silicon, Jetson have no ``embreex`` wheel):
``gpatlas explore`` falls back on trimesh's pure-numpy ray intersector (which needs ``rtree``,
a declared dependency) and gives the same exploration."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

_RUN = """
import sys
if {block}:
    sys.modules["embreex"] = None                    # import embreex -> ImportError
    sys.modules["trimesh.ray.ray_pyembree"] = None
from gpatlas.cli import app
sys.argv = ["gpatlas", *{args!r}]
app()
"""


def _explore(out, block: bool) -> tuple[dict, str]:
    args = ["explore", "--object", "mug", "--out", str(out), "--max-touches", "2",
            "--no-report", "--history-resolution", "0", "--resolution", "32"]
    run = subprocess.run([sys.executable, "-c", _RUN.format(block=block, args=args)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    return json.loads((out / "result.json").read_text()), run.stderr


def test_explore_without_embree_matches_the_embree_run(tmp_path):
    pytest.importorskip("embreex")  # the reference run needs it
    slow, stderr = _explore(tmp_path / "no_embree", block=True)
    assert "embreex is not installed" in stderr and "falling back" in stderr
    fast, stderr = _explore(tmp_path / "embree", block=False)
    assert "embreex" not in stderr
    assert slow["touches"] >= 1 and slow["contacts"] > 0
    for key, value in fast.items():
        if key.startswith("time_") or key == "wall_time_s" or isinstance(value, dict | list):
            continue
        if isinstance(value, float):
            assert math.isclose(slow[key], value, rel_tol=1e-9, abs_tol=1e-12), key
        else:
            assert slow[key] == value, key
