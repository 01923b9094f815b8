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
from scipy.spatial import cKDTree

from gpatlas._files import jsonable
from gpatlas.eval.metrics import (
    DEFAULT_TOLERANCE_M,
    LEAF_SIZE,
    ci95_coverage,
    paper_reconstruction,
    paper_rmse,
    reconstruction_points,
    sample_surface,
    spatial_order,
    surface_metrics,
    z_rms,
)
from gpatlas.explore.loop import Explorer
from gpatlas.explore.session import FILENAME as SESSION_FILE
from gpatlas.explore.session import SessionLog, differences, refuse_resume, remove_session
from gpatlas.explore.strategies import make_strategy
from gpatlas.folders import run as run_folder
from gpatlas.folders.run import SurfaceSnapshot
from gpatlas.gp.band import band_check
from gpatlas.gp.surface import SurfaceParams, extract_surface
from gpatlas.gp.thin_plate import mean_function
from gpatlas.presets import Preset
from gpatlas.sim.camera import DepthCamera
from gpatlas.sim.mujoco_probe import FreeObjectMujocoProbe, MujocoProbe
from gpatlas.sim.probe import RayProbe, SphereProbe

__all__ = ["SESSION_FILE", "RunSpec", "evaluate_model", "logged_run", "run_simulated"]

#: mujoco and mujoco-free (the object free on a table) need the physics extra.
PROBES = {"ray": RayProbe, "sphere": SphereProbe, "mujoco": MujocoProbe,
          "mujoco-free": FreeObjectMujocoProbe}
#: The probes with a spherical tip of ``ProbeParams.tip_radius``.
_TIPPED = ("sphere", "mujoco", "mujoco-free")
SCENES = (None, "in-hand")
N_GROUND_TRUTH = 20000
N_RECONSTRUCTION = 20000
#: The per-touch ``mean_nn_m`` (``history``) is estimated from every ``HISTORY_STRIDE``-th
#: point of each set in space order (``_TouchHistory._mean_nn``).
HISTORY_STRIDE = 10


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


def paper_error(model, ground_truth: np.ndarray) -> float:
    """The paper's error of ``model`` (metres), as the original code computed it: its lattice
    reconstruction of f = 0 in the normalised frame against the dense ground truth
    (:func:`gpatlas.eval.metrics.paper_rmse`)."""
    # The lattice is in the normalised frame, where the GP lives: its mean directly (the
    # thin-plate fast path; model.value would go through metres and back).
    lattice = paper_reconstruction(mean_function(model.gp_))
    return paper_rmse(model.frame_.to_metres(lattice), ground_truth)


def evaluate_model(model, ground_truth: np.ndarray, rng: np.random.Generator,
                   surface_params: SurfaceParams | None = None, mesh=None, *,
                   tolerance_m: float = DEFAULT_TOLERANCE_M, calibration: bool = True,
                   paper: bool = True) -> dict:
    """Metrics of a shape model against ground-truth surface points (metres).

    Returns a dict with ``max_variance`` (on the reconstructed surface), ``paper_rmse_m``
    (:func:`paper_error`, with ``paper``: its lattice costs seconds, so the per-touch history
    skips it), the mesh-sample metrics of ``surface_metrics`` (``mean_nn_m``,
    ``within_tolerance`` at ``tolerance_m``, …) and, with ``calibration``, ``ci95_coverage``
    and ``z_rms`` (the variance at every ground-truth point, also skipped per touch);
    ``mesh`` may pass an already extracted surface.
    """
    if mesh is None:
        mesh = extract_surface(model, surface_params)
    recon = reconstruction_points(mesh, N_RECONSTRUCTION, rng)
    metrics = surface_metrics(recon, ground_truth, tolerance=tolerance_m).to_dict()
    if paper:
        metrics["paper_rmse_m"] = paper_error(model, ground_truth)
    if calibration:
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


