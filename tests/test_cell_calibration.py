"""The robot cell on a small project: Geometric grinds under hybrid control where the position-
controlled profile got it stuck, and the calibration measures Table III's Geometric numbers."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest


@pytest.fixture(scope="module")
def lab(small_cell_project: Any, enter_project: Any) -> Any:
    """Object A prepared small (D = 512, K = 64, H = 2), its cell lab and MPC, in a scratch folder."""
    from pipeline.algorithms.cell_setup import make_lab

    work, _ = small_cell_project("calibration")
    with enter_project(work):
        cell_lab, mpc, _ = make_lab(Path("params.yaml"), Path("data/clouds"), "A", "ros2-sqlite3")
        yield work, cell_lab, mpc


def geometric_session(lab: Any, control: str, steps: int = 5) -> dict[str, Any]:
    from pipeline.algorithms.policies import MPCPolicy
    from pipeline.models.deviation import ZeroDeviation

    work, cell_lab, mpc = lab
    cell_lab = dataclasses.replace(cell_lab, cell_model=cell_lab.cell_model.profile(control))
    recorded, _ = cell_lab.session(
        MPCPolicy("Geometric", mpc, ZeroDeviation()),
        steps,
        [7],
        np.random.default_rng(7),
        work / f"bags/geo-{control}",
    )
    return recorded.truth


def test_geometric_makes_progress_on_the_hybrid_cell_and_is_stuck_on_the_position_profile(lab):
    """Five Geometric steps from the initial part: under hybrid control every deep cut is held at
    the set-point and still cuts, so the true shape error falls below half of the initial one with
    no protective stop; the position-controlled profile (stop at 20 N, 2 % kept) stops on the
    same straight cut to the crown again and again and leaves the part almost as it was."""
    hybrid, position = geometric_session(lab, "hybrid"), geometric_session(lab, "position")
    for truth in (hybrid, position):
        assert np.isfinite(truth["steps"][-1]["shape_error"])  # the truth measures it at the end
    h0, h_end = hybrid["initial_shape_error"], hybrid["steps"][-1]["shape_error"]
    p0, p_end = position["initial_shape_error"], position["steps"][-1]["shape_error"]
    assert not any(s["protective_stop"] for s in hybrid["steps"])
    assert all(s["deviation_mm"] > 1.0 for s in hybrid["steps"][:1])  # the first cut deviates by mm
    assert h_end < 0.5 * h0
    assert sum(s["protective_stop"] for s in position["steps"]) >= 4
    assert p_end > 0.8 * p0


@pytest.mark.slow
def test_calibration_measures_the_geometric_row_and_picks_an_admissible_cell(lab, tmp_path):
    """Two runs, two stiffnesses x two set-points: every point carries Table III's numbers, its
    misfit is the documented J, force-capped points do not depend on the stiffness, and the chosen
    cell is admissible and of least J among the admissible ones."""
    from pipeline.algorithms.cell_calibration import calibrate, geometric_first_plans, misfit
    from pipeline.algorithms.robot_config import RobotConfig

    _, cell_lab, mpc = lab
    cfg = RobotConfig(runs=2)
    plans = geometric_first_plans(cell_lab, mpc, cfg, tmp_path)
    out = calibrate(cell_lab, plans, cfg.seed, [11.5, 16.0], [15.0, 26.0], 50.0, 2.0, 11.5, tmp_path)
    assert len(out["grid"]) == 4 and len(out["first_plans"]) == 2
    for p in out["grid"]:
        assert p["misfit"] == pytest.approx(misfit(p["deviation_mm_mean"], p["rate_pct_mean"]))
    capped = {
        (p["stiffness_n_per_mm"], p["force_setpoint_n"]): p for p in out["grid"] if p["force_capped"] == 2
    }
    assert (11.5, 15.0) in capped and (16.0, 15.0) in capped
    assert capped[11.5, 15.0]["deviation_mm_mean"] == pytest.approx(
        capped[16.0, 15.0]["deviation_mm_mean"], abs=1e-3
    )
    chosen = out["chosen"]
    assert chosen is not None and chosen["admissible"]
    assert chosen["misfit"] <= min(p["misfit"] for p in out["grid"] if p["admissible"]) + 0.05
