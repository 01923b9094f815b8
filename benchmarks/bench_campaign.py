"""Campaign throughput: ``--workers 1`` (in-process) vs ``--workers 2`` (local process pool).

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
pays its start-up (imports, building the meshes) once: longer runs amortise it.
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


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:3]]
    print(main(*args))
