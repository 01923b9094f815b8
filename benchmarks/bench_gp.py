"""Benchmark of the exact GP core (fit, predict, incremental update) against scikit-learn.

Run ``python benchmarks/bench_gp.py``: prints a markdown table and writes
``benchmarks/results/bench_gp.md``. Everything is measured in one run on this machine; every
number is the best of ``REPEATS`` warm repeats (each timed call is preceded by an untimed
warm-up call, because memory touched for the first time is slow here).

Setup (ShapeModel-like): N points on a noisy sphere, normalised as ``ShapeModel`` does
(centroid at the origin, largest centroid distance 1), plus the 15 prior points on the
radius-2 sphere; thin-plate kernel with R = the span of the training set, noise variance 0.05
(the original's values, ``GPParams.paper()``); 10,000 query points uniform in the cube
[−1.2, 1.2]³.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy
import sklearn
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from gpatlas.gp._blas import trsm_left_lower
from gpatlas.gp.kernels import SquaredExponential
from gpatlas.gp.regression import ExactGP
from gpatlas.gp.shape import GPParams, ShapeModel

REPEATS = 3
SIZES = (500, 1000, 2000, 4000)
N_QUERIES = 10_000
N_UPDATE_BASE, N_APPEND = 2000, 20
SPHERE_NOISE = 0.01  # normalised units (0.5 mm on a 5 cm sphere)
DGEMM_N = 4000
SEED = 20240611
RESULTS = Path(__file__).resolve().parent / "results" / "bench_gp.md"


def best_of(fn, repeats: int = REPEATS, setup=None) -> float:
    """Best wall time of ``fn(state)`` over ``repeats`` runs, after one untimed warm-up."""
    times = []
    for i in range(repeats + 1):
        state = setup() if setup is not None else None
        t0 = time.perf_counter()
        fn(state)
        dt = time.perf_counter() - t0
        if i:
            times.append(dt)
    return min(times)


def training_set(rng: np.random.Generator, n: int):
    """X, y, noise, kernel exactly as ``ShapeModel.fit`` builds them for a noisy sphere."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre, radius = np.array([0.3, -0.1, 0.2]), 0.05
    cloud = centre + radius * (d + SPHERE_NOISE * rng.normal(size=d.shape))
    model = ShapeModel(GPParams.paper().with_(max_points=15000)).fit(cloud, "camera")
    gp = model.gp_
    return gp.X_.copy(), gp.y_.copy(), gp.noise_.copy(), gp.kernel_


