"""RECORDING.md v2 on the reader's side: tf frames, wrenches in the sensor's frame, SafetyMode
stops, definitions from the bag, folders of sessions, and errors on one line.

The bags are built here with rosbags' writers directly (not with ``write_session``): a typical
UR cell's tree, ``world -> tool0`` moving (the robot carries the clamped part), ``tool0 ->
workpiece`` static (the clamp), ``world -> camera_link -> camera_depth_optical_frame`` static (the
sensor), scans in the optical frame, commands in ``world``, wrenches in ``tool0``. The expected
values are computed by hand with 4 x 4 matrices, not with the reader's scipy code.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import InputError
from pipeline.io.bags import read_session, write_session
from pipeline.io.pointcloud2 import encode_xyz, make_header
from pipeline.io.poses import action_to_pose, quaternion_to_matrix
from pipeline.io.recording import SAFETY_MODE, SAFETY_MODE_MSG, CommandMsg, ScanMsg, Session
from pipeline.io.tf_tree import TfSample, TfTree, TfUnconnectedError
from pipeline.perception.steps import segment_steps

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_767_225_600 * 10**9
"""The recordings' clock starts here (ns)."""
MS = 1_000_000
FORMATS = ("ros1", "ros2-sqlite3", "ros2-mcap")


def ns(seconds: float) -> int:
    return T0 + round(seconds * 1e9)


def _store(ros1: bool) -> Any:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    types = get_types_from_msg(SAFETY_MODE_MSG, SAFETY_MODE)
    if ros1:  # Noetic's store lacks tf2_msgs; its definition is one line
        types.update(
            get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
        )
    store.register(types)
    return store


STORES = {"ros1": _store(True), "ros2": _store(False)}


# -- the cell's frames, by hand -----------------------------------------------------------------------


def rot_x(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def hom(r: np.ndarray, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, t
    return m


H = math.sqrt(0.5)
CLAMP = ((0.01, -0.02, 0.12), (H, 0.0, 0.0, H), rot_x(90))
"""tool0 -> workpiece: the part clamped 12 cm below the flange, turned 90 deg about x."""
CAMERA = ((0.6, -0.2, 0.4), (0.0, 0.0, H, H), rot_z(90))
"""world -> camera_link."""
OPTICAL = ((0.0, 0.015, 0.0), (-0.5, 0.5, -0.5, 0.5), np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]]))
"""camera_link -> camera_depth_optical_frame: z forward, x right, y down (REP 103)."""
OMEGA_DEG_S = 10.0
OPT = "camera_depth_optical_frame"


def tool0_pose(
    t_s: float,
) -> tuple[tuple[float, float, float], tuple[float, float, float, float], np.ndarray]:
    """world -> tool0 at t_s seconds after T0: translation linear in time, rotation about z at a
    constant rate (so linear-and-slerp interpolation between samples is exact)."""
    angle = math.radians(OMEGA_DEG_S * t_s)
    t = (0.4 + 0.02 * t_s, 0.1 - 0.01 * t_s, 0.5)
    return t, (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)), rot_z(OMEGA_DEG_S * t_s)


def world_from_workpiece(t_s: float) -> np.ndarray:
    t, _, r = tool0_pose(t_s)
    return hom(r, t) @ hom(CLAMP[2], CLAMP[0])


def world_from_optical() -> np.ndarray:
    return hom(CAMERA[2], CAMERA[0]) @ hom(OPTICAL[2], OPTICAL[0])


