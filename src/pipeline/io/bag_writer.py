"""Writing sessions as ROS 1 and ROS 2 bags, the inverse of :func:`pipeline.io.bags.read_session`.

Used to record simulated cells in the recording format (RECORDING.md) and to test readers on
every container and PointCloud2 layout a real cell may produce. The conventions (log time =
header stamp = session time; commands as ``Rx(roll) @ Ry(pitch)`` poses) are those of
:mod:`pipeline.io.bags`. Without ``tf`` a session is written as v1 (every message in
``workpiece``, stops as ``std_msgs/msg/Bool``); with ``tf`` as v2, in the cell's own frames with
``/tf``, ``/tf_static`` and a UR driver's ``SafetyMode`` (:mod:`pipeline.io.tf_writer`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pipeline.io.pointcloud2 import encode_xyz, make_header
from pipeline.io.poses import action_to_pose
from pipeline.io.recording import BOOL, POSE_STAMPED, WRENCH_STAMPED, RecordingTopics, ScanMsg, Session
from pipeline.io.tf_writer import TfRecording, frame_records, in_cell_frames, register_types
from pipeline.types import FloatArray

FORMATS = ("ros1", "ros2-sqlite3", "ros2-mcap")
"""The containers :func:`write_session` writes."""


@contextlib.contextmanager
def _replacing(dest: Path) -> Iterator[Path]:
    """Yield a free path in a temporary sibling folder; on success it replaces ``dest`` whole.

    The temporary path keeps ``dest``'s name, since rosbag2 names its storage file after its
    folder. ``dest`` may be a file or a folder, and of either kind before: the old one is
    moved aside into the temporary folder, the new one renamed into place, then the old one
    removed with the folder; a failed write leaves the old bag untouched.
    """
    dest.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    old = work / ".old"
    try:
        yield work / dest.name
        if dest.exists() or dest.is_symlink():
            os.replace(dest, old)
        try:
            os.replace(work / dest.name, dest)
        except BaseException:
            if old.exists() or old.is_symlink():
                os.replace(old, dest)
            raise
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _scan_points_m(scan: ScanMsg, organized: int | None) -> tuple[FloatArray, tuple[int, int] | None]:
    """A scan's points in metres, and its grid: rows of ``organized`` points, NaN-padded."""
    points = np.empty((0, 3)) if scan.points_mm is None else np.asarray(scan.points_mm) / 1000.0
    if organized is None:
        return points, None
    rows = -(-len(points) // organized)
    grid = np.full((rows * organized, 3), np.nan)
    grid[: len(points)] = points
    return grid, (rows, organized)


def _records(
    session: Session, topics: RecordingTopics, typestore: Any, cloud: dict[str, Any], organized: int | None
) -> list[tuple[int, str, Any]]:
    """``(log time, topic, message)`` of every message of ``session``, in time order."""
    types = typestore.types
    records: list[tuple[int, str, Any]] = []
    for scan in session.scans:
        points, grid = _scan_points_m(scan, organized)
        msg = encode_xyz(
            points,
            stamp_ns=scan.stamp_ns,
            frame_id=scan.frame_id,
            typestore=typestore,
            organized=grid,
            **cloud,
        )
        records.append((scan.stamp_ns, topics.scan, msg))
    for command in session.commands:
        position, q = action_to_pose(command.action)
        pose = types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](*(float(v) for v in position)),
            orientation=types["geometry_msgs/msg/Quaternion"](*(float(v) for v in q)),
        )
        header = make_header(typestore, command.stamp_ns, command.frame_id)
        records.append((command.stamp_ns, topics.command, types[POSE_STAMPED](header=header, pose=pose)))
    vector = types["geometry_msgs/msg/Vector3"]
    frame = session.wrench_frame_ids[0] if session.wrench_frame_ids else "workpiece"
    for stamp, force, torque in zip(
        session.wrench_stamps_ns, session.forces_n, session.torques_nm, strict=True
    ):
        wrench = types["geometry_msgs/msg/Wrench"](
            force=vector(*(float(v) for v in force)), torque=vector(*(float(v) for v in torque))
        )
        header = make_header(typestore, int(stamp), frame)
        records.append((int(stamp), topics.wrench, types[WRENCH_STAMPED](header=header, wrench=wrench)))
    if session.has_stop_topic:
        records.extend(
            (int(t), topics.protective_stop, types[BOOL](data=True)) for t in session.stop_stamps_ns
        )
    records.sort(key=lambda r: r[0])  # stable: equal times keep the order above
    return records


