"""The ``gpatlas`` command line.

Every command exits 0 on success and 2 on bad input, printing one line that names the bad
value (never a traceback); usage errors (an unknown option, a missing value) are one line too.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperGroup

BAD_INPUT = 2
#: Vertices at which ``gpatlas fit`` computes the variance exactly (PLY output).
_FIT_VARIANCE_VERTICES = 500


def _is(err: BaseException, name: str) -> bool:
    """Whether ``err`` is a click exception called ``name`` (typer vendors its own click, so
    the classes are compared by name, as ``_given_on_command_line`` does)."""
    return any(cls.__name__ == name for cls in type(err).__mro__)


class _OneLineErrors(TyperGroup):
    """The command group, with usage errors as one line on stderr (exit code 2) instead of
    the usage text and a framed message."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False,
                                **extra)
        except Exception as err:
            if _is(err, "NoArgsIsHelpError"):
                err.show()  # no arguments at all: the help, as before
            elif _is(err, "ClickException"):
                ctx = getattr(err, "ctx", None)
                hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
                typer.echo(f"gpatlas: error: {err.format_message()}{hint}", err=True)
            elif _is(err, "Abort"):
                typer.echo("gpatlas: aborted", err=True)
            else:
                raise
            code = getattr(err, "exit_code", 1)
        if not standalone_mode:
            return code
        sys.exit(code if isinstance(code, int) else 0)


app = typer.Typer(help="Probabilistic tactile shape exploration (GPIS + GPAtlasRRT).",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  cls=_OneLineErrors)

# The goal options of explore, plan and benchmark (one declaration, one help text).
VarianceTargetOption = Annotated[float | None, typer.Option(
    "--variance-target", "--max-variance",
    help="Make the goal a variance target V_max, the original's (the paper preset's goal; "
         "--max-variance is an alias).")]
SetOption = Annotated[list[str] | None, typer.Option(
    "--set",
    help="Change one of the preset's parameters, KEY=VALUE with a dotted name (e.g. --set "
         "gp.noise_camera=1e-5 --set atlas.limits.max_charts=500); repeat for more.")]
ToleranceOption = Annotated[str | None, typer.Option(
    "--tolerance",
    help="Make the goal a tolerance: the surface known to within this length everywhere, "
         "its 95 % band included (e.g. 5mm; a bare number is metres; the default preset's "
         "goal is 5mm).")]

# The cloud options of fit and plan (one declaration, one help text): a file or a ROS bag.
CloudOption = Annotated[Path, typer.Option(
    "--cloud", help="Point cloud: a PCD, PLY, XYZ, CSV or NPY file, or a ROS bag (.mcap, a "
    "ROS 2 bag folder or its .db3, a ROS 1 .bag) with --topic. NaN/inf points (missing "
    "depth), duplicates and outliers are dropped, saying how many.")]
UnitsOption = Annotated[str, typer.Option(
    "--units", help="Units of the cloud: m or mm (a cloud more than 5 m across is refused "
    "as millimetres read as metres).")]
TopicOption = Annotated[str | None, typer.Option(
    "--topic", help="ROS bag: the sensor_msgs/PointCloud2 topic (optional if there is one).")]
IndexOption = Annotated[int | None, typer.Option(
    "--index", help="ROS bag: the message's position on the topic (0 first, -1 last; "
    "default 0).")]
TimeOption = Annotated[float | None, typer.Option(
    "--time", help="ROS bag: take the message whose header stamp is nearest this time "
    "(seconds).")]


FlyingJumpOption = Annotated[str | None, typer.Option(
    "--flying-jump", help="Also reject flying pixels: points farther from the camera than "
    "their neighbours in the image by more than this length (e.g. 10mm; needs the camera's "
    "position: --camera-at, or a PCD file's VIEWPOINT). Default: off.")]
CameraAtOption = Annotated[tuple[float, float, float] | None, typer.Option(
    "--camera-at", metavar="X Y Z", help="The camera's position in the cloud's frame and "
    "--units (0 0 0 for a cloud in the camera's own frame), for --flying-jump. Default: a "
    "PCD file's VIEWPOINT.")]


