"""What hyperparameter estimation costs per touch in the explorer (issue #12: at most +50 %
of a touch's plan + update time).

Run ``python benchmarks/bench_explorer_cost.py [--touches T] [--strategy S] [--seed K]``:
prints a markdown report and writes ``benchmarks/results/bench_explorer_cost.md``.

``bench_hyper.py`` times the estimate with one surface point per touch. A touch in the
explorer adds more: its contacts, the free space along the probe's path (the inequality
f > 0) and the inside points behind the contacts (f < 0), each one model update in the
re-estimation schedule. This benchmark times the real loop instead: on every object of
``_objects.evaluation_objects`` (built-in, and scanned where ``../shared`` is beside the
checkout), the simulated camera's view and then T touches with the ray probe, under the
default preset with ``stop.tolerance_m`` = 5 mm (which these budgets never reach, so every run
makes T touches unless the planner gives up), with each of :data:`MODES`, in turn (the order
rotates per object), in one process, with one BLAS thread (as the command line does). The
times are the explorer's own per-touch records (``time_plan_s``, ``time_update_s``); the
simulation and the metrics are not timed.

What re-estimation adds is ``ml`` against ``ml-once``: the same kind of model, estimated at the
fit in both. Against ``fixed`` the ratio also contains what the estimated model costs the
planner (on it the atlas grows further before it finds a target). The modes plan
different touches once their models differ, so the ratios are of whole runs.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from _objects import evaluation_objects
from gpatlas.explore.loop import Explorer
from gpatlas.explore.strategies import make_strategy
from gpatlas.presets import get_preset
from gpatlas.sim.camera import DepthCamera
from gpatlas.sim.probe import RayProbe

RESULTS = Path(__file__).resolve().parent / "results"
#: The compared settings: the default's estimate (``ml``: at the fit, then every
#: ``hyper_every`` model updates), the same estimate made once at the fit and kept (only the
#: closed-form amplitude follows the data), and fixed hyperparameters.
MODES = {"fixed": {"gp.hyperparameters": "fixed"}, "ml-once": {"gp.hyper_every": 10**9},
         "ml": {}}


def run(mesh, mode: str, strategy: str, seed: int, touches: int) -> dict:
    """One exploration; its per-touch plan and update seconds and the model's size."""
    preset = get_preset("default").with_(**MODES[mode], **{"stop.max_touches": touches,
                                                          "stop.tolerance_m": 0.005})
    cloud = DepthCamera(preset.camera).capture(mesh, np.random.default_rng(seed))
    explorer = Explorer(make_strategy(strategy, preset.atlas), preset.gp, preset.stop,
                        preset.explorer, np.random.default_rng(seed)).start(cloud)
    fitted = explorer.model_
    n_initial, fit_estimates = fitted.n_points_, fitted.hyperparameters_["estimates"]
    explorer.run(RayProbe(mesh, preset.probe, rng=np.random.default_rng(seed)))
    records = explorer.records_
    return {"n_initial": n_initial, "n_final": explorer.model_.n_points_,
            "touches": len(records), "stop_reason": explorer.stop_reason_,
            "plan_s": sum(r.time_plan_s for r in records),
            "update_s": sum(r.time_update_s for r in records),
            "estimates": explorer.model_.hyperparameters_["estimates"] - fit_estimates}


def per_touch_s(row: dict) -> float:
    """Mean plan + update seconds per touch of one run."""
    return (row["plan_s"] + row["update_s"]) / max(row["touches"], 1)


def report(rows: list[dict], command: str) -> str:
    """The markdown report: one line per object, then the totals and the ratio."""
    lines = ["# Hyperparameter estimation per touch, in the explorer", "",
             f"`{command}`", "",
             "Mean plan + update seconds per touch (one BLAS thread); N: training points "
             "after the camera view → after the touches; estimates: re-estimations during "
             "the touches.", "",
             "| object | N (ml) | touches | " + " | ".join(f"s per touch {m}" for m in MODES)
             + " | ml / ml-once | ml / fixed | estimates (ml) |",
             "|---|---|---|" + "---|" * len(MODES) + "---|---|---|"]
    by_object = {}
    for row in rows:
        by_object.setdefault((row["group"], row["object"]), {})[row["mode"]] = row
    ratios = {"ml-once": [], "fixed": []}
    for (group, name), runs in by_object.items():
        per = {m: per_touch_s(runs[m]) for m in MODES}
        for base in ratios:
            ratios[base].append(per["ml"] / per[base])
        ml = runs["ml"]
        lines.append(f"| {name} ({group}) | {ml['n_initial']} → {ml['n_final']} | "
                     + " / ".join(str(runs[m]["touches"]) for m in MODES) + " | "
                     + " | ".join(f"{per[m]:.3f}" for m in MODES)
                     + f" | {ratios['ml-once'][-1]:.2f} | {ratios['fixed'][-1]:.2f} | "
                     f"{ml['estimates']} |")
    lines += ["", "| hyperparameters | touches | plan s per touch | update s per touch | "
              "plan + update s per touch | estimates per touch |", "|---|---|---|---|---|---|"]
    totals = {}
    for mode in MODES:
        sel = [r for r in rows if r["mode"] == mode]
        n = sum(r["touches"] for r in sel)
        plan, update = (sum(r[k] for r in sel) / n for k in ("plan_s", "update_s"))
        totals[mode] = plan + update
        lines.append(f"| {mode} | {n} | {plan:.4f} | {update:.4f} | {plan + update:.4f} | "
                     f"{sum(r['estimates'] for r in sel) / n:.2f} |")
    for base in ratios:
        lines += ["", f"ml / {base}, all touches: **{totals['ml'] / totals[base]:.2f}×**; "
                  f"per object: median {np.median(ratios[base]):.2f}×, largest "
                  f"{max(ratios[base]):.2f}×."]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--touches", type=int, default=20)
    parser.add_argument("--strategy", default="atlas-poke")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="bench_explorer_cost.md")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    rows = []
    t0 = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
        for k, (group, name, mesh) in enumerate(evaluation_objects()):
            # rotate which mode runs first, so that none always runs on a warm cache
            modes = list(MODES)
            for mode in modes[k % len(modes):] + modes[:k % len(modes)]:
                row = run(mesh, mode, args.strategy, args.seed, args.touches)
                rows.append({"group": group, "object": name, "mode": mode, **row})
                print(f"{name} {mode}: {row['touches']} touches, {per_touch_s(row):.3f} s "
                      f"per touch, {row['estimates']} estimates", file=sys.stderr)
    command = "python benchmarks/bench_explorer_cost.py " + " ".join(sys.argv[1:])
    text = report(rows, command.strip()) + \
        f"\nWall time {time.perf_counter() - t0:.0f} s.\n"
    print(text)
    (RESULTS / args.out).write_text(text)


if __name__ == "__main__":
    main()
