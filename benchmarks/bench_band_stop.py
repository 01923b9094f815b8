"""What a stop rule on the band alone would have done (issue #12, offline).

Run ``python benchmarks/bench_band_stop.py CAMPAIGN [CAMPAIGN ...] [--every 1]``: prints a
markdown table and writes it to ``benchmarks/results/bench_band_stop.md`` (``--out`` for
another file).

With a tolerance τ a run now stops only when the planner finds no point of the predicted
surface with 1.96 σ_s > τ *and* the whole 95 % band lies within τ of the predicted surface
(``band_check``). The issue's definition of "converged" is the second alone. A rule that
also stops as soon as the band is within τ changes nothing before that touch, so its runs
are the logged runs cut there: every run of each ``gpatlas benchmark --out`` folder is
replayed from its session log (:func:`replay_session` with a callback), the band is checked
on the model a robot had before each ``--every``-th proposal (after 0, k, 2k, … touches,
below the budget), and the first model whose band lies within τ is scored, as is the last
one (the logged rule's), against 20,000 points drawn on the run's ``ground_truth.ply`` mesh
(:func:`evaluate_model` without the paper's metric: as result.json, another draw). Per
campaign: stops, touches (a run that does not stop counts its touches), mean_nn, how many
stops are honest (``within_tolerance`` ≥ 0.90 at τ), median z_rms and mean ci95_coverage,
for the logged rule and the band rule.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bench_amplitude_thinning import cut_session
from bench_calibration_by_distance import truth_samples
from gpatlas.eval.run import evaluate_model
from gpatlas.eval.session_run import replay_session
from gpatlas.gp.band import band_check
from gpatlas.gp.surface import SurfaceParams

RESULT = Path(__file__).parent / "results" / "bench_band_stop.md"
#: A stop is honest when at least this share of the ground truth lies within τ (issue #12).
HONEST = 0.90
#: The reconstruction's grid (the default preset's, as result.json's metrics).
SURFACE = SurfaceParams(resolution=64)


def _initial_model(run: Path, tmp: Path):
    """The model fitted to the camera view alone (the log cut before its first touch)."""
    explorer = replay_session(cut_session(run, 0, tmp)).explorer
    return explorer.model_ if explorer.fitted else None


class _FirstBandStop:
    """Replay callback: the first model (after a multiple of ``every`` touches, below
    ``budget``) whose band lies within ``tolerance_m``, scored."""

    def __init__(self, tolerance_m, every, budget, score):
        self.tolerance_m, self.every, self.budget, self.score = tolerance_m, every, budget, score
        self.stop = None

    def check(self, model, touches: int) -> None:
        if self.stop is None and model is not None and touches % self.every == 0 \
                and touches < self.budget and band_check(model).within(self.tolerance_m):
            self.stop = {"touches": touches, **self.score(model)}

    def __call__(self, explorer, record) -> None:
        if explorer.fitted:  # the next proposal plans (Explorer.propose)
            self.check(explorer.model_, len(explorer.records_))


def measure(run: Path, result: dict, budget: int, every: int, tmp: Path) -> dict:
    tolerance = result["tolerance_m"]
    gt = truth_samples(run)

    def score(model):
        m = evaluate_model(model, gt, np.random.default_rng(0), SURFACE,
                           tolerance_m=tolerance, paper=False)
        return {k: m[k] for k in ("mean_nn_m", "within_tolerance", "z_rms", "ci95_coverage")}

    stop = _FirstBandStop(tolerance, every, budget, score)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stop.check(_initial_model(run, tmp), 0)
        final = replay_session(run, callback=stop).explorer.model_
    logged = {"touches": result["touches"], "converged": result["converged"], **score(final)}
    band = logged if stop.stop is None or (result["converged"]
                                           and result["touches"] <= stop.stop["touches"]) \
        else {**stop.stop, "converged": True}
    return {"run": run.name, "tolerance_m": tolerance, "logged": logged, "band": band}


def _row(name: str, rule: str, runs: list[dict]) -> str:
    cells = [r[rule] for r in runs]
    stops = [c for c in cells if c["converged"]]
    honest = sum(c["within_tolerance"] >= HONEST for c in stops)
    return (f"| {name} | {rule} | {len(cells)} | {len(stops)} | {honest} of {len(stops)} | "
            f"{np.mean([c['touches'] for c in cells]):.1f} | "
            f"{np.mean([c['mean_nn_m'] for c in cells]) * 1e3:.2f} | "
            f"{np.median([c['z_rms'] for c in cells]):.2f} | "
            f"{np.mean([c['ci95_coverage'] for c in cells]):.3f} |")


def report(campaigns: dict[str, list[dict]]) -> list[str]:
    lines = ["| campaign | rule | runs | converged | honest | touches (mean) | mean_nn mm | "
             "z_rms (median) | ci95 (mean) |", "|---" * 9 + "|"]
    changed = []
    for name, runs in campaigns.items():
        lines += [_row(name, "logged", runs), _row(name, "band", runs)]
        changed += [(name, r) for r in runs if r["band"] is not r["logged"]]
    lines += ["", "Runs the band rule stops earlier (touches logged → band; within τ and "
              "mean_nn at the stop):", ""]
    lines += [f"- {name} {r['run']}: {r['logged']['touches']} → {r['band']['touches']} "
              f"touches, within {r['tolerance_m'] * 1e3:g} mm "
              f"{r['logged']['within_tolerance']:.3f} → {r['band']['within_tolerance']:.3f}, "
              f"mean_nn {r['logged']['mean_nn_m'] * 1e3:.2f} → "
              f"{r['band']['mean_nn_m'] * 1e3:.2f} mm" for name, r in changed]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaigns", nargs="+", type=Path)
    parser.add_argument("--every", type=int, default=1,
                        help="check the band before every k-th proposal (default 1)")
    parser.add_argument("--out", type=Path, default=RESULT)
    args = parser.parse_args()
    threadpool_limits(limits=1, user_api="blas")
    campaigns = {}
    with tempfile.TemporaryDirectory(prefix="gpatlas-band-stop-") as tmp:
        for campaign in args.campaigns:
            budget = json.loads((campaign / "campaign.json").read_text())["max_touches"]
            campaigns[campaign.name] = [
                measure(path.parent, json.loads(path.read_text()), budget, args.every,
                        Path(tmp) / path.parent.name)
                for path in sorted((campaign / "runs").glob("*/result.json"))]
    command = " ".join(c.name for c in args.campaigns) + f" --every {args.every}"
    text = "\n".join([f"`python benchmarks/bench_band_stop.py {command}`", "",
                      *report(campaigns)]) + "\n"
    print(text)
    args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
