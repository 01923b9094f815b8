"""One simulated exploration, end to end, with its metrics and run folder.

This is the only place (with the probes and the metrics) where the ground-truth object is
visible: the camera and the probe see the mesh, the metrics see its surface samples, the
explorer sees only clouds and observations.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpatlas._files import jsonable
from gpatlas.eval.metrics import (
    ci95_coverage,
    reconstruction_points,
    sample_surface,
    surface_metrics,
    z_rms,
)
from gpatlas.explore.loop import Explorer
from gpatlas.explore.session import FILENAME as SESSION_FILE
from gpatlas.explore.session import SessionLog, differences
from gpatlas.explore.strategies import make_strategy
from gpatlas.folders import run as run_folder
from gpatlas.folders.run import SurfaceSnapshot
from gpatlas.gp.surface import SurfaceParams, extract_surface
from gpatlas.presets import Preset
from gpatlas.sim.camera import DepthCamera
from gpatlas.sim.probe import RayProbe, SphereProbe

__all__ = ["SESSION_FILE", "RunSpec", "evaluate_model", "logged_run", "run_simulated"]

PROBES = {"ray": RayProbe, "sphere": SphereProbe}
SCENES = (None, "in-hand")
N_GROUND_TRUTH = 20000
N_RECONSTRUCTION = 20000


@dataclass(frozen=True)
class RunSpec:
    """What to run: an object, a strategy, a preset, a seed."""

    object_name: str
    strategy: str
    preset: Preset
    seed: int = 0
    probe: str = "ray"
    #: None (the object alone, seen by the camera) or "in-hand" (held by a simulated gripper
    #: above a table: the initial view is segmented from the scene, touches that would hit
    #: the gripper or come from below the table are infeasible).
    scene: str | None = None

    def __post_init__(self):
        if self.scene not in SCENES:
            raise ValueError(f"unknown scene {self.scene!r}; choose one of "
                             f"{', '.join(str(s) for s in SCENES)}")
        if self.probe not in PROBES:
            raise ValueError(f"unknown probe {self.probe!r}; choose one of {', '.join(PROBES)}")
        make_strategy(self.strategy)  # validates the name
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")


def evaluate_model(model, ground_truth: np.ndarray, rng: np.random.Generator,
                   surface_params: SurfaceParams | None = None, mesh=None) -> dict:
    """Metrics of a shape model against ground-truth surface points (metres).

    Returns a dict with ``max_variance`` (on the reconstructed surface), the surface metrics
    ``ci95_coverage`` and ``z_rms``; ``mesh`` may pass an already extracted surface.
    """
    if mesh is None:
        mesh = extract_surface(model, surface_params)
    recon = reconstruction_points(mesh, N_RECONSTRUCTION, rng)
    metrics = surface_metrics(recon, ground_truth).to_dict()
    mean, var = model.value_and_variance(ground_truth)
    metrics["ci95_coverage"] = ci95_coverage(mean, np.sqrt(var))
    metrics["z_rms"] = z_rms(mean, np.sqrt(var))
    variance = mesh.vertex_attributes.get("variance") if len(mesh.faces) else None
    metrics["max_variance"] = float(np.max(variance)) if variance is not None else float("nan")
    return metrics


class _PerTouchNoise:
    """A simulated probe whose noise generator is derived from (probe seed, touch index).

    Before each action the probe gets ``default_rng(seed.spawn(...)[touch])`` (computed
    without advancing ``seed``), so the noise of touch k does not depend on the touches before
    it and a resumed run draws exactly what the uninterrupted run drew.
    """

    def __init__(self, probe, seed: np.random.SeedSequence, touch_index):
        self.probe = probe
        self.seed = seed
        self.touch_index = touch_index

    @property
    def name(self) -> str:
        return self.probe.name

    def execute(self, action):
        key = (*self.seed.spawn_key, int(self.touch_index()))
        self.probe.rng = np.random.default_rng(
            np.random.SeedSequence(self.seed.entropy, spawn_key=key,
                                   pool_size=self.seed.pool_size))
        return self.probe.execute(action)


def _remove_log(path: Path) -> None:
    for suffix in ("", "-wal", "-shm", "-journal"):
        Path(f"{path}{suffix}").unlink(missing_ok=True)


def _run_meta(spec: RunSpec, run_info: dict | None) -> dict:
    return {"spec": {"object": spec.object_name, "strategy": spec.strategy,
                     "preset": spec.preset.name, "probe": spec.probe, "seed": int(spec.seed),
                     "scene": spec.scene},
            "preset": spec.preset.to_dict(), **(run_info or {})}


def logged_run(out_dir) -> dict:
    """What ``run_simulated`` stored about a run in its session log (``meta["run"]``): the
    ``spec``, the ``preset`` (``Preset.to_dict()``) and the caller's ``run_info``."""
    with SessionLog.open(Path(out_dir) / SESSION_FILE) as log:
        run = log.meta().get("run")
    if not isinstance(run, dict):
        raise ValueError(f"{Path(out_dir) / SESSION_FILE}: not the log of a simulated run")
    return run


