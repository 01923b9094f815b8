"""The README's library snippet runs as written (on a synthetic partial view)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gpatlas.geometry import ellipsoid_view

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_library_snippet_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "no python block in the README"
    scope = {"cloud_in_metres": ellipsoid_view(np.random.default_rng(0), 300)}
    for block in blocks:
        exec(compile(block, str(README), "exec"), scope)
    assert scope["plan"].status in ("solution", "converged", "budget", "failed")
    assert scope["plan"].goal.tolerance_m == 0.005
