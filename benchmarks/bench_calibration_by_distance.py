"""Where the GP's uncertainty is calibrated: z = μ/σ at ground-truth points by their distance
from the data, and the robot's own check (``touch_z_rms``) against it (issue #12).

Run ``python benchmarks/bench_calibration_by_distance.py NAME=CAMPAIGN ... [--runs SUFFIX]
[--workers W] [--report FILE]`` on campaign folders made by ``gpatlas benchmark`` (their
``runs/`` keep each run's session log and ground truth; ``--runs``: only the run folders whose
name ends so): prints a markdown report and writes it to
``benchmarks/results/`` (default ``bench_calibration_by_distance.md``).

Each run's final model is rebuilt from its session log (:func:`replay_session`; the replay
also recomputes every touch's ``contact_z_rms``). At 20,000 samples of the true surface
(seeded, as result.json's ``z_rms``) it measures z = μ/σ_f and bins the samples by their
distance to the nearest surface datum (camera point or contact): per bin, the share of the
samples and the RMS of z (1 for a calibrated model, below 1 under-confident). It also gives
the camera noise the model assumes along the normal, √(a ρ) / ‖∇μ‖ at the camera points
(median, millimetres; the simulated camera's depth noise is 1 mm), and how well the run's
``touch_z_rms`` — the contacts' z against the model before each touch, which a robot can
compute — ranks the runs' ground-truth ``z_rms`` (Spearman's ρ over the runs of a cell).
"""

from __future__ import annotations

import argparse
import warnings
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.stats import spearmanr

from _objects import assumed_camera_noise_m
from gpatlas.eval.metrics import ground_truth_points
from gpatlas.eval.session_run import replay_session
from gpatlas.folders.campaign import RUNS

#: Distance bins (metres) of the ground-truth samples from the nearest surface datum.
BINS = (0.0, 0.002, 0.005, 0.01, 0.02, np.inf)
N_GROUND_TRUTH = 20000
STRATEGIES = ("atlas-slide", "atlas-poke", "random", "max-variance")


def measure(folder: Path) -> dict:
    """The calibration measures of one run folder's final model."""
    warnings.simplefilter("ignore")
    explorer = replay_session(folder).explorer
    model = explorer.model_
    z, near = z_by_distance(model, truth_samples(folder))
    return {"strategy": folder.name.split("__")[1], "z_rms": float(np.sqrt(np.mean(z**2))),
            "touch_z_rms": explorer.result().touch_z_rms,
            "share": [float(np.mean(near == b)) for b in range(len(BINS) - 1)],
            "bin_z_rms": bin_z_rms(z, near),
            "camera_noise_mm": assumed_camera_noise_m(model) * 1e3}


def truth_samples(folder: Path) -> np.ndarray:
    """(N_GROUND_TRUTH, 3) samples of a run folder's true surface, seeded as result.json's
    ``z_rms``."""
    mesh = trimesh.load(folder / "ground_truth.ply", force="mesh")
    return ground_truth_points(mesh, N_GROUND_TRUTH, np.random.default_rng(0))


