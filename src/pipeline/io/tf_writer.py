"""A session written in a robot cell's own frames: RECORDING.md v2 (``/tf``, ``/tf_static``, SafetyMode).

A v1 recording (:func:`pipeline.io.bag_writer.write_session` without ``tf``) holds every message in
``workpiece``. A v2 recording (``tf=TfRecording(...)``) holds each message where a real cell's
device publishes it, with the frame tree that connects them (``T_a_b`` below carries b-coordinates
into a-coordinates, ``p_a = T_a_b p_b``; a transform from ``a`` to ``b`` on ``/tf`` has
``header.frame_id = a``, ``child_frame_id = b`` and is ``T_a_b``):

- ``/tf_static`` (``RecordingTopics.tf_static``; one ``tf2_msgs/msg/TFMessage`` at the session's
  first stamp; latched in ROS 1, transient-local in ROS 2): ``tool0 -> workpiece`` (the clamp,
  :attr:`CellFrames.clamp`), ``world -> camera_link`` and ``camera_link ->
  camera_depth_optical_frame`` (the fixed 3D sensor; the optical frame has z forward, x right, y
  down). ``world -> camera_link`` is the camera *as calibrated*, which the hand-eye error moves off
  the true camera (:attr:`CellFrames.hand_eye_error_mm`).
- ``/tf`` (``RecordingTopics.tf``; every ``1 / rate_hz`` from the session's first stamp to its
  last): ``world -> tool0``, the robot carrying the clamped part (:func:`tool0_poses`): at rest at
  the sensor pose for every scan and command, to the belt during the approach, a stroke along the
  belt during the contact, back to the sensor before the scan after; a protective stop halts it
  until the operator resumes.
- Scans in ``camera_depth_optical_frame``: the session's workpiece-frame points carried by the inverse
  of the true chain at the scan's stamp, ``p_opt = (T_world_opt_true)^-1 T_world_tool0(t) T_tool0_wp p``.
- Commands in ``workpiece``, as the session holds them: the cutting plane is the planner's, in the
  part's frame (the chain is the identity for them).
- Wrenches in ``tool0`` (the F/T sensor at the flange): ``F_tool0 = R_clamp F_wp``, and the torque
  about tool0's origin, ``tau_tool0 = R_clamp tau_wp + t_clamp x F_tool0``.
- Stops as ``ur_dashboard_msgs/msg/SafetyMode`` on :attr:`CellFrames.stop_topic` (default the UR
  driver's ``/io_and_status_controller/safety_mode``), on every change: NORMAL (1) at the first stamp,
  PROTECTIVE_STOP (3) at each stop, NORMAL again when the operator resumes, ``OPERATOR_RESUME_S``
  later (before the scan after, so before the next command). The type is not a standard one: its
  definition (:data:`pipeline.io.recording.SAFETY_MODE_MSG`) is registered in the typestore and so
  written into the bag (ROS 1 connection header, ROS 2 sqlite3 ``message_definitions``, MCAP schema).

Every message with a header has ``header.stamp`` = its log time = the session time.

The hand-eye error ``E`` is a rigid motion of the workpiece frame (mm, rotation about its origin, as
:attr:`pipeline.sim.scanner.Scan.pose_error`): the written camera is ``T_world_opt = T_world_wp(sensor)
E T_wp_opt_true``, so a scan read back through the written chain is ``E p`` (``p`` the session's
points), a constant calibration error on top of each scan's own pose error, which a reader's
registration onto the CAD surface absorbs.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.io.pointcloud2 import make_header
from pipeline.io.recording import (
    PROTECTIVE_STOP,
    SAFETY_MODE,
    SAFETY_MODE_MSG,
    TF_MESSAGE,
    RecordingTopics,
    ScanMsg,
    Session,
)
from pipeline.types import FloatArray, IntArray

TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"
"""``tf2_msgs/msg/TFMessage``: in every ROS 2 typestore; the ROS 1 Noetic typestore of rosbags lacks
it, so it is registered from this definition (its ROS 1 md5 is tf2's, 94810edda583a504dfda3829e70d7eec)."""
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
NORMAL = 1
"""``SAFETY_MODES[NORMAL] == "NORMAL"``: the mode outside any stop."""

UR_SAFETY_MODE_TOPIC = "/io_and_status_controller/safety_mode"
WORLD, TOOL0, CAMERA_LINK, OPTICAL = "world", "tool0", "camera_link", "camera_depth_optical_frame"

MOVE_MARGIN_S = 0.05
"""The robot comes to rest this long before a contact and a scan, and leaves the sensor this long
after a command: scans and commands fall where ``world -> tool0`` does not change."""
OPERATOR_RESUME_S = 0.3
"""From a protective stop to the operator's resume (SafetyMode back to NORMAL)."""


@dataclass(frozen=True, eq=False)
class StepTimes:
    """When a step's phases happen, session ns (log time)."""

    command_ns: int
    contact_ns: int
    """First contact with the belt (the end of the approach)."""
    contact_end_ns: int
    """The end of the contact window (where the retract begins; a stop ends the contact earlier)."""
    scan_ns: int
    """The scan after the step."""


def _check_rigid(name: str, t: FloatArray) -> None:
    t = np.asarray(t, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise ValueError(f"{name} must be a finite (4, 4) transform, got shape {t.shape}")
    r = t[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-9) or np.linalg.det(r) < 0 or (t[3] != [0, 0, 0, 1]).any():
        raise ValueError(f"{name} is not a rigid transform (orthonormal rotation, last row 0 0 0 1)")


def invert(t: FloatArray) -> FloatArray:
    """The inverse of a rigid ``(4, 4)`` transform."""
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


@dataclass(frozen=True, eq=False)
class CellFrames:
    """The cell's frames: every ``(4, 4)`` transform is ``T_parent_child`` in metres unless named mm."""

    tool0_at_sensor: FloatArray
    """``T_world_tool0`` where the part is scanned (and where the robot waits for each command)."""
    tool0_at_belt: FloatArray
    """``T_world_tool0`` at the first contact with the belt."""
    stroke_m: FloatArray
    """``(3,)`` world: how far tool0 travels along the belt during a whole contact."""
    clamp: FloatArray
    """``T_tool0_workpiece``: the clamp, static."""
    camera_in_workpiece: FloatArray
    """``T_workpiece_optical``: the true sensor's optical frame seen from the part at the sensor pose."""
    link_to_optical: FloatArray
    """``T_camera_link_optical``: static, the optical frame's rotation (and offset) in the camera."""
    hand_eye_error_mm: FloatArray = dataclasses.field(default_factory=lambda: np.eye(4))
    """``E``, mm, workpiece frame: a scan read through the written chain is ``E p``."""
    workpiece_frame: str = "workpiece"
    rate_hz: float = 125.0
    """``/tf`` rate (a UR controller's 125 Hz)."""
    stop_topic: str = UR_SAFETY_MODE_TOPIC

    def __post_init__(self) -> None:
        for name in ("tool0_at_sensor", "tool0_at_belt", "clamp", "camera_in_workpiece", "link_to_optical"):
            _check_rigid(name, getattr(self, name))
        _check_rigid("hand_eye_error_mm", self.hand_eye_error_mm)
        if np.shape(self.stroke_m) != (3,) or not np.isfinite(self.stroke_m).all():
            raise ValueError(f"stroke_m must be a finite (3,) vector, got {self.stroke_m}")
        if not self.rate_hz > 0.0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not self.workpiece_frame or self.workpiece_frame in (WORLD, TOOL0, CAMERA_LINK, OPTICAL):
            raise ValueError(f"workpiece_frame must be a frame of its own, got {self.workpiece_frame!r}")

    @property
    def hand_eye_error_m(self) -> FloatArray:
        e = np.array(self.hand_eye_error_mm, dtype=np.float64)
        e[:3, 3] /= 1000.0
        return e

    def camera_true(self) -> FloatArray:
        """``T_world_optical`` of the real sensor."""
        return self.tool0_at_sensor @ self.clamp @ self.camera_in_workpiece

    def camera_calibrated(self) -> FloatArray:
        """``T_world_optical`` as the cell's calibration has it (written on ``/tf_static``)."""
        return self.tool0_at_sensor @ self.clamp @ self.hand_eye_error_m @ self.camera_in_workpiece

    def camera_link(self) -> FloatArray:
        """``T_world_camera_link`` as calibrated (written on ``/tf_static``)."""
        return self.camera_calibrated() @ invert(self.link_to_optical)


@dataclass(frozen=True, eq=False)
class TfRecording:
    """What a v2 recording needs beyond the session: the cell's frames and the steps' timing."""

    frames: CellFrames
    steps: tuple[StepTimes, ...]


def register_types(typestore: Any) -> None:
    """Add ``SafetyMode`` (and ``TFMessage`` where missing: ROS 1) to ``typestore``."""
    from rosbags.typesys import get_types_from_msg

    missing: dict[str, Any] = {}
    if SAFETY_MODE not in typestore.types:
        missing.update(get_types_from_msg(SAFETY_MODE_MSG, SAFETY_MODE))
    if TF_MESSAGE not in typestore.types:
        missing.update(get_types_from_msg(TF_MESSAGE_MSG, TF_MESSAGE))
    if missing:
        typestore.register(missing)


def _minimum_jerk(u: FloatArray) -> FloatArray:
    """``10 u^3 - 15 u^4 + 6 u^5`` on ``[0, 1]``: no velocity and no acceleration at either end."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


def _stops_by_step(steps: Sequence[StepTimes], stops_ns: IntArray) -> list[int | None]:
    """The first stop inside each step (from its command to its scan after), or None."""
    out: list[int | None] = []
    for step in steps:
        inside = [int(s) for s in stops_ns if step.command_ns <= int(s) <= step.scan_ns]
        out.append(min(inside) if inside else None)
    return out


def _keyframes(rec: TfRecording, stops_ns: IntArray) -> tuple[IntArray, FloatArray]:
    """Key times (ns, non-decreasing) and ``T_world_tool0`` there; between keys :func:`tool0_poses`
    moves with a minimum-jerk profile (translation straight, rotation along the geodesic), before
    the first and after the last it rests at the sensor pose."""
    f = rec.frames
    sensor, belt = f.tool0_at_sensor, f.tool0_at_belt
    belt_end = belt.copy()
    belt_end[:3, 3] += f.stroke_m
    margin, resume = round(MOVE_MARGIN_S * 1e9), round(OPERATOR_RESUME_S * 1e9)
    keys: list[tuple[int, FloatArray]] = []
    for t, (step, stop) in enumerate(zip(rec.steps, _stops_by_step(rec.steps, stops_ns), strict=True), 1):
        keys += [(step.command_ns + margin, sensor), (step.contact_ns - margin, belt)]
        keys.append((step.contact_ns, belt))
        if stop is None:
            keys.append((step.contact_end_ns, belt_end))
        else:  # halted where it was until the operator resumes (and the contact window is over)
            span = max(step.contact_end_ns - step.contact_ns, 1)
            u = _minimum_jerk(np.array([(stop - step.contact_ns) / span]))
            held = _between(belt[None], belt_end[None], np.zeros(1, dtype=np.int64), u)[0]
            keys += [(max(stop, step.contact_ns), held), (max(step.contact_end_ns, stop + resume), held)]
        keys.append((step.scan_ns - margin, sensor))
        times = [k[0] for k in keys]
        if any(b < a for a, b in itertools.pairwise(times)):
            raise ValueError(f"step {t}: its phases leave the robot no time to move ({times[-7:]} ns)")
    if not keys:
        return np.zeros(1, dtype=np.int64), sensor[None]
    return np.array([k[0] for k in keys], dtype=np.int64), np.stack([k[1] for k in keys])


def _between(a: FloatArray, b: FloatArray, index: IntArray, s: FloatArray) -> FloatArray:
    """``(N, 4, 4)``: the pose a fraction ``s`` from ``a[index]`` to ``b[index]`` (straight line, slerp)."""
    ra, rb = Rotation.from_matrix(a[index, :3, :3]), Rotation.from_matrix(b[index, :3, :3])
    rel = (ra.inv() * rb).as_rotvec()
    out = np.zeros((len(s), 4, 4))
    out[:, :3, :3] = (ra * Rotation.from_rotvec(s[:, None] * rel)).as_matrix()
    out[:, :3, 3] = a[index, :3, 3] + s[:, None] * (b[index, :3, 3] - a[index, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def tool0_poses(rec: TfRecording, stops_ns: IntArray, stamps_ns: Sequence[int] | IntArray) -> FloatArray:
    """``(N, 4, 4)`` ``T_world_tool0`` at ``stamps_ns`` (before the first key: the sensor pose).

    ``stops_ns`` are the session's protective stops: the robot halts at each until the operator
    resumes. Exact where the robot is at rest: a scan or command stamp gives the sensor pose itself.
    """
    times, poses = _keyframes(rec, np.asarray(stops_ns, dtype=np.int64))
    t = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    if len(times) == 1:
        return np.repeat(poses, len(t), axis=0)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    span = (times[i + 1] - times[i]).astype(np.float64)
    u = np.where(span > 0, (t - times[i]) / np.maximum(span, 1.0), 1.0)
    return _between(poses, poses[1:], i, _minimum_jerk(u))


def _apply(t: FloatArray, points_mm: FloatArray) -> FloatArray:
    """``t`` (metres) applied to points in mm."""
    return (points_mm / 1000.0 @ t[:3, :3].T + t[:3, 3]) * 1000.0


def in_cell_frames(session: Session, rec: TfRecording) -> Session:
    """``session`` with its scans in the optical frame and its wrenches in ``tool0``, and no Bool stops.

    Commands stay as they are (in ``workpiece``); the stops are written as SafetyMode by
    :func:`frame_records`.
    """
    f = rec.frames
    stamps = [s.stamp_ns for s in session.scans]
    world_tool0 = tool0_poses(rec, session.stop_stamps_ns, stamps) if stamps else np.zeros((0, 4, 4))
    optical_world = invert(f.camera_true())
    scans = []
    for scan, pose in zip(session.scans, world_tool0, strict=True):
        if scan.points_mm is None:
            scans.append(ScanMsg(scan.stamp_ns, OPTICAL, None, scan.problem))
            continue
        points = _apply(optical_world @ pose @ f.clamp, np.asarray(scan.points_mm, dtype=np.float64))
        scans.append(ScanMsg(scan.stamp_ns, OPTICAL, points))
    rot, shift = f.clamp[:3, :3], f.clamp[:3, 3]
    forces = np.asarray(session.forces_n, dtype=np.float64).reshape(-1, 3) @ rot.T
    torques = np.asarray(session.torques_nm, dtype=np.float64).reshape(-1, 3) @ rot.T
    torques += np.cross(shift, forces)
    return dataclasses.replace(
        session, scans=tuple(scans), forces_n=forces, torques_nm=torques, wrench_frame_ids=(TOOL0,),
        stop_stamps_ns=np.zeros(0, dtype=np.int64), has_stop_topic=False,
    )  # fmt: skip


def safety_modes(session: Session, rec: TfRecording) -> list[tuple[int, int]]:
    """``(stamp, mode)`` on every change: NORMAL at the start, PROTECTIVE_STOP at each stop, NORMAL
    again at the resume; empty where the session has no stop topic."""
    if not session.has_stop_topic:
        return []
    resume = round(OPERATOR_RESUME_S * 1e9)
    modes = [(_start_ns(session, rec), NORMAL)]
    for stop in sorted(int(s) for s in session.stop_stamps_ns):
        modes += [(stop, PROTECTIVE_STOP), (stop + resume, NORMAL)]
    return modes


def _start_ns(session: Session, rec: TfRecording) -> int:
    firsts = [s.stamp_ns for s in session.scans[:1]] + [c.stamp_ns for c in session.commands[:1]]
    firsts += [s.command_ns for s in rec.steps[:1]]
    return min(firsts) if firsts else 0


def _transform(typestore: Any, stamp: int, parent: str, child: str, t: FloatArray, q: FloatArray) -> Any:
    types = typestore.types
    vector, quaternion = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    x, y, z = (float(v) for v in t[:3, 3])
    qx, qy, qz, qw = (float(v) for v in q)
    return types[TRANSFORM_STAMPED](
        header=make_header(typestore, stamp, parent),
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=vector(x=x, y=y, z=z), rotation=quaternion(x=qx, y=qy, z=qz, w=qw)
        ),
    )


def _quaternions(rotations: FloatArray) -> FloatArray:
    """``(N, 4)`` ``(x, y, z, w)`` of ``(N, 3, 3)`` rotations, each on the hemisphere of the one before
    (``w >= 0`` for the first), so that consecutive samples are near in any interpolation."""
    q = Rotation.from_matrix(rotations).as_quat()
    if len(q) and q[0, 3] < 0:
        q[0] = -q[0]
    for k in range(1, len(q)):
        if q[k] @ q[k - 1] < 0:
            q[k] = -q[k]
    return q


def frame_records(
    session: Session, rec: TfRecording, topics: RecordingTopics, typestore: Any, ros1: bool
) -> tuple[list[tuple[int, str, Any]], dict[str, str], dict[str, dict[str, Any]]]:
    """The frame tree and the safety modes of a v2 recording of ``session``.

    Returns
    -------
    records : ``(log time, topic, message)`` in time order: ``topics.tf_static`` once at the start,
        ``topics.tf`` at ``rate_hz`` from the start to the session's last stamp (the last resume
        included), the SafetyMode changes.
    types : topic -> message type of the topics written.
    options : topic -> extra ``add_connection`` arguments (ROS 1 latching, ROS 2 transient-local QoS
        for ``/tf_static`` and the safety mode, as their publishers latch them).
    """
    f = rec.frames
    start = _start_ns(session, rec)
    modes = safety_modes(session, rec)
    end = max([session.end_ns, start] + [m[0] for m in modes])
    period = round(1e9 / f.rate_hz)
    samples = start + period * np.arange(-(-(end - start) // period) + 1, dtype=np.int64)
    poses = tool0_poses(rec, session.stop_stamps_ns, samples)
    tfm = typestore.types[TF_MESSAGE]
    static = [
        (TOOL0, f.workpiece_frame, f.clamp), (WORLD, CAMERA_LINK, f.camera_link()),
        (CAMERA_LINK, OPTICAL, f.link_to_optical),
    ]  # fmt: skip
    records: list[tuple[int, str, Any]] = [
        (start, topics.tf_static, tfm(transforms=[
            _transform(typestore, start, p, c, t, _quaternions(t[None, :3, :3])[0]) for p, c, t in static
        ])),
    ]  # fmt: skip
    quats = _quaternions(poses[:, :3, :3])
    records += [
        (int(s), topics.tf, tfm(transforms=[_transform(typestore, int(s), WORLD, TOOL0, t, q)]))
        for s, t, q in zip(samples, poses, quats, strict=True)
    ]
    safety = typestore.types[SAFETY_MODE]
    records += [(stamp, f.stop_topic, safety(mode=mode)) for stamp, mode in modes]
    records.sort(key=lambda r: r[0])
    types = {topics.tf_static: TF_MESSAGE, topics.tf: TF_MESSAGE}
    if modes:
        types[f.stop_topic] = SAFETY_MODE
    return records, types, _latched(ros1, [t for t in types if t != topics.tf])


def _latched(ros1: bool, topics: list[str]) -> dict[str, dict[str, Any]]:
    if ros1:
        return {t: {"latching": 1} for t in topics}
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    forever = QosTime(9223372036, 854775807)  # rosbag2's "infinite" duration
    qos = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, forever,
              forever, QosLiveliness.AUTOMATIC, forever, False)  # fmt: skip
    return {t: {"offered_qos_profiles": [qos]} for t in topics}
