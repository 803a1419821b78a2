"""`grind record --frames tf`: a session written in the cell's own frames (RECORDING.md v2), read back.

The writer is checked on its own, with rosbags' AnyReader and a small tf lookup written here (not the
pipeline's reader): on every container, the scans mapped through ``/tf_static`` and the interpolated
``/tf`` at their stamps give the session's workpiece-frame points (carried by the hand-eye error), the
wrenches rotated back by the clamp give the session's, the SafetyMode changes mark the stops, and the
SafetyMode definition travels in the bag. Through the CLI, a v2 recording grinds what the v1 one of
the same seed grinds, and the v2 scans resolved here into ``workpiece`` (hand-eye error and all) and
ingested as v1 meet the accuracy target: the registration absorbs the hand-eye error.

``test_ingest_reads_tf_recordings_through_the_tf_reader`` ingests the v2 bags themselves with
``grind ingest``: it depends on the reader's tf support (pipeline.io.bags and its tf tree,
perception/steps.py, stages/ingest.py: frames, ``SafetyMode`` on ``recording.stop_topic``), written
at the same time as this writer, and fails without it.
"""

from __future__ import annotations

import dataclasses
import json
import re
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy.spatial.transform import Rotation, Slerp
from typer.testing import CliRunner

from pipeline.algorithms.cell_session import HAND_EYE_MAX_DEG, HAND_EYE_MAX_MM, SESSION_START_NS, cell_frames
from pipeline.cli import app
from pipeline.io.bag_writer import write_session
from pipeline.io.poses import pose_to_action
from pipeline.io.recording import SAFETY_MODE, CommandMsg, ScanMsg, Session
from pipeline.io.tf_writer import OPERATOR_RESUME_S, UR_SAFETY_MODE_TOPIC, StepTimes, TfRecording
from pipeline.sim.scanner import ScannerModel

CONTAINERS = {"ros1": "t1.bag", "ros2-sqlite3": "t2", "ros2-mcap": "t3"}
SEC = 1_000_000_000


# --- reading a v2 bag back, independently of the pipeline's reader ---------------------------------------


def _matrix(transform: Any) -> np.ndarray:
    t, q = transform.translation, transform.rotation
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    out[:3, 3] = [t.x, t.y, t.z]
    return out


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * SEC + int(header.stamp.nanosec)


@dataclasses.dataclass
class Bag:
    static: dict[tuple[str, str], np.ndarray]
    moving_t: np.ndarray
    moving: list[np.ndarray]
    moving_q: np.ndarray
    scans: list[tuple[int, str, np.ndarray]]
    commands: list[tuple[int, str, np.ndarray]]
    wrenches: list[tuple[int, str, np.ndarray]]
    safety: list[tuple[int, int]]
    topics: dict[str, Any]
    end_ns: int

    def world_tool0(self, t: int) -> np.ndarray:
        """``T_world_tool0`` at ``t``: linear between the two samples around it, slerp in rotation."""
        k = int(np.searchsorted(self.moving_t, t, side="right")) - 1
        assert 0 <= k < len(self.moving_t), f"stamp {t} outside /tf"
        if self.moving_t[k] == t or k + 1 == len(self.moving_t):
            return self.moving[k]
        t0, t1 = self.moving_t[k], self.moving_t[k + 1]
        u = (t - t0) / (t1 - t0)
        a, b = self.moving[k], self.moving[k + 1]
        out = np.eye(4)
        out[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]])))(u).as_matrix()
        out[:3, 3] = (1 - u) * a[:3, 3] + u * b[:3, 3]
        return out

    def workpiece_from(self, frame: str, t: int) -> np.ndarray:
        """``T_workpiece_frame`` at ``t`` through the tree world -> tool0 -> workpiece, world -> camera."""
        wp = self.world_tool0(t) @ self.static[("tool0", "workpiece")]
        if frame == "camera_depth_optical_frame":
            cam = self.static[("world", "camera_link")] @ self.static[("camera_link", frame)]
            return np.linalg.inv(wp) @ cam
        if frame == "tool0":
            return np.linalg.inv(self.static[("tool0", "workpiece")])
        assert frame == "workpiece", frame
        return np.eye(4)


