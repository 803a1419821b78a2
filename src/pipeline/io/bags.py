"""Grinding-cell recordings (RECORDING.md v2): ROS 1 and ROS 2 bags in, sessions out, and back.

A session is one workpiece ground step by step: scans (``sensor_msgs/msg/PointCloud2``),
commanded cutting planes (``geometry_msgs/msg/PoseStamped``), wrenches
(``geometry_msgs/msg/WrenchStamped``), protective stops (``std_msgs/msg/Bool`` or the UR driver's
``ur_dashboard_msgs/msg/SafetyMode``) and the frame tree (``tf2_msgs/msg/TFMessage`` on ``/tf``
and ``/tf_static``). Bags may be ROS 1 ``.bag`` files, ROS 2 bag folders (``sqlite3`` or ``mcap``
storage) or raw ROS 2 ``.db3``/``.mcap`` files; all are read with ``rosbags.highlevel.AnyReader``
and need no ROS install. One session may be split over several bag files, which are read as one.
This module opens the bag and checks it; :mod:`pipeline.io.recording_reader` turns its messages
into a :class:`Session` (time, frames and stops: see there).

Conventions
-----------
- Units: bags hold metres, radians, newtons (REP 103); a :class:`Session` holds millimetres,
  degrees, newtons, newton-metres, and integer nanoseconds.
- Time: steps are cut on each message's bag **log time** (receive time), on every topic, as in
  v1; transforms are taken at each message's ``header.stamp``. :func:`write_session` writes each
  message's session time as both its log time and its ``header.stamp``.
- Commands: the orientation's rotation is ``R = Rx(roll) @ Ry(pitch)`` (yaw 0),

      R = [[ cp,     0,   sp    ],
           [ sr sp,  cr, -sr cp ],
           [-cr sp,  sr,  cr cp ]],

  so ``pitch = asin(R[0, 2])`` and ``roll = atan2(-R[1, 2], R[2, 2])``. The plane normal is
  ``n = R e_z`` and the plane offset is ``z = position . n`` (the position is written as the
  plane's point nearest the origin, ``z n``; any other point of the plane gives the same z). A
  yaw (``R[0, 1]`` not ~0) or a non-unit quaternion is a ``problem`` on that command, not an
  error: the caller marks the step.
- Frames: with a tf tree every message is carried into ``frame_id`` (``workpiece``); without one
  (v1) every ``frame_id`` is kept as read and messages in another frame are not rejected here
  (the caller names the step).
- Message definitions: types are read from the definitions the bag carries (ROS 1 connection
  headers, MCAP schemas, the ROS 2 sqlite3 ``message_definitions`` table); a standard ROS type
  the bag carries no definition of comes from rosbags' typestore; any other type (a
  ``SafetyMode`` in a ROS 2 Humble sqlite3 bag) is an error naming the topic and the type.

Errors: a path that is missing, not a bag, truncated or corrupt, empty, without scan or command
messages, with a topic of the wrong message type, a type without a definition, or a frame the
tf tree does not connect to ``frame_id`` is an :class:`InputError` naming the file. A scan that
does not decode is a :class:`ScanMsg` with ``points_mm = None`` and the reason.
"""

from __future__ import annotations

import contextlib
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path
from typing import Any

from pipeline.errors import InputError
from pipeline.io.bag_writer import FORMATS, write_session
from pipeline.io.poses import action_to_pose, pose_to_action
from pipeline.io.recording import CommandMsg, RecordingTopics, ScanMsg, Session
from pipeline.io.recording_reader import SessionBuilder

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


def _default_typestore(paths: Sequence[Path]) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if paths[0].suffix == ".bag" else Stores.LATEST)


