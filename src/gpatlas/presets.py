"""Named parameter sets for a whole exploration, in one registry (:func:`get_preset`):
``default`` (ours, the benchmarked one: every stage's class defaults; docs/BENCHMARKS.md shows
how it compares) and ``paper`` (the original's values, for reproduction)."""

from __future__ import annotations

import json
from dataclasses import dataclass

from gpatlas._params import Integer, Nested, Params, Text, param
from gpatlas.atlas.params import AtlasParams
from gpatlas.explore.loop import ExplorerParams, StopCriteria
from gpatlas.gp.shape import GPParams
from gpatlas.gp.surface import SurfaceParams
from gpatlas.sim.camera import CameraParams
from gpatlas.sim.probe import ProbeParams

__all__ = ["NORMALS", "PRESETS", "Preset", "apply_settings", "get_preset", "gp_settings",
           "parse_settings", "with_normals"]


@dataclass(frozen=True)
class Preset(Params):
    """Every stage's parameters for one simulated exploration. ``Preset()`` is the ``default``
    preset; ``to_dict``/``from_dict`` round-trip a whole preset through JSON.

    Parameters
    ----------
    name : str
        Goes into run ids and folder names (letters, digits, ``_``, ``.``, ``-``).
    gp : GPParams
    atlas : AtlasParams
    stop : StopCriteria
        When exploration stops, with the variance target V_max.
    explorer : ExplorerParams
    probe : ProbeParams
    camera : CameraParams
    surface : SurfaceParams
        The final reconstructed surface.
    history_resolution : int
        Marching-cubes resolution of the per-touch history (0: no per-touch metrics).
    """

    name: str = param("default", Text(pattern=r"[A-Za-z0-9][A-Za-z0-9_.-]*"))
    gp: GPParams = param(constraint=Nested(GPParams))
    atlas: AtlasParams = param(constraint=Nested(AtlasParams))
    stop: StopCriteria = param(constraint=Nested(StopCriteria))
    explorer: ExplorerParams = param(constraint=Nested(ExplorerParams))
    probe: ProbeParams = param(constraint=Nested(ProbeParams))
    camera: CameraParams = param(constraint=Nested(CameraParams))
    surface: SurfaceParams = param(constraint=Nested(SurfaceParams))
    history_resolution: int = param(40, Integer(low=0))


def _paper() -> Preset:
    return Preset(
        name="paper",
        gp=GPParams.paper(),
        atlas=AtlasParams.paper(),
        # The original simulation lowered the target from 0.2 in steps of 0.1 (ALGORITHM.md §5).
        stop=StopCriteria(tolerance_m=None, variance_target=0.1, schedule_start=0.2,
                          schedule_step=0.1),
        explorer=ExplorerParams.paper(),
        probe=ProbeParams.paper(),
        camera=CameraParams(),
        surface=SurfaceParams(),
    )


def _default() -> Preset:
    # Tuned on 8 objects × 2 seeds (docs/BENCHMARKS.md, "Tuning the default preset") and
    # evaluated on all 18 objects × 3 seeds. Its values are the class defaults of every stage,
    # so that "default" means one thing (the choices are documented there):
    # - GP: noise per source as on the real robot ("10 mm visual, 5 mm tactile"), and a frame
    #   1.3× the first cloud's radius (a partial view under-estimates the object, and the
    #   unseen side should not crowd the prior sphere);
    # - evidence from touches: free space as the inequality f > 0, and a point 1 mm behind
    #   each contact as f < 0 (chosen on random pokes and both atlas strategies, both
    #   object sets, 2 seeds: docs/BENCHMARKS.md, "Do touches make the model better?");
    # - atlas: the original's values with new trees where the predicted surface is uncovered,
    #   so that "converged" holds for the whole predicted surface, not only the first tree's,
    #   and the focus 0.5 (a solution where σ_f is at least half its largest), without which
    #   a tolerance goal's first chart, beside the data, is the touch;
    # - stop: the goal in millimetres the issue asks for (#12), 5 mm: the whole 95 % band
    #   within 5 mm of the predicted surface. Measured, it rarely stops within 50 touches
    #   (the band stays centimetres wide where f is flat), so a run makes its budget and
    #   says how far the band reaches; V_max = 0.1, the default goal until 2026-12-21,
    #   stopped after 1–3 touches on models about 5 mm off (docs/BENCHMARKS.md). A stop the
    #   band allows is first tested by 16 verification touches (grazing pokes): without them
    #   10–20 % of the 10 mm stops on scanned objects were false (parts 23, 26 and 27).
    return Preset(
        name="default",
        gp=GPParams(),
        atlas=AtlasParams(),
        stop=StopCriteria(),
        explorer=ExplorerParams(),
        probe=ProbeParams(),
        camera=CameraParams(),
        surface=SurfaceParams(),
    )


PRESETS = {"paper": _paper, "default": _default}


def get_preset(name: str) -> Preset:
    """The named preset; unknown names raise ``ValueError`` listing the valid ones."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") \
            from None


#: What ``--normals`` changes: the simulated probe reports its contact normals and the
#: explorer adds them to the model (issue #15).
NORMALS = {"probe.report_normals": True, "explorer.use_normals": True}


def with_normals(preset: Preset) -> Preset:
    """``preset`` with the probe's contact normals used as observations (:data:`NORMALS`)."""
    return preset.with_(**NORMALS)


def parse_settings(texts) -> dict:
    """``--set KEY=VALUE`` texts as changes of a preset: dotted names reach into its groups
    (``gp.noise_camera``); a value is read as JSON (a number, true/false, null, a list) or
    else taken as text (``gp.kernel=matern52``)."""
    changes = {}
    for text in texts or ():
        key, sep, raw = str(text).partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set must be KEY=VALUE (e.g. gp.noise_camera=1e-5), "
                             f"got {text!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw.strip()
        changes[key.strip()] = value
    return changes


def gp_settings(texts) -> dict:
    """``--set gp.KEY=VALUE`` texts (:func:`parse_settings`) that may change the GP only, as
    ``{GPParams name: value}``; ValueError names the first other key."""
    changes = parse_settings(texts)
    other = sorted(k for k in changes if not k.startswith("gp."))
    if other:
        raise ValueError(f"--set: only the GP can change here (gp.KEY=VALUE), got {other[0]!r}")
    return {k.removeprefix("gp."): v for k, v in changes.items()}


def apply_settings(preset, texts):
    """``preset`` with the ``--set`` changes (:func:`parse_settings`); the parameters' own
    constraints check them, and the message names the option."""
    changes = parse_settings(texts)
    if not changes:
        return preset
    try:
        return preset.with_(**changes)
    except ValueError as err:
        raise ValueError(f"--set: {err}") from None
