"""Old vs new exact-GP core on value-only data, alternated process by process.

``python benchmarks/bench_gp_ab.py --baseline OLD_SRC [--rounds 5]`` runs, ``rounds`` times,
one worker process importing gpatlas from ``OLD_SRC`` (a checkout's ``src`` folder, put first
on PYTHONPATH) and one importing this checkout's, alternately, so both see the same load. Each
worker times fit, update (+20 rows), predict (mean + variance, 10,000 queries), gradient,
mean_and_gradient and predict_full (2,000 queries) at N = 2000 + 15 priors, thin-plate
(best of 3 warm repeats) and prints JSON; the table is the best over rounds and new / old.
Writes ``benchmarks/results/bench_gp_ab.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
RESULTS = HERE / "results" / "bench_gp_ab.md"
OPS = ("fit", "update", "predict", "gradient", "mean_and_gradient", "predict_full")


def worker() -> None:
    import numpy as np

    from gpatlas.gp.kernels import ThinPlate
    from gpatlas.gp.regression import ExactGP

    rng = np.random.default_rng(7)
    d = rng.normal(size=(2020, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = np.vstack([0.9 * d, 2.0 * d[:15]])
    y = np.r_[np.zeros(2020), np.ones(15)]
    base, new = np.r_[0:2000, 2020:2035], np.r_[2000:2020]
    kernel, noise = ThinPlate(R=6.0), 1e-3
    Xq = rng.uniform(-1.2, 1.2, size=(10_000, 3))

    def best(fn, setup=lambda: None):
        times = []
        for i in range(4):
            state = setup()
            t0 = time.perf_counter()
            fn(state)
            if i:
                times.append(time.perf_counter() - t0)
        return min(times)

    gp = ExactGP(kernel).fit(X[base], y[base], noise)
    out = {
        "fit": best(lambda _: ExactGP(kernel).fit(X[base], y[base], noise)),
        "update": best(lambda g: g.update(X[new], y[new], noise),
                       lambda: ExactGP(kernel).fit(X[base], y[base], noise)),
        "predict": best(lambda _: gp.predict(Xq)),
        "gradient": best(lambda _: gp.gradient(Xq[:2000])),
        "mean_and_gradient": best(lambda _: gp.mean_and_gradient(Xq[:2000])),
        "predict_full": best(lambda _: gp.predict_full(Xq[:2000])),
    }
    print(json.dumps(out))


def run(src: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    res = subprocess.run([sys.executable, __file__, "--worker"], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="the old checkout's src folder")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker()
    if args.baseline is None:
        parser.error("--baseline is required")
    old, new = {k: [] for k in OPS}, {k: [] for k in OPS}
    load = os.getloadavg()
    for _ in range(args.rounds):
        for store, src in ((old, args.baseline), (new, SRC)):
            for k, v in run(src).items():
                store[k].append(v)
    lines = ["# bench_gp_ab — value-only fast path, old vs new (alternated processes)", "",
             f"{args.rounds} rounds; load average at start "
             f"{', '.join(f'{x:.2f}' for x in load)}, at end "
             f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}. Best over rounds of each "
             "worker's best of 3.", "",
             "| operation | old (s) | new (s) | new / old |", "|---|---:|---:|---:|"]
    for k in OPS:
        o, n = min(old[k]), min(new[k])
        lines.append(f"| {k} | {o:.4f} | {n:.4f} | {n / o:.3f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)


if __name__ == "__main__":
    main()
