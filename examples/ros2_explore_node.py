"""A ROS 2 node that turns a camera's cloud into touches and logs what the robot felt.

Topics (all JSON in ``std_msgs/String``, so that no custom message package is needed):

* subscribes ``cloud`` (``sensor_msgs/PointCloud2``): the first message starts the session
  (NaN pixels, duplicates and outliers are dropped, as ``gpatlas plan`` does);
* publishes ``action``: the next touch, ``{"frame_id": ..., "touch": k, "action":
  Poke/Slide.to_dict()}`` (``"kind"``, ``"target"``/``"waypoints"``, ``"direction"``/
  ``"directions"``: metres, in the cloud's frame; directions point *into* the object), or
  ``{"done": true, "stop_reason": ...}`` when exploration is over;
* subscribes ``observation``: what the robot felt for the last action, as
  ``Observation.to_dict()`` (``contacts``, ``free_space``, ``free_space_clearance``,
  ``status``, ...), in the same frame; a refused reading is answered on ``action`` with
  ``{"refused": "<why>", ...}`` and the same action again.

Every touch is committed to ``<log_dir>/session.sqlite`` before the model is updated; restart
the node with the same ``log_dir`` to resume, and run ``gpatlas surface LOG_DIR --out
surface.ply`` or ``gpatlas report LOG_DIR`` afterwards. Run it (in a sourced ROS 2
workspace)::

    python examples/ros2_explore_node.py --ros-args -p log_dir:=/tmp/run \\
        -r cloud:=/camera/depth/points

:class:`ExplorationBridge` holds all of the logic and needs no ROS (it is what the tests run);
:func:`main` is the thin rclpy node around it, which needs a ROS 2 install.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gpatlas.actions import Observation
from gpatlas.explore.loop import Explorer, RefusedObservation
from gpatlas.explore.session import FILENAME
from gpatlas.explore.strategies import make_strategy
from gpatlas.perception.clean import clean_cloud
from gpatlas.perception.io import UNIT_SCALE
from gpatlas.perception.rosbag import pointcloud2_points
from gpatlas.presets import get_preset


class ExplorationBridge:
    """The node's logic: cloud message in, action JSON out, observation JSON in.

    Parameters
    ----------
    log_dir : str or Path
        Run folder of the session log (resumed if it holds one).
    preset, strategy : str
    seed : int
    max_touches : int or None
        Default: the preset's.
    units : {"m", "mm"}
        Units of the cloud and of the observations' coordinates.
    """

    def __init__(self, log_dir, preset: str = "default", strategy: str = "atlas-slide",
                 seed: int = 0, max_touches: int | None = None, units: str = "m"):
        self.log = Path(log_dir) / FILENAME
        self.preset = get_preset(preset)
        self.strategy = make_strategy(strategy, self.preset.atlas)
        self.stop = self.preset.stop if max_touches is None else \
            self.preset.stop.with_(max_touches=max_touches)
        self.seed, self.scale = seed, UNIT_SCALE[units]
        self.explorer = None
        self.frame_id = None
        if self.log.is_file():  # a restarted node continues its session
            self.explorer = Explorer.resume(self.log, self.strategy, self.preset.gp, self.stop,
                                            self.preset.explorer)
            self.frame_id = self.explorer.session_.meta().get("frame_id")

    @property
    def started(self) -> bool:
        return self.explorer is not None

    def on_cloud(self, msg) -> str | None:
        """Start the session from the first cloud; the first action's JSON (None if the
        session had started already: later clouds are ignored)."""
        if self.started:
            return None
        raw = pointcloud2_points(msg, "cloud") * self.scale
        cloud, report = clean_cloud(raw, name="cloud")
        self.frame_id = str(msg.header.frame_id)
        self.log.parent.mkdir(parents=True, exist_ok=True)
        self.explorer = Explorer(self.strategy, self.preset.gp, self.stop,
                                 self.preset.explorer, rng=self.seed).start(
            cloud, log=self.log, log_meta={"frame_id": self.frame_id,
                                           "cleaning": report.to_dict()})
        return self._next()

    def on_observation(self, text: str) -> str:
        """Observe what the robot felt (``Observation.to_dict()`` JSON, in the cloud's units
        and frame); the next action's JSON."""
        if not self.started:
            return json.dumps({"refused": "no cloud received yet: no action is pending"})
        try:
            data = json.loads(text)
            for key in ("contacts", "free_space"):
                if key in data:
                    data[key] = (np.asarray(data[key], dtype=float).reshape(-1, 3)
                                 * self.scale).tolist()
            if "free_space_clearance" in data:
                data["free_space_clearance"] = (np.asarray(data["free_space_clearance"],
                                                           dtype=float) * self.scale).tolist()
            self.explorer.observe(Observation.from_dict(data))
        except (ValueError, TypeError, KeyError, RefusedObservation) as err:
            # RefusedObservation: nothing changed; anything else: the JSON was unusable
            return self._next(refused=f"{type(err).__name__}: {err}")
        return self._next()

    def _next(self, refused: str | None = None) -> str:
        action = self.explorer.propose()
        reply = {"frame_id": self.frame_id, "touch": len(self.explorer.records_)}
        if refused is not None:
            reply["refused"] = refused
        if action is None:
            self.explorer.close()
            return json.dumps({**reply, "done": True,
                               "stop_reason": self.explorer.stop_reason_})
        d = action.to_dict()
        for key in ("target", "waypoints"):  # back to the cloud's units
            if key in d:
                d[key] = (np.asarray(d[key]) / self.scale).tolist()
        return json.dumps({**reply, "action": d})

    def close(self) -> None:
        if self.explorer is not None:
            self.explorer.close()


def main(args=None) -> None:  # pragma: no cover - needs a ROS 2 install
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    class ExploreNode(Node):
        def __init__(self):
            super().__init__("gpatlas_explore")
            p = {name: self.declare_parameter(name, default).value for name, default in (
                ("log_dir", "gpatlas_run"), ("preset", "default"),
                ("strategy", "atlas-slide"), ("seed", 0), ("max_touches", -1),
                ("units", "m"))}
            self.bridge = ExplorationBridge(
                p["log_dir"], p["preset"], p["strategy"], int(p["seed"]),
                None if int(p["max_touches"]) < 0 else int(p["max_touches"]), p["units"])
            self.actions = self.create_publisher(String, "action", 10)
            self.create_subscription(PointCloud2, "cloud", self.on_cloud, 1)
            self.create_subscription(String, "observation", self.on_observation, 10)
            if self.bridge.started:  # resumed: say what to do next
                self.publish(self.bridge._next())

        def publish(self, text):
            self.actions.publish(String(data=text))
            self.get_logger().info(text[:200])

        def on_cloud(self, msg):
            reply = self.bridge.on_cloud(msg)
            if reply is not None:
                self.publish(reply)

        def on_observation(self, msg):
            self.publish(self.bridge.on_observation(msg.data))

    rclpy.init(args=args)
    node = ExploreNode()
    try:
        rclpy.spin(node)
    finally:
        node.bridge.close()
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":  # pragma: no cover
    main()
