"""The paper-style comparison tables across campaigns.

Usage: python benchmarks/paper_table.py CAMPAIGN_DIR [CAMPAIGN_DIR ...] > table.md

Each campaign folder is the --out of a `gpatlas benchmark` run. Prints

1. per object set and preset, the mean ± sd over runs of touches, paper_rmse and mean_nn (mm)
   and within_tolerance per strategy, the calibration (mean ci95_coverage, median z_rms), next
   to the numbers the paper reported (ALGORITHM.md §6); how many runs stopped as converged,
   and how many of those honestly (within_tolerance ≥ 0.90, at 3 mm for a V_max goal);
2. for campaigns run with per-touch metrics (``--history-resolution`` > 0), the error at a
   fixed touch budget k: each run's mean_nn after min(k, its touches) touches (a run that
   stopped earlier keeps its final model), from ``runs/*/result.json``;
3. for the same campaigns, the touches a strategy needs to reach an error: each run's first
   touch after which the per-touch mean_nn is at most τ (0 if the camera view's model is
   already), the median over the runs (a run that never reaches τ counts as more than its
   touches), and how many runs reach τ at all.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from gpatlas.folders.campaign import read_results_csv

PAPER = {"random": (90, 3.6), "atlas-poke": (19, 3.4), "atlas-slide": (8, 2.5)}
ORDER = ("random", "atlas-poke", "atlas-slide", "max-variance")
BUDGETS = (5, 10, 20, 30, 50)
#: Errors (mm) whose touches-to-reach table 3 gives.
LEVELS_MM = (5.0, 4.0, 3.0)


def _fmt(values, scale=1.0, digits=1) -> str:
    v = np.asarray(values, dtype=float) * scale
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.{digits}f}"


def _groups(folder: Path) -> dict:
    rows = [r for r in read_results_csv(folder / "results.csv") if r.get("status") == "ok"]
    groups = defaultdict(list)
    for r in rows:
        groups[(r["preset"], r["strategy"])].append(r)
    return dict(sorted(groups.items(), key=lambda kv: (kv[0][0], ORDER.index(kv[0][1]))))


def _goal(folder: Path) -> str:
    stop = json.loads((folder / "campaign.json").read_text())["preset_params"]["stop"]
    if stop.get("tolerance_m") is not None:
        return f"τ {stop['tolerance_m'] * 1e3:g} mm"
    return f"V_max {stop['variance_target']:g}"


def table(folders: list[Path]) -> str:
    lines = ["| objects | preset (goal) | strategy | runs | converged | honest | touches | "
             "paper_rmse mm | mean_nn mm | within tol. | ci95 cov. (mean) | z_rms (median) | "
             "paper (touches / mm) |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for folder in folders:
        goal = _goal(folder)
        groups = _groups(folder)
        n_objects = len({r["object"] for runs in groups.values() for r in runs})
        for (preset, strategy), runs in groups.items():
            paper = PAPER.get(strategy)
            converged = [r for r in runs if r["converged"]]
            # honest: converged runs whose reconstruction reproduces at least 90 % of the true
            # surface within the tolerance (3 mm for a variance-target goal)
            honest = sum(r["within_tolerance"] >= 0.90 for r in converged)
            z = np.asarray([r["z_rms"] for r in runs], dtype=float)
            lines.append(
                f"| {folder.name} ({n_objects}) | {preset} ({goal}) | {strategy} | "
                f"{len(runs)} | {len(converged)}/{len(runs)} | {honest}/{len(converged)} | "
                f"{_fmt([r['touches'] for r in runs])} | "
                f"{_fmt([r['paper_rmse_m'] for r in runs], 1000, 2)} | "
                f"{_fmt([r['mean_nn_m'] for r in runs], 1000, 2)} | "
                f"{_fmt([r['within_tolerance'] for r in runs], 1, 2)} | "
                f"{np.mean([r['ci95_coverage'] for r in runs]):.3f} | "
                f"{np.nanmedian(z):.2f} | "
                f"{f'{paper[0]} / {paper[1]}' if paper else '-'} |")
    return "\n".join(lines)


def error_after(result: dict, k: int) -> float:
    """mean_nn_m of the run's model after min(k, touches) touches (its history; the paper's
    lattice metric is computed for the final model only)."""
    n = min(k, int(result["touches"]))
    if n == 0:
        return float(result["initial_mean_nn_m"])
    entry = next(h for h in result["history"] if h["touch"] == n)
    return float(entry["mean_nn_m"])


def _group_results(folders: list[Path]):
    """``(folder, preset, strategy, results)`` per group of campaigns with per-touch metrics,
    ``results`` the runs' result.json (a copy of a campaign without its ``runs/`` has none)."""
    for folder in folders:
        if not (folder / "runs").is_dir():
            continue
        for (preset, strategy), runs in _groups(folder).items():
            results = [json.loads((folder / "runs" / r["run_id"] / "result.json").read_text())
                       for r in runs]
            if not all("initial_mean_nn_m" in res for res in results):
                break  # a campaign without per-touch metrics
            yield folder, preset, strategy, results


def budget_table(folders: list[Path], budgets=BUDGETS) -> str:
    lines = ["| objects | preset | strategy | runs | initial mm | "
             + " | ".join(f"after {k} mm" for k in budgets) + " |",
             "|---|---|---|---|---|" + "---|" * len(budgets)]
    for folder, preset, strategy, results in _group_results(folders):
        cells = [_fmt([error_after(res, k) for res in results], 1000, 2) for k in budgets]
        initial = _fmt([res["initial_mean_nn_m"] for res in results], 1000, 2)
        lines.append(f"| {folder.name} | {preset} | {strategy} | {len(results)} | {initial} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def touches_to(result: dict, level_m: float) -> float:
    """The first touch after which the run's mean_nn is at most ``level_m`` (0: the camera
    view's model already is; inf: never within the run)."""
    if float(result["initial_mean_nn_m"]) <= level_m:
        return 0.0
    return next((float(h["touch"]) for h in result["history"]
                 if h.get("mean_nn_m") is not None and h["mean_nn_m"] <= level_m),
                float("inf"))


def _median_touches(values: list[float], budget: int) -> str:
    median = float(np.median(values))  # inf when more than half never reach the level
    return f"{median:.0f}" if np.isfinite(median) else f"> {budget}"


def touches_table(folders: list[Path], levels_mm=LEVELS_MM) -> str:
    lines = ["| objects | preset | strategy | runs | budget | "
             + " | ".join(f"touches to ≤ {t:g} mm (runs reaching it)" for t in levels_mm)
             + " |", "|---|---|---|---|---|" + "---|" * len(levels_mm)]
    for folder, preset, strategy, results in _group_results(folders):
        budget = max(int(res["touches"]) for res in results)
        cells = []
        for level in levels_mm:
            needed = [touches_to(res, level * 1e-3) for res in results]
            reached = sum(np.isfinite(needed))
            cells.append(f"{_median_touches(needed, budget)} ({reached}/{len(needed)})")
        lines.append(f"| {folder.name} | {preset} | {strategy} | {len(results)} | {budget} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    paths = [Path(a) for a in sys.argv[1:]]
    print(table(paths))
    print()
    print(budget_table(paths))
    print()
    print(touches_table(paths))