def read_v2(path: Path, ros1: bool) -> Bag:
    """Every message of a v2 bag, with a default typestore that knows no SafetyMode (nor, in ROS 1,
    TFMessage): their definitions must come from the bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from pipeline.io.pointcloud2 import decode_xyz

    default = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    assert SAFETY_MODE not in default.types
    static: dict[tuple[str, str], np.ndarray] = {}
    moving_t: list[int] = []
    moving: list[np.ndarray] = []
    quats: list[list[float]] = []
    bag = Bag(static, np.zeros(0), moving, np.zeros((0, 4)), [], [], [], [], {}, 0)
    with AnyReader([path], default_typestore=default) as reader:
        bag.topics = {c.topic: c for c in reader.connections}
        for conn, log, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            bag.end_ns = max(bag.end_ns, log)
            if hasattr(msg, "header"):
                assert _stamp(msg.header) == log, f"{conn.topic}: header.stamp != log time"
            if conn.topic in ("/tf", "/tf_static"):
                for ts in msg.transforms:
                    assert _stamp(ts.header) == log, f"{conn.topic}: a transform's stamp != log time"
                    if conn.topic == "/tf_static":
                        static[(ts.header.frame_id, ts.child_frame_id)] = _matrix(ts.transform)
                    else:
                        assert (ts.header.frame_id, ts.child_frame_id) == ("world", "tool0")
                        moving_t.append(log)
                        moving.append(_matrix(ts.transform))
                        r = ts.transform.rotation
                        quats.append([r.x, r.y, r.z, r.w])
            elif conn.topic == "/grinding/scan":
                bag.scans.append((log, msg.header.frame_id, decode_xyz(msg) * 1000.0))
            elif conn.topic == "/grinding/command":
                p, q = msg.pose.position, msg.pose.orientation
                action, problem = pose_to_action(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))
                assert not problem
                bag.commands.append((log, msg.header.frame_id, action))
            elif conn.topic == "/grinding/wrench":
                f, m = msg.wrench.force, msg.wrench.torque
                bag.wrenches.append((log, msg.header.frame_id, np.array([f.x, f.y, f.z, m.x, m.y, m.z])))
            elif conn.topic == UR_SAFETY_MODE_TOPIC:
                bag.safety.append((log, int(msg.mode)))
    bag.moving_t, bag.moving_q = np.array(moving_t, dtype=np.int64), np.array(quats)
    return bag


def resolved(bag: Bag, name: str, stop_topic: bool = True) -> Session:
    """The v2 bag as a v1 session: everything mapped into ``workpiece`` through the bag's own tf."""
    scans = tuple(
        ScanMsg(t, "workpiece", _apply(bag.workpiece_from(frame, t), points))
        for t, frame, points in bag.scans
    )
    commands = tuple(CommandMsg(t, "workpiece", a) for t, frame, a in bag.commands if frame == "workpiece")
    assert len(commands) == len(bag.commands)
    w = np.array([v for _, _, v in bag.wrenches]).reshape(-1, 6)
    rot = np.array([bag.workpiece_from(frame, t)[:3, :3] for t, frame, _ in bag.wrenches]).reshape(-1, 3, 3)
    shift = np.array([bag.workpiece_from(frame, t)[:3, 3] for t, frame, _ in bag.wrenches]).reshape(-1, 3)
    forces = np.einsum("kij,kj->ki", rot, w[:, :3])
    torques = np.einsum("kij,kj->ki", rot, w[:, 3:]) + np.cross(shift, forces)
    return Session(
        name=name, sources=(), scans=scans, commands=commands,
        wrench_stamps_ns=np.array([t for t, _, _ in bag.wrenches], dtype=np.int64),
        forces_n=forces, torques_nm=torques, wrench_frame_ids=("workpiece",),
        stop_stamps_ns=np.array([t for t, mode in bag.safety if mode == 3], dtype=np.int64),
        has_stop_topic=stop_topic, end_ns=max(s.stamp_ns for s in scans),
    )  # fmt: skip


def _apply(t: np.ndarray, points_mm: np.ndarray) -> np.ndarray:
    return (points_mm / 1000.0 @ t[:3, :3].T + t[:3, 3]) * 1000.0


# --- the writer on a session made here -------------------------------------------------------------------


