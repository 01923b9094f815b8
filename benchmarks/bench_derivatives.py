"""Cost of derivative (contact-normal) observations in the exact GP core.

Run ``python benchmarks/bench_derivatives.py``: prints a markdown table and writes
``benchmarks/results/bench_derivatives.md``. Every number is the best of ``REPEATS`` warm
repeats, all in one run.

Setup: N value rows (points on a unit-radius sphere, label 0, and 15 points on the radius-2
sphere labelled 1), thin-plate R = 1.5 × span, noise 1e-3; then the normals of ``contacts``
of the surface points as 3 axis rows each (e = x̂, ŷ, ẑ, targets the normal's components,
noise 1e-2). Compared with the same N value rows alone: fit, an update by one contact (3 rows;
for value rows: 3 points), predict (mean + variance) at 10,000 queries, and predict_full at
500 queries.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from gpatlas.gp.kernels import ThinPlate
from gpatlas.gp.regression import ExactGP

REPEATS = 3
N_SURFACE = 2000
CONTACTS = (0, 10, 100)
N_QUERIES, N_FULL = 10_000, 500
SEED = 20261217
RESULTS = Path(__file__).resolve().parent / "results" / "bench_derivatives.md"


def best_of(fn, setup=None) -> float:
    times = []
    for i in range(REPEATS + 1):
        state = setup() if setup is not None else None
        t0 = time.perf_counter()
        fn(state)
        if i:
            times.append(time.perf_counter() - t0)
    return min(times)


def unit(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def rows(rng, contacts: int):
    """Value rows (X, y, noise) and ``contacts`` normals as 3 derivative rows each."""
    surface = unit(rng.normal(size=(N_SURFACE, 3)))
    prior = 2.0 * unit(rng.normal(size=(15, 3)))
    X = np.vstack([surface, prior])
    y = np.r_[np.zeros(N_SURFACE), np.ones(15)]
    at = surface[rng.choice(N_SURFACE, size=contacts, replace=False)]
    Xd = np.repeat(at, 3, axis=0)
    Ed = np.tile(np.eye(3), (contacts, 1))
    yd = np.einsum("ij,ij->i", Ed, Xd)  # the outward normal of the unit sphere is x
    return X, y, Xd, Ed, yd


def main() -> None:
    rng = np.random.default_rng(SEED)
    Xq = rng.uniform(-1.5, 1.5, size=(N_QUERIES, 3))
    kernel = ThinPlate(R=1.5 * 4.0)
    lines = [
        "# bench_derivatives — derivative (normal) observations in ExactGP",
        "",
        f"Load average at start: {', '.join(f'{x:.2f}' for x in os.getloadavg())}. "
        f"Best of {REPEATS} warm repeats. N = {N_SURFACE} + 15 value rows, thin-plate "
        f"R = {kernel.R}; derivative rows = 3 per contact normal.",
        "",
        "| contacts (derivative rows) | fit (s) | update +1 contact (s) | update grew the "
        "buffer | predict 10k (s) | predict_full 500 (s) |",
        "|---:|---:|---:|:---:|---:|---:|",
    ]
    print("\n".join(lines), flush=True)
    for contacts in CONTACTS:
        X, y, Xd, Ed, yd = rows(rng, contacts + 1)  # the last contact is the update's
        Xa, ya, Ea = np.vstack([X, Xd[:-3]]), np.r_[y, yd[:-3]], \
            np.vstack([np.zeros_like(X), Ed[:-3]])
        noise = np.r_[np.full(len(X), 1e-3), np.full(len(Xd) - 3, 1e-2)]
        directions = Ea if contacts else None
        t_fit = best_of(lambda _, Xa=Xa, ya=ya, noise=noise, d=directions:
                        ExactGP(kernel).fit(Xa, ya, noise, directions=d))
        if contacts:
            new = (Xd[-3:], yd[-3:], 1e-2, Ed[-3:])
        else:  # value rows only: 3 surface points
            new = (X[:3] * 1.001, np.zeros(3), 1e-3, None)
        t_update = best_of(lambda gp, new=new: gp.update(new[0], new[1], new[2],
                                                           directions=new[3]),
                           setup=lambda Xa=Xa, ya=ya, noise=noise, d=directions:
                           ExactGP(kernel).fit(Xa, ya, noise, directions=d))
        gp = ExactGP(kernel).fit(Xa, ya, noise, directions=directions)
        # fit allocates n rounded up to 8 columns: an update past that copies the factor.
        grew = "yes" if gp.capacity_ < gp.n_ + 3 else "no"
        t_pred = best_of(lambda _, gp=gp: gp.predict(Xq))
        t_full = best_of(lambda _, gp=gp: gp.predict_full(Xq[:N_FULL]))
        lines.append(f"| {contacts} ({3 * contacts}) | {t_fit:.3f} | {t_update:.4f} | {grew} | "
                     f"{t_pred:.3f} | {t_full:.3f} |")
        print(lines[-1], flush=True)
    lines += ["", "Load average at end: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
