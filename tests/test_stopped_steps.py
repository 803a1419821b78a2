"""A protective stop on the hybrid cell keeps what the tool cut before it tripped: the reader fits
the face a stopped step left, and the evaluation's deviations (Table III) read that face, not the
whole commanded depth.

Object A on the hybrid cell with the set-point lowered to 15 N and the stop limit to 20 N, so
that Geometric's first cuts (a first-contact transient above 26 N) trip it; recorded and
ingested through the CLI.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from pipeline.algorithms.cell_lab import stopped_deviation
from pipeline.cli import app


def run(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def stopped(small_cell_project: Any, enter_project: Any) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The step table and the truth of a Geometric session whose deep cuts stop."""
    work, params = small_cell_project("stopped")
    params["robot_cell"].update(control="hybrid", force_setpoint_n=15.0, force_limit_n=20.0)
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    with enter_project(work):
        run("record", "--method", "Geometric", "--steps", "4", "--seed", "3", "--out", "bags/geo")
        truth_file = "bags/geo.truth.json"
        run("ingest", "bags/geo", "--object", "A", "--out", "data/steps.parquet", "--truth", truth_file)
        table = pd.read_parquet(work / "data/steps.parquet")
        truth = pd.DataFrame(json.loads(Path(truth_file).read_text())["steps"])
    return table, truth


def test_a_stopped_step_is_read_as_the_face_it_cut(stopped: tuple[pd.DataFrame, pd.DataFrame]) -> None:
    """Every stopped step cut something (its deviation is below its commanded depth d), and the
    reader's fit of that face is the cell's true deviation to within the fit's accuracy; the
    RECORDING.md columns stay empty for it, as written."""
    table, truth = stopped
    stop = table["protective_stop"].to_numpy(dtype=bool)
    assert stop.any(), "the lowered limit must stop a Geometric cut"
    assert list(stop) == list(truth["protective_stop"])
    rows, true = table[stop], truth[stop]
    assert rows["usable"].all()
    assert rows["deviation_mm"].isna().all() and rows["z_actual_mm"].isna().all()
    measured = rows["stopped_deviation_mm"].to_numpy(dtype=np.float64)
    assert np.isfinite(measured).all()
    assert np.abs(measured - true["deviation_mm"].to_numpy(dtype=np.float64)).max() <= 0.15
    assert (measured < rows["d_mm"].to_numpy(dtype=np.float64) - 0.5).all()  # not "nothing came off"
    assert table.loc[~stop, "stopped_deviation_mm"].isna().all()


def test_the_evaluation_reads_a_stopped_steps_face_and_a_full_steps_fit(
    stopped: tuple[pd.DataFrame, pd.DataFrame],
) -> None:
    table, _ = stopped
    dz = stopped_deviation(table)
    stop = table["protective_stop"].to_numpy(dtype=bool)
    np.testing.assert_array_equal(dz[stop], table.loc[stop, "stopped_deviation_mm"].to_numpy())
    np.testing.assert_array_equal(dz[~stop], table.loc[~stop, "deviation_mm"].to_numpy())