def synthetic(rng: np.random.Generator) -> tuple[Session, tuple[StepTimes, ...]]:
    """Three steps as the virtual cell times them (the second one stopped), random points and wrenches."""
    clock, scans, commands, steps = 0, [], [], []
    w_t, stops = [], []

    def ns(seconds: float) -> int:
        return SESSION_START_NS + round(seconds * SEC)

    def scan() -> None:
        points = rng.uniform([-20.0, -20.0, 0.0], [20.0, 20.0, 24.0], size=(600, 3))
        scans.append(ScanMsg(ns(clock), "workpiece", points))

    scan()
    for t in range(1, 4):
        command = clock + 0.5
        commands.append(CommandMsg(ns(command), "workpiece", np.array([3.0 * t, -2.0, 22.0 - t])))
        contact, end = command + 0.5, command + 2.0
        last = 0.4 if t == 2 else 1.5
        w_t += [ns(contact + s) for s in np.arange(0.0, last + 1e-9, 0.002)]
        if t == 2:
            stops.append(ns(contact + last))
        clock = end + 0.5
        scan()
        steps.append(StepTimes(ns(command), ns(contact), ns(end), ns(clock)))
    m = len(w_t)
    session = Session(
        name="synthetic", sources=(), scans=tuple(scans), commands=tuple(commands),
        wrench_stamps_ns=np.array(w_t, dtype=np.int64), forces_n=rng.normal(0.0, 10.0, (m, 3)),
        torques_nm=rng.normal(0.0, 0.3, (m, 3)), wrench_frame_ids=("workpiece",),
        stop_stamps_ns=np.array(stops, dtype=np.int64), has_stop_topic=True, end_ns=ns(clock),
    )  # fmt: skip
    return session, tuple(steps)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The synthetic session written as v2 into every container (float64 scans), and read back."""
    work = tmp_path_factory.mktemp("tf")
    rng = np.random.default_rng(3)
    session, steps = synthetic(rng)
    frames = cell_frames(ScannerModel(), "workpiece", rng)
    rec = TfRecording(frames, steps)
    bags = {}
    for fmt, name in CONTAINERS.items():
        path = write_session(work / name, session, fmt, tf=rec, scan_dtype="float64")
        bags[fmt] = (path, read_v2(path, fmt == "ros1"))
    return {"session": session, "rec": rec, "bags": bags, "work": work}


@pytest.mark.parametrize("fmt", list(CONTAINERS))
def test_scans_through_the_tf_chain_are_the_sessions_points_moved_by_the_hand_eye_error(
    written: dict[str, Any], fmt: str
) -> None:
    session, rec = written["session"], written["rec"]
    bag: Bag = written["bags"][fmt][1]
    error = rec.frames.hand_eye_error_mm
    assert len(bag.scans) == len(session.scans)
    for (t, frame, points), scan in zip(bag.scans, session.scans, strict=True):
        assert t == scan.stamp_ns and frame == "camera_depth_optical_frame"
        assert np.abs(points).max() > 50.0  # the camera's frame, not the part's
        mapped = _apply(bag.workpiece_from(frame, t), points)
        expected = scan.points_mm @ error[:3, :3].T + error[:3, 3]
        assert np.abs(mapped - expected).max() < 1e-6
        # and the hand-eye error is really there: 0.5 to 1 times its bounds
        moved = np.linalg.norm(mapped - scan.points_mm, axis=1).max()
        assert 0.2 < moved < HAND_EYE_MAX_MM + np.deg2rad(HAND_EYE_MAX_DEG) * 40


def test_without_a_hand_eye_error_the_chain_gives_the_sessions_points_exactly(
    written: dict[str, Any],
) -> None:
    session, rec = written["session"], written["rec"]
    exact = TfRecording(dataclasses.replace(rec.frames, hand_eye_error_mm=np.eye(4)), rec.steps)
    path = write_session(written["work"] / "exact", session, "ros2-mcap", tf=exact, scan_dtype="float64")
    bag = read_v2(path, ros1=False)
    for (t, frame, points), scan in zip(bag.scans, session.scans, strict=True):
        assert np.abs(_apply(bag.workpiece_from(frame, t), points) - scan.points_mm).max() < 1e-6
    # float32 scans (the CLI's): within float32's rounding of camera coordinates of ~0.15 m
    path = write_session(written["work"] / "exact32.bag", session, "ros1", tf=exact)
    bag = read_v2(path, ros1=True)
    for (t, frame, points), scan in zip(bag.scans, session.scans, strict=True):
        assert np.abs(_apply(bag.workpiece_from(frame, t), points) - scan.points_mm).max() < 1e-4


@pytest.mark.parametrize("fmt", list(CONTAINERS))
def test_wrenches_are_in_tool0_and_commands_in_workpiece(written: dict[str, Any], fmt: str) -> None:
    session = written["session"]
    bag: Bag = written["bags"][fmt][1]
    assert {frame for _, frame, _ in bag.wrenches} == {"tool0"}
    clamp = bag.static[("tool0", "workpiece")]
    assert np.allclose(clamp, written["rec"].frames.clamp, atol=1e-12)
    w = np.array([v for _, _, v in bag.wrenches])
    assert [t for t, _, _ in bag.wrenches] == list(session.wrench_stamps_ns)
    # F_wp = R^T F_tool0; tau_wp = R^T (tau_tool0 - t x F_tool0)
    rot, shift = clamp[:3, :3], clamp[:3, 3]
    assert np.abs(w[:, :3] @ rot - session.forces_n).max() < 1e-9
    assert np.abs((w[:, 3:] - np.cross(shift, w[:, :3])) @ rot - session.torques_nm).max() < 1e-9
    assert not np.allclose(w[:, :3], session.forces_n, atol=1.0)  # really rotated
    assert [(t, f) for t, f, _ in bag.commands] == [(c.stamp_ns, "workpiece") for c in session.commands]
    assert (
        np.abs(np.array([a for _, _, a in bag.commands]) - [c.action for c in session.commands]).max() < 1e-9
    )


@pytest.mark.parametrize("fmt", list(CONTAINERS))
def test_safety_mode_marks_each_stop_and_the_operators_resume(written: dict[str, Any], fmt: str) -> None:
    session, steps = written["session"], written["rec"].steps
    bag: Bag = written["bags"][fmt][1]
    assert "/grinding/protective_stop" not in bag.topics
    stop = int(session.stop_stamps_ns[0])
    start = session.scans[0].stamp_ns
    assert bag.safety == [(start, 1), (stop, 3), (stop + round(OPERATOR_RESUME_S * SEC), 1)]
    resume = bag.safety[-1][0]
    assert steps[1].contact_ns < stop < resume < steps[2].command_ns  # inside the stopped step only


@pytest.mark.parametrize("fmt", list(CONTAINERS))
def test_the_safety_mode_definition_travels_in_the_bag(written: dict[str, Any], fmt: str) -> None:
    path, bag = written["bags"][fmt]
    conn = bag.topics[UR_SAFETY_MODE_TOPIC]
    assert conn.msgtype == SAFETY_MODE
    text = conn.msgdef.data
    ur = """NORMAL REDUCED PROTECTIVE_STOP RECOVERY SAFEGUARD_STOP SYSTEM_EMERGENCY_STOP ROBOT_EMERGENCY_STOP
        VIOLATION FAULT VALIDATE_JOINT_ID UNDEFINED_SAFETY_MODE AUTOMATIC_MODE_SAFEGUARD_STOP
        SYSTEM_THREE_POSITION_ENABLING_STOP""".split()
    for i, name in enumerate(ur, 1):  # the UR driver's constants
        assert f"uint8 {name}={i}" in text
    assert text.rstrip().endswith("uint8 mode")
    if fmt == "ros2-sqlite3":  # the rosbag2 v9 table itself
        (db,) = Path(path).glob("*.db3")
        with sqlite3.connect(db) as con:
            rows = dict(con.execute("SELECT topic_type, encoded_message_definition FROM message_definitions"))
        assert "uint8 PROTECTIVE_STOP=3" in rows[SAFETY_MODE]
    if fmt == "ros1":
        assert conn.ext.latching == 1 and bag.topics["/tf_static"].ext.latching == 1
    else:
        (qos,) = bag.topics["/tf_static"].ext.offered_qos_profiles
        assert qos.durability.name == "TRANSIENT_LOCAL"


@pytest.mark.parametrize("fmt", list(CONTAINERS))
def test_tool0_moves_between_sensor_and_belt_at_a_steady_rate(written: dict[str, Any], fmt: str) -> None:
    session, rec = written["session"], written["rec"]
    bag: Bag = written["bags"][fmt][1]
    gaps = np.diff(bag.moving_t)
    assert set(gaps) == {8_000_000}  # 125 Hz
    assert bag.moving_t[0] <= session.scans[0].stamp_ns
    assert bag.moving_t[-1] >= max(session.end_ns, bag.safety[-1][0])
    assert set(bag.static) == {("tool0", "workpiece"), ("world", "camera_link"),
                               ("camera_link", "camera_depth_optical_frame")}  # fmt: skip
    optical = bag.static[("camera_link", "camera_depth_optical_frame")][:3, :3]
    assert np.allclose(optical[:, 2], [1, 0, 0]) and np.allclose(optical[:, 1], [0, 0, -1])  # z fwd, y down
    sensor = rec.frames.tool0_at_sensor
    for t in [s.stamp_ns for s in session.scans] + [c.stamp_ns for c in session.commands]:
        assert np.abs(bag.world_tool0(t) - sensor).max() < 1e-12  # at rest at the sensor
    for step in rec.steps:
        mid = (step.contact_ns + step.contact_end_ns) // 2
        assert np.linalg.norm(bag.world_tool0(mid)[:3, 3] - sensor[:3, 3]) > 0.2  # at the belt
    steps_m = np.linalg.norm(np.diff(np.array([m[:3, 3] for m in bag.moving]), axis=0), axis=1)
    assert steps_m.max() < 0.012  # smooth: under 1.5 m/s
    assert (np.einsum("ij,ij->i", bag.moving_q[1:], bag.moving_q[:-1]) > 0.99).all()  # one hemisphere


def test_the_v1_writer_is_untouched_by_tf(written: dict[str, Any]) -> None:
    """Without ``tf`` a bag is v1: no frames, every message in workpiece, Bool stops."""
    from rosbags.highlevel import AnyReader

    path = write_session(written["work"] / "v1.bag", written["session"], "ros1")
    with AnyReader([path]) as reader:
        assert sorted(c.topic for c in reader.connections) == [
            "/grinding/command", "/grinding/protective_stop", "/grinding/scan", "/grinding/wrench",
        ]  # fmt: skip


# --- through the CLI -------------------------------------------------------------------------------------


def run(*args: str, code: int = 0) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == code, result.output
    return result.output


@pytest.fixture(scope="module")
def recorded(small_cell_project: Any, enter_project: Any) -> Iterator[Path]:
    """A scratch project (object A prepared small, as tests/test_cell_cli.py): Random sessions and a
    Geometric one (its planes stop) recorded with ``--frames tf`` into every container, plus the v1
    recording of one of them."""
    work, params = small_cell_project("cell-tf")
    # Its planes stop on the position-controlled profile (the cell before issue 19, stop at 20 N);
    # the hybrid cell's first cuts here stay under its limit.
    params["robot_cell"].update(control="position", force_limit_n=20.0)
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    params["recording"]["stop_topic"] = UR_SAFETY_MODE_TOPIC  # a UR cell's stop topic, for reading v2
    (work / "params-ur.yaml").write_text(yaml.safe_dump(params))
    with enter_project(work):
        for seed, (fmt, name) in enumerate(CONTAINERS.items()):
            common = ["--format", fmt, "--frames", "tf", "--params", "params-ur.yaml"]
            run(
                "record",
                "--method",
                "Random",
                "--steps",
                "8",
                "--seed",
                str(seed),
                *common,
                "--out",
                f"bags/{name}",
            )
            geo = f"bags/geo-{name}"
            run("record", "--method", "Geometric", "--steps", "3", "--seed", "9", *common, "--out", geo)
        run(
            "record",
            "--method",
            "Random",
            "--steps",
            "8",
            "--seed",
            "0",
            "--format",
            "ros1",
            "--out",
            "v1/t1.bag",
        )
        yield work


def _bags(work: Path) -> list[Path]:
    return [work / "bags" / n for name in CONTAINERS.values() for n in (name, f"geo-{name}")]


def _truth_args(bags: list[Path]) -> list[str]:
    return [a for b in bags for a in ("--truth", str(b.with_name(b.name + ".truth.json")))]


def test_a_tf_recording_grinds_what_the_v1_recording_of_its_seed_grinds(recorded: Path) -> None:
    v1 = json.loads((recorded / "v1/t1.bag.truth.json").read_text())
    v2 = json.loads((recorded / "bags/t1.bag.truth.json").read_text())
    frames = v2.pop("frames")
    assert v2.pop("session") == "t1" and v1.pop("session") == "t1"
    assert _same(v2, v1)  # everything but the frames is what v1 says
    assert frames["scan_frame"] == "camera_depth_optical_frame" and frames["wrench_frame"] == "tool0"
    assert frames["command_frame"] == "workpiece" and frames["stop_topic"] == UR_SAFETY_MODE_TOPIC
    error = frames["hand_eye_error"]
    assert 0.5 * HAND_EYE_MAX_MM <= error["translation_mm"] <= HAND_EYE_MAX_MM
    assert 0.5 * HAND_EYE_MAX_DEG <= error["rotation_deg"] <= HAND_EYE_MAX_DEG
    assert error["camera_offset_mm"] < 1.2 and error["camera_offset_deg"] <= HAND_EYE_MAX_DEG + 1e-9
    # the scans through the bag's tf, moved back by the truth's hand-eye error, are the v1 scans
    from pipeline.io.bags import read_session

    session_v1 = read_session(recorded / "v1/t1.bag")
    bag = read_v2(recorded / "bags/t1.bag", ros1=True)
    inverse = np.linalg.inv(np.array(error["transform_mm"]))
    for (t, frame, points), scan in zip(bag.scans, session_v1.scans, strict=True):
        assert t == scan.stamp_ns
        back = _apply(bag.workpiece_from(frame, t), points) @ inverse[:3, :3].T + inverse[:3, 3]
        assert np.abs(back - scan.points_mm).max() < 1e-4  # float32 in either bag
    assert [t for t, mode in bag.safety if mode == 3] == list(session_v1.stop_stamps_ns)
    assert [t for t, _, _ in bag.commands] == [c.stamp_ns for c in session_v1.commands]


def _same(a: Any, b: Any) -> bool:
    """JSON values equal, NaN equal to NaN, floats to 1e-9 (the observed shape error's parallel sums
    may differ in the last digit from run to run)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and isinstance(b, float):
        return (np.isnan(a) and np.isnan(b)) or bool(np.isclose(a, b, rtol=1e-9, atol=0.0))
    return bool(a == b)


