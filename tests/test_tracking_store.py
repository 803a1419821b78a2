"""What the stages leave in the MLflow store, read back: experiments tagged as model training,
runs open while their work runs with metrics logged step by step, the registered CSDM's alias.

prepare -> collect -> mbrl -> evaluate on the tiny profile cut to one seed and two runs per
method, through the real CLI into a temporary SQLite store.
"""

from __future__ import annotations

import itertools
import json
import shutil
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.sim import simulator
from pipeline.tracking import EXPERIMENT_KIND_TAG, MODEL_TRAINING

ROOT = Path(__file__).resolve().parents[1]
STEPS = 3
"""T of the tiny profile's mbrl and evaluate episodes."""


def invoke(*args: str) -> None:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Any, dict[str, list[list[int]]]]]:
    """The store of one small run, and what an MLflow reader saw at each evaluate step."""
    import mlflow

    if not (ROOT / "data/objects/A_initial.stl").exists():
        pytest.skip("data/objects meshes missing (run `grind objects`)")
    work = tmp_path_factory.mktemp("store")
    shutil.copytree(ROOT / "data/objects", work / "data/objects")
    params = yaml.safe_load((ROOT / "params.tiny.yaml").read_text(encoding="utf-8"))
    params["mbrl"]["seeds"] = [0]
    params["evaluate"].update(runs=2, first_step_plannings=0)
    (work / "params.yaml").write_text(yaml.safe_dump(params), encoding="utf-8")
    uri = f"sqlite:///{work / 'mlflow.db'}"
    # An experiment made before the kind tag existed, which collect reuses.
    mlflow.MlflowClient(uri).create_experiment("grind-collect", (work / "mlartifacts").as_uri())

    seen: dict[str, list[list[int]]] = defaultdict(list)
    real_simulator = simulator.make_simulator

    def watched_simulator(*args: Any) -> Any:
        """The evaluate stage's simulator, noting before each step what the open run holds."""
        sim = real_simulator(*args)
        step = sim.step

        def watched_step(action: Any) -> Any:
            run = mlflow.active_run()
            assert run is not None, "no MLflow run is open while an episode runs"
            history = mlflow.MlflowClient(uri).get_metric_history(run.info.run_id, "shape_error")
            seen[str(run.info.run_name)].append(sorted(m.step for m in history))
            return step(action)

        sim.step = watched_step
        return sim

    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    mp.setenv("MLFLOW_TRACKING_URI", uri)
    try:
        invoke("prepare", "--object", "A")
        invoke("collect", "--seed", "0", "--out", "data/collect/seed0.parquet")
        invoke(
            "mbrl", "--seed", "0", "--data", "data/collect/seed0.parquet",
            "--out-dir", "models/csdm/A/seed0-alpha3.0", "--curve", "reports/mbrl/seed0-alpha3.0.json",
        )  # fmt: skip
        # The evaluation's paired runs (algorithms.comparison.run_paired) build their simulators here.
        mp.setattr(simulator, "make_simulator", watched_simulator)
        invoke("evaluate", "--models-dir", "models/csdm/A")
        yield work, mlflow.MlflowClient(uri), dict(seen)
    finally:
        mp.undo()


def runs_of(client: Any, experiment: str) -> list[Any]:
    exp = client.get_experiment_by_name(experiment)
    assert exp is not None, experiment
    return list(client.search_runs([exp.experiment_id]))


def check_live_history(client: Any, run: Any, metric: str, steps: int) -> list[Any]:
    """``metric`` has one value per step 0..steps, stamped in order inside the run's lifetime."""
    history = sorted(client.get_metric_history(run.info.run_id, metric), key=lambda m: m.step)
    assert [m.step for m in history] == list(range(steps + 1)), (run.info.run_name, metric)
    stamps = [m.timestamp for m in history]
    assert stamps == sorted(stamps), (run.info.run_name, metric)
    assert run.info.start_time <= stamps[0] and stamps[-1] <= run.info.end_time, run.info.run_name
    assert run.info.status == "FINISHED"
    return history


def test_every_experiment_opens_on_the_model_training_view(store: Any) -> None:
    _, client, _ = store
    experiments = [e for e in client.search_experiments() if e.name.startswith("grind-")]
    assert {e.name for e in experiments} == {"grind-collect", "grind-mbrl", "grind-evaluate"}
    for exp in experiments:
        assert exp.tags.get(EXPERIMENT_KIND_TAG) == MODEL_TRAINING == "custom_model_development", exp.name


def test_the_mbrl_run_logs_each_episode_step_by_step(store: Any) -> None:
    _, client, _ = store
    (run,) = runs_of(client, "grind-mbrl")
    first = check_live_history(client, run, "shape_error_ep01", STEPS)
    second = check_live_history(client, run, "shape_error_ep02", STEPS)
    curve = sorted(client.get_metric_history(run.info.run_id, "learning_curve"), key=lambda m: m.step)
    assert [m.step for m in curve] == [1, 2]
    # Episode 1's steps, then its point of the learning curve, then episode 2's steps.
    assert first[-1].timestamp <= curve[0].timestamp <= second[0].timestamp
    assert second[-1].timestamp <= curve[1].timestamp <= run.info.end_time
    assert curve[1].value == second[-1].value


def test_each_evaluate_run_is_open_while_its_episode_runs(store: Any) -> None:
    _, client, seen = store
    runs = sorted(runs_of(client, "grind-evaluate"), key=lambda r: r.info.start_time)
    methods = ("Random", "Geometric", "Proposed", "Proposed-surface", "Proposed-paper", "Proposed-GT")
    names = {f"evaluate-A-{m}-run{r}" for m in methods for r in (0, 1)}
    assert {r.info.run_name for r in runs} == names
    for run in runs:
        history = check_live_history(client, run, "shape_error", STEPS)
        assert run.data.metrics["final_shape_error"] == history[-1].value
        # Before step t the open run already held the shape error of steps 0..t-1.
        assert seen[run.info.run_name] == [list(range(t)) for t in range(1, STEPS + 1)]
    for earlier, later in itertools.pairwise(runs):
        assert earlier.info.end_time <= later.info.start_time  # one episode after another


def test_the_final_csdm_is_registered_under_its_alias(store: Any) -> None:
    work, client, _ = store
    registered = json.loads((work / "models/csdm/A/seed0-alpha3.0/registered.json").read_text())
    model = client.get_registered_model("csdm-A")
    assert {alias: int(v) for alias, v in model.aliases.items()} == {"seed0-alpha3p0": registered["version"]}
    version = client.get_model_version_by_alias("csdm-A", "seed0-alpha3p0")
    assert int(version.version) == registered["version"]
    (run,) = runs_of(client, "grind-mbrl")
    assert version.run_id == run.info.run_id == registered["run_id"]
