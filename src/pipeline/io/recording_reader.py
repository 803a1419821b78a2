"""From a bag's deserialised messages to a :class:`~pipeline.io.recording.Session` (RECORDING.md v2).

:mod:`pipeline.io.bags` opens the bag and checks its topics; a :class:`SessionBuilder` is fed
every message of the recording's topics, in log-time order, and builds the session: scans
decoded, commands turned into planes, wrenches, protective stops, and every scan, command and
wrench carried into the reader's frame (``recording.frame_id``, ``workpiece``) by the bag's tf tree.

Time
----
- **Steps are cut on log time** (the receive time ``rosbag record`` orders by), as in v1: every
  ``stamp_ns`` of a session, the wrench and stop times included, is the message's log time.
  Header stamps of different devices need not share a clock with the recorder.
- **Transforms are taken at ``header.stamp``**: a scan, command or wrench is carried into the
  reader's frame by the tf tree at its own header stamp, the time its data was measured, which
  is the clock the tf samples' own header stamps (the robot's) are on. A stamp farther than
  ``tf_tolerance_s`` outside a moving transform's samples leaves the message in its recorded
  frame with a ``tf_problem`` (a wrench sample: a NaN force and an entry in ``wrench_problems``)
  naming the frame and the stamp; the reader marks its step unusable.
- ``SafetyMode`` and ``Bool`` stops have no header: log time.

Frames
------
- A bag without tf messages (v1) is read as v1 did: every message stays in the frame it was
  recorded in (a scan in another frame makes its step unusable downstream; wrenches are taken
  as recorded, whatever their frame).
- With a tf tree, a message already in the reader's frame is taken as is; one in a frame the
  tree connects to it is carried there (``frame_id`` becomes the reader's frame); one in a frame
  the tree does not connect is an :class:`InputError` for the bag naming the topic, that frame and
  the frames the tree knows (no step of the bag could be placed).
- Commands: the orientation is checked as recorded (``Rx(roll) Ry(pitch)``, yaw 0, unit norm, in
  the message's own frame: ``CommandMsg.problem``); the plane itself (normal ``R e_z``, a point of
  it) is then carried into the reader's frame and its roll, pitch and z are read off there
  (``pitch = asin(n_x)``, ``roll = atan2(-n_y, n_z)``, ``z = p . n``).
- Wrenches: the force is rotated, ``F' = R F``; the torque is moved to the new origin,
  ``tau' = R tau + t x F'`` (a free moment about the sensor's origin, about the workpiece's after).

Stops
-----
``std_msgs/msg/Bool``: the log times of ``data: true`` (``stop_stamps_ns``).
``ur_dashboard_msgs/msg/SafetyMode``, published on every change: the spans in which the last mode
published is ``PROTECTIVE_STOP`` (``stop_intervals_ns``), from the message entering it to the next
message leaving it (or past the session's end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError
from pipeline.io.pointcloud2 import decode_xyz, stamp_to_ns
from pipeline.io.poses import pose_to_action, quaternion_to_matrix
from pipeline.io.recording import (
    PROTECTIVE_STOP,
    SAFETY_MODE,
    CommandMsg,
    RecordingTopics,
    ScanMsg,
    Session,
)
from pipeline.io.tf_tree import NS_PER_S, EdgeSamples, Rigid, TfTree
from pipeline.types import FloatArray


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


@dataclass
class _RawScan:
    log_ns: int
    header_ns: int
    frame: str
    points_m: FloatArray | None
    problem: str


@dataclass
class _RawCommand:
    log_ns: int
    header_ns: int
    frame: str
    position_m: FloatArray
    quaternion: FloatArray


@dataclass
class _EdgeRows:
    """The samples of one tf edge as they are read (arrays are built once, at the end)."""

    static: list[bool] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)
    poses: list[tuple[float, ...]] = field(default_factory=list)
    logged: list[tuple[str, int]] = field(default_factory=list)
    """``(topic, log time)`` of each sample, to name a broken one."""


@dataclass
class _Wrenches:
    log_ns: list[int] = field(default_factory=list)
    header_ns: list[int] = field(default_factory=list)
    frames: list[str] = field(default_factory=list)
    values: list[tuple[float, ...]] = field(default_factory=list)


def _plane_action(normal: FloatArray, point_m: FloatArray) -> FloatArray:
    """``[roll_deg, pitch_deg, z_mm]`` of the plane through ``point_m`` with unit ``normal``."""
    pitch = math.asin(min(1.0, max(-1.0, float(normal[0]))))
    roll = math.atan2(-float(normal[1]), float(normal[2]))
    return np.array([math.degrees(roll), math.degrees(pitch), float(point_m @ normal) * 1000.0])


class SessionBuilder:
    """Collects the messages of one session, then builds it (:meth:`build`)."""

    def __init__(self, topics: RecordingTopics, frame_id: str, tf_tolerance_s: float, where: Path) -> None:
        self.topics, self.frame_id, self.where = topics, frame_id, where
        self.tolerance_ns = round(tf_tolerance_s * NS_PER_S)
        self.scans: list[_RawScan] = []
        self.commands: list[_RawCommand] = []
        self.wrenches = _Wrenches()
        self.stops: list[int] = []
        self.modes: list[tuple[int, int]] = []
        self.tf: dict[tuple[str, str], _EdgeRows] = {}

    # -- collecting ------------------------------------------------------------------------------

    def add(self, topic: str, msgtype: str, log_ns: int, msg: Any) -> None:
        """One deserialised message of ``topic`` (of type ``msgtype``) logged at ``log_ns``."""
        t = self.topics
        if topic == t.scan:
            header_ns, frame = stamp_to_ns(msg.header.stamp), str(msg.header.frame_id)
            try:
                self.scans.append(_RawScan(log_ns, header_ns, frame, decode_xyz(msg), ""))
            except ValueError as err:
                self.scans.append(_RawScan(log_ns, header_ns, frame, None, str(err)))
        elif topic == t.command:
            p, q = msg.pose.position, msg.pose.orientation
            self.commands.append(
                _RawCommand(log_ns, stamp_to_ns(msg.header.stamp), str(msg.header.frame_id),
                            np.array([p.x, p.y, p.z], dtype=np.float64),
                            np.array([q.x, q.y, q.z, q.w], dtype=np.float64))
            )  # fmt: skip
        elif topic == t.wrench:
            f, m = msg.wrench.force, msg.wrench.torque
            w = self.wrenches
            w.log_ns.append(log_ns)
            w.header_ns.append(stamp_to_ns(msg.header.stamp))
            w.frames.append(str(msg.header.frame_id))
            w.values.append((f.x, f.y, f.z, m.x, m.y, m.z))
        elif topic == t.protective_stop:
            if msgtype == SAFETY_MODE:
                self.modes.append((log_ns, int(msg.mode)))
            elif bool(msg.data):
                self.stops.append(log_ns)
        elif topic in (t.tf, t.tf_static):
            static = topic == t.tf_static
            for tr in msg.transforms:
                a, r = tr.transform.translation, tr.transform.rotation
                rows = self.tf.setdefault((str(tr.header.frame_id), str(tr.child_frame_id)), _EdgeRows())
                rows.static.append(static)
                rows.stamps.append(stamp_to_ns(tr.header.stamp))
                rows.poses.append((a.x, a.y, a.z, r.x, r.y, r.z, r.w))
                rows.logged.append((topic, log_ns))

    def _tree(self) -> TfTree | None:
        """The bag's tf tree (None without tf messages); quaternions normalised.

        Raises
        ------
        InputError
            Naming the topic, the edge and the log time of a transform that is no rigid motion
            (a non-finite value, a zero quaternion).
        """
        if not self.tf:
            return None
        edges = {}
        for (parent, child), rows in self.tf.items():
            poses = np.array(rows.poses, dtype=np.float64).reshape(-1, 7)
            norms = np.linalg.norm(poses[:, 3:], axis=1)
            bad = ~np.isfinite(poses).all(axis=1) | ~(norms > 1e-6)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                topic, log_ns = rows.logged[i]
                raise InputError(
                    f"a {topic} transform '{parent}' -> '{child}' logged at {log_ns} ns is not a rigid "
                    f"motion (translation {poses[i, :3].tolist()}, quaternion {poses[i, 3:].tolist()})",
                    self.where,
                )
            poses[:, 3:] /= norms[:, None]
            edges[parent, child] = EdgeSamples(
                np.array(rows.static, dtype=bool), np.array(rows.stamps, dtype=np.int64), poses
            )
        return TfTree.from_edges(edges)

    # -- building --------------------------------------------------------------------------------

    def _check_connected(self, tree: TfTree) -> None:
        used = [(self.topics.scan, s.frame) for s in self.scans]
        used += [(self.topics.command, c.frame) for c in self.commands]
        used += [(self.topics.wrench, f) for f in dict.fromkeys(self.wrenches.frames)]
        checked: set[str] = set()
        for topic, frame in used:
            if frame in checked or frame == self.frame_id:
                continue
            checked.add(frame)
            if not tree.connects(frame, self.frame_id):
                t = self.topics
                raise InputError(
                    f"{topic} is in frame '{frame}', which {t.tf} and {t.tf_static} do not connect to "
                    f"'{self.frame_id}'; the bag's frames: {', '.join(tree.frames)}",
                    self.where,
                )

    def _motion(
        self, tree: TfTree | None, frame: str, stamps_ns: list[int]
    ) -> tuple[Rigid | None, list[str]]:
        """The motion into the reader's frame at each stamp (None: keep the frame as recorded),
        and per stamp "" or the problem naming the frame and the stamp."""
        if tree is None or frame == self.frame_id:
            return None, [""] * len(stamps_ns)
        found = tree.lookup(self.frame_id, frame, stamps_ns, self.tolerance_ns)
        problems = ["" if g is None else g.describe(frame, self.frame_id) for g in found.gaps]
        return found.motion, problems

    def _scan(self, raw: _RawScan, tree: TfTree | None) -> ScanMsg:
        if raw.points_m is None:
            return ScanMsg(raw.log_ns, raw.frame, None, raw.problem)
        motion, (problem,) = self._motion(tree, raw.frame, [raw.header_ns])
        if problem:
            return ScanMsg(raw.log_ns, raw.frame, None, "", problem)
        points = raw.points_m if motion is None else motion.apply(raw.points_m)
        frame = raw.frame if motion is None else self.frame_id
        return ScanMsg(raw.log_ns, frame, _frozen(points * 1000.0))

    def _command(self, raw: _RawCommand, tree: TfTree | None) -> CommandMsg:
        action, problem = pose_to_action(raw.position_m, raw.quaternion)
        motion, (tf_problem,) = self._motion(tree, raw.frame, [raw.header_ns])
        if tf_problem:
            return CommandMsg(raw.log_ns, raw.frame, _frozen(np.full(3, np.nan)), problem, tf_problem)
        if motion is None:
            return CommandMsg(raw.log_ns, raw.frame, _frozen(action), problem)
        if np.isfinite(action).all():
            q = raw.quaternion / np.linalg.norm(raw.quaternion)
            normal = motion.rotation[0].apply(quaternion_to_matrix(q)[:, 2])
            action = _plane_action(normal, motion.apply(raw.position_m)[0])
        return CommandMsg(raw.log_ns, self.frame_id, _frozen(action), problem)

    def _wrenches(
        self, tree: TfTree | None
    ) -> tuple[FloatArray, tuple[str, ...], tuple[tuple[int, str], ...]]:
        w = self.wrenches
        values = np.array(w.values, dtype=np.float64).reshape(-1, 6)
        frames = list(w.frames)
        problems: list[tuple[int, str]] = []
        for frame in dict.fromkeys(w.frames):
            idx = np.flatnonzero(np.array(w.frames) == frame)
            motion, why = self._motion(tree, frame, [w.header_ns[i] for i in idx])
            if motion is None:
                continue
            force = motion.rotation.apply(values[idx, :3])
            torque = motion.rotation.apply(values[idx, 3:]) + np.cross(motion.translation_m, force)
            values[idx] = np.concatenate([force, torque], axis=1)
            for j, i in enumerate(idx):
                frames[i] = self.frame_id
                if why[j]:
                    values[i] = np.nan
                    frames[i] = frame
                    problems.append((w.log_ns[i], why[j]))
        problems.sort(key=lambda p: p[0])
        return values, tuple(dict.fromkeys(frames)), tuple(problems)

    def _stop_intervals(self, end_ns: int) -> np.ndarray:
        spans: list[tuple[int, int]] = []
        start: int | None = None
        for log_ns, mode in sorted(self.modes, key=lambda m: m[0]):
            if mode == PROTECTIVE_STOP and start is None:
                start = log_ns
            elif mode != PROTECTIVE_STOP and start is not None:
                spans.append((start, log_ns))
                start = None
        if start is not None:
            spans.append((start, end_ns + 1))
        return np.array(spans, dtype=np.int64).reshape(-1, 2)

    def build(self, name: str, sources: tuple[str, ...], has_stop_topic: bool, end_ns: int) -> Session:
        """The session, every message in the reader's frame where the bag has a tf tree.

        Raises
        ------
        InputError
            Naming the bag, the topic and the frame, where the tree does not connect a frame
            a message is in to the reader's frame.
        """
        tree = self._tree()
        if tree is not None:
            self._check_connected(tree)
        values, frames, problems = self._wrenches(tree)
        return Session(
            name=name,
            sources=sources,
            scans=tuple(self._scan(s, tree) for s in self.scans),
            commands=tuple(self._command(c, tree) for c in self.commands),
            wrench_stamps_ns=_frozen(np.array(self.wrenches.log_ns, dtype=np.int64)),
            forces_n=_frozen(values[:, :3].copy()),
            torques_nm=_frozen(values[:, 3:].copy()),
            wrench_frame_ids=frames,
            stop_stamps_ns=_frozen(np.array(self.stops, dtype=np.int64)),
            has_stop_topic=has_stop_topic,
            end_ns=end_ns,
            stop_intervals_ns=_frozen(self._stop_intervals(end_ns)),
            wrench_problems=problems,
        )
