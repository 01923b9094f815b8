"""Grazing lines at the models where runs stopped: would a touch beside the predicted surface
have told the false stops from the honest ones? (issue #12)

Run ``python benchmarks/bench_grazing_lines.py NAME=CAMPAIGN ... [--workers W]`` on campaign
folders of ``gpatlas benchmark`` with a tolerance goal: prints a markdown report and writes
``benchmarks/results/bench_grazing_lines.md``.

A stop claims that the object's surface lies within the tolerance τ of the predicted surface
everywhere. For every run that stopped, lines are drawn from its final predicted surface (the
run folder's ``surface.ply``, the model the band check passed): a point drawn uniformly over the
surface's area, moved ``offset`` · τ along the outward normal, and a uniformly random direction
perpendicular to the normal. The simulated ray probe (the campaign's, on the run's
``ground_truth.ply``) pokes along each line, 5 cm before the point to 15 cm past it; a line
*fails* when it meets the object farther than τ from the predicted surface (nearest of 50,000
samples of it). A comparison: pokes at surface points along the inward normal (the planner's
kind of touch), failing likewise. And grazing lines from the 5 % of the surface points
farthest from the data the run had at its stop (``initial_cloud.ply`` and the contacts in
``touches.json``, without a last round of verification touches), as
``StopCriteria.verify_far_fraction`` = 0.05 draws them. With the first K lines of each run: how
many honest stops (result.json's ``within_tolerance`` ≥ 0.90) pass all K, how many false stops
fail one.

This judges each stop's model alone (a live run adds every line's contact to the model and
goes on); ``StopCriteria.verify_touches`` does it live, with lines drawn from the model's
result surface (``gpatlas.explore.verify``). An independent implementation: meshes and the
simulator only, no gpatlas model code.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from bench_calibration_by_distance import run_campaign_benchmark, table_head
from gpatlas.actions import Poke
from gpatlas.sim.probe import ProbeParams, RayProbe

FAR = 0.05

#: name → (offset in tolerances, seed, grazing?, share of the surface farthest from the data
#: the lines start from); the lines of each run, up to LINES.
VARIANTS = {
    "grazing, 1 τ out, seed 0": (1.0, 0, True, 1.0),
    "grazing, 1 τ out, seed 1": (1.0, 1, True, 1.0),
    "grazing, 1 τ out, seed 2": (1.0, 2, True, 1.0),
    "grazing, 0.5 τ out, seed 0": (0.5, 0, True, 1.0),
    "grazing, 2 τ out, seed 0": (2.0, 0, True, 1.0),
    "at the surface, along the normal, seed 0": (0.0, 0, False, 1.0),
    "grazing, 1 τ out, far from the data, seed 0": (1.0, 0, True, FAR),
    "grazing, 1 τ out, far from the data, seed 1": (1.0, 1, True, FAR),
    "grazing, 1 τ out, far from the data, seed 2": (1.0, 2, True, FAR),
}
FAR_VARIANTS = [name for name, v in VARIANTS.items() if v[3] < 1.0]
LINES = 32
#: Surface points the far lines are chosen among.
CANDIDATES = 4000
COUNTS = (1, 2, 4, 8, 16, 32)
HONEST = 0.90


def records_at_stop(folder: Path) -> list[dict]:
    """A run's touch records (``touches.json``) up to its stop, without a last round of
    verification touches."""
    records = json.loads((folder / "touches.json").read_text())
    while records and records[-1].get("plan_status") == "verify":
        records.pop()
    return records


def data_points(folder: Path) -> np.ndarray:
    """The camera points and contacts a run had when it stopped (metres)."""
    contacts = [np.reshape(r["observation"]["contacts"], (-1, 3))
                for r in records_at_stop(folder)]
    cloud = trimesh.load(folder / "initial_cloud.ply").vertices
    return np.vstack([np.asarray(cloud), *contacts])


def line_starts(surface: trimesh.Trimesh, data: np.ndarray, seed: int, far: float):
    """LINES surface points and their outward normals: uniform over the area, or uniform
    among the ``far`` share of CANDIDATES such points farthest from ``data``."""
    if far >= 1.0:
        points, faces = trimesh.sample.sample_surface(surface, LINES, seed=seed + 2)
        return points, surface.face_normals[faces]
    points, faces = trimesh.sample.sample_surface(surface, CANDIDATES, seed=seed + 2)
    distance = cKDTree(data).query(points)[0]
    farthest = np.argsort(distance)[-int(np.ceil(far * CANDIDATES)):]
    pick = np.random.default_rng(seed + 3).choice(farthest, LINES)
    return points[pick], surface.face_normals[faces[pick]]


def line_errors(surface: trimesh.Trimesh, probe: RayProbe, tolerance_m: float, data, variant
                ) -> list:
    """Each line's contact distance from the predicted surface (metres; 0 without contact,
    inf for a poke at the surface that meets nothing)."""
    offset, seed, grazing, far = variant
    rng = np.random.default_rng(seed)
    points, normals = line_starts(surface, data, seed, far)
    dense = cKDTree(trimesh.sample.sample_surface(surface, 50000, seed=seed)[0])
    if grazing:
        draws = rng.normal(size=(LINES, 3))
        tangents = draws - np.sum(draws * normals, axis=1)[:, None] * normals
        directions = tangents / np.linalg.norm(tangents, axis=1)[:, None]
    else:
        directions = -normals
    errors = []
    for point, normal, direction in zip(points, normals, directions, strict=True):
        obs = probe.execute(Poke(point + offset * tolerance_m * normal, direction))
        if obs.n_contacts:
            errors.append(float(dense.query(obs.contacts[0])[0]))
        else:
            errors.append(0.0 if grazing else float("inf"))
    return errors


def measure(folder: Path) -> dict | None:
    """Every variant's line errors for a run that stopped (None for one that did not)."""
    warnings.simplefilter("ignore")
    result = json.loads((folder / "result.json").read_text())
    if not result["converged"]:
        return None
    surface = trimesh.load(folder / "surface.ply", force="mesh")
    if surface.volume < 0:  # outward normals
        surface.invert()
    probe = RayProbe(trimesh.load(folder / "ground_truth.ply", force="mesh"),
                     ProbeParams(**result["params"]["probe"]))
    tolerance = result["tolerance_m"]
    data = data_points(folder)
    return {"run": folder.name, "within": result["within_tolerance"], "tolerance_m": tolerance,
            "touches": result["touches"],
            **{name: line_errors(surface, probe, tolerance, data, v)
               for name, v in VARIANTS.items()}}


