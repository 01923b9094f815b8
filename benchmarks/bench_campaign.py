"""Campaign throughput: ``--workers 1`` (in-process) vs ``--workers 2`` (local process pool).

``python benchmarks/bench_campaign.py --reports SEEDS`` measures instead the size of a
campaign's reports (``benchmarks/results/bench_campaign_reports.md``): the 4 objects ×
atlas-poke × SEEDS seeds with the default preset as it is (its touch budget and per-touch
history: the largest run reports), run with two workers, then ``write_campaign_report``; every
run report (loading the campaign's one plotly.js) is measured, and also the same report
written standalone (plotly.js embedded, as every campaign's run report was before), and both
are extrapolated to 100 runs.

Run ``python benchmarks/bench_campaign.py [REPEATS [TOUCHES]]``: prints a markdown table and writes
``benchmarks/results/bench_campaign.md``. Three settings: workers=1 and workers=2 as the CLI
runs them (one BLAS thread per run), and workers=1 with BLAS left free to use every core. They
run the same small campaign in the same process, alternately, ``REPEATS`` times each (default
2) into fresh folders; the table gives the best wall time of each (the machine may be shared),
the speed-up ratios, and whether the results.csv rows (timing columns excluded) are identical
to those of workers=2.

Campaign: 4 built-in objects × atlas-poke × 2 seeds = 8 runs, default preset with a budget of
TOUCHES touches (default 3) and a variance target of 0.01 (so that every run uses its whole
budget), per-touch history at 16³ and final surface at 32³ (every run also samples 20,000
ground-truth points and evaluates the metrics once per touch and twice more). Each pool worker
pays its imports once (longer runs amortise them); the meshes are built once, in the parent,
and sent with the runs.
"""

from __future__ import annotations

import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gpatlas.eval.benchmark import (
    CampaignSpec,
    builtin_campaign_objects,
    run_campaign,
)
from gpatlas.folders.campaign import TIMING_COLUMNS
from gpatlas.gp.surface import SurfaceParams
from gpatlas.presets import get_preset

OBJECTS = ("funnel", "jug", "kettle", "ladle")
STRATEGIES = ("atlas-poke",)
SEEDS = (0, 1)
VARIANCE_TARGET = 0.01
HISTORY_RESOLUTION = 16
SURFACE_RESOLUTION = 32
SETTINGS = {"workers=1": dict(workers=1), "workers=2": dict(workers=2),
            "workers=1, BLAS threads free": dict(workers=1, blas_threads=None)}
CONTROL_LOOP = 10_000_000
RESULTS = Path(__file__).resolve().parent / "results" / "bench_campaign.md"


def campaign(touches: int) -> CampaignSpec:
    preset = get_preset("default").with_(history_resolution=HISTORY_RESOLUTION,
                                         surface=SurfaceParams(resolution=SURFACE_RESOLUTION))
    return CampaignSpec(builtin_campaign_objects(OBJECTS), STRATEGIES, SEEDS, preset,
                        max_touches=touches, variance_target=VARIANCE_TARGET)


def comparable(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def same_rows(a, b) -> tuple[bool, float]:
    """(bit-identical?, largest relative difference of a float field)."""
    worst = 0.0
    for ra, rb in zip(comparable(a), comparable(b), strict=True):
        for key, va in ra.items():
            vb = rb.get(key)
            if isinstance(va, float) and isinstance(vb, float) and va != vb:
                worst = max(worst, abs(va - vb) / max(abs(va), abs(vb), 1e-300))
    return comparable(a) == comparable(b), worst


def _burn(n: int) -> int:
    total = 0
    for i in range(n):
        total += i * i
    return total


def control_speedup(n: int = CONTROL_LOOP) -> float:
    """How much parallelism the machine gives right now: two pure-Python busy loops in two
    spawned processes vs one after the other in this process."""
    import multiprocessing

    t0 = time.perf_counter()
    _burn(n)
    _burn(n)
    serial = time.perf_counter() - t0
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_burn, [10, 10])  # start the workers outside the timing
        t0 = time.perf_counter()
        pool.map(_burn, [n, n], chunksize=1)
        parallel = time.perf_counter() - t0
    return serial / parallel


