"""The paper-style comparison table across campaigns (reads their results.csv files).

Usage: python benchmarks/paper_table.py CAMPAIGN_DIR [CAMPAIGN_DIR ...] > table.md

Each campaign folder is the --out of a `gpatlas benchmark` run. Prints, per object set and
preset, the mean ± sd over runs of touches and paper_rmse (mm) per strategy, next to the
numbers the paper reported (ALGORITHM.md §6), and the share of runs that converged.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from gpatlas.eval.benchmark import read_results_csv

PAPER = {"random": (90, 3.6), "atlas-poke": (19, 3.4), "atlas-slide": (8, 2.5)}
ORDER = ("random", "atlas-poke", "atlas-slide", "max-variance")


def _fmt(values, scale=1.0, digits=1) -> str:
    v = np.asarray(values, dtype=float) * scale
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.{digits}f}"


def table(folders: list[Path]) -> str:
    lines = ["| objects | preset | strategy | runs | converged | touches | paper_rmse mm | "
             "paper (touches / mm) |", "|---|---|---|---|---|---|---|---|"]
    for folder in folders:
        rows = [r for r in read_results_csv(folder / "results.csv") if r.get("status") == "ok"]
        groups = defaultdict(list)
        for r in rows:
            groups[(r["preset"], r["strategy"])].append(r)
        n_objects = len({r["object"] for r in rows})
        for (preset, strategy), runs in sorted(
                groups.items(), key=lambda kv: (kv[0][0], ORDER.index(kv[0][1]))):
            paper = PAPER.get(strategy)
            lines.append(
                f"| {folder.name} ({n_objects}) | {preset} | {strategy} | {len(runs)} | "
                f"{sum(bool(r['converged']) for r in runs)}/{len(runs)} | "
                f"{_fmt([r['touches'] for r in runs])} | "
                f"{_fmt([r['paper_rmse_m'] for r in runs], 1000, 2)} | "
                f"{f'{paper[0]} / {paper[1]}' if paper else '-'} |")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    print(table([Path(a) for a in sys.argv[1:]]))
