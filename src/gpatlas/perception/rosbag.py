"""``sensor_msgs/PointCloud2`` messages from ROS bags, without ROS.

Read with the pure-Python ``rosbags`` library (the ``ros`` extra: ``pip install
gpatlas[ros]``): ROS 2 bags (a folder with ``metadata.yaml`` and its sqlite3 ``.db3`` or
``.mcap`` files; either file may be named, its folder is read) and ROS 1 ``.bag`` files.

A message's cloud is decoded from its ``fields``: ``x``, ``y`` and ``z`` of any numeric type
(FLOAT32 and FLOAT64 as cameras write them, integer types too), at their offsets within
``point_step``, rows of ``row_step`` bytes (row padding skipped), either byte order; organised
(``height > 1``, NaN where there is no depth) or not. Every point is returned, NaN included:
:func:`gpatlas.perception.sensor.read_sensor_cloud` drops and counts the invalid ones.

Frames: the points are in the message's ``header.frame_id`` (:attr:`BagCloud.frame_id`), which
is recorded with every plan; no transform is applied.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["POINTCLOUD2", "BagCloud", "pointcloud2_points", "read_bag_cloud"]

#: The message type read (ROS 2 spelling; a ROS 1 bag's ``sensor_msgs/PointCloud2`` too).
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
#: ``sensor_msgs/PointField`` datatypes and their numpy types.
_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


@dataclass(frozen=True, eq=False)
class BagCloud:
    """One PointCloud2 message of a bag.

    Attributes
    ----------
    points : (n, 3) float
        Every point (height × width of them), NaN/inf included, in the file's units.
    frame_id : str
    stamp_ns : int
        The header stamp, nanoseconds.
    topic, msgtype : str
    index : int
        The message's position on the topic (0 = first).
    width, height : int
    """

    points: np.ndarray
    frame_id: str
    stamp_ns: int
    topic: str
    msgtype: str
    index: int
    width: int
    height: int

    def source(self) -> dict:
        """What identifies the message (JSON-able)."""
        return {"topic": self.topic, "index": self.index, "stamp_ns": self.stamp_ns,
                "msgtype": self.msgtype, "width": self.width, "height": self.height}


def pointcloud2_points(msg, name: str = "PointCloud2") -> np.ndarray:
    """The (height × width, 3) float x, y, z of a deserialised ``PointCloud2`` message."""
    fields = {f.name: f for f in msg.fields}
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise ValueError(f"{name}: no field(s) {missing}; fields are {list(fields)}")
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for c in "xyz":
        f = fields[c]
        if f.datatype not in _DATATYPES:
            raise ValueError(f"{name}: field {c!r} has unknown datatype {f.datatype}")
        names.append(c)
        formats.append(order + _DATATYPES[f.datatype])
        offsets.append(int(f.offset))
    step, width, height = int(msg.point_step), int(msg.width), int(msg.height)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                      "itemsize": step})
    if max(o + np.dtype(t).itemsize for o, t in zip(offsets, formats, strict=True)) > step:
        raise ValueError(f"{name}: x/y/z offsets exceed point_step {step}")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    row = int(msg.row_step)
    if row < width * step or len(data) < height * row - (row - width * step):
        raise ValueError(f"{name}: {len(data)} data bytes for {height} rows of {row} bytes "
                         f"({width} points of {step} bytes)")
    rows = [np.frombuffer(data[r * row: r * row + width * step].tobytes(), dtype=dtype)
            for r in range(height)]
    cloud = np.concatenate(rows) if rows else np.zeros(0, dtype=dtype)
    return np.column_stack([cloud["x"], cloud["y"], cloud["z"]]).astype(float)


def _bag_paths(path: Path) -> list[Path]:
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise ValueError(f"{path}: a folder but not a ROS 2 bag (no metadata.yaml)")
        return [path]
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if path.suffix.lower() == ".bag":
        return [path]
    if (path.parent / "metadata.yaml").is_file():  # a ROS 2 bag's storage file
        return [path.parent]
    raise ValueError(f"{path}: a ROS 2 bag is read from its folder, which needs the "
                     "metadata.yaml `ros2 bag record` writes beside the file")


def read_bag_cloud(path, topic: str | None = None, index: int | None = None,
                   time: float | None = None) -> BagCloud:
    """One ``PointCloud2`` message of a bag (see the module docstring).

    Parameters
    ----------
    path : str or Path
        A ROS 2 bag folder, one of its ``.db3``/``.mcap`` files, or a ROS 1 ``.bag``.
    topic : str, optional
        Needed when the bag has several PointCloud2 topics.
    index : int, optional
        The message's position on the topic (negative: from the end). Default 0.
    time : float, optional
        Instead of ``index``: the message whose header stamp is nearest this time (seconds).

    Raises
    ------
    ValueError
        One line: not a bag, no such topic (the PointCloud2 topics are listed), index out of
        range, a message that is not a readable cloud.
    """
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise ValueError("reading ROS bags needs the 'ros' extra: pip install "
                         "'gpatlas[ros]'") from None
    path = Path(path)
    if index is not None and time is not None:
        raise ValueError("give index or time, not both")
    try:
        with AnyReader(_bag_paths(path),
                       default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            clouds = sorted({c.topic for c in reader.connections
                             if c.msgtype in (POINTCLOUD2, "sensor_msgs/PointCloud2")})
            if topic is None:
                if len(clouds) != 1:
                    raise ValueError(f"{path}: {len(clouds)} PointCloud2 topics "
                                     f"({', '.join(clouds) or 'none'}): give --topic")
                topic = clouds[0]
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                raise ValueError(f"{path}: no topic {topic!r}; PointCloud2 topics: "
                                 f"{', '.join(clouds) or 'none'}")
            if topic not in clouds:
                raise ValueError(f"{path}: topic {topic!r} is {connections[0].msgtype}, not "
                                 "sensor_msgs/PointCloud2")
            count = sum(c.msgcount for c in connections)
            if count == 0:
                raise ValueError(f"{path}: topic {topic!r} has no messages")
            # one message in memory at a time: a recording may hold thousands of clouds
            stream = reader.messages(connections=connections)
            if time is None:
                k = 0 if index is None else int(index)
                if not -count <= k < count:
                    raise ValueError(f"{path}: --index {k} out of range: topic {topic!r} "
                                     f"has {count} messages")
                k %= count
                for i, (conn, _, raw) in enumerate(stream):
                    if i == k:
                        msg = reader.deserialize(raw, conn.msgtype)
                        break
            else:
                target, best = float(time) * 1e9, None
                for i, (conn, _, raw) in enumerate(stream):
                    candidate = reader.deserialize(raw, conn.msgtype)
                    gap = abs(_stamp_ns(candidate) - target)
                    if best is None or gap < best:
                        best, k, msg = gap, i, candidate
    except ValueError:
        raise
    except Exception as err:  # rosbags' own errors: unreadable, corrupt, unknown type
        text = str(err).strip().splitlines()
        raise ValueError(f"{path}: cannot read the ROS bag ({type(err).__name__}: "
                         f"{text[0] if text else ''})") from None
    points = pointcloud2_points(msg, f"{path} {topic}[{k}]")
    return BagCloud(points, str(msg.header.frame_id), _stamp_ns(msg), topic, conn.msgtype, k,
                    int(msg.width), int(msg.height))


def _stamp_ns(msg) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