def passes(row: dict, variant: str, k: int) -> bool:
    return all(e <= row["tolerance_m"] for e in row[variant][:k])


def report(campaigns: dict[str, list], command: str) -> str:
    stops = [r for rows in campaigns.values() for r in rows if r is not None]
    honest = [r for r in stops if r["within"] >= HONEST]
    false = [r for r in stops if r["within"] < HONEST]
    lines = ["# Grazing lines at the stopping models", "",
             "Generated by `benchmarks/bench_grazing_lines.py` (see its docstring).", "",
             "```", command, "```", "",
             f"{len(stops)} stops over the campaigns, {len(honest)} honest (within the "
             f"tolerance ≥ {HONEST}), {len(false)} false. With the first K lines of each "
             "stop: honest stops that pass every line / false stops where a line fails, and "
             "the share of the stops passing that are honest.", ""]
    lines += table_head(["lines", *(f"K = {k}" for k in COUNTS)])
    for variant in VARIANTS:
        cells = []
        for k in COUNTS:
            kept = sum(passes(r, variant, k) for r in honest)
            caught = sum(not passes(r, variant, k) for r in false)
            cells.append(f"{kept} / {caught}; {kept / max(kept + len(false) - caught, 1):.1%}")
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    per_seed = list(VARIANTS)[:3] + FAR_VARIANTS
    seeds = ["seed 0", "seed 1", "seed 2"]
    seeds += [f"far, {s}" for s in seeds]
    lines += ["", "Per campaign, grazing lines 1 τ out (seeds 0, 1, 2; from anywhere, then far "
              "from the data), K = 8: honest stops passing / false stops caught.", ""]
    lines += table_head(["campaign", "stops (honest, false)", *seeds])
    for name, rows in campaigns.items():
        got = [r for r in rows if r is not None]
        h = [r for r in got if r["within"] >= HONEST]
        f = [r for r in got if r["within"] < HONEST]
        cells = [f"{sum(passes(r, v, 8) for r in h)} / {sum(not passes(r, v, 8) for r in f)}"
                 for v in per_seed]
        lines.append(f"| {name} | {len(got)} ({len(h)}, {len(f)}) | " + " | ".join(cells) + " |")
    lines += ["", "Each false stop: the first of its lines (1 τ out) that fails, per seed "
              "(– none of 32); and over the 96 lines of seeds 0–2 from anywhere, how many fail, "
              "how many meet the object, and how many of those meet it within 0.2 τ of the "
              "predicted surface (where the model has it).", ""]
    lines += table_head(["run", "within tolerance", "touches", *seeds,
                         "fail / meet / within 0.2 τ"])
    for r in false:
        firsts = []
        for v in per_seed:
            bad = [i + 1 for i, e in enumerate(r[v]) if e > r["tolerance_m"]]
            firsts.append(str(bad[0]) if bad else "–")
        errors = np.concatenate([r[v] for v in list(VARIANTS)[:3]])
        t = r["tolerance_m"]
        counts = (f"{np.sum(errors > t)} / {np.sum(errors > 0)} / "
                  f"{np.sum((errors > 0) & (errors <= 0.2 * t))}")
        lines.append(f"| {r['run']} | {r['within']:.3f} | {r['touches']} | "
                     + " | ".join(firsts) + f" | {counts} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    run_campaign_benchmark(__file__, __doc__, measure, report)


if __name__ == "__main__":
    main()
