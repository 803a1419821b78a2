"""A grinding session on the virtual robot cell, as a real cell would record it.

:func:`record_session` runs a policy on :class:`pipeline.sim.robot_cell.RobotCell` the way a
lab runs its cell: scan, plan from the scan, command a plane, grind (the F/T sensor streams,
protective control may interrupt), scan again. The policy sees only the registered scans
(:func:`pipeline.algorithms.next_cut.observe`), never the cell's truth. The result is a
:class:`pipeline.io.bags.Session` (what the bag holds) and the truth of every step (what
only a simulator knows: the actual plane, the deviation, the stop, the scans' pose errors),
so that ``grind ingest`` can be checked against it, and the timing of every step's phases, with
which :func:`cell_frames` lets :func:`pipeline.io.bag_writer.write_session` write the session in
the cell's own frames (RECORDING.md v2: the robot carrying the part, the fixed camera, ``/tf``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.algorithms.next_cut import Observation
from pipeline.algorithms.policies import Decision, Policy
from pipeline.geometry import chamfer, overcuts, removal_features
from pipeline.io.poses import optical_frame_pose
from pipeline.io.recording import CommandMsg, ScanMsg, Session
from pipeline.io.tf_writer import OPTICAL, TOOL0, CellFrames, StepTimes, invert
from pipeline.sim.robot_cell import RobotCell
from pipeline.sim.scanner import Scan, ScannerModel, visible_cloud
from pipeline.types import Cloud, FloatArray

TRUE_FEATURES = ("V", "A", "w", "h", "d")
"""Names of :attr:`pipeline.sim.robot_cell.CellStep.true_features` in the truth file."""

SESSION_START_NS = 1_767_225_600 * 10**9
"""Recordings start at 2026-01-01T00:00:00Z: a fixed clock makes a recording reproducible."""

COMMAND_DELAY_S = 0.5
"""From a scan to the next command (the planner's time)."""
APPROACH_S = 0.5
"""From the command to the first contact with the belt."""
SCAN_DELAY_S = 0.5
"""From the end of the contact to the scan after it."""

# The virtual cell's layout (RECORDING.md v2's typical cell), metres and degrees: poses are
# (position, intrinsic z-y-x Euler angles: yaw, pitch, roll) of T_parent_child.
TOOL0_AT_SENSOR = ((0.45, -0.15, 0.40), (-30.0, 10.0, 5.0))
"""``world -> tool0`` where the robot presents the part to the sensor (and waits for each command)."""
TOOL0_AT_BELT = ((0.40, 0.05, 0.28), (10.0, 30.0, -15.0))
"""``world -> tool0`` at the first contact with the belt: 0.24 m and 54 deg from the sensor pose, so
that the 0.4 s moves peak at about 1.1 m/s and 4 rad/s (a minimum-jerk move peaks at 1.875 times
its mean speed)."""
BELT_STROKE_M = (0.0, 0.02, 0.0)
"""How far tool0 travels along the belt (world y) during a whole contact."""
CLAMP = ((0.0, 0.0, 0.015), (90.0, 20.0, 0.0))
"""``tool0 -> workpiece``: the base's bottom 15 mm out from the flange, on a fixture angled by 20 deg."""
CAMERA_LINK_TO_OPTICAL_M = (0.0, 0.015, 0.0)
"""``camera_link -> camera_depth_optical_frame`` offset (the depth imager 15 mm left of the link);
its rotation is the optical one (z forward, x right, y down from camera_link's x forward, z up)."""
HAND_EYE_MAX_MM = 0.5
HAND_EYE_MAX_DEG = 0.25
"""Bounds of the hand-eye error, a rigid motion of the workpiece frame (as a scan's pose error):
a rotation of 0.5 to 1 times HAND_EYE_MAX_DEG about a random axis through the workpiece origin,
then a translation of 0.5 to 1 times HAND_EYE_MAX_MM. At the camera (about 130 mm from the part)
it is an offset of at most about 1.1 mm and 0.25 deg; with the scanner's own pose error (0.5 mm,
0.5 deg) a scan stays within RECORDING.md's "about 1 mm and 0.5 deg" in translation (1 mm) and
0.75 deg in rotation."""


class RandomVolumePolicy:
    """Algorithm 1's initial data on a real cell: uniform planes within the bounds whose
    removal ``V_geom`` on the observed state lies in a range and that do not over-cut."""

    name = "Random"

    def __init__(
        self, lower: FloatArray, upper: FloatArray, target: Cloud, volume_range: tuple[float, float],
        max_draws: int = 200_000,
    ) -> None:  # fmt: skip
        self.lower, self.upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        self.target = np.asarray(target, dtype=np.float64)
        self.volume_range = volume_range
        self.max_draws = max_draws

    def act(self, state: Cloud, rng: np.random.Generator) -> Decision:
        lo_v, hi_v = self.volume_range
        for _ in range(0, self.max_draws, 256):
            draws = self.lower + (self.upper - self.lower) * rng.random((256, 3))
            v = removal_features(state, draws)[:, 0]
            ok = np.flatnonzero((v > 0.0) & (v >= lo_v) & (v <= hi_v) & ~overcuts(self.target, draws))
            if ok.size:
                return Decision(draws[ok[0]], np.nan, np.nan, np.nan, 0)
        raise RuntimeError(
            f"no plane with V_geom in [{lo_v}, {hi_v}] that does not over-cut in {self.max_draws} draws"
        )

    def reset(self) -> None:
        """Random keeps nothing."""


@dataclass(frozen=True)
class RecordedSession:
    """A session as the bag holds it, and its truth."""

    session: Session
    truth: dict[str, Any]
    """``{"session", "steps": [per-step truth], "scans": [pose errors]}`` (JSON-ready)."""
    final_state: Cloud
    """``(D, 3)`` the planner's state after the last step (from the last scan)."""
    observed_errors: FloatArray
    """``(T + 1,)`` shape error at t = 0..T as the cell measures it: the planner's state (the
    registered scan) against the visible target."""
    timeline: tuple[StepTimes, ...] = ()
    """When each step's command, contact, end of contact and scan after happened (session ns)."""


def _pose(spec: tuple[tuple[float, float, float], tuple[float, float, float]]) -> FloatArray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("ZYX", spec[1], degrees=True).as_matrix()
    pose[:3, 3] = spec[0]
    return pose


def hand_eye_error(rng: np.random.Generator) -> FloatArray:
    """``(4, 4)`` mm: a hand-eye calibration error within the bounds of ``HAND_EYE_MAX_*``.

    Draws an axis, an angle, a direction and a length from ``rng``, in this order.
    """
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(HAND_EYE_MAX_DEG) * rng.uniform(0.5, 1.0)
    shift = rng.normal(size=3)
    shift *= HAND_EYE_MAX_MM * rng.uniform(0.5, 1.0) / np.linalg.norm(shift)
    error = np.eye(4)
    error[:3, :3] = Rotation.from_rotvec(angle * axis).as_matrix()
    error[:3, 3] = shift
    return error


def cell_frames(scanner: ScannerModel, frame_id: str, rng: np.random.Generator) -> CellFrames:
    """The virtual cell's frames: its layout above, the camera where ``scanner`` sees the part from
    at the sensor pose, and a hand-eye error drawn from ``rng``."""
    link = np.eye(4)
    link[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    link[:3, 3] = CAMERA_LINK_TO_OPTICAL_M
    return CellFrames(
        tool0_at_sensor=_pose(TOOL0_AT_SENSOR), tool0_at_belt=_pose(TOOL0_AT_BELT),
        stroke_m=np.array(BELT_STROKE_M), clamp=_pose(CLAMP),
        camera_in_workpiece=optical_frame_pose(scanner.position_mm, scanner.look_at_mm, scanner.up),
        link_to_optical=link, hand_eye_error_mm=hand_eye_error(rng), workpiece_frame=frame_id,
    )  # fmt: skip


def frames_truth(frames: CellFrames) -> dict[str, Any]:
    """What the truth file says of a v2 recording's frames (JSON-ready)."""
    error = np.asarray(frames.hand_eye_error_mm)
    offset = invert(frames.camera_true()) @ frames.camera_calibrated()  # in the true optical frame
    return {
        "scan_frame": OPTICAL, "command_frame": frames.workpiece_frame, "wrench_frame": TOOL0,
        "stop_topic": frames.stop_topic, "tf_rate_hz": frames.rate_hz,
        "hand_eye_error": {
            "transform_mm": error.tolist(),
            "rotation_deg": float(np.rad2deg(Rotation.from_matrix(error[:3, :3]).magnitude())),
            "translation_mm": float(np.linalg.norm(error[:3, 3])),
            "camera_offset_mm": float(np.linalg.norm(offset[:3, 3]) * 1000.0),
            "camera_offset_deg": float(np.rad2deg(Rotation.from_matrix(offset[:3, :3]).magnitude())),
        },
    }  # fmt: skip


def _ns(seconds: float) -> int:
    return SESSION_START_NS + round(seconds * 1e9)


def record_session(
    cell: RobotCell,
    policy: Policy,
    steps: int,
    observe: Callable[[FloatArray, FloatArray], Observation],
    visible_target: Cloud,
    rng: np.random.Generator,
    name: str,
    frame_id: str = "workpiece",
    on_step: Callable[[int], None] | None = None,
) -> RecordedSession:
    """Grind ``steps`` planes chosen by ``policy`` from the scans, and record everything.

    ``observe(points, commanded_so_far)`` registers a scan into the planner's state;
    ``visible_target`` is the target as the sensor sees it (the truth's shape error is the
    noise-free visible shape against it).
    """
    n_points = len(visible_target)
    scans: list[ScanMsg] = []
    scan_truth: list[dict[str, Any]] = []
    commands: list[CommandMsg] = []
    w_t: list[FloatArray] = []
    w_f: list[FloatArray] = []
    w_m: list[FloatArray] = []
    stops: list[int] = []
    rows: list[dict[str, Any]] = []
    timeline: list[StepTimes] = []
    clock = 0.0

    def take(scan: Scan) -> None:
        scans.append(ScanMsg(_ns(clock), frame_id, scan.points.copy()))
        scan_truth.append(
            {"stamp_s": clock, "pose_error": scan.pose_error.tolist(), "points": len(scan.points)}
        )

    def true_error() -> float:
        return float(chamfer(visible_cloud(cell.mesh(), cell.scanner, n_points), visible_target))

    first = cell.reset()
    policy.reset()
    take(first)
    rows_error = [true_error()]
    latest = first
    done: list[FloatArray] = []
    obs = observe(latest.points, np.zeros((0, 3)))
    observed = [float(chamfer(obs.state, visible_target))]
    for t in range(1, steps + 1):
        decision = policy.act(obs.state, rng)
        clock += COMMAND_DELAY_S
        command_clock = clock
        commands.append(
            CommandMsg(_ns(clock), frame_id, np.asarray(decision.action, dtype=np.float64).copy())
        )
        result = cell.step(decision.action)
        contact = clock + APPROACH_S
        if len(result.wrench_t_s):
            w_t.append(np.array([_ns(contact + s) for s in result.wrench_t_s], dtype=np.int64))
            w_f.append(result.wrench_force_n)
            w_m.append(result.wrench_torque_nm)
        if result.protective_stop:
            stops.append(_ns(contact + (float(result.wrench_t_s[-1]) if len(result.wrench_t_s) else 0.0)))
        clock = contact + cell.model.contact_duration_s + SCAN_DELAY_S
        latest = cell.scan()
        take(latest)
        timeline.append(StepTimes(
            _ns(command_clock), _ns(contact), _ns(contact + cell.model.contact_duration_s), _ns(clock)
        ))  # fmt: skip
        done.append(result.commanded)
        # The truth's shape error costs a noise-free raycast and a thinning (a tenth of a step):
        # taken where the evaluation reads it (t = 1 and the end), NaN in between.
        rows_error.append(true_error() if t in (1, steps) else float("nan"))
        rows.append({
            "step": t, "roll_deg": float(result.commanded[0]), "pitch_deg": float(result.commanded[1]),
            "z_cmd_mm": float(result.commanded[2]), "z_actual_mm": float(result.actual[2]),
            "deviation_mm": float(result.deviation_mm), "protective_stop": bool(result.protective_stop),
            "normal_force_n": float(result.normal_force_n), "overcut": bool(result.overcut),
            "overcut_depth_mm": float(result.overcut_depth_mm),
            "true_features": dict(zip(TRUE_FEATURES, map(float, result.true_features), strict=True)),
            "shape_error": rows_error[-1], "predicted_shape_error": float(decision.predicted_shape_error),
            "predicted_deviation_mm": float(decision.predicted_deviation),
            "idle_candidates": float(decision.idle_candidates),
        })  # fmt: skip
        obs = observe(latest.points, np.asarray(done))
        observed.append(float(chamfer(obs.state, visible_target)))
        rows[-1]["observed_shape_error"] = observed[-1]
        if on_step is not None:
            on_step(t)
    session = Session(
        name=name,
        sources=(),
        scans=tuple(scans),
        commands=tuple(commands),
        wrench_stamps_ns=np.concatenate(w_t) if w_t else np.zeros(0, dtype=np.int64),
        forces_n=np.concatenate(w_f) if w_f else np.zeros((0, 3)),
        torques_nm=np.concatenate(w_m) if w_m else np.zeros((0, 3)),
        wrench_frame_ids=(frame_id,),
        stop_stamps_ns=np.asarray(stops, dtype=np.int64),
        has_stop_topic=True,
        end_ns=_ns(clock),
    )
    truth = {"session": name, "initial_shape_error": rows_error[0], "steps": rows, "scans": scan_truth}
    return RecordedSession(session, truth, obs.state, np.asarray(observed), tuple(timeline))
