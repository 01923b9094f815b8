"""The options of ``gpatlas explore``, decided: validation, the run spec, resuming, the object.

The command line parses its flags into :class:`ExploreOptions` (or takes them from the session
log with :meth:`ExploreOptions.resumed`), prepares the run (:func:`prepare_run`) and runs it;
every decision is made here. Messages name the flags (``--max-variance``, see :data:`FLAGS`).
"""

from __future__ import annotations

import hashlib
import re
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from gpatlas.eval.metrics import warn_if_view_off_mesh
from gpatlas.eval.run import RunSpec, logged_run, run_simulated
from gpatlas.explore.session import refuse_resume
from gpatlas.folders import run as run_folder
from gpatlas.gp.surface import SurfaceParams
from gpatlas.perception.clean import CleanParams
from gpatlas.perception.io import MAX_PLAUSIBLE_EXTENT_M, UNIT_SCALE
from gpatlas.perception.sensor import read_sensor_cloud
from gpatlas.presets import apply_settings, get_preset, with_normals
from gpatlas.sim.objects import load_object

__all__ = ["FLAGS", "ExploreOptions", "PreparedRun", "explore_folder", "flying_pixel_rule",
           "load_target", "prepare_run"]

#: The command-line flag of each option (field of :class:`ExploreOptions`).
FLAGS = {"object_name": "--object", "mesh": "--mesh", "units": "--units",
         "initial_cloud": "--initial-cloud", "strategy": "--strategy", "preset": "--preset",
         "variance_target": "--variance-target", "tolerance": "--tolerance",
         "max_touches": "--max-touches",
         "probe": "--probe",
         "seed": "--seed", "history_resolution": "--history-resolution",
         "resolution": "--resolution", "scene": "--scene", "normals": "--normals",
         "settings": "--set", "flying_jump": "--flying-jump", "camera_at": "--camera-at"}
_FILE_OPTIONS = ("mesh", "initial_cloud")


