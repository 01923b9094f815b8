"""What the planner's coverage surface costs a focused plan: the mean on the whole grid (the
planner before) against the mean on the narrow band around f = 0 (the planner now).

Run ``python benchmarks/bench_focus_plan.py [--touches T] [--solves K] [--seed S]``: prints a
markdown report and writes ``benchmarks/results/bench_focus_plan.md``.

With ``Roots.focus`` > 0 every solve extracts the predicted surface on the coverage grid (32³)
for the focus floor and for new trees' roots. This benchmark takes, for every object of
``_objects.evaluation_objects`` (built-in, and scanned where ``../shared`` is beside the
checkout), two shape models of the default preset: the simulated camera's view, and the same
after T atlas-poke touches with the ray probe (goal 5 mm). On each it runs K solves (seeds
0..K−1) of ``AtlasRRT`` with the narrow-band surface (the code as it is) and K with the
whole-grid one (``gpatlas.atlas.planner.mean_level_set`` patched to ignore ``band``: the code
before), alternating, in one process, one BLAS thread. Reported: seconds per solve each way,
their ratio, and whether the two give the same plan (status, number of charts and the leaf's
position within 1e-6 m) for every seed.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import sys
import time
import warnings
from pathlib import Path
from unittest import mock

import numpy as np
from threadpoolctl import threadpool_limits

from _objects import evaluation_objects
from gpatlas.atlas import planner
from gpatlas.explore.loop import Explorer
from gpatlas.explore.strategies import make_strategy
from gpatlas.gp.surface import mean_level_set
from gpatlas.presets import get_preset
from gpatlas.sim.camera import DepthCamera
from gpatlas.sim.probe import RayProbe

RESULTS = Path(__file__).resolve().parent / "results"


def _whole_grid(model, params, band=False):
    return mean_level_set(model, params)


def models(mesh, seed: int, touches: int) -> dict:
    """The camera view's model and the model after ``touches`` atlas-poke touches."""
    preset = get_preset("default").with_(**{"stop.max_touches": touches})
    cloud = DepthCamera(preset.camera).capture(mesh, np.random.default_rng(seed))
    explorer = Explorer(make_strategy("atlas-poke", preset.atlas), preset.gp, preset.stop,
                        preset.explorer, np.random.default_rng(seed)).start(cloud)
    first = copy.deepcopy(explorer.model_)  # the touches update the explorer's model
    explorer.run(RayProbe(mesh, preset.probe, rng=np.random.default_rng(seed)))
    return {"view": (first, explorer.goal_),
            f"{len(explorer.records_)} touches": (explorer.model_, explorer.goal_)}


def _plan_key(plan):
    leaf = plan.path_points[-1] if len(plan.path_points) else np.zeros(3)
    return plan.status, len(plan.charts), leaf


def time_solves(model, goal, solves: int) -> dict:
    """Seconds per solve with the narrow band and the whole grid, and whether the plans agree."""
    params = get_preset("default").atlas
    seconds = {"band": 0.0, "grid": 0.0}
    keys = {"band": [], "grid": []}
    for seed in range(solves):
        order = ("band", "grid") if seed % 2 == 0 else ("grid", "band")
        for way in order:
            with mock.patch.object(planner, "mean_level_set", _whole_grid) \
                    if way == "grid" else contextlib.nullcontext():
                t = time.perf_counter()
                plan = planner.AtlasRRT(params).solve(model, np.random.default_rng(seed), goal)
                seconds[way] += time.perf_counter() - t
            keys[way].append(_plan_key(plan))
    same = all(a[:2] == b[:2] and np.max(np.abs(a[2] - b[2])) <= 1e-6
               for a, b in zip(keys["band"], keys["grid"], strict=True))
    charts = np.mean([k[1] for k in keys["band"]])
    return {"band_s": seconds["band"] / solves, "grid_s": seconds["grid"] / solves,
            "same": same, "charts": charts}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--touches", type=int, default=20)
    parser.add_argument("--solves", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    command = "python benchmarks/bench_focus_plan.py " + " ".join(sys.argv[1:])
    lines = ["# The coverage surface in a focused plan: narrow band against whole grid", "",
             f"`{command.strip()}`", "",
             "| object | model | charts per plan | s per solve, whole grid | "
             "s per solve, narrow band | grid / band | same plans |",
             "|---|---|---|---|---|---|---|"]
    totals = {"band_s": 0.0, "grid_s": 0.0}
    ratios, agree, n = [], 0, 0
    with threadpool_limits(limits=1, user_api="blas"):
        for group, name, mesh in evaluation_objects():
            for label, (model, goal) in models(mesh, args.seed, args.touches).items():
                row = time_solves(model, goal, args.solves)
                ratios.append(row["grid_s"] / row["band_s"])
                agree += row["same"]
                n += 1
                for k in totals:
                    totals[k] += row[k]
                lines.append(f"| {name} ({group}) | {label} | {row['charts']:.1f} | "
                             f"{row['grid_s']:.3f} | {row['band_s']:.3f} | {ratios[-1]:.2f} | "
                             f"{'yes' if row['same'] else 'no'} |")
                print(lines[-1], file=sys.stderr, flush=True)
    ratio = totals["grid_s"] / totals["band_s"]
    lines += ["", f"All models: whole grid {totals['grid_s']:.2f} s, narrow band "
              f"{totals['band_s']:.2f} s per solve, summed over the models: **{ratio:.2f}×**; "
              f"per model median {np.median(ratios):.2f}× (range {min(ratios):.2f}–"
              f"{max(ratios):.2f}×); the same plans on {agree} of {n} models."]
    text = "\n".join(lines) + "\n"
    print(text)
    (RESULTS / "bench_focus_plan.md").write_text(text)


if __name__ == "__main__":
    main()