def _check_accuracy(work: Path, table_path: Path) -> None:
    summary = json.loads(table_path.with_suffix(".json").read_text())
    table = pd.read_parquet(table_path)
    acc = summary["accuracy"]
    errors = acc["deviation_abs_error_mm"]
    assert errors["n"] >= 18, summary["problems"]
    assert errors["median"] <= 0.05 and errors["p95"] <= 0.15, errors
    assert acc["stops_true"] > 0 and acc["stops_found"] == acc["stops_true"] and acc["stops_false"] == 0, acc
    truth = pd.concat(
        pd.DataFrame(json.loads(p.read_text())["steps"]).assign(session=json.loads(p.read_text())["session"])
        for p in (work / "bags").glob("*.truth.json")
    )
    joined = table.merge(
        truth[["session", "step", "protective_stop"]], on=["session", "step"], suffixes=("", "_t")
    )
    assert len(joined) == len(table) == len(truth)
    free = joined[~joined["protective_stop_t"].astype(bool)].assign(problem=lambda d: d["problem"].fillna(""))
    small = free["problem"].str.contains("face") & free["problem"].map(_face_points).lt(20)
    eligible = free[~small]
    assert len(eligible) >= 0.8 * len(free)
    assert eligible["usable"].mean() >= 0.95, eligible.loc[~eligible["usable"], "problem"].tolist()