def apply(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ m[:3, :3].T + m[:3, 3]


def test_the_hand_written_quaternions_are_the_hand_written_matrices() -> None:
    for _, q, r in (CLAMP, CAMERA, OPTICAL, tool0_pose(1.7)):
        np.testing.assert_allclose(quaternion_to_matrix(np.array(q)), r, atol=1e-15)


# -- the tf tree (pure) ------------------------------------------------------------------------------


def cell_tree(*, camera: bool = True, moving: tuple[float, ...] = (0.0, 2.0)) -> TfTree:
    """Static clamp and camera; world -> tool0 sampled at ``moving`` (s)."""
    samples = [TfSample("tool0", "workpiece", T0, CLAMP[0], CLAMP[1], True)]
    if camera:
        samples.append(TfSample("world", "camera_link", T0, CAMERA[0], CAMERA[1], True))
        samples.append(TfSample("camera_link", OPT, T0, OPTICAL[0], OPTICAL[1], True))
    for t_s in moving:
        t, q, _ = tool0_pose(t_s)
        samples.append(TfSample("world", "tool0", ns(t_s), t, q, False))
    return TfTree(samples)


def test_tf_chain_with_moving_and_static_edges_against_hand_computed_transforms() -> None:
    # Two samples of world -> tool0, 2 s apart, a 120 deg turn between them: slerp at 0.5 s is
    # 30 deg exactly (a normalised linear blend of the quaternions would give 27.8 deg).
    TURN_120 = (0.0, 0.0, math.sin(math.radians(60)), math.cos(math.radians(60)))
    samples = [TfSample("tool0", "workpiece", T0, CLAMP[0], CLAMP[1], True),
               TfSample("world", "camera_link", T0, CAMERA[0], CAMERA[1], True),
               TfSample("camera_link", "camera_depth_optical_frame", T0, OPTICAL[0], OPTICAL[1], True),
               TfSample("world", "tool0", ns(0.0), (0.4, 0.1, 0.5), (0.0, 0.0, 0.0, 1.0), False),
               TfSample("world", "tool0", ns(2.0), (0.44, 0.06, 0.5), TURN_120, False)]  # fmt: skip
    tree = TfTree(samples)
    assert tree.frames == ("camera_depth_optical_frame", "camera_link", "tool0", "workpiece", "world")
    points = np.array([[0.0, 0.0, 0.0], [0.01, 0.02, -0.03], [-0.2, 0.1, 0.4]])
    tol = 100 * MS
    for t_s, angle, trans in ((0.0, 0.0, (0.4, 0.1, 0.5)), (0.5, 30.0, (0.41, 0.09, 0.5)),
                              (1.0, 60.0, (0.42, 0.08, 0.5)), (2.0, 120.0, (0.44, 0.06, 0.5)),
                              (2.05, 120.0, (0.44, 0.06, 0.5)), (-0.08, 0.0, (0.4, 0.1, 0.5))):  # fmt: skip
        world_wp = hom(rot_z(angle), trans) @ hom(CLAMP[2], CLAMP[0])
        wp_from_opt = np.linalg.inv(world_wp) @ world_from_optical()
        found = tree.lookup("workpiece", "camera_depth_optical_frame", [ns(t_s)], tol)
        assert found.gaps == (None,)
        np.testing.assert_allclose(found.motion.apply(points), apply(wp_from_opt, points), atol=1e-12)
        back = tree.lookup("camera_depth_optical_frame", "workpiece", [ns(t_s)], tol)
        np.testing.assert_allclose(
            back.motion.apply(points), apply(np.linalg.inv(wp_from_opt), points), atol=1e-12
        )
        world = tree.lookup("world", "workpiece", [ns(t_s)], tol)
        np.testing.assert_allclose(world.motion.apply(points), apply(world_wp, points), atol=1e-12)
    # Many stamps at once: each as alone.
    stamps = [ns(s) for s in (0.25, 1.5, 0.0, 1.999)]
    many = tree.lookup("workpiece", "camera_depth_optical_frame", stamps, tol)
    for i, stamp in enumerate(stamps):
        one = tree.lookup("workpiece", "camera_depth_optical_frame", [stamp], tol)
        np.testing.assert_allclose(many.motion.apply(points, i), one.motion.apply(points), atol=1e-12)
    # Beyond the tolerance: a gap naming the moving edge, its span and the stamp; static edges hold.
    far = tree.lookup("workpiece", "camera_depth_optical_frame", [ns(2.2), ns(1.0), ns(-0.5)], tol)
    assert [g is None for g in far.gaps] == [False, True, False]
    gap = far.gaps[0]
    assert gap is not None and (gap.parent, gap.child, gap.stamp_ns) == ("world", "tool0", ns(2.2))
    assert gap.describe("camera_depth_optical_frame", "workpiece") == (
        "in frame 'camera_depth_optical_frame' has no transform to 'workpiece' at stamp 1767225602.200 s "
        "(the moving transform 'world' -> 'tool0' is known from 1767225600.000 to 1767225602.000 s only, "
        "tolerance 0.1 s)"
    )
    static = tree.lookup("world", "camera_depth_optical_frame", [0, ns(1e6)], tol)
    assert static.gaps == (None, None)
    np.testing.assert_allclose(
        static.motion.apply(points, 1), apply(world_from_optical(), points), atol=1e-12
    )


def test_frames_the_tree_does_not_connect() -> None:
    tree = cell_tree(camera=False)
    assert tree.connects("tool0", "workpiece") and not tree.connects(
        "camera_depth_optical_frame", "workpiece"
    )
    with pytest.raises(TfUnconnectedError) as err:
        tree.lookup("workpiece", "camera_depth_optical_frame", [T0], 0)
    assert str(err.value) == (
        "frame 'camera_depth_optical_frame' is not connected to 'workpiece' "
        "(the tree's frames: 'tool0', 'workpiece', 'world')"
    )
    assert tree.lookup("workpiece", "workpiece", [T0, T0 + 1], 0).gaps == (None, None)


def test_one_moving_sample_holds_within_the_tolerance_only() -> None:
    tree = cell_tree(moving=(1.0,))
    found = tree.lookup("world", "tool0", [ns(0.95), ns(1.0), ns(1.2)], 100 * MS)
    assert [g is None for g in found.gaps] == [True, True, False]
    np.testing.assert_allclose(found.motion.apply(np.zeros(3), 0), [[0.42, 0.09, 0.5]], atol=1e-15)


# -- bags built by hand -------------------------------------------------------------------------------


@dataclass
class Bag:
    """Messages to write: ``(log time, topic, type, message)``, built with the container's types."""

    fmt: str
    records: list[tuple[int, str, str, Any]] = field(default_factory=list)

    @property
    def ts(self) -> Any:
        return STORES["ros1" if self.fmt == "ros1" else "ros2"]

    def header(self, stamp_ns: int, frame: str) -> Any:
        return make_header(self.ts, stamp_ns, frame)

    def scan(self, log_ns: int, points_m: np.ndarray, frame: str, stamp_ns: int | None = None) -> None:
        stamp = log_ns if stamp_ns is None else stamp_ns
        msg = encode_xyz(points_m, stamp_ns=stamp, frame_id=frame, typestore=self.ts)
        self.records.append((log_ns, "/grinding/scan", "sensor_msgs/msg/PointCloud2", msg))

    def command(self, log_ns: int, action: np.ndarray, frame: str, stamp_ns: int | None = None) -> None:
        t = self.ts.types
        position, q = action_to_pose(action)
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](*map(float, position)),
            orientation=t["geometry_msgs/msg/Quaternion"](*map(float, q)),
        )
        msg = t["geometry_msgs/msg/PoseStamped"](header=self.header(stamp_ns or log_ns, frame), pose=pose)
        self.records.append((log_ns, "/grinding/command", "geometry_msgs/msg/PoseStamped", msg))

    def wrench(self, log_ns: int, force, torque, frame: str, stamp_ns: int | None = None) -> None:
        t = self.ts.types
        vec = t["geometry_msgs/msg/Vector3"]
        wrench = t["geometry_msgs/msg/Wrench"](force=vec(*map(float, force)), torque=vec(*map(float, torque)))
        msg = t["geometry_msgs/msg/WrenchStamped"](
            header=self.header(stamp_ns or log_ns, frame), wrench=wrench
        )
        self.records.append((log_ns, "/grinding/wrench", "geometry_msgs/msg/WrenchStamped", msg))

    def mode(self, log_ns: int, mode: int, topic: str = "/grinding/protective_stop") -> None:
        self.records.append((log_ns, topic, SAFETY_MODE, self.ts.types[SAFETY_MODE](mode=mode)))

    def tf(self, log_ns: int, transforms, *, static: bool = False) -> None:
        """``transforms``: ``(stamp, parent, child, translation, quaternion)`` each."""
        t = self.ts.types
        stamped = [
            t["geometry_msgs/msg/TransformStamped"](
                header=self.header(stamp, parent),
                child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](*map(float, trans)),
                    rotation=t["geometry_msgs/msg/Quaternion"](*map(float, quat)),
                ),
            )
            for stamp, parent, child, trans, quat in transforms
        ]
        topic = "/tf_static" if static else "/tf"
        self.records.append(
            (log_ns, topic, "tf2_msgs/msg/TFMessage", t["tf2_msgs/msg/TFMessage"](transforms=stamped))
        )

    def cell_tree(self, start_s: float, end_s: float, *, camera: bool = True, period_s: float = 0.2) -> None:
        """/tf_static once at the start, /tf samples of world -> tool0 every ``period_s``."""
        static = [(ns(start_s), "tool0", "workpiece", CLAMP[0], CLAMP[1])]
        if camera:
            static.append((ns(start_s), "world", "camera_link", CAMERA[0], CAMERA[1]))
            static.append((ns(start_s), "camera_link", OPT, OPTICAL[0], OPTICAL[1]))
        self.tf(ns(start_s) - MS, static, static=True)
        for t_s in np.arange(start_s, end_s + 1e-9, period_s):
            trans, quat, _ = tool0_pose(float(t_s))
            self.tf(ns(float(t_s)) + MS, [(ns(float(t_s)), "world", "tool0", trans, quat)])

    def write(self, path: Path) -> Path:
        conns: dict[tuple[str, str], Any] = {}
        if self.fmt == "ros1":
            writer, serialize = Writer1(path), self.ts.serialize_ros1
        else:
            plugin = StoragePlugin.SQLITE3 if self.fmt == "ros2-sqlite3" else StoragePlugin.MCAP
            writer, serialize = Writer2(path, version=9, storage_plugin=plugin), self.ts.serialize_cdr
        with writer:
            for log_ns, topic, msgtype, msg in sorted(self.records, key=lambda r: r[0]):
                if (topic, msgtype) not in conns:
                    conns[topic, msgtype] = writer.add_connection(topic, msgtype, typestore=self.ts)
                writer.write(conns[topic, msgtype], log_ns, serialize(msg, msgtype))
        return path


