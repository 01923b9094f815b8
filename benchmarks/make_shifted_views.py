"""Camera views with a registration error: each run's initial view moved by a fixed distance
in a random direction, for ``gpatlas benchmark --initial-dir`` (issue #12).

Run ``python benchmarks/make_shifted_views.py CAMPAIGN --seed K --shift-mm D [--rotate-deg A]
--out DIR``:
for every object of ``CAMPAIGN`` (a folder made by ``gpatlas benchmark`` with its ``runs/``)
the initial view of its seed-K runs (``runs/NAME__*__sK/initial_cloud.ply``, metres) is
translated by D mm along a unit direction drawn for that object and seed (and first turned by
A degrees about its centroid, around another such direction), and written to
``DIR/NAME.ply`` in millimetres (the unit of the scanned meshes; ``--units mm``), with the
directions in ``DIR/shifts.json``. ``--shift-mm 0`` writes the views unchanged, to check that
the ``--initial-dir`` path reproduces the campaign. ``--builtin-meshes MESHDIR`` also writes
the built-in objects there as ``NAME.stl`` in millimetres, for ``--mesh-dir MESHDIR --units mm``
(``--initial-dir`` needs mesh files; the float32 STL makes runs differ from the built-in ones
in the last bits, and so in their touches: run the exact views' campaign on them too).

A real camera's cloud reaches the robot through a camera-to-robot calibration, and a view
registered to a laser-scanned mesh through a registration, each good to a few millimetres.
The simulated views are exact in that respect (only ``CameraParams.depth_noise_std`` of
independent noise): a common offset of every point is the error they lack. The views are
derived from the meshes: write them outside the repository.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gpatlas.perception.io import read_cloud, write_cloud

MM = 1000.0


def shift_direction(seed: int, index: int) -> np.ndarray:
    """A unit vector, uniform on the sphere, fixed by the seed and the object's index."""
    v = np.random.default_rng([seed, index]).normal(size=3)
    return v / np.linalg.norm(v)


def rotation(axis: np.ndarray, degrees: float) -> np.ndarray:
    """The (3, 3) rotation by ``degrees`` about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    a = np.radians(degrees)
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * k @ k


def seed_views(campaign: Path, seed: int) -> dict[str, Path]:
    """Each object's initial view of its seed-``seed`` runs (all its strategies share it)."""
    views = {}
    for run in sorted((campaign / "runs").glob(f"*__s{seed}")):
        cloud = run / "initial_cloud.ply"
        if cloud.is_file():
            views.setdefault(run.name.split("__")[0], cloud)
    if not views:
        raise SystemExit(f"{campaign}/runs holds no seed-{seed} run with an initial_cloud.ply")
    return views


def write_builtin_meshes(folder: Path) -> None:
    """Every built-in object as ``folder/NAME.stl``, millimetres."""
    from gpatlas.sim.objects import builtin_objects, make_object

    folder.mkdir(parents=True, exist_ok=True)
    for name in builtin_objects():
        mesh = make_object(name).copy()
        mesh.apply_scale(MM)
        mesh.export(folder / f"{name}.stl")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shift-mm", type=float, required=True)
    ap.add_argument("--rotate-deg", type=float, default=0.0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--builtin-meshes", type=Path, default=None)
    args = ap.parse_args(argv)
    if not np.isfinite(args.shift_mm) or args.shift_mm < 0:
        raise SystemExit(f"--shift-mm must be a finite length >= 0, got {args.shift_mm}")
    if not np.isfinite(args.rotate_deg):
        raise SystemExit(f"--rotate-deg must be finite, got {args.rotate_deg}")
    if args.builtin_meshes is not None:
        write_builtin_meshes(args.builtin_meshes)
    args.out.mkdir(parents=True, exist_ok=True)
    shifts = {}
    for index, (name, path) in enumerate(seed_views(args.campaign, args.seed).items()):
        offset_mm = args.shift_mm * shift_direction(args.seed, index)
        view = read_cloud(path) * MM
        if args.rotate_deg:  # (no round trip through the centroid otherwise: exact copies)
            centre = view.mean(axis=0)
            turn = rotation(shift_direction(args.seed + 1000, index), args.rotate_deg)
            view = (view - centre) @ turn.T + centre
        write_cloud(args.out / f"{name}.ply", view + offset_mm)
        shifts[name] = [round(float(c), 4) for c in offset_mm]
    (args.out / "shifts.json").write_text(json.dumps(
        {"seed": args.seed, "shift_mm": args.shift_mm, "rotate_deg": args.rotate_deg,
         "offsets_mm": shifts}, indent=1) + "\n")
    print(f"{len(shifts)} views -> {args.out}")


if __name__ == "__main__":
    main()
