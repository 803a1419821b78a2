"""The robot stages learn only from ingested step tables: a corrupted bag's step vanishes from
the training data, its problem named, and every training row traces back to a usable step."""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.io.bags import read_session, write_session

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory, enter_project: Any) -> Iterator[Path]:
    work = tmp_path_factory.mktemp("robot")
    shutil.copytree(ROOT / "data/objects", work / "data/objects")
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["objects"] = {"A": params["objects"]["A"]}
    params["prepare"].update(n_points=256, oversample=8)
    params["recording"]["state_points"] = 256
    params["mpc"].update(n_samples=32, horizon=2)
    params["cell_planning"]["steps"] = 2
    params["robot"].update(seeds=[0], n_init=6, init_session_steps=3, n_episodes=1, objects=["A"], runs=2)
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    with enter_project(work):
        run("robot-collect", "--seed", "0", "--bags-dir", "bags", "--out", "collect.parquet")
        yield work


def test_a_corrupted_step_vanishes_from_the_training_data_with_its_problem_named(project: Path) -> None:
    clean = pd.read_parquet(project / "collect.parquet")
    assert clean["usable"].all() and set(clean["session"]) == {"session_00", "session_01"}
    session = read_session([project / "bags/session_00"])
    scans = list(session.scans)
    scans[2] = dataclasses.replace(scans[2], frame_id="camera")  # the scan after step 2 (and before 3)
    broken_session = dataclasses.replace(session, scans=tuple(scans))
    write_session(project / "broken/session_00", broken_session, "ros2-sqlite3")
    run("ingest", "broken/session_00", "bags/session_01", "--object", "A", "--out", "broken.parquet")
    broken = pd.read_parquet(project / "broken.parquet").set_index(["session", "step"])
    for step in (2, 3):
        assert not broken.loc[("session_00", step), "usable"]
        assert "frame 'camera'" in broken.loc[("session_00", step), "problem"]
    run(
        "robot-mbrl", "--seed", "0", "--chain", "6in", "--data", "broken.parquet", "--bags-dir", "mbrl-bags",
        "--out-dir", "models/6in-seed0", "--curve", "curve.json",
    )  # fmt: skip
    data = pd.read_parquet(project / "models/6in-seed0/data.parquet")
    trained = set(zip(data["session"], data["step"], strict=True))
    assert ("session_00", 2) not in trained and ("session_00", 3) not in trained
    assert ("session_00", 1) in trained
    usable = set(broken[broken["usable"]].index)
    # Every row of the initial data is a usable ingested step, and every usable step is there.
    assert {key for key in trained if key[0] != "episode_01"} == usable
    assert {key for key in trained if key[0] == "episode_01"} <= {("episode_01", 1), ("episode_01", 2)}
    assert len(data) == len(trained)
    # The episode's rows came from its own bag, read back and ingested.
    assert (project / "mbrl-bags/episode_01").is_dir()
    assert (project / "mbrl-bags/episode_01.truth.json").is_file()


