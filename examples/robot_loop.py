"""Drive gpatlas from a robot loop, using only ``propose()`` / ``observe()``.

The "robot" here is a tiny class backed by the simulator (a ray cast against a mesh stands in
for moving a finger until its force sensor trips). Replace ``SimulatedRobot.execute`` with your
robot's motion code: the explorer never sees the mesh, only the initial cloud and the
observations. See ``docs/robot.md`` for the action and observation formats.

Run::

    python examples/robot_loop.py --out /tmp/robot_run --touches 10
    python examples/robot_loop.py --out /tmp/robot_run --touches 10 --resume   # after a crash
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gpatlas.actions import Observation, Poke, Probe, Slide
from gpatlas.explore.loop import Explorer, StopCriteria
from gpatlas.explore.session import FILENAME
from gpatlas.explore.strategies import make_strategy
from gpatlas.perception.clean import clean_cloud
from gpatlas.sim.camera import DepthCamera
from gpatlas.sim.objects import make_object
from gpatlas.sim.raycast import RayCaster


class SimulatedRobot:
    """A robot with a rigid finger and a contact sensor, in its own base frame (metres).

    For every point of an action it moves the fingertip to ``start = point - approach *
    direction``, then along ``direction`` for at most ``approach + overshoot`` until contact.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The object (only this class sees it).
    approach, overshoot, spacing : float
        Metres: start distance before the target, travel past it, free-space point spacing.
    table_z : float
        The finger may not go below this height: targets below are infeasible.
    """

    name = "simulated-robot"

    def __init__(self, mesh, approach=0.05, overshoot=0.1, spacing=0.01, table_z=0.002):
        self.caster = RayCaster(mesh)
        self.approach = approach
        self.overshoot = overshoot
        self.spacing = spacing
        self.table_z = table_z

    def _move(self, point, direction):
        """One guarded move: (contact or None, normal or None, free points, clearances)."""
        start = point - self.approach * direction
        travel = self.approach + self.overshoot
        t, hit, face = self.caster.first_hits(start[None], direction[None], travel)
        stop = t[0] if face[0] >= 0 else travel
        # free space: fingertip positions before the stop, and how far the tip went from each
        s = np.arange(0.0, stop - self.spacing + 1e-12, self.spacing)
        free, clearance = start + s[:, None] * direction, stop - s
        if face[0] < 0:
            return None, None, free, clearance
        normal = self.caster.face_normals[face[0]]
        if normal @ direction > 0:  # report the normal facing the finger
            normal = -normal
        return hit[0], normal, free, clearance

    def execute(self, action: Poke | Slide) -> Observation:
        if isinstance(action, Poke):
            points, directions = action.target[None], action.direction[None]
        else:
            points, directions = action.waypoints, action.directions
        reachable = points[:, 2] >= self.table_z
        if not np.any(reachable):
            return Observation.failed("infeasible", "every target is below the table")
        points, directions = points[reachable], directions[reachable]
        contacts, normals, free, clearance = [], [], [], []
        for i, (p, d) in enumerate(zip(points, directions, strict=True)):
            c, n, f, cl = self._move(p, d)
            if i == 0:  # a slide stays on the surface after the first contact
                free, clearance = f, cl
            if c is not None:
                contacts.append(c)
                normals.append(n)
        if not contacts:
            return Observation(free_space=free, free_space_clearance=clearance,
                               status="no_contact")
        return Observation(contacts=np.array(contacts), contact_normals=np.array(normals),
                           contact_forces=np.full(len(contacts), 1.0), free_space=free,
                           free_space_clearance=clearance, status="contact")


def main(out=None, touches: int = 10, seed: int = 0, object_name: str = "mug",
         resume: bool = False):
    """Explore ``object_name`` with the simulated robot; returns the ExplorationResult."""
    mesh = make_object(object_name)
    robot = SimulatedRobot(mesh)
    assert isinstance(robot, Probe)  # the protocol the simulated probes implement too
    log = None if out is None else Path(out) / FILENAME
    strategy = make_strategy("atlas-slide")
    stop = StopCriteria(tolerance_m=0.005, max_touches=touches)  # the default goal: 5 mm
    if resume:
        explorer = Explorer.resume(log, strategy, stop=stop)
    else:
        # 1. the initial view (a depth camera on the robot), cleaned: outliers, units, size
        raw = DepthCamera().capture(mesh, np.random.default_rng(seed))
        cloud, report = clean_cloud(raw)
        print(f"initial cloud: {report.n_out} of {report.n_in} points kept")
        if log is not None:
            log.parent.mkdir(parents=True, exist_ok=True)
        explorer = Explorer(strategy, stop=stop, rng=seed).start(cloud, log=log)
    # 2. the loop: the explorer proposes, the robot executes, the explorer observes
    while (action := explorer.propose()) is not None:
        try:
            observation = robot.execute(action)
        except Exception as err:  # a driver failure is an observation too
            observation = Observation.failed("error", f"{type(err).__name__}: {err}")
        record = explorer.observe(observation)  # committed to the log, then the model update
        print(f"touch {record.index}: {action.kind}, {observation.status}, "
              f"{observation.n_contacts} contact(s), flagged={record.extra['contradicts_model']}")
    explorer.close()
    result = explorer.result()
    print(f"stopped: {result.stop_reason} after {result.touches} touches "
          f"({result.contacts} contacts, {result.n_points} training points)")
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="run folder for the session log")
    parser.add_argument("--touches", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--object", default="mug")
    parser.add_argument("--resume", action="store_true", help="continue the log in --out")
    args = parser.parse_args()
    main(args.out, args.touches, args.seed, args.object, args.resume)
