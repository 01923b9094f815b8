"""PointCloud2 from real ROS bags written with rosbags itself: ROS 2 sqlite3 and MCAP, ROS 1;
float32 and float64 fields, organised clouds with NaN, padding, byte order (issue #13, §2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

rosbags = pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from gpatlas.cli import app  # noqa: E402
from gpatlas.perception.rosbag import read_bag_cloud  # noqa: E402
from gpatlas.perception.sensor import read_sensor_cloud  # noqa: E402

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
MSGTYPE = "sensor_msgs/msg/PointCloud2"


def cloud_message(store, points, *, width, height, dtype="<f4", pad=0, row_pad=0,
                  frame_id="camera_depth_optical_frame", stamp=(12, 500), rgb=True):
    """A PointCloud2 of ``points`` (height*width, 3) with x, y, z of ``dtype`` (any byte
    order), optionally an rgb field after them, ``pad`` bytes per point, ``row_pad`` per row."""
    t = store.types
    dt = np.dtype(dtype)
    size = dt.itemsize
    datatype = {"f4": 7, "f8": 8}[dt.kind + str(size)]
    fields = [t["sensor_msgs/msg/PointField"](name=c, offset=i * size, datatype=datatype,
                                               count=1) for i, c in enumerate("xyz")]
    step = 3 * size
    if rgb:
        fields.append(t["sensor_msgs/msg/PointField"](name="rgb", offset=step, datatype=7,
                                                      count=1))
        step += 4
    step += pad
    row = width * step + row_pad
    data = np.zeros((height, row), dtype=np.uint8)
    xyz = np.asarray(points, dtype=dt).reshape(height, width, 3)
    for r in range(height):
        for k in range(width):
            data[r, k * step:k * step + 3 * size] = np.frombuffer(xyz[r, k].tobytes(),
                                                                  dtype=np.uint8)
    header_kw = {"stamp": t["builtin_interfaces/msg/Time"](sec=stamp[0], nanosec=stamp[1]),
                 "frame_id": frame_id}
    if "seq" in t["std_msgs/msg/Header"].__dataclass_fields__:
        header_kw["seq"] = 0
    return t["sensor_msgs/msg/PointCloud2"](
        header=t["std_msgs/msg/Header"](**header_kw), height=height, width=width,
        fields=fields, is_bigendian=dt.byteorder == ">", point_step=step, row_step=row,
        data=data.reshape(-1), is_dense=False)


def organised(seed=0, width=16, height=12, valid=120):
    """A 5 cm sphere's visible cap seen by an organised camera (NaN where no depth)."""
    rng = np.random.default_rng(seed)
    pts = np.full((width * height, 3), np.nan)
    d = rng.normal(size=(valid, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:, 2] = -np.abs(d[:, 2])
    pts[rng.choice(width * height, valid, replace=False)] = 0.05 * d + [0.1, 0.0, 0.6]
    return pts


def write_ros2(folder: Path, messages, storage=StoragePlugin.SQLITE3, other_topic=False):
    with Writer2(folder, version=9, storage_plugin=storage) as w:
        conn = w.add_connection("/camera/depth/points", MSGTYPE, typestore=ROS2)
        for i, msg in enumerate(messages):
            w.write(conn, 1000 + i, ROS2.serialize_cdr(msg, MSGTYPE))
        if other_topic:
            conn2 = w.add_connection("/other/points", MSGTYPE, typestore=ROS2)
            w.write(conn2, 5000, ROS2.serialize_cdr(messages[0], MSGTYPE))
            text = ROS2.types["std_msgs/msg/String"](data="hello")
            conn3 = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ROS2)
            w.write(conn3, 6000, ROS2.serialize_cdr(text, "std_msgs/msg/String"))
    return folder


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP],
                         ids=["sqlite3", "mcap"])
@pytest.mark.parametrize("dtype", ["<f4", "<f8", ">f4"])
def test_ros2_bags_round_trip(tmp_path, storage, dtype):
    pts = organised()
    msg = cloud_message(ROS2, pts, width=16, height=12, dtype=dtype, pad=2, row_pad=3)
    bag = write_ros2(tmp_path / "bag", [msg], storage)
    files = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    for path in (bag, files[0]):  # the folder or its storage file
        cloud = read_bag_cloud(path)
        assert cloud.frame_id == "camera_depth_optical_frame"
        assert (cloud.width, cloud.height, cloud.topic) == (16, 12, "/camera/depth/points")
        assert cloud.stamp_ns == 12 * 10**9 + 500
        expected = pts.astype(np.dtype(dtype)).astype(float)
        np.testing.assert_array_equal(cloud.points, expected)  # NaN rows in place


