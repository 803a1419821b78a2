"""Over-cut depth: how far the executed plane went into the target, against hand-placed planes on
a box (tier 1), in the simulator, the robot cell and the episode table; and summarize's counts
of over-cuts and of those deeper than the tolerance, on hand-made episodes with known depths."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import trimesh

from pipeline.algorithms.episode import STEP_COLUMNS, Episode, run_episode
from pipeline.algorithms.evaluation import OVERCUT_TOLERANCE_MM, summarize
from pipeline.algorithms.policies import Decision
from pipeline.geometry import overcuts
from pipeline.report import tables
from pipeline.sim import GrindingSimulator, ResistanceModel
from pipeline.sim.robot_cell import RobotCell, RobotCellModel
from pipeline.sim.scanner import ScannerModel
from pipeline.sim.simulator import overcut_depth

HALF, TOP = 10.0, 10.0
"""The target box: ``[-HALF, HALF]^2 x [0, TOP]`` mm."""
ROLL, PITCH = 12.0, -8.0
"""The hand-placed planes' tilt, degrees."""
INTO = 0.3
"""How far the over-cutting plane goes into the target, mm."""


def normal(roll: float, pitch: float) -> np.ndarray:
    """The plane's unit normal, written out: ``Rx(roll) Ry(pitch) e_z``."""
    r, p = np.deg2rad(roll), np.deg2rad(pitch)
    return np.array([np.sin(p), -np.sin(r) * np.cos(p), np.cos(r) * np.cos(p)])


def box_support(roll: float, pitch: float, half: float = HALF, top: float = TOP) -> float:
    """``max n.t`` over the box ``[-half, half]^2 x [0, top]`` (a top corner, as n_z > 0)."""
    n = normal(roll, pitch)
    return half * (abs(n[0]) + abs(n[1])) + top * n[2]


