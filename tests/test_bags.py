"""Recordings in and out: round trips on every container, pose conventions, and bad bags."""

from __future__ import annotations

import dataclasses
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from pipeline.errors import InputError
from pipeline.io.bags import (
    FORMATS,
    CommandMsg,
    RecordingTopics,
    ScanMsg,
    Session,
    action_to_pose,
    pose_to_action,
    read_session,
    write_session,
)
from pipeline.io.pointcloud2 import encode_xyz, make_header
from pipeline.io.poses import quaternion_to_matrix

ROS1 = get_typestore(Stores.ROS1_NOETIC)
NAMES = {"ros1": "cell.bag", "ros2-sqlite3": "cell", "ros2-mcap": "cell"}


def make_session(rng: np.random.Generator, *, steps: int = 3, stop: bool = True, t0: int = 10**18) -> Session:
    """Scans before and after each step (a few NaN points each), commands, wrenches, one stop."""
    ms = 1_000_000
    scans, commands = [], []
    wt: list[int] = []
    for k in range(steps + 1):
        points = rng.uniform(-20, 20, (30 + k, 3))
        points[::7] = np.nan
        scans.append(ScanMsg(t0 + 1000 * ms * k, "workpiece", points))
        if k < steps:
            action = np.array([rng.uniform(-25, 25), rng.uniform(-25, 25), rng.uniform(5, 20)])
            commands.append(CommandMsg(t0 + 1000 * ms * k + 100 * ms, "workpiece", action))
            wt.extend(t0 + 1000 * ms * k + 200 * ms + 50 * ms * np.arange(4))
    return Session(
        name="cell",
        sources=(),
        scans=tuple(scans),
        commands=tuple(commands),
        wrench_stamps_ns=np.array(wt, dtype=np.int64),
        forces_n=rng.normal(0, 20, (len(wt), 3)),
        torques_nm=rng.normal(0, 2, (len(wt), 3)),
        wrench_frame_ids=("tool0",),
        stop_stamps_ns=np.array([t0 + 1300 * ms] if stop else [], dtype=np.int64),
        has_stop_topic=stop,
        end_ns=scans[-1].stamp_ns,
    )


