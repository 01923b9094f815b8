"""A robot's run folder: what can be known from its session log alone.

A real robot run leaves one file, ``session.sqlite`` (``gpatlas.explore.session``): no ground
truth, no result. :func:`replay_session` rebuilds the model from the log (on a consistent
snapshot, so a run still in progress is not disturbed), :func:`session_surface` extracts the
reconstructed surface with its per-vertex variance, and :func:`write_session_files` writes the
files a report reads (``gpatlas.folders.run``): ``surface.ply``, ``touches.json``,
``initial_cloud.ply``, ``plan.json`` and a ``result.json`` holding only what the log
establishes (``"source": "session log"``; no error metrics: there is no ground truth).
Nothing here sees an object.
"""

from __future__ import annotations

import sqlite3
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpatlas._files import jsonable, write_json_atomic
from gpatlas.explore.loop import Explorer, with_added_defaults
from gpatlas.explore.session import FILENAME, SessionLog
from gpatlas.folders import run as run_folder
from gpatlas.gp.shape import GPParams
from gpatlas.gp.surface import SurfaceParams, extract_surface
from gpatlas.perception.io import write_cloud, write_surface_mesh

__all__ = ["ReplayedSession", "replay_session", "session_result", "session_surface",
           "write_session_files"]


@dataclass(frozen=True, eq=False)
class ReplayedSession:
    """A session log replayed: the explorer (its log closed), the initial cloud, the refused
    readings (``SessionLog.refused()``), the last atlas (``Plan.to_dict()`` or None) and the
    frame the log says its coordinates are in (``meta["frame_id"]``, if the writer stored
    one: ``Explorer.start(..., log_meta={"frame_id": ...})``)."""

    explorer: Explorer
    initial_cloud: np.ndarray
    refused: list
    plan: dict | None
    frame_id: str | None = None


class _LoggedStrategy:
    """Stands in for the logged strategy: a replay applies observations, it plans nothing
    (so a robot's own strategy class is not needed to read its log)."""

    def __init__(self, params: dict):
        from gpatlas.atlas.planner import AtlasParams

        self.name = params["strategy"]
        self.atlas_params = AtlasParams(**params["atlas"]) if params.get("atlas") else None
        self.resolution = params.get("surface_resolution")

    def propose(self, model, rng, goal):  # pragma: no cover - never called by a replay
        raise RuntimeError("a replayed session log does not plan")


def _log_path(folder) -> Path:
    path = Path(folder) / FILENAME
    if not path.is_file():
        raise ValueError(f"{folder}: no {FILENAME} (not a run folder)")
    return path


def replay_session(folder, gp: dict | None = None, callback=None) -> ReplayedSession:
    """``folder``'s session log with every accepted touch replayed.

    The log is copied first (SQLite's online backup: a consistent snapshot even while a robot
    writes it) and the copy is replayed, so the log itself is neither locked nor changed.

    Parameters
    ----------
    folder : str or Path
        A run folder holding ``session.sqlite``.
    gp : dict, optional
        GP parameters to change, ``{name: value}`` of :class:`~gpatlas.gp.shape.GPParams`
        (checked by its constraints; ``ValueError`` names a bad one): the same observations
        then build another model — the same touches, another GP. Only the copy's logged
        parameters change.
    callback : callable, optional
        ``callback(explorer, record)`` after each replayed touch (:meth:`Explorer.replay`):
        the model a robot had after every touch, e.g. to ask what another stop rule would
        have done.
    """
    path = _log_path(folder)
    with tempfile.TemporaryDirectory(prefix="gpatlas-replay-") as tmp:
        copy = Path(tmp) / FILENAME
        with SessionLog.open(path) as log:  # validates the file
            dst = sqlite3.connect(str(copy))
            try:
                log.con_.backup(dst)
            finally:
                dst.close()
        with SessionLog.open(copy) as log:
            meta = log.meta()
            params = with_added_defaults(meta["params"])
            if gp:
                try:
                    changed = GPParams(**params["gp"]).with_(**gp)
                except ValueError as err:
                    raise ValueError(f"{folder}: cannot change the logged GP parameters: "
                                     f"{err}") from None
                params = {**params, "gp": changed.to_dict()}
                log.set_meta("params", params)
        with warnings.catch_warnings():  # what the run warned about, it warned then
            warnings.simplefilter("ignore")
            explorer = Explorer.resume(copy, _LoggedStrategy(params), callback=callback)
        log = explorer.session_
        replayed = ReplayedSession(explorer, log.initial_cloud(), log.refused(),
                                   log.last_plan(), meta.get("frame_id"))
        explorer.close()
    return replayed


def session_surface(explorer: Explorer, resolution: int | None = None):
    """The reconstructed surface of a replayed explorer (metres, ``variance`` per vertex), at
    ``resolution`` (default: the ``default`` preset's, 64)."""
    params = SurfaceParams() if resolution is None else SurfaceParams(resolution=resolution)
    if not explorer.fitted:
        raise ValueError("the session has no model yet (too few contacts to fit one)")
    return extract_surface(explorer.model_, params)


def session_result(session: ReplayedSession, surface, name: str = "robot") -> dict:
    """``result.json`` of a session-only run: what the log establishes, no error metrics
    (``object`` is ``name``: the log does not know what was explored)."""
    explorer = session.explorer
    result = explorer.result()
    variance = surface.vertex_attributes.get("variance")
    return jsonable({
        "source": "session log", "object": name, "frame_id": session.frame_id,
        "strategy": result.strategy,
        "touches": result.touches, "contacts": result.contacts,
        "refused": len(session.refused), "converged": result.converged,
        "stop_reason": result.stop_reason,
        "max_variance": None if variance is None or not len(variance) else float(variance.max()),
        "planner_max_variance": result.max_variance,
        "touch_z_rms": result.touch_z_rms,
        "verification_touches": result.verification_touches,
        "verification_failures": result.verification_failures,
        "time_plan_s": result.time_plan_s, "time_update_s": result.time_update_s,
        "n_points": result.n_points,
        "n_initial_points": len(session.initial_cloud),
        "params": explorer.params_dict()})


def write_session_files(folder, resolution: int | None = None) -> dict:
    """Write the report's files of a session-only run folder (see the module docstring) and
    return its ``result.json``. Ground truth is never written (there is none)."""
    folder = Path(folder)
    session = replay_session(folder)
    surface = session_surface(session.explorer, resolution)
    result = session_result(session, surface, folder.resolve().name)
    if len(surface.faces):
        write_surface_mesh(folder / run_folder.SURFACE, surface)
    if len(session.initial_cloud):
        write_cloud(folder / run_folder.INITIAL_CLOUD, session.initial_cloud)
    write_json_atomic(folder / run_folder.TOUCHES,
                                 [r.to_dict() for r in session.explorer.records_])
    if session.plan is not None:
        write_json_atomic(folder / run_folder.PLAN, session.plan)
    write_json_atomic(folder / run_folder.RESULT, result)
    return result