def bag_path(tmp: Path, fmt: str, name: str = "cell") -> Path:
    return tmp / (f"{name}.bag" if fmt == "ros1" else name)


def plane_in(m: np.ndarray, action: np.ndarray) -> np.ndarray:
    """The action of the plane ``action`` (in the frame m maps from) in the frame m maps into."""
    roll, pitch = math.radians(action[0]), math.radians(action[1])
    n = np.array([math.sin(pitch), -math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch)])
    n2 = m[:3, :3] @ n
    p2 = apply(m, action[2] / 1000.0 * n[None])[0]
    return np.array(
        [math.degrees(math.atan2(-n2[1], n2[2])), math.degrees(math.asin(n2[0])), 1000.0 * p2 @ n2]
    )


SCAN_LATENCY = 30 * MS
WRENCH_LATENCY = 2 * MS


def write_v2(path: Path, fmt: str, session: Session, *, camera: bool = True, tf_span_s=None) -> Path:
    """``session`` (everything in workpiece) as a typical UR cell records it: scans in the optical
    frame (measured 30 ms before they are logged), commands in world, wrenches in tool0 (2 ms),
    the stop topic as given, the tf tree over ``tf_span_s`` (default: the session and 0.2 s)."""
    bag = Bag(fmt)
    first = min(s.stamp_ns for s in session.scans)
    start, end = tf_span_s or ((first - T0) / 1e9 - 0.2, (session.end_ns - T0) / 1e9 + 0.2)
    bag.cell_tree(start, end, camera=camera)
    opt_from_world = np.linalg.inv(world_from_optical())
    for scan in session.scans:
        stamp = scan.stamp_ns - SCAN_LATENCY
        m = opt_from_world @ world_from_workpiece((stamp - T0) / 1e9)
        bag.scan(
            scan.stamp_ns, apply(m, np.asarray(scan.points_mm) / 1000.0), "camera_depth_optical_frame", stamp
        )
    for cmd in session.commands:
        bag.command(
            cmd.stamp_ns, plane_in(world_from_workpiece((cmd.stamp_ns - T0) / 1e9), cmd.action), "world"
        )
    tool0_from_wp = hom(CLAMP[2], CLAMP[0])
    for stamp, force, torque in zip(
        session.wrench_stamps_ns, session.forces_n, session.torques_nm, strict=True
    ):
        f = CLAMP[2] @ force
        tau = CLAMP[2] @ torque + np.cross(tool0_from_wp[:3, 3], f)
        bag.wrench(int(stamp), f, tau, "tool0", int(stamp) - WRENCH_LATENCY)
    if session.has_stop_topic:
        t = bag.ts.types
        for stamp in session.stop_stamps_ns:
            bag.records.append(
                (
                    int(stamp),
                    "/grinding/protective_stop",
                    "std_msgs/msg/Bool",
                    t["std_msgs/msg/Bool"](data=True),
                )
            )
    return bag.write(path)


