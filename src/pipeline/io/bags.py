"""Grinding-cell recordings (RECORDING.md): ROS 1 and ROS 2 bags in, sessions out, and back.

A session is one workpiece ground step by step: scans (``sensor_msgs/msg/PointCloud2``),
commanded cutting planes (``geometry_msgs/msg/PoseStamped``), wrenches
(``geometry_msgs/msg/WrenchStamped``) and protective stops (``std_msgs/msg/Bool``). Bags may
be ROS 1 ``.bag`` files, ROS 2 bag folders (``sqlite3`` or ``mcap`` storage) or raw ROS 2
``.db3``/``.mcap`` files; all are read with ``rosbags.highlevel.AnyReader`` and need no ROS
install. One session may be split over several bag files, which are read as one.

Conventions
-----------
- Units: bags hold metres, radians, newtons (REP 103); a :class:`Session` holds millimetres,
  degrees, newtons, newton-metres, and integer nanoseconds.
- Time: every message is placed at its bag **log time** (receive time), on every topic. Header
  stamps of different devices (scanner, force sensor, robot) need not share a clock; the log
  time is what ``rosbag record`` / ``ros2 bag record`` orders by. :func:`write_session` writes
  each message's session time as both its log time and its ``header.stamp``.
- Commands: the orientation's rotation is ``R = Rx(roll) @ Ry(pitch)`` (yaw 0),

      R = [[ cp,     0,   sp    ],
           [ sr sp,  cr, -sr cp ],
           [-cr sp,  sr,  cr cp ]],

  so ``pitch = asin(R[0, 2])`` and ``roll = atan2(-R[1, 2], R[2, 2])``. The plane normal is
  ``n = R e_z`` and the plane offset is ``z = position . n`` (the position is written as the
  plane's point nearest the origin, ``z n``; any other point of the plane gives the same z). A
  yaw (``R[0, 1]`` not ~0) or a non-unit quaternion is a ``problem`` on that command, not an
  error: the caller marks the step.
- Frames: every ``frame_id`` is kept as read; messages in another frame than ``workpiece`` are
  not rejected here (the caller names the step).

Errors: a path that is missing, not a bag, truncated or corrupt, empty, without scan or command
messages, or with a topic of the wrong message type is an :class:`InputError` naming the file.
A scan that does not decode is a :class:`ScanMsg` with ``points_mm = None`` and the reason.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from pipeline.io.bag_writer import FORMATS, write_session
from pipeline.io.pointcloud2 import decode_xyz
from pipeline.io.poses import action_to_pose, pose_to_action
from pipeline.io.recording import CommandMsg, RecordingTopics, ScanMsg, Session

__all__ = [
    "FORMATS",
    "CommandMsg",
    "RecordingTopics",
    "ScanMsg",
    "Session",
    "action_to_pose",
    "pose_to_action",
    "read_session",
    "write_session",
]


class _Unreadable(Exception):
    """rosbags failed on the bag's bytes; the message is the whole reason."""


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0][:200] if text else type(err).__name__


