"""Benchmark campaigns: objects × strategies × seeds, locally or on a Dask cluster.

A campaign is a list of independent runs (:func:`plan_runs`); each run is one
:func:`gpatlas.eval.run.run_simulated` call executed by :func:`run_task`, a top-level,
picklable function that loads its mesh in the worker and writes ``out/runs/<run id>/``.
:func:`run_campaign` skips the runs whose ``result.json`` already exists (an interrupted
campaign restarted resumes), executes the rest in-process, in a local process pool or on a
Dask ``distributed`` cluster, and writes

- ``campaign.json``: the campaign (objects, strategies, seeds, every preset parameter);
- ``results.csv``: one row per run, the scalar fields of ``result.json`` as columns, sorted by
  run id, floats written with ``repr`` (bit-for-bit comparable between campaigns);
- ``summary.md``: the paper-style table (per object: touches and ``paper_rmse_m`` per
  strategy, mean ± sd over seeds, a mean row), details, and the command that made it.

A run that raises is a row with ``status = "error"`` and the message (and
``runs/<id>/error.txt`` with the traceback), never fatal; it is redone on restart.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from gpatlas._files import jsonable
from gpatlas.eval.metrics import warn_if_view_off_mesh
from gpatlas.eval.options import stop_with
from gpatlas.eval.run import PROBES, RunSpec, logged_run, run_simulated
from gpatlas.explore.session import differences, refuse_resume
from gpatlas.explore.strategies import STRATEGIES, make_strategy
from gpatlas.folders import campaign as campaign_folder
from gpatlas.folders import run as run_folder
from gpatlas.folders.campaign import result_row, run_id, write_results_csv
from gpatlas.perception.clean import CleanParams
from gpatlas.perception.io import UNIT_SCALE, read_cloud
from gpatlas.perception.sensor import read_sensor_cloud
from gpatlas.presets import Preset, get_preset

__all__ = [
    "PAIR_EXTENSIONS",
    "CampaignObject",
    "CampaignSpec",
    "RunTask",
    "builtin_campaign_objects",
    "choose_campaign_objects",
    "discover_objects",
    "plan_runs",
    "run_campaign",
    "run_task",
    "summary_markdown",
]

#: Extensions of the initial / ground-truth clouds paired with a mesh by name (``--mesh-dir``).
PAIR_EXTENSIONS = (".pcd", ".ply", ".xyz")
_MESH_DIR_EXTENSIONS = (".stl", ".ply", ".obj")

# ----------------------------------------------------------------------------- the campaign


@dataclass(frozen=True)
class CampaignObject:
    """One object of a campaign.

    Parameters
    ----------
    name : str
        Object name in run ids, tables and ``result.json``; no path separators.
    mesh : str
        A built-in object name (see :func:`gpatlas.sim.objects.builtin_objects`) or a mesh
        file (STL, PLY, OBJ); paths are made absolute (workers may run elsewhere).
    units : {"m", "mm"}
        Units of the mesh file and of the two clouds.
    initial_cloud : str or None
        Initial partial cloud (instead of the simulated depth camera's view).
    ground_truth : str or None
        Ground-truth cloud for the metrics (instead of samples of the mesh surface).
    flying_jump_m : float
        > 0: the initial cloud's flying pixels are rejected too
        (``CleanParams.flying_jump_m``, metres); 0: off.
    camera_at_m : (3,) float or None
        The camera's position in the initial cloud's frame, metres, for the flying-pixel rule;
        None: the file's own (a PCD's VIEWPOINT).
    """

    name: str
    mesh: str
    units: str = "m"
    initial_cloud: str | None = None
    ground_truth: str | None = None
    flying_jump_m: float = 0.0
    camera_at_m: tuple[float, float, float] | None = None

    def __post_init__(self):
        from gpatlas.sim.objects import builtin_objects

        if not isinstance(self.name, str) or not self.name.strip() or self.name in (".", "..") \
                or any(c in self.name for c in "/\\"):
            raise ValueError(f"object name must be a non-empty file-name-safe string, "
                             f"got {self.name!r}")
        if self.units not in UNIT_SCALE:
            raise ValueError(f"units of object {self.name!r} must be m or mm, "
                             f"got {self.units!r}")
        mesh = str(self.mesh)
        if mesh not in builtin_objects():
            if not Path(mesh).is_file():
                raise ValueError(f"object {self.name!r}: {mesh!r} is neither a built-in object "
                                 f"({', '.join(builtin_objects())}) nor an existing mesh file")
            mesh = str(Path(mesh).resolve())
        object.__setattr__(self, "mesh", mesh)
        for key in ("initial_cloud", "ground_truth"):
            value = getattr(self, key)
            if value is None:
                continue
            if not Path(value).is_file():
                raise ValueError(f"object {self.name!r}: {key} file {str(value)!r} not found")
            object.__setattr__(self, key, str(Path(value).resolve()))
        self._check_flying_pixel_rule()

    def _check_flying_pixel_rule(self) -> None:
        jump = self.flying_jump_m
        if isinstance(jump, bool) or not isinstance(jump, int | float) \
                or not np.isfinite(jump) or jump < 0:
            raise ValueError(f"object {self.name!r}: flying_jump_m must be a finite length "
                             f">= 0 (metres), got {jump!r}")
        if jump > 0 and self.initial_cloud is None:
            raise ValueError(f"object {self.name!r}: the flying-pixel rule cleans an initial "
                             "cloud, and this object has none")
        if self.camera_at_m is None:
            return
        if jump == 0:
            raise ValueError(f"object {self.name!r}: camera_at_m is for the flying-pixel "
                             "rule (flying_jump_m > 0)")
        eye = np.asarray(self.camera_at_m, dtype=float)
        if eye.shape != (3,) or not np.all(np.isfinite(eye)):
            raise ValueError(f"object {self.name!r}: camera_at_m must be 3 finite "
                             f"coordinates, got {self.camera_at_m!r}")
        object.__setattr__(self, "camera_at_m", tuple(float(v) for v in eye))

    def flying_pixel_rule(self) -> dict | None:
        """The rule the initial cloud is cleaned with, as the session log records it (None:
        off)."""
        if self.flying_jump_m == 0:
            return None
        return {"flying_jump_m": float(self.flying_jump_m),
                "camera_at_m": None if self.camera_at_m is None else list(self.camera_at_m)}


def builtin_campaign_objects(names: Sequence[str] | None = None) -> list[CampaignObject]:
    """Campaign objects for built-in objects (all of them by default), in metres."""
    from gpatlas.sim.objects import builtin_objects

    names = builtin_objects() if names is None else names
    return [CampaignObject(n, n) for n in names]


def _pair(directory: Path | None, stem: str, exclude: Path) -> str | None:
    if directory is None:
        return None
    found = [p for p in sorted(directory.iterdir())
             if p.is_file() and p.stem == stem and p.suffix.lower() in PAIR_EXTENSIONS
             and p.resolve() != exclude]
    if len(found) > 1:
        raise ValueError(f"{directory}: several clouds named {stem!r} "
                         f"({', '.join(p.name for p in found)}); keep one")
    return str(found[0].resolve()) if found else None


def discover_objects(mesh_dir, initial_dir=None, gt_dir=None, units: str = "m",
                     flying_jump_m: float = 0.0,
                     camera_at_m=None) -> list[CampaignObject]:
    """Every ``NAME.stl|ply|obj`` in ``mesh_dir`` as a campaign object, sorted by name.

    ``NAME.pcd|ply|xyz`` in ``initial_dir`` (initial cloud) and in ``gt_dir`` (ground-truth
    cloud) pair with the mesh of the same name when present; all in ``units``.

    Parameters
    ----------
    mesh_dir : path-like
    initial_dir, gt_dir : path-like, optional
    units : {"m", "mm"}
    flying_jump_m : float
        > 0: the flying-pixel rule cleans every initial cloud (:class:`CampaignObject`).
    camera_at_m : (3,) float, optional
        One camera position (metres, the clouds' frame) for every initial cloud; default each
        file's own (a PCD's VIEWPOINT).

    Returns
    -------
    list of CampaignObject
    """
    dirs = {}
    for option, value in (("--mesh-dir", mesh_dir), ("--initial-dir", initial_dir),
                          ("--gt-dir", gt_dir)):
        if value is None:
            dirs[option] = None
            continue
        path = Path(value)
        if not path.is_dir():
            raise ValueError(f"{option} {str(value)!r} is not a directory")
        dirs[option] = path
    meshes = [p for p in sorted(dirs["--mesh-dir"].iterdir())
              if p.is_file() and p.suffix.lower() in _MESH_DIR_EXTENSIONS]
    if not meshes:
        raise ValueError(f"--mesh-dir {str(mesh_dir)!r} holds no mesh files "
                         f"({', '.join(_MESH_DIR_EXTENSIONS)})")
    stems = [p.stem for p in meshes]
    duplicated = sorted({s for s in stems if stems.count(s) > 1})
    if duplicated:
        raise ValueError(f"--mesh-dir {str(mesh_dir)!r}: several meshes named "
                         f"{duplicated[0]!r}; keep one")
    if flying_jump_m and dirs["--initial-dir"] is None:
        raise ValueError("--flying-jump cleans the --initial-dir views: give --initial-dir")
    objects = []
    for p in meshes:
        initial = _pair(dirs["--initial-dir"], p.stem, p.resolve())
        rule = (flying_jump_m, camera_at_m) if initial is not None else (0.0, None)
        objects.append(CampaignObject(p.stem, str(p), units, initial,
                                      _pair(dirs["--gt-dir"], p.stem, p.resolve()), *rule))
    for option, key in (("--initial-dir", "initial_cloud"), ("--gt-dir", "ground_truth")):
        if dirs[option] is not None and all(getattr(o, key) is None for o in objects):
            warnings.warn(f"{option} {str(dirs[option])!r}: no cloud pairs with any mesh by "
                          f"name (expected NAME{'|'.join(PAIR_EXTENSIONS)})", UserWarning,
                          stacklevel=2)
    return objects


def choose_campaign_objects(names: Sequence[str] | None = None, mesh_dir=None, initial_dir=None,
                            gt_dir=None, units: str = "m", flying_jump_m: float = 0.0,
                            camera_at_m=None) -> list[CampaignObject]:
    """The objects of a campaign: built-in ones (``names``, default all of them) or every
    mesh in ``mesh_dir`` with its paired clouds (:func:`discover_objects`), not both.

    ``initial_dir``, ``gt_dir``, ``units`` other than "m" and the flying-pixel rule apply to
    ``mesh_dir`` only (the messages name the ``gpatlas benchmark`` options).
    """
    if names is not None and mesh_dir is not None:
        raise ValueError("give either --objects or --mesh-dir, not both")
    if mesh_dir is not None:
        return discover_objects(mesh_dir, initial_dir, gt_dir, units, flying_jump_m,
                                camera_at_m)
    for option, value in (("--initial-dir", initial_dir), ("--gt-dir", gt_dir),
                          ("--flying-jump", flying_jump_m or None)):
        if value is not None:
            raise ValueError(f"{option} needs --mesh-dir")
    if units != "m":
        raise ValueError("--units applies to --mesh-dir meshes (built-in objects are in m)")
    return builtin_campaign_objects(names)


@dataclass(frozen=True)
class CampaignSpec:
    """Objects × strategies × seeds with one preset.

    Parameters
    ----------
    objects : sequence of CampaignObject or of tuples (name, mesh, units, initial, gt)
        Unique names.
    strategies : sequence of str
        Names from :data:`gpatlas.explore.strategies.STRATEGIES`.
    seeds : sequence of int
        Distinct integers >= 0.
    preset : str or Preset
        ``"paper"``, ``"default"``, or a :class:`~gpatlas.presets.Preset` (its ``name`` goes
        into the run ids).
    variance_target : float or None
        Makes V_max the goal, overriding the preset's (``StopCriteria.variance_target``, which
        validates it).
    tolerance : str or float or None
        Makes a tolerance the goal (``"3mm"``; a number is metres).
    max_touches : int or None
        Overrides the preset's touch budget (``StopCriteria.max_touches``).
    probe : {"ray", "sphere", "mujoco", "mujoco-free"}
    """

    objects: tuple[CampaignObject, ...]
    strategies: tuple[str, ...] = tuple(STRATEGIES)
    seeds: tuple[int, ...] = (0, 1, 2)
    preset: str | Preset = "default"
    variance_target: float | None = None
    max_touches: int | None = None
    probe: str = "ray"
    tolerance: str | float | None = None
    _resolved: Preset = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        objects = tuple(o if isinstance(o, CampaignObject) else CampaignObject(*o)
                        for o in self.objects)
        if not objects:
            raise ValueError("a campaign needs at least one object")
        names = [o.name for o in objects]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise ValueError(f"object name {duplicated[0]!r} appears twice in the campaign")
        strategies = tuple(self.strategies)
        if not strategies:
            raise ValueError("a campaign needs at least one strategy")
        for s in strategies:
            make_strategy(s)
        if len(set(strategies)) != len(strategies):
            raise ValueError(f"strategies must be distinct, got {list(strategies)}")
        seeds = tuple(self.seeds)
        if not seeds:
            raise ValueError("a campaign needs at least one seed")
        for s in seeds:
            if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
                raise ValueError(f"seeds must be integers >= 0, got {s!r}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be distinct, got {list(seeds)}")
        if self.probe not in PROBES:
            raise ValueError(f"unknown probe {self.probe!r}; choose one of {', '.join(PROBES)}")
        preset = self.preset if isinstance(self.preset, Preset) else get_preset(self.preset)
        stop = stop_with(preset.stop, self.variance_target, tolerance=self.tolerance)
        if self.max_touches is not None:
            if isinstance(self.max_touches, bool) or int(self.max_touches) != self.max_touches \
                    or self.max_touches < 0:
                raise ValueError(f"max_touches must be an integer >= 0, "
                                 f"got {self.max_touches!r}")
            stop = replace(stop, max_touches=int(self.max_touches))
        object.__setattr__(self, "objects", objects)
        object.__setattr__(self, "strategies", strategies)
        object.__setattr__(self, "seeds", tuple(int(s) for s in seeds))
        object.__setattr__(self, "_resolved", preset.with_(stop=stop))

    @property
    def resolved_preset(self) -> Preset:
        """The preset with the ``variance_target`` / ``max_touches`` overrides applied."""
        return self._resolved

    def to_dict(self) -> dict:
        """JSON-able description (``campaign.json``), with every preset parameter."""
        return jsonable({
            "objects": [asdict(o) for o in self.objects],
            "strategies": list(self.strategies), "seeds": list(self.seeds),
            "preset": self._resolved.name, "variance_target": self.variance_target,
            "tolerance": self.tolerance,
            "max_touches": self.max_touches, "probe": self.probe,
            "preset_params": self._resolved.to_dict(),
        })


@dataclass(frozen=True)
class RunTask:
    """One run of a campaign (picklable: sent to worker processes)."""

    run_id: str
    object: CampaignObject
    strategy: str
    seed: int
    preset: Preset
    probe: str = "ray"


def plan_runs(spec: CampaignSpec) -> list[RunTask]:
    """Every run of ``spec``, sorted by run id ``<object>__<strategy>__<preset>__s<seed>``."""
    preset = spec.resolved_preset
    tasks = [RunTask(run_id(o.name, s, preset.name, seed), o, s, seed, preset, spec.probe)
             for o in spec.objects for s in spec.strategies for seed in spec.seeds]
    return sorted(tasks, key=lambda t: t.run_id)


# ----------------------------------------------------------------------------- one run


def _error_row(task: RunTask, err: BaseException) -> dict:
    message = " ".join(f"{type(err).__name__}: {err}".split())
    return {"run_id": task.run_id, "status": "error", "error": message,
            "object": task.object.name, "strategy": task.strategy,
            "preset": task.preset.name, "probe": task.probe, "seed": task.seed}


def _read_object_clouds(obj: CampaignObject) -> tuple[np.ndarray | None, np.ndarray | None,
                                                      dict]:
    """An object's initial view and ground-truth cloud in metres (None where it has none).

    The view is cleaned as ``gpatlas explore --cloud`` cleans it
    (:func:`gpatlas.perception.sensor.read_sensor_cloud`: invalid pixels, duplicates and
    outliers dropped, with the object's flying-pixel rule flying pixels too, a warning saying
    what was); the ground truth loses only its NaN/inf points (a warning says how many). The
    dict is the run's ``run_info``: the view's ``initial_cloud_cleaning`` report, as ``gpatlas
    explore`` logs it, and the ``flying_pixel_rule`` when it is on.

    Raises
    ------
    ValueError
        One line naming the file: unreadable, or too few points left after cleaning.
    """
    initial, run_info = None, {}
    if obj.initial_cloud is not None:
        params = CleanParams(flying_jump_m=obj.flying_jump_m) if obj.flying_jump_m else None
        sensor = read_sensor_cloud(obj.initial_cloud, obj.units, params,
                                   viewpoint=obj.camera_at_m, warn=True)
        initial, run_info = sensor.points, {"initial_cloud_cleaning": sensor.cleaning.to_dict()}
        if params is not None:
            run_info["flying_pixel_rule"] = obj.flying_pixel_rule()
    gt = None if obj.ground_truth is None \
        else read_cloud(obj.ground_truth, drop_invalid=True) * UNIT_SCALE[obj.units]
    return initial, gt, run_info


def _check_object_clouds(objects: Sequence[CampaignObject]) -> None:
    """Read every object's clouds once (:func:`_read_object_clouds`), so that a bad file stops
    the campaign before any run and each warning is said once, not once per run; a view far
    from its mesh is warned about (:func:`gpatlas.eval.metrics.warn_if_view_off_mesh`)."""
    from gpatlas.sim.objects import load_object

    for obj in objects:
        initial, _, _ = _read_object_clouds(obj)
        if initial is None:
            continue
        try:
            with warnings.catch_warnings():  # the mesh's own warnings come with its runs
                warnings.simplefilter("ignore", UserWarning)
                mesh = load_object(obj.mesh, units=obj.units)
        except Exception:  # each run then fails with the error, as before
            continue
        warn_if_view_off_mesh(initial, mesh, f"object {obj.name!r}")


def _mesh_arrays(obj: CampaignObject) -> tuple | None:
    """The object's mesh as (vertices, faces, metadata), to send to pool workers (None if
    it cannot be loaded: the worker then fails the run with the error, as before)."""
    from gpatlas.sim.objects import load_object

    try:
        mesh = load_object(obj.mesh, units=obj.units)
    except Exception:  # the run reports it
        return None
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), dict(mesh.metadata)


def _mesh_from_arrays(arrays: tuple):
    import trimesh

    vertices, faces, metadata = arrays
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    mesh.metadata.update(metadata)
    return mesh


def run_task(task: RunTask, out_root, blas_threads: int | None = None,
             mesh: tuple | None = None) -> dict:
    """Execute one run into ``out_root/runs/<run id>/`` and return its ``results.csv`` row.

    A top-level function (picklable by reference) so that process pools and Dask workers can
    call it; the mesh (unless given) and the clouds are read here, in the worker. A leftover
    run folder without ``result.json`` is cleared first. Exceptions become a row with
    ``status = "error"`` (and ``error.txt`` in the run folder).

    Parameters
    ----------
    task : RunTask
    out_root : path-like
        Campaign folder (must be visible to the worker).
    blas_threads : int, optional
        Limit BLAS/OpenMP threads in this call (``threadpoolctl``); 1 when several runs share
        the cores.
    mesh : (vertices, faces, metadata), optional
        The object's mesh, already loaded (the local pool loads each object once, in the
        parent, instead of once per worker process).
    """
    from gpatlas.sim.objects import load_object

    run_dir = campaign_folder.run_dir(out_root, task.run_id)
    if blas_threads is None:
        limit = contextlib.nullcontext()
    else:
        from threadpoolctl import threadpool_limits

        limit = threadpool_limits(limits=int(blas_threads))
    try:
        with limit:
            if run_dir.exists():
                shutil.rmtree(run_dir)
            obj = task.object
            mesh = _mesh_from_arrays(mesh) if mesh is not None \
                else load_object(obj.mesh, units=obj.units)
            with warnings.catch_warnings():  # said once, by _check_object_clouds
                warnings.simplefilter("ignore", UserWarning)
                initial, gt, run_info = _read_object_clouds(obj)
            spec = RunSpec(obj.name, task.strategy, task.preset, task.seed, task.probe)
            result = run_simulated(spec, mesh, run_dir, initial_cloud=initial,
                                   ground_truth=gt, run_info=run_info)
        return result_row(task.run_id, result)
    except Exception as err:  # a failed run is a row, not the end of the campaign
        with contextlib.suppress(OSError):
            run_dir.mkdir(parents=True, exist_ok=True)
            run_folder.write_error(run_dir, traceback.format_exc())
        return _error_row(task, err)


def _finished_row(task: RunTask, out_root: Path, expected_params: dict) -> dict | None:
    """The row of a finished run (its result.json), None if the run has to be done; a run
    made with other parameters is refused."""
    folder = campaign_folder.run_dir(out_root, task.run_id)
    if not run_folder.has_result(folder):
        return None
    try:
        result = run_folder.read_result(folder)
    except ValueError as err:
        warnings.warn(f"{err}: the run is redone", UserWarning, stacklevel=3)
        return None
    params = {k: v for k, v in result.get("params", {}).items() if k != "run"}
    done = {"params": params, "probe": result.get("probe")}
    asked = {"params": expected_params, "probe": task.probe}
    if task.object.initial_cloud is not None:  # the view's cleaning
        done["flying_pixel_rule"] = logged_run(folder).get("flying_pixel_rule")
        asked["flying_pixel_rule"] = task.object.flying_pixel_rule()
    refuse_resume(folder / run_folder.RESULT, differences(done, asked),
                  advice="Use another --out folder or delete that run")
    return result_row(task.run_id, result)


# ----------------------------------------------------------------------------- executors


def _run_pool(tasks, out_root: Path, workers: int, threads, on_row) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn, not fork: the parent may hold threads (progress bar, BLAS pools). The workers
    # live for the whole campaign (each pays its imports once); each mesh is built once,
    # here, while the first workers start, and sent with its runs, instead of once in every
    # worker that draws one of its runs.
    context = multiprocessing.get_context("spawn")
    meshes = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {}
        for t in tasks:
            if t.object.name not in meshes:
                meshes[t.object.name] = _mesh_arrays(t.object)
            futures[pool.submit(run_task, t, str(out_root), threads,
                                meshes[t.object.name])] = t
        try:
            for future in as_completed(futures):
                try:
                    row = future.result()
                except Exception as err:  # a crashed worker process
                    row = _error_row(futures[future], err)
                on_row(row)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _dask_client(scheduler):
    """(client, close it afterwards?) for an address, a Client or a cluster."""
    try:
        import distributed
    except ImportError:
        raise ValueError("--dask-scheduler needs dask.distributed: install gpatlas[cluster]") \
            from None
    if isinstance(scheduler, distributed.Client):
        return scheduler, False
    if isinstance(scheduler, str | os.PathLike):  # checked to be a Dask scheduler first
        from gpatlas.eval.cluster import connect

        return connect(str(scheduler)), True
    if hasattr(scheduler, "scheduler_address"):  # a cluster object (LocalCluster, ...)
        return distributed.Client(scheduler), True
    raise ValueError(f"dask_scheduler must be an address, a distributed.Client or a cluster, "
                     f"got {type(scheduler).__name__}")


def _run_dask(tasks, out_root: Path, client, threads, on_row) -> None:
    import distributed

    futures = {client.submit(run_task, t, str(out_root), threads, pure=False): t
               for t in tasks}
    missing = []
    try:
        for future in distributed.as_completed(list(futures)):
            task = futures[future]
            try:
                row = future.result()
            except Exception as err:  # a lost worker, a pickling problem...
                row = _error_row(task, err)
            if row["status"] == "ok" and \
                    not run_folder.has_result(campaign_folder.run_dir(out_root, task.run_id)):
                missing.append(task.run_id)
            on_row(row)
    except BaseException:
        client.cancel(list(futures))
        raise
    if missing:
        warnings.warn(f"{len(missing)} run folders written by the Dask workers are not "
                      f"visible here (e.g. {missing[0]}); put the campaign folder on a "
                      "filesystem the workers share", UserWarning, stacklevel=3)


def run_campaign(spec: CampaignSpec, out_dir, workers: int = 1, dask_scheduler=None,
                 progress: Callable[[dict, int, int], None] | None = None,
                 command: str | None = None, blas_threads: int | None = 1) -> list[dict]:
    """Run (or resume) a campaign and write campaign.json, results.csv and summary.md.

    Parameters
    ----------
    spec : CampaignSpec
    out_dir : path-like
        Campaign folder; runs go to ``out_dir/runs/<run id>/``.
    workers : int
        1: runs execute in this process, one after the other; > 1: a local pool of this many
        processes.
    dask_scheduler : str or distributed.Client or cluster, optional
        Submit the runs to this Dask cluster instead (``workers`` must then be 1); ``out_dir``
        must be on a filesystem the workers share.
    progress : callable(row, done, total), optional
        Called after each run (runs already finished are reported first).
    command : str, optional
        The command line that produced the campaign (written into summary.md).
    blas_threads : int or None
        BLAS/OpenMP threads per run (``threadpoolctl``, inside the worker). 1 (default): runs
        in parallel do not oversubscribe the cores, and the rows are bit-identical whatever
        the executor (multithreaded BLAS changes the last bits). None: leave BLAS alone
        (``workers=1`` on an idle machine may then be faster; rows differ in the last bits).

    Returns
    -------
    list of dict
        The rows of results.csv, sorted by run id.

    Notes
    -----
    The local pool starts its processes with ``spawn``: a script that calls this function
    with ``workers > 1`` needs the ``if __name__ == "__main__":`` guard.
    """
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if dask_scheduler is not None and workers > 1:
        raise ValueError("give either several local workers or a Dask scheduler, not both")
    if blas_threads is not None and (isinstance(blas_threads, bool)
                                     or int(blas_threads) != blas_threads or blas_threads < 1):
        raise ValueError(f"blas_threads must be an integer >= 1, got {blas_threads!r}")
    threads = blas_threads
    out_root = Path(out_dir).resolve()
    tasks = plan_runs(spec)
    _check_object_clouds(spec.objects)
    expected = jsonable(spec.resolved_preset.to_dict())  # as result.json holds it
    rows, pending = [], []
    for task in tasks:
        row = _finished_row(task, out_root, expected)
        if row is None:
            pending.append(task)
        else:
            rows.append(row)
    client, close = (None, False) if dask_scheduler is None or not pending \
        else _dask_client(dask_scheduler)  # fails before any work is done
    (out_root / campaign_folder.RUNS).mkdir(parents=True, exist_ok=True)
    campaign_folder.write_campaign(out_root, {**spec.to_dict(), "command": command})
    total = len(tasks)
    if progress is not None:
        for i, row in enumerate(rows, 1):
            progress(row, i, total)

    def on_row(row: dict) -> None:
        rows.append(row)
        if progress is not None:
            progress(row, len(rows), total)

    try:
        if client is not None:
            _run_dask(pending, out_root, client, threads, on_row)
        elif workers > 1 and pending:
            _run_pool(pending, out_root, min(int(workers), len(pending)), threads, on_row)
        else:
            for task in pending:
                on_row(run_task(task, out_root, threads))
    finally:
        if close:
            client.close()
    rows.sort(key=lambda r: r["run_id"])
    write_results_csv(out_root / campaign_folder.RESULTS, rows)
    campaign_folder.write_summary(out_root, summary_markdown(rows, spec, command))
    return rows


# ----------------------------------------------------------------------------- outputs


def _values(rows, key: str, scale: float = 1.0) -> np.ndarray:
    vals = [r.get(key) for r in rows]
    return np.array([v * scale if isinstance(v, int | float) and not isinstance(v, bool)
                     else np.nan for v in vals], dtype=float)


def _mean_sd(values: np.ndarray, digits: int) -> str:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return "–"
    if values.size == 1:
        return f"{values[0]:.{digits}f}"
    return f"{values.mean():.{digits}f} ± {values.std(ddof=1):.{digits}f}"


def _mean_row(rows, strategy, objects, seeds, key, scale, digits) -> str:
    """Mean over objects of the per-object means; ± sd over seeds of the object average."""
    of_strategy = [r for r in rows if r.get("strategy") == strategy]
    per_object = [_nanmean(_values([r for r in of_strategy if r.get("object") == o], key, scale))
                  for o in objects]
    per_seed = [_nanmean(_values([r for r in of_strategy if r.get("seed") == s], key, scale))
                for s in seeds]
    per_object = np.array(per_object)
    per_seed = np.array(per_seed)
    per_seed = per_seed[np.isfinite(per_seed)]
    if not np.isfinite(per_object).any():
        return "–"
    mean = float(np.nanmean(per_object))
    if per_seed.size < 2:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {np.std(per_seed, ddof=1):.{digits}f}"


def _nanmean(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else float("nan")


def _table(header: list[str], body: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in body]


def summary_markdown(rows: Sequence[dict], spec: CampaignSpec | None = None,
                     command: str | None = None) -> str:
    """The campaign summary: the paper-style table, details per object and strategy, the
    failed runs, and the command.

    Parameters
    ----------
    rows : sequence of dict
        ``results.csv`` rows (as returned by :func:`run_campaign` or
        :func:`gpatlas.folders.campaign.read_results_csv`).
    spec : CampaignSpec, optional
        Orders objects and strategies and states the preset; else taken from the rows.
    command : str, optional
    """
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = [r for r in rows if r.get("status") != "ok"]

    def ordered(key, given):
        seen = list(dict.fromkeys(r.get(key) for r in rows))
        return [g for g in given if g in seen] if given is not None else seen

    objects = ordered("object", [o.name for o in spec.objects] if spec else None)
    strategies = ordered("strategy", list(spec.strategies) if spec else None)
    seeds = sorted({r["seed"] for r in rows if isinstance(r.get("seed"), int)})
    lines = ["# Benchmark campaign", ""]
    if spec is not None:
        p = spec.resolved_preset
        lines.append(f"Preset `{p.name}` ({p.stop.goal().describe()}, "
                     f"touch budget {p.stop.max_touches}), probe `{spec.probe}`; objects × "
                     f"strategies × seeds = {len(spec.objects)} × {len(spec.strategies)} × "
                     f"{len(spec.seeds)}.")
    lines.append(f"{len(rows)} runs, {len(ok)} ok, {len(failed)} failed; seeds "
                 f"{', '.join(map(str, seeds))}.")
    lines += ["", "## Touches and error (paper_rmse, mm)", "",
              "Mean ± sd over seeds. Mean row: mean of the object means ± sd over seeds of "
              "the average over objects.", ""]
    header = ["object"] + [f"{s} {c}" for s in strategies for c in ("touches", "error mm")]
    body = []
    for o in objects:
        cells = [o]
        for s in strategies:
            sel = [r for r in ok if r.get("object") == o and r.get("strategy") == s]
            cells += [_mean_sd(_values(sel, "touches"), 1),
                      _mean_sd(_values(sel, "paper_rmse_m", 1e3), 2)]
        body.append(cells)
    mean_cells = ["**mean**"]
    for s in strategies:
        mean_cells += [_mean_row(ok, s, objects, seeds, "touches", 1.0, 1),
                       _mean_row(ok, s, objects, seeds, "paper_rmse_m", 1e3, 2)]
    body.append(mean_cells)
    lines += _table(header, body)
    lines += ["", "## Details", "",
              "Mean ± sd over seeds; time per touch = planning + model update.", ""]
    header = ["object", "strategy", "runs", "converged", "touches", "paper_rmse mm",
              "mean_nn mm", "within tolerance", "band max mm", "F-score 5 mm", "CI95 coverage",
              "z rms", "touch z rms", "time/touch s"]
    body = []
    for o in [*objects, "**all**"]:
        for s in strategies:
            sel = [r for r in ok if r.get("strategy") == s
                   and (o == "**all**" or r.get("object") == o)]
            n_all = sum(1 for r in rows if r.get("strategy") == s
                        and (o == "**all**" or r.get("object") == o))
            conv = sum(1 for r in sel if r.get("converged") is True)
            per_touch = _values(sel, "time_plan_s") + _values(sel, "time_update_s")
            body.append([o, s, f"{len(sel)}/{n_all}", f"{conv}/{len(sel)}",
                         _mean_sd(_values(sel, "touches"), 1),
                         _mean_sd(_values(sel, "paper_rmse_m", 1e3), 2),
                         _mean_sd(_values(sel, "mean_nn_m", 1e3), 2),
                         _mean_sd(_values(sel, "within_tolerance"), 3),
                         _mean_sd(_values(sel, "band_max_m", 1e3), 1),
                         _mean_sd(_values(sel, "fscore_5mm"), 3),
                         _mean_sd(_values(sel, "ci95_coverage"), 3),
                         _mean_sd(_values(sel, "z_rms"), 3),
                         _mean_sd(_values(sel, "touch_z_rms"), 3),
                         _mean_sd(per_touch, 3)])
    lines += _table(header, body)
    if failed:
        lines += ["", "## Failed runs", ""]
        lines += [f"- `{r['run_id']}`: {r.get('error') or r.get('status')}" for r in failed]
    lines += ["", "## Command", "", "```", command or "(not recorded)", "```", ""]
    return "\n".join(lines)