def _face_points(problem: str) -> float:
    found = re.search(r"(\d+) (?:scan |cut[- ]face )?points?", problem)
    return float(found.group(1)) if found else np.inf


def test_the_registration_absorbs_the_hand_eye_error(recorded: Path) -> None:
    """The v2 bags resolved into workpiece by the tf lookup here (hand-eye error included), written as
    v1 and ingested by today's reader, meet the accuracy target."""
    resolved_bags = []
    for bag_path in _bags(recorded):
        ros1 = bag_path.suffix == ".bag"
        name = bag_path.name.removesuffix(".bag")
        out = recorded / "resolved" / bag_path.name
        write_session(out, resolved(read_v2(bag_path, ros1), name), "ros1" if ros1 else "ros2-sqlite3")
        resolved_bags.append(out)
    truths = _truth_args(_bags(recorded))
    run("ingest", *map(str, resolved_bags), "--object", "A", "--out", "data/resolved.parquet", *truths)
    _check_accuracy(recorded, recorded / "data/resolved.parquet")


def test_ingest_reads_tf_recordings_through_the_tf_reader(recorded: Path) -> None:
    """NEEDS THE TF READER (pipeline.io.bags with its tf tree, perception/steps.py, stages/ingest.py):
    ``grind ingest`` on the v2 bags themselves, stops read from SafetyMode on ``recording.stop_topic``."""
    bags = _bags(recorded)
    run("ingest", *map(str, bags), "--object", "A", "--params", "params-ur.yaml", "--out", "data/tf.parquet",
        *_truth_args(bags))  # fmt: skip
    _check_accuracy(recorded, recorded / "data/tf.parquet")
