"""A probe wrapper that respects the in-hand scene's gripper and table.

How obstruction is simulated (the wrapped probe only sees the object mesh). The probe's
*swept line* is its tip path plus a tool body of ``tool_length`` behind the tip, i.e. for a
poke with tip start ``s = target - approach_distance * d`` the points ``s + t d`` for
``t in [-tool_length, stop]``. A spherical tip is handled by checking its centre line against
obstacles grown by the tip radius. Obstacles are the gripper boxes grown by ``clearance`` (+
tip radius) on every side, and the half-space below ``table_z + clearance`` (+ tip radius);
the table is treated as an infinite plane. The check is exact (a slab test per box):

1. before executing, the line up to the target (``t <= approach_distance``) must be free,
   otherwise nothing is executed and the observation is ``"infeasible"``;
2. after executing, the line up to where the probe stopped must be free; if it is not, the
   real probe would have touched the hand (or the table) first: contacts are discarded, free
   space is kept only before the obstacle (clearances measured to it), status
   ``"infeasible"``.

Slides: waypoints whose approach fails step 1 are dropped, the remaining consecutive runs are
executed as separate slides (the probe lifts off around the obstacle); step 2 is applied
exactly to the first sample of each run (the only one with free space) and, for the
interpolated samples, contacts within an obstacle (grown by ``clearance``) are removed — an
approximation: an interpolated approach that only clips a box between two free waypoints is
not detected.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gpatlas._validate import positive
from gpatlas.actions import Observation, Poke, Slide
from gpatlas.geometry import OrientedBox
from gpatlas.sim.obstruction import check_boxes, first_obstruction, obstruction_reason
from gpatlas.sim.probe import SphereProbe

__all__ = ["ObstructedProbe"]


class ObstructedProbe:
    """A probe that cannot pass through the gripper or below the table.

    See the module docstring for the exact rules. Pre-check failures execute nothing and
    report ``Observation(status="infeasible", message="obstructed by gripper box i" /
    "below the table")``; a path that would touch the hand or table after the target reports
    ``"infeasible"`` with ``"touched gripper box i"`` / ``"touched the table"``, no contacts
    and the free space before the obstacle. ``"error"`` / ``"infeasible"`` observations of the
    wrapped probe pass through unchanged. A slide with some waypoints dropped reports
    ``"contact"`` if any contact remains, else ``"infeasible"``; the message says how many
    waypoints were dropped and why.

    Parameters
    ----------
    probe : Probe
        Anything with ``execute(action) -> Observation`` and a ``name``.
    boxes : sequence of OrientedBox
        Gripper geometry (world frame).
    table_z : float or None
        Height of the table plane; None for no table.
    clearance : float
        Margin (m) around the boxes and above the table that the probe must keep.
    tool_length : float
        Length of the probe body behind the tip that must also stay clear (m).
    approach_distance : float, optional
        Tip start distance before the target; default ``probe.params.approach_distance``.
    tip_radius : float, optional
        Radius of a spherical tip; default ``probe.params.tip_radius`` for a
        :class:`~gpatlas.sim.probe.SphereProbe`, else 0.
    travel : float, optional
        Total tip travel of a poke without contact; default ``probe.params.travel`` (used only
        when a no-contact observation has no free-space points).

    Attributes
    ----------
    name : str
        The wrapped probe's name.
    """

    def __init__(self, probe, boxes: Sequence[OrientedBox], table_z: float | None,
                 clearance: float = 0.005, *, tool_length: float = 0.05,
                 approach_distance: float | None = None, tip_radius: float | None = None,
                 travel: float | None = None):
        if not callable(getattr(probe, "execute", None)) or not hasattr(probe, "name"):
            raise ValueError(f"probe must have execute() and name, got {type(probe).__name__}")
        self.probe = probe
        self.boxes = check_boxes(boxes)
        self.table_z = None if table_z is None else float(table_z)
        if self.table_z is not None and not np.isfinite(self.table_z):
            raise ValueError(f"table_z must be finite or None, got {table_z!r}")
        self.clearance = positive(clearance, "clearance", allow_zero=True)
        self.tool_length = positive(tool_length, "tool_length", allow_zero=True)
        params = getattr(probe, "params", None)
        if approach_distance is None:
            approach_distance = getattr(params, "approach_distance", None)
            if approach_distance is None:
                raise ValueError("approach_distance is needed (the probe has no "
                                 "params.approach_distance)")
        self.approach_distance = positive(approach_distance, "approach_distance")
        if tip_radius is None:
            tip_radius = params.tip_radius if isinstance(probe, SphereProbe) else 0.0
        self.tip_radius = positive(tip_radius, "tip_radius", allow_zero=True)
        if travel is None:
            travel = getattr(params, "travel", np.inf)
        self.travel = float(travel)
        self.name = probe.name

    @property
    def margin(self) -> float:
        """Obstacle growth applied to the tip's centre line: clearance + tip radius."""
        return self.clearance + self.tip_radius

    def execute(self, action: Poke | Slide) -> Observation:
        """Execute ``action`` unless it is obstructed (see the class docstring)."""
        if isinstance(action, Poke):
            return self._poke(action)
        if isinstance(action, Slide):
            return self._slide(action)
        raise ValueError(f"ObstructedProbe cannot execute {type(action).__name__}; "
                         "expected Poke or Slide")

    # centre line of the tip: centre = tip - r d; tip start at target - A d
    def _lines(self, targets, dirs):
        return targets - (self.approach_distance + self.tip_radius) * dirs

    def _precheck(self, targets, dirs):
        return first_obstruction(self._lines(targets, dirs), dirs, -self.tool_length,
                                 self.approach_distance, self.boxes, self.table_z, self.margin)

    def _stop(self, obs: Observation, start, d, poke: bool) -> float:
        """Tip travel of the first line until the probe stopped.

        From the free space (exact: clearance is the distance to the stop), else — for a poke
        only, whose single contact lies on this line — from the contact; else the travel.
        """
        if obs.free_space.shape[0]:
            return float(obs.free_space_clearance[0] + (obs.free_space[0] - start) @ d)
        if obs.n_contacts:
            return float((obs.contacts[0] - start) @ d) if poke else 0.0
        return self.travel

    def _postcheck(self, obs: Observation, target, d, poke: bool):
        """(blocked?, code, truncated free space, clearance) for the first line of ``obs``."""
        start = target - self.approach_distance * d
        stop = self._stop(obs, start, d, poke)
        t, code = first_obstruction((start - self.tip_radius * d)[None], d[None], 0.0, stop,
                                    self.boxes, self.table_z, self.margin)
        if not np.isfinite(t[0]):
            return False, -1, obs.free_space, obs.free_space_clearance
        s = (obs.free_space - start) @ d
        keep = s < t[0]
        return True, int(code[0]), obs.free_space[keep], t[0] - s[keep]

    def _poke(self, action: Poke) -> Observation:
        t, code = self._precheck(action.target[None], action.direction[None])
        if np.isfinite(t[0]):
            return Observation(status="infeasible",
                               message=obstruction_reason(int(code[0]), executed=False))
        obs = self.probe.execute(action)
        if obs.status in ("error", "infeasible"):
            return obs
        blocked, code, free, clearance = self._postcheck(obs, action.target, action.direction,
                                                     poke=True)
        if not blocked:
            return obs
        return Observation(free_space=free, free_space_clearance=clearance, status="infeasible",
                           message=obstruction_reason(code, executed=True))

    def _outside(self, contacts) -> np.ndarray:
        """(k,) bool: contacts clear of every box grown by clearance and above the table."""
        t, _ = first_obstruction(contacts, np.broadcast_to([0.0, 0.0, 1.0], contacts.shape),
                                 0.0, 0.0, self.boxes, self.table_z, self.clearance)
        return ~np.isfinite(t)

    def _slide(self, action: Slide) -> Observation:
        wp, dirs = action.waypoints, action.directions
        t, code = self._precheck(wp, dirs)
        free_wp = ~np.isfinite(t)
        notes = []
        if not np.all(free_wp):
            reasons = sorted({obstruction_reason(int(c), executed=False) for c in code[~free_wp]})
            notes.append(f"dropped {int(np.sum(~free_wp))} of {len(wp)} waypoints "
                         f"({', '.join(reasons)})")
        if not np.any(free_wp):
            return Observation(status="infeasible", message="; ".join(notes))
        # runs of consecutive free waypoints
        edges = np.diff(np.concatenate([[0], free_wp.astype(np.int8), [0]]))
        runs = list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))
        contacts, free, clearance = [], [], []
        extras = {"contact_normals": [], "contact_forces": []}  # optional per-contact data
        obstructed = not np.all(free_wp)
        for i, j in runs:
            obs = self.probe.execute(Slide(wp[i:j], dirs[i:j]))
            if obs.status in ("error", "infeasible"):
                if len(runs) == 1:
                    return obs
                notes.append(f"run {i}-{j - 1}: {obs.status} ({obs.message})")
                obstructed = True
                continue
            if obs.message:
                notes.append(obs.message)
            blocked, code, f, c = self._postcheck(obs, wp[i], dirs[i], poke=False)
            free.append(f)
            clearance.append(c)
            if blocked:
                notes.append(f"run {i}-{j - 1}: {obstruction_reason(code, executed=True)}, "
                             "its contacts dropped")
                obstructed = True
                continue
            ok = self._outside(obs.contacts)
            if not np.all(ok):
                notes.append(f"{int(np.sum(~ok))} contact(s) on the gripper or table removed")
                obstructed = True
            contacts.append(obs.contacts[ok])
            for key in list(extras):
                data = getattr(obs, key, None)
                if extras[key] is not None:
                    extras[key] = None if data is None else [*extras[key], np.asarray(data)[ok]]
        cts = np.concatenate(contacts) if contacts else np.zeros((0, 3))
        status = "contact" if len(cts) else ("infeasible" if obstructed else "no_contact")
        return Observation(
            contacts=cts,
            free_space=np.concatenate(free) if free else np.zeros((0, 3)),
            free_space_clearance=np.concatenate(clearance) if clearance else np.zeros(0),
            status=status, message="; ".join(notes),
            **{k: np.concatenate(v) for k, v in extras.items() if v})
