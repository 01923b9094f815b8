"""Where does the planner touch, and can the robot's own touches say when the shape is
known? (issue #12)

Before each touch the planner puts the surface somewhere (a poke's target, a slide's path);
the contact shows where it is. ``prediction_error_m`` (:func:`gpatlas.actions.
prediction_error_m`, in every touch record) is that distance, which a robot measures without
any ground truth. Two stop rules built on it are evaluated here, afterwards, on each run's
sequence (the planner does not depend on them): *K confirmations* (each of the last K planned
touches within the tolerance τ of its prediction) and a *calibrated σ_f* (the GP's σ_f scaled
by the rms of prediction error / σ_f at the touches so far; stop when 1.96 × that × the
largest σ_f on the surface ≤ τ). Is the shape then known, with ``within_tolerance`` ≥ 0.90
at τ?

Run, e.g. (the recorded campaigns, docs/BENCHMARKS.md)::

    python benchmarks/bench_confirm.py --variant "focus=atlas.roots.focus=0.5" \
        --variant "base=" --seeds 0 --max-touches 20 --tolerance-mm 5

Every run is the default preset with the variant's ``--set`` changes (as bench_goal.py) and
the goal ``--tolerance τ``, the ray probe, the whole budget (the band check does not stop
these runs). After every touch: the prediction error, σ_f at the planned path and the largest
σ_f on the surface (the per-touch surface ``frames.npz``, 40³, the nearest vertex), and that
surface's ``within_tolerance`` at 3, 5 and 10 mm against 5,000 samples of the true surface.
Rows: ``--rows`` (JSON lines; a rerun skips the runs already there); the report:
``benchmarks/results/`` + ``--report``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from _objects import evaluation_objects
from bench_goal import parse_variant
from gpatlas.actions import action_from_dict
from gpatlas.eval.metrics import reconstruction_points, sample_surface, surface_metrics
from gpatlas.eval.run import RunSpec, run_simulated
from gpatlas.folders.run import read_frames
from gpatlas.gp.band import Z95
from gpatlas.presets import apply_settings, get_preset

RESULTS = Path(__file__).resolve().parent / "results"
#: Tolerances (metres) at which each frame's within_tolerance is measured.
MEASURED_AT_M = (0.003, 0.005, 0.010)
#: The K of the stop rule evaluated afterwards (the report's columns; ``--confirmations``).
CONFIRMATIONS = (3, 5, 8)
_MESHES: dict = {}


def _run(job) -> dict:
    variant, settings, name, strategy, seed, touches, tolerance_m = job
    warnings.simplefilter("ignore")
    preset = apply_settings(get_preset("default"), settings).with_(
        **{"stop.max_touches": touches, "stop.tolerance_m": tolerance_m})
    mesh = _MESHES[name]
    truth = sample_surface(mesh, 5000, np.random.default_rng(12345))
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        result = run_simulated(RunSpec(name, strategy, preset, seed, "ray"), mesh, out_dir=tmp,
                               progress=lambda record, entry: records.append(record))
        frames = read_frames(tmp)
    if [f.touch for f in frames] != list(range(result["touches"] + 1)):
        raise RuntimeError(f"{name}: frames {[f.touch for f in frames]} are not one per touch")
    within = {str(t): [] for t in MEASURED_AT_M}
    rng = np.random.default_rng(0)
    sigma_max, sigma_at_touch = [], []  # σ_f: the largest on each frame; at each planned path
    for frame, record in zip(frames[:-1], records, strict=True):
        path = action_from_dict(record.action).path
        nearest = cKDTree(frame.vertices).query(path)[1] if len(frame.vertices) else []
        sigma_at_touch.append(float(np.sqrt(np.max(frame.variance[nearest])))
                              if len(nearest) else None)
    for frame in frames:  # frame k: after k touches (0: the camera view)
        sigma_max.append(float(np.sqrt(np.max(frame.variance))) if len(frame.variance)
                         else None)
        recon = reconstruction_points(trimesh.Trimesh(frame.vertices, frame.faces,
                                                      process=False), 5000, rng)
        for t in MEASURED_AT_M:
            within[str(t)].append(surface_metrics(recon, truth, tolerance=t).within_tolerance)
    return {"variant": variant, "object": name, "strategy": strategy, "seed": seed,
            "tolerance_m": tolerance_m,
            "touches": result["touches"], "stop_reason": result["stop_reason"],
            "errors": [r.extra.get("prediction_error_m") for r in records],
            "planned": [r.plan_status != "naive" for r in records],
            "within": within, "sigma_max": sigma_max, "sigma_at_touch": sigma_at_touch,
            "final_within": result["within_tolerance"],
            "final_mean_nn_m": result["mean_nn_m"]}


def stop_touch(errors, planned, k: int, tolerance_m: float) -> int | None:
    """The touch count at which K = k confirmations stop (the last k touches planned, each
    with a prediction error ≤ τ), or None."""
    for n in range(k, len(errors) + 1):
        last = range(n - k, n)
        if all(planned[i] and errors[i] is not None and errors[i] <= tolerance_m
               for i in last):
            return n
    return None


def calibrated_stop(row, tolerance_m: float, min_touches: int = 3) -> int | None:
    """The touch count at which a σ_f calibrated by the touches stops: c² = the mean of
    (prediction error / σ_f at the planned path)² over the planned touches so far (a touch
    without contact counts as an error of 3 σ_f), and the stop when 1.96 c · the largest σ_f
    on the surface ≤ τ; None if it never does within the budget."""
    ratios = []
    for n, (e, p, s) in enumerate(zip(row["errors"], row["planned"], row["sigma_at_touch"],
                                      strict=True), start=1):
        if p and s:
            ratios.append(3.0 if e is None else e / s)
        top = row["sigma_max"][n]
        if len(ratios) >= min_touches and top is not None \
                and Z95 * np.sqrt(np.mean(np.square(ratios))) * top <= tolerance_m:
            return n
    return None


def _cell(sel, t, stops) -> str:
    stops = [(r, n) for r, n in zip(sel, stops, strict=True) if n is not None]
    honest = sum(r["within"][str(t)][n] >= 0.9 for r, n in stops)
    touches = np.mean([n for _, n in stops]) if stops else np.nan
    within = np.mean([r["within"][str(t)][n] for r, n in stops]) if stops else np.nan
    return f"{len(stops)} / {honest} / {touches:.1f} / {within:.2f}"


def report(rows: list[dict], groups: dict, command: str,
           confirmations=CONFIRMATIONS) -> str:
    tol = rows[0]["tolerance_m"]
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    lines = ["# Where the planner touches, and stopping on confirmed predictions (issue #12)",
             "", f"Generated by `{command}`: the default preset with the variant's changes and "
             f"the goal --tolerance {tol * 1e3:g} mm, the ray probe, the whole budget made. "
             "*within*: mean within_tolerance at τ of the per-touch surface (40³) after 0, 10, "
             "20 touches and at the end; *error*: median prediction error of the planned "
             "touches (their contact's distance from the planned path; a touch without "
             "contact counted as 'missed'); *σ_f ratio*: median of σ_f at the touch over the "
             "largest σ_f on the surface before it. The stop rules, applied afterwards to "
             "each run's sequence (the planner does not depend on them), as *stopped / honest "
             "/ touches / within*: runs stopped within the budget, of those the ones with "
             "within_tolerance ≥ 0.90 at τ then, the mean touches and within_tolerance at the "
             "stop. *K = k*: the last k planned touches each within τ; *calibrated σ_f*: "
             "1.96 c σ_f,max ≤ τ, with c the rms of prediction error / σ_f over the touches "
             "so far (at least 3). *mean_nn*: the final surface's (64³, result.json); *vs "
             f"{variants[0]}*: runs whose final within is higher / lower by more than 0.02 "
             "than the same run's (object, strategy, seed) with that variant.", "",
             "| objects | variant | strategy | runs | within 0 / 10 / 20 / end | mean_nn mm "
             f"| vs {variants[0]} | error mm "
             "(missed) | σ_f ratio | " + " | ".join(f"K = {k}" for k in confirmations)
             + " | calibrated σ_f |",
             "|---|---|---|---|---|---|---|---|---|" + "---|" * (len(confirmations) + 1)]
    first = {(r["object"], r["strategy"], r["seed"]): r["within"][str(tol)][-1]
             for r in rows if r["variant"] == variants[0]}
    for group in ("built-in", "scanned"):
        for v in variants:
            for strategy in sorted({r["strategy"] for r in rows}):
                sel = [r for r in rows if (r["variant"], r["strategy"]) == (v, strategy)
                       and groups[r["object"]] == group]
                if not sel:
                    continue
                w = np.array([r["within"][str(tol)] for r in sel])
                marks = [min(10, w.shape[1] - 1), min(20, w.shape[1] - 1), -1]
                planned = [e for r in sel
                           for e, p in zip(r["errors"], r["planned"], strict=True) if p]
                hits = [e for e in planned if e is not None]
                ratio = [s / r["sigma_max"][i] for r in sel
                         for i, s in enumerate(r["sigma_at_touch"]) if s and r["sigma_max"][i]]
                cells = [_cell(sel, tol, [stop_touch(r["errors"], r["planned"], k, tol)
                                          for r in sel]) for k in confirmations]
                cells.append(_cell(sel, tol, [calibrated_stop(r, tol) for r in sel]))
                paired = [(r["within"][str(tol)][-1], first[key]) for r in sel
                          if (key := (r["object"], r["strategy"], r["seed"])) in first]
                versus = "—" if v == variants[0] else (
                    f"{sum(a > b + 0.02 for a, b in paired)} / "
                    f"{sum(a < b - 0.02 for a, b in paired)} of {len(paired)}")
                lines.append(
                    f"| {group} | {v} | {strategy} | {len(sel)} | {w[:, 0].mean():.2f} / "
                    f"{w[:, marks[0]].mean():.2f} / {w[:, marks[1]].mean():.2f} / "
                    f"{w[:, -1].mean():.2f} | "
                    f"{np.mean([r['final_mean_nn_m'] for r in sel]) * 1e3:.2f} | {versus} | "
                    f"{np.median(hits) * 1e3:.1f} "
                    f"({len(planned) - len(hits)}) | {np.median(ratio):.2f} | "
                    + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", action="append", required=True,
                        help="NAME=KEY=VALUE[,KEY=VALUE...] (as bench_goal.py); NAME= is the "
                             "default preset")
    parser.add_argument("--group", default="built-in,scanned")
    parser.add_argument("--strategies", default="atlas-poke,atlas-slide")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--max-touches", type=int, default=30)
    parser.add_argument("--tolerance-mm", type=float, default=5.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rows", type=Path, default=RESULTS / "bench_confirm.jsonl")
    parser.add_argument("--report", default="bench_confirm.md")
    parser.add_argument("--confirmations", default=",".join(map(str, CONFIRMATIONS)),
                        help="the K of the report's K-confirmation columns")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    groups = {}
    for group, name, mesh in evaluation_objects():
        if group in args.group:
            _MESHES[name], groups[name] = mesh, group
    variants = dict(parse_variant(v) for v in args.variant)
    seeds = [int(x) for x in args.seeds.split(",")]
    tol = args.tolerance_mm * 1e-3
    t0 = time.perf_counter()
    if not args.report_only:
        done = set()
        if args.rows.exists():
            done = {(r["variant"], r["object"], r["strategy"], r["seed"], r["tolerance_m"])
                    for r in map(json.loads, args.rows.read_text().splitlines())}
        jobs = [(v, settings, name, s, seed, args.max_touches, tol)
                for v, settings in variants.items() for name in _MESHES
                for s in args.strategies.split(",") for seed in seeds
                if (v, name, s, seed, tol) not in done]
        print(f"{len(jobs)} runs to make", flush=True)
        with Pool(args.workers) as pool, args.rows.open("a") as out:
            for row in pool.imap_unordered(_run, jobs):
                out.write(json.dumps(row) + "\n")
                out.flush()
                print(row["variant"], row["object"], row["strategy"], row["seed"],
                      row["touches"],
                      f"{row['final_within']:.3f}", flush=True)
    rows = [r for r in map(json.loads, args.rows.read_text().splitlines())
            if r["tolerance_m"] == tol and r["object"] in groups and r["variant"] in variants
            and r["seed"] in seeds and r["strategy"] in args.strategies.split(",")]
    command = ("python benchmarks/bench_confirm.py"
               + "".join(f" --variant \"{v}\"" for v in args.variant)
               + f" --group {args.group} --strategies "
               f"{args.strategies} --seeds {args.seeds} --max-touches {args.max_touches} "
               f"--tolerance-mm {args.tolerance_mm:g}")
    confirmations = [int(k) for k in args.confirmations.split(",")]
    if confirmations != list(CONFIRMATIONS):
        command += f" --confirmations {args.confirmations}"
    text = report(rows, groups, command, confirmations)
    print(text, f"\n{time.perf_counter() - t0:.0f} s", flush=True)
    (RESULTS / args.report).write_text(text)


if __name__ == "__main__":
    main()