@dataclass(frozen=True)
class ExploreOptions:
    """One ``gpatlas explore`` run as its options give it (validated on construction).

    :meth:`to_dict` is stored in the session log (``meta["run"]["cli"]``) and
    :meth:`resumed` reads it back, so that ``--resume DIR`` continues the same run.

    Parameters
    ----------
    object_name : str, optional
        A built-in object (``--object``); exactly one of it and ``mesh``.
    mesh : str or path-like, optional
        A mesh file (``--mesh``; stored as an absolute path); the object is named by its stem.
    units : {"m", "mm"}
        Units of ``mesh`` and ``initial_cloud``.
    initial_cloud : str or path-like, optional
        The initial partial cloud (else a simulated depth camera view), cleaned first.
    strategy, preset, probe, scene : str
        See :class:`gpatlas.eval.run.RunSpec` and :func:`gpatlas.presets.get_preset`.
    tolerance : str, optional
        Overrides the preset's goal with a tolerance (``"3mm"``).
    variance_target : float, optional
        Overrides the preset's variance target (> 0).
    max_touches : int, optional
        Overrides the preset's touch budget (>= 0).
    seed : int
    history_resolution : int, optional
        Overrides the preset's per-touch marching-cubes grid (0: no per-touch history).
    resolution : int, optional
        Overrides the preset's final marching-cubes grid.
    normals : bool
        Use the probe's contact normals as observations (:func:`gpatlas.presets.with_normals`).
    settings : tuple of str
        ``KEY=VALUE`` changes of the preset's parameters (``--set gp.noise_camera=1e-5``,
        :func:`gpatlas.presets.apply_settings`), applied before the options above.
    flying_jump : str, optional
        With ``initial_cloud``: also reject the cloud's flying pixels
        (:func:`flying_pixel_rule`).
    camera_at : (3,) float, optional
        The camera's position in the cloud's frame and ``units`` (default: a PCD file's
        VIEWPOINT).
    """

    object_name: str | None = None
    mesh: str | None = None
    units: str = "m"
    initial_cloud: str | None = None
    strategy: str = "atlas-slide"
    preset: str = "default"
    variance_target: float | None = None
    tolerance: str | None = None
    max_touches: int | None = None
    probe: str = "ray"
    seed: int = 0
    history_resolution: int | None = None
    resolution: int | None = None
    scene: str | None = None
    normals: bool = False
    settings: tuple[str, ...] = ()
    flying_jump: str | None = None
    camera_at: tuple[float, float, float] | None = None

    def __post_init__(self):
        for key, value in _absolute_paths(asdict(self)).items():
            object.__setattr__(self, key, value)
        object.__setattr__(self, "settings", tuple(self.settings or ()))
        get_preset(self.preset)  # validates the name
        if self.units not in UNIT_SCALE:
            raise ValueError(f"--units must be m or mm, got {self.units!r}")
        if self.max_touches is not None and self.max_touches < 0:
            raise ValueError(f"--max-touches must be >= 0, got {self.max_touches!r}")
        self._preset()  # validates the settings and the overrides of the stop criteria
        if self.history_resolution is not None:
            if self.history_resolution < 0:
                raise ValueError(f"--history-resolution must be >= 0, "
                                 f"got {self.history_resolution!r}")
            if self.history_resolution:
                SurfaceParams(resolution=self.history_resolution)  # validates
        _check_one_target(self.object_name, self.mesh)
        flying_pixel_rule(self.flying_jump, self.camera_at, self.units)  # validates
        if self.camera_at is not None:  # a list from the log, a tuple from the command line
            object.__setattr__(self, "camera_at", tuple(float(v) for v in self.camera_at))
        if self.flying_jump is not None and self.initial_cloud is None:
            raise ValueError("--flying-jump cleans --initial-cloud: the simulated camera's "
                             "view has no flying pixels unless its parameters ask for them "
                             "(--set camera.flying_pixel_fraction=…)")

    @classmethod
    def resumed(cls, folder, given: dict | None = None) -> ExploreOptions:
        """The options of the run whose session log is in ``folder``.

        Parameters
        ----------
        folder : path-like
        given : dict, optional
            Options given again (by field name); each must equal the logged one.

        Raises
        ------
        ValueError
            The log was not written by ``gpatlas explore``, or a given option differs
            (every difference named: ``--seed 3 (log: 2)``).
        """
        logged = logged_run(folder).get("cli")
        if not isinstance(logged, dict):
            raise ValueError(f"{folder}: the session log was not written by `gpatlas explore` "
                             "(resume it with Explorer.resume)")
        given = _absolute_paths(given or {})
        for key in ("settings", "camera_at"):  # lists in the log (JSON)
            if given.get(key) is not None:
                given[key] = list(given[key])
        refuse_resume(folder, [f"{FLAGS[k]} {v!r} (log: {logged.get(k)!r})"
                               for k, v in given.items() if v != logged.get(k)], what="options")
        values = {k: logged.get(k) for k in FLAGS}
        values["normals"] = bool(values["normals"])  # absent from logs before issue #15
        values["settings"] = tuple(values["settings"] or ())  # absent before --set
        return cls(**values)

    def to_dict(self) -> dict:
        """The options as JSON values (file paths absolute)."""
        return {**asdict(self), "settings": list(self.settings),
                "camera_at": None if self.camera_at is None else list(self.camera_at)}

    @property
    def object_label(self) -> str:
        """The object's name in the run: the built-in name, or the mesh file's stem."""
        return self.object_name if self.mesh is None else Path(self.mesh).stem

    def _preset(self):
        """The named preset with the ``--set`` changes and the stop criteria's overrides."""
        p = apply_settings(get_preset(self.preset), self.settings)
        return p.with_(stop=stop_with(p.stop, self.variance_target, self.max_touches,
                                      self.tolerance))

    def run_spec(self) -> RunSpec:
        """The run: the preset with the options' overrides, the strategy, seed, probe, scene."""
        p = self._preset()
        if self.history_resolution is not None:
            p = p.with_(history_resolution=self.history_resolution)
        if self.resolution is not None:
            p = p.with_(surface=replace(p.surface, resolution=self.resolution))
        if self.normals:
            p = with_normals(p)
        return RunSpec(self.object_label, self.strategy, p, self.seed, self.probe, self.scene)


_LENGTH = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(mm|cm|m)?\s*$")
_LENGTH_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, None: 1.0}