def run_simulated(spec: RunSpec, mesh, out_dir: Path | None = None, initial_cloud=None,
                  ground_truth=None, progress=None, resume: bool = False,
                  run_info: dict | None = None) -> dict:
    """Run one exploration on a simulated object and return (and write) its result.json.

    Parameters
    ----------
    spec : RunSpec
    mesh : trimesh.Trimesh, metres
        The object the simulated camera and probe see.
    out_dir : Path, optional
        Run folder: ``session.sqlite`` (the session log, written as the run goes: see
        ``gpatlas.explore.session``), ``result.json``, ``surface.ply`` (reconstruction),
        ``initial_cloud.ply``, ``touches.json`` (every action and observation),
        ``ground_truth.ply`` (the object), ``frames.npz`` (the surface after each touch:
        ``vertices_k``, ``faces_k``, ``variance_k``; k = 0 is the initial model),
        ``plan.json`` (the last atlas). A fresh run replaces an old session log there.
    initial_cloud : (n, 3) float, optional
        Instead of the simulated camera view (used as given: clean raw clouds with
        ``gpatlas.perception.clean.clean_cloud`` first).
    ground_truth : (m, 3) float, optional
        Ground-truth surface points for the metrics (default: samples of ``mesh``).
    progress : callable(record, history_entry), optional
    resume : bool
        Continue the run whose session log is in ``out_dir``: the spec and preset must equal
        the logged ones (``ValueError`` naming the differences), the initial cloud is the
        logged one, the logged touches are replayed (their history entries and frames are
        recomputed) and the exploration goes on. The result equals that of an uninterrupted
        run, except the times (``wall_time_s`` is this call's).
    run_info : dict, optional
        JSON-able facts stored in the log's ``meta["run"]`` beside the spec and preset (the
        CLI stores its options there to resume with ``--resume DIR``).
    """
    preset = spec.preset
    camera_seed, explorer_seed, probe_seed, metric_seed, scene_seed = np.random.SeedSequence(
        spec.seed).spawn(5)
    scene = _in_hand_scene(mesh, scene_seed) if spec.scene == "in-hand" else None
    log_path = None if out_dir is None else Path(out_dir) / SESSION_FILE
    strategy = make_strategy(spec.strategy, preset.atlas)
    run_meta = _run_meta(spec, run_info)
    if resume:
        if log_path is None:
            raise ValueError("resume=True needs the run folder out_dir")
        logged = logged_run(out_dir)
        diffs = differences({"spec": logged.get("spec"), "preset": logged.get("preset")},
                            {"spec": run_meta["spec"], "preset": run_meta["preset"]})
        if diffs:
            raise ValueError(f"{log_path}: refusing to resume with different parameters: "
                             + "; ".join(diffs))
        explorer = Explorer.from_log(log_path, strategy, preset.gp, preset.stop,
                                     preset.explorer)
        logged_cloud = explorer.session_.initial_cloud()
        if initial_cloud is not None and not np.array_equal(
                np.asarray(initial_cloud, dtype=float), logged_cloud):
            explorer.close()
            raise ValueError(f"{log_path}: the initial cloud differs from the logged one")
        initial_cloud = logged_cloud
    else:
        if initial_cloud is None and scene is not None:
            initial_cloud = _segmented_view(scene, np.random.default_rng(camera_seed))
        elif initial_cloud is None:
            initial_cloud = DepthCamera(preset.camera).capture(
                mesh, np.random.default_rng(camera_seed))
        if log_path is not None:
            log_path.parent.mkdir(parents=True, exist_ok=True)
            _remove_log(log_path)
        explorer = Explorer(strategy, preset.gp, preset.stop, preset.explorer,
                            np.random.default_rng(explorer_seed)).start(
            initial_cloud, log=log_path, log_meta={"run": run_meta})
    try:
        return _explore_and_write(spec, mesh, out_dir, explorer, initial_cloud, ground_truth,
                                  progress, resume, probe_seed, metric_seed, scene)
    finally:
        explorer.close()