def synthetic_session(rng: np.random.Generator, steps: int = 3) -> Session:
    """Scans before and after each step (a few NaN points), commands, wrenches, one Bool stop."""
    scans, commands, wt = [], [], []
    for k in range(steps + 1):
        points = rng.uniform(-20, 20, (40 + k, 3))
        points[::9] = np.nan
        scans.append(ScanMsg(ns(k + 0.5), "workpiece", points))
        if k < steps:
            action = np.array([rng.uniform(-25, 25), rng.uniform(-25, 25), rng.uniform(5, 20)])
            commands.append(CommandMsg(ns(k + 1.0), "workpiece", action))
            wt.extend(ns(k + 1.2) + 50 * MS * np.arange(5))
    return Session(
        name="cell", sources=(), scans=tuple(scans), commands=tuple(commands),
        wrench_stamps_ns=np.array(wt, dtype=np.int64), forces_n=rng.normal(0, 20, (len(wt), 3)),
        torques_nm=rng.normal(0, 2, (len(wt), 3)), wrench_frame_ids=("workpiece",),
        stop_stamps_ns=np.array([ns(2.3)], dtype=np.int64), has_stop_topic=True, end_ns=scans[-1].stamp_ns,
    )  # fmt: skip


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_v2_bag_reads_as_its_v1_twin(tmp_path: Path, fmt: str) -> None:
    """The same session written in workpiece (v1) and through the cell's tf tree (v2)."""
    session = synthetic_session(np.random.default_rng(0))
    v1 = read_session(write_session(bag_path(tmp_path, fmt, "v1"), session, fmt))
    v2 = read_session(write_v2(bag_path(tmp_path, fmt, "v2"), fmt, session))
    assert len(v2.scans) == len(v1.scans) and len(v2.commands) == len(v1.commands)
    for a, b in zip(v2.scans, v1.scans, strict=True):
        assert (a.stamp_ns, a.frame_id, a.problem, a.tf_problem) == (b.stamp_ns, "workpiece", "", "")
        np.testing.assert_allclose(a.points_mm, b.points_mm, atol=2e-4)  # float32 metres in the optical frame
    for c, d in zip(v2.commands, v1.commands, strict=True):
        assert (c.stamp_ns, c.frame_id, c.problem, c.tf_problem) == (d.stamp_ns, "workpiece", "", "")
        np.testing.assert_allclose(c.action, d.action, atol=1e-9)
    np.testing.assert_array_equal(v2.wrench_stamps_ns, v1.wrench_stamps_ns)
    np.testing.assert_allclose(v2.forces_n, v1.forces_n, atol=1e-10)
    np.testing.assert_allclose(v2.torques_nm, v1.torques_nm, atol=1e-10)
    assert v2.wrench_frame_ids == ("workpiece",) and v2.wrench_problems == ()
    for s2, s1 in zip(segment_steps(v2), segment_steps(v1), strict=True):
        assert (s2.before, s2.after, s2.stop_marked, s2.problem) == (s1.before, s1.after, s1.stop_marked, "")
        assert s2.peak_force_n == pytest.approx(s1.peak_force_n, abs=1e-9) and s2.peak_force_n > 0