def _sensor_cloud(cloud: Path, units: str, topic, index, time, flying_jump=None,
                  camera_at=None):
    """The cloud of ``--cloud`` read, in metres and cleaned as explore cleans it
    (``gpatlas.perception.sensor``; with ``--flying-jump``, flying pixels too); what was
    dropped is said in one warning line."""
    from gpatlas.perception.sensor import read_sensor_cloud

    if index is not None and time is not None:
        raise ValueError("give --index N or --time T, not both")
    params, eye = None, None
    if flying_jump is not None or camera_at is not None:  # eval.options only when needed
        from gpatlas.eval.options import flying_pixel_rule

        params, eye = flying_pixel_rule(flying_jump, camera_at, units)
    return read_sensor_cloud(cloud, units, params, topic=topic, index=index, time=time,
                             viewpoint=eye, warn=True)


def _fail(message: str) -> typer.Exit:
    typer.echo(f"gpatlas: error: {message}", err=True)
    return typer.Exit(BAD_INPUT)


def handles_bad_input(command):
    """Turn the documented input errors into one line on stderr and exit code 2."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except ValueError as err:
            raise _fail(str(err).splitlines()[0] if str(err) else type(err).__name__) from None
        except OSError as err:  # an unwritable --out, a file where a folder should be, ...
            where = f"{err.filename}: " if err.filename else ""
            raise _fail(f"{where}{err.strerror or type(err).__name__}") from None

    return wrapper


def _show_warnings() -> None:
    def show(message, category, filename, lineno, file=None, line=None):
        typer.echo(f"gpatlas: warning: {message}", err=True)

    warnings.showwarning = show


@app.callback()
def main() -> None:
    """gpatlas: model a surface as a GP, plan the next-best touch, explore."""
    _show_warnings()
    # The per-touch linear algebra is small (N ~ 10^3): a second BLAS thread costs more in
    # synchronisation than it gains, badly so on a loaded machine; campaigns parallelise
    # over runs instead (measured in benchmarks/results/bench_planner.md). threadpoolctl
    # limits only the libraries already loaded, and the commands import numpy and scipy
    # later (lazily): the environment variables set the threads of those loaded afterwards.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


@app.command()
@handles_bad_input
def fit(
    cloud: CloudOption,
    out: Annotated[Path, typer.Option(help="Output mesh (PLY, STL or OBJ), metres; a PLY "
                                      "carries the GP variance per vertex (property and "
                                      "colours).")],
    resolution: Annotated[int | None, typer.Option(
        help="Marching-cubes grid points per axis. Default: the preset's (64).")] = None,
    preset: Annotated[str, typer.Option(help="paper or default (the model and surface "
                                        "settings plan and explore use).")] = "default",
    units: UnitsOption = "m",
    topic: TopicOption = None,
    index: IndexOption = None,
    time: TimeOption = None,
    flying_jump: FlyingJumpOption = None,
    camera_at: CameraAtOption = None,
    settings: SetOption = None,
) -> None:
    """Fit the GP shape model to a cloud and write the reconstructed surface (metres, in the
    cloud's frame; a PLY file also gets the GP variance per vertex: exact at 500 of them, the
    nearest one's elsewhere)."""
    from gpatlas.gp.shape import ShapeModel
    from gpatlas.gp.surface import extract_surface
    from gpatlas.perception.io import write_surface_mesh
    from gpatlas.presets import apply_settings, get_preset

    p = apply_settings(get_preset(preset), settings)
    surface_params = p.surface if resolution is None else p.surface.with_(resolution=resolution)
    sensor = _sensor_cloud(cloud, units, topic, index, time, flying_jump, camera_at)
    model = ShapeModel(p.gp).fit(sensor.points)
    # Only PLY stores a vertex property; the variance costs O(N²) per vertex, so a sample.
    variance = _FIT_VARIANCE_VERTICES if out.suffix.lower() == ".ply" else False
    mesh = extract_surface(model, surface_params, variance=variance)
    write_surface_mesh(out, mesh)
    typer.echo(json.dumps({"cloud": str(cloud), "points": sensor.cleaning.n_in,
                           "kept": len(sensor.points), "frame_id": sensor.frame_id,
                           "out": str(out), "vertices": len(mesh.vertices),
                           "faces": len(mesh.faces)}))


def run() -> None:  # pragma: no cover - console entry point for `python -m gpatlas`
    app(prog_name="gpatlas")
    sys.exit(0)


@app.command()
def objects() -> None:
    """List the built-in objects."""
    from gpatlas.sim.catalogue import CATALOGUE, describe  # stored sizes: no mesh is built

    for name in sorted(CATALOGUE):
        typer.echo(describe(name))


@app.command()
@handles_bad_input
def explore(
    ctx: typer.Context,
    out: Annotated[Path | None, typer.Option(
        help="Run folder to write (required unless --resume).")] = None,
    object_name: Annotated[str | None, typer.Option("--object", help="Built-in object name "
                                                    "(see `gpatlas objects`).")] = None,
    mesh: Annotated[Path | None, typer.Option(help="Object mesh file (STL, PLY, OBJ).")] = None,
    units: Annotated[str, typer.Option(help="Units of --mesh and --initial-cloud: m or mm.")
                     ] = "m",
    initial_cloud: Annotated[Path | None, typer.Option(
        help="Initial partial cloud (else a simulated depth camera view), read and cleaned "
             "as fit and plan read theirs: NaN/inf points, duplicates and far outliers are "
             "dropped, said in one warning line.")] = None,
    strategy: Annotated[str, typer.Option(help="atlas-slide, atlas-poke, random or "
                                          "max-variance.")] = "atlas-slide",
    preset: Annotated[str, typer.Option(help="paper or default.")] = "default",
    variance_target: VarianceTargetOption = None,
    tolerance: ToleranceOption = None,
    max_touches: Annotated[int | None, typer.Option(help="Touch budget.")] = None,
    probe: Annotated[str, typer.Option(help="ray, sphere (2 cm tip), mujoco (a 2 cm tip on "
                                       "a force sensor; needs gpatlas[physics]) or "
                                       "mujoco-free (the same, object free on a table).")
                     ] = "ray",
    seed: Annotated[int, typer.Option(help="Random seed (a run is reproducible from it).")
                    ] = 0,
    scene: Annotated[str | None, typer.Option(
        help="in-hand: the object is held by a simulated gripper above a table; the initial "
             "view is segmented from the scene and touches blocked by the gripper or the "
             "table are infeasible.")] = None,
    history_resolution: Annotated[int | None, typer.Option(
        help="Marching-cubes grid of the per-touch metrics and report frames; 0 skips them "
             "(much faster). Default: the preset's (40).")] = None,
    resolution: Annotated[int | None, typer.Option(
        help="Marching-cubes grid of the final surface. Default: the preset's (64).")] = None,
    resume: Annotated[Path | None, typer.Option(
        help="Continue the run in this folder from its session log (after a crash or a "
             "kill: the result equals an uninterrupted run's). The other options are taken "
             "from the log; any option given must equal the logged one.")] = None,
    report: Annotated[bool, typer.Option(
        help="Write DIR/report.html (--no-report skips it, e.g. for batch runs).")] = True,
    overwrite: Annotated[bool, typer.Option(
        help="Replace the run in --out DIR (without it, a folder that holds a run is "
             "refused: --resume it or pass --overwrite).")] = False,
    normals: Annotated[bool, typer.Option(
        help="Add the probe's contact normals to the model as derivative observations "
             "(the probe reports them; issue #15).")] = False,
    flying_jump: FlyingJumpOption = None,
    camera_at: CameraAtOption = None,
    settings: SetOption = None,
) -> None:
    """Explore one object in simulation and write result.json, surface.ply, the session log
    (session.sqlite) and a report.

    The run folder is locked while the run goes: a second command on it is refused with
    "in use by process N"."""
    from gpatlas.eval.options import FLAGS, ExploreOptions, explore_folder, prepare_run
    from gpatlas.explore.session import FILENAME, lock_session
    from gpatlas.folders.run import clear_run

    values = {"object_name": object_name, "mesh": mesh, "units": units,
              "initial_cloud": initial_cloud, "strategy": strategy, "preset": preset,
              "variance_target": variance_target, "tolerance": tolerance,
              "max_touches": max_touches, "probe": probe, "seed": seed,
              "history_resolution": history_resolution, "resolution": resolution,
              "scene": scene, "normals": normals, "settings": tuple(settings or ()),
              "flying_jump": flying_jump, "camera_at": camera_at}
    folder = explore_folder(out, resume, overwrite)
    if resume is None:
        options = ExploreOptions(**values)
    else:
        options = ExploreOptions.resumed(folder, {k: values[k] for k in FLAGS
                                                  if _given_on_command_line(ctx, k)})
    run = prepare_run(options, folder, resume=resume is not None)  # reads, checks
    folder.mkdir(parents=True, exist_ok=True)
    with lock_session(folder / FILENAME):  # held until the report is written
        if resume is None:
            clear_run(folder)  # --overwrite: no file of the old run survives
        with _touch_progress(f"{run.spec.object_name} {run.spec.strategy}",
                             run.spec.preset.stop.max_touches) as progress:
            result = run.run(progress)
        if report:
            from gpatlas.report import write_run_report

            write_run_report(folder)
    summary = {k: result[k] for k in ("object", "strategy", "touches", "converged",
                                      "stop_reason", "max_variance", "paper_rmse_m")}
    typer.echo(json.dumps(summary))


def _given_on_command_line(ctx: typer.Context, name: str) -> bool:
    source = ctx.get_parameter_source(name)  # typer vendors click: compare names
    return source is not None and source.name not in ("DEFAULT", "DEFAULT_MAP")


@contextlib.contextmanager
def _touch_progress(description: str, total: int):
    """A progress bar over the touches; yields the ``progress(record, entry)`` callback."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    columns = [TextColumn("[bold]{task.description}"), BarColumn(),
               TextColumn("{task.completed}/{task.total} touches  max var {task.fields[var]}"),
               TimeElapsedColumn()]
    with Progress(*columns, transient=True) as bar:
        task = bar.add_task(description, total=total, var="-")

        def progress(record, entry):
            var = entry.get("max_variance")
            bar.update(task, completed=record.index + 1,
                       var=f"{var:.3f}" if isinstance(var, float) else "-")

        yield progress


@app.command()
@handles_bad_input
def plan(
    cloud: CloudOption,
    variance_target: VarianceTargetOption = None,
    tolerance: ToleranceOption = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    preset: Annotated[str, typer.Option(help="paper or default.")] = "default",
    as_json: Annotated[bool, typer.Option("--json", help="Print the plan as JSON.")] = False,
    units: UnitsOption = "m",
    topic: TopicOption = None,
    index: IndexOption = None,
    time: TimeOption = None,
    out: Annotated[Path | None, typer.Option(
        help="Also write the whole plan (with its charts) as JSON to this file "
             "(plan.json).")] = None,
    flying_jump: FlyingJumpOption = None,
    camera_at: CameraAtOption = None,
    settings: SetOption = None,
) -> None:
    """Plan the next-best touch for a cloud (what a robot integrator calls).

    The path is in the cloud's frame (a ROS message's frame_id, recorded as "frame_id"), in
    metres, root first; normals point out of the object (approach along the negative
    normal). See docs/robot.md, "Frames".
    """
    import numpy as np

    from gpatlas._files import write_json_atomic
    from gpatlas.atlas.planner import AtlasRRT
    from gpatlas.eval.options import stop_with
    from gpatlas.gp.shape import ShapeModel
    from gpatlas.presets import apply_settings, get_preset

    p = apply_settings(get_preset(preset), settings)
    stop = stop_with(p.stop, variance_target, tolerance=tolerance)
    sensor = _sensor_cloud(cloud, units, topic, index, time, flying_jump, camera_at)
    model = ShapeModel(p.gp).fit(sensor.points)
    result = AtlasRRT(p.atlas).solve(model, np.random.default_rng(seed), stop.goal())
    data = {**result.to_dict(), "frame_id": sensor.frame_id, "cloud": sensor.to_dict()}
    if out is not None:
        write_json_atomic(out, data)
    if as_json:
        data.pop("charts")
        typer.echo(json.dumps(data))
        return
    typer.echo(f"status: {result.status} ({result.message})")
    typer.echo(f"charts: {result.n_charts}, time {result.time_s:.3f} s")
    for point, normal, var in zip(result.path_points, result.path_normals,
                                  result.path_variances, strict=True):
        typer.echo(f"  point {np.round(point, 4).tolist()}  normal "
                   f"{np.round(normal, 3).tolist()}  variance {var:.3f}")


def _split_list(text: str, option: str) -> list[str]:
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise ValueError(f"{option} must be a comma-separated list, got {text!r}")
    return items


def _parse_seeds(text: str) -> list[int]:
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or not all(t.isdigit() for t in items):
        raise ValueError(f"--seeds must be comma-separated integers >= 0, got {text!r}")
    seeds = [int(t) for t in items]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds must be distinct, got {text!r}")
    return seeds


def _campaign_flying_pixel_rule(flying_jump, camera_at, units: str) -> tuple:
    """``--flying-jump`` / ``--camera-at`` as the campaign objects take them:
    (``flying_jump_m``, ``camera_at_m``)."""
    from gpatlas.eval.options import flying_pixel_rule  # benchmark imports eval anyway

    params, eye = flying_pixel_rule(flying_jump, camera_at, units)
    if params is None:
        return 0.0, None
    return params.flying_jump_m, None if eye is None else tuple(eye)


def _benchmark_command(options: dict) -> str:
    """The complete command line (every option explicit) that reproduces a campaign."""
    import shlex

    words = ["gpatlas", "benchmark"]
    for name, value in options.items():
        if value == "":  # a flag
            words.append(f"--{name}")
        elif isinstance(value, list):  # a repeated option
            for item in value:
                words += [f"--{name}", str(item)]
        elif isinstance(value, tuple):  # an option of several values
            words += [f"--{name}", *map(str, value)]
        elif value is not None:
            words += [f"--{name}", str(value)]
    return shlex.join(words)


def _write_campaign_report(folder: Path) -> None:
    from gpatlas.report import write_campaign_report

    try:
        write_campaign_report(folder)
    except Exception as err:  # the campaign's results are written; the report is extra
        warnings.warn(f"campaign report not written ({type(err).__name__}: {err})",
                      UserWarning, stacklevel=2)


@app.command()
@handles_bad_input
def benchmark(
    out: Annotated[Path, typer.Option(help="Campaign folder (runs/, results.csv, "
                                      "summary.md); rerun to resume.")],
    objects: Annotated[str | None, typer.Option(
        help="Comma-separated built-in objects (default: all of them).")] = None,
    mesh_dir: Annotated[Path | None, typer.Option(
        help="Every NAME.stl|ply|obj in this folder is an object.")] = None,
    initial_dir: Annotated[Path | None, typer.Option(
        help="Initial clouds NAME.pcd|ply|xyz paired with the meshes by name, cleaned as "
        "explore cleans --cloud (invalid pixels, duplicates, outliers; with --flying-jump, "
        "flying pixels seen from --camera-at or each PCD's VIEWPOINT).")] = None,
    gt_dir: Annotated[Path | None, typer.Option(
        help="Ground-truth clouds NAME.pcd|ply|xyz paired by name (else the mesh; NaN/inf "
        "points dropped).")] = None,
    flying_jump: FlyingJumpOption = None,
    camera_at: CameraAtOption = None,
    units: Annotated[str, typer.Option(help="Units of --mesh-dir meshes and clouds: m or mm.")
                     ] = "m",
    strategies: Annotated[str, typer.Option(help="Comma-separated strategies.")
                          ] = "atlas-slide,atlas-poke,random,max-variance",
    seeds: Annotated[str, typer.Option(help="Comma-separated seeds.")] = "0,1,2",
    preset: Annotated[str, typer.Option(help="paper or default.")] = "default",
    variance_target: VarianceTargetOption = None,
    tolerance: ToleranceOption = None,
    max_touches: Annotated[int | None, typer.Option(
        help="Touch budget (default: the preset's).")] = None,
    probe: Annotated[str, typer.Option(help="ray, sphere (2 cm tip), mujoco (a 2 cm tip on "
                                       "a force sensor; needs gpatlas[physics]) or "
                                       "mujoco-free (the same, object free on a table).")
                     ] = "ray",
    workers: Annotated[int, typer.Option(help="Local worker processes.")] = 1,
    dask_scheduler: Annotated[str | None, typer.Option(
        help="Submit the runs to this Dask scheduler (tcp://host:8786, or tls://host:8786 "
             "with the --dask-tls-* certificates); needs the 'cluster' extra and an --out "
             "folder the workers share. The scheduler must be TRUSTED: Dask sends pickled "
             "tasks and results, which run code. An address that does not answer as a Dask "
             "scheduler is refused.")] = None,
    dask_tls_ca: Annotated[Path | None, typer.Option(
        help="tls:// scheduler: the certificate authority (PEM) that signed its "
             "certificate.")] = None,
    dask_tls_cert: Annotated[Path | None, typer.Option(
        help="tls:// scheduler: this client's certificate (PEM).")] = None,
    dask_tls_key: Annotated[Path | None, typer.Option(
        help="tls:// scheduler: this client's private key (PEM; omit if it is in "
             "--dask-tls-cert).")] = None,
    history_resolution: Annotated[int | None, typer.Option(
        help="Grid of the per-touch metrics (0: none, much faster; default: the "
             "preset's).")] = None,
    normals: Annotated[bool, typer.Option(
        help="Add the probe's contact normals to the models as derivative observations "
             "(issue #15).")] = False,
    settings: SetOption = None,
) -> None:
    """Run a campaign (objects × strategies × seeds) and write results.csv and summary.md."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from gpatlas.eval.benchmark import CampaignSpec, choose_campaign_objects, run_campaign
    from gpatlas.folders import campaign as campaign_folder

    if units not in ("m", "mm"):
        raise ValueError(f"--units must be m or mm, got {units!r}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers!r}")
    if workers > 1 and dask_scheduler is not None:
        raise ValueError("give either --workers N or --dask-scheduler ADDRESS, not both")
    if dask_scheduler is None and (dask_tls_ca, dask_tls_cert, dask_tls_key) != (None,) * 3:
        raise ValueError("the --dask-tls-* options need --dask-scheduler tls://HOST:PORT")
    names = None if objects is None else _split_list(objects, "--objects")
    rule = _campaign_flying_pixel_rule(flying_jump, camera_at, units)
    campaign_objects = choose_campaign_objects(names, mesh_dir, initial_dir, gt_dir, units,
                                               *rule)
    from gpatlas.presets import apply_settings, get_preset, with_normals

    preset_arg = apply_settings(get_preset(preset), settings)
    if history_resolution is not None:
        if history_resolution != 0 and not 8 <= history_resolution <= 512:
            raise ValueError(f"--history-resolution must be 0 or in [8, 512], "
                             f"got {history_resolution!r}")
        preset_arg = preset_arg.with_(history_resolution=history_resolution)
    if normals:
        preset_arg = with_normals(preset_arg)
    spec = CampaignSpec(campaign_objects, tuple(_split_list(strategies, "--strategies")),
                        tuple(_parse_seeds(seeds)), preset_arg, variance_target, max_touches,
                        probe, tolerance)
    command = _benchmark_command({
        "objects": ",".join(o.name for o in spec.objects) if mesh_dir is None else None,
        "mesh-dir": mesh_dir, "initial-dir": initial_dir, "gt-dir": gt_dir,
        "flying-jump": flying_jump, "camera-at": camera_at,
        "units": units if mesh_dir is not None else None,
        "strategies": ",".join(spec.strategies), "seeds": ",".join(map(str, spec.seeds)),
        "preset": preset, "variance-target": variance_target, "tolerance": tolerance,
        "max-touches": max_touches,
        "probe": probe, "workers": workers if dask_scheduler is None else None,
        "history-resolution": history_resolution, "normals": "" if normals else None,
        "set": list(settings or ()) or None,
        "dask-scheduler": dask_scheduler, "dask-tls-ca": dask_tls_ca,
        "dask-tls-cert": dask_tls_cert, "dask-tls-key": dask_tls_key, "out": out})
    columns = [TextColumn("[bold]campaign"), BarColumn(), MofNCompleteColumn(),
               TextColumn("runs  {task.fields[errors]} failed  {task.fields[last]}"),
               TimeElapsedColumn(), TimeRemainingColumn()]
    failed = []
    scheduler = None
    if dask_scheduler is not None:  # refused in one line unless it greets as Dask does
        from gpatlas.eval.cluster import connect, security

        scheduler = connect(dask_scheduler, security(dask_tls_ca, dask_tls_cert, dask_tls_key))
    with Progress(*columns, transient=True) as bar:
        task = bar.add_task("campaign", total=None, errors=0, last="")

        def progress(row, done, total):
            if row["status"] != "ok":
                failed.append(row)
            bar.update(task, completed=done, total=total, errors=len(failed),
                       last=row["run_id"])

        try:
            rows = run_campaign(spec, out, workers=workers, dask_scheduler=scheduler,
                                progress=progress, command=command)
        finally:
            if scheduler is not None:
                scheduler.close()
    _write_campaign_report(out)
    results, summary = out / campaign_folder.RESULTS, out / campaign_folder.SUMMARY
    typer.echo(summary.read_text().split("## Details")[0].rstrip())
    typer.echo(f"\n{len(rows)} runs; results: {results}, summary: {summary}")
    if failed:
        typer.echo(f"gpatlas: warning: {len(failed)} runs failed (status 'error' in "
                   f"{results.name}; rerun the same command to retry them)", err=True)