@contextlib.contextmanager
def _opened(paths: Sequence[Path]) -> Iterator[Any]:
    """An open AnyReader over ``paths``; any failure to open is :class:`_Unreadable`.

    The catch is broad on purpose: everything inside is rosbags parsing untrusted bytes
    (YAML, SQLite, MCAP, ROS 1 records, message definitions), and its failures come as many
    exception types; none of them may reach a user as a traceback.
    """
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader(list(paths), default_typestore=_default_typestore(paths))
        reader.open()
        reader.topics  # noqa: B018  (reads every connection; fails here on a broken index)
    except Exception as err:
        raise _Unreadable(f"not a readable ROS bag ({_reason(err)})") from None
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _messages(reader: Any, wanted: Collection[str]) -> Iterator[tuple[str, str, int, Any]]:
    """``(topic, type, log time, message)`` for every message of every topic, in log-time order.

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
            yield conn.topic, conn.msgtype, int(stamp), None
            continue
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as err:  # a message whose bytes do not fit its type
            raise _Unreadable(
                f"truncated or corrupt bag: a {conn.topic} message at {stamp} ns does not "
                f"deserialise ({_reason(err)})"
            ) from None
        yield conn.topic, conn.msgtype, int(stamp), msg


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
    for name, accepted in topics.accepted().items():
        if name in infos:
            carried = sorted({c.msgtype for c in infos[name].connections})
            if len(carried) != 1 or carried[0] not in accepted:
                raise InputError(
                    f"{name} carries {', '.join(carried)}, expected {' or '.join(accepted)}{of}", where
                )
    for name in (topics.scan, topics.command):
        if name not in infos or infos[name].msgcount == 0:
            present = sorted(infos)
            listed = ", ".join(present[:8]) + (", ..." if len(present) > 8 else "")
            raise InputError(
                f"no {name} messages ({topics.types()[name]}){of}; the bag's topics: {listed}", where
            )
    return topics.protective_stop in infos


def _check_definitions(reader: Any, topics: RecordingTopics, paths: Sequence[Path], of: str) -> None:
    """Make sure every type the reader deserialises has a definition.

    AnyReader takes the definitions the bag carries (and only those, where it carries any). A
    standard ROS type the bag lacks is added from rosbags' typestore; any other one is an error
    naming the topic and the type.
    """
    infos = reader.topics
    store = reader.typestore
    default = None
    for name in topics.accepted():
        if name not in infos or infos[name].msgcount == 0:
            continue
        msgtype = infos[name].connections[0].msgtype
        if msgtype in store.fielddefs:
            continue
        default = default or _default_typestore(paths)
        if msgtype not in default.fielddefs:
            raise InputError(
                f"{name} carries {msgtype}, a type outside the standard ROS messages, and the bag carries "
                f"no definition of it (ROS 1 connection headers, MCAP schemas or the ROS 2 "
                f"message_definitions table){of}",
                paths[0],
            )
        store.register({k: v for k, v in default.fielddefs.items() if k not in store.fielddefs})


def _read(bags: Sequence[Path], topics: RecordingTopics, frame_id: str, tf_tolerance_s: float) -> Session:
    where, of = bags[0], (f" (in a session of {len(bags)} bags)" if len(bags) > 1 else "")
    builder = SessionBuilder(topics, frame_id, tf_tolerance_s, where)
    end_ns = 0
    wanted = topics.accepted()
    with _opened(bags) as reader:
        has_stop = _check_topics(reader, topics, where, of)
        _check_definitions(reader, topics, bags, of)
        for topic, msgtype, stamp, msg in _messages(reader, wanted):
            end_ns = max(end_ns, stamp)
            if msg is not None:
                builder.add(topic, msgtype, stamp, msg)
    return builder.build(_session_name(bags), tuple(str(b) for b in bags), has_stop, end_ns)


def _culprit(bags: Sequence[Path], topics: RecordingTopics) -> Path:
    """The first of several bags that fails on its own (the one to name in the error)."""
    for bag in bags:
        try:
            with _opened([bag]) as reader:
                for _ in _messages(reader, topics.accepted()):
                    pass
        except _Unreadable:
            return bag
    return bags[0]


def read_session(
    paths: Sequence[str | Path] | str | Path,
    topics: RecordingTopics = RecordingTopics(),
    *,
    frame_id: str = "workpiece",
    tf_tolerance_s: float = 0.1,
) -> Session:
    """Read one session from one bag or from the files it was split over.

    Parameters
    ----------
    paths : ROS 1 ``.bag`` files (one or several), or ROS 2 bag folders (or raw ``.db3`` /
        ``.mcap`` files); a single path may be given bare.
    topics : the topic names to read.
    frame_id : the frame the bag's tf tree carries every message into (``recording.frame_id``).
    tf_tolerance_s : how far outside a moving transform's samples a stamp may lie.

    Returns
    -------
    session : every message of the recording's topics, in log-time order, in mm and degrees,
        in ``frame_id`` where the bag has a tf tree.

    Raises
    ------
    InputError
        Naming the file: not found, not a bag, truncated or corrupt, empty, no scan or no
        command messages, a topic with the wrong message type, a message type without a
        definition, a frame the tf tree does not connect to ``frame_id``.
    """
    bags = _bag_paths(paths)
    try:
        return _read(bags, topics, frame_id, tf_tolerance_s)
    except _Unreadable as err:
        culprit = _culprit(bags, topics) if len(bags) > 1 else bags[0]
        raise InputError(str(err), culprit) from None