def assert_same(read: Session, written: Session, *, float32: bool = True) -> None:
    assert len(read.scans) == len(written.scans)
    for got, want in zip(read.scans, written.scans, strict=True):
        assert (got.stamp_ns, got.frame_id, got.problem) == (want.stamp_ns, want.frame_id, "")
        assert want.points_mm is not None and got.points_mm is not None
        finite = want.points_mm[np.isfinite(want.points_mm).all(axis=1)]
        expected = (finite / 1000).astype(np.float32).astype(np.float64) * 1000 if float32 else finite
        np.testing.assert_allclose(got.points_mm, expected, rtol=1e-12, atol=1e-12)
        if float32:
            assert np.abs(got.points_mm - finite).max() < 20 * 2.0**-24  # float32 of 20 mm, in metres
    assert len(read.commands) == len(written.commands)
    for got_c, want_c in zip(read.commands, written.commands, strict=True):
        assert (got_c.stamp_ns, got_c.frame_id, got_c.problem) == (want_c.stamp_ns, want_c.frame_id, "")
        np.testing.assert_allclose(got_c.action, want_c.action, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(read.wrench_stamps_ns, written.wrench_stamps_ns)
    np.testing.assert_array_equal(read.forces_n, written.forces_n)
    np.testing.assert_array_equal(read.torques_nm, written.torques_nm)
    assert read.wrench_frame_ids == written.wrench_frame_ids
    np.testing.assert_array_equal(read.stop_stamps_ns, written.stop_stamps_ns)
    assert read.has_stop_topic == written.has_stop_topic
    assert read.end_ns == written.end_ns


@pytest.mark.parametrize(
    ("fmt", "layout"),
    [
        ("ros1", {}),
        ("ros1", {"scan_dtype": "float64", "big_endian": True, "extra_fields": True}),
        ("ros2-sqlite3", {}),
        ("ros2-sqlite3", {"extra_fields": True, "organized": 8}),
        ("ros2-mcap", {}),
        ("ros2-mcap", {"scan_dtype": "float64", "big_endian": True, "organized": 5}),
    ],
)
def test_round_trip(tmp_path: Path, fmt, layout) -> None:
    session = make_session(np.random.default_rng(0))
    path = write_session(tmp_path / NAMES[fmt], session, fmt, **layout)
    read = read_session([path])
    assert read.name == "cell" and read.sources == (str(path),)
    assert_same(read, session, float32=layout.get("scan_dtype", "float32") == "float32")
    assert all(not s.points_mm.flags.writeable for s in read.scans if s.points_mm is not None)
    assert [p.name for p in tmp_path.iterdir()] == [NAMES[fmt]]  # no temporary sibling left


@pytest.mark.parametrize("fmt", FORMATS)
def test_stop_topic_absent_or_silent(tmp_path: Path, fmt) -> None:
    rng = np.random.default_rng(1)
    absent = make_session(rng, stop=False)
    assert read_session(write_session(tmp_path / NAMES[fmt], absent, fmt)).has_stop_topic is False
    silent = dataclasses.replace(absent, has_stop_topic=True)
    read = read_session(write_session(tmp_path / NAMES[fmt], silent, fmt))
    assert read.has_stop_topic is True and read.stop_stamps_ns.shape == (0,)


def test_custom_topic_names(tmp_path: Path) -> None:
    topics = RecordingTopics(
        scan="/cell/points", command="/cell/plane", wrench="/ft", protective_stop="/stop"
    )
    session = make_session(np.random.default_rng(2))
    path = write_session(tmp_path / "s.bag", session, "ros1", topics)
    assert_same(read_session([path], topics), session)
    with pytest.raises(InputError, match="no /grinding/scan messages"):
        read_session([path])
    with pytest.raises(ValueError, match="distinct"):
        RecordingTopics(scan="/a", command="/a")


def test_split_session_over_two_ros1_bags(tmp_path: Path) -> None:
    session = make_session(np.random.default_rng(3), steps=4)
    cut = session.commands[2].stamp_ns - 1

    def part(early: bool) -> Session:
        keep = (lambda t: t <= cut) if early else (lambda t: t > cut)
        w = np.array([keep(t) for t in session.wrench_stamps_ns])
        return dataclasses.replace(
            session,
            scans=tuple(s for s in session.scans if keep(s.stamp_ns)),
            commands=tuple(c for c in session.commands if keep(c.stamp_ns)),
            wrench_stamps_ns=session.wrench_stamps_ns[w],
            forces_n=session.forces_n[w],
            torques_nm=session.torques_nm[w],
            stop_stamps_ns=session.stop_stamps_ns[[keep(t) for t in session.stop_stamps_ns]],
        )

    first = write_session(tmp_path / "cell_0.bag", part(True), "ros1")
    second = write_session(tmp_path / "cell_1.bag", part(False), "ros1")
    assert len(read_session([first]).scans) < len(session.scans)
    for order in ([first, second], [second, first]):  # log time orders, not the argument order
        read = read_session(order)
        assert read.name == "cell"
        assert read.sources == tuple(str(p) for p in order)
        assert_same(read, session)
    # a broken part is named as the culprit
    second.write_bytes(second.read_bytes()[: second.stat().st_size // 2])
    with pytest.raises(InputError) as err:
        read_session([first, second])
    assert str(err.value).startswith(f"{second}: ")


def test_write_replaces_whole_and_atomically(tmp_path: Path, monkeypatch) -> None:
    session = make_session(np.random.default_rng(4))
    dest = tmp_path / "cell"
    dest.mkdir()
    (dest / "stale.txt").write_text("old")
    write_session(dest, session, "ros2-mcap")
    assert sorted(p.name for p in dest.iterdir()) == ["cell.mcap", "metadata.yaml"]
    write_session(dest, session, "ros2-sqlite3")
    assert sorted(p.name for p in dest.iterdir()) == ["cell.db3", "metadata.yaml"]

    bag = write_session(tmp_path / "cell.bag", session, "ros1")
    before = bag.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(Writer1, "write", boom)
    with pytest.raises(OSError, match="disk full"):
        write_session(bag, dataclasses.replace(session, scans=session.scans[:1]), "ros1")
    assert bag.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell", "cell.bag"]
    with pytest.raises(ValueError, match=r"\*\.bag"):
        write_session(tmp_path / "cell", session, "ros1")
    with pytest.raises(ValueError, match="fmt"):
        write_session(tmp_path / "x.bag", session, "ros3")


# -- pose <-> action ------------------------------------------------------------------------------


def rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a rotation matrix (w > 0 branch; fine for the small rotations used here)."""
    w = math.sqrt(1 + np.trace(r)) / 2
    return np.array(
        [(r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w), w]
    )


def test_pose_action_round_trip() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        action = np.array([rng.uniform(-25, 25), rng.uniform(-25, 25), rng.uniform(-30, 30)])
        position, q = action_to_pose(action)
        rot = rx(math.radians(action[0])) @ ry(math.radians(action[1]))
        np.testing.assert_allclose(quaternion_to_matrix(q), rot, atol=1e-12)
        np.testing.assert_allclose(position, action[2] / 1000 * rot[:, 2], atol=1e-15)
        back, problem = pose_to_action(position, q)
        assert problem == ""
        np.testing.assert_allclose(back, action, rtol=0, atol=1e-9)
        # any point of the plane gives the same z: slide the position along the plane
        tangent = rot[:, 0] * rng.normal() + rot[:, 1] * rng.normal()
        np.testing.assert_allclose(pose_to_action(position + 0.01 * tangent, q)[0], action, atol=1e-9)
        np.testing.assert_allclose(pose_to_action(position, -q)[0], action, atol=1e-9)  # q and -q alike


def test_yaw_and_bad_quaternions_are_problems() -> None:
    rot = rx(math.radians(10)) @ ry(math.radians(-5))
    position = 0.012 * rot[:, 2]
    _, problem = pose_to_action(position, matrix_to_quaternion(rot @ rz(math.radians(3.2))))
    assert problem == "orientation has a yaw of 3.2 deg (must be 0)"
    _, problem = pose_to_action(position, matrix_to_quaternion(rot @ rz(math.radians(-0.5))))
    assert problem == "orientation has a yaw of -0.5 deg (must be 0)"
    action, problem = pose_to_action(position, matrix_to_quaternion(rot @ rz(math.radians(0.05))))
    assert problem == ""
    np.testing.assert_allclose(action, [10, -5, 12], atol=1e-9)
    q = matrix_to_quaternion(rot)
    action, problem = pose_to_action(position, 0.9 * q)
    assert problem == "not a unit quaternion (norm 0.9)"
    np.testing.assert_allclose(action, [10, -5, 12], atol=1e-9)
    action, problem = pose_to_action(position, np.zeros(4))
    assert problem == "not a unit quaternion (norm 0)" and np.isnan(action).all()


def pose_stamped(stamp_ns: int, position: np.ndarray, q: np.ndarray, frame_id: str):
    """A ROS 1 ``geometry_msgs/msg/PoseStamped`` built by hand, not through ``write_session``."""
    t = ROS1.types
    return t["geometry_msgs/msg/PoseStamped"](
        header=make_header(ROS1, stamp_ns, frame_id),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](*(float(v) for v in position)),
            orientation=t["geometry_msgs/msg/Quaternion"](*(float(v) for v in q)),
        ),
    )


def test_command_problem_reaches_the_session(tmp_path: Path) -> None:
    """A yawed command in a bag is kept, with its problem; an undecodable scan too."""
    path = tmp_path / "bad.bag"
    rot = rx(0.1) @ rz(math.radians(3.2))
    scan = encode_xyz(np.zeros((4, 3)), stamp_ns=1, frame_id="workpiece", typestore=ROS1)
    broken = dataclasses.replace(scan, fields=scan.fields[:2])
    cmd = pose_stamped(5, 0.01 * rot[:, 2], matrix_to_quaternion(rot), "base_link")
    with Writer1(path) as w:
        sc = w.add_connection("/grinding/scan", "sensor_msgs/msg/PointCloud2", typestore=ROS1)
        cc = w.add_connection("/grinding/command", "geometry_msgs/msg/PoseStamped", typestore=ROS1)
        w.write(sc, 1, ROS1.serialize_ros1(scan, "sensor_msgs/msg/PointCloud2"))
        w.write(cc, 5, ROS1.serialize_ros1(cmd, "geometry_msgs/msg/PoseStamped"))
        w.write(sc, 9, ROS1.serialize_ros1(broken, "sensor_msgs/msg/PointCloud2"))
    session = read_session(path)
    assert [s.problem for s in session.scans] == ["", "no 'z' field"]
    assert session.scans[1].points_mm is None
    assert session.commands[0].frame_id == "base_link"  # kept, not rejected
    assert session.commands[0].problem == "orientation has a yaw of 3.2 deg (must be 0)"
    assert session.end_ns == 9 and session.has_stop_topic is False
    assert session.forces_n.shape == (0, 3) and session.wrench_frame_ids == ()


# -- bad input --------------------------------------------------------------------------------------


def error_of(paths) -> str:
    with pytest.raises(InputError) as err:
        read_session(paths)
    text = str(err.value)
    assert "\n" not in text
    return text


def test_missing_path_and_not_a_bag(tmp_path: Path) -> None:
    assert error_of([tmp_path / "nope.bag"]) == f"{tmp_path / 'nope.bag'}: no such bag file or folder"
    text_bag = tmp_path / "x.bag"
    text_bag.write_text("not a bag at all\n")
    assert error_of([text_bag]).startswith(f"{text_bag}: not a readable ROS bag (")
    ply = tmp_path / "scan.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    assert error_of(ply).startswith(f"{ply}: not a readable ROS bag (")
    folder = tmp_path / "folder"
    folder.mkdir()
    assert error_of([folder]) == f"{folder}: a folder but not a ROS 2 bag (it has no metadata.yaml)"
    assert error_of([]) == "no bag given to read"


@pytest.mark.parametrize("fmt", FORMATS)
def test_truncated_bag(tmp_path: Path, fmt) -> None:
    path = write_session(tmp_path / NAMES[fmt], make_session(np.random.default_rng(6)), fmt)
    data_file = path if path.is_file() else next(p for p in path.iterdir() if p.name != "metadata.yaml")
    data_file.write_bytes(data_file.read_bytes()[: data_file.stat().st_size // 2])
    assert error_of([path]).startswith(f"{path}: not a readable ROS bag (")


def test_message_that_does_not_deserialise(tmp_path: Path) -> None:
    path = tmp_path / "garbage.bag"
    with Writer1(path) as w:
        conn = w.add_connection("/grinding/scan", "sensor_msgs/msg/PointCloud2", typestore=ROS1)
        cmd = w.add_connection("/grinding/command", "geometry_msgs/msg/PoseStamped", typestore=ROS1)
        pose = pose_stamped(3, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), "workpiece")
        w.write(cmd, 3, ROS1.serialize_ros1(pose, "geometry_msgs/msg/PoseStamped"))
        w.write(conn, 7, b"\x01\x02\x03")
    assert error_of([path]).startswith(
        f"{path}: truncated or corrupt bag: a /grinding/scan message at 7 ns does not deserialise ("
    )


def test_empty_bags(tmp_path: Path) -> None:
    with Writer1(tmp_path / "empty.bag"):
        pass
    assert error_of([tmp_path / "empty.bag"]) == f"{tmp_path / 'empty.bag'}: the bag holds no messages"
    with Writer2(tmp_path / "empty", version=9):
        pass
    assert error_of([tmp_path / "empty"]) == f"{tmp_path / 'empty'}: the bag holds no messages"


def test_missing_and_wrongly_typed_topics(tmp_path: Path) -> None:
    session = make_session(np.random.default_rng(7))
    no_scan = write_session(tmp_path / "a.bag", session, "ros1", RecordingTopics(scan="/camera/points"))
    assert error_of([no_scan]) == (
        f"{no_scan}: no /grinding/scan messages (sensor_msgs/msg/PointCloud2); the bag's topics: "
        "/camera/points, /grinding/command, /grinding/protective_stop, /grinding/wrench"
    )
    no_command = write_session(tmp_path / "b", session, "ros2-mcap", RecordingTopics(command="/plane"))
    assert error_of(no_command).startswith(f"{no_command}: no /grinding/command messages (")

    wrong = tmp_path / "wrong.bag"
    string = ROS1.types["std_msgs/msg/String"]
    with Writer1(wrong) as w:
        conn = w.add_connection("/grinding/scan", "std_msgs/msg/String", typestore=ROS1)
        w.write(conn, 1, ROS1.serialize_ros1(string(data="hi"), "std_msgs/msg/String"))
    assert error_of([wrong]) == (
        f"{wrong}: /grinding/scan carries std_msgs/msg/String, expected sensor_msgs/msg/PointCloud2"
    )


def test_mixed_containers(tmp_path: Path) -> None:
    session = make_session(np.random.default_rng(8))
    ros1 = write_session(tmp_path / "a.bag", session, "ros1")
    ros2 = write_session(tmp_path / "b", session, "ros2-sqlite3")
    assert error_of([ros1, ros2]).startswith(f"{ros2}: a session mixes ROS 1 .bag files and ROS 2 bags")


def test_ros2_bag_without_message_definitions(tmp_path: Path) -> None:
    """ROS 2 Humble and older record no message definitions; the default typestore supplies them."""
    session = make_session(np.random.default_rng(9))
    path = write_session(tmp_path / "humble", session, "ros2-sqlite3")
    with sqlite3.connect(path / "humble.db3") as db:
        db.execute("DELETE FROM message_definitions")
    assert_same(read_session(path), session)


# -- RECORDING.md v2: folders of sessions, accepted types, the tf topics ------------------------------


def test_a_folder_of_sessions_is_its_bags_in_name_order(tmp_path: Path) -> None:
    from pipeline.io.sessions import expand_folders, group_sessions

    session = make_session(np.random.default_rng(10))
    cells = tmp_path / "cells"
    write_session(cells / "d", session, "ros2-mcap")
    write_session(cells / "b.bag", session, "ros1")
    write_session(cells / "a", session, "ros2-sqlite3")
    for part in ("c_1", "c_0"):
        write_session(cells / f"{part}.bag", session, "ros1")
    write_session(cells / ".e.bag", session, "ros1")  # hidden: a writer's leftover, not a session
    (cells / "notes.txt").write_text("not a bag")
    (cells / "b.bag.truth.json").write_text("{}")
    (cells / "junk").mkdir()
    groups = group_sessions([cells])
    assert groups == [[cells / "a"], [cells / "b.bag"], [cells / "c_0.bag", cells / "c_1.bag"], [cells / "d"]]
    assert [read_session(g).name for g in groups] == ["a", "b", "c", "d"]
    # A bag folder is a session, not a folder of sessions; a folder holding no bag stays as given.
    assert group_sessions([cells / "a", cells / "junk"]) == [[cells / "a"], [cells / "junk"]]
    assert (
        error_of([cells / "junk"])
        == f"{cells / 'junk'}: a folder but not a ROS 2 bag (it has no metadata.yaml)"
    )
    assert expand_folders([cells / "b.bag", cells]) == [
        cells / "b.bag",
        *sorted(p for g in groups for p in g),
    ]


def test_the_stop_and_tf_topics_accept_their_types_only(tmp_path: Path) -> None:
    string = ROS1.types["std_msgs/msg/String"]
    for topic, expected in (
        ("/grinding/protective_stop", "std_msgs/msg/Bool or ur_dashboard_msgs/msg/SafetyMode"),
        ("/tf", "tf2_msgs/msg/TFMessage or tf/msg/tfMessage"),
        ("/tf_static", "tf2_msgs/msg/TFMessage or tf/msg/tfMessage"),
    ):
        path = tmp_path / "typed.bag"
        path.unlink(missing_ok=True)
        with Writer1(path) as w:
            conn = w.add_connection(topic, "std_msgs/msg/String", typestore=ROS1)
            w.write(conn, 1, ROS1.serialize_ros1(string(data="hi"), "std_msgs/msg/String"))
        assert error_of([path]) == f"{path}: {topic} carries std_msgs/msg/String, expected {expected}"
    with pytest.raises(ValueError, match="distinct"):
        RecordingTopics(tf="/grinding/scan")


def test_a_tf_transform_that_is_no_rigid_motion_is_named(tmp_path: Path) -> None:
    from rosbags.typesys import get_types_from_msg

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(
        get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
    )
    t = store.types
    zero = t["geometry_msgs/msg/TransformStamped"](
        header=make_header(store, 5, "tool0"),
        child_frame_id="workpiece",
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.1),
            rotation=t["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 0.0),
        ),
    )
    path = write_session(tmp_path / "cell.bag", make_session(np.random.default_rng(11)), "ros1")
    broken = tmp_path / "broken.bag"
    from rosbags.rosbag1 import Reader as Reader1

    with Reader1(path) as reader, Writer1(broken) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ROS1) for c in reader.connections}
        for conn, stamp, raw in reader.messages():
            w.write(conns[conn.id], stamp, raw)
        tf = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=store)
        w.write(
            tf,
            5,
            store.serialize_ros1(t["tf2_msgs/msg/TFMessage"](transforms=[zero]), "tf2_msgs/msg/TFMessage"),
        )
    assert error_of([broken]) == (
        f"{broken}: a /tf_static transform 'tool0' -> 'workpiece' logged at 5 ns is not a rigid motion "
        "(translation [0.0, 0.0, 0.1], quaternion [0.0, 0.0, 0.0, 0.0])"
    )


def test_recording_config_reads_the_tf_settings() -> None:
    from pipeline.config import from_mapping
    from pipeline.perception.recording_config import RecordingConfig

    cfg = from_mapping(
        RecordingConfig, {"tf_topic": "/cell/tf", "tf_tolerance_s": 0.25}, "recording", "p.yaml"
    )
    assert (cfg.topics.tf, cfg.topics.tf_static, cfg.tf_tolerance_s) == ("/cell/tf", "/tf_static", 0.25)
    for bad, match in (
        ({"tf_static_topic": "tf_static"}, "absolute topic name"),
        ({"tf_tolerance_s": -1.0}, "tf_tolerance_s"),
        ({"tf_topic": "/grinding/scan"}, "distinct"),
    ):
        with pytest.raises(InputError, match=match):
            from_mapping(RecordingConfig, bad, "recording", "p.yaml")
