"""Shared fixtures of the report tests: one small real run and a tiny synthetic campaign."""

from __future__ import annotations

import csv
import shutil
from dataclasses import replace

import numpy as np
import pytest

from gpatlas.eval.metrics import sample_surface
from gpatlas.eval.run import RunSpec, run_simulated
from gpatlas.gp.surface import SurfaceParams
from gpatlas.presets import get_preset
from gpatlas.sim.objects import load_object

#: The run copied into the synthetic campaign (the other rows have no run folder).
CAMPAIGN_RUN_ID = "mug__atlas-slide__default__s0"
CAMPAIGN_OBJECTS = ("mug", "bowl")
CAMPAIGN_STRATEGIES = ("atlas-slide", "random")
CAMPAIGN_SEEDS = (0, 1, 2)
#: The one failed row of the synthetic campaign.
FAILED_RUN_ID = "bowl__random__default__s2"


@pytest.fixture(scope="session")
def run_folder(tmp_path_factory):
    """A real 3-touch atlas-slide run on the mug (coarse surfaces, few metric points: ~4 s)."""
    preset = get_preset("default")
    # a low target: all 3 touches are made, the last plan has a chosen path
    preset = preset.with_(stop=replace(preset.stop, max_touches=3, variance_target=0.02),
                          history_resolution=16,
                          surface=SurfaceParams(resolution=24))
    mesh = load_object("mug")
    ground_truth = sample_surface(mesh, 1000, np.random.default_rng(0))
    out = tmp_path_factory.mktemp("report_run") / "mug"
    run_simulated(RunSpec("mug", "atlas-slide", preset, seed=0), mesh, out,
                  ground_truth=ground_truth)
    return out


def campaign_rows() -> list[dict]:
    """Deterministic synthetic results.csv rows (numbers from a seeded generator)."""
    rng = np.random.default_rng(7)
    rows = []
    for obj in CAMPAIGN_OBJECTS:
        for strategy in CAMPAIGN_STRATEGIES:
            for seed in CAMPAIGN_SEEDS:
                run_id = f"{obj}__{strategy}__default__s{seed}"
                rows.append({"run_id": run_id, "status": "ok", "error": "", "object": obj,
                             "strategy": strategy, "preset": "default", "seed": seed,
                             "touches": int(rng.integers(3, 30)),
                             "converged": bool(rng.random() < 0.5),
                             "paper_rmse_m": float(rng.uniform(0.002, 0.006)),
                             "max_variance": float(rng.uniform(0.05, 0.3)),
                             "wall_time_s": 1.5})
    failed = next(r for r in rows if r["run_id"] == FAILED_RUN_ID)
    failed.update(status="error", error="RuntimeError: boom", touches="", paper_rmse_m="",
                  converged="")
    return rows


@pytest.fixture(scope="session")
def campaign_expected() -> dict:
    """What the synthetic campaign holds: its rows and the ids of the linked / failed runs."""
    return {"rows": campaign_rows(), "run_id": CAMPAIGN_RUN_ID, "failed_id": FAILED_RUN_ID}


@pytest.fixture(scope="session")
def campaign_folder(tmp_path_factory, run_folder):
    """results.csv + summary.md + runs/<id>/ for one row (a copy of the real run, no report)."""
    root = tmp_path_factory.mktemp("report_campaign") / "campaign"
    (root / "runs").mkdir(parents=True)
    shutil.copytree(run_folder, root / "runs" / CAMPAIGN_RUN_ID,
                    ignore=shutil.ignore_patterns("report.html", "*.png"))
    rows = campaign_rows()
    with open(root / "results.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    (root / "summary.md").write_text("# Benchmark campaign\n\nsynthetic <b>summary</b>\n")
    return root
