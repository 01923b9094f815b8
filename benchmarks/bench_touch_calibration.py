"""Can a robot see the shape of σ from its own touches? z at each touch's contacts, before the
touch, by distance from the data, against the ground truth's (issue #12, offline).

Run ``python benchmarks/bench_touch_calibration.py NAME=CAMPAIGN ... [--runs SUFFIX]
[--workers W] [--report FILE]`` on campaign folders made by ``gpatlas benchmark`` (with their
``runs/`` and session logs): prints a markdown report and writes it to ``benchmarks/results/``
(default ``bench_touch_calibration.md``).

Part 7 of docs/BENCHMARKS.md found σ too wide near the data and too narrow far from it, at
ground-truth points. A robot has no ground truth, but every touch gives it points of the
surface that the model had not seen: before the update, z = μ/σ at each contact (the
standardised surface value with the touch noise, as ``contact_z_rms``), and the contact's
distance to the nearest surface datum (camera point or earlier contact). Each run is replayed
from its session log (:func:`replay_session` with a callback; the model before touch 0 from
the log cut there) and, per distance bin of
:mod:`bench_calibration_by_distance`, the RMS of the contacts' z is set beside the RMS of z at
20,000 ground-truth samples of the final model (result.json's ``z_rms`` samples).

Then the contacts are used to correct σ, as a robot could, and the ground truth's z_rms and
ci95 coverage are measured again after 10 and 25 touches and on the last model, each with the
contacts of the touches before: σ multiplied by √(â / a) with â the amplitude that would have
made the contacts' z standard normal, each against the model of its touch (the mean of a_t z²,
over the contacts or over the touches' means; a prequential estimate, Dawid 1984), and a the
model's; the same with the contacts' z without the touch noise (μ/σ_f); the per-touch one only
where it widens σ; and by each distance bin's contact z_rms (bins with fewer than
``MIN_CONTACTS`` contacts take the nearest filled bin's, the farther on a tie).
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits

from bench_band_stop import _initial_model
from bench_calibration_by_distance import (
    BINS,
    bin_label,
    bin_z_rms,
    cells,
    run_campaign_benchmark,
    table_head,
    truth_samples,
    z_by_distance,
)
from gpatlas.actions import Observation
from gpatlas.eval.metrics import ci95_coverage, z_rms
from gpatlas.eval.session_run import replay_session
from gpatlas.explore.session import FILENAME, SessionLog

#: A distance bin's correction needs at least this many contacts in the run.
MIN_CONTACTS = 10
N_BINS = len(BINS) - 1


def logged_contacts(run: Path) -> list[np.ndarray]:
    """Each logged touch's contacts, (k, 3) metres (k may be 0)."""
    with SessionLog.open(run / FILENAME) as log:
        return [Observation.from_dict(e.observation).contacts for e in log.entries()]


class _ContactZ:
    """Replay callback: z, distance to the data and the model's amplitude at the next touch's
    contacts, against the model before it; and the ground truth's z after ``budgets`` touches.
    """

    def __init__(self, contacts: list[np.ndarray], truth: np.ndarray, budgets=()):
        self.contacts, self.truth, self.budgets = contacts, truth, budgets
        self.samples = {k: [] for k in ("z", "z_f", "distance", "amplitude", "touch")}
        self.snapshots = {}

    def add(self, model, touch: int) -> None:
        if model is None or touch >= len(self.contacts) or len(self.contacts[touch]) == 0:
            return
        points = self.contacts[touch]
        mean, var = model.value_and_variance(points)
        for key, value in (("z", model.standardised_surface_value(points, "touch")),
                           ("z_f", mean / np.sqrt(var)),
                           ("distance", cKDTree(model.surface_points_).query(points)[0]),
                           ("amplitude", np.full(len(points), model.gp_.amplitude_)),
                           ("touch", np.full(len(points), touch))):
            self.samples[key].append(value)

    def snapshot(self, model, touches: int) -> None:
        """The ground truth's z and distance bins of ``model`` (after ``touches``)."""
        self.snapshots[touches] = (*z_by_distance(model, self.truth), model.gp_.amplitude_)

    def __call__(self, explorer, record) -> None:
        if explorer.fitted:
            touches = len(explorer.records_)
            if touches in self.budgets:
                self.snapshot(explorer.model_, touches)
            self.add(explorer.model_, touches)

    def contacts_before(self, touches: int) -> dict[str, np.ndarray]:
        """The samples of the touches before ``touches``."""
        if not self.samples["z"]:
            return {k: np.zeros(0) for k in self.samples}
        cat = {k: np.concatenate(v) for k, v in self.samples.items()}
        keep = cat["touch"] < touches
        return {k: v[keep] for k, v in cat.items()}