def parse_length(text, name: str = "--tolerance") -> float:
    """A length from the command line in metres: ``"3mm"``, ``"0.3 cm"``, ``"0.003"``
    (metres without a unit), or a number."""
    if isinstance(text, int | float) and not isinstance(text, bool):
        return float(text)
    match = _LENGTH.match(str(text))
    if match is None:
        raise ValueError(f"{name} must be a length such as 3mm, 0.3cm or 0.003 (metres), "
                         f"got {text!r}")
    return float(match.group(1)) * _LENGTH_UNITS[match.group(2)]


def stop_with(stop, variance_target: float | None = None, max_touches: int | None = None,
              tolerance=None):
    """``stop`` (a ``StopCriteria``) with the command line's overrides; ``StopCriteria``
    checks them, and the message names the option. A variance target makes V_max the goal
    (no tolerance); a tolerance (``"3mm"``, see :func:`parse_length`) makes it the goal."""
    if variance_target is not None and tolerance is not None:
        raise ValueError("give either --tolerance or --variance-target, not both")
    try:
        if variance_target is not None:
            stop = replace(stop, variance_target=variance_target, tolerance_m=None)
    except ValueError as err:
        raise ValueError(f"--variance-target (--max-variance): {err}") from None
    try:
        if tolerance is not None:
            stop = replace(stop, tolerance_m=parse_length(tolerance))
    except ValueError as err:
        raise ValueError(f"--tolerance: {err}") from None
    if max_touches is not None:
        stop = replace(stop, max_touches=max_touches)
    return stop


def _absolute_paths(options: dict) -> dict:
    """``options`` with the file options as absolute path strings (the log must name the
    same files when the run is resumed from another directory)."""
    return {k: str(Path(v).resolve()) if k in _FILE_OPTIONS and v is not None else v
            for k, v in options.items()}


def explore_folder(out=None, resume=None, overwrite: bool = False) -> Path:
    """The run folder of ``gpatlas explore``: ``--out DIR``, or ``--resume DIR`` (where
    ``--out``, if given too, must be the same folder).

    A fresh ``--out`` must be a folder that can be written and holds no run yet, unless
    ``overwrite`` (``--overwrite``: the old run's files are replaced)."""
    if resume is None:
        if out is None:
            raise ValueError("give --out DIR (or --resume DIR to continue an interrupted run)")
        folder = run_folder.check_run_target(out)
        if run_folder.holds_run(folder) and not overwrite:
            raise ValueError(f"--out {folder} holds a run already: continue it with --resume "
                             f"{folder}, or replace it with --overwrite")
        return folder
    if overwrite:
        raise ValueError("--overwrite replaces a run, --resume continues it: give one")
    if out is not None and Path(out).resolve() != Path(resume).resolve():
        raise ValueError(f"--out {out} and --resume {resume} differ: a run is resumed in "
                         "its own folder")
    return Path(resume)


def _check_one_target(object_name, mesh_file) -> None:
    if (object_name is None) == (mesh_file is None):
        raise ValueError("give exactly one of --object NAME or --mesh FILE")


def load_target(object_name: str | None = None, mesh_file=None, units: str = "m"):
    """The object to explore: a built-in object or a mesh file, and its name.

    An implausible size (more than ``MAX_PLAUSIBLE_EXTENT_M`` across: a scan in millimetres
    read as metres) is an error here, not a warning: the run would be meaningless.

    Returns
    -------
    name : str
        ``object_name``, or the mesh file's stem.
    mesh : trimesh.Trimesh, metres
    """
    _check_one_target(object_name, mesh_file)
    if mesh_file is None:
        return object_name, load_object(object_name)
    mesh_file = Path(mesh_file)
    with warnings.catch_warnings():  # an implausible size is an error here, said once
        warnings.simplefilter("ignore", UserWarning)
        mesh = load_object(str(mesh_file), units=units)
    extent = float(max(mesh.extents))
    if extent > MAX_PLAUSIBLE_EXTENT_M:
        raise ValueError(f"{mesh_file}: the object is {extent:.0f} m across with "
                         f"--units {units}; a scan in millimetres needs --units mm")
    return mesh_file.stem, mesh