def z_by_distance(model, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z = μ/σ_f at ``truth`` (n, 3) metres, and each point's distance bin (index into
    ``BINS``) from the nearest surface datum of ``model``."""
    mean, var = model.value_and_variance(truth)
    near = np.digitize(cKDTree(model.surface_points_).query(truth)[0], BINS[1:-1])
    return mean / np.sqrt(var), near


def bin_z_rms(z: np.ndarray, near: np.ndarray) -> list[float]:
    """RMS of z per distance bin (NaN for an empty bin)."""
    return [float(np.sqrt(np.mean(z[near == b] ** 2))) if np.any(near == b) else float("nan")
            for b in range(len(BINS) - 1)]


def cells(campaigns: dict[str, list[dict]]):
    """(campaign name, strategy, its rows) for every non-empty cell, in report order."""
    for name, rows in campaigns.items():
        for strategy in STRATEGIES:
            sel = [r for r in rows if r["strategy"] == strategy]
            if sel:
                yield name, strategy, sel


def table_head(header: list[str]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]


def run_folders(items: list[str], suffix: str = "") -> dict[str, list[Path]]:
    """NAME=FOLDER arguments → {name: the run folders under FOLDER/runs whose name ends with
    ``suffix``}; ValueError naming a bad argument or a folder without runs."""
    folders = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep:
            raise ValueError(f"expected NAME=FOLDER, got {item!r}")
        if not (Path(path) / RUNS).is_dir():
            raise ValueError(f"{path}: no {RUNS}/ folder (not a gpatlas benchmark --out)")
        runs = sorted(p for p in (Path(path) / RUNS).iterdir()
                      if p.is_dir() and p.name.endswith(suffix))
        if not runs:
            raise ValueError(f"{path}: no run folders under {RUNS}/ ending {suffix!r}")
        folders[name] = runs
    return folders


def bin_label(b: int) -> str:
    lo, hi = BINS[b] * 1e3, BINS[b + 1] * 1e3
    return f"> {lo:.0f} mm" if np.isinf(hi) else f"{lo:.0f}–{hi:.0f} mm"


def report(campaigns: dict[str, list[dict]], command: str) -> str:
    lines = ["# GP calibration by distance from the data", "",
             "Generated by `benchmarks/bench_calibration_by_distance.py` (see its docstring).",
             "", "```", command, "```", "",
             "Per cell: runs; ground-truth z_rms (median over runs); the robot's touch_z_rms "
             "(median) and Spearman's ρ between the two over the runs; the camera noise the "
             "model assumes along the normal (median, mm). Then, per distance of a "
             "ground-truth sample from the nearest camera point or contact: the share of the "
             "samples (mean over runs) and z_rms (median over runs).", ""]
    header = ["campaign", "strategy", "runs", "z_rms", "touch_z_rms", "ρ", "camera noise mm",
              *[f"{bin_label(b)}: share, z_rms" for b in range(len(BINS) - 1)]]
    lines += table_head(header)
    for name, strategy, sel in cells(campaigns):
        gt = np.array([r["z_rms"] for r in sel])
        touch = np.array([r["touch_z_rms"] for r in sel])
        ok = np.isfinite(touch)
        rho = spearmanr(touch[ok], gt[ok])[0] if ok.sum() > 2 else float("nan")
        row = [name, strategy, str(len(sel)), f"{np.median(gt):.2f}",
               f"{np.nanmedian(touch):.2f}", f"{rho:.2f}",
               f"{np.median([r['camera_noise_mm'] for r in sel]):.1f}"]
        for b in range(len(BINS) - 1):
            share = np.mean([r["share"][b] for r in sel])
            row.append(f"{share:.2f}, {np.nanmedian([r['bin_z_rms'][b] for r in sel]):.2f}")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def campaign_parser(description: str, report: str) -> argparse.ArgumentParser:
    """The arguments of every benchmark over campaign folders: NAME=FOLDER ..., ``--runs``,
    ``--workers`` and ``--report`` (default ``report``, under ``benchmarks/results/``)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("campaigns", nargs="+", help="NAME=FOLDER of a gpatlas benchmark")
    parser.add_argument("--runs", default="", help="only run folders whose name ends so "
                        "(e.g. __s0)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--report", default=report)
    return parser


def measure_campaigns(parser: argparse.ArgumentParser, args, measure) -> dict[str, list]:
    """``measure(folder)`` of every run folder the parsed ``args`` name, per campaign, in
    ``args.workers`` processes (a bad folder argument is the parser's error)."""
    try:
        folders = run_folders(args.campaigns, args.runs)
    except ValueError as exc:
        parser.error(str(exc))
    with Pool(args.workers) as pool:
        return {name: pool.map(measure, runs) for name, runs in folders.items()}


def campaign_command(script: str, args, extra: str = "") -> str:
    """The command line of a report, the campaign folders shown by name (``extra``: its
    further options)."""
    names = [item.partition("=")[0] for item in args.campaigns]
    return (f"python benchmarks/{script} "
            + " ".join(f"{name}=<{name} campaign folder>" for name in names)
            + extra + (f" --runs {args.runs}" if args.runs else ""))


def write_report(args, text: str) -> None:
    """Print ``text`` and write it to ``benchmarks/results/<args.report>``."""
    print(text)
    (Path(__file__).parent / "results" / args.report).write_text(text, encoding="utf-8")


def run_campaign_benchmark(script: str, doc: str, measure, report) -> None:
    """The ``main`` of a benchmark over campaign folders: parse the command line, ``measure``
    every run, write ``report(campaigns, command)`` to ``benchmarks/results/<script>.md``."""
    name = Path(script).name
    parser = campaign_parser(doc.splitlines()[0], Path(script).with_suffix(".md").name)
    args = parser.parse_args()
    campaigns = measure_campaigns(parser, args, measure)
    write_report(args, report(campaigns, campaign_command(name, args)))


def main() -> None:
    run_campaign_benchmark(__file__, __doc__, measure, report)


if __name__ == "__main__":
    main()