def test_a_wrench_in_tool0_gives_the_normal_force_of_the_same_wrench_in_workpiece(tmp_path: Path) -> None:
    action = np.array([20.0, -10.0, 12.0])
    force_wp = np.array([5.0, -12.0, -30.0])
    n = np.array([math.sin(math.radians(-10)), -math.sin(math.radians(20)) * math.cos(math.radians(-10)),
                  math.cos(math.radians(20)) * math.cos(math.radians(-10))])  # fmt: skip
    force_tool0 = CLAMP[2] @ force_wp  # Rx(90): (x, y, z) -> (x, -z, y)
    np.testing.assert_allclose(force_tool0, [5.0, 30.0, -12.0], atol=1e-12)
    peaks = {}
    for frame, force in (("tool0", force_tool0), ("workpiece", force_wp)):
        bag = Bag("ros2-mcap")
        bag.cell_tree(0.0, 3.0)
        bag.scan(ns(0.5), np.random.default_rng(1).uniform(-0.02, 0.02, (50, 3)), "workpiece")
        bag.command(ns(1.0), action, "workpiece")
        bag.wrench(ns(1.5), force, (0.0, 0.0, 0.0), frame)
        bag.scan(ns(2.5), np.random.default_rng(2).uniform(-0.02, 0.02, (50, 3)), "workpiece")
        session = read_session(bag.write(tmp_path / frame))
        np.testing.assert_allclose(session.forces_n, [force_wp], atol=1e-12)
        peaks[frame] = segment_steps(session)[0].peak_force_n
    assert peaks["tool0"] == pytest.approx(abs(force_wp @ n), abs=1e-12) == peaks["workpiece"]


# -- SafetyMode stops ------------------------------------------------------------------------------------


def safety_bag(fmt: str, modes: list[tuple[float, int]], topic: str = "/grinding/protective_stop") -> Bag:
    """Three steps (commands at 1, 2, 3 s; scans at 0.5, 1.5, 2.5, 3.5 s) and the modes given."""
    bag = Bag(fmt)
    rng = np.random.default_rng(3)
    for k in range(4):
        bag.scan(ns(k + 0.5), rng.uniform(-0.02, 0.02, (30, 3)), "workpiece")
    for k in range(3):
        bag.command(ns(k + 1.0), np.array([0.0, 0.0, 10.0]), "workpiece")
    for t_s, mode in modes:
        bag.mode(ns(t_s), mode, topic)
    return bag


