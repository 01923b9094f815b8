"""Calibration and error of the shape model on initial camera views (issue #12): fixed vs
estimated hyperparameters, and the camera-noise bound of the estimate.

Run ``python benchmarks/bench_calibration.py [--seeds S]``: prints a markdown report and writes
``benchmarks/results/bench_calibration.md``.

For every built-in object and every scanned object in ``../shared/data/scanned`` (where that
folder exists; millimetres), and every seed: the simulated depth camera's view (the campaigns'
camera, 1 mm depth noise) and the default preset's shape model fitted to it with
``hyperparameters="fixed"`` (amplitude 1: the model before issue #12, camera noise 0.01) and
``"ml"`` with the camera noise ratio bounded below by 0.01 (the bound before), 0.001 (the
default) and 0.0001 (the touch bound half of it each time), and ``"ml"`` with the camera
noise given in metres instead (``noise_camera_m`` = 1 mm, the simulated camera's), and
``"ml"`` with the thin-plate R allowed up to 12 × the span instead of 3 × (the estimate sits at
its upper bound: does the bound matter?). Measured at 5,000 samples of the
true surface: ``z_rms`` (RMS of μ/σ; 1 for a calibrated model) and ``ci95_coverage`` (share
with |μ| ≤ 1.96 σ; 0.95 for a calibrated model); ``mean_nn_m`` of the extracted surface
(result.json's definition); and the camera noise the model assumes, in millimetres along the
normal: √(ρ a) / ‖∇μ‖, median over the camera points.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from _objects import assumed_camera_noise_m, evaluation_objects, per_view_table
from gpatlas.eval.metrics import ci95_coverage, sample_surface, surface_metrics, z_rms
from gpatlas.gp.shape import GPParams, ShapeModel
from gpatlas.gp.surface import SurfaceParams, extract_surface
from gpatlas.sim.camera import DepthCamera

#: (label, hyperparameters, camera noise ratio, camera noise in metres or None, other
#: GPParams); the touch ratio is half the camera's.
VARIANTS = (("fixed 0.01", "fixed", 0.01, None, {}), ("ml ≥ 0.01", "ml", 0.01, None, {}),
            ("ml ≥ 0.001 (default)", "ml", 0.001, None, {}),
            ("ml ≥ 0.0001", "ml", 0.0001, None, {}), ("ml, camera 1 mm", "ml", 0.001, 0.001, {}),
            ("ml, R ≤ 12 × span", "ml", 0.001, None, {"R_max_span_factor": 12.0}))


def measure(mesh, cloud, truth, mode, noise, noise_m, other) -> dict:
    # (no touches here: the touch bounds only have to be consistent)
    model = ShapeModel(GPParams(hyperparameters=mode, noise_camera=noise, noise_touch=noise / 2,
                                noise_touch_max=max(noise / 2, GPParams().noise_touch_max),
                                noise_camera_m=noise_m, **other)).fit(cloud)
    f, v = model.value_and_variance(truth)
    surface = extract_surface(model, SurfaceParams())
    recon = sample_surface(surface, 5000, np.random.default_rng(0))
    return {"z": z_rms(f, np.sqrt(v)), "cov": ci95_coverage(f, np.sqrt(v)),
            "nn_mm": surface_metrics(recon, truth).mean_nn_m * 1e3,
            "noise_mm": assumed_camera_noise_m(model) * 1e3, "a": model.gp_.amplitude_,
            "R": model.gp_.kernel.params().get("R", np.nan)}


def r_bound_lines(rows, default: str, wide: str) -> list[str]:
    """How far the wider R bound moves the estimate, mean_nn and z_rms, view by view."""
    pairs = [(r, q) for r in rows if r["variant"] == default for q in rows
             if q["variant"] == wide and (q["object"], q["seed"]) == (r["object"], r["seed"])]
    if not pairs:
        return []
    ratio = np.array([q["R"] / r["R"] for r, q in pairs])
    dnn = np.array([q["nn_mm"] - r["nn_mm"] for r, q in pairs])
    dz = np.array([q["z"] - r["z"] for r, q in pairs])
    return ["", f"R allowed up to 12 × the span: the estimate is {np.median(ratio):.2f} × the "
            f"default's (median; range {ratio.min():.2f}–{ratio.max():.2f}); mean_nn changes by "
            f"{dnn.min():+.2f} to {dnn.max():+.2f} mm (lower on "
            f"{int(np.sum(dnn < 0))} of {len(pairs)} views), z_rms by {dz.min():+.2f} to "
            f"{dz.max():+.2f}."]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    rows = []
    for group, name, mesh in evaluation_objects():
        truth = sample_surface(mesh, 5000, np.random.default_rng(12345))
        for seed in range(args.seeds):
            cloud = DepthCamera().capture(mesh, np.random.default_rng(seed))
            for label, mode, noise, noise_m, other in VARIANTS:
                rows.append({"group": group, "object": name, "seed": seed, "variant": label,
                             **measure(mesh, cloud, truth, mode, noise, noise_m, other)})
            print(name, seed, flush=True)
    lines = ["# Calibration and error on initial camera views", "",
             f"{args.seeds} seeds per object; 5,000 true-surface points per object.", "",
             "| objects | model | views | z_rms median [min, max] | "
             "ci95_coverage mean [min, max] | mean_nn mm mean | camera noise mm median | "
             "amplitude median |", "|---|---|---|---|---|---|---|---|"]
    for group in ("built-in", "scanned"):
        for label, *_ in VARIANTS:
            sel = [r for r in rows if r["group"] == group and r["variant"] == label]
            if not sel:
                continue
            z, c = np.array([r["z"] for r in sel]), np.array([r["cov"] for r in sel])
            lines.append(f"| {group} | {label} | {len(sel)} | {np.median(z):.2f} "
                         f"[{z.min():.2f}, {z.max():.2f}] | {c.mean():.3f} "
                         f"[{c.min():.2f}, {c.max():.2f}] | "
                         f"{np.mean([r['nn_mm'] for r in sel]):.2f} | "
                         f"{np.median([r['noise_mm'] for r in sel]):.2f} | "
                         f"{np.median([r['a'] for r in sel]):.2g} |")
    before, now = "ml ≥ 0.01", VARIANTS[2][0]
    pairs = [(r, q) for r in rows if r["variant"] == before for q in rows
             if q["variant"] == now and (q["object"], q["seed"]) == (r["object"], r["seed"])]
    better = sum(q["nn_mm"] < r["nn_mm"] for r, q in pairs)
    lines += ["", f"mean_nn with the default bound (0.001) below that with 0.01 on {better} of "
              f"{len(pairs)} views."]
    metres = [(r, q) for r in rows if r["variant"] == now for q in rows
              if q["variant"] == VARIANTS[4][0] and (q["object"], q["seed"]) == (r["object"],
                                                                               r["seed"])]
    better = sum(q["nn_mm"] < r["nn_mm"] for r, q in metres)
    lines += ["", f"mean_nn with the camera noise given as 1 mm (the simulated camera's) below "
              f"that with the default bound on {better} of {len(metres)} views."]
    lines += r_bound_lines(rows, now, VARIANTS[5][0])
    lines += ["", "Per view (mean_nn mm / z_rms):", ""]
    lines += per_view_table(rows, [v[0] for v in VARIANTS])
    text = "\n".join(lines) + "\n"
    print(text)
    (Path(__file__).resolve().parent / "results" / "bench_calibration.md").write_text(text)


if __name__ == "__main__":
    main()