def flying_pixel_rule(flying_jump, camera_at, units: str):
    """The cleaning ``--flying-jump`` and ``--camera-at`` ask for.

    Parameters
    ----------
    flying_jump : str or float or None
        A length (``"10mm"``, :func:`parse_length`); None: the rule is off.
    camera_at : (3,) float or None
        The camera's position in ``units``; None: the cloud file's own (a PCD's VIEWPOINT,
        :func:`gpatlas.perception.sensor.read_sensor_cloud`).
    units : {"m", "mm"}

    Returns
    -------
    (CleanParams or None, (3,) float or None)
        The cleaning parameters (None: off) and the camera's position in metres (None: the
        file's).

    Raises
    ------
    ValueError
        ``camera_at`` without ``flying_jump``, or they are not a length and 3 finite
        coordinates.
    """
    if flying_jump is None:
        if camera_at is not None:
            raise ValueError("--camera-at is the camera's position for --flying-jump; "
                             "give both")
        return None, None
    if units not in UNIT_SCALE:
        raise ValueError(f"--units must be m or mm, got {units!r}")
    params = CleanParams(flying_jump_m=parse_length(flying_jump, "--flying-jump"))
    if camera_at is None:
        return params, None
    try:
        eye = np.asarray(camera_at, dtype=float)
    except (TypeError, ValueError):
        eye = np.full(0, np.nan)
    if eye.shape != (3,) or not np.all(np.isfinite(eye)):
        raise ValueError(f"--camera-at must be 3 finite coordinates, got {camera_at!r}")
    return params, eye * UNIT_SCALE[units]


def _read_initial_cloud(path, units: str, flying_jump=None, camera_at=None):
    """The initial cloud file in metres, cleaned as ``gpatlas fit`` and ``plan`` clean theirs
    (``gpatlas.perception.sensor``; with ``flying_jump``, flying pixels too; a warning says
    what was dropped), the cleaning report and the cloud's frame (a ROS message's
    ``frame_id``; None for a file)."""
    params, eye = flying_pixel_rule(flying_jump, camera_at, units)
    sensor = read_sensor_cloud(path, units, params, viewpoint=eye, warn=True)
    return sensor.points, sensor.cleaning, sensor.frame_id


def _sha256(path) -> str | None:
    return None if path is None else hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True, eq=False)
class PreparedRun:
    """A ``gpatlas explore`` run with everything read and checked, ready to :meth:`run`.

    Parameters
    ----------
    spec : RunSpec
    mesh : trimesh.Trimesh, metres
    folder : Path
    resume : bool
    initial_cloud : (n, 3) float or None
        Cleaned, metres (None: the simulated camera's view, or the logged cloud).
    run_info : dict
        Stored in the session log: the options (``cli``), the mesh file's ``mesh_sha256``,
        the ``initial_cloud_cleaning`` report and the cloud's ``frame_id`` (a ROS message's;
        result.json records it too).
    """

    spec: RunSpec
    mesh: object
    folder: Path
    resume: bool
    initial_cloud: np.ndarray | None
    run_info: dict

    def run(self, progress=None) -> dict:
        """Run (or resume) the exploration and return its result (``result.json``); see
        :func:`gpatlas.eval.run.run_simulated` for ``progress`` and the files written."""
        return run_simulated(self.spec, self.mesh, self.folder,
                             initial_cloud=self.initial_cloud, progress=progress,
                             resume=self.resume, run_info=self.run_info)


def prepare_run(options: ExploreOptions, folder, *, resume: bool = False) -> PreparedRun:
    """Load the object and the initial cloud of ``options`` for a run in ``folder``.

    The options and the mesh file's SHA-256 go into the session log; resuming refuses a mesh
    file that changed since the run began (the initial cloud is then the logged one).
    """
    spec = options.run_spec()
    _, mesh = load_target(options.object_name, options.mesh, options.units)
    digest = _sha256(options.mesh)
    cloud, run_info = None, {"cli": options.to_dict(), "mesh_sha256": digest}
    if resume:
        if digest != logged_run(folder).get("mesh_sha256"):
            raise ValueError(f"{folder}: the mesh file {options.mesh} changed since the run "
                             "began")
    elif options.initial_cloud is not None:
        cloud, cleaning, frame_id = _read_initial_cloud(options.initial_cloud, options.units,
                                                        options.flying_jump, options.camera_at)
        warn_if_view_off_mesh(cloud, mesh, str(options.initial_cloud))
        run_info["initial_cloud_cleaning"] = cleaning.to_dict()
        if frame_id is not None:
            run_info["frame_id"] = frame_id
    return PreparedRun(spec, mesh, Path(folder), resume, cloud, run_info)