def bin_factors(z: np.ndarray, near: np.ndarray) -> np.ndarray | None:
    """The correction of σ per distance bin: the contacts' z_rms in each bin with at least
    ``MIN_CONTACTS`` contacts, an empty bin taking its nearest filled bin's (the farther one
    on a tie: σ's error grows with the distance). None without a filled bin."""
    counts = np.bincount(near, minlength=N_BINS)
    filled = np.flatnonzero(counts >= MIN_CONTACTS)
    if filled.size == 0:
        return None
    rms = np.array(bin_z_rms(z, near))
    nearest = [filled[np.argmin(np.abs(filled - b) - 0.5 * (filled > b))] for b in range(N_BINS)]
    return rms[nearest]


def corrections(c: dict[str, np.ndarray], near: np.ndarray, amplitude: float) -> dict:
    """σ's factor at each ground-truth sample (bins ``near``) for every correction, from the
    contacts ``c`` of the touches before; None where there are none."""
    if c["z"].size == 0:
        return dict.fromkeys(CORRECTIONS)
    ones = np.ones(len(near))
    # a_t z² at a contact is μ² / (v + ρ) with σ's unit amplitude: the amplitude that would
    # have made the contacts' z standard normal, each against the model of its touch
    def per_touch(z):
        a_z2 = c["amplitude"] * z**2
        return np.mean([np.mean(a_z2[c["touch"] == t]) for t in np.unique(c["touch"])])

    factors = bin_factors(c["z"], np.digitize(c["distance"], BINS[1:-1]))
    touch = np.sqrt(per_touch(c["z"]) / amplitude)
    return {"amplitude, per contact": np.sqrt(np.mean(c["amplitude"] * c["z"] ** 2)
                                              / amplitude) * ones,
            "amplitude, per touch": touch * ones,
            "per touch, without the touch noise": np.sqrt(per_touch(c["z_f"]) / amplitude)
            * ones,
            "per touch, widening only": max(touch, 1.0) * ones,
            "by distance": None if factors is None else factors[near]}


#: The corrections of σ compared (:func:`corrections`), after the model's own σ ("model").
CORRECTIONS = ("amplitude, per contact", "amplitude, per touch",
               "per touch, without the touch noise", "per touch, widening only", "by distance")
#: Touches after which the ground truth is scored, besides the run's last model.
BUDGETS = (10, 25)


def measure(folder: Path) -> dict:
    """The contacts' and the ground truth's z by distance of one run, and the corrections
    after ``BUDGETS`` touches and at the end."""
    warnings.simplefilter("ignore")
    threadpool_limits(limits=1, user_api="blas")
    probe = _ContactZ(logged_contacts(folder), truth_samples(folder), BUDGETS)
    with tempfile.TemporaryDirectory(prefix="gpatlas-touch-z-") as tmp:
        probe.add(_initial_model(folder, Path(tmp)), 0)
    explorer = replay_session(folder, callback=probe).explorer
    touches = len(explorer.records_)
    probe.snapshot(explorer.model_, touches)
    every = probe.contacts_before(touches)
    cnear = np.digitize(every["distance"], BINS[1:-1])
    z, near, _ = probe.snapshots[touches]
    row = {"strategy": folder.name.split("__")[1], "contacts": int(every["z"].size),
           "contact_share": [float(np.mean(cnear == b)) if cnear.size else float("nan")
                             for b in range(N_BINS)],
           "contact_bin_z_rms": bin_z_rms(every["z"], cnear),
           "contact_bin_z_f_rms": bin_z_rms(every["z_f"], cnear),
           "share": [float(np.mean(near == b)) for b in range(N_BINS)],
           "bin_z_rms": bin_z_rms(z, near), "scores": {},
           "amplitude_rule": explorer.model_.params_.amplitude}
    for budget, (z, near, amplitude) in probe.snapshots.items():
        label = "last" if budget == touches else budget
        ones = np.ones_like(z)
        scores = {"model": (z_rms(z, ones), ci95_coverage(z, ones), bin_z_rms(z, near))}
        for name, std in corrections(probe.contacts_before(budget), near, amplitude).items():
            scores[name] = (z_rms(z, std), ci95_coverage(z, std), bin_z_rms(z / std, near)) \
                if std is not None else None
        row["scores"][label] = scores
    return row