@contextlib.contextmanager
def _opened(paths: Sequence[Path]) -> Iterator[Any]:
    """An open AnyReader over ``paths``; any failure to open is :class:`_Unreadable`.

    The catch is broad on purpose: everything inside is rosbags parsing untrusted bytes
    (YAML, SQLite, MCAP, ROS 1 records, message definitions), and its failures come as many
    exception types; none of them may reach a user as a traceback.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    ros1 = paths[0].suffix == ".bag"
    default = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    try:
        reader = AnyReader(list(paths), default_typestore=default)
        reader.open()
        reader.topics  # noqa: B018  (reads every connection; fails here on a broken index)
    except Exception as err:
        raise _Unreadable(f"not a readable ROS bag ({_reason(err)})") from None
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _messages(reader: Any, wanted: Mapping[str, str]) -> Iterator[tuple[str, int, Any]]:
    """``(topic, log time, message)`` for every message of every topic, in log-time order.

    Messages on topics not in ``wanted`` are not deserialised (``None``). A read or
    deserialisation failure (a truncated or corrupt bag) is :class:`_Unreadable`.
    """
    stream = reader.messages()
    while True:
        try:
            conn, stamp, raw = next(stream)
        except StopIteration:
            return
        except Exception as err:  # rosbags reading the bag's bytes, as in _opened
            raise _Unreadable(f"truncated or corrupt bag ({_reason(err)})") from None
        if conn.topic not in wanted:
            yield conn.topic, int(stamp), None
            continue
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as err:  # a message whose bytes do not fit its type
            raise _Unreadable(
                f"truncated or corrupt bag: a {conn.topic} message at {stamp} ns does not "
                f"deserialise ({_reason(err)})"
            ) from None
        yield conn.topic, int(stamp), msg


def _bag_paths(paths: Sequence[str | Path] | str | Path) -> list[Path]:
    bags = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    if not bags:
        raise InputError("no bag given to read")
    for bag in bags:
        if not bag.exists():
            raise InputError("no such bag file or folder", bag)
        if bag.is_dir() and not (bag / "metadata.yaml").is_file():
            raise InputError("a folder but not a ROS 2 bag (it has no metadata.yaml)", bag)
    ros1 = [b.is_file() and b.suffix == ".bag" for b in bags]
    if any(ros1) and not all(ros1):
        odd = bags[ros1.index(False)]
        raise InputError("a session mixes ROS 1 .bag files and ROS 2 bags; this is not a .bag file", odd)
    return bags


def _session_name(bags: Sequence[Path]) -> str:
    """The bag's stem; for a split session, the stems' common prefix (``s_0``, ``s_1`` -> ``s``)."""
    stems = [b.stem if b.is_file() else b.name for b in bags]
    common = stems[0]
    for stem in stems[1:]:
        while not stem.startswith(common):
            common = common[:-1]
    common = common.rstrip("_-. ")
    return common or stems[0]


def _check_topics(reader: Any, topics: RecordingTopics, where: Path, of: str) -> bool:
    """Raise for an empty bag, a wrongly typed topic, no scans or no commands.

    Returns whether the protective-stop topic is recorded.
    """
    if reader.message_count == 0:
        raise InputError(f"the bag holds no messages{of}", where)
    infos = reader.topics
    for name, expected in topics.types().items():
        if name in infos:
            carried = sorted({c.msgtype for c in infos[name].connections})
            if carried != [expected]:
                raise InputError(f"{name} carries {', '.join(carried)}, expected {expected}{of}", where)
    for name in (topics.scan, topics.command):
        if name not in infos or infos[name].msgcount == 0:
            present = sorted(infos)
            listed = ", ".join(present[:8]) + (", ..." if len(present) > 8 else "")
            raise InputError(
                f"no {name} messages ({topics.types()[name]}){of}; the bag's topics: {listed}", where
            )
    return topics.protective_stop in infos


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _scan(stamp: int, msg: Any) -> ScanMsg:
    try:
        points = decode_xyz(msg) * 1000.0
    except ValueError as err:
        return ScanMsg(stamp, str(msg.header.frame_id), None, str(err))
    return ScanMsg(stamp, str(msg.header.frame_id), _frozen(points))


def _command(stamp: int, msg: Any) -> CommandMsg:
    p, q = msg.pose.position, msg.pose.orientation
    action, problem = pose_to_action(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))
    return CommandMsg(stamp, str(msg.header.frame_id), _frozen(action), problem)


def _read(bags: Sequence[Path], topics: RecordingTopics) -> Session:
    where, of = bags[0], (f" (in a session of {len(bags)} bags)" if len(bags) > 1 else "")
    scans: list[ScanMsg] = []
    commands: list[CommandMsg] = []
    wrench_t: list[int] = []
    wrenches: list[tuple[float, ...]] = []
    wrench_frames: dict[str, None] = {}
    stops: list[int] = []
    end_ns = 0
    with _opened(bags) as reader:
        has_stop = _check_topics(reader, topics, where, of)
        for topic, stamp, msg in _messages(reader, topics.types()):
            end_ns = max(end_ns, stamp)
            if msg is None:
                continue
            if topic == topics.scan:
                scans.append(_scan(stamp, msg))
            elif topic == topics.command:
                commands.append(_command(stamp, msg))
            elif topic == topics.wrench:
                f, t = msg.wrench.force, msg.wrench.torque
                wrench_t.append(stamp)
                wrenches.append((f.x, f.y, f.z, t.x, t.y, t.z))
                wrench_frames.setdefault(str(msg.header.frame_id), None)
            elif topic == topics.protective_stop and bool(msg.data):
                stops.append(stamp)
    w = np.array(wrenches, dtype=np.float64).reshape(-1, 6)
    return Session(
        name=_session_name(bags),
        sources=tuple(str(b) for b in bags),
        scans=tuple(scans),
        commands=tuple(commands),
        wrench_stamps_ns=_frozen(np.array(wrench_t, dtype=np.int64)),
        forces_n=_frozen(w[:, :3].copy()),
        torques_nm=_frozen(w[:, 3:].copy()),
        wrench_frame_ids=tuple(wrench_frames),
        stop_stamps_ns=_frozen(np.array(stops, dtype=np.int64)),
        has_stop_topic=has_stop,
        end_ns=end_ns,
    )


def _culprit(bags: Sequence[Path], topics: RecordingTopics) -> Path:
    """The first of several bags that fails on its own (the one to name in the error)."""
    for bag in bags:
        try:
            with _opened([bag]) as reader:
                for _ in _messages(reader, topics.types()):
                    pass
        except _Unreadable:
            return bag
    return bags[0]


def read_session(
    paths: Sequence[str | Path] | str | Path, topics: RecordingTopics = RecordingTopics()
) -> Session:
    """Read one session from one bag or from the files it was split over.

    Parameters
    ----------
    paths : ROS 1 ``.bag`` files (one or several), or ROS 2 bag folders (or raw ``.db3`` /
        ``.mcap`` files); a single path may be given bare.
    topics : the topic names to read.

    Returns
    -------
    session : every message of the four topics, in log-time order, in mm and degrees.

    Raises
    ------
    InputError
        Naming the file: not found, not a bag, truncated or corrupt, empty, no scan or no
        command messages, a topic with the wrong message type.
    """
    bags = _bag_paths(paths)
    try:
        return _read(bags, topics)
    except _Unreadable as err:
        culprit = _culprit(bags, topics) if len(bags) > 1 else bags[0]
        raise InputError(str(err), culprit) from None