@app.command()
@handles_bad_input
def segment(
    scene: Annotated[Path, typer.Option(help="Scene point cloud (PCD, PLY, XYZ, CSV, NPY), "
                                        "metres.")],
    boxes: Annotated[Path, typer.Option(help='Robot geometry, JSON {"boxes": [{"center": '
                                        '[x, y, z], "size": [sx, sy, sz], "rotation": '
                                        '[[3x3 row-major]]}, ...]}, metres.')],
    out: Annotated[Path, typer.Option(help="Object cloud to write (PCD, PLY, XYZ, CSV, NPY).")],
    inflate: Annotated[float, typer.Option(help="κ: scale factor (>= 1) of the boxes about "
                                           "their centres.")] = 1.1,
    voxel: Annotated[float, typer.Option(help="δ: voxel edge of the downsampling (m).")
                     ] = 0.005,
    table: Annotated[bool, typer.Option("--table", help="Also remove the dominant plane "
                                        "(the table) by RANSAC.")] = False,
    workspace_center: Annotated[tuple[float, float, float] | None, typer.Option(
        help="With --workspace-radius: keep only points within the radius of X Y Z.")] = None,
    workspace_radius: Annotated[float | None, typer.Option(
        help="Radius (m) of the workspace ball around --workspace-center.")] = None,
    seed: Annotated[int, typer.Option(help="Random seed of the plane fit.")] = 0,
) -> None:
    """Segment the object held by the robot out of a scene cloud (paper Algorithm 1).

    Removes the points inside the robot's boxes inflated by κ, optionally the table plane and
    everything outside a workspace ball, voxel-downsamples at δ, writes the object cloud and
    prints the removed counts by reason as JSON.
    """
    import numpy as np

    from gpatlas.perception.io import read_cloud, write_cloud
    from gpatlas.perception.segment import SegmentParams, read_boxes, segment_in_hand

    params = SegmentParams(inflate=inflate, voxel_size=voxel, remove_plane=table,
                           workspace_center=workspace_center,
                           workspace_radius=workspace_radius)
    try:
        robot = read_boxes(boxes)
    except UnicodeDecodeError:
        raise ValueError(f"{boxes}: not a UTF-8 JSON text file") from None
    points = read_cloud(scene)
    result = segment_in_hand(points, robot, params, np.random.default_rng(seed))
    write_cloud(out, result.points)
    typer.echo(json.dumps({
        "scene": str(scene), "points": len(points), "boxes": len(robot),
        "object_points": len(result.points), "removed": result.removed,
        "plane": None if result.plane is None else result.plane.tolist(), "out": str(out)}))