@pytest.mark.parametrize("fmt", FORMATS)
def test_safety_mode_stops(tmp_path: Path, fmt: str) -> None:
    cases = {
        "middle": ([(0.0, 1), (2.3, 3), (2.6, 1)], [False, True, False], [[ns(2.3), ns(2.6)]]),
        # begins in step 1, lasts past the command of step 2 (through RECOVERY), ends in step 2
        "across": ([(0.0, 1), (1.8, 3), (2.4, 4), (2.5, 1)], [True, True, False], [[ns(1.8), ns(2.4)]]),
        "other stops do not count": ([(0.0, 1), (1.5, 5), (1.6, 1), (2.5, 7), (3.2, 12)], [False] * 3, []),
        "never cleared": ([(0.0, 1), (3.2, 3)], [False, False, True], [[ns(3.2), ns(3.5) + 1]]),
        "repeated while stopped": (
            [(1.2, 3), (1.3, 3), (1.4, 1)],
            [True, False, False],
            [[ns(1.2), ns(1.4)]],
        ),
    }
    for name, (modes, stopped, spans) in cases.items():
        path = safety_bag(fmt, modes).write(bag_path(tmp_path, fmt, name.replace(" ", "-")))
        session = read_session(path)
        assert session.has_stop_topic and session.stop_stamps_ns.shape == (0,), name
        np.testing.assert_array_equal(
            session.stop_intervals_ns, np.array(spans, dtype=np.int64).reshape(-1, 2)
        )
        assert [s.stop_marked for s in segment_steps(session)] == stopped, name


def test_safety_mode_on_the_ur_drivers_topic(tmp_path: Path) -> None:
    from pipeline.io.recording import RecordingTopics

    topic = "/io_and_status_controller/safety_mode"
    path = safety_bag("ros1", [(0.0, 1), (2.3, 3), (2.6, 1)], topic).write(tmp_path / "ur.bag")
    session = read_session(path, RecordingTopics(protective_stop=topic))
    assert [s.stop_marked for s in segment_steps(session)] == [False, True, False]
    assert not read_session(path).has_stop_topic


def test_a_bag_without_the_safety_mode_definition_names_the_topic_and_the_type(tmp_path: Path) -> None:
    import sqlite3

    path = safety_bag("ros2-sqlite3", [(0.0, 1), (2.3, 3)]).write(tmp_path / "humble")
    with sqlite3.connect(path / "humble.db3") as db:
        db.execute("DELETE FROM message_definitions WHERE topic_type = ?", (SAFETY_MODE,))
    with pytest.raises(InputError) as err:
        read_session(path)
    assert str(err.value) == (
        f"{path}: /grinding/protective_stop carries ur_dashboard_msgs/msg/SafetyMode, a type outside the "
        "standard ROS messages, and the bag carries no definition of it (ROS 1 connection headers, MCAP "
        "schemas or the ROS 2 message_definitions table)"
    )
    # A bag without any definition (ROS 2 Humble's sqlite3): the standard types come from rosbags'
    # own store, SafetyMode from nowhere.
    with sqlite3.connect(path / "humble.db3") as db:
        db.execute("DELETE FROM message_definitions")
    with pytest.raises(InputError, match="SafetyMode, a type outside"):
        read_session(path)
    # A standard type whose definition alone is missing comes from rosbags' own store.
    other = safety_bag("ros2-sqlite3", [(0.0, 1), (2.3, 3)]).write(tmp_path / "partial")
    with sqlite3.connect(other / "partial.db3") as db:
        db.execute("DELETE FROM message_definitions WHERE topic_type = 'geometry_msgs/msg/PoseStamped'")
    assert len(read_session(other).commands) == 3


# -- tf problems in bags -----------------------------------------------------------------------------