@dataclass(frozen=True)
class _RunSeeds:
    """Independent seeds of a run's random parts (spawned from its seed, in this order)."""

    camera: np.random.SeedSequence
    explorer: np.random.SeedSequence
    probe: np.random.SeedSequence
    metric: np.random.SeedSequence
    scene: np.random.SeedSequence

    @classmethod
    def of(cls, seed: int) -> _RunSeeds:
        return cls(*np.random.SeedSequence(seed).spawn(5))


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
        Run folder (``gpatlas.folders.run``): the session log ``session.sqlite``, written as
        the run goes (``gpatlas.explore.session``), then ``result.json``, ``surface.ply``,
        ``initial_cloud.ply``, ``touches.json``, ``ground_truth.ply``, ``frames.npz``,
        ``plan.json``. A fresh run replaces an old session log there.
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
    if resume and out_dir is None:
        raise ValueError("resume=True needs the run folder out_dir")
    seeds = _RunSeeds.of(spec.seed)
    scene = _in_hand_scene(mesh, seeds.scene) if spec.scene == "in-hand" else None
    strategy = make_strategy(spec.strategy, spec.preset.atlas)
    if resume:
        explorer = _resumed_explorer(spec, strategy, Path(out_dir), initial_cloud)
        initial_cloud = explorer.session_.initial_cloud()
    else:
        viewpoint = None  # known for the simulated camera's view, not for a given cloud
        if initial_cloud is None:
            initial_cloud, viewpoint = _initial_view(spec, mesh, scene, seeds.camera)
        log_path = None if out_dir is None else Path(out_dir) / SESSION_FILE
        explorer = _started_explorer(spec, strategy, initial_cloud, log_path, seeds.explorer,
                                     run_info, viewpoint)
    try:
        data, files = _explore(spec, mesh, explorer, seeds, scene=scene, resume=resume,
                               n_initial_points=len(initial_cloud), ground_truth=ground_truth,
                               progress=progress)
        # the frame of a real initial cloud (a ROS message's frame_id), kept across a resume
        frame_id = (logged_run(out_dir) if resume else (run_info or {})).get("frame_id")
        if frame_id is not None:
            data["frame_id"] = frame_id
        if out_dir is not None:
            run_folder.write_run(out_dir, result=data, initial_cloud=initial_cloud,
                                 ground_truth=mesh, plan=_last_plan(explorer), **files)
        return data
    finally:
        explorer.close()


def _resumed_explorer(spec: RunSpec, strategy, out_dir: Path, initial_cloud) -> Explorer:
    """The explorer rebuilt from the session log in ``out_dir`` (refused if the log was
    written for another spec, preset or initial cloud)."""
    log_path = out_dir / SESSION_FILE
    logged = logged_run(out_dir)
    expected = _run_meta(spec, None)
    refuse_resume(log_path, differences(
        {"spec": logged.get("spec"), "preset": logged.get("preset")},
        {"spec": expected["spec"], "preset": expected["preset"]}))
    preset = spec.preset
    explorer = Explorer.from_log(log_path, strategy, preset.gp, preset.stop, preset.explorer)
    logged_cloud = explorer.session_.initial_cloud()
    if initial_cloud is not None and not np.array_equal(
            np.asarray(initial_cloud, dtype=float), logged_cloud):
        explorer.close()
        raise ValueError(f"{log_path}: the initial cloud differs from the logged one")
    return explorer


def _initial_view(spec: RunSpec, mesh, scene, seed) -> tuple[np.ndarray, np.ndarray | None]:
    """The simulated initial partial view and the camera's position (None for the held
    object segmented from the in-hand scene)."""
    rng = np.random.default_rng(seed)
    if scene is not None:
        return _segmented_view(scene, rng), None
    camera = DepthCamera(spec.preset.camera)
    eye, target = camera.default_viewpoint(mesh, rng)  # what capture() would draw
    return camera.capture(mesh, rng, eye=eye, target=target), eye


def _started_explorer(spec: RunSpec, strategy, initial_cloud, log_path: Path | None, seed,
                      run_info: dict | None, viewpoint=None) -> Explorer:
    """A new explorer on ``initial_cloud``, logging to ``log_path`` (an old log is removed)."""
    if log_path is not None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        remove_session(log_path)  # refused while another process writes it
    preset = spec.preset
    return Explorer(strategy, preset.gp, preset.stop, preset.explorer,
                    np.random.default_rng(seed)).start(
        initial_cloud, log=log_path, log_meta={"run": _run_meta(spec, run_info)},
        viewpoint=viewpoint)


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
    from gpatlas.sim.obstruction import reachable_mask

    points, faces = trimesh.sample.sample_surface(mesh, N_GROUND_TRUTH,
                                                  seed=int(rng.integers(2**31)))
    tip = probe.params.tip_radius if isinstance(probe, SphereProbe | MujocoProbe) else 0.0
    ok = reachable_mask(points, scene.gripper_boxes, scene.table_z, -mesh.face_normals[faces],
                        probe.params.approach_distance, tip_radius=tip)
    recon = reconstruction_points(recon_mesh, N_RECONSTRUCTION, rng)
    error = float(np.mean(distances(points[ok], recon)[0])) if ok.any() and len(recon) \
        else float("nan")
    return {"reachable_fraction": float(np.mean(ok)), "reachable_error_m": error}, points[~ok]