@app.command()
@handles_bad_input
def scene(
    out: Annotated[Path, typer.Option(help="Folder to write scene.pcd, boxes.json and "
                                      "labels.npy into.")],
    object_name: Annotated[str | None, typer.Option("--object", help="Built-in object name "
                                                    "(see `gpatlas objects`).")] = None,
    mesh: Annotated[Path | None, typer.Option(help="Object mesh file (STL, PLY, OBJ).")] = None,
    units: Annotated[str, typer.Option(help="Units of --mesh: m or mm.")] = "m",
    seed: Annotated[int, typer.Option(help="Random seed (clutter, viewpoint, noise).")] = 0,
) -> None:
    """Simulate an object held by a gripper above a table, seen by a depth camera.

    Writes the scene cloud (scene.pcd), the gripper boxes (boxes.json, the input of
    `gpatlas segment`) and the ground-truth part of every point (labels.npy: 0 object,
    1 gripper, 2 table, 3 clutter), and prints a `gpatlas segment` command to try.
    """
    import numpy as np

    from gpatlas._files import atomic_file, write_text_atomic
    from gpatlas.eval.options import load_target
    from gpatlas.perception.io import write_cloud
    from gpatlas.sim.scene import PART_NAMES, make_in_hand_scene

    if units not in ("m", "mm"):
        raise ValueError(f"--units must be m or mm, got {units!r}")
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    _, target = load_target(object_name, mesh, units)
    rng = np.random.default_rng(seed)
    held = make_in_hand_scene(target, None, rng)
    points, labels = held.capture(rng)
    out.mkdir(parents=True, exist_ok=True)
    write_cloud(out / "scene.pcd", points)
    rows = ",\n  ".join(json.dumps(box) for box in held.boxes_dict()["boxes"])
    write_text_atomic(out / "boxes.json", f'{{"boxes": [\n  {rows}\n]}}\n')
    with atomic_file(out / "labels.npy") as fh:
        np.save(fh, labels)
    center = " ".join(f"{v:.4f}" for v in held.workspace_center)
    command = (f"gpatlas segment --scene {out / 'scene.pcd'} --boxes {out / 'boxes.json'} "
               f"--table --workspace-center {center} --workspace-radius "
               f"{held.workspace_radius:.4f} --out {out / 'object.pcd'}")
    counts = np.bincount(labels, minlength=len(PART_NAMES))
    typer.echo(json.dumps({
        "scene": str(out / "scene.pcd"), "boxes": str(out / "boxes.json"),
        "labels": str(out / "labels.npy"), "points": len(points),
        "by_part": dict(zip(PART_NAMES, counts.tolist(), strict=True)),
        "table_z": held.table_z, "workspace_center": held.workspace_center.tolist(),
        "workspace_radius": held.workspace_radius, "segment": command}))