def test_a_scan_outside_the_tf_samples_makes_its_steps_unusable_and_keeps_the_others(tmp_path: Path) -> None:
    session = synthetic_session(np.random.default_rng(4))
    # /tf stops at 3.0 s: the last scan (logged 3.5 s, measured 3.47 s) lies 0.47 s beyond it.
    path = write_v2(tmp_path / "late", "ros2-sqlite3", session, tf_span_s=(0.0, 3.0))
    read = read_session(path)
    assert [bool(s.tf_problem) for s in read.scans] == [False, False, False, True]
    last = read.scans[-1]
    assert last.points_mm is None and last.frame_id == "camera_depth_optical_frame"
    steps = segment_steps(read)
    assert [s.problem for s in steps[:2]] == ["", ""]
    assert steps[2].problem == (
        "scan after in frame 'camera_depth_optical_frame' has no transform to 'workpiece' at stamp "
        "1767225603.470 s (the moving transform 'world' -> 'tool0' is known from 1767225600.000 to "
        "1767225603.000 s only, tolerance 0.1 s)"
    )
    # A wider tolerance reaches it.
    assert all(s.problem == "" for s in segment_steps(read_session(path, tf_tolerance_s=0.5)))


def test_wrenches_and_commands_outside_the_tf_samples(tmp_path: Path) -> None:
    """Scans in workpiece (no transform needed); wrenches and commands in world (a wrench in tool0
    needs the static clamp only), world -> tool0 sampled from 0 to 2 s only."""
    bag = Bag("ros2-mcap")
    bag.cell_tree(0.0, 2.0)
    rng = np.random.default_rng(5)
    for k in range(4):
        bag.scan(ns(k + 0.5), rng.uniform(-0.02, 0.02, (30, 3)), "workpiece")
    for k in range(3):
        bag.command(
            ns(k + 1.0), plane_in(world_from_workpiece(k + 1.0), np.array([5.0, -3.0, 10.0])), "world"
        )
    for t_s in (1.2, 1.3, 2.05, 2.5, 2.6):  # step 1: fine; step 2: 2.05 s within the tolerance, then not
        bag.wrench(ns(t_s), (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), "world", ns(t_s) - WRENCH_LATENCY)
    read = read_session(bag.write(tmp_path / "short"))
    assert [bool(c.tf_problem) for c in read.commands] == [False, False, True]
    np.testing.assert_allclose(read.commands[0].action, [5.0, -3.0, 10.0], atol=1e-9)
    assert np.isnan(read.commands[2].action).all() and read.commands[2].frame_id == "world"
    assert np.isnan(read.forces_n).any(axis=1).tolist() == [False, False, False, True, True]
    assert [t for t, _ in read.wrench_problems] == [ns(2.5), ns(2.6)]
    assert read.wrench_frame_ids == ("workpiece", "world")
    steps = segment_steps(read)
    assert steps[0].problem == "" and steps[0].peak_force_n > 0
    assert steps[1].problem == (
        "wrench in frame 'world' has no transform to 'workpiece' at stamp 1767225602.498 s (the moving "
        "transform 'world' -> 'tool0' is known from 1767225600.000 to 1767225602.000 s only, tolerance 0.1 s)"
    )
    assert steps[2].problem.startswith(
        "command in frame 'world' has no transform to 'workpiece' at stamp 1767225603.000 s"
    )


def test_a_frame_the_tree_does_not_connect_is_one_error_for_the_bag(tmp_path: Path) -> None:
    session = synthetic_session(np.random.default_rng(6))
    path = write_v2(tmp_path / "nocam.bag", "ros1", session, camera=False)
    with pytest.raises(InputError) as err:
        read_session(path)
    assert str(err.value) == (
        f"{path}: /grinding/scan is in frame 'camera_depth_optical_frame', which /tf and /tf_static do not "
        "connect to 'workpiece'; the bag's frames: tool0, workpiece, world"
    )


def test_a_v1_bag_in_other_frames_is_read_as_v1_did(tmp_path: Path) -> None:
    """No tf tree: frames kept as recorded (the step is named downstream), wrenches as recorded."""
    bag = Bag("ros1")
    bag.scan(ns(0.5), np.zeros((5, 3)), "camera")
    bag.command(ns(1.0), np.array([0.0, 0.0, 10.0]), "base_link")
    bag.wrench(ns(1.2), (0.0, 0.0, 7.0), (0.0, 0.0, 0.0), "tool0")
    session = read_session(bag.write(tmp_path / "v1.bag"))
    assert session.scans[0].frame_id == "camera" and session.commands[0].frame_id == "base_link"
    assert session.wrench_frame_ids == ("tool0",) and session.forces_n.tolist() == [[0.0, 0.0, 7.0]]


