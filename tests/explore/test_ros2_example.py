"""The ROS 2 example node's logic, without ROS: a PointCloud2 in, touches out, observations
logged through propose()/observe(), a refused reading answered, a restart resumed."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest

from gpatlas.actions import action_from_dict
from gpatlas.explore.session import FILENAME, SessionLog
from gpatlas.sim.camera import DepthCamera
from gpatlas.sim.objects import make_object
from gpatlas.sim.probe import RayProbe

get_typestore = pytest.importorskip("rosbags.typesys").get_typestore
Stores = pytest.importorskip("rosbags.typesys").Stores

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "ros2_explore_node.py"


def cloud_msg(points, frame_id="camera_depth_optical_frame"):
    """A PointCloud2 as rclpy would deliver it (the rosbags types have the same fields)."""
    t = get_typestore(Stores.ROS2_HUMBLE).types
    pts = np.asarray(points, dtype="<f4")
    fields = [t["sensor_msgs/msg/PointField"](name=c, offset=4 * i, datatype=7, count=1)
              for i, c in enumerate("xyz")]
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                      frame_id=frame_id)
    return t["sensor_msgs/msg/PointCloud2"](
        header=header, height=1, width=len(pts), fields=fields, is_bigendian=False,
        point_step=12, row_step=12 * len(pts), data=pts.view(np.uint8).reshape(-1),
        is_dense=False)


@pytest.fixture(scope="module")
def example():
    return runpy.run_path(str(EXAMPLE))  # __name__ is not "__main__": no ROS is started


def test_the_node_logic_explores_and_logs(tmp_path, example):
    mug = make_object("mug")
    cloud = DepthCamera().capture(mug, np.random.default_rng(0))
    with_nan = np.vstack([cloud, np.full((50, 3), np.nan)])  # missing depth pixels
    robot = RayProbe(mug)
    bridge = example["ExplorationBridge"](tmp_path, strategy="random", max_touches=3)
    reply = json.loads(bridge.on_cloud(cloud_msg(with_nan)))
    assert reply["frame_id"] == "camera_depth_optical_frame" and reply["touch"] == 0
    assert bridge.on_cloud(cloud_msg(cloud)) is None  # later clouds are ignored
    # a glitch: refused, nothing logged, the same action again
    action = reply["action"]
    bad = json.loads(bridge.on_observation(json.dumps({"contacts": [[1e4, 0.0, 0.0]]})))
    assert "max_reach" in bad["refused"] and bad["action"] == action and bad["touch"] == 0
    bad = json.loads(bridge.on_observation("{not json"))
    assert "refused" in bad and bad["action"] == action
    touches = 0
    while "action" in reply:
        obs = robot.execute(action_from_dict(reply["action"]))
        reply = json.loads(bridge.on_observation(json.dumps(obs.to_dict())))
        touches += 1
    assert reply["done"] and reply["stop_reason"] == "max_touches" and touches == 3
    with SessionLog.open(tmp_path / FILENAME) as log:
        assert len(log) == 3 and len(log.refused()) == 1
        assert log.meta()["frame_id"] == "camera_depth_optical_frame"
        assert log.initial_cloud().shape == (len(cloud), 3)  # the NaN pixels were dropped


def test_a_restarted_node_resumes_its_session(tmp_path, example):
    mug = make_object("mug")
    cloud = DepthCamera().capture(mug, np.random.default_rng(1))
    robot = RayProbe(mug)
    first = example["ExplorationBridge"](tmp_path, strategy="random", max_touches=3)
    reply = json.loads(first.on_cloud(cloud_msg(cloud)))
    obs = robot.execute(action_from_dict(reply["action"]))
    first.on_observation(json.dumps(obs.to_dict()))
    first.close()  # the node stops
    again = example["ExplorationBridge"](tmp_path, strategy="random", max_touches=3)
    assert again.started and len(again.explorer.records_) == 1
    assert again.frame_id == "camera_depth_optical_frame"
    again.close()


def test_millimetre_units(tmp_path, example):
    mug = make_object("mug")
    cloud = DepthCamera().capture(mug, np.random.default_rng(2))
    bridge = example["ExplorationBridge"](tmp_path, strategy="random", max_touches=1,
                                          units="mm")
    reply = json.loads(bridge.on_cloud(cloud_msg(cloud * 1000)))
    target = np.asarray(reply["action"]["target"])
    assert np.linalg.norm(target - cloud.mean(axis=0) * 1000) < 200  # millimetres
    bridge.close()