def _simulated_probe(spec: RunSpec, mesh, seed, scene, touch_index):
    """The run's probe (per-touch noise; blocked by the gripper and table in a scene) and the
    bare probe inside it (whose parameters the reachability metrics use)."""
    base_probe = PROBES[spec.probe](mesh, spec.preset.probe, rng=np.random.default_rng(seed))
    probe = _PerTouchNoise(base_probe, seed, touch_index)
    if scene is not None:
        from gpatlas.sim.obstructed import ObstructedProbe

        probe = ObstructedProbe(
            probe, scene.gripper_boxes, scene.table_z,
            approach_distance=base_probe.params.approach_distance,
            travel=base_probe.params.travel,
            tip_radius=base_probe.params.tip_radius if spec.probe in _TIPPED else 0.0)
    return probe, base_probe


def _spread_subsample(points: np.ndarray) -> np.ndarray:
    """Every ``HISTORY_STRIDE``-th of ``points`` along a Morton curve (evenly spread over the
    surface they sample), in that order (neighbouring queries search the same tree nodes)."""
    return points[spatial_order(points)[::HISTORY_STRIDE]]


class _TouchHistory:
    """The per-touch part of a run: ``result.json``'s ``history`` entries and the surfaces
    for ``frames.npz``, on the ``preset.history_resolution`` grid (none if it is 0).

    Called back by the explorer after each touch (replayed or new).
    """

    def __init__(self, preset: Preset, ground_truth: np.ndarray, rng: np.random.Generator,
                 progress=None):
        self.params = SurfaceParams(resolution=preset.history_resolution) \
            if preset.history_resolution else None
        self.ground_truth = ground_truth
        self.rng = rng
        self.progress = progress
        self.entries: list[dict] = []
        self.frames: list[SurfaceSnapshot] = []
        self._tree = self._queries = None
        if self.params is not None:
            # Once per run: the ground truth's tree, and its points the estimate queries.
            self._tree = cKDTree(ground_truth, leafsize=LEAF_SIZE)
            self._queries = _spread_subsample(ground_truth)

    def _mean_nn(self, surface) -> float:
        """The per-touch estimate of ``mean_nn_m``: the final metric's definition (the
        symmetric mean of the nearest-neighbour distances between ``N_RECONSTRUCTION``
        surface samples, drawn as ``evaluate_model`` draws them, and the ground truth), each
        direction's mean taken over every ``HISTORY_STRIDE``-th of its query points in space
        order (:func:`_spread_subsample`) against all the points of the other set. The
        distance to a surface varies smoothly over it, so an evenly spread tenth gives the
        mean to within 0.12 mm (0.05 mm rms) on the default jug run, at a tenth of the
        queries (docs/BENCHMARKS.md, issue #14 part 1)."""
        recon = reconstruction_points(surface, N_RECONSTRUCTION, self.rng)
        if len(recon) == 0:
            return float("inf")
        d_rg = self._tree.query(_spread_subsample(recon))[0]
        d_gr = cKDTree(recon, leafsize=LEAF_SIZE).query(self._queries)[0]
        return float(0.5 * (np.mean(d_rg) + np.mean(d_gr)))

    def start(self, model, rng: np.random.Generator) -> dict:
        """Frame 0, the initial metrics (``initial_*`` fields, exact) and the stride of the
        per-touch ``mean_nn_m`` estimate (``history_mean_nn_stride``); {} without a
        history."""
        if self.params is None:
            return {}
        surface0 = extract_surface(model, self.params)
        self.frames.append(SurfaceSnapshot.from_mesh(0, surface0))
        m0 = evaluate_model(model, self.ground_truth, rng, mesh=surface0, calibration=False)
        return {"initial_paper_rmse_m": m0["paper_rmse_m"], "initial_mean_nn_m": m0["mean_nn_m"],
                "initial_max_variance": m0["max_variance"],
                "history_mean_nn_stride": HISTORY_STRIDE}

    def __call__(self, explorer, record) -> None:
        entry = {"touch": record.index + 1, "contacts": record.observation.n_contacts,
                 "plan_status": record.plan_status}
        if self.params is not None and explorer.fitted:
            surface = extract_surface(explorer.model_, self.params)
            frame = SurfaceSnapshot.from_mesh(record.index + 1, surface)
            entry.update(max_variance=frame.max_variance, mean_nn_m=self._mean_nn(surface))
            self.frames.append(frame)
        self.entries.append(jsonable(entry))
        if self.progress is not None:
            self.progress(record, entry)


