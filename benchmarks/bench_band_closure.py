"""Can the stop rule fire at all? The 95 % band of the default shape model after the camera
view and N well-spread touches, with and without the touches' free-space evidence (issue #12).

Run ``python benchmarks/bench_band_closure.py [--touches 50,200] [--seed 0] [--gp KEY=VALUE ...]
[--report NAME]``: prints a markdown report and writes ``benchmarks/results/`` + NAME (default
``bench_band_closure.md``); ``--gp`` changes the shape model's parameters (``noise_camera=1e-6``).

This measures the model, not the planner: instead of planned touches, N contacts spread evenly
over the true surface (:func:`gpatlas.geometry.spread_indices` over 20,000 samples), each with
0.5 mm of noise, as a probe approaching along the outward normal records them; "free space" adds
what that probe passed through — points 5, 15 and 30 mm before the contact, labelled with the
distance travelled to it (``ShapeModel.add_free_space``, the labels a robot knows), kept only
where that stretch of the approach does not cross the object (a ray test on the mesh: the
simulator's knowledge, as the simulated probe's). For each view: ``mean_nn_m``, ``z_rms`` and
``ci95_coverage`` at 5,000 true-surface points, and the band check of the tolerance goal
(:func:`gpatlas.gp.band.band_check`, 32³): the 95th percentile and the maximum of the distance
between the band's boundary and the predicted surface. The goal ``--tolerance τ`` is reached
when that maximum is at most τ.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import trimesh

from _objects import evaluation_objects
from bench_camera_normals import view
from gpatlas.eval.metrics import ci95_coverage, sample_surface, surface_metrics, z_rms
from gpatlas.geometry import spread_indices
from gpatlas.gp.band import BandParams, band_check
from gpatlas.gp.shape import GPParams, ShapeModel
from gpatlas.gp.surface import SurfaceParams, extract_surface
from gpatlas.presets import parse_settings

RESULTS = Path(__file__).resolve().parent / "results"
#: Where before each contact the free-space points lie (metres along the approach).
FREE_AT_M = (0.005, 0.015, 0.030)


def touches(mesh, count: int, rng):
    """``count`` evenly spread contacts (0.5 mm noise) and their outward normals."""
    points, faces = trimesh.sample.sample_surface(mesh, 20000, seed=int(rng.integers(2**31)))
    pick = spread_indices(len(points), count)
    normals = mesh.face_normals[faces[pick]]
    return points[pick] + rng.normal(0.0, 5e-4, (count, 3)), normals, points[pick]


def free_space(mesh, contacts, normals):
    """The approach's points before each contact and their clearance, where the stretch
    between them and the contact does not cross the object."""
    starts = np.repeat(contacts, len(FREE_AT_M), axis=0)
    outward = np.repeat(normals, len(FREE_AT_M), axis=0)
    clearance = np.tile(FREE_AT_M, len(contacts))
    points = starts + clearance[:, None] * outward
    origins = points  # a ray from the free point back towards its contact
    hits, rays = mesh.ray.intersects_location(origins, -outward, multiple_hits=False)[:2]
    first = np.full(len(points), np.inf)
    np.minimum.at(first, rays, np.linalg.norm(hits - origins[rays], axis=1))
    clear = first >= clearance - 1e-3  # nothing between it and the contact (1 mm slack)
    return points[clear], clearance[clear]


def measure(model, truth) -> dict:
    f, v = model.value_and_variance(truth)
    recon = sample_surface(extract_surface(model, SurfaceParams(), variance=False), 5000,
                           np.random.default_rng(0))
    distance = band_check(model, BandParams(resolution=32)).distance_m * 1e3
    return {"nn": surface_metrics(recon, truth).mean_nn_m * 1e3, "z": z_rms(f, np.sqrt(v)),
            "cov": ci95_coverage(f, np.sqrt(v)),
            "b95": float(np.percentile(distance, 95)) if len(distance) else np.inf,
            "bmax": float(distance.max()) if len(distance) else np.inf}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--touches", default="50,200")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gp", action="append", default=[])
    parser.add_argument("--report", default="bench_band_closure.md")
    args = parser.parse_args()
    params = GPParams().with_(**parse_settings(args.gp))
    counts = [int(c) for c in args.touches.split(",")]
    warnings.simplefilter("ignore")
    rows = []
    for group, name, mesh in evaluation_objects():
        truth = sample_surface(mesh, 5000, np.random.default_rng(12345))
        cloud, _ = view(mesh, args.seed)
        for count in counts:
            contacts, normals, exact = touches(mesh, count, np.random.default_rng(args.seed))
            free, clearance = free_space(mesh, exact, normals)
            for with_free in (False, True):
                model = ShapeModel(params).fit(cloud)
                model.add_surface(contacts)
                if with_free:
                    model.add_free_space(free, clearance)
                rows.append({"group": group, "object": name, "n": count, "free": with_free,
                             "n_free": len(free) if with_free else 0,
                             **measure(model, truth)})
            print(name, count, [f"{r['b95']:.1f}/{r['bmax']:.1f}" for r in rows[-2:]],
                  flush=True)
    lines = ["# Can the band close? The default model after N spread touches", "",
             f"Generated by `python benchmarks/bench_band_closure.py --touches {args.touches} "
             f"--seed {args.seed}" + "".join(f" --gp {g}" for g in args.gp) + "`: the "
             "campaigns' camera view plus N evenly spread contacts "
             "(0.5 mm noise), without and with the free space of their approach (5, 15, 30 mm "
             "before each contact, clearance labels). Band distance: between the 95 % band's "
             "boundary and the predicted surface (band check, 32³).", "",
             "| objects | touches | free space | views | mean_nn mm mean | z_rms median | "
             "ci95_coverage mean | band distance p95 mm median | band distance max mm median "
             "| views with max ≤ 5 / 10 mm |", "|---|---|---|---|---|---|---|---|---|---|"]
    for group in ("built-in", "scanned"):
        for count in counts:
            for with_free in (False, True):
                sel = [r for r in rows if (r["group"], r["n"], r["free"])
                       == (group, count, with_free)]
                if not sel:
                    continue
                bmax = np.array([r["bmax"] for r in sel])
                lines.append(
                    f"| {group} | {count} | {'yes' if with_free else 'no'} | {len(sel)} | "
                    f"{np.mean([r['nn'] for r in sel]):.2f} | "
                    f"{np.median([r['z'] for r in sel]):.2f} | "
                    f"{np.mean([r['cov'] for r in sel]):.3f} | "
                    f"{np.median([r['b95'] for r in sel]):.1f} | {np.median(bmax):.1f} | "
                    f"{int(np.sum(bmax <= 5))} / {int(np.sum(bmax <= 10))} |")
    lines += ["", "Per view (band distance p95 / max, mm; mean_nn mm):", "",
              "| object | touches | no free space | free space |", "|---|---|---|---|"]
    for i in range(0, len(rows), 2):
        a, b = rows[i], rows[i + 1]
        lines.append(f"| {a['object']} | {a['n']} | {a['b95']:.1f} / {a['bmax']:.1f}; "
                     f"{a['nn']:.2f} | {b['b95']:.1f} / {b['bmax']:.1f}; {b['nn']:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    (RESULTS / args.report).write_text(text)


if __name__ == "__main__":
    main()
