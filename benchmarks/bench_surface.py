"""``gpatlas fit`` on a 20,000-point cloud, old code against new (issue #14, part 2).

Run ``python benchmarks/bench_surface.py --baseline-python OLD/bin/python``: ``OLD`` is a
virtual environment with the baseline commit (34521bc) installed; the new code is the
interpreter running this script. The cloud is 20,000 area-uniform samples of the built-in
jug (seed 3, every side: outer wall, cavity and handle), written as ``.npy``.

1. End to end: ``gpatlas fit --cloud jug20k.npy --out mesh.ply`` with each interpreter,
   alternated, ``--repeats`` times; CPU (user + system of the child) and wall time, best of
   the repeats. The two meshes are compared by the distance from each mesh's vertices to the
   other mesh's surface (exact point-to-triangle distances over the faces around the 8
   nearest vertices): mean and largest (Hausdorff) in both directions. The old and new
   commands do not fit the same points (the old voxel search kept fewer of them, see
   part 3), so this is not only the extraction's difference.
2. Extraction alone, on one fitted model (the new code's): the old way (the mean at every
   grid point through ``ExactGP.predict``, the variance at every vertex) against
   ``extract_surface`` (narrow band, thin-plate fast mean) with and without the variance;
   CPU of each and the largest vertex difference (the meshes have the same faces).

Writes ``benchmarks/results/bench_surface.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

RESULTS = Path(__file__).resolve().parent / "results" / "bench_surface.md"
N_CLOUD = 20000
CLI = "import sys; from gpatlas.cli import app; app(prog_name='gpatlas')"


def cloud_file(folder: Path, n: int) -> Path:
    from gpatlas.sim.objects import make_object

    points, _ = trimesh.sample.sample_surface(make_object("jug"), n, seed=3)
    path = folder / f"jug{n}.npy"
    np.save(path, np.asarray(points))
    return path


def run_fit(python: str, cloud: Path, out: Path, pythonpath: str | None = None
            ) -> tuple[float, float, str]:
    env = {**os.environ, **({"PYTHONPATH": pythonpath} if pythonpath else {})}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([python, "-c", CLI, "fit", "--cloud", str(cloud), "--out", str(out)],
                          check=True, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, wall, done.stderr.strip()


def surface_distances(points: np.ndarray, mesh: trimesh.Trimesh, k: int = 8) -> np.ndarray:
    """Distance from each point to ``mesh``: the closest point on the faces incident to
    its ``k`` nearest vertices (exact point-to-triangle distances, ``trimesh.triangles``)."""
    _, near = cKDTree(mesh.vertices).query(points, k=k)
    faces = mesh.vertex_faces[near].reshape(len(points), -1)  # padded with -1
    rows, cols = np.nonzero(faces >= 0)
    face = faces[rows, cols]
    closest = trimesh.triangles.closest_point(mesh.triangles[face], points[rows])
    d = np.linalg.norm(closest - points[rows], axis=1)
    out = np.full(len(points), np.inf)
    np.minimum.at(out, rows, d)
    return out


def compare(a: trimesh.Trimesh, b: trimesh.Trimesh) -> dict:
    ab, ba = surface_distances(a.vertices, b), surface_distances(b.vertices, a)
    return {"mean_m": float(0.5 * (ab.mean() + ba.mean())),
            "hausdorff_m": float(max(ab.max(), ba.max())),
            "vertices": (len(a.vertices), len(b.vertices))}


def extraction_alone(cloud: Path) -> list[str]:
    """CPU of the old extraction and the new one on one model (this interpreter's code)."""
    from threadpoolctl import threadpool_limits

    from gpatlas.gp.shape import ShapeModel
    from gpatlas.gp.surface import SurfaceParams, extract_surface, mean_level_set

    threadpool_limits(limits=1, user_api="blas")  # as the command line
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = ShapeModel().fit(np.load(cloud))
    params = SurfaceParams(resolution=64)
    rows = []
    t0 = time.process_time()
    old_v, old_f = mean_level_set(model, params)  # every grid point, ExactGP.predict
    t_grid = time.process_time() - t0
    t0 = time.process_time()
    model.gp_.predict(old_v)  # the variance at every vertex
    t_var = time.process_time() - t0
    for label, variance in (("all vertices", True), ("none", False), ("500 vertices", 500)):
        t0 = time.process_time()
        mesh = extract_surface(model, params, variance=variance)
        t_new = time.process_time() - t0
        u = model.frame_.to_normalised(mesh.vertices)
        same = len(u) == len(old_v) and (np.array_equal(mesh.faces, old_f)
                                         or np.array_equal(mesh.faces, old_f[:, ::-1]))
        dv = float(np.max(np.abs(u - old_v))) * model.frame_.scale if same else float("nan")
        rows.append(f"| {label} | {t_grid + t_var:.2f} | {t_new:.2f} | "
                    f"{(t_grid + t_var) / t_new:.1f} | {dv:.1e} |")
    return [f"Extraction alone on the new code's model (N = {model.n_points_}, 64³ grid, "
            f"{len(old_v)} vertices; the old way: mean grid {t_grid:.2f} s + vertex variance "
            f"{t_var:.2f} s CPU):", "",
            "| variance | old CPU (s) | new CPU (s) | ratio | largest vertex difference (m) |",
            "|---|---:|---:|---:|---:|", *rows]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline-python", required=True)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--points", type=int, default=N_CLOUD,
                        help="cloud size; below the shape model's cap (11,985) old and new "
                        "fit the same points (results in bench_surface_<points>.md, without "
                        "the extraction-alone part)")
    parser.add_argument("--head-src", help="src folder of a further commit, run with the "
                        "baseline interpreter: its mesh is compared with the new one too")
    args = parser.parse_args(argv)
    results = RESULTS if args.points == N_CLOUD else \
        RESULTS.with_name(f"bench_surface_{args.points}.md")
    versions = [("34521bc", args.baseline_python, None), ("new", sys.executable, None)]
    if args.head_src:
        versions.insert(1, ("head", args.baseline_python, args.head_src))
    times = {label: [] for label, _, _ in versions}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cloud = cloud_file(tmp, args.points)
        notes = {}
        for rep in range(args.repeats):
            for label, python, path in versions:
                cpu, wall, err = run_fit(python, cloud, tmp / f"{label}-{rep}.ply", path)
                times[label].append((cpu, wall))
                notes[label] = err
                print(f"{label}: CPU {cpu:.1f} s, wall {wall:.1f} s", flush=True)
        meshes = {label: trimesh.load(tmp / f"{label}-0.ply", process=False)
                  for label, _, _ in versions}
        diffs = {label: compare(meshes[label], meshes["new"])
                 for label, _, _ in versions if label != "new"}
        alone = extraction_alone(cloud) if args.points == N_CLOUD else []
    old_cpu, new_cpu = (min(c for c, _ in times[k]) for k in ("34521bc", "new"))
    old_wall, new_wall = (min(w for _, w in times[k]) for k in ("34521bc", "new"))
    text = "\n".join([
        f"# `gpatlas fit` on a {args.points:,}-point cloud (issue #14, part 2)", "",
        "`python benchmarks/bench_surface.py --baseline-python OLD/bin/python"
        f"{'' if args.points == N_CLOUD else f' --points {args.points}'}`", "",
        f"`gpatlas fit --cloud jug{args.points}.npy --out mesh.ply` (best of {args.repeats}, "
        "alternated):",
        "", "| code | CPU (s) | wall (s) | warnings |", "|---|---:|---:|---|",
        *(f"| {k} | {min(c for c, _ in times[k]):.1f} | {min(w for _, w in times[k]):.1f} | "
          f"{notes[k].replace(chr(10), ' / ')} |" for k, _, _ in versions),
        "", f"Ratio old / new: CPU {old_cpu / new_cpu:.2f}, wall {old_wall / new_wall:.2f}.", "",
        *(f"Meshes {k} and new: {d['vertices'][0]} and {d['vertices'][1]} vertices; "
          f"vertex-to-surface distance between them: mean {d['mean_m'] * 1e3:.4f} mm, largest "
          f"{d['hausdorff_m'] * 1e3:.4f} mm." for k, d in diffs.items()), "", *alone, ""])
    print(text)
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(text)
    print(json.dumps({"cpu_ratio": old_cpu / new_cpu, "wall_ratio": old_wall / new_wall}))


if __name__ == "__main__":
    main()
