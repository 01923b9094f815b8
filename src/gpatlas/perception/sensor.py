"""A camera's cloud as the command line reads it: from a file or a ROS bag, in metres, cleaned.

``gpatlas fit``, ``gpatlas plan`` and ``gpatlas explore --initial-cloud`` all read their cloud
through :func:`read_sensor_cloud`, so they drop the same invalid points, check the units the
same way and run the same cleaning step (:func:`gpatlas.perception.clean.clean_cloud` with
the same :class:`~gpatlas.perception.clean.CleanParams`):

1. read every point, NaN/inf rows included (an organised cloud from ``pcl_ros`` or a
   RealSense marks missing depth with NaN): a PCD, PLY, XYZ, CSV or NPY file, or one
   ``sensor_msgs/PointCloud2`` message of a ROS 1 or ROS 2 bag (:mod:`gpatlas.perception.rosbag`);
2. scale to metres (``units``: ``m`` or ``mm``);
3. clean: NaN/inf points dropped, duplicates merged, outliers rejected, the size bounded;
4. refuse the cloud if, without its outliers, it is larger than ``MAX_PLAUSIBLE_EXTENT_M``
   (5 m) across (a millimetre cloud read as metres) or, in ``mm``, smaller than
   ``MIN_PLAUSIBLE_EXTENT_M`` (5 mm), or if fewer than :data:`MIN_POINTS` points remain.

What was done is one line (:meth:`SensorCloud.summary`), which the commands print as a warning.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gpatlas.perception.clean import CleanParams, CleanReport, clean_cloud
from gpatlas.perception.io import (
    MAX_PLAUSIBLE_EXTENT_M,
    MIN_PLAUSIBLE_EXTENT_M,
    UNIT_SCALE,
    read_cloud_viewpoint,
    read_raw_cloud,
)

__all__ = ["BAG_SUFFIXES", "MIN_POINTS", "SensorCloud", "is_bag", "read_sensor_cloud"]

#: Fewest points a cleaned cloud must keep to be modelled.
MIN_POINTS = 10
#: Files read as ROS bags: ROS 2 MCAP, ROS 1 bags (a ROS 2 sqlite3 bag is a folder).
BAG_SUFFIXES = (".mcap", ".bag", ".db3")


@dataclass(frozen=True)
class SensorCloud:
    """A cleaned cloud in metres and where it came from.

    Attributes
    ----------
    points : (n, 3) float, metres, n >= ``MIN_POINTS``
    cleaning : CleanReport
        ``n_in`` counts every point read, invalid ones included.
    frame_id : str or None
        The ROS message's ``header.frame_id`` (None for a plain file: the file's frame).
    source : dict
        ``file``, ``units`` and, for a bag, ``topic``, ``index`` (the message's position on
        the topic), ``stamp_ns`` (its header stamp) and ``msgtype``.
    """

    points: np.ndarray
    cleaning: CleanReport
    frame_id: str | None = None
    source: dict = field(default_factory=dict)

    def summary(self) -> str:
        """One line: what was kept and why the rest was dropped."""
        c = self.cleaning
        what = "; ".join(c.messages) if c.messages else "nothing to clean"
        return f"{self.source.get('file')}: kept {c.n_out} of {c.n_in} points ({what})"

    def to_dict(self) -> dict:
        """JSON-able: ``frame_id``, ``source`` and the ``cleaning`` report."""
        return {"frame_id": self.frame_id, "source": dict(self.source),
                "cleaning": self.cleaning.to_dict()}


def is_bag(path) -> bool:
    """Whether ``path`` is read as a ROS bag (an MCAP or ROS 1 file, a ROS 2 bag folder or
    its ``.db3`` file)."""
    p = Path(path)
    return p.suffix.lower() in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file())


def read_sensor_cloud(path, units: str = "m", params: CleanParams | None = None, *,
                      topic: str | None = None, index: int | None = None,
                      time: float | None = None, viewpoint=None,
                      warn: bool = False) -> SensorCloud:
    """Read, scale and clean a camera's cloud (see the module docstring).

    Parameters
    ----------
    path : str or Path
        A cloud file (``gpatlas.perception.io.CLOUD_EXTENSIONS``) or a ROS bag
        (:data:`BAG_SUFFIXES`, or a ROS 2 bag folder).
    units : {"m", "mm"}
    params : CleanParams, optional
    topic, index, time : optional
        For a bag: the ``sensor_msgs/PointCloud2`` topic (may be omitted if the bag has one
        such topic), and which message: the ``index``-th (0 = first, -1 = last) or the one
        whose header stamp is nearest ``time`` (seconds, the stamp's clock); default the
        first.
    viewpoint : (3,) float, metres, optional
        The camera's position in the cloud's frame (the origin for a cloud in the camera's
        own frame), for the flying-pixel rule (``CleanParams.flying_jump_m``). Default: a PCD
        file's VIEWPOINT (:func:`gpatlas.perception.io.read_cloud_viewpoint`, in ``units``);
        the rule refuses any other file without it.
    warn : bool
        Say what the cleaning dropped in one ``UserWarning`` (:meth:`SensorCloud.summary`),
        if it dropped or noted anything.

    Returns
    -------
    SensorCloud

    Raises
    ------
    ValueError
        One line: the file's problem, an implausible extent for ``units``, too few points left.
    """
    if units not in UNIT_SCALE:
        raise ValueError(f"--units must be one of {', '.join(UNIT_SCALE)}, got {units!r}")
    name = str(path)
    source = {"file": name, "units": units}
    frame_id = None
    if is_bag(path):
        from gpatlas.perception.rosbag import read_bag_cloud

        message = read_bag_cloud(path, topic=topic, index=index, time=time)
        raw, frame_id = message.points, message.frame_id
        source.update(message.source())
    else:
        if (topic, index, time) != (None, None, None):
            raise ValueError(f"{name}: --topic, --index and --time are for ROS bags "
                             f"({', '.join(BAG_SUFFIXES)} or a ROS 2 bag folder)")
        raw = read_raw_cloud(path)
    if params is not None and params.flying_jump_m > 0 and viewpoint is None:
        viewpoint = _recorded_viewpoint(path, units, name)
    with warnings.catch_warnings():  # said once, in the summary line
        warnings.simplefilter("ignore", UserWarning)
        cleaned, report = clean_cloud(raw * UNIT_SCALE[units], params, name=name,
                                     viewpoint=viewpoint)
    _check_extent(report, units, name)  # after the outliers are gone
    if report.n_out < MIN_POINTS:
        why = "; ".join(report.messages) or "too few points"
        raise ValueError(f"{name}: {report.n_out} of {report.n_in} points remain after "
                         f"cleaning ({why}); at least {MIN_POINTS} are needed")
    sensor = SensorCloud(cleaned, report, frame_id, source)
    if warn and (report.n_out < report.n_in or report.messages):
        warnings.warn(sensor.summary(), UserWarning, stacklevel=2)
    return sensor


def _recorded_viewpoint(path, units: str, name: str) -> np.ndarray:
    """The camera position a PCD file records (its VIEWPOINT), in metres, for the
    flying-pixel rule; refused for a file without one."""
    eye = None if is_bag(path) else read_cloud_viewpoint(path)
    if eye is None:
        raise ValueError(f"{name}: the flying-pixel rule needs the camera's position: give "
                         "--camera-at X Y Z (0 0 0 for a cloud in the camera's own frame) or "
                         "a PCD file with its VIEWPOINT")
    return eye * UNIT_SCALE[units]


def _check_extent(report: CleanReport, units: str, name: str) -> None:
    if report.n_out == 0:
        raise ValueError(f"{name}: no valid point ({report.nonfinite} of {report.n_in} have "
                         "NaN/inf coordinates)")
    extent = report.extent_m
    if extent > MAX_PLAUSIBLE_EXTENT_M:
        hint = "a cloud in millimetres needs --units mm" if units == "m" else \
            "check the units"
        raise ValueError(f"{name}: the cloud is {extent:.3g} m across with --units {units}; "
                         f"{hint}")
    if units == "mm" and 0 < extent < MIN_PLAUSIBLE_EXTENT_M:
        raise ValueError(f"{name}: the cloud is {extent * 1e3:.3g} mm across with --units mm; "
                         "a cloud in metres needs --units m")
