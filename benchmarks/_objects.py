"""The objects the benchmarks measure: every built-in object, then every scanned one in
``../shared/data/scanned`` beside the checkout (millimetres) where that folder exists; the
per-view table of the initial-view benchmarks; and the camera noise a model assumes.

Imported by the benchmark scripts (run as ``python benchmarks/NAME.py``, which puts this
folder on the import path)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpatlas.gp.shape import SOURCES
from gpatlas.sim.objects import builtin_objects, load_object, make_object

SCANNED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "scanned"


def evaluation_objects(scanned: Path = SCANNED):
    """``(group, name, mesh)`` for each object; ``group`` is ``built-in`` or ``scanned``."""
    for name in builtin_objects():
        yield "built-in", name, make_object(name)
    for path in sorted(scanned.glob("*.stl")) if scanned.exists() else []:
        yield "scanned", path.stem, load_object(str(path), units="mm")


def per_view_table(rows, columns) -> list[str]:
    """Markdown lines: one row per (object, seed) of ``rows`` (dicts with ``object``, ``seed``,
    ``nn_mm``, ``z``), its cells "mean_nn mm / z_rms" in the order of ``rows``, under
    ``columns`` (one header per cell)."""
    lines = ["| object | seed | " + " | ".join(columns) + " |",
             "|---|---|" + "---|" * len(columns)]
    for name, seed in dict.fromkeys((r["object"], r["seed"]) for r in rows):
        cells = [f"{r['nn_mm']:.2f} / {r['z']:.2f}" for r in rows
                 if (r["object"], r["seed"]) == (name, seed)]
        lines.append(f"| {name} | {seed} | " + " | ".join(cells) + " |")
    return lines


def assumed_camera_noise_m(model) -> float:
    """The camera noise ``model`` assumes along the normal, √(a ρ) / ‖∇μ‖ (metres), median
    over its camera points (each with its own ρ when the noise is given in metres)."""
    camera = model.sources_ == SOURCES.index("camera")
    gp = model.gp_
    gradient = np.linalg.norm(model.gradient(model.frame_.to_metres(gp.X_[camera])), axis=1)
    return float(np.median(np.sqrt(gp.amplitude_ * gp.noise_[camera]) / gradient))
