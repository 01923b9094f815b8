"""Calibration of the shape model on initial camera views (issue #12), fixed vs estimated
hyperparameters.

Run ``python benchmarks/bench_calibration.py [--seeds S]``: prints a markdown report and writes
``benchmarks/results/bench_calibration.md``.

For every built-in object and every scanned object in ``../shared/data/scanned`` (where that
folder exists; millimetres), and every seed: the simulated depth camera's view (the campaigns'
camera), the default preset's shape model fitted to it with ``hyperparameters="fixed"``
(amplitude 1: the model before issue #12) and ``"ml"`` (the default), and at 5,000 samples of
the true surface the two calibration measures of result.json: ``z_rms`` (RMS of μ/σ; 1 for a
calibrated model) and ``ci95_coverage`` (share with |μ| ≤ 1.96 σ; 0.95 for a calibrated model).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from gpatlas.eval.metrics import ci95_coverage, sample_surface, z_rms
from gpatlas.gp.shape import GPParams, ShapeModel
from gpatlas.sim.camera import DepthCamera
from gpatlas.sim.objects import builtin_objects, load_object, make_object

SCANNED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "scanned"


def objects():
    for name in builtin_objects():
        yield "built-in", name, make_object(name)
    for path in sorted(SCANNED.glob("*.stl")) if SCANNED.exists() else []:
        yield "scanned", path.stem, load_object(str(path), units="mm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    rows = []
    for group, name, mesh in objects():
        truth = sample_surface(mesh, 5000, np.random.default_rng(12345))
        for seed in range(args.seeds):
            cloud = DepthCamera().capture(mesh, np.random.default_rng(seed))
            for mode in ("fixed", "ml"):
                model = ShapeModel(GPParams(hyperparameters=mode)).fit(cloud)
                f, v = model.value_and_variance(truth)
                rows.append((group, name, seed, mode, z_rms(f, np.sqrt(v)),
                             ci95_coverage(f, np.sqrt(v)), model.gp_.amplitude_))
    lines = ["# Calibration on initial camera views", "",
             f"{args.seeds} seeds per object; 5,000 true-surface points per object.", "",
             "| objects | hyperparameters | views | z_rms median [min, max] | "
             "ci95_coverage mean [min, max] | amplitude median |", "|---|---|---|---|---|---|"]
    for group in ("built-in", "scanned"):
        for mode in ("fixed", "ml"):
            sel = [r for r in rows if r[0] == group and r[3] == mode]
            if not sel:
                continue
            z = np.array([r[4] for r in sel])
            c = np.array([r[5] for r in sel])
            a = np.array([r[6] for r in sel])
            lines.append(f"| {group} | {mode} | {len(sel)} | {np.median(z):.2f} "
                         f"[{z.min():.2f}, {z.max():.2f}] | {c.mean():.3f} "
                         f"[{c.min():.2f}, {c.max():.2f}] | {np.median(a):.2g} |")
    lines += ["", "Per view (ml):", "", "| object | seed | z_rms | ci95_coverage |",
              "|---|---|---|---|"]
    lines += [f"| {r[1]} | {r[2]} | {r[4]:.2f} | {r[5]:.2f} |" for r in rows if r[3] == "ml"]
    text = "\n".join(lines) + "\n"
    print(text)
    (Path(__file__).resolve().parent / "results" / "bench_calibration.md").write_text(text)


if __name__ == "__main__":
    main()
