"""What hyperparameter estimation costs per touch (issue #12: at most +50 % of plan + update).

Run ``python benchmarks/bench_hyper.py [--touches T] [--views V]``: prints a markdown report
and writes ``benchmarks/results/bench_hyper.md``.

Setup: a partial view of an ellipsoid (semi-axes 10, 9, 8 cm, 0.5 mm noise) with N = 700
training points (685 surface + 15 prior points), then T touches, each one planned with
GPAtlasRRT (the default preset's atlas, variance target 0.1) and added as one new point of the
view's surface (an incremental update). The same views, touches and planner seeds run
with ``GPParams(hyperparameters="fixed")`` and ``"ml"`` (the default: the closed-form amplitude
after every update, the kernel scale and noise ratios re-estimated every ``hyper_every`` = 10
updates), alternating per view, in one process; one BLAS thread, as the command line uses.
The ratio is of the mean plan + update time per touch.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from gpatlas.atlas.planner import AtlasRRT
from gpatlas.geometry import ellipsoid_view
from gpatlas.gp.shape import GPParams, ShapeModel

AXES = (0.10, 0.09, 0.08)
N_SURFACE = 685


def run_view(mode: str, view: int, touches: int) -> tuple[float, float, int]:
    """Mean plan and update seconds per touch, and the number of estimates, for one view."""
    # the touches: further points of the same view's surface (timing does not depend on where)
    points = ellipsoid_view(np.random.default_rng(view), N_SURFACE + touches, AXES, noise=5e-4)
    cloud, touched = points[:N_SURFACE], points[N_SURFACE:]
    model = ShapeModel(GPParams(hyperparameters=mode)).fit(cloud)
    plan_s = update_s = 0.0
    for k in range(touches):
        t = time.perf_counter()
        AtlasRRT().solve(model, np.random.default_rng(k), 0.1)
        plan_s += time.perf_counter() - t
        t = time.perf_counter()
        model.add_surface(touched[k:k + 1])
        update_s += time.perf_counter() - t
    return plan_s / touches, update_s / touches, model.hyperparameters_["estimates"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--touches", type=int, default=20)
    parser.add_argument("--views", type=int, default=3)
    args = parser.parse_args()
    results = {"fixed": [], "ml": []}
    with threadpool_limits(limits=1, user_api="blas"):
        run_view("ml", 99, 2)  # warm-up (imports, first-touch memory)
        for view in range(args.views):
            for mode in ("fixed", "ml"):
                results[mode].append(run_view(mode, view, args.touches))
    lines = ["# Hyperparameter estimation per touch (N = 700)", "",
             f"{args.views} views × {args.touches} touches, one BLAS thread; mean seconds per "
             "touch.", "",
             "| hyperparameters | plan s | update s | plan + update s | estimates per run |",
             "|---|---|---|---|---|"]
    totals = {}
    for mode, rows in results.items():
        plan, update, estimates = (np.mean([r[i] for r in rows]) for i in range(3))
        totals[mode] = plan + update
        lines.append(f"| {mode} | {plan:.4f} | {update:.4f} | {plan + update:.4f} | "
                     f"{estimates:.1f} |")
    ratio = totals["ml"] / totals["fixed"]
    lines += ["", f"ml / fixed (plan + update per touch): **{ratio:.2f}×**"]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(__file__).resolve().parent / "results" / "bench_hyper.md"
    out.write_text(text)


if __name__ == "__main__":
    main()
