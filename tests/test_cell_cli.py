"""Real grinding cells through the real CLI: record -> ingest -> train -> plan, and bad recordings.

A scratch project with object A and small budgets records sessions on the virtual robot cell
into all three containers, ingests them against the truth side files, trains a CSDM on the
step table and asks for the next cut of a scan.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.geometry import overcuts
from pipeline.io.bags import read_session, write_session
from pipeline.io.clouds import read_cloud, write_cloud
from pipeline.io.recording import ScanMsg
from pipeline.perception.registration import ReferenceSurface
from pipeline.perception.steps import IngestSettings, ingest_session
from pipeline.sim.scanner import ScannerModel, scan_mesh

PLAN_KEYS = [
    "roll_deg", "pitch_deg", "z_mm", "predicted_deviation_mm", "predicted_deviation_std_mm",
    "stop_probability", "shape_error_now", "predicted_shape_error", "overcut_safe", "finished",
]  # fmt: skip
CONTAINERS = {"ros1": "r1.bag", "ros2-sqlite3": "r2", "ros2-mcap": "r3"}


def run(*args: str, code: int = 0) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == code, result.output
    return result.output


@pytest.fixture(scope="module")
def cell(small_cell_project: Any, enter_project: Any) -> Iterator[Path]:
    """A scratch project: object A prepared small, sessions recorded into every container, ingested."""
    work, params = small_cell_project("cell")
    # The ingest checks need protective stops: the position-controlled profile (the cell before
    # issue 19, stop at 20 N) stops deep cuts; the hybrid cell's first cuts here stay under its limit.
    params["robot_cell"].update(control="position", force_limit_n=20.0)
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    with enter_project(work):
        bags = []
        for seed, (fmt, name) in enumerate(CONTAINERS.items()):
            run(
                "record",
                "--method",
                "Random",
                "--steps",
                "8",
                "--seed",
                str(seed),
                "--format",
                fmt,
                "--out",
                f"bags/{name}",
            )
            bags.append(f"bags/{name}")
        run("record", "--method", "Geometric", "--steps", "3", "--seed", "9", "--out", "bags/geo")
        bags.append("bags/geo")
        truths = [arg for b in bags for arg in ("--truth", f"{b}.truth.json")]
        run("ingest", *bags, "--object", "A", "--out", "data/steps.parquet", *truths)
        yield work


def test_record_then_ingest_meets_the_accuracy_target_on_every_container(cell: Path) -> None:
    summary = json.loads((cell / "data/steps.json").read_text())
    table = pd.read_parquet(cell / "data/steps.parquet")
    assert set(table["session"]) == {"r1", "r2", "r3", "geo"}
    assert summary["steps"] == 3 * 8 + 3 == len(table)
    acc = summary["accuracy"]
    errors = acc["deviation_abs_error_mm"]
    assert errors["n"] >= 18
    assert errors["median"] <= 0.05 and errors["p95"] <= 0.15
    assert acc["stops_true"] > 0 and acc["stops_found"] == acc["stops_true"] and acc["stops_false"] == 0
    usable = table[table["usable"]]
    assert usable[["v_geom_mm", "w_mm", "h_mm", "d_mm"]].notna().all().all()
    stopped = table["protective_stop"]
    assert table.loc[stopped, "deviation_mm"].isna().all()


def test_stops_are_found_from_the_force_where_a_bag_has_no_stop_topic(cell: Path) -> None:
    truth = pd.DataFrame(json.loads((cell / "bags/geo.truth.json").read_text())["steps"])
    session = read_session([cell / "bags/geo"])
    silent = dataclasses.replace(session, has_stop_topic=False, stop_stamps_ns=np.zeros(0, dtype=np.int64))
    write_session(cell / "bags/geo-silent", silent, "ros2-sqlite3")
    reread = read_session([cell / "bags/geo-silent"])
    assert not reread.has_stop_topic
    import trimesh

    reference = ReferenceSurface(trimesh.load(cell / "data/objects/A_initial.stl"))
    by_force = ingest_session(reread, reference, IngestSettings(force_limit_n=20.0, state_points=512))
    assert list(by_force["protective_stop"]) == list(truth["protective_stop"])
    never = ingest_session(reread, reference, IngestSettings(force_limit_n=1e6, state_points=512))
    assert not never["protective_stop"].any()


def test_a_csdm_trains_on_the_ingested_table_through_the_cli(cell: Path) -> None:
    out = run("train", "data/steps.parquet", "--inputs", "V_geom,w,h,d,roll,pitch", "--out", "models/robot")
    assert "V_geom" in out
    from pipeline.io.csdm_files import read_csdm_folder

    model = read_csdm_folder(cell / "models/robot")
    assert model.inputs == ("V_geom", "w", "h", "d", "roll", "pitch") and model.stop is not None
    table = pd.read_parquet(cell / "data/steps.parquet")
    free = table[table["usable"] & ~table["protective_stop"] & (table["v_geom_mm"] > 0)]
    x = free[["v_geom_mm", "w_mm", "h_mm", "d_mm", "roll_deg", "pitch_deg"]].to_numpy()
    mean, _ = model.predict_x(x)
    # The GP interpolates its own training data to about the cell's noise.
    assert np.median(np.abs(mean[:, 0] - free["deviation_mm"].to_numpy())) < 0.1


def test_plan_on_a_bag_returns_a_bounded_plan_that_does_not_overcut(cell: Path) -> None:
    if not (cell / "models/robot/MLmodel").is_file():
        run("train", "data/steps.parquet", "--inputs", "V_geom,w,h,d,roll,pitch", "--out", "models/robot")
    out = run(
        "plan", "--scan", "bags/r2", "--object", "A", "--model", "models/robot", "--json", "--out", "plan.png"
    )
    answer = json.loads(out.strip().splitlines()[-1])
    assert list(answer)[: len(PLAN_KEYS)] == PLAN_KEYS
    meta = json.loads((cell / "data/clouds/A/meta.json").read_text())
    lower, upper = np.array(meta["action_bounds"]["lower"]), np.array(meta["action_bounds"]["upper"])
    action = np.array([answer["roll_deg"], answer["pitch_deg"], answer["z_mm"]])
    assert not answer["finished"] and ((lower <= action) & (action <= upper)).all()
    assert answer["overcut_safe"]
    cut = action + np.array([0.0, 0.0, answer["predicted_deviation_mm"]])
    assert not overcuts(read_cloud(cell / "data/clouds/A/target.ply"), cut)
    assert answer["predicted_shape_error"] < answer["shape_error_now"]
    import matplotlib.image

    image = matplotlib.image.imread(cell / "plan.png")
    assert image.shape[0] > 100 and len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) > 10


def test_plan_says_a_finished_part_is_finished(cell: Path) -> None:
    if not (cell / "models/robot/MLmodel").is_file():
        run("train", "data/steps.parquet", "--inputs", "V_geom,w,h,d,roll,pitch", "--out", "models/robot")
    import trimesh

    target = trimesh.load(cell / "data/objects/A_target.stl")
    scan = scan_mesh(target, ScannerModel(), np.random.default_rng(0))
    write_cloud(cell / "finished.ply", scan.points)
    answer = json.loads(
        run(
            "plan", "--scan", "finished.ply", "--object", "A", "--model", "models/robot", "--json"
        ).splitlines()[-1]
    )
    assert answer["finished"] is True and answer["roll_deg"] is None
    write_cloud(cell / "metres.ply", scan.points / 1000.0)
    out = run("plan", "--scan", "metres.ply", "--object", "A", "--model", "models/robot", code=2)
    assert "metres" in out and "Traceback" not in out


def _one_error_line(out: str, name: str) -> None:
    lines = [line for line in out.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and name in lines[0] and "Traceback" not in out, out


def test_unreadable_bags_fail_with_one_line_naming_them(cell: Path) -> None:
    (cell / "bad").mkdir(exist_ok=True)
    (cell / "bad/text.bag").write_text("not a bag\n")
    data = (cell / "bags/r1.bag").read_bytes()
    (cell / "bad/cut.bag").write_bytes(data[: len(data) // 2])
    session = read_session([cell / "bags/r1.bag"])
    write_session(cell / "bad/empty", dataclasses.replace(session, scans=(), commands=()), "ros2-sqlite3")
    for name in ("text.bag", "cut.bag", "empty"):
        out = run("ingest", f"bad/{name}", "--object", "A", "--out", f"bad/{name}.parquet", code=2)
        assert name in out and "Traceback" not in out, out
        assert not (cell / f"bad/{name}.parquet").exists()


def test_bad_steps_are_named_and_the_good_ones_kept(cell: Path) -> None:
    session = read_session([cell / "bags/r1.bag"])
    scans = list(session.scans)
    scans[2] = dataclasses.replace(scans[2], frame_id="camera")  # after step 2
    scans[4] = dataclasses.replace(scans[4], points_mm=np.full((800, 3), np.nan))  # after step 4
    scans[6] = dataclasses.replace(scans[6], points_mm=scans[6].points_mm[:40])  # after step 6
    broken = dataclasses.replace(session, scans=tuple(scans[:-1]))  # no scan after step 8
    write_session(cell / "bad/partly.bag", broken, "ros1")
    run("ingest", "bad/partly.bag", "--object", "A", "--out", "bad/partly.parquet")
    table = pd.read_parquet(cell / "bad/partly.parquet").set_index("step")
    problems = table["problem"].to_dict()
    assert "frame 'camera'" in problems[2] and "frame 'camera'" in problems[3]  # after 2 is before 3
    assert "0 valid points" in problems[4] and "40 valid points" in problems[6]
    assert problems[8] == "no scan after the step"
    assert table.loc[[1], "usable"].all() and not table.loc[[2, 3, 4, 5, 6, 7, 8], "usable"].any()
    # Every scan unusable: nothing usable remains, a non-zero exit.
    nan_scans = tuple(ScanMsg(s.stamp_ns, s.frame_id, np.full((10, 3), np.nan)) for s in session.scans)
    write_session(cell / "bad/nan.bag", dataclasses.replace(session, scans=nan_scans), "ros1")
    out = run("ingest", "bad/nan.bag", "--object", "A", "--out", "bad/nan.parquet", code=2)
    _one_error_line(out, "nan.bag")