def _in_hand_scene(mesh, seed):
    from gpatlas.sim.scene import make_in_hand_scene

    return make_in_hand_scene(mesh, None, np.random.default_rng(seed))


def _segmented_view(scene, rng) -> np.ndarray:
    """The initial view of a held object: the scene cloud segmented with Algorithm 1 (the
    robot knows its gripper boxes and the workspace; the labels are not used)."""
    from gpatlas.perception.segment import SegmentParams, segment_in_hand

    cloud, _ = scene.capture(rng)
    params = SegmentParams(remove_plane=True, workspace_center=tuple(scene.workspace_center),
                           workspace_radius=scene.workspace_radius)
    return segment_in_hand(cloud, list(scene.gripper_boxes), params, rng).points


def _reachable_metrics(scene, mesh, probe, recon_mesh, rng) -> tuple[dict, np.ndarray]:
    """Share of the object's surface a probe can reach past the gripper and table, and the
    error restricted to it (mean distance from reachable ground truth to the reconstruction)."""
    import trimesh

    from gpatlas.eval.metrics import distances, reconstruction_points
    from gpatlas.sim.scene import reachable_mask

    points, faces = trimesh.sample.sample_surface(mesh, N_GROUND_TRUTH,
                                                  seed=int(rng.integers(2**31)))
    tip = probe.params.tip_radius if isinstance(probe, SphereProbe) else 0.0
    ok = reachable_mask(points, scene.gripper_boxes, scene.table_z, -mesh.face_normals[faces],
                        probe.params.approach_distance, tip_radius=tip)
    recon = reconstruction_points(recon_mesh, N_RECONSTRUCTION, rng)
    error = float(np.mean(distances(points[ok], recon)[0])) if ok.any() and len(recon) \
        else float("nan")
    return {"reachable_fraction": float(np.mean(ok)), "reachable_error_m": error}, points[~ok]


