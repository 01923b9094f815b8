"""Does an amplitude estimated from spatially thinned surface rows drift less with the
budget than the maximum-likelihood one? (issue #12, offline)

Run ``python benchmarks/bench_amplitude_thinning.py CAMPAIGN [CAMPAIGN ...]
[--prefixes 25,50,100] [--voxels 0.05,0.1,0.2] [--seeds 0]``: prints a markdown table and
writes it to ``benchmarks/results/bench_amplitude_thinning.md``.

Every run of each ``gpatlas benchmark --out`` folder is replayed from a copy of its session
log cut after k touches, for each k of ``--prefixes`` (:func:`replay_session`: the model a
robot had after k touches). With the model's relative noises and kernel fixed, the
likelihood's amplitude is ``a = yᵀ(K + diag ρ)⁻¹y / n``; the surface rows, most of n, carry
the label 0, so a falls about as 1/n while touches add rows where rows already are
(``bench_amplitude_drift.md``). The candidate: the same closed form on a subset — every
row that is not a surface observation, and of the camera and touch rows one per cube of
edge v (normalised frame), the first in the model's order — so that repeated rows of one
patch of surface count once. σ scales with √a, so the ground-truth standardised errors z
(20,000 points drawn on the run's ``ground_truth.ply`` mesh, as result.json's, another draw) of an
amplitude a' are the ML model's times √(a_ML / a'). Per campaign, prefix and amplitude:
the median z_rms and mean ci95_coverage over runs (the issue's ranges: [0.7, 1.4] and
[0.90, 0.98]), and the median amplitude. The ground truth is read only here, to score.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
import tempfile
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench_calibration_by_distance import truth_samples
from bench_loo_amplitude import SURFACE_CODES, loo_terms
from gpatlas.eval.metrics import Z95
from gpatlas.eval.session_run import replay_session
from gpatlas.explore.session import FILENAME as SESSION

RESULT = Path(__file__).parent / "results" / "bench_amplitude_thinning.md"


def cut_session(run: Path, touches: int, into: Path) -> Path:
    """A copy of ``run``'s session log (in ``into``) holding its first ``touches`` touches."""
    into.mkdir(parents=True, exist_ok=True)
    copy = into / SESSION
    shutil.copyfile(run / SESSION, copy)
    with sqlite3.connect(copy) as con:
        con.execute("DELETE FROM observations WHERE touch >= ?", (touches,))
    return into


def thinned_rows(model, voxel: float) -> np.ndarray:
    """Indices of the rows kept: all non-surface rows, one surface row per voxel."""
    surface = np.isin(model.sources_, SURFACE_CODES)
    keys = np.floor(model.gp_.X_[surface] / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(np.concatenate([np.flatnonzero(~surface),
                                   np.flatnonzero(surface)[first]]))


def measure(run: Path, touches: int, voxels, tmp: Path) -> dict:
    """z per ground-truth point under ML, and the amplitudes of each voxel size."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = replay_session(cut_session(run, touches, tmp)).explorer.model_
    mean, var = model.value_and_variance(truth_samples(run))
    keep = var > 0
    gp = model.gp_
    residuals, variances = loo_terms(gp)  # part 11's closed form, checked there by refits
    amplitudes = {"ML": gp.amplitude_, "LOO": float(np.mean(residuals**2 / variances))}
    for v in voxels:
        rows = thinned_rows(model, v)
        amplitudes[f"thinned {v:g}"] = gp.conditioned_on(rows).ml_amplitude()
    return {"touches": touches, "n": gp.n_, "z": mean[keep] / np.sqrt(var[keep]),
            "a": amplitudes}


def report(cells: dict) -> list[str]:
    lines = ["| campaign | touches | amplitude | runs | a (median) | a / a_ML (median) | "
             "z_rms (median) | ci95 (mean) |", "|---" * 8 + "|"]
    for (name, k), runs in cells.items():
        for label in runs[0]["a"]:
            ratio = np.array([r["a"][label] / r["a"]["ML"] for r in runs])
            z = [r["z"] / np.sqrt(q) for r, q in zip(runs, ratio, strict=True)]
            z_rms = np.median([np.sqrt(np.mean(zi ** 2)) for zi in z])
            cover = np.mean([np.mean(np.abs(zi) <= Z95) for zi in z])
            a = np.median([r["a"][label] for r in runs])
            lines.append(f"| {name} | {k} | {label} | {len(runs)} | {a:.3g} | "
                         f"{np.median(ratio):.2f} | {z_rms:.2f} | {cover:.3f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaigns", nargs="+", type=Path)
    parser.add_argument("--prefixes", default="25,50,100")
    parser.add_argument("--voxels", default="0.05,0.1,0.2")
    parser.add_argument("--seeds", help="only these seeds, e.g. 0,1 (default: every run)")
    args = parser.parse_args()
    prefixes = [int(k) for k in args.prefixes.split(",")]
    voxels = [float(v) for v in args.voxels.split(",")]
    seeds = None if args.seeds is None else {int(s) for s in args.seeds.split(",")}
    threadpool_limits(limits=1, user_api="blas")
    cells: dict = {}
    with tempfile.TemporaryDirectory(prefix="gpatlas-thin-") as tmp:
        for campaign in args.campaigns:
            for path in sorted((campaign / "runs").glob("*/result.json")):
                result = json.loads(path.read_text(encoding="utf-8"))
                if seeds is not None and result["seed"] not in seeds:
                    continue
                for k in prefixes:
                    if k <= result["touches"]:
                        cells.setdefault((campaign.name, k), []).append(
                            measure(path.parent, k, voxels, Path(tmp) / f"{k}"))
    command = " ".join(c.name for c in args.campaigns)
    command += f" --prefixes {args.prefixes} --voxels {args.voxels}"
    if args.seeds is not None:
        command += f" --seeds {args.seeds}"
    text = "\n".join([f"`python benchmarks/bench_amplitude_thinning.py {command}`", "",
                      *report(dict(sorted(cells.items())))]) + "\n"
    print(text)
    RESULT.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
