"""What the paper's metric measures on our models (issue #12): ``paper_rmse_m`` split into its
two directions, the size of its reconstruction, and its dependence on the ground truth's size.

Run ``python benchmarks/bench_paper_metric.py [--seeds S] [--campaign DIR ...]``: prints a
markdown report and writes ``benchmarks/results/bench_paper_metric.md``.

``paper_rmse_m`` (ALGORITHM.md §6) pools two sums over N_G + N_R points: the distance from
each of the N_R lattice points with |f| ≤ 0.01 (the reconstruction) to the ground truth
(*accuracy*) and from each of the N_G ground-truth points to the reconstruction
(*completeness*). The lattice band |f| ≤ 0.01 is a shell about 0.02 / ‖∇f‖ thick (normalised
units), so its size, and the weight of its accuracy, depend on the slope of f; the weight of
completeness depends on N_G. The original used dense scanned clouds of 34k–120k points;
result.json uses 20,000 samples of the mesh.

Measured for the initial camera view of every built-in object and every scanned object in
``../shared/data/scanned`` (where that folder exists; millimetres), for ``S`` seeds and both
presets; and, with ``--campaign``, for the final model of every finished run of those campaign
folders with a seed below ``S`` (replayed from the session log). Per model: the median ‖∇μ‖
on the predicted surface (per normalised unit; the original reported 0.1–0.7), N_R, the share
of the N_R points outside the predicted surface (0 < f ≤ 0.01), the mean accuracy and
completeness distances (against 120,000 samples of the true surface), ``paper_rmse_m`` with
N_G = 20,000 (result.json's), 34,000 and 120,000 samples, and ``mean_nn_m`` (result.json's
definition). For the final models also where the 95 % band reaches farther than the
campaign's tolerance from the predicted surface (``band_max_m``'s vertices): the share of
them on the band's outer side (μ > 0) and their median distance to the nearest datum of any
kind (camera, touch, free space, inside).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from _objects import evaluation_objects
from gpatlas.eval.metrics import (
    distances,
    paper_reconstruction,
    reconstruction_points,
    sample_surface,
    surface_metrics,
)
from gpatlas.eval.session_run import replay_session
from gpatlas.folders.run import read_ground_truth
from gpatlas.gp.band import band_check
from gpatlas.gp.shape import SOURCES, ShapeModel
from gpatlas.gp.surface import extract_surface
from gpatlas.gp.thin_plate import mean_function
from gpatlas.presets import get_preset
from gpatlas.sim.camera import DepthCamera

#: Ground-truth sizes: result.json's, and the original's smallest and largest dense cloud.
GT_SIZES = (20_000, 34_000, 120_000)
COLUMNS = ("slope", "n_rec", "outside", "accuracy_mm", "completeness_mm",
           *(f"paper_{n // 1000}k_mm" for n in GT_SIZES), "nn_mm")


def paper_terms(model, mesh, rng: np.random.Generator) -> dict:
    """The metric's terms for one fitted model against ``mesh`` (metres)."""
    dense = sample_surface(mesh, max(GT_SIZES), rng)
    dense = dense[rng.permutation(len(dense))]  # its prefixes are random subsets
    value = mean_function(model.gp_)
    lattice = paper_reconstruction(value)
    rec = model.frame_.to_metres(lattice)
    surface = extract_surface(model, variance=False)
    slope = np.linalg.norm(model.gradient(surface.vertices), axis=1) * model.frame_.scale
    recon = reconstruction_points(surface, GT_SIZES[0], rng)
    row = {"slope": float(np.median(slope)), "n_rec": len(rec),
           "nn_mm": surface_metrics(recon, dense[:GT_SIZES[0]]).mean_nn_m * 1e3}
    if len(rec) == 0:
        return {**row, **dict.fromkeys(COLUMNS[2:-1], float("nan"))}
    row["outside"] = float(np.mean(value(lattice) > 0))
    for n in GT_SIZES:  # ascending: the last pass is against the whole dense sample
        d_rg, d_gr = distances(rec, dense[:n])
        row[f"paper_{n // 1000}k_mm"] = (d_rg.sum() + d_gr.sum()) / (len(rec) + n) * 1e3
    row.update(accuracy_mm=d_rg.mean() * 1e3, completeness_mm=d_gr.mean() * 1e3)
    return row