# -- through the CLI -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mesh_sessions() -> dict[str, Session]:
    """Sessions of object A scanned by the virtual sensor, every command above the part (no
    contact: every step usable with deviation 0), so that ``grind ingest`` has real scans."""
    import trimesh

    from pipeline.sim.scanner import ScannerModel, scan_mesh

    mesh = trimesh.load(ROOT / "data/objects/A_initial.stl")
    out = {}
    for seed, name in enumerate(("s0", "s1", "late", "nocam")):
        rng = np.random.default_rng(seed)
        scans = [
            ScanMsg(ns(k + 0.5), "workpiece", scan_mesh(mesh, ScannerModel(), rng).points) for k in range(4)
        ]
        above = [np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), 60.0]) for _ in range(3)]
        commands = [CommandMsg(ns(k + 1.0), "workpiece", a) for k, a in enumerate(above)]
        out[name] = Session(
            name=name, sources=(), scans=tuple(scans), commands=tuple(commands),
            wrench_stamps_ns=np.zeros(0, dtype=np.int64), forces_n=np.zeros((0, 3)),
            torques_nm=np.zeros((0, 3)),
            wrench_frame_ids=(), stop_stamps_ns=np.zeros(0, dtype=np.int64), has_stop_topic=True,
            end_ns=scans[-1].stamp_ns,
        )  # fmt: skip
    return out


def cli_params(tmp: Path) -> Path:
    params = {
        "objects": {"A": {"initial": str(ROOT / "data/objects/A_initial.stl"),
                          "target": str(ROOT / "data/objects/A_target.stl"), "base_top_mm": 12.0}},
        "recording": {"state_points": 256},
    }  # fmt: skip
    path = tmp / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return path


def ingest(*args: str, code: int) -> str:
    result = CliRunner().invoke(app, ["ingest", *args, "--object", "A"])
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    return result.output


def test_ingest_a_folder_of_sessions_and_a_late_scan(
    tmp_path: Path, mesh_sessions: dict[str, Session]
) -> None:
    params = cli_params(tmp_path)
    cells = tmp_path / "cells"
    cells.mkdir()
    write_v2(cells / "s1.bag", "ros1", mesh_sessions["s1"])
    write_v2(cells / "s0", "ros2-mcap", mesh_sessions["s0"])
    write_v2(cells / "late", "ros2-sqlite3", mesh_sessions["late"], tf_span_s=(0.0, 3.0))
    (cells / "s0.truth.json").write_text("{}")
    (cells / "notes.txt").write_text("not a bag")
    out = tmp_path / "steps.parquet"
    output = ingest(str(cells), "--params", str(params), "--out", str(out), code=0)
    table = pd.read_parquet(out)
    assert list(table["session"]) == ["late"] * 3 + ["s0"] * 3 + ["s1"] * 3  # name order
    assert list(table["step"]) == [1, 2, 3] * 3
    assert table.loc[table["session"] != "late", "usable"].all()
    late = table[table["session"] == "late"].set_index("step")
    assert list(late["usable"]) == [True, True, False]
    assert late.loc[3, "problem"].startswith(
        "scan after in frame 'camera_depth_optical_frame' has no transform"
    )
    lines = [line for line in output.splitlines() if "unusable" in line]
    assert lines == [
        f"ingest: unusable: late step 3: {late.loc[3, 'problem']}"
    ]  # one line, not wrapped at 80


def test_ingest_a_bag_missing_the_camera_frames_is_one_line(
    tmp_path: Path, mesh_sessions: dict[str, Session]
) -> None:
    params = cli_params(tmp_path)
    path = write_v2(tmp_path / "nocam.bag", "ros1", mesh_sessions["nocam"], camera=False)
    out = tmp_path / "nocam.parquet"
    output = ingest(str(path), "--params", str(params), "--out", str(out), code=2)
    assert output.strip("\n").splitlines() == [
        f"error: {path}: /grinding/scan is in frame 'camera_depth_optical_frame', which /tf and /tf_static "
        "do not connect to 'workpiece'; the bag's frames: tool0, workpiece, world"
    ]
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_an_error_is_one_line_whatever_the_terminal_width(tmp_path: Path) -> None:
    params = cli_params(tmp_path)
    text = tmp_path / "not-a-bag-but-a-rather-long-file-name-for-a-narrow-terminal.txt"
    text.write_text("hello\n")
    env = {
        **os.environ,
        "COLUMNS": "40",
        "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", "/tmp/numba-tests"),
    }
    result = subprocess.run(
        [sys.executable, "-c", "from pipeline.cli import main; main()", "ingest", str(text), "--object", "A",
         "--params", str(params), "--out", str(tmp_path / "x.parquet")],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and result.stderr.endswith("\n"), repr(result.stderr)
    assert result.stderr.startswith(f"error: {text}: not a readable ROS bag (")