def _median(values) -> str:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return f"{np.median(values):.2f}" if values else "–"


def _score(sel, label, name) -> str:
    """'median z_rms / mean ci95 (runs)' of a correction over the runs that have it."""
    got = [r["scores"][label][name] for r in sel
           if label in r["scores"] and r["scores"][label][name] is not None]
    if not got:
        return "–"
    return (f"{np.median([g[0] for g in got]):.2f} / {np.mean([g[1] for g in got]):.3f}"
            + ("" if len(got) == len(sel) else f" ({len(got)})"))


def _rules(campaigns: dict[str, list[dict]]) -> str:
    """The amplitude rules of the replayed models: "likelihood" for campaigns logged before
    the touches' amplitude was the default (``GPParams.amplitude``)."""
    return " / ".join(sorted({r["amplitude_rule"] for runs in campaigns.values() for r in runs}))


def report(campaigns: dict[str, list[dict]], command: str) -> str:
    bins = range(N_BINS)
    lines = ["# Calibration seen from the touches", "",
             "Generated by `benchmarks/bench_touch_calibration.py` (see its docstring).", "",
             "```", command, "```", "",
             "## The profile: contacts before each touch against the ground truth", "",
             "Per cell and distance from the nearest camera point or earlier contact: the "
             "contacts' share and z_rms (before the touch; in brackets without the touch "
             "noise, μ/σ_f as at the ground truth), then the ground-truth samples' "
             "share and z_rms (final model). Shares: mean over runs; z_rms: median over runs "
             "with samples in the bin.", ""]
    lines += table_head(["campaign", "strategy", "runs", "contacts per run",
                         *[f"{bin_label(b)}: contacts; ground truth" for b in bins]])
    for name, strategy, sel in cells(campaigns):
        row = [name, strategy, str(len(sel)), f"{np.mean([r['contacts'] for r in sel]):.0f}"]
        for b in bins:
            row.append(f"{np.nanmean([r['contact_share'][b] for r in sel]):.2f} "
                       f"z {_median([r['contact_bin_z_rms'][b] for r in sel])} "
                       f"({_median([r['contact_bin_z_f_rms'][b] for r in sel])}); "
                       f"{np.mean([r['share'][b] for r in sel]):.2f} "
                       f"z {_median([r['bin_z_rms'][b] for r in sel])}")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "## σ corrected by the contacts", "",
              "Ground-truth z_rms (median over runs) / ci95 coverage (mean) after 10 and 25 "
              "touches and of the last model, σ as the replayed model has it ('model': its "
              f"amplitude rule {_rules(campaigns)}) and multiplied by each correction, "
              "computed from the contacts of the touches before (a count in brackets: the "
              "runs that had contacts for it).", ""]
    lines += table_head(["campaign", "strategy", "touches", "model", *CORRECTIONS])
    for name, strategy, sel in cells(campaigns):
        for label in (*BUDGETS, "last"):
            lines.append("| " + " | ".join(
                [name, strategy, str(label),
                 *[_score(sel, label, c) for c in ("model", *CORRECTIONS)]]) + " |")
    lines += ["", "## z_rms by distance from the data, last model", "",
              "Median over runs, σ as the model has it → multiplied by the per-touch "
              "amplitude's correction with the touch noise → without it → by the correction "
              "by distance.", ""]
    lines += table_head(["campaign", "strategy", *[bin_label(b) for b in bins]])
    for name, strategy, sel in cells(campaigns):
        row = [name, strategy]
        for b in bins:
            row.append(" → ".join(
                _median([r["scores"]["last"][c][2][b] for r in sel
                         if r["scores"]["last"][c] is not None])
                for c in ("model", "amplitude, per touch", "per touch, without the touch noise",
                          "by distance")))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    run_campaign_benchmark(__file__, __doc__, measure, report)


if __name__ == "__main__":
    main()