def initial_views(seeds: int):
    """``(group, preset, row)`` for each object, seed and preset's model of the first view."""
    for group, name, mesh in evaluation_objects():
        for seed in range(seeds):
            cloud = DepthCamera().capture(mesh, np.random.default_rng(seed))
            for preset in ("default", "paper"):
                model = ShapeModel(get_preset(preset).gp).fit(cloud)
                row = paper_terms(model, mesh, np.random.default_rng(seed))
                yield group, f"{preset}, initial view", {"object": name, "seed": seed, **row}
            print(name, seed, flush=True)


def campaign_runs(folder: Path, seeds: int):
    """``(campaign, strategy, row)`` for the final model of each finished run in ``folder``
    with a seed below ``seeds``."""
    for run in sorted((folder / "runs").iterdir()):
        name, strategy, _, seed = run.name.split("__")
        if not (run / "result.json").is_file() or int(seed.lstrip("s")) >= seeds:
            continue
        model = replay_session(run).explorer.model_
        row = paper_terms(model, read_ground_truth(run), np.random.default_rng(0))
        tolerance = json.loads((run / "result.json").read_text())["tolerance_m"]
        row.update(band_reach(model, tolerance))
        yield folder.name, strategy, {"object": name, "seed": seed, **row}
        print(run.name, flush=True)


def band_reach(model, tolerance_m: float) -> dict:
    """Where the 95 % band reaches farther than ``tolerance_m`` from the predicted surface:
    the share of those boundary vertices with μ > 0 and their median distance (mm) to the
    nearest datum."""
    check = band_check(model)
    far = check.boundary[check.distance_m > tolerance_m]
    if len(far) == 0:
        return {"far_outer": float("nan"), "far_gap_mm": float("nan")}
    data = model.frame_.to_metres(model.gp_.X_[model.sources_ != SOURCES.index("prior")])
    return {"far_outer": float(np.mean(model.value(far) > 0)),
            "far_gap_mm": float(np.median(cKDTree(data).query(far)[0])) * 1e3}


def band_table(rows) -> list[str]:
    lines = ["| campaign | strategy | runs | band reach beyond the tolerance: share on the outer "
             "side | its median distance to the nearest datum, mm |", "|---|---|---|---|---|"]
    for key in dict.fromkeys((g, m) for g, m, _ in rows):
        sel = [r for g, m, r in rows if (g, m) == key]
        lines.append(f"| {key[0]} | {key[1]} | {len(sel)} | "
                     f"{np.nanmean([r['far_outer'] for r in sel]):.2f} | "
                     f"{np.nanmedian([r['far_gap_mm'] for r in sel]):.1f} |")
    return lines


def table(rows, title: str) -> list[str]:
    lines = [f"| {title} | model | models | ‖∇μ‖ median | N_R median | N_R with f > 0 | "
             "accuracy mm | completeness mm | paper_rmse 20k | 34k | 120k | mean_nn mm |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key in dict.fromkeys((g, m) for g, m, _ in rows):
        sel = [r for g, m, r in rows if (g, m) == key]
        cells = [f"{np.median([r['slope'] for r in sel]):.3f}",
                 f"{np.median([r['n_rec'] for r in sel]):,.0f}"]
        cells += [f"{np.mean([r[c] for r in sel]):.2f}" for c in COLUMNS[2:]]
        lines.append(f"| {key[0]} | {key[1]} | {len(sel)} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--campaign", type=Path, action="append", default=[],
                        help="a campaign folder whose finished runs are replayed (repeatable)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    views = list(initial_views(args.seeds))
    lines = ["# What the paper's metric measures", "",
             "Generated by `python benchmarks/bench_paper_metric.py " + " ".join(
                 ["--seeds", str(args.seeds)] + [f"--campaign {f.name}" for f in args.campaign])
             + f"`. Initial camera views, {args.seeds} seeds per object; means over the "
             "models (medians where marked).", ""]
    lines += table(views, "objects")
    for folder in args.campaign:
        lines += ["", f"Final models of `{folder.name}` (every finished run, replayed):", ""]
        rows = list(campaign_runs(folder, args.seeds))
        lines += [*table(rows, "campaign"), "", *band_table(rows)]
    text = "\n".join(lines) + "\n"
    print(text)
    (Path(__file__).resolve().parent / "results" / "bench_paper_metric.md").write_text(text)


if __name__ == "__main__":
    main()
