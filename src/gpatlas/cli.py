"""The ``gpatlas`` command line.

Every command exits 0 on success and 2 on bad input, printing one line that names the bad
value (never a traceback).
"""

from __future__ import annotations

import functools
import json
import sys
import warnings
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(help="Probabilistic tactile shape exploration (GPIS + GPAtlasRRT).",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)

BAD_INPUT = 2


def _fail(message: str) -> typer.Exit:
    typer.echo(f"gpatlas: error: {message}", err=True)
    return typer.Exit(BAD_INPUT)


def handles_bad_input(command):
    """Turn the documented input errors into one line on stderr and exit code 2."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except (ValueError, FileNotFoundError, IsADirectoryError) as err:
            raise _fail(str(err).splitlines()[0] if str(err) else type(err).__name__) from None

    return wrapper


def _show_warnings() -> None:
    def show(message, category, filename, lineno, file=None, line=None):
        typer.echo(f"gpatlas: warning: {message}", err=True)

    warnings.showwarning = show


@app.callback()
def main() -> None:
    """gpatlas: model a surface as a GP, plan the next-best touch, explore."""
    _show_warnings()


@app.command()
@handles_bad_input
def fit(
    cloud: Annotated[Path, typer.Option(help="Point cloud (PCD, PLY, XYZ, CSV, NPY), metres.")],
    out: Annotated[Path, typer.Option(help="Output mesh (PLY, STL or OBJ), metres.")],
    resolution: Annotated[int, typer.Option(help="Marching-cubes grid points per axis.")] = 64,
    preset: Annotated[str, typer.Option(help="Shape-model preset: paper or default.")] = "default",
) -> None:
    """Fit the GP shape model to a cloud and write the reconstructed surface."""
    from gpatlas.eval.surface import SurfaceParams, extract_surface
    from gpatlas.gp.shape import GPParams, ShapeModel
    from gpatlas.perception.io import check_cloud_units, read_cloud, write_mesh

    params = GPParams.preset(preset)
    surface_params = SurfaceParams(resolution=resolution)
    points = read_cloud(cloud)
    check_cloud_units(points, str(cloud))
    model = ShapeModel(params).fit(points)
    mesh = extract_surface(model, surface_params)
    write_mesh(out, mesh)
    typer.echo(json.dumps({"cloud": str(cloud), "points": len(points), "out": str(out),
                           "vertices": len(mesh.vertices), "faces": len(mesh.faces)}))


def run() -> None:  # pragma: no cover - console entry point for `python -m gpatlas`
    app(prog_name="gpatlas")
    sys.exit(0)


@app.command()
def objects() -> None:
    """List the built-in objects."""
    from gpatlas.sim.objects import builtin_objects, make_object

    for name in builtin_objects():
        mesh = make_object(name)
        ext = mesh.extents * 100
        typer.echo(f"{name:10s} {ext[0]:5.1f} x {ext[1]:5.1f} x {ext[2]:5.1f} cm  "
                   f"{len(mesh.faces):6d} faces")


def _load_target(object_name: str | None, mesh_file: Path | None, units: str):
    from gpatlas.sim.objects import load_object

    if (object_name is None) == (mesh_file is None):
        raise ValueError("give exactly one of --object NAME or --mesh FILE")
    if mesh_file is not None:
        return mesh_file.stem, load_object(str(mesh_file), units=units)
    return object_name, load_object(object_name)


@app.command()
@handles_bad_input
def explore(
    out: Annotated[Path, typer.Option(help="Run folder to write.")],
    object_name: Annotated[str | None, typer.Option("--object", help="Built-in object name "
                                                    "(see `gpatlas objects`).")] = None,
    mesh: Annotated[Path | None, typer.Option(help="Object mesh file (STL, PLY, OBJ).")] = None,
    units: Annotated[str, typer.Option(help="Units of --mesh and --initial-cloud: m or mm.")
                     ] = "m",
    initial_cloud: Annotated[Path | None, typer.Option(
        help="Initial partial cloud (else a simulated depth camera view).")] = None,
    strategy: Annotated[str, typer.Option(help="atlas-slide, atlas-poke, random or "
                                          "max-variance.")] = "atlas-slide",
    preset: Annotated[str, typer.Option(help="paper or default.")] = "default",
    max_variance: Annotated[float | None, typer.Option(
        help="Variance target V_max (default: the preset's).")] = None,
    max_touches: Annotated[int | None, typer.Option(help="Touch budget.")] = None,
    probe: Annotated[str, typer.Option(help="ray or sphere (2 cm tip).")] = "ray",
    seed: Annotated[int, typer.Option(help="Random seed (a run is reproducible from it).")
                    ] = 0,
) -> None:
    """Explore one object in simulation and write result.json, surface.ply and a report."""
    from dataclasses import replace

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from gpatlas.eval.run import RunSpec, run_simulated
    from gpatlas.perception.io import read_cloud
    from gpatlas.presets import get_preset

    p = get_preset(preset)
    if units not in ("m", "mm"):
        raise ValueError(f"--units must be m or mm, got {units!r}")
    stop = p.stop
    if max_variance is not None:
        if not max_variance > 0:
            raise ValueError(f"--max-variance must be > 0, got {max_variance!r}")
        stop = replace(stop, variance_target=max_variance)
    if max_touches is not None:
        if max_touches < 0:
            raise ValueError(f"--max-touches must be >= 0, got {max_touches!r}")
        stop = replace(stop, max_touches=max_touches)
    p = p.with_(stop=stop)
    name, target = _load_target(object_name, mesh, units)
    spec = RunSpec(name, strategy, p, seed, probe)
    cloud = None
    if initial_cloud is not None:
        cloud = read_cloud(initial_cloud) * (1e-3 if units == "mm" else 1.0)
    columns = [TextColumn("[bold]{task.description}"), BarColumn(),
               TextColumn("{task.completed}/{task.total} touches  max var {task.fields[var]}"),
               TimeElapsedColumn()]
    with Progress(*columns, transient=True) as bar:
        task = bar.add_task(f"{name} {strategy}", total=stop.max_touches, var="-")

        def progress(record, entry):
            var = entry.get("max_variance")
            bar.update(task, completed=record.index + 1,
                       var=f"{var:.3f}" if isinstance(var, float) else "-")

        result = run_simulated(spec, target, out, initial_cloud=cloud, progress=progress)
    _write_report(out)
    summary = {k: result[k] for k in ("object", "strategy", "touches", "converged",
                                      "stop_reason", "max_variance", "paper_rmse_m")}
    typer.echo(json.dumps(summary))


def _write_report(folder: Path) -> None:
    try:
        from gpatlas.report import write_run_report
    except ImportError:  # the report module is optional until it lands
        return
    write_run_report(folder)


@app.command()
@handles_bad_input
def plan(
    cloud: Annotated[Path, typer.Option(help="Point cloud file (PCD, PLY, XYZ, CSV, NPY).")],
    max_variance: Annotated[float, typer.Option(help="Variance target V_max.")] = 0.1,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    preset: Annotated[str, typer.Option(help="paper or default.")] = "default",
    as_json: Annotated[bool, typer.Option("--json", help="Print the plan as JSON.")] = False,
) -> None:
    """Plan the next-best touch for a cloud (what a robot integrator calls).

    The path is in the cloud's frame and units, root first; normals point out of the object
    (approach along the negative normal).
    """
    from dataclasses import replace

    import numpy as np

    from gpatlas.atlas.planner import AtlasRRT
    from gpatlas.gp.shape import ShapeModel
    from gpatlas.perception.io import check_cloud_units, read_cloud
    from gpatlas.presets import get_preset

    if not max_variance > 0:
        raise ValueError(f"--max-variance must be > 0, got {max_variance!r}")
    p = get_preset(preset)
    points = read_cloud(cloud)
    check_cloud_units(points, str(cloud))
    model = ShapeModel(p.gp).fit(points)
    result = AtlasRRT(replace(p.atlas, variance_target=max_variance)).solve(
        model, np.random.default_rng(seed))
    data = result.to_dict()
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