def legacy_predict(gp: ExactGP, Xq: np.ndarray):
    """The first version of ``ExactGP.predict`` (before the in-place rewrite), thin-plate only:
    four (n, c) temporaries per chunk and a C-to-Fortran copy before the solve."""
    n, m = gp.n_, Xq.shape[0]
    X, kernel = gp.X_, gp.kernel_
    mean, var = np.empty(m), np.empty(m)
    step = max(64, int(gp.chunk_bytes // (8 * n * 4)))
    for start in range(0, m, step):
        s = slice(start, min(m, start + step))
        Y = Xq[s]
        sq = (np.einsum("ij,ij->i", X, X)[:, None] + np.einsum("ij,ij->i", Y, Y)[None, :]
              - 2.0 * (X @ Y.T))
        np.maximum(sq, 0.0, out=sq)
        r = np.sqrt(sq, out=sq)
        Ks = (2.0 * r - 3.0 * kernel.R) * r * r + kernel.R**3
        mean[s] = gp.alpha_ @ Ks
        V = np.asfortranarray(Ks)
        trsm_left_lower(gp._L, n, V)
        var[s] = kernel.prior_variance - np.einsum("ij,ij->j", V, V)
    np.maximum(var, 0.0, out=var)
    return mean, var


def queries(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-1.2, 1.2, size=(N_QUERIES, 3))


def dgemm_gflops(rng: np.random.Generator) -> float:
    A = rng.normal(size=(DGEMM_N, DGEMM_N))
    B = rng.normal(size=(DGEMM_N, DGEMM_N))
    C = np.empty((DGEMM_N, DGEMM_N))
    t = best_of(lambda _: np.matmul(A, B, out=C))
    return 2.0 * DGEMM_N**3 / t / 1e9


def trsm_gflops(gp: ExactGP, Xq: np.ndarray) -> float:
    """The triangular solve alone, on the chunk shape ``predict`` uses (n² m flops)."""
    n = gp.n_
    c = min(next(iter(gp._chunks(len(Xq), arrays=2))).stop, len(Xq))  # as predict does
    rhs = np.asfortranarray(gp.kernel_(gp.X_, Xq[:c]))
    work = np.empty_like(rhs, order="F")

    def setup():
        work[:] = rhs
        return work

    t = best_of(lambda w: trsm_left_lower(gp._L, n, w), setup=setup)
    return n * n * c / t / 1e9


def main() -> None:
    rng = np.random.default_rng(SEED)
    Xq = queries(rng)
    gemm = dgemm_gflops(rng)
    lines = [
        "# bench_gp — exact GP core",
        "",
        f"Machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}; "
        f"Python {sys.version.split()[0]}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"scikit-learn {sklearn.__version__}. Load average at start: "
        f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}.",
        f"All times: best of {REPEATS} warm repeats (one untimed warm-up call first), "
        "one run of this script.",
        f"Setup: N noisy-sphere points normalised as ShapeModel does + 15 prior points, "
        "thin-plate R and noise 0.05 from GPParams.paper() (column R); "
        f"predict = mean + variance at {N_QUERIES:,} queries.",
        "",
        f"Machine dgemm (numpy matmul {DGEMM_N}×{DGEMM_N}, same run): **{gemm:.1f} GFLOP/s**",
        "",
        "| N (+15 priors) | R | fit (s) | predict mean+var (s) | variance GFLOP/s (n²m / "
        "predict time) | % of dgemm | trsm alone GFLOP/s | previous predict (s) | speed-up |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    print("\n".join(lines), flush=True)
    for size in SIZES:
        X, y, noise, kernel = training_set(rng, size)
        n = len(X)
        t_fit = best_of(lambda _, X=X, y=y, noise=noise, kernel=kernel:
                        ExactGP(kernel).fit(X, y, noise))
        gp = ExactGP(kernel).fit(X, y, noise)
        if gp.jitter_:
            print(f"warning: N={n} needed jitter {gp.jitter_:.3g}", file=sys.stderr)
        t_pred = best_of(lambda _, gp=gp: gp.predict(Xq))
        t_old = best_of(lambda _, gp=gp: legacy_predict(gp, Xq))
        check = max(float(np.abs(a - b).max()) for a, b in
                    zip(gp.predict(Xq[:1000]), legacy_predict(gp, Xq[:1000]), strict=True))
        if check > 1e-10:
            print(f"warning: N={n} new and previous predict differ by {check:.2e}",
                  file=sys.stderr)
        flops = n * n * N_QUERIES
        gf = flops / t_pred / 1e9
        lines.append(f"| {size} (+15) | {kernel.R:.2f} | {t_fit:.3f} | {t_pred:.3f} | "
                     f"{gf:.1f} | {100 * gf / gemm:.0f}% | {trsm_gflops(gp, Xq):.1f} | "
                     f"{t_old:.3f} | {t_old / t_pred:.2f}× |")
        print(lines[-1], flush=True)

    # ---- incremental update vs refit vs scikit-learn at N = 2000
    # Append the last 20 surface points to a model of the other 2000 surface points + priors.
    X, y, noise, kernel = training_set(rng, N_UPDATE_BASE + N_APPEND)
    surface = np.flatnonzero(y == 0)
    new = surface[-N_APPEND:]
    base = np.setdiff1d(np.arange(len(X)), new)
    Xb, yb, nb = X[base], y[base], noise[base]
    Xn, yn, nn = X[new], y[new], noise[new]
    n0 = len(base)

    t_update = best_of(lambda gp: gp.update(Xn, yn, nn),
                       setup=lambda: ExactGP(kernel).fit(Xb, yb, nb))
    t_refit = best_of(lambda _: ExactGP(kernel).fit(X, y, noise))
    se_len = 0.5
    sk_kernel = ConstantKernel(1.0, "fixed") * RBF(se_len, "fixed")
    t_sk = best_of(lambda _: GaussianProcessRegressor(
        kernel=sk_kernel, alpha=nb, optimizer=None,
        normalize_y=False).fit(Xb, yb))
    t_se = best_of(lambda _: ExactGP(SquaredExponential(se_len, 1.0)).fit(Xb, yb, nb))
    inc = ExactGP(kernel).fit(Xb, yb, nb).update(Xn, yn, nn)
    ref = ExactGP(kernel).fit(np.vstack([Xb, Xn]), np.r_[yb, yn], np.r_[nb, nn])
    m_inc, v_inc = inc.predict(Xq[:2000])
    m_ref, v_ref = ref.predict(Xq[:2000])
    err = max(np.abs(m_inc - m_ref).max() / np.abs(m_ref).max(),
              np.abs(v_inc - v_ref).max() / np.abs(v_ref).max())
    first_update_line = len(lines)
    lines += [
        "",
        f"## Incremental update: {N_APPEND} points appended to N = {n0} "
        f"({N_UPDATE_BASE} surface + 15 priors)",
        "",
        "| operation | time (s) | ratio to update |",
        "|---|---:|---:|",
        f"| `ExactGP.update` (+{N_APPEND} points) | {t_update:.4f} | 1.0× |",
        f"| `ExactGP.fit` from scratch at N = {n0 + N_APPEND} | {t_refit:.4f} | "
        f"{t_refit / t_update:.1f}× |",
        f"| `ExactGP.fit` squared-exponential at N = {n0} | {t_se:.4f} | "
        f"{t_se / t_update:.1f}× |",
        f"| scikit-learn `GaussianProcessRegressor(optimizer=None).fit` (RBF) at N = {n0} | "
        f"{t_sk:.4f} | {t_sk / t_update:.1f}× |",
        "",
        f"Refit / update = **{t_refit / t_update:.1f}×** (bar: ≥ 10×); scikit-learn fit / our fit "
        f"(same kernel) = {t_sk / t_se:.1f}×. Update vs refit predictions agree to "
        f"{err:.1e} (max relative).",
    ]
    lines += ["", "Load average at end: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
              + " (this script's own BLAS threads count towards it; a start value well above 0"
              " means other processes competed for the 2 cores and inflated the times)."]
    text = "\n".join(lines) + "\n"
    print("\n".join(lines[first_update_line:]))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)


if __name__ == "__main__":
    main()
