"""Steps of a recorded session read into table rows (pipeline.perception.steps.ingest_session):
small cut faces and degenerate registrations.

Sessions are built in memory from scans of object A by the virtual cell's sensor (0.03 mm depth
noise), cut by exact CSG at known planes.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import trimesh

from pipeline.geometry.planes import plane_frames
from pipeline.io.recording import CommandMsg, ScanMsg, Session
from pipeline.perception.registration import ReferenceSurface
from pipeline.perception.steps import IngestSettings, ingest_session
from pipeline.sim.robot_cell import Workpiece
from pipeline.sim.scanner import ScannerModel, scan_mesh

OBJECTS = Path(__file__).resolve().parents[1] / "data" / "objects"
SECOND = 1_000_000_000


@pytest.fixture(scope="module")
def initial() -> trimesh.Trimesh:
    mesh = trimesh.load(OBJECTS / "A_initial.stl", force="mesh")
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


@pytest.fixture(scope="module")
def reference(initial: trimesh.Trimesh) -> ReferenceSurface:
    return ReferenceSurface(initial)


def corner_plane(corner: tuple[float, float], a_mm: float, b_mm: float, depth_mm: float) -> np.ndarray:
    """``[roll, pitch, z]`` of the plane that cuts a corner ``(x, y)`` off A's top face (z = 23.5):
    the face runs ``a_mm`` along x and ``b_mm`` along y from the corner, towards the middle, and
    lies ``depth_mm`` below it at the corner."""
    top = np.array([corner[0], corner[1], 23.5])
    p1 = top - [np.sign(corner[0]) * a_mm, 0.0, 0.0]
    p2 = top - [0.0, np.sign(corner[1]) * b_mm, 0.0]
    n = np.cross(p2 - p1, top - [0.0, 0.0, depth_mm] - p1)
    n /= np.linalg.norm(n) * np.sign(n[2])
    action = np.array([np.rad2deg(np.arctan2(-n[1], n[2])), np.rad2deg(np.arcsin(n[0])), float(n @ p1)])
    np.testing.assert_allclose(plane_frames(action)[2], n, atol=1e-12)
    return action


def session(scans: list[np.ndarray], commands: list[np.ndarray]) -> Session:
    """Scan, command, scan, command, ... one second apart, all in the workpiece frame."""
    return Session(
        name="s",
        sources=(),
        scans=tuple(ScanMsg(2 * i * SECOND, "workpiece", pts) for i, pts in enumerate(scans)),
        commands=tuple(CommandMsg((2 * i + 1) * SECOND, "workpiece", a) for i, a in enumerate(commands)),
        wrench_stamps_ns=np.zeros(0, dtype=np.int64),
        forces_n=np.zeros((0, 3)),
        torques_nm=np.zeros((0, 3)),
        wrench_frame_ids=(),
        stop_stamps_ns=np.zeros(0, dtype=np.int64),
        has_stop_topic=True,
        end_ns=2 * len(commands) * SECOND,
    )


def record(
    initial: trimesh.Trimesh, cuts: list[np.ndarray], scanner: ScannerModel, seed: int
) -> list[np.ndarray]:
    """The scans before the first cut and after each of ``cuts`` (the planes actually cut)."""
    rng = np.random.default_rng(seed)
    piece = Workpiece(initial)
    scans = [scan_mesh(initial, scanner, rng).points]
    for plane in cuts:
        piece.cut(plane)
        scans.append(scan_mesh(piece.mesh(), scanner, rng).points)
    return scans


def test_a_small_corner_cut_is_fitted_and_a_smaller_one_named(
    initial: trimesh.Trimesh, reference: ReferenceSurface
) -> None:
    # Random pose errors (0.5 mm, 0.5 deg) on every scan, registered away.
    cuts = [corner_plane((12.0, -12.0), 3.0, 4.0, 0.3), corner_plane((-12.0, -12.0), 2.0, 1.7, 0.5)]
    deviations = np.array([0.2, -0.1])
    commands = [c - [0.0, 0.0, dz] for c, dz in zip(cuts, deviations, strict=True)]
    scans = record(initial, cuts, ScannerModel(), seed=3)
    table = ingest_session(session(scans, commands), reference, IngestSettings(state_points=512))
    first, second = table.iloc[0], table.iloc[1]
    assert first["usable"] and first["problem"] == ""
    assert first["deviation_mm"] == pytest.approx(deviations[0], abs=0.02)
    assert 30 <= first["cut_face_points"] <= 60
    # A face under 20 points: unusable, its count named; not dropped silently, not taken for no contact.
    assert not second["usable"]
    assert 5 <= second["cut_face_points"] < 20
    assert second["problem"] == f"cut face has {second['cut_face_points']} points (needs 20)"
    assert pd.isna(second["deviation_mm"])


def test_a_degenerate_registration_falls_back_on_the_previous_scans_pose(
    initial: trimesh.Trimesh, reference: ReferenceSurface
) -> None:
    # One clamping: every scan off by the same pose error. After a cut through the whole part at
    # z = 5.3, the untouched surface (1.5 mm under the command) is the base's front face alone,
    # which leaves x, z and the rotation about y free.
    scanner = ScannerModel(pose_error_deg=0.0, pose_error_mm=0.0)
    error = np.eye(4)
    error[:3, :3] = trimesh.transformations.rotation_matrix(np.deg2rad(0.4), [0.3, -0.5, 0.8])[:3, :3]
    error[:3, 3] = [0.3, -0.2, 0.25]
    cuts = [np.array([0.0, 0.0, 5.3])]
    scans = [p @ error[:3, :3].T + error[:3, 3] for p in record(initial, cuts, scanner, seed=4)]
    commands = [np.array([0.0, 0.0, 5.0])]
    table = ingest_session(session(scans, commands), reference, IngestSettings(state_points=512))
    row = table.iloc[0]
    assert row["usable"]
    assert row["problem"].startswith("scan after registration degenerate (smallest eigenvalue 0.00")
    assert "directions from the pose of the session's scan 1" in row["problem"]
    assert "\n" not in row["problem"]
    assert row["deviation_mm"] == pytest.approx(0.3, abs=0.02)
    # The same scan with no scan before it in its session: no earlier pose to fall back on.
    late = session(scans, commands)
    late = dataclasses.replace(
        late,
        scans=(late.scans[1], ScanMsg(4 * SECOND, "workpiece", scans[1])),
        commands=(*late.commands, CommandMsg(3 * SECOND, "workpiece", np.array([0.0, 0.0, 4.0]))),
        end_ns=4 * SECOND,
    )
    alone = ingest_session(late, reference, IngestSettings(state_points=512)).set_index("step")
    assert alone.loc[1, "problem"] == "no scan before the step"
    assert not alone.loc[2, "usable"]
    problem = str(alone.loc[2, "problem"])
    assert problem.startswith("scan before registration failed (degenerate (smallest eigenvalue")
    assert problem.endswith("no earlier scan of the session registered to fall back on)")
