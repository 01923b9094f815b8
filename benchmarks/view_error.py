"""How far a campaign's camera views lie from the true surface (issue #12, offline).

Run ``python benchmarks/view_error.py NAME=CAMPAIGN ... [--report FILE]`` on campaign folders
made by ``gpatlas benchmark`` with their ``runs/``. Each object's view of each seed (its
strategies share it: ``runs/OBJECT__*__sK/initial_cloud.ply``, metres) is measured against the
object's mesh (the campaign's ``campaign.json``; built-in names or mesh files, with their
``units``): the exact distance of every view point to the mesh's surface
(``trimesh.proximity.closest_point``). Per view: the RMS distance, its 95th percentile, and
the share of points farther than :data:`FAR_MM`. The report gives, per campaign, the median
over its views and their range, and what the views' cameras had (``campaign.json``'s
``camera`` parameters). Repeat a NAME to pool campaigns (one per seed, say).

The simulated camera's independent depth noise is mostly averaged away by the voxel
downsampling; a correlated error (``camera.depth_noise_correlated_std``) or a registration
error (``make_shifted_views.py``) is not, nor flying pixels (``camera.flying_pixel_fraction``;
cleaned away in part by ``make_cleaned_views.py``). This measures what reached the model.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import trimesh

from gpatlas.perception.io import read_cloud
from gpatlas.sim.objects import load_object

#: A view point farther than this from the surface counts as far (millimetres).
FAR_MM = 2.0


def campaign_meshes(campaign: Path) -> dict[str, trimesh.Trimesh]:
    """The campaign's meshes by object name, in metres."""
    spec = json.loads((campaign / "campaign.json").read_text())
    return {o["name"]: load_object(o["mesh"], units=o["units"]) for o in spec["objects"]}


def camera_setting(campaign: Path) -> str:
    """The depth noise of the campaign's camera, as ``campaign.json`` records it."""
    camera = json.loads((campaign / "campaign.json").read_text())["preset_params"]["camera"]
    text = f"{camera['depth_noise_std'] * 1e3:g} mm independent"
    correlated = camera.get("depth_noise_correlated_std", 0.0)  # absent before it existed
    if correlated:
        text += (f", {correlated * 1e3:g} mm correlated over "
                 f"{camera['depth_noise_correlation_px']:g} px")
    flying = camera.get("flying_pixel_fraction", 0.0)
    if flying:
        text += (f", flying pixels at {flying:g} of the edges (up to "
                 f"{camera['flying_pixel_spread_m'] * 1e3:g} mm behind)")
    return text


def view_rows(campaign: Path) -> list[dict]:
    """One row per view (object and seed): RMS and 95th percentile distance (mm), far share."""
    meshes = campaign_meshes(campaign)
    seen, rows = set(), []
    for run in sorted((campaign / "runs").iterdir()):
        name, _, _, seed = run.name.split("__")
        cloud = run / "initial_cloud.ply"
        if (name, seed) in seen or not cloud.is_file():
            continue
        seen.add((name, seed))
        _, distance, _ = trimesh.proximity.closest_point(meshes[name], read_cloud(cloud))
        mm = distance * 1e3
        rows.append({"object": name, "seed": seed, "rms_mm": float(np.sqrt(np.mean(mm**2))),
                     "p95_mm": float(np.percentile(mm, 95)), "far": float(np.mean(mm > FAR_MM))})
    return rows


def summary_line(label: str, folders: list[str], setting: str, rows: list[dict]) -> str:
    def cell(key: str, digits: int) -> str:
        v = np.array([r[key] for r in rows])
        return f"{np.median(v):.{digits}f} [{v.min():.{digits}f}, {v.max():.{digits}f}]"

    return (f"| {label} ({', '.join(folders)}) | {setting} | {len(rows)} | {cell('rms_mm', 2)} "
            f"| {cell('p95_mm', 2)} | {cell('far', 3)} |")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaigns", nargs="+", help="NAME=CAMPAIGN; repeat a NAME to pool")
    ap.add_argument("--report", type=Path,
                    default=Path(__file__).parent / "results" / "view_error.md")
    args = ap.parse_args(argv)
    pooled: dict[str, list] = {}
    folders: dict[str, list] = {}
    settings: dict[str, set] = {}
    for item in args.campaigns:
        label, _, folder = item.partition("=")
        pooled.setdefault(label, []).extend(view_rows(Path(folder)))
        folders.setdefault(label, []).append(Path(folder).name)
        settings.setdefault(label, set()).add(camera_setting(Path(folder)))
    lines = ["# Distance of the camera views to the true surface (`view_error.py`)", "",
             f"Per view: RMS and 95th percentile of the view points' distance to the mesh, and "
             f"the share farther than {FAR_MM:g} mm; per campaign the median over its views "
             "[min, max].", "",
             "| campaign | camera depth noise | views | RMS mm | 95th pct. mm | share > "
             f"{FAR_MM:g} mm |", "|---|---|---|---|---|---|"]
    lines += [summary_line(label, folders[label], "; ".join(sorted(settings[label])), rows)
              for label, rows in pooled.items()]
    text = "\n".join(lines)
    print(text)
    args.report.write_text(text + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
