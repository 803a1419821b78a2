"""``grind record``: a session on the virtual robot cell, written as a bag (RECORDING.md).

``grind record --object A --method Random|Geometric|Proposed [--model URI] --format ros1 |
ros2-sqlite3 | ros2-mcap --out PATH`` grinds ``cell_planning.steps`` planes on a fresh
workpiece of the robot cell (:mod:`pipeline.sim.robot_cell`, params ``robot_cell`` and
``scanner``) and writes everything a real cell would record. Random draws planes whose removal
on the observed scan lies in ``cell_planning.random_volume_range_mm`` (initial data); the
planners plan from the registered scans only. The truth (actual planes, deviations, stops,
the scans' pose errors) goes to a side file (``--truth``, default ``<out>.truth.json``) so that
``grind ingest`` can be checked against it.

``--frames workpiece`` (the default) writes RECORDING.md v1: every message in ``workpiece``, stops as
``std_msgs/msg/Bool``. ``--frames tf`` writes v2, as a UR cell's own topics record it
(:mod:`pipeline.io.tf_writer`): the robot's ``world -> tool0`` on ``/tf`` at 125 Hz, the clamp and
the camera on ``/tf_static`` (the camera as calibrated, off by a seeded hand-eye error), scans in
``camera_depth_optical_frame``, wrenches in ``tool0``, commands in ``workpiece``, stops as
``ur_dashboard_msgs/msg/SafetyMode`` on ``recording.stop_topic`` (set it to the UR driver's
``/io_and_status_controller/safety_mode`` to record exactly as a UR cell does; ingest reads the same
setting); the truth file then also holds the frames and the hand-eye error.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import typer

from pipeline.algorithms.cell_setup import CellSetup
from pipeline.config import as_dict, load_section
from pipeline.console import console, progress
from pipeline.errors import InputError
from pipeline.io.atomic import write_json_atomic
from pipeline.io.bag_writer import write_session
from pipeline.stages.command import TIMING_HELP, fail_cleanly, records_time

if TYPE_CHECKING:
    from pipeline.algorithms.next_cut import Observation
    from pipeline.models.csdm import CSDM

METHODS = ("Random", "Geometric", "Proposed")
FORMATS = ("ros1", "ros2-sqlite3", "ros2-mcap")
FRAMES = ("workpiece", "tf")
HAND_EYE_STREAM = 11
"""The hand-eye error's generator is ``generators([seed, HAND_EYE_STREAM], 1)``: apart from the
cell's and the policy's, so a v2 recording grinds exactly what the v1 one of its seed grinds."""


def default_truth_path(out: Path) -> Path:
    """``<out>.truth.json`` beside a bag file or folder."""
    return out.with_name(out.name + ".truth.json")


@fail_cleanly
@records_time("record")
def command(
    object_name: str = typer.Option("A", "--object", help="The workpiece (params.yaml `objects`)."),
    method: str = typer.Option("Random", help="Random (initial data), Geometric or Proposed."),
    model: str | None = typer.Option(None, help="Proposed's CSDM: models:/NAME@ALIAS or a model folder."),
    params: Path = typer.Option(Path("params.yaml"), help="Params file."),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare`."),
    steps: int | None = typer.Option(None, help="Steps (default: cell_planning.steps)."),
    seed: int = typer.Option(0, help="Seed of the cell's noise and the policy's draws."),
    fmt: str = typer.Option("ros2-sqlite3", "--format", help="ros1, ros2-sqlite3 or ros2-mcap."),
    out: Path = typer.Option(Path("data/recordings/session"), help="Bag to write (a .bag file for ros1)."),
    frames: str = typer.Option(
        "workpiece", help="workpiece: every message in the workpiece frame (v1); tf: the cell's frames (v2)."
    ),
    truth: Path | None = typer.Option(None, help="Truth side file (default: OUT.truth.json)."),
    timing: Path | None = typer.Option(None, help=TIMING_HELP),
) -> None:
    """Grind a session on the virtual robot cell and write it as a ROS bag."""
    from pipeline.algorithms.cell_session import RandomVolumePolicy, cell_frames, frames_truth, record_session
    from pipeline.algorithms.next_cut import observe
    from pipeline.algorithms.policies import MPCPolicy, Policy
    from pipeline.io.tf_writer import TfRecording
    from pipeline.models.deviation import ZeroDeviation
    from pipeline.perception.registration import ReferenceSurface
    from pipeline.seeds import generators
    from pipeline.sim.robot_cell import RobotCell, RobotCellModel

    if method not in METHODS:
        raise InputError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if fmt not in FORMATS:
        raise InputError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if frames not in FRAMES:
        raise InputError(f"--frames must be one of {', '.join(FRAMES)}, got {frames!r}")
    if method == "Proposed" and model is None:
        raise InputError("--method Proposed needs --model (models:/NAME@ALIAS or a model folder)")
    setup = CellSetup.load(params, clouds_dir, object_name)
    cell_cfg = load_section(params, "robot_cell", RobotCellModel)
    rec_cfg, plan_cfg, scanner, meshes, obj = (
        setup.recording,
        setup.planning,
        setup.scanner,
        setup.meshes,
        setup.obj,
    )
    n_steps = plan_cfg.steps if steps is None else steps
    if n_steps < 1:
        raise InputError(f"--steps must be at least 1, got {n_steps}")
    mpc, targets = setup.planner()
    policy: Policy
    if method == "Random":
        policy = RandomVolumePolicy(obj.lower, obj.upper, obj.target, plan_cfg.random_volume_range_mm)
    else:
        deviation = ZeroDeviation() if method == "Geometric" else _load_model(model)
        policy = MPCPolicy(method, mpc, deviation)
    cell_rng, policy_rng = generators([seed, 7], 2)
    cell = RobotCell(meshes.initial, meshes.target, cell_cfg, scanner, cell_rng)
    reference = ReferenceSurface(meshes.initial)

    def observe_scan(points: np.ndarray, done: np.ndarray) -> Observation:
        try:
            return observe(points, reference, done, rec_cfg.state_points)
        except ValueError as exc:
            raise InputError(
                f"a scan of the cell could not be registered ({exc})", meshes.initial_path
            ) from None

    name = out.name.removesuffix(".bag")
    with progress() as bar:
        task = bar.add_task(f"record {method} on {object_name}", total=n_steps)
        recorded = record_session(
            cell, policy, n_steps, observe_scan, targets.visible, policy_rng, name, rec_cfg.frame_id,
            on_step=lambda t: bar.update(task, completed=t),
        )  # fmt: skip
    tf = None
    if frames == "tf":
        layout = cell_frames(scanner, rec_cfg.frame_id, generators([seed, HAND_EYE_STREAM], 1)[0])
        layout = dataclasses.replace(layout, stop_topic=rec_cfg.stop_topic)  # where ingest looks
        tf = TfRecording(layout, recorded.timeline)
    write_session(out, recorded.session, fmt, rec_cfg.topics, tf=tf)
    truth_path = truth or default_truth_path(out)
    recorded.truth.update(
        method=method, object=object_name, seed=seed, format=fmt, model=model,
        robot_cell=as_dict(cell_cfg), scanner=as_dict(scanner),
    )  # fmt: skip
    if tf is not None:
        recorded.truth.update(frames=frames_truth(tf.frames))
    write_json_atomic(truth_path, recorded.truth)
    rows = recorded.truth["steps"]
    stops = sum(r["protective_stop"] for r in rows)
    console.print(
        f"record: {method} on {object_name}, {len(rows)} steps ({stops} protective stops), shape error "
        f"{recorded.truth['initial_shape_error']:.3f} -> {rows[-1]['shape_error']:.3f} -> {out} ({fmt}), "
        f"truth {truth_path}"
    )


def _load_model(uri: str | None) -> CSDM:
    from pipeline.algorithms.plan_service import load_model

    assert uri is not None
    return load_model(uri)