def _explore(spec: RunSpec, mesh, explorer, seeds: _RunSeeds, *, scene, resume: bool,
             n_initial_points: int, ground_truth, progress) -> tuple[dict, dict]:
    """Replay (when resuming) and run the exploration, then measure it.

    Returns the result (``result.json``, JSON-able) and the run-folder files that come from
    the exploration (keyword arguments of ``gpatlas.folders.run.write_run``).
    """
    metric_rng = np.random.default_rng(seeds.metric)
    gt = ground_truth if ground_truth is not None else sample_surface(mesh, N_GROUND_TRUTH,
                                                                      metric_rng)
    probe, base_probe = _simulated_probe(spec, mesh, seeds.probe, scene,
                                         lambda: len(explorer.records_))
    history = _TouchHistory(spec.preset, gt, metric_rng, progress)
    # A generator of its own, so that the run's other metrics do not depend on it.
    initial = history.start(explorer.model_, np.random.default_rng(seeds.metric))
    t0 = time.perf_counter()
    if resume:
        if spec.probe == "mujoco-free":  # the replay does not move the object again
            raise ValueError("a run with probe 'mujoco-free' cannot be resumed: the object's "
                             "motion is not in the session log")
        explorer.replay(callback=history)
    result = explorer.run(probe, callback=history)
    wall = time.perf_counter() - t0
    mesh_out = extract_surface(explorer.model_, spec.preset.surface)
    # within_tolerance at the goal's tolerance (3 mm when the goal is a variance target)
    tolerance = spec.preset.stop.tolerance_m or DEFAULT_TOLERANCE_M
    metrics = evaluate_model(explorer.model_, gt, metric_rng, mesh=mesh_out,
                             tolerance_m=tolerance)
    # How far the 95 % band reaches from the predicted surface: a tolerance goal stops when
    # this is at most τ (the model's own statement, no ground truth).
    metrics["band_max_m"] = band_check(explorer.model_).max_distance_m
    files = {"surface": mesh_out, "frames": history.frames,
             "touches": [r.to_dict() for r in result.records]}
    if scene is not None:
        extra, files["unreachable"] = _reachable_metrics(scene, mesh, base_probe, mesh_out,
                                                         metric_rng)
        metrics.update(extra)
        files["scene"] = {"boxes": [b.to_dict() for b in scene.gripper_boxes],
                          "table_z": scene.table_z}
    data = _result_fields(spec, result, metrics, wall_time_s=wall,
                          n_initial_points=n_initial_points, run_params=explorer.params_dict())
    data.update(initial, history=history.entries)
    if scene is not None:
        data.update(scene=spec.scene, reachable_fraction=metrics["reachable_fraction"],
                    reachable_error_m=metrics["reachable_error_m"])
    if isinstance(base_probe, MujocoProbe):  # its physics is not part of the preset
        data["probe_physics"] = base_probe.physics.to_dict()
    if isinstance(base_probe, FreeObjectMujocoProbe):
        # how far touches moved the object (the metrics compare with its start pose)
        data.update(object_moved_m=base_probe.displacement(), object_poses=base_probe.poses_)
    return jsonable(data), files


def _result_fields(spec: RunSpec, result, metrics: dict, *, wall_time_s: float,
                   n_initial_points: int, run_params: dict) -> dict:
    """The fields of result.json up to ``params`` (the history and scene fields follow)."""
    preset = spec.preset
    return {
        "object": spec.object_name, "strategy": spec.strategy, "preset": preset.name,
        "probe": spec.probe, "seed": spec.seed, "touches": result.touches,
        "contacts": result.contacts, "converged": result.converged,
        "stop_reason": result.stop_reason, "max_variance": metrics["max_variance"],
        "paper_rmse_m": metrics["paper_rmse_m"], "mean_nn_m": metrics["mean_nn_m"],
        "within_tolerance": metrics["within_tolerance"], "tolerance_m": metrics["tolerance_m"],
        "band_max_m": metrics["band_max_m"],
        "rmse_m": metrics["rmse_m"],
        "chamfer_m": metrics["chamfer_m"], "chamfer_l2_m2": metrics["chamfer_l2_m2"],
        "hausdorff_m": metrics["hausdorff_m"], "fscore_1mm": metrics["fscore_1mm"],
        "fscore_5mm": metrics["fscore_5mm"], "ci95_coverage": metrics["ci95_coverage"],
        "z_rms": metrics["z_rms"], "touch_z_rms": result.touch_z_rms,
        "verification_touches": result.verification_touches,
        "verification_failures": result.verification_failures,
        "time_plan_s": result.time_plan_s, "time_update_s": result.time_update_s,
        "wall_time_s": wall_time_s, "n_points": result.n_points,
        "n_initial_points": n_initial_points,
        "params": {**preset.to_dict(), "run": run_params},
    }


def _last_plan(explorer) -> dict | None:
    """The last atlas (``plan.json``): the last proposal's, or the log's when a resumed run
    proposed nothing more; None for strategies without an atlas."""
    last = explorer.last_proposal_
    if last is not None:
        return None if last.plan is None else last.plan.to_dict()
    if explorer.session_ is not None:
        return explorer.session_.last_plan()
    return None
