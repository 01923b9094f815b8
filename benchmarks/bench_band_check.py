"""The band check's cost with σ_f bounded by a subset of the training rows, against the
prior's bound (before) and against σ_f evaluated everywhere (the reference twin).

Run ``python benchmarks/bench_band_check.py RUN_FOLDER ... [--repeats 3]``: prints a markdown
table and writes it to ``benchmarks/results/bench_band_check.md``.

Each run folder's final model is rebuilt from its session log (:func:`replay_session`) and
:func:`gpatlas.gp.band.band_check` (the default grid, 32³) is timed on it three ways,
alternating, best of ``--repeats``, BLAS on one thread: as it is (σ_f bounded by the GP given
``BandParams.bound_rows`` of its rows), with the prior's standard deviation as the bound (the
code before), and with σ_f exact at every grid point (:func:`band_check_everywhere`, the
reference twin). Each result's largest difference from the exact one in the boundary's
distance to the predicted surface is reported too.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from gpatlas.eval.session_run import replay_session
from gpatlas.gp import band

RESULT = Path(__file__).parent / "results" / "bench_band_check.md"


def _prior(model, grid, rows):
    return np.full(len(grid), np.sqrt(model.prior_variance_))


def _with_prior_bound(model):
    """The check as it was before: the prior's standard deviation as the bound."""
    subset_bound = band._sd_bound
    band._sd_bound = _prior
    try:
        return band.band_check(model)
    finally:
        band._sd_bound = subset_bound


VARIANTS = {"subset bound": band.band_check, "prior bound (before)": _with_prior_bound,
            "exact everywhere": band.band_check_everywhere}


def measure(model, repeats: int) -> dict:
    best, checks = {}, {}
    for _ in range(repeats):
        for name, check in VARIANTS.items():
            t = time.perf_counter()
            checks[name] = check(model)
            best[name] = min(best.get(name, np.inf), time.perf_counter() - t)
    exact = checks["exact everywhere"]
    return {name: (best[name], _largest_difference(checks[name], exact)) for name in VARIANTS}


def _largest_difference(check, exact) -> float:
    if check.distance_m.shape != exact.distance_m.shape:
        return float("nan")
    return float(np.max(np.abs(check.distance_m - exact.distance_m), initial=0.0))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    threadpool_limits(limits=1, user_api="blas")
    lines = ["| run | N | " + " | ".join(f"{n} s (Δ max mm)" for n in VARIANTS)
             + " | before / now |", "|---" * (len(VARIANTS) + 3) + "|"]
    for run in args.runs:
        model = replay_session(run).explorer.model_
        result = measure(model, args.repeats)
        cells = [f"{t:.2f} ({d * 1e3:.1e})" for t, d in result.values()]
        ratio = result["prior bound (before)"][0] / result["subset bound"][0]
        lines.append(f"| {run.name} | {model.gp_.n_} | " + " | ".join(cells)
                     + f" | {ratio:.1f}× |")
    command = "python benchmarks/bench_band_check.py " + " ".join(r.name for r in args.runs)
    text = "\n".join([f"# Band check cost (`{command}`)", "", *lines, ""])
    RESULT.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
