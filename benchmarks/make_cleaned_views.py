"""A campaign's camera views cleaned with the flying-pixel rule, for ``gpatlas benchmark
--initial-dir`` (issue #12).

Run ``python benchmarks/make_cleaned_views.py CAMPAIGN --seed K --flying-jump-mm J --out DIR``:
for every object of ``CAMPAIGN`` (a folder made by ``gpatlas benchmark`` with its ``runs/``)
the initial view of its seed-K runs (``runs/NAME__*__sK/initial_cloud.ply``, metres) is
cleaned by :func:`gpatlas.perception.clean.clean_cloud` with
``CleanParams(flying_jump_m=J / 1000)`` and the camera's position recorded in the run's
session log, and written to ``DIR/NAME.ply`` in millimetres (the unit of the scanned meshes;
``--units mm``), with what was removed in ``DIR/cleaning.json``.

The benchmark's simulated views reach the model as the camera made them; a robot's go
through the cleaning first (``gpatlas explore --initial-cloud``), and ``--initial-dir`` cleans
them again with the default rules, which change none of these views. The views are derived
from the meshes: write them outside the repository. (Since 2026-12-25 ``gpatlas benchmark
--initial-dir DIR --flying-jump J`` applies the rule itself, to views written as PCD with the
camera's position in their VIEWPOINT.)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gpatlas.explore.session import FILENAME, SessionLog
from gpatlas.perception.clean import CleanParams, clean_cloud
from gpatlas.perception.io import read_cloud, write_cloud
from make_shifted_views import MM, seed_views


def viewpoint(run: Path) -> np.ndarray:
    """The camera's position (metres) a run's session log recorded at its start."""
    log = SessionLog.open(run / FILENAME)
    try:
        eye = log.meta()["start"].get("viewpoint")
    finally:
        log.close()
    if eye is None:
        raise SystemExit(f"{run}: the session log records no camera position")
    return np.asarray(eye, dtype=float)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--flying-jump-mm", type=float, required=True)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if not np.isfinite(args.flying_jump_mm) or args.flying_jump_mm <= 0:
        raise SystemExit(f"--flying-jump-mm must be a finite length > 0, got "
                         f"{args.flying_jump_mm}")
    params = CleanParams(flying_jump_m=args.flying_jump_mm / MM)
    args.out.mkdir(parents=True, exist_ok=True)
    removed = {}
    for name, path in seed_views(args.campaign, args.seed).items():
        cloud, report = clean_cloud(read_cloud(path), params, name=name,
                                    viewpoint=viewpoint(path.parent))
        write_cloud(args.out / f"{name}.ply", cloud * MM)
        removed[name] = {"points": report.n_in, "flying": report.flying}
    (args.out / "cleaning.json").write_text(json.dumps(
        {"seed": args.seed, "flying_jump_mm": args.flying_jump_mm, "views": removed},
        indent=1) + "\n")
    print(f"{len(removed)} views -> {args.out}: removed "
          f"{sum(v['flying'] for v in removed.values())} of "
          f"{sum(v['points'] for v in removed.values())} points")


if __name__ == "__main__":
    main()
