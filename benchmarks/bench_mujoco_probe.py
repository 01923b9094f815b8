"""Speed and accuracy of the MuJoCo fingertip probe (issue #15).

Run ``python benchmarks/bench_mujoco_probe.py [--pokes N] [--scanned DIR]``: prints a markdown
report and writes ``benchmarks/results/bench_mujoco_probe.md``.

For every built-in object and every scanned object in ``../shared/data/scanned`` (where that
folder exists; millimetres): ``N`` pokes at points sampled on the true surface, started 1 cm out
along the face normal and aimed along the inward normal tilted by up to 30 degrees (uniform
tilt, random azimuth), executed by the clamped :class:`MujocoProbe` and by the exact
:class:`SphereProbe`. Per object:

* accuracy of the collision representation: the distance from each MuJoCo contact to the mesh
  (``trimesh`` closest point), its median, 95th percentile and maximum;
* the measured normal (force direction) against the exact sphere probe's normal (the surface
  normal at the contact): median and maximum angle, and how many pokes the two probes agree on
  (contact or not);
* speed: simulated seconds per wall second of each poke, model build included (median and the
  slowest poke, with how long that poke's motion lasted), the share of pokes at least 5x
  faster than real time, the same per CPU second of the process (what the machine's load
  does not change), and the wall time per poke.

Then, per object, one 6-sample slide and the free-object mode: 10 pokes at the object's upper
half with the object resting on the table (default mass 0.3 kg, friction 0.5), and the largest
vertex displacement after them.

Pokes that start inside the object (a wall or handle behind the start point) are left out of
the accuracy and speed numbers (both probes report them as "started inside"; nothing is
simulated).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import trimesh

from _objects import SCANNED, evaluation_objects
from gpatlas.actions import Poke, Slide
from gpatlas.sim.mujoco_probe import MujocoProbe, MujocoProbeParams
from gpatlas.sim.probe import ProbeParams, SphereProbe

OUT = Path(__file__).resolve().parent / "results" / "bench_mujoco_probe.md"
PARAMS = ProbeParams(report_normals=True)


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def _pokes(mesh, n, rng):
    points, faces = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
    normals = mesh.face_normals[faces]
    actions = []
    for p, nrm in zip(points, normals, strict=True):
        side = np.cross(nrm, rng.normal(size=3))
        side /= np.linalg.norm(side)
        d = -nrm + np.tan(np.radians(rng.uniform(0, 30))) * side
        actions.append(Poke(p + 0.01 * nrm, d))
    return actions


def measure(mesh, n_pokes, rng) -> dict:
    probe, exact = MujocoProbe(mesh, PARAMS), SphereProbe(mesh, PARAMS)
    errors, tilts, ratios, cpu_ratios, walls, sims = [], [], [], [], [], []
    agree = inside = 0
    for action in _pokes(mesh, n_pokes, rng):
        t, cpu, s = time.perf_counter(), time.process_time(), probe.sim_time_
        a = probe.execute(action)
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
        b = exact.execute(action)
        agree += a.status == b.status
        if a.message or b.message:  # started inside: nothing simulated
            inside += 1
            continue
        ratios.append((probe.sim_time_ - s) / wall)
        cpu_ratios.append((probe.sim_time_ - s) / max(cpu, 1e-6))
        walls.append(wall)
        sims.append(probe.sim_time_ - s)
        if a.status == b.status == "contact":
            errors.append(trimesh.proximity.closest_point(mesh, a.contacts)[1][0])
            tilts.append(_angle_deg(a.contact_normals[0], b.contact_normals[0]))
    # one slide over the top: 6 samples 5 mm apart, pressing down
    top = mesh.bounds[1, 2]
    centre = mesh.bounds.mean(axis=0)
    hit = SphereProbe(mesh, PARAMS).execute(Poke([centre[0], centre[1], top], [0, 0, -1]))
    slide_ratio = slide_contacts = float("nan")
    if hit.status == "contact":
        start = hit.contacts[0]
        wp = np.array([start, start + np.array([0.025, 0.0, 0.0])])
        t, s = time.perf_counter(), probe.sim_time_
        obs = probe.execute(Slide(wp, [[0, 0, -1], [0, 0, -1]]))
        slide_ratio = (probe.sim_time_ - s) / (time.perf_counter() - t)
        slide_contacts = obs.n_contacts
    # free object: pokes at the upper half
    free = MujocoProbe(mesh, PARAMS, physics=MujocoProbeParams(mode="free"))
    upper = [a for a in _pokes(mesh, 40, rng) if a.target[2] > centre[2]][:10]
    for action in upper:
        free.execute(action)
    e = np.asarray(errors)
    return {"pokes": n_pokes, "agree": agree, "inside": inside, "n_contacts": e.size,
            "err_median_mm": 1e3 * np.median(e), "err_p95_mm": 1e3 * np.percentile(e, 95),
            "err_max_mm": 1e3 * e.max(), "tilt_median_deg": np.median(tilts),
            "tilt_max_deg": np.max(tilts), "speed_median": np.median(ratios),
            "speed_min": np.min(ratios), "slowest_sim_s": sims[int(np.argmin(ratios))],
            "share_5x": np.mean(np.asarray(ratios) >= 5), "wall_median_s": np.median(walls),
            "cpu_median": np.median(cpu_ratios), "cpu_min": np.min(cpu_ratios),
            "slide_speed": slide_ratio, "slide_contacts": slide_contacts,
            "free_pokes": len(upper), "free_moved_mm": 1e3 * free.displacement(),
            "faces": len(mesh.faces)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pokes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scanned", type=Path, default=SCANNED,
                        help="folder of the scanned STL meshes (millimetres)")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    rows = []
    for kind, name, mesh in evaluation_objects(args.scanned):
        r = measure(mesh, args.pokes, rng)
        rows.append((kind, name, r))
        print(kind, name, {k: round(float(v), 3) for k, v in r.items()}, flush=True)
    header = ("| object | faces | pokes: agree / started inside | contact to mesh: median / "
              "p95 / max (mm) | normal vs exact: median / max (°) | sim s per wall s: median "
              "/ slowest poke (its simulated s) | pokes ≥ 5x | sim s per CPU s: median / slowest | "
              "wall per poke (s) | slide: "
              "contacts, sim/wall | free: pokes, moved (mm) |")
    lines = [f"# MuJoCo probe: speed and accuracy (`python benchmarks/bench_mujoco_probe.py "
             f"--pokes {args.pokes} --seed {args.seed}`)", "",
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
             f"average {os.getloadavg()[0]:.1f} at the end; clamped object unless 'free'; "
             "default ProbeParams and MujocoProbeParams.", "", header,
             "|" + "---|" * 12]
    for kind, name, r in rows:
        lines.append(
            f"| {name} ({kind}) | {r['faces']} | {r['agree']}/{r['pokes']}, {r['inside']} | "
            f"{r['err_median_mm']:.2f} / {r['err_p95_mm']:.2f} / {r['err_max_mm']:.2f} | "
            f"{r['tilt_median_deg']:.1f} / {r['tilt_max_deg']:.1f} | "
            f"{r['speed_median']:.1f} / {r['speed_min']:.1f} ({r['slowest_sim_s']:.2f}) | "
            f"{100 * r['share_5x']:.0f} % | {r['cpu_median']:.1f} / {r['cpu_min']:.1f} | "
            f"{r['wall_median_s']:.3f} | "
            f"{r['slide_contacts']}, {r['slide_speed']:.1f} | {r['free_pokes']}, "
            f"{r['free_moved_mm']:.1f} |")
    errs = np.array([r["err_max_mm"] for _, _, r in rows])
    speeds = np.array([r["speed_min"] for _, _, r in rows])
    share = np.average([r["share_5x"] for _, _, r in rows],
                       weights=[r["pokes"] - r["inside"] for _, _, r in rows])
    lines += ["", f"All objects: largest contact-to-mesh distance {errs.max():.2f} mm; slowest "
              f"poke {speeds.min():.1f}x real time; median over objects of the median poke "
              f"{np.median([r['speed_median'] for _, _, r in rows]):.1f}x; "
              f"{100 * share:.0f} % of the pokes at least 5x (wall clock); per CPU second "
              f"(what an idle core gives): median over objects "
              f"{np.median([r['cpu_median'] for _, _, r in rows]):.1f}x, slowest poke "
              f"{min(r['cpu_min'] for _, _, r in rows):.1f}x."]
    text = "\n".join(lines) + "\n"
    OUT.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
