"""How the estimated kernel amplitude moves with the number of training rows, and the
calibration with it (issue #12).

Run ``python benchmarks/bench_amplitude_drift.py CAMPAIGN [CAMPAIGN ...]``: prints a markdown
table and writes it to ``benchmarks/results/bench_amplitude_drift.md``.

Each ``gpatlas benchmark --out`` folder's runs are replayed from their session logs
(:func:`replay_session`: the final model) and the maximum-likelihood amplitude a is read
with the number of rows n. For fixed scale and noise ratios the likelihood's amplitude is
``yᵀ(K + diag ρ)⁻¹y / n``, and the surface rows, the most of n, all have the label 0: they
add to n, and to the quadratic form only through K. If that form stays about put as touches
arrive, a falls as 1/n and σ_f everywhere as 1/√n, whatever the touches found. The table
gives, per campaign, the medians of n, a and a·n over its runs, with the median ``z_rms``
and the mean ``ci95_coverage`` from each run's result.json; per object (present in every
campaign), a·n.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from gpatlas.eval.session_run import replay_session

RESULT = Path(__file__).parent / "results" / "bench_amplitude_drift.md"


def measure_run(folder: Path, result: dict) -> dict:
    """n, a and the run's calibration (``result``, its result.json) of one run folder."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = replay_session(folder).explorer.model_.gp_
    return {"object": result["object"], "seed": result["seed"],
            "touches": result["touches"], "n": gp.n_,
            "a": gp.amplitude_, "z_rms": result["z_rms"],
            "ci95": result["ci95_coverage"]}


def measure_campaign(folder: Path, seeds: set[int] | None) -> list[dict]:
    results = {path.parent: json.loads(path.read_text(encoding="utf-8"))
               for path in sorted((folder / "runs").glob("*/result.json"))}
    return [measure_run(run, result) for run, result in results.items()
            if seeds is None or result["seed"] in seeds]


def report(campaigns: dict[str, list[dict]]) -> list[str]:
    lines = ["| campaign | runs | touches (median) | n (median) | a (median) | a·n (median) "
             "[min, max] | z_rms (median) | ci95 (mean) |", "|---" * 8 + "|"]
    for name, runs in campaigns.items():
        col = {k: np.array([r[k] for r in runs], float) for k in ("touches", "n", "a",
                                                                  "z_rms", "ci95")}
        an = col["a"] * col["n"]
        lines.append(f"| {name} | {len(runs)} | {np.median(col['touches']):.0f} | "
                     f"{np.median(col['n']):.0f} | {np.median(col['a']):.3g} | "
                     f"{np.median(an):.2f} [{an.min():.2f}, {an.max():.2f}] | "
                     f"{np.median(col['z_rms']):.2f} | {np.mean(col['ci95']):.3f} |")
    by_object = [{(r["object"], r["seed"]): r for r in runs} for runs in campaigns.values()]
    common = sorted(set.intersection(*(set(b) for b in by_object)))
    if common:
        lines += ["", "| object | " + " | ".join(f"{c}: n, a·n, z_rms" for c in campaigns)
                  + " |", "|---" * (len(campaigns) + 1) + "|"]
        for key in common:
            cells = [f"{b[key]['n']}, {b[key]['a'] * b[key]['n']:.2f}, {b[key]['z_rms']:.2f}"
                     for b in by_object]
            lines.append(f"| {key[0]} (seed {key[1]}) | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaigns", nargs="+", type=Path)
    parser.add_argument("--seeds", help="only these seeds, e.g. 0,1 (default: every run)")
    args = parser.parse_args()
    seeds = None if args.seeds is None else {int(s) for s in args.seeds.split(",")}
    threadpool_limits(limits=1, user_api="blas")
    campaigns = {c.name: measure_campaign(c, seeds) for c in args.campaigns}
    lines = report(campaigns)
    command = " ".join(c.name for c in args.campaigns)
    if args.seeds is not None:
        command += f" --seeds {args.seeds}"
    text = "\n".join([f"`python benchmarks/bench_amplitude_drift.py {command}`", "", *lines])
    text += "\n"
    print(text)
    RESULT.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