@app.command()
@handles_bad_input
def report(
    folder: Annotated[Path, typer.Argument(help="A run folder (with result.json, or only the "
                                           "session.sqlite a robot run leaves) or a campaign "
                                           "folder (with results.csv).")],
) -> None:
    """Write report.html (and, for a run, convergence.png and surface.png) into a folder.

    A robot's folder holding only session.sqlite is reported from the log: the model is
    replayed and surface.ply, touches.json, initial_cloud.ply, plan.json and a result.json
    without error metrics (no ground truth) are written first."""
    from gpatlas.folders.run import SESSION, has_result
    from gpatlas.report import write_report

    if Path(folder).is_dir() and not has_result(folder) and (Path(folder) / SESSION).is_file():
        from gpatlas.eval.session_run import write_session_files

        write_session_files(folder)
    typer.echo(str(write_report(folder)))


@app.command()
@handles_bad_input
def surface(
    folder: Annotated[Path, typer.Argument(help="A run folder with its session.sqlite (a "
                                           "robot's, or a simulated run's).")],
    out: Annotated[Path, typer.Option(help="Mesh to write (PLY keeps the per-vertex variance; "
                                      "STL, OBJ).")],
    resolution: Annotated[int | None, typer.Option(
        help="Marching-cubes grid points per axis. Default: the default preset's (64).")
    ] = None,
    settings: Annotated[list[str] | None, typer.Option(
        "--set",
        help="Rebuild with another GP from the same observations: gp.KEY=VALUE (e.g. --set "
             "gp.noise_touch_m=0.0005); repeat for more. The log is not changed.")] = None,
) -> None:
    """Rebuild the model from a run's session log and write its reconstructed surface (metres,
    in the frame of the touches), without ground truth. The printed ``touch_z_rms`` is the
    calibration check of the touches (≈ 1: σ means what it says; below 1 too wide)."""
    from gpatlas._files import jsonable
    from gpatlas.eval.session_run import replay_session, session_surface
    from gpatlas.perception.io import write_surface_mesh
    from gpatlas.presets import gp_settings

    session = replay_session(folder, gp_settings(settings))
    mesh = session_surface(session.explorer, resolution)
    if not len(mesh.faces):
        raise ValueError(f"{folder}: the model's surface is empty at this resolution")
    write_surface_mesh(out, mesh)
    typer.echo(json.dumps(jsonable({
        "folder": str(folder), "touches": len(session.explorer.records_),
        "refused": len(session.refused), "out": str(out), "vertices": len(mesh.vertices),
        "faces": len(mesh.faces), "touch_z_rms": session.explorer.result().touch_z_rms})))
