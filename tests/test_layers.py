"""The layer rules of docs/design.md, checked by import-linter against the contracts in
pyproject.toml (``[tool.importlinter]``): the explorer never imports the simulator, the
metrics or the reports, and so on. Indirect imports count."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _lint(src: Path, config: Path) -> subprocess.CompletedProcess:
    """Run import-linter on the package under ``src`` (a subprocess, so that ``gpatlas`` is
    imported from ``src`` and not from the installed copy)."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    code = ("import sys; from importlinter.cli import lint_imports; "
            f"sys.exit(lint_imports(config_filename={str(config)!r}, no_cache=True, "
            "no_logo=True))")
    return subprocess.run([sys.executable, "-c", code], cwd=src.parent, env=env,
                          capture_output=True, text=True, timeout=300)


def test_import_contracts_are_kept():
    run = _lint(ROOT / "src", ROOT / "pyproject.toml")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "BROKEN" not in run.stdout and "KEPT" in run.stdout


@pytest.mark.parametrize(("module", "forbidden"), [
    ("explore/loop.py", "import gpatlas.sim.objects"),       # explorer → ground truth
    ("explore/strategies.py", "import gpatlas.eval.metrics"),
    ("sim/probe.py", "import gpatlas.explore.loop"),          # sim and explore are siblings
    ("gp/regression.py", "import gpatlas.atlas.planner"),     # upward
    ("report/data.py", "import gpatlas.sim.camera"),
    ("eval/metrics.py", "import gpatlas.cli"),
])
def test_a_violating_import_breaks_a_contract(tmp_path, module, forbidden):
    src = tmp_path / "src"
    shutil.copytree(ROOT / "src" / "gpatlas", src / "gpatlas",
                    ignore=shutil.ignore_patterns("__pycache__"))
    path = src / "gpatlas" / module
    path.write_text(path.read_text() + f"\n{forbidden}  # injected by the test\n")
    run = _lint(src, ROOT / "pyproject.toml")
    assert run.returncode != 0
    assert "BROKEN" in run.stdout
    assert forbidden.split()[-1] in run.stdout, run.stdout