def _explore_and_write(spec, mesh, out_dir, explorer, initial_cloud, ground_truth, progress,
                       resume, probe_seed, metric_seed, scene=None) -> dict:
    """The exploration and its outputs (``run_simulated`` after the explorer is set up)."""
    preset = spec.preset
    metric_rng = np.random.default_rng(metric_seed)
    gt = ground_truth if ground_truth is not None else sample_surface(mesh, N_GROUND_TRUTH,
                                                                      metric_rng)
    base_probe = PROBES[spec.probe](mesh, preset.probe, rng=np.random.default_rng(probe_seed))
    probe = _PerTouchNoise(base_probe, probe_seed, lambda: len(explorer.records_))
    if scene is not None:
        from gpatlas.sim.scene import ObstructedProbe

        probe = ObstructedProbe(
            probe, scene.gripper_boxes, scene.table_z,
            approach_distance=base_probe.params.approach_distance,
            travel=base_probe.params.travel,
            tip_radius=base_probe.params.tip_radius if spec.probe == "sphere" else 0.0)
    history = []
    frames = []
    history_params = SurfaceParams(resolution=preset.history_resolution) \
        if preset.history_resolution else None

    def on_touch(explorer_, record):
        entry = {"touch": record.index + 1, "contacts": record.observation.n_contacts,
                 "plan_status": record.plan_status}
        if history_params is not None and explorer_.fitted:
            surface = extract_surface(explorer_.model_, history_params)
            m = evaluate_model(explorer_.model_, gt, metric_rng, mesh=surface)
            entry.update(max_variance=m["max_variance"], paper_rmse_m=m["paper_rmse_m"])
            frames.append(SurfaceSnapshot.from_mesh(record.index + 1, surface))
        history.append(jsonable(entry))
        if progress is not None:
            progress(record, entry)

    initial = {}
    if history_params is not None:
        surface0 = extract_surface(explorer.model_, history_params)
        frames.append(SurfaceSnapshot.from_mesh(0, surface0))
        # A generator of its own, so that the run's other metrics do not depend on it.
        m0 = evaluate_model(explorer.model_, gt, np.random.default_rng(metric_seed),
                            mesh=surface0)
        initial = {"initial_paper_rmse_m": m0["paper_rmse_m"],
                   "initial_max_variance": m0["max_variance"]}
    t0 = time.perf_counter()
    if resume:
        explorer.replay(callback=on_touch)
    result = explorer.run(probe, callback=on_touch)
    wall = time.perf_counter() - t0
    mesh_out = extract_surface(explorer.model_, preset.surface)
    metrics = evaluate_model(explorer.model_, gt, metric_rng, mesh=mesh_out)
    unreachable = None
    if scene is not None:
        extra, unreachable = _reachable_metrics(scene, mesh, base_probe, mesh_out, metric_rng)
        metrics.update(extra)
    data = {
        "object": spec.object_name, "strategy": spec.strategy, "preset": preset.name,
        "probe": spec.probe, "seed": spec.seed, "touches": result.touches,
        "contacts": result.contacts, "converged": result.converged,
        "stop_reason": result.stop_reason, "max_variance": metrics["max_variance"],
        "paper_rmse_m": metrics["paper_rmse_m"], "rmse_m": metrics["rmse_m"],
        "chamfer_m": metrics["chamfer_m"], "chamfer_l2_m2": metrics["chamfer_l2_m2"],
        "hausdorff_m": metrics["hausdorff_m"], "fscore_1mm": metrics["fscore_1mm"],
        "fscore_5mm": metrics["fscore_5mm"], "ci95_coverage": metrics["ci95_coverage"],
        "z_rms": metrics["z_rms"],
        "time_plan_s": result.time_plan_s, "time_update_s": result.time_update_s,
        "wall_time_s": wall, "n_points": result.n_points,
        "n_initial_points": len(initial_cloud),
        "params": {**preset.to_dict(), "run": explorer.params_dict()},
        **initial,
        "history": history,
    }
    if scene is not None:
        data.update(scene=spec.scene, reachable_fraction=metrics["reachable_fraction"],
                    reachable_error_m=metrics["reachable_error_m"])
    data = jsonable(data)
    if out_dir is not None:
        last = explorer.last_proposal_
        if last is not None and last.plan is not None:
            plan = last.plan.to_dict()
        elif last is None and explorer.session_ is not None:  # resumed after the last plan
            plan = explorer.session_.last_plan()
        else:
            plan = None
        scene_json = None if scene is None else {
            "boxes": [b.to_dict() for b in scene.gripper_boxes], "table_z": scene.table_z}
        run_folder.write_run(out_dir, result=data,
                             touches=[r.to_dict() for r in result.records],
                             initial_cloud=initial_cloud, ground_truth=mesh, surface=mesh_out,
                             frames=frames, plan=plan, unreachable=unreachable,
                             scene=scene_json)
    return data
