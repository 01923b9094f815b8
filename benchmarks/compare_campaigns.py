"""Two campaigns run by run: the error at fixed budgets, the pokes and the contacts.

Usage: python benchmarks/compare_campaigns.py NEW OLD [--budgets 5,10,20] > table.md

NEW and OLD are ``gpatlas benchmark --out`` folders with per-touch metrics
(``--history-resolution`` > 0) and their ``runs/``. Runs are paired by run id (the same object,
strategy, preset and seed: the same camera view), so OLD may have a larger budget than NEW
(its first touches are compared). For every object set (campaign pair) it prints, per budget
k, the mean per-touch ``mean_nn_m`` after k touches in each, how many NEW runs are lower and
how many are higher by more than 0.3 mm; and, over the first touches of NEW's budget, the
number of poke actions and of contacts in each.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from paper_table import error_after


def _runs(folder: Path) -> dict:
    return {p.parent.name: p.parent for p in sorted((folder / "runs").glob("*/result.json"))}


def _touches(run: Path, n: int) -> list:
    return json.loads((run / "touches.json").read_text())[:n]


def compare(new: Path, old: Path, budgets) -> list[str]:
    runs_new, runs_old = _runs(new), _runs(old)
    ids = [i for i in runs_new if i in runs_old]
    results = {i: (json.loads((runs_new[i] / "result.json").read_text()),
                   json.loads((runs_old[i] / "result.json").read_text())) for i in ids}
    lines = [f"`{new.name}` against `{old.name}`: {len(ids)} paired runs.", "",
             "| touches | mean_nn mm, old | mean_nn mm, new | new lower | new higher by > 0.3 mm |",
             "|---|---|---|---|---|"]
    for k in budgets:
        o = np.array([error_after(b, k) for _, b in results.values()]) * 1e3
        w = np.array([error_after(a, k) for a, _ in results.values()]) * 1e3
        lines.append(f"| {k} | {o.mean():.2f} | {w.mean():.2f} | {int(np.sum(w < o))} | "
                     f"{int(np.sum(w > o + 0.3))} |")
    counts = {"old": [0, 0], "new": [0, 0]}
    for i, (a, _) in results.items():
        n = int(a["touches"])
        for name, run in (("new", runs_new[i]), ("old", runs_old[i])):
            touches = _touches(run, n)
            counts[name][0] += sum(t["action"]["kind"] == "poke" for t in touches)
            counts[name][1] += sum(len(t["observation"]["contacts"]) for t in touches)
    total = sum(int(a["touches"]) for a, _ in results.values())
    lines += ["", f"Over the same {total} touches: pokes {counts['old'][0]} (old) → "
              f"{counts['new'][0]} (new), contacts {counts['old'][1]} → {counts['new'][1]}."]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("new", type=Path)
    parser.add_argument("old", type=Path)
    parser.add_argument("--budgets", default="5,10,20")
    args = parser.parse_args()
    budgets = [int(k) for k in args.budgets.split(",")]
    print("\n".join(compare(args.new, args.old, budgets)))


if __name__ == "__main__":
    main()
