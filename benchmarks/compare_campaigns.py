"""Two campaigns run by run: the error at fixed budgets, the pokes and the contacts.

Usage: python benchmarks/compare_campaigns.py NEW OLD [--budgets 5,10,20] > table.md

NEW and OLD are ``gpatlas benchmark --out`` folders with their ``runs/``, and with per-touch
metrics (``--history-resolution`` > 0) unless ``--budgets ""``. Runs are paired by run id
(the same object, strategy, preset and seed: the same camera view), so either may have the
larger budget (the touches both made are compared). For every object set (campaign pair) it
prints, per budget k, the mean per-touch ``mean_nn_m`` after k touches in each, how many NEW
runs are lower and how many are higher by more than 0.3 mm; and, over the touches both made,
the number of poke actions and of contacts in each, and how many runs made the
same touches in both (the same kinds of action, contacts within ``SAME_M``; code that
changes nothing reproduces every run so).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from paper_table import error_after

#: Contacts nearer than this (metres) count as the same in a rerun.
SAME_M = 1e-9


def _runs(folder: Path) -> dict:
    return {p.parent.name: p.parent for p in sorted((folder / "runs").glob("*/result.json"))}


def _touches(run: Path, n: int) -> list:
    return json.loads((run / "touches.json").read_text())[:n]


def first_difference(a: list, b: list) -> int | None:
    """The index of the first touch in which the logs ``a`` and ``b`` differ (the kind of
    action, the number of contacts, or a contact by more than ``SAME_M``); None if none."""
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        ca, cb = (np.asarray(t["observation"]["contacts"], dtype=float).reshape(-1, 3)
                  for t in (x, y))
        if (x["action"]["kind"] != y["action"]["kind"] or ca.shape != cb.shape
                or (ca.size and np.max(np.abs(ca - cb)) > SAME_M)):
            return i
    return None if len(a) == len(b) else min(len(a), len(b))


def compare(new: Path, old: Path, budgets) -> list[str]:
    runs_new, runs_old = _runs(new), _runs(old)
    ids = [i for i in runs_new if i in runs_old]
    results = {i: (json.loads((runs_new[i] / "result.json").read_text()),
                   json.loads((runs_old[i] / "result.json").read_text())) for i in ids}
    lines = [f"`{new.name}` against `{old.name}`: {len(ids)} paired runs."]
    if budgets:
        lines += ["", "| touches | mean_nn mm, old | mean_nn mm, new | new lower | "
                  "new higher by > 0.3 mm |", "|---|---|---|---|---|"]
    for k in budgets:
        o = np.array([error_after(b, k) for _, b in results.values()]) * 1e3
        w = np.array([error_after(a, k) for a, _ in results.values()]) * 1e3
        lines.append(f"| {k} | {o.mean():.2f} | {w.mean():.2f} | {int(np.sum(w < o))} | "
                     f"{int(np.sum(w > o + 0.3))} |")
    counts = {"old": [0, 0], "new": [0, 0]}
    same = 0
    total = 0
    for i, (a, b) in results.items():
        n = min(int(a["touches"]), int(b["touches"]))  # a longer budget: the common touches
        total += n
        touches = {"new": _touches(runs_new[i], n), "old": _touches(runs_old[i], n)}
        for name, log in touches.items():
            counts[name][0] += sum(t["action"]["kind"] == "poke" for t in log)
            counts[name][1] += sum(len(t["observation"]["contacts"]) for t in log)
        same += first_difference(touches["new"], touches["old"]) is None
    lines += ["", f"Over the same {total} touches: pokes {counts['old'][0]} (old) → "
              f"{counts['new'][0]} (new), contacts {counts['old'][1]} → {counts['new'][1]}; "
              f"the same touches in {same} of {len(ids)} runs."]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("new", type=Path)
    parser.add_argument("old", type=Path)
    parser.add_argument("--budgets", default="5,10,20")
    args = parser.parse_args()
    budgets = [int(k) for k in args.budgets.split(",") if k]  # "": no history needed
    print("\n".join(compare(args.new, args.old, budgets)))


if __name__ == "__main__":
    main()