def test_ros1_bag_round_trip(tmp_path):
    pts = organised(seed=1)
    msg = cloud_message(ROS1, pts, width=16, height=12, dtype="<f8", rgb=False)
    path = tmp_path / "old.bag"
    with Writer1(path) as w:
        conn = w.add_connection("/kinect/points", MSGTYPE, typestore=ROS1)
        w.write(conn, 10, ROS1.serialize_ros1(msg, MSGTYPE))
    cloud = read_bag_cloud(path)
    assert cloud.frame_id == "camera_depth_optical_frame" and cloud.topic == "/kinect/points"
    np.testing.assert_array_equal(cloud.points, pts)


def test_index_time_and_topic_choose_the_message(tmp_path):
    msgs = [cloud_message(ROS2, organised(seed=s), width=16, height=12, stamp=(10 + s, 0),
                          frame_id=f"f{s}") for s in range(3)]
    bag = write_ros2(tmp_path / "bag", msgs, other_topic=True)
    with pytest.raises(ValueError, match=r"2 PointCloud2 topics \(/camera/depth/points, "
                       r"/other/points\): give --topic"):
        read_bag_cloud(bag)
    topic = "/camera/depth/points"
    assert read_bag_cloud(bag, topic).frame_id == "f0"
    assert read_bag_cloud(bag, topic, index=-1).frame_id == "f2"
    assert read_bag_cloud(bag, topic, time=11.2).frame_id == "f1"
    with pytest.raises(ValueError, match=r"--index 3 out of range: .* has 3 messages"):
        read_bag_cloud(bag, topic, index=3)
    with pytest.raises(ValueError, match=r"no topic '/nope'; PointCloud2 topics"):
        read_bag_cloud(bag, "/nope")
    with pytest.raises(ValueError, match=r"'/chatter' is std_msgs/msg/String"):
        read_bag_cloud(bag, "/chatter")


def test_a_bag_cloud_is_cleaned_like_a_file(tmp_path):
    pts = organised()
    bag = write_ros2(tmp_path / "bag", [cloud_message(ROS2, pts, width=16, height=12)])
    sensor = read_sensor_cloud(bag)
    assert sensor.cleaning.n_in == 192 and sensor.cleaning.nonfinite == 72
    assert len(sensor.points) == 120 and sensor.frame_id == "camera_depth_optical_frame"
    assert sensor.source["topic"] == "/camera/depth/points"
    mm = write_ros2(tmp_path / "mm", [cloud_message(ROS2, pts * 1000, width=16, height=12)])
    with pytest.raises(ValueError, match="--units mm"):
        read_sensor_cloud(mm)
    np.testing.assert_allclose(read_sensor_cloud(mm, "mm").points, sensor.points, rtol=1e-6)


def test_not_a_bag_is_one_line(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"junk")
    with pytest.raises(ValueError, match=r"metadata\.yaml"):
        read_bag_cloud(tmp_path / "x.mcap")
    (tmp_path / "y.bag").write_bytes(b"junk")
    with pytest.raises(ValueError, match=r"y\.bag: cannot read the ROS bag"):
        read_bag_cloud(tmp_path / "y.bag")


def test_plan_from_a_bag_records_the_frame(tmp_path):
    bag = write_ros2(tmp_path / "bag", [cloud_message(ROS2, organised(valid=150), width=16,
                                                      height=12)], StoragePlugin.MCAP)
    mcap = next(bag.glob("*.mcap"))
    result = CliRunner().invoke(app, ["plan", "--cloud", str(mcap), "--topic",
                                      "/camera/depth/points", "--index", "0", "--out",
                                      str(tmp_path / "plan.json")])
    assert result.exit_code == 0, result.output
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["frame_id"] == "camera_depth_optical_frame"
    assert plan["cloud"]["source"]["topic"] == "/camera/depth/points"
    assert plan["cloud"]["cleaning"]["nonfinite"] == 192 - 150


def test_explore_from_a_bag_records_the_frame_also_when_resumed(tmp_path):
    # A simulated run whose initial cloud is a real camera's (here a bag of a 5 cm sphere's
    # cap, explored on a 5 cm sphere mesh placed where the cloud is)
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    sphere.apply_translation([0.1, 0.0, 0.6])
    mesh = tmp_path / "sphere.stl"
    sphere.export(mesh)
    bag = write_ros2(tmp_path / "bag", [cloud_message(ROS2, organised(valid=150), width=16,
                                                      height=12, frame_id="head_camera")])
    out = tmp_path / "run"
    args = ["explore", "--mesh", str(mesh), "--initial-cloud", str(bag), "--strategy",
            "random", "--max-touches", "1", "--history-resolution", "0", "--no-report",
            "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert json.loads((out / "result.json").read_text())["frame_id"] == "head_camera"
    (out / "result.json").unlink()  # as if interrupted before the result was written
    resumed = CliRunner().invoke(app, ["explore", "--resume", str(out)])
    assert resumed.exit_code == 0, resumed.output
    data = json.loads((out / "result.json").read_text())
    assert data["frame_id"] == "head_camera" and data["touches"] == 1
