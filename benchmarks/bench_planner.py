"""Benchmark of the GPAtlasRRT planner (``gpatlas.atlas.planner``).

Run ``python benchmarks/bench_planner.py [--repeats R] [--views V]``: prints a markdown report
and writes ``benchmarks/results/bench_planner.md``.

``python benchmarks/bench_planner.py --compare LABEL=SRC [LABEL=SRC ...] [--rounds R]`` times
the full atlas (variance target 1e9, 300 charts) of this checkout against other checkouts of
the package (``SRC``: their ``src`` folder, e.g. a ``git worktree`` of commit 34521bc): every
round runs one worker process per version, alternately (``PYTHONPATH=SRC``, one BLAS thread),
each timing ``--views`` views × one seed per round at N = 700 and 2000 with the ``paper`` and
``forest`` atlas parameters; the plans of every version are compared with this checkout's
(same number of charts and parents, largest centre difference), and the CPU-time ratios are
written to ``benchmarks/results/bench_planner_compare.md``. The worker uses only the API that
both versions share (the variance target was an ``AtlasParams`` field before it became an
argument of ``solve``).

Setup: partial views of a sphere-ish ellipsoid (semi-axes 10, 9, 8 cm; random pose, the half
facing a random camera, 0.5 mm noise), N training points in total (N − 15 surface points + the
15 prior points of ``GPParams``), a ``ShapeModel`` with the original's values
(``GPParams.paper()``). For every N, ``V`` views × ``R`` planner seeds are timed (after one
untimed warm-up solve per view, because memory touched for the first time is slow here):

- "solve": a normal next-touch plan (variance target 0.1, stops at the first solution);
- "full atlas": variance target 1e9, so no chart is a solution and the atlas grows to
  ``max_charts`` = 300 (status "budget") unless it covers the surface first ("converged");
- "coverage check": what the forest pays each time the atlas is exhausted (marching cubes of
  the mean at ``coverage_resolution`` = 32, the variance at the vertices no chart covers),
  timed with no chart at all (the worst case: every vertex needs its variance).

Three atlas parameter sets are measured: ``paper`` (``AtlasParams.paper()``: variance ranked
on the tangent plane, one tree), ``forest`` (``AtlasParams()``, the default preset's: ``paper``
with ``limits.max_trees`` = 8, i.e. an exhausted atlas is checked against the predicted surface
and new trees are rooted where it is uncovered) and ``projected`` (``forest`` with
``sampling.sample_variance = "projected"``: ranked at the projected point). When threadpoolctl
is importable the whole run is repeated with BLAS limited to one thread: the GP's many small
triangular solves suffer from thread hand-off on this 2-core machine, especially when other
processes compete for the cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from gpatlas.atlas.planner import AtlasParams, AtlasRRT, _Atlas
from gpatlas.geometry import ellipsoid_view
from gpatlas.gp.shape import GPParams, ShapeModel
from gpatlas.presets import get_preset

SIZES = (250, 700, 2000)
try:
    ATLAS_PARAMS = {"paper": AtlasParams.paper(), "forest": get_preset("default").atlas,
                    "projected": AtlasParams().with_(**{"sampling.sample_variance": "projected"})}
except TypeError:  # an older gpatlas (flat AtlasParams) running the --compare worker
    ATLAS_PARAMS = {}
#: The variance target of each mode (see above).
TARGETS = {"solve": 0.1, "full atlas": 1e9}
AXES_M = np.array([0.10, 0.09, 0.08])
N_PRIORS = 15
SEED = 20240612
TARGET_S = 0.5  # full 300-chart atlas at N = 700
RESULTS = Path(__file__).resolve().parent / "results" / "bench_planner.md"



def run_case(models, params: AtlasParams, target: float, repeats: int) -> dict:
    times, cpu, var_times, charts, statuses = [], [], [], [], {}
    planner = AtlasRRT(params)
    for v, model in enumerate(models):
        planner.solve(model, np.random.default_rng(10_000 + v), target)  # warm-up, untimed
        for r in range(repeats):
            c0 = time.process_time()
            plan = planner.solve(model, np.random.default_rng(1000 * v + r), target)
            cpu.append(time.process_time() - c0)
            times.append(plan.time_s)
            var_times.append(plan.time_variance_s)
            charts.append(plan.n_charts)
            statuses[plan.status] = statuses.get(plan.status, 0) + 1
    times, charts = np.array(times), np.array(charts)
    return {"time": np.percentile(times, [25, 50, 75]),
            "charts": np.percentile(charts, [25, 50, 75]),
            "cpu": float(np.median(cpu)),
            "var_share": float(np.sum(var_times) / np.sum(times)),
            "ms_per_chart": float(1e3 * np.sum(times) / np.sum(charts)),
            "statuses": statuses}


def fmt_iqr(q, scale=1.0, digits=3) -> str:
    lo, med, hi = (x * scale for x in q)
    return f"{med:.{digits}f} [{lo:.{digits}f}–{hi:.{digits}f}]"


def measure(repeats: int, views: int, label: str) -> tuple[list[str], dict]:
    rows, headline = [], {}
    for n in SIZES:
        rng = np.random.default_rng(SEED + n)
        models = [ShapeModel(GPParams.paper()).fit(ellipsoid_view(rng, n - N_PRIORS, AXES_M))
                  for _ in range(views)]
        assert all(m.gp_.n_ == n for m in models)
        for preset, params in ATLAS_PARAMS.items():
            for mode, target in TARGETS.items():
                res = run_case(models, params, target, repeats)
                st = ", ".join(f"{k} {v}" for k, v in sorted(res["statuses"].items()))
                rows.append(f"| {label} | {n} | {preset} | {mode} | {fmt_iqr(res['time'])} | "
                            f"{res['cpu']:.3f} | {fmt_iqr(res['charts'], digits=0)} | "
                            f"{res['ms_per_chart']:.2f} | "
                            f"{100 * res['var_share']:.0f} % | {st} |")
                print(rows[-1], flush=True)
                headline[(n, preset, mode)] = res
        rows.append(coverage_row(models, label, n))
        print(rows[-1], flush=True)
    return rows, headline


def coverage_row(models, label: str, n: int) -> str:
    """Time of the forest's coverage check, paid once each time the atlas is exhausted,
    with an empty atlas (every vertex is uncovered: the worst case)."""
    planner = AtlasRRT(ATLAS_PARAMS["forest"])
    times = []
    for model in models:
        planner._uncovered_above_target(model, _Atlas(1), TARGETS["solve"])  # warm-up
        t = time.perf_counter()
        planner._uncovered_above_target(model, _Atlas(1), TARGETS["solve"])
        times.append(time.perf_counter() - t)
    q = np.percentile(times, [25, 50, 75])
    return (f"| {label} | {n} | forest | coverage check (32³, no chart yet) | {fmt_iqr(q)} "
            "| – | – | – | – | – |")


# --------------------------------------------------------------------------- --compare
COMPARE_SIZES = (700, 2000)
COMPARE_PRESETS = ("paper", "forest")
COMPARE_RESULTS = RESULTS.with_name("bench_planner_compare.md")


def compare_worker(views: int, seed: int) -> None:
    """Print a JSON list of full-atlas solves (one seed per view) for this process'
    ``gpatlas`` (any version since 34521bc)."""
    import inspect
    import json

    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)  # after the imports: a library loaded later keeps its threads
    new_api = "goal" in inspect.signature(AtlasRRT.solve).parameters
    out = []
    for n in COMPARE_SIZES:
        rng = np.random.default_rng(SEED + n)
        models = [ShapeModel(GPParams.paper()).fit(ellipsoid_view(rng, n - N_PRIORS, AXES_M))
                  for _ in range(views)]
        for preset in COMPARE_PRESETS:
            params = AtlasParams.paper() if preset == "paper" else get_preset("default").atlas
            if not new_api:
                params = params.with_(variance_target=1e9)
            planner = AtlasRRT(params)

            def solve(model, r, planner=planner):
                rng = np.random.default_rng(r)
                return planner.solve(model, rng, 1e9) if new_api else planner.solve(model, rng)

            for v, model in enumerate(models):
                solve(model, 10_000 + v)  # warm-up, untimed
                c0, t0 = time.process_time(), time.perf_counter()
                plan = solve(model, 1000 * v + seed)
                out.append({"n": n, "preset": preset, "view": v, "seed": seed,
                            "cpu": time.process_time() - c0, "wall": time.perf_counter() - t0,
                            "n_charts": plan.n_charts, "parents": plan.parents.tolist(),
                            "centres": [c.centre.tolist() for c in plan.charts]})
    print(json.dumps(out))


def compare(versions: list[str], rounds: int, views: int) -> None:
    import json
    import subprocess
    import sys

    labelled = [("this checkout", None)] + [tuple(v.split("=", 1)) for v in versions]
    here = str(Path(__file__).resolve())
    runs = {label: [] for label, _ in labelled}
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    for r in range(rounds):
        for label, src in labelled:
            env = dict(os.environ)
            if src is not None:
                env["PYTHONPATH"] = str(Path(src).resolve())
            text = subprocess.run([sys.executable, here, "--worker", str(r), "--views",
                                   str(views)], env=env, check=True, capture_output=True,
                                  text=True).stdout
            runs[label] += json.loads(text.splitlines()[-1])
            print(f"round {r}: {label} done", flush=True)
    load1 = os.getloadavg()
    mine = {(x["n"], x["preset"], x["view"], x["seed"]): x for x in runs["this checkout"]}
    header = ("| N | atlas params | version | CPU s per full atlas, median [IQR] | wall s, "
              "median | charts | ratio (version CPU / this checkout's) | same plans |")
    lines = ["# GPAtlasRRT full atlas: this checkout vs earlier versions", "",
             f"Generated by `python benchmarks/bench_planner.py --compare "
             f"{' '.join(label + '=SRC' for label, _ in labelled[1:])} --rounds {rounds} "
             f"--views {views}` in {time.perf_counter() - t0:.0f} s on {platform.machine()}, "
             f"{os.cpu_count()} CPUs, Python {platform.python_version()}, numpy "
             f"{np.__version__}; one BLAS thread; load average at start / end "
             f"{load0[0]:.2f} / {load1[0]:.2f} (other processes share the 2 cores).", "",
             f"Every round runs one worker process per version, alternately; each worker "
             f"times {views} views × 1 seed (the round's) per row after an untimed warm-up "
             f"solve per view: {rounds * views} full atlases (variance target 1e9, "
             "max_charts = 300) per row and version. 'same plans': the same number of charts "
             "and the same parent of every chart for every seed, with the largest difference "
             "of a chart centre (normalised units).", "", header,
             "|---|---|---|---|---|---|---|---|"]
    for n in COMPARE_SIZES:
        for preset in COMPARE_PRESETS:
            base = [x for x in runs["this checkout"] if x["n"] == n and x["preset"] == preset]
            base_cpu = float(np.median([x["cpu"] for x in base]))
            for label, _ in labelled:
                rows = [x for x in runs[label] if x["n"] == n and x["preset"] == preset]
                cpu = np.array([x["cpu"] for x in rows])
                q = np.percentile(cpu, [25, 50, 75])
                same, worst = True, 0.0
                for x in rows:
                    y = mine[(x["n"], x["preset"], x["view"], x["seed"])]
                    if x["n_charts"] != y["n_charts"] or x["parents"] != y["parents"]:
                        same = False
                        continue
                    worst = max(worst, float(np.max(np.abs(np.subtract(x["centres"],
                                                                        y["centres"])))))
                verdict = (f"yes (max centre difference {worst:.1e})" if same
                           else "no")
                lines.append(f"| {n} | {preset} | {label} | {q[1]:.3f} [{q[0]:.3f}–{q[2]:.3f}] "
                             f"| {np.median([x['wall'] for x in rows]):.3f} | "
                             f"{int(np.median([x['n_charts'] for x in rows]))} | "
                             f"{q[1] / base_cpu:.2f}× | {verdict} |")
    COMPARE_RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {COMPARE_RESULTS}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="planner seeds per view")
    ap.add_argument("--views", type=int, default=4, help="partial views per training size")
    ap.add_argument("--compare", nargs="+", metavar="LABEL=SRC",
                    help="time the full atlas against these checkouts' src folders")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (--compare)")
    ap.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        return compare_worker(args.views, args.worker)
    if args.compare:
        return compare(args.compare, args.rounds, args.views)
    try:
        from threadpoolctl import threadpool_info, threadpool_limits
    except ImportError:  # optional: only the default threading is measured
        threadpool_limits, threadpool_info = None, None
    blas = ([f"{i['internal_api']} {i.get('version')} ({i['num_threads']} threads)"
             for i in threadpool_info() if i["user_api"] == "blas"] if threadpool_info else [])
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    header = ("| BLAS threads | N | atlas params | mode | wall s, median [IQR] | CPU s, median "
              "| charts, median [IQR] | wall ms / chart | variance share | statuses |\n"
              "|---|---|---|---|---|---|---|---|---|---|")
    print(header)
    rows, head_default = measure(args.repeats, args.views, "default")
    head_one = None
    if threadpool_limits is not None:
        with threadpool_limits(limits=1, user_api="blas"):
            more, head_one = measure(args.repeats, args.views, "1")
        rows += more
    load1 = os.getloadavg()
    lines = [
        "# GPAtlasRRT planner benchmark",
        "",
        f"Generated by `benchmarks/bench_planner.py --repeats {args.repeats} --views "
        f"{args.views}` in {time.perf_counter() - t0:.0f} s on {platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}, numpy {np.__version__}"
        f"{'; BLAS: ' + ', '.join(blas) if blas else ''}.",
        f"Load average at start / end: {load0[0]:.2f} / {load1[0]:.2f} (other processes on "
        f"the machine inflate the multi-threaded BLAS numbers most).",
        "",
        "Partial views of a sphere-ish ellipsoid (semi-axes 10, 9, 8 cm), N training points "
        "(15 of them priors); "
        f"{args.views} views × {args.repeats} planner seeds per row, warm runs. 'solve' = "
        "variance target 0.1; 'full atlas' = variance target 1e9 (no solution can stop the "
        "atlas before max_charts = 300). 'variance share' = wall time in GP variance evaluation "
        "/ plan wall time. 'CPU s' = process CPU time per plan (all threads): with one BLAS "
        "thread it is what the plan costs without competing processes; with several threads "
        "it also counts the threads' spin-waiting.",
        "",
        header,
        *rows,
        "",
    ]
    for label, head in (("default BLAS threads", head_default), ("1 BLAS thread", head_one)):
        if head is None:
            continue
        for preset in ATLAS_PARAMS:
            res = head[(700, preset, "full atlas")]
            med, cpu = res["time"][1], res["cpu"]
            verdict = "meets" if med < TARGET_S else "misses"
            lines.append(f"- Target (full 300-chart atlas < {TARGET_S} s at N = 700), "
                         f"{label}, {preset} atlas parameters: median wall {med:.3f} s "
                         f"({verdict} it), CPU {cpu:.3f} s.")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-4:]))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
