"""A thin-plate plus Matérn 5/2 kernel on the campaigns' data: does the likelihood want a
short-range part, and what would it do to σ's profile and to the surface (issue #12)?

Run ``python benchmarks/bench_sum_kernel.py NAME=CAMPAIGN ... [--runs SUFFIX] [--workers W]
[--report FILE]``: prints a markdown report and writes it to ``benchmarks/results/`` (default
``bench_sum_kernel.md``).

The thin-plate kernel gives the best surface, but its σ is too wide within 5 mm of the data
and too narrow beyond 2 cm (``bench_calibration_by_distance.py``); a stationary kernel has
the other profile around a worse surface (``bench_model_variants.py``). Their sum is one GP:

    κ(r) = κ_tp(r; R) + w R³ κ_m(r; ℓ)

(w relative to the thin-plate's prior variance R³, ℓ in the model's normalised units). Each
run's final model is rebuilt from its session log; on its training rows (the same inputs,
targets, derivative rows, R and noise-to-signal ratios as logged: K = a (κ + diag ρ), as the
shape model writes it) every (w, ℓ) gets the amplitude a that maximises the log marginal
likelihood (closed form), and a Nelder–Mead search in (log w, log ℓ) within ``BOUNDS``, from
each of ``STARTS``, finds the likelihood's choice (or keeps w = 0, the logged model itself,
when no mixture it finds is likelier). The likelihood's choice and two fixed mixtures are then
measured as ``bench_model_variants.py`` measures a variant: z_rms and ci95_coverage at 20,000
true-surface samples, z_rms by distance from the data, mean_nn of the reconstructed surface.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from bench_calibration_by_distance import (
    campaign_command,
    campaign_parser,
    cells,
    measure_campaigns,
    truth_samples,
    write_report,
)
from bench_model_variants import BASE, model_measures, report
from gpatlas.eval.session_run import replay_session
from gpatlas.gp.derivatives import joint_covariance
from gpatlas.gp.kernels import Kernel, Matern52, ThinPlate
from gpatlas.gp.regression import ExactGP

#: bounds of (w, ℓ) for the likelihood's search (searched in logs), and its starting points.
W_BOUNDS, ELL_BOUNDS = (1e-6, 1e3), (0.02, 20.0)
BOUNDS = tuple((np.log(low), np.log(high)) for low, high in (W_BOUNDS, ELL_BOUNDS))
STARTS = ((1e-3, 0.2), (0.1, 1.6))
FIXED = {"w 0.01, ℓ 0.2": (0.01, 0.2), "w 0.1, ℓ 0.1": (0.1, 0.1)}
CHOICE = "likelihood's choice"


class ThinPlatePlusMatern(Kernel):
    """κ_tp(r; R) + w R³ κ_m(r; ℓ): the sum of two covariances, itself one."""

    name = "thin_plate_plus_matern52"

    def __init__(self, R: float, weight: float, length_scale: float):
        self.mixture = (float(weight), float(length_scale))  # (w, ℓ)
        self.parts = (ThinPlate(R=R),
                      Matern52(length_scale=length_scale, variance=weight * R**3))

    def _sum(self, method: str, r, out):
        total = sum(getattr(part, method)(r) for part in self.parts)
        if out is None:
            return total
        out[...] = total
        return out

    def value(self, r, out=None):
        return self._sum("value", r, out)

    def grad_factor(self, r, out=None):
        return self._sum("grad_factor", r, out)

    def hessian_factor(self, r, out=None):
        return self._sum("hessian_factor", r, out)


def profile_likelihood(kernel: Kernel, X, y, E, ratios) -> tuple[float, float]:
    """``(log p(y), a)`` of K = a (κ + diag ratios) at its best amplitude a = yᵀ(κ + diag
    ratios)⁻¹y / n (closed form, as the shape model's; −inf if K cannot be factorised)."""
    K = joint_covariance(kernel, X, E, X, E)
    K[np.diag_indices_from(K)] += ratios
    try:
        lower = cho_factor(K, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return -np.inf, np.nan
    n = len(y)
    amplitude = float(y @ cho_solve(lower, y, check_finite=False)) / n
    log_det = 2.0 * np.sum(np.log(np.diag(lower[0])))
    return -0.5 * (n + n * np.log(2 * np.pi * amplitude) + log_det), amplitude


def with_kernel(explorer, kernel: Kernel, rows: tuple):
    """``explorer`` with its model's GP refitted on the training ``rows`` (X, y, E, ratios)
    under ``kernel``, at the amplitude of largest likelihood (as the shape model's)."""
    X, y, E, ratios = rows
    gp = ExactGP(kernel).fit(X, y, ratios, directions=E)
    explorer.model_.gp_ = gp.set_amplitude(gp.ml_amplitude())
    return explorer


def measure(folder: Path) -> dict:
    """The measures of the logged model, the likelihood's choice and the fixed mixtures."""
    warnings.simplefilter("ignore")
    truth = truth_samples(folder)
    explorer = replay_session(folder).explorer
    logged = explorer.model_.gp_
    R = logged.kernel_.R
    rows = (logged.X_.copy(), logged.y_.copy(), logged.directions_.copy(), logged.noise_.copy())
    fixed = {label: ThinPlatePlusMatern(R, *key) for label, key in FIXED.items()}
    fixed[CHOICE], gain = likeliest_mixture(R, rows)
    row = {"strategy": folder.name.split("__")[1], BASE: model_measures(explorer, truth),
           "choice": [np.nan, np.nan] if fixed[CHOICE] is None else list(fixed[CHOICE].mixture),
           "gain": gain}
    fixed[CHOICE] = fixed[CHOICE] or logged.kernel_
    for label, kernel in fixed.items():
        row[label] = model_measures(with_kernel(explorer, kernel, rows), truth)
    return row


def likeliest_mixture(R: float, rows: tuple):
    """The (w, ℓ) of largest likelihood within ``BOUNDS`` (Nelder–Mead in the logs from each
    of ``STARTS``): ``(kernel, gain over w = 0)``, or ``(None, 0)`` when no mixture beats
    the thin-plate kernel alone."""
    base, _ = profile_likelihood(ThinPlate(R=R), *rows)

    def negative(log_w_ell):
        log_w_ell = np.clip(log_w_ell, *np.array(BOUNDS).T)
        return -profile_likelihood(ThinPlatePlusMatern(R, *np.exp(log_w_ell)), *rows)[0]

    best = min((minimize(negative, np.log(start), method="Nelder-Mead",
                         options={"xatol": 0.05, "fatol": 0.1, "maxfev": 80})
                for start in STARTS), key=lambda fit: fit.fun)
    if -best.fun <= base:
        return None, 0.0
    w, ell = np.exp(np.clip(best.x, *np.array(BOUNDS).T))
    return ThinPlatePlusMatern(R, w, ell), float(-best.fun - base)


def choices(campaigns: dict[str, list[dict]]) -> list[str]:
    """Per cell: how often the likelihood keeps the thin-plate kernel alone, which mixtures
    it chooses otherwise and by how much it prefers them."""
    lines = ["", f"Per cell, the likelihood's choice (w in [{W_BOUNDS[0]:g}, {W_BOUNDS[1]:g}], "
             f"ℓ in [{ELL_BOUNDS[0]:g}, {ELL_BOUNDS[1]:g}], or "
             "w = 0): how many runs keep w = 0, the chosen (w, ℓ) of the others (median), and "
             "the gain in log likelihood of the choice over w = 0 (median, max).", "",
             "| campaign | strategy | runs | w = 0 chosen | w (median) | ℓ (median) | "
             "gain median | gain max |", "|---|---|---|---|---|---|---|---|"]
    for name, strategy, sel in cells(campaigns):
        mixed = [r["choice"] for r in sel if r["choice"][0] > 0]
        w, ell = (np.median(np.array(mixed), axis=0) if mixed else (np.nan, np.nan))
        gains = [r["gain"] for r in sel]
        lines.append(f"| {name} | {strategy} | {len(sel)} | {len(sel) - len(mixed)} of "
                     f"{len(sel)} | {w:.0e} | {ell:.2f} | {np.median(gains):.1f} | "
                     f"{max(gains):.1f} |")
    return lines


def main() -> None:
    parser = campaign_parser(__doc__.splitlines()[0], "bench_sum_kernel.md")
    args = parser.parse_args()
    campaigns = measure_campaigns(parser, args, measure)
    text = report(campaigns, [BASE, CHOICE, *FIXED], campaign_command("bench_sum_kernel.py", args),
                  title="A thin-plate plus Matérn 5/2 kernel on the campaigns' data",
                  script="bench_sum_kernel.py")
    write_report(args, text + "\n".join(choices(campaigns)) + "\n")


if __name__ == "__main__":
    main()