def box_cloud(top: float = TOP, n: int = 11) -> np.ndarray:
    """``(n^2 + 4, 3)``: a grid on the box's top face (corners included) and its bottom corners."""
    g = np.linspace(-HALF, HALF, n)
    xx, yy = np.meshgrid(g, g)
    face = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, top)], axis=1)
    bottom = np.array([[sx * HALF, sy * HALF, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    return np.vstack([face, bottom])


def test_depth_of_a_plane_into_a_box_is_analytic() -> None:
    z = box_support(ROLL, PITCH) - INTO
    assert overcut_depth(box_cloud(), np.array([ROLL, PITCH, z])) == pytest.approx(INTO, abs=1e-12)
    assert bool(overcuts(box_cloud(), np.array([ROLL, PITCH, z])))


def test_depth_of_a_plane_above_the_box_is_zero() -> None:
    above = np.array([ROLL, PITCH, box_support(ROLL, PITCH) + 0.5])
    touching = np.array([0.0, 0.0, TOP])  # the top face itself: on the plane is not cut
    assert overcut_depth(box_cloud(), above) == 0.0
    assert overcut_depth(box_cloud(), touching) == 0.0
    assert not bool(overcuts(box_cloud(), touching))


def _simulator(noise: float = 0.0, specific_energy: float = 0.0) -> GrindingSimulator:
    """A workpiece 2 mm above the box target; without grinding energy the cell cuts exactly the
    commanded plane (dz = 0)."""
    model = ResistanceModel(specific_energy=specific_energy, noise_std_mm=noise)
    return GrindingSimulator(box_cloud(TOP + 2.0), box_cloud(), model, np.random.default_rng(0))


def test_simulator_step_reports_the_depth_of_the_plane_it_cut() -> None:
    sim = _simulator()
    z = box_support(ROLL, PITCH) - INTO
    result = sim.step(np.array([ROLL, PITCH, z]))
    assert result.deviation_mm == 0.0
    assert result.overcut and result.overcut_depth_mm == pytest.approx(INTO, abs=1e-12)
    above = _simulator().step(np.array([ROLL, PITCH, box_support(ROLL, PITCH) + 0.5]))
    assert not above.overcut and above.overcut_depth_mm == 0.0


def test_simulator_depth_is_of_the_actual_plane_with_its_deviation() -> None:
    """With the cell's real grinding energy the plane cut lies dz above the commanded one; the
    depth is the actual plane's, and it is positive exactly where ``overcut`` is set."""
    sim = _simulator(noise=0.05, specific_energy=120.0)
    flags = []
    for into in (0.8, 0.3, 0.05, -0.2):
        sim.reset()  # each plane on the fresh workpiece, so that each one grinds
        result = sim.step(np.array([ROLL, PITCH, box_support(ROLL, PITCH) - into]))
        assert result.deviation_mm > 0.0
        expected = max(0.0, box_support(ROLL, PITCH) - result.actual[2])
        assert result.overcut_depth_mm == pytest.approx(expected, abs=1e-12)
        assert result.overcut == (result.overcut_depth_mm > 0.0) == bool(overcuts(sim.target, result.actual))
        flags.append(result.overcut)
    assert flags[0] and not flags[-1]  # both cases met


def _box_mesh(top: float) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(2 * HALF, 2 * HALF, top)).apply_translation((0.0, 0.0, top / 2))


def test_robot_cell_step_reports_the_depth_into_the_target_mesh() -> None:
    """A 10 mm box over a 9.5 mm target box: the actual plane's depth into the target's vertices."""
    target_top = 9.5
    for into in (1.0, 0.3, -0.3):
        cell = RobotCell(
            _box_mesh(TOP),
            _box_mesh(target_top),
            RobotCellModel(noise_std_mm=0.0),
            ScannerModel(),
            np.random.default_rng(0),
        )
        step = cell.step(np.array([ROLL, PITCH, box_support(ROLL, PITCH, top=target_top) - into]))
        expected = max(0.0, box_support(ROLL, PITCH, top=target_top) - step.actual[2])
        assert step.overcut_depth_mm == pytest.approx(expected, abs=1e-9)
        assert step.overcut == (step.overcut_depth_mm > 0.0)
        assert step.overcut is (into > 0.0)  # dz is small on a cut that barely touches the workpiece


class _Fixed:
    """A policy that commands the given planes in turn."""

    name = "Fixed"

    def __init__(self, actions: list[np.ndarray]) -> None:
        self.actions = list(actions)

    def act(self, state: np.ndarray, rng: np.random.Generator) -> Decision:
        return Decision(self.actions.pop(0), np.nan, np.nan, np.nan, 0)

    def reset(self) -> None:
        pass


def test_episode_table_carries_the_depth_of_every_step() -> None:
    s = box_support(ROLL, PITCH)
    planes = [np.array([ROLL, PITCH, s + 0.5]), np.array([ROLL, PITCH, s - INTO])]
    episode = run_episode(_simulator(), _Fixed(planes), 2, np.random.default_rng(0))
    assert "overcut_depth_mm" in STEP_COLUMNS and list(episode.steps.columns) == list(STEP_COLUMNS)
    np.testing.assert_allclose(episode.steps["overcut_depth_mm"], [0.0, INTO], atol=1e-12)
    assert episode.steps["overcut"].tolist() == [False, True]


# -- summarize's over-cut numbers ------------------------------------------------------------

DEPTHS = {
    "Proposed": [[0.0, 0.05, 0.1, 0.25], [0.0, 0.0, 0.3, 0.0], [0.0, 0.0, 0.0, 0.0]],
    "Proposed-GT": [[0.0, 0.0, 0.0, 0.0]] * 3,
}
"""Depth of each step (mm) of three runs of T = 4; 0.1 is exactly the tolerance: not ruining."""


def _episode(depths: list[float]) -> Episode:
    steps = pd.DataFrame(0.0, index=range(len(depths)), columns=list(STEP_COLUMNS))
    steps["t"] = np.arange(1, len(depths) + 1)
    steps["overcut_depth_mm"] = depths
    steps["overcut"] = np.asarray(depths) > 0.0
    steps["shape_error"] = np.linspace(2.0, 1.0, len(depths))
    steps["predicted_shape_error"] = steps["shape_error"]
    errors = np.concatenate([[3.0], steps["shape_error"].to_numpy()])
    return Episode(steps, errors, np.zeros((1, 3)))


def _runs() -> dict[str, list[Episode]]:
    return {m: [_episode(d) for d in runs] for m, runs in DEPTHS.items()}


def test_summarize_counts_all_over_cuts_and_the_ruining_ones() -> None:
    metrics, _, table = summarize(_runs(), 0.15, {}, overcut_tolerance_mm=0.1)
    prop, gt = metrics["Proposed"], metrics["Proposed-GT"]
    assert metrics["overcut_tolerance_mm"] == 0.1
    assert prop["overcuts_mean"] == pytest.approx((3 + 1 + 0) / 3)
    assert prop["overcuts_ruining_mean"] == pytest.approx((1 + 1 + 0) / 3)  # 0.25 and 0.3
    assert prop["overcut_depth_max_mm"] == pytest.approx(0.3)
    assert prop["overcut_depth_median_mm"] == pytest.approx(np.median([0.05, 0.1, 0.25, 0.3]))
    assert gt["overcuts_mean"] == 0.0 and gt["overcuts_ruining_mean"] == 0.0
    assert gt["overcut_depth_max_mm"] == 0.0 and gt["overcut_depth_median_mm"] is None
    assert "final_shape_error_mean" in prop and "reference_line" in metrics  # the old keys stay
    assert table["overcut_depth_mm"].max() == pytest.approx(0.3)


def test_summarize_tolerance_moves_only_the_ruining_count() -> None:
    strict, _, _ = summarize(_runs(), 0.15, {}, overcut_tolerance_mm=0.04)
    loose, _, _ = summarize(_runs(), 0.15, {}, overcut_tolerance_mm=0.3)
    default, _, _ = summarize(_runs(), 0.15, {})
    assert strict["Proposed"]["overcuts_ruining_mean"] == pytest.approx(4 / 3)
    assert loose["Proposed"]["overcuts_ruining_mean"] == 0.0  # 0.3 is not deeper than 0.3
    assert default["overcut_tolerance_mm"] == OVERCUT_TOLERANCE_MM == 0.1
    for m in (strict, loose, default):
        assert m["Proposed"]["overcuts_mean"] == pytest.approx(4 / 3)
        assert m["Proposed"]["overcut_depth_max_mm"] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="overcut_tolerance_mm"):
        summarize(_runs(), 0.15, {}, overcut_tolerance_mm=-0.1)


def test_report_table_shows_every_over_cut_its_depth_and_the_ruining_ones() -> None:
    metrics, _, table = summarize(_runs(), 0.15, {}, overcut_tolerance_mm=0.1)
    rows = tables.final_error_table({"A": metrics}, {"A": table}).set_index("method")
    prop, gt = rows.loc["Proposed"], rows.loc["Proposed-GT"]
    assert prop["over-cuts per run (all)"] == tables.fmt_pm(4 / 3, np.std([3, 1, 0], ddof=1), 2)
    assert prop["ruining over-cuts per run"] == tables.fmt_pm(2 / 3, np.std([1, 1, 0], ddof=1), 2)
    assert prop["over-cut depth median / max [mm]"] == f"{tables.fmt(0.175, 2)} / 0.3"
    assert gt["over-cuts per run (all)"] == "0 ± 0" and gt["over-cut depth median / max [mm]"] == "— / 0"
    # From the metrics alone (no runs table), the same numbers.
    alone = tables.final_error_table({"A": metrics}, {}).set_index("method").loc["Proposed"]
    assert alone["ruining over-cuts per run"] == tables.fmt(2 / 3)
    assert alone["over-cut depth median / max [mm]"] == prop["over-cut depth median / max [mm]"]
    sentence = tables.overcut_sentence({"A": metrics})
    assert "(0.1 mm;" in sentence and "only deeper cuts count as ruining the part" in sentence
    loose = {**metrics, "overcut_tolerance_mm": 0.3}
    assert "0.1 mm on A, 0.3 mm on B" in tables.overcut_sentence({"A": metrics, "B": loose})
