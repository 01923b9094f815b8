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