def cpu_seconds() -> float:
    """CPU time of this process and of its finished children (the pool's workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main(repeats: int = 2, touches: int = 3) -> str:
    spec = campaign(touches)
    n_runs = len(spec.objects) * len(spec.strategies) * len(spec.seeds)
    walls = {name: [] for name in SETTINGS}
    cores = {name: [] for name in SETTINGS}
    rows = {}
    load_before = os.getloadavg()
    controls = [control_speedup()]
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
        for r in range(repeats):
            for i, (name, kwargs) in enumerate(SETTINGS.items()):
                t0, c0 = time.perf_counter(), cpu_seconds()
                result = run_campaign(spec, Path(tmp) / f"s{i}_r{r}", **kwargs)
                walls[name].append(time.perf_counter() - t0)
                cores[name].append((cpu_seconds() - c0) / walls[name][-1])
                assert all(row["status"] == "ok" for row in result), result
                rows.setdefault(name, result)
                print(f"{name}, repeat {r}: {walls[name][-1]:.1f} s", file=sys.stderr)
    controls.append(control_speedup())
    load_after = os.getloadavg()
    best = {name: min(v) for name, v in walls.items()}
    base = best["workers=1"]
    mean_run = np.mean([row["wall_time_s"] for row in rows["workers=1"]])
    lines = [
        "# Campaign throughput: --workers 1 vs --workers 2",
        "",
        f"Generated by `python benchmarks/bench_campaign.py {repeats} {touches}`.",
        "",
        f"Python {platform.python_version()}, numpy {np.__version__}, "
        f"{os.cpu_count()} CPUs ({platform.machine()}); load average "
        f"{load_before[0]:.1f} before, {load_after[0]:.1f} after (other processes share the "
        "machine). Control: two pure-Python busy loops in two processes ran "
        f"{controls[0]:.2f}× (before) and {controls[1]:.2f}× (after) as fast as one after "
        "the other: the parallelism the machine gave at the time (2.00× when idle).",
        f"Campaign: {len(OBJECTS)} objects ({', '.join(OBJECTS)}) × {', '.join(STRATEGIES)} × "
        f"{len(SEEDS)} seeds = {n_runs} runs; default preset, {touches} touches (variance "
        f"target {VARIANCE_TARGET}), history "
        f"{HISTORY_RESOLUTION}³, surface {SURFACE_RESOLUTION}³; exploration loop "
        f"{mean_run:.2f} s per run (workers=1).",
        f"Best of {repeats} alternating repeats (all times: "
        + "; ".join(f"{name}: " + ", ".join(f"{t:.1f}" for t in v) + " s"
                    for name, v in walls.items()) + ").",
        "",
        "| setting | wall time (s) | runs per minute | speed-up vs workers=1 | "
        "cores used (CPU s / wall s) | rows vs workers=2 |",
        "|---|---|---|---|---|---|",
    ]
    for name in SETTINGS:
        identical, worst = same_rows(rows[name], rows["workers=2"])
        same = "identical" if identical else f"differ (max rel. {worst:.1g})"
        k = int(np.argmin(walls[name]))
        lines.append(f"| {name} | {best[name]:.1f} | {60 * n_runs / best[name]:.1f} | "
                     f"{base / best[name]:.2f}× | {cores[name][k]:.2f} | {same} |")
    text = "\n".join(lines) + "\n"
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    return text


REPORTS_RESULTS = RESULTS.with_name("bench_campaign_reports.md")
REPORTS_TARGET_MB = 150.0  # 100 runs


def reports(seeds: int) -> str:
    from gpatlas.report import write_campaign_report
    from gpatlas.report.run import write_run_report

    spec = CampaignSpec(builtin_campaign_objects(OBJECTS), STRATEGIES, tuple(range(seeds)),
                        get_preset("default"))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_reports_") as tmp:
        out = Path(tmp) / "campaign"
        rows = run_campaign(spec, out, workers=2)
        assert all(row["status"] == "ok" for row in rows), rows
        write_campaign_report(out)
        shared = (out / "plotly.min.js").stat().st_size
        campaign_page = (out / "report.html").stat().st_size
        per_run, standalone = [], []
        for row in rows:
            folder = out / "runs" / row["run_id"]
            per_run.append((folder / "report.html").stat().st_size)
            alone = Path(tmp) / "alone" / row["run_id"]
            alone.mkdir(parents=True)
            for f in folder.iterdir():  # the run folder without its report
                if f.name != "report.html" and f.is_file():
                    (alone / f.name).write_bytes(f.read_bytes())
            standalone.append(write_run_report(alone, figures=False).stat().st_size)
        touches = [row["touches"] for row in rows]
    mb = 1e6
    total = (sum(per_run) + shared + campaign_page) / mb
    per, alone_mean = np.mean(per_run) / mb, np.mean(standalone) / mb
    at_100 = (100 * per + (shared + campaign_page) / mb)
    lines = [
        "# Campaign reports: size with one shared plotly.js",
        "",
        f"Generated by `python benchmarks/bench_campaign.py --reports {seeds}` in "
        f"{time.perf_counter() - t0:.0f} s.",
        "",
        f"Campaign: {len(OBJECTS)} objects ({', '.join(OBJECTS)}) × {', '.join(STRATEGIES)} × "
        f"{seeds} seeds = {len(rows)} runs, default preset as it is (touches per run: "
        f"{min(touches)}–{max(touches)}; per-touch history at the preset's resolution), "
        "two workers, then `write_campaign_report`.",
        "",
        "| | MB |",
        "|---|---|",
        f"| all reports of the campaign (run reports + plotly.min.js + report.html) | "
        f"{total:.2f} |",
        f"| plotly.min.js (once) | {shared / mb:.2f} |",
        f"| campaign report.html | {campaign_page / mb:.2f} |",
        f"| run report, mean [min–max] | {per:.2f} [{min(per_run) / mb:.2f}–"
        f"{max(per_run) / mb:.2f}] |",
        f"| the same run report standalone (plotly.js embedded), mean | {alone_mean:.2f} |",
        f"| **100 runs, extrapolated** (100 × mean run report + plotly.min.js + campaign "
        f"page) | **{at_100:.1f}** |",
        f"| 100 runs with standalone run reports, extrapolated | {100 * alone_mean:.1f} |",
        "",
        f"- Target (a campaign of 100 runs ≤ {REPORTS_TARGET_MB:g} MB of reports), "
        f"extrapolated from {len(rows)} runs: {at_100:.1f} MB "
        f"({'met' if at_100 <= REPORTS_TARGET_MB else 'not met'}).",
    ]
    text = "\n".join(lines) + "\n"
    REPORTS_RESULTS.write_text(text)
    return text


if __name__ == "__main__":
    if sys.argv[1:2] == ["--reports"]:
        print(reports(int(sys.argv[2]) if len(sys.argv) > 2 else 1))
    else:
        args = [int(a) for a in sys.argv[1:3]]
        print(main(*args))
