"""Two campaigns' final metrics run by run, from their results.csv alone.

Usage: python benchmarks/compare_results.py NEW OLD [NEW OLD ...] > table.md

NEW and OLD are ``gpatlas benchmark --out`` folders, or any folders holding a campaign's
``results.csv`` (the copies under ``benchmarks/results/campaigns/`` will do: no run folders
are needed); ``A+B+C`` pools several folders into one campaign (one per seed, say). Runs are
paired by run id (the same object, strategy, preset and seed: the same camera view). Per pair
of campaigns and per strategy (and all together) it prints OLD → NEW: the mean ``mean_nn_m``
and in how many runs NEW's is lower, the median ``z_rms``, the mean ``ci95_coverage``, the
median ``band_max_m``, the mean ``within_tolerance`` and ``paper_rmse_m``, and the median
``touch_z_rms``. With ``--stops`` (campaigns with a tolerance goal) a second table: the runs
that stopped (converged), how many of them honestly (``within_tolerance`` ≥ 0.90), the
honest share with its 95 % Wilson interval, and the mean touches (a run that did not stop
counts its budget).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

STRATEGIES = ("atlas-slide", "atlas-poke", "random", "max-variance")
#: A stop is honest when at least this share of the true surface is within the tolerance.
HONEST = 0.90


def _rows(folders: str) -> dict[str, dict]:
    """The ok runs of ``folders`` (one folder, or several joined by ``+``), by run id."""
    rows = {}
    for folder in folders.split("+"):
        with open(Path(folder) / "results.csv", newline="", encoding="utf-8") as f:
            rows.update({r["run_id"]: r for r in csv.DictReader(f) if r["status"] == "ok"})
    return rows


def _column(rows: dict, ids: list, key: str, scale: float = 1.0) -> np.ndarray:
    """``key`` of the runs ``ids`` times ``scale``; NaN where it is empty or, in a campaign
    older than the column, missing."""
    return np.array([float(rows[i][key]) * scale if rows[i].get(key) else np.nan for i in ids])


def _name(folders: str) -> str:
    return " + ".join(Path(f).name for f in folders.split("+"))


def compare(new: str, old: str) -> list[str]:
    """The markdown table of ``new`` against ``old`` (folders, ``+``-joined to pool)."""
    rows_new, rows_old = _rows(new), _rows(old)
    ids = [i for i in rows_new if i in rows_old]
    lines = [f"`{_name(new)}` against `{_name(old)}`: {len(ids)} paired runs (old → new).", "",
             "| strategy | runs | mean_nn mm | new lower | median z_rms | mean ci95 | "
             "median band_max mm | within tol. | paper_rmse mm | median touch_z_rms |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    groups = [(s, [i for i in ids if rows_new[i]["strategy"] == s]) for s in STRATEGIES]
    for name, sel in [g for g in groups if g[1]] + [("all", ids)]:
        def pair(key, stat, scale=1.0, digits=2, sel=sel):
            a, b = _column(rows_old, sel, key, scale), _column(rows_new, sel, key, scale)
            return f"{stat(a):.{digits}f} → {stat(b):.{digits}f}"
        nn_old = _column(rows_old, sel, "mean_nn_m", 1e3)
        nn_new = _column(rows_new, sel, "mean_nn_m", 1e3)
        lines.append(
            f"| {name} | {len(sel)} | {pair('mean_nn_m', np.mean, 1e3)} | "
            f"{int(np.sum(nn_new < nn_old))} of {len(sel)} | {pair('z_rms', np.median)} | "
            f"{pair('ci95_coverage', np.mean, digits=3)} | "
            f"{pair('band_max_m', np.median, 1e3, 1)} | "
            f"{pair('within_tolerance', np.mean, digits=3)} | "
            f"{pair('paper_rmse_m', np.mean, 1e3)} | {pair('touch_z_rms', np.nanmedian)} |")
    return lines


def compare_stops(new: str, old: str) -> list[str]:
    """The stops of ``new`` against ``old``, per strategy (old → new)."""
    rows_new, rows_old = _rows(new), _rows(old)
    ids = [i for i in rows_new if i in rows_old]
    lines = [f"Stops of `{_name(new)}` against `{_name(old)}` (old → new; honest: within "
             f"the tolerance ≥ {HONEST}).", "",
             "| strategy | runs | stops | honest | false | honest share (95 % interval) | "
             "touches (mean) |",
             "|---|---|---|---|---|---|---|"]
    groups = [(s, [i for i in ids if rows_new[i]["strategy"] == s]) for s in STRATEGIES]
    for name, sel in [g for g in groups if g[1]] + [("all", ids)]:
        counts = []
        for rows in (rows_old, rows_new):
            stopped = [i for i in sel if rows[i]["converged"] == "True"]
            honest = sum(float(rows[i]["within_tolerance"]) >= HONEST for i in stopped)
            counts.append((len(stopped), honest, len(stopped) - honest,
                           np.mean(_column(rows, sel, "touches"))))
        (s0, h0, f0, t0), (s1, h1, f1, t1) = counts
        lines.append(f"| {name} | {len(sel)} | {s0} → {s1} | {h0} → {h1} | {f0} → {f1} | "
                     f"{_share(h0, s0)} → {_share(h1, s1)} | {t0:.1f} → {t1:.1f} |")
    return lines


def _share(honest: int, stops: int) -> str:
    """The honest share of the stops with its 95 % Wilson score interval: how far a share
    measured on a few dozen stops may lie from the true one."""
    if stops == 0:
        return "–"
    interval = binomtest(honest, stops).proportion_ci(0.95, method="wilson")
    return (f"{100 * honest / stops:.1f} % [{100 * interval.low:.0f}–"
            f"{100 * interval.high:.0f}]")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", help="NEW OLD [NEW OLD ...] (A+B pools)")
    parser.add_argument("--stops", action="store_true", help="also tabulate the stops")
    args = parser.parse_args()
    if len(args.folders) % 2:
        parser.error("give the folders in pairs: NEW OLD [NEW OLD ...]")
    lines = []
    for new, old in zip(args.folders[::2], args.folders[1::2], strict=True):
        lines += [*compare(new, old), ""]
        if args.stops:
            lines += [*compare_stops(new, old), ""]
    print("\n".join(lines))


if __name__ == "__main__":
    main()
