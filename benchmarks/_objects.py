"""The objects the benchmarks measure: every built-in object, then every scanned one in
``../shared/data/scanned`` beside the checkout (millimetres) where that folder exists.

Imported by the benchmark scripts (run as ``python benchmarks/NAME.py``, which puts this
folder on the import path)."""

from __future__ import annotations

from pathlib import Path

from gpatlas.sim.objects import builtin_objects, load_object, make_object

SCANNED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "scanned"


def evaluation_objects(scanned: Path = SCANNED):
    """``(group, name, mesh)`` for each object; ``group`` is ``built-in`` or ``scanned``."""
    for name in builtin_objects():
        yield "built-in", name, make_object(name)
    for path in sorted(scanned.glob("*.stl")) if scanned.exists() else []:
        yield "scanned", path.stem, load_object(str(path), units="mm")