def test_the_robot_paper_chain_plans_with_the_papers_planner_and_registers_apart(
    project: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``grind robot-mbrl --chain paper-6in``: every episode planned by random shooting over the
    fixed z range, no stop term, the first plane executed; its own folder name and model name."""
    import json

    from pipeline.algorithms import cell_lab
    from pipeline.planning.optimizers import RandomShooting

    planners = []
    real = cell_lab.run_robot_mbrl

    def spy(lab, data, mpc, *args, **kwargs):  # type: ignore[no-untyped-def]
        planners.append(mpc)
        return real(lab, data, mpc, *args, **kwargs)

    monkeypatch.setattr(cell_lab, "run_robot_mbrl", spy)
    run(
        "robot-mbrl", "--seed", "0", "--chain", "paper-6in", "--data", "collect.parquet",
        "--bags-dir", "paper-bags", "--out-dir", "models/paper-6in-seed0", "--curve", "paper-curve.json",
    )  # fmt: skip
    (mpc,) = planners
    assert isinstance(mpc.optimizer, RandomShooting)
    assert (mpc.surface, mpc.price_stops, mpc.finish_improvement, mpc.first_cut) == (
        False,
        False,
        None,
        False,
    )
    registered = json.loads((project / "models/paper-6in-seed0/registered.json").read_text())
    assert registered["name"] == "csdm-robot-paper-A"


def test_robot_evaluate_runs_its_sessions_on_two_workers_with_the_paper_chain(project: Path) -> None:
    """Each (method, run) a session on a worker that built its own lab; Proposed-paper from the
    paper chain's folder (the tests above trained both chains), one MLflow run per session."""
    import json

    import mlflow

    params = yaml.safe_load((project / "params.yaml").read_text())
    params["robot"]["methods"] = ["Random", "Geometric", "Proposed", "Proposed-paper"]
    params["compute"] = {"workers": 2, "threads_per_worker": 1}
    (project / "evaluate.yaml").write_text(yaml.safe_dump(params))
    run(
        "robot-evaluate", "--params", "evaluate.yaml", "--object", "A", "--models-dir", "models",
        "--bags-dir", "eval-bags", "--metrics-out", "robot-A.json", "--curves-out", "robot-A.csv",
        "--runs-out", "robot-A.parquet", "--shapes-dir", "shapes",
    )  # fmt: skip
    metrics = json.loads((project / "robot-A.json").read_text())
    for method in ("Random", "Geometric", "Proposed", "Proposed-paper"):
        assert metrics[method]["runs"] == 2, method
        assert (project / f"eval-bags/{method}-run1").is_dir()
    client = mlflow.MlflowClient()
    exp = client.get_experiment_by_name("grind-robot-evaluate")
    assert exp is not None
    names = sorted(r.info.run_name for r in client.search_runs([exp.experiment_id]))
    assert names == sorted(
        f"robot-evaluate-A-{m}-run{r}"
        for m in ("Random", "Geometric", "Proposed", "Proposed-paper")
        for r in (0, 1)
    )


def test_robot_mbrl_fans_its_chains_out_over_two_workers_with_the_numbers_of_one_process(
    project: Path,
) -> None:
    """Two chains at once on two worker processes (one thread each), every path a template: the
    paper chain's learning curve and training data are those it had alone in this process (the
    test above), and each chain is one MLflow run written by the stage's own process."""
    import json

    import mlflow

    params = yaml.safe_load((project / "params.yaml").read_text())
    params["compute"] = {"workers": 2, "threads_per_worker": 1}
    (project / "fan.yaml").write_text(yaml.safe_dump(params))
    run(
        "robot-mbrl", "--params", "fan.yaml", "--chain", "2in", "--chain", "paper-6in", "--seed", "0",
        "--data", "collect.parquet", "--bags-dir", "fan/bags/{tag}", "--out-dir", "fan/models/{tag}",
        "--curve", "fan/{tag}.json", "--headline", "fan/headline/{tag}.json",
    )  # fmt: skip
    alone = json.loads((project / "paper-curve.json").read_text())
    fanned = json.loads((project / "fan/paper-6in-seed0.json").read_text())
    assert fanned["learning_curve"] == alone["learning_curve"]
    pd.testing.assert_frame_equal(
        pd.read_parquet(project / "fan/models/paper-6in-seed0/data.parquet"),
        pd.read_parquet(project / "models/paper-6in-seed0/data.parquet"),
    )
    assert json.loads((project / "fan/2in-seed0.json").read_text())["columns"] == ["V_geom", "roll"]
    assert (project / "fan/headline/2in-seed0.json").is_file()
    assert (project / "fan/bags/2in-seed0/episode_01").is_dir()
    client = mlflow.MlflowClient()
    exp = client.get_experiment_by_name("grind-robot-mbrl")
    assert exp is not None
    names = [r.info.run_name for r in client.search_runs([exp.experiment_id])]
    assert names.count("robot-mbrl-A-2in-seed0") == 1
    assert names.count("robot-mbrl-A-paper-6in-seed0") == 2  # alone above, and here


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--chain", "6in", "--chain", "2in", "--out-dir", "models/one"],
            "--out-dir models/one: the same path",
        ),
        (["--chain", "9in"], "--chain 9in: no input set '9in' in robot.inputs"),
        (["--curve", "c/{run}.json"], "--curve c/{run}.json: unknown field {run}"),
    ],
)
def test_robot_mbrl_names_a_bad_chain_or_path_template(project: Path, args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["robot-mbrl", "--seed", "0", "--data", "collect.parquet", *args])
    assert result.exit_code == 2
    assert message in result.output
    assert "Traceback" not in result.output