def write_session(
    path: str | Path,
    session: Session,
    fmt: str,
    topics: RecordingTopics = RecordingTopics(),
    *,
    scan_dtype: Literal["float32", "float64"] = "float32",
    big_endian: bool = False,
    extra_fields: bool = False,
    organized: int | None = None,
    tf: TfRecording | None = None,
) -> Path:
    """Write ``session`` as a bag, atomically; an existing bag at ``path`` is replaced whole.

    Parameters
    ----------
    path : a ``.bag`` file for ``"ros1"``; a bag folder (any name but ``*.bag``) for ROS 2.
    session : what to write. Each message gets its session time as log time and header stamp;
        wrenches get the first of ``wrench_frame_ids`` (``workpiece`` where there is none); a
        scan without points is written as an empty cloud, a command as its action (its
        ``problem`` is not written); the stop topic only where ``has_stop_topic``.
    fmt : one of :data:`FORMATS`: ``"ros1"`` (ROS 1 Noetic types), ``"ros2-sqlite3"`` or
        ``"ros2-mcap"`` (rosbag2 version 9, the latest ROS 2 types, definitions embedded).
    scan_dtype, big_endian, extra_fields : the PointCloud2 layout (see ``encode_xyz``).
    organized : write every scan as rows of this many points (the last row NaN-padded);
        None: one row.
    tf : None: v1, every message as ``session`` holds it (``workpiece``). The cell's frames and
        the steps' timing: v2 (RECORDING.md), scans in ``camera_depth_optical_frame``, wrenches in
        ``tool0``, commands in ``workpiece``, ``/tf`` and ``/tf_static``, stops as
        ``ur_dashboard_msgs/msg/SafetyMode`` on ``tf.frames.stop_topic`` with its definition in the
        bag (:mod:`pipeline.io.tf_writer`).

    Returns
    -------
    path : the bag written
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    dest = Path(path)
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    if (fmt == "ros1") != (dest.suffix == ".bag"):
        raise ValueError(f"{dest}: a ROS 1 bag must be named *.bag and a ROS 2 bag folder must not")
    if organized is not None and organized < 1:
        raise ValueError(f"organized must be a row width >= 1, got {organized}")
    typestore = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.LATEST)
    cloud = {"dtype": scan_dtype, "big_endian": big_endian, "extra_fields": extra_fields}
    names = [topics.scan, topics.command, topics.wrench]
    msgtypes = topics.types()
    options: dict[str, dict[str, Any]] = {}
    if tf is None:
        records = _records(session, topics, typestore, cloud, organized)
        if session.has_stop_topic:
            names.append(topics.protective_stop)
    else:
        register_types(typestore)
        frames, frame_types, options = frame_records(session, tf, topics, typestore, ros1=fmt == "ros1")
        if clash := sorted(set(frame_types) & set(names)):
            raise ValueError(f"the frame and stop topics {clash} are also scan, command or wrench topics")
        # frames first at equal stamps (sorted is stable), so a reader meets /tf_static before the first scan
        records = sorted(frames + _records(in_cell_frames(session, tf), topics, typestore, cloud, organized),
                         key=lambda r: r[0])  # fmt: skip
        names += list(frame_types)
        msgtypes = {**msgtypes, **frame_types}
    with _replacing(dest) as tmp:
        writer: Any
        if fmt == "ros1":
            writer, serialize = Writer1(tmp), typestore.serialize_ros1
        else:
            plugin = StoragePlugin.SQLITE3 if fmt == "ros2-sqlite3" else StoragePlugin.MCAP
            writer, serialize = Writer2(tmp, version=9, storage_plugin=plugin), typestore.serialize_cdr
        with writer:
            conns = {n: writer.add_connection(n, msgtypes[n], typestore=typestore, **options.get(n, {}))
                     for n in names}  # fmt: skip
            for stamp, topic, msg in records:
                writer.write(conns[topic], stamp, serialize(msg, msgtypes[topic]))
    return dest
