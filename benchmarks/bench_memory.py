"""Peak memory of the exact GP's fit (issue #14, part 3), old code against new.

Run ``python benchmarks/bench_memory.py --baseline-python OLD/bin/python`` where ``OLD`` is a
virtual environment with the baseline commit installed (``pip install -e .`` of a checkout of
34521bc); the new code is the interpreter running this script. Each fit runs in a fresh
subprocess (``OPENBLAS_NUM_THREADS=1``, as the command line runs: MEASURED.md found OpenBLAS's
multi-threaded Cholesky crashing at N >= 16,000) that reports its own peak resident set
(the ``VmHWM`` high-water mark of ``/proc/self/status``; ``ru_maxrss`` would keep the forking
parent's peak), its resident set before the fit (after a small warm-up fit that
allocates OpenBLAS's buffers), the fit's
wall time and the posterior mean at 50 fixed points (the old and new fits must agree).
Old and new are alternated per size. Prints a markdown table and writes
``benchmarks/results/bench_memory.md``.

Setup: N points on a noisy unit sphere plus the 15 prior points at radius 2 (as
``ShapeModel`` builds them), thin-plate kernel with R = 1.5 x the span (the default preset's
rule), noise variance 0.01.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "bench_memory.md"
SIZES = (5000, 20000)

CHILD = r"""
import json, sys, time
import numpy as np
from gpatlas.gp.kernels import ThinPlate
from gpatlas.gp.regression import ExactGP
from gpatlas.gp.shape import GPParams, prior_sphere_points

def rss_kb(key="VmRSS"):  # current (or, with VmHWM, peak) resident set, from /proc (Linux)
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(key))

n = int(sys.argv[1])
rng = np.random.default_rng(7)
d = rng.normal(size=(n, 3))
d /= np.linalg.norm(d, axis=1, keepdims=True)
X = np.vstack([d * (1 + 0.01 * rng.normal(size=(n, 1))), prior_sphere_points(GPParams())])
y = np.r_[np.zeros(n), np.ones(15)]
kernel = ThinPlate(R=1.5 * 4.0)  # span: prior points 4 apart
query = np.random.default_rng(8).uniform(-1.2, 1.2, size=(50, 3))
ExactGP(kernel).fit(X[:500], y[:500], 0.01)  # allocates OpenBLAS's own buffers
base = rss_kb()
t0 = time.perf_counter()
gp = ExactGP(kernel).fit(X, y, 0.01)
fit_s = time.perf_counter() - t0
mean = gp.predict(query, return_variance=False)
print(json.dumps({"n": len(X), "peak_kb": rss_kb("VmHWM"),
                  "base_kb": base, "fit_s": fit_s, "capacity": gp.capacity_,
                  "mean": mean.tolist()}))
"""


def run_child(python: str, n: int) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    out = subprocess.run([python, "-c", CHILD, str(n)], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline-python", required=True,
                        help="interpreter of a virtual environment with the baseline installed")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    args = parser.parse_args(argv)
    rows = ["| N (incl. 15 priors) | code | peak RSS (GB) | RSS before the fit (GB) | "
            "bytes per N² entry | fit (s) | capacity |",
            "|---:|---|---:|---:|---:|---:|---:|"]
    summary = []
    for n in args.sizes:
        result = {}
        for label, python in (("34521bc", args.baseline_python), ("new", sys.executable)):
            r = run_child(python, n)
            result[label] = r
            per_entry = (r["peak_kb"] - r["base_kb"]) * 1024 / r["n"] ** 2
            rows.append(f"| {r['n']} | {label} | {r['peak_kb'] * 1024 / 1e9:.2f} | "
                        f"{r['base_kb'] * 1024 / 1e9:.2f} | {per_entry:.2f} | "
                        f"{r['fit_s']:.1f} | {r['capacity']} |")
            print(rows[-1], flush=True)
        old, new = result["34521bc"], result["new"]
        diff = float(np.max(np.abs(np.subtract(old["mean"], new["mean"]))))
        summary.append(f"- N = {new['n']}: peak RSS {old['peak_kb'] * 1024 / 1e9:.2f} GB → "
                       f"{new['peak_kb'] * 1024 / 1e9:.2f} GB (ratio "
                       f"{old['peak_kb'] / new['peak_kb']:.2f}); largest difference of the "
                       f"posterior mean at 50 points {diff:.2e}.")
    big = result["new"]
    per_entry = (big["peak_kb"] - big["base_kb"]) * 1024 / big["n"] ** 2
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    # Resident memory bounds N at sqrt(free / per_entry); the kernel's heuristic overcommit
    # also refuses one allocation larger than RAM + swap, and the factor buffer is N² doubles
    # of address space (only the lower triangle is ever touched).
    n_resident = int(np.sqrt((mem - big["base_kb"] * 1024) / per_entry))
    n_address = int(np.sqrt(mem / 8))
    summary.append(f"- Measured {per_entry:.2f} resident bytes per N² entry at N = {big['n']}; "
                   f"on this {mem / 2**30:.1f} GiB machine that allows N ≈ {n_resident:,} by "
                   f"resident memory, but the N×N buffer of doubles needs N² × 8 bytes of "
                   f"address space, which the heuristic overcommit caps at RAM: N ≈ "
                   f"{min(n_resident, n_address):,} at most.")
    text = "\n".join(["# Exact GP fit: peak memory (issue #14, part 3)", "",
                      "`python benchmarks/bench_memory.py --baseline-python OLD/bin/python` "
                      "(one BLAS thread; each fit in a fresh process)", "", *rows, "",
                      *summary, ""])
    print("\n".join(summary))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)


if __name__ == "__main__":
    main()
