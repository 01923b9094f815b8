"""Obstruction geometry of the in-hand scene: where a probe's swept line first enters the
gripper or the table, and which surface points a probe could touch at all.

The probe's *swept line* is its tip path plus a tool body of ``tool_length`` behind the tip.
A spherical tip is handled by checking its centre line against obstacles grown by the tip
radius. Obstacles are the gripper boxes grown by a margin on every side, and the half-space
below ``table_z`` + margin (the table is treated as an infinite plane). The check is exact (a
slab test per box).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gpatlas._validate import as_points, positive
from gpatlas.geometry import OrientedBox

__all__ = ["TABLE", "check_boxes", "first_obstruction", "obstruction_reason", "reachable_mask"]

#: ``first_obstruction`` obstacle code of the table (box obstacles are 0, 1, ...).
TABLE = -2
#: Direction components below this are treated as zero in the slab test.
_TINY = 1e-15


def first_obstruction(origins, directions, t_start, t_end, boxes: Sequence[OrientedBox],
                      table_z: float, margin: float):
    """Where each line segment first enters an obstacle.

    Segment ``i`` is ``origins[i] + t * directions[i]`` for ``t`` in
    ``[t_start[i], t_end[i]]``. Obstacles: every box grown by ``margin`` on each side (its
    size + 2 margin) and the half-space ``z < table_z + margin``. Exact slab test.

    Parameters
    ----------
    origins, directions : (n, 3) float
        Directions need not be unit (``t`` is in units of their length).
    t_start, t_end : float or (n,) float
    boxes : sequence of OrientedBox
    table_z : float or None
        None: no table.
    margin : float
        >= 0.

    Returns
    -------
    t_hit : (n,) float
        Entry parameter (``t_start`` if the segment starts inside), ``inf`` when free.
    obstacle : (n,) int
        Index of the box entered first, :data:`TABLE` (-2) for the table, -1 when free.
    """
    o = as_points(origins, "origins")
    d = as_points(directions, "directions")
    if o.shape != d.shape:
        raise ValueError(f"origins {o.shape} and directions {d.shape} must have the same shape")
    margin = positive(margin, "margin", allow_zero=True)
    n = o.shape[0]
    t0 = np.broadcast_to(np.asarray(t_start, dtype=float), (n,))
    t1 = np.broadcast_to(np.asarray(t_end, dtype=float), (n,))
    best = np.full(n, np.inf)
    which = np.full(n, -1, dtype=np.int64)
    for i, box in enumerate(boxes):
        lo = (o - box.center) @ box.rotation
        dl = d @ box.rotation
        dl = np.where(np.abs(dl) < _TINY, np.where(dl < 0, -_TINY, _TINY), dl)
        half = box.size / 2 + margin
        ta, tb = (-half - lo) / dl, (half - lo) / dl
        near = np.max(np.minimum(ta, tb), axis=1)
        far = np.min(np.maximum(ta, tb), axis=1)
        entry = np.maximum(near, t0)
        hit = entry <= np.minimum(far, t1)
        closer = hit & (entry < best)
        best[closer], which[closer] = entry[closer], i
    if table_z is not None:
        zt = float(table_z) + margin
        z0 = o[:, 2] + t0 * d[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            cross = np.where(d[:, 2] < 0, (zt - o[:, 2]) / d[:, 2], np.inf)
        entry = np.where(z0 < zt, t0, cross)
        hit = (entry >= t0) & (entry <= t1)
        closer = hit & (entry < best)
        best[closer], which[closer] = entry[closer], TABLE
    return best, which


def obstruction_reason(code: int, executed: bool) -> str:
    """Message for obstacle ``code`` (:func:`first_obstruction`), before or during execution."""
    if code == TABLE:
        return "touched the table" if executed else "below the table"
    return f"touched gripper box {code}" if executed else f"obstructed by gripper box {code}"


def check_boxes(boxes) -> tuple[OrientedBox, ...]:
    boxes = tuple(boxes)
    if not all(isinstance(b, OrientedBox) for b in boxes):
        raise TypeError("boxes must be OrientedBox instances")
    return boxes


def reachable_mask(points, boxes: Sequence[OrientedBox], table_z: float, approach_dirs,
                   approach_distance: float, *, clearance: float = 0.005,
                   tool_length: float = 0.05, tip_radius: float = 0.0) -> np.ndarray:
    """Which surface points a probe could touch along the given approach directions.

    A point ``p`` with unit approach direction ``d`` (into the object: the negative outward
    normal) is reachable when the probe's swept line — tip from ``p - approach_distance d``
    to ``p`` plus the ``tool_length`` body behind it — stays clear of the boxes grown by
    ``clearance`` and above ``table_z + clearance`` (the same test as the pre-check of
    :class:`~gpatlas.sim.obstructed.ObstructedProbe`). Self-occlusion by the object is not
    considered.

    Parameters
    ----------
    points : (n, 3) float
    boxes : sequence of OrientedBox
    table_z : float or None
    approach_dirs : (n, 3) float
    approach_distance : float
    clearance, tool_length, tip_radius : float

    Returns
    -------
    (n,) bool
    """
    pts = as_points(points, "points")
    d = as_points(approach_dirs, "approach_dirs")
    if d.shape != pts.shape:
        raise ValueError(f"approach_dirs {d.shape} must match points {pts.shape}")
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError("approach_dirs contains zero-length vectors")
    d = d / norms
    dist = positive(approach_distance, "approach_distance")
    r = positive(tip_radius, "tip_radius", allow_zero=True)
    margin = positive(clearance, "clearance", allow_zero=True) + r
    starts = pts - (dist + r) * d
    t, _ = first_obstruction(starts, d, -positive(tool_length, "tool_length", allow_zero=True),
                             dist, check_boxes(boxes), table_z, margin)
    return ~np.isfinite(t)
