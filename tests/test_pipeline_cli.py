"""The method stages through the real CLI on the tiny profile, logging to a temporary MLflow store.

prepare -> collect (3 seeds) -> mbrl (3 seeds) -> evaluate -> generalize, in seconds, then
checks what each stage promised: files, metrics keys, MLflow runs and the registered CSDM.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from pipeline import tracking
from pipeline.cli import app

ROOT = Path(__file__).resolve().parents[1]
METRIC_KEYS = {
    "final_shape_error_mean",
    "final_shape_error_std",
    "steps_to_reference_mean",
    "p_value_vs_proposed",
    "t1_prediction_error_rate_pct_mean",
    "t1_deviation_mm_mean",
    "data_steps",
}


def invoke(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scratch project with the tiny profile, run through every method stage."""
    if not (ROOT / "data/objects/A_initial.stl").exists():
        pytest.skip("data/objects meshes missing (run `grind objects`)")
    work = tmp_path_factory.mktemp("tiny")
    shutil.copytree(ROOT / "data/objects", work / "data/objects")
    shutil.copy(ROOT / "params.tiny.yaml", work / "params.yaml")
    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{work / 'mlflow.db'}")
    try:
        invoke("prepare", "--params", "params.yaml", "--out-dir", "data/clouds")
        for seed in (0, 1, 2):
            invoke("collect", "--seed", str(seed), "--out", f"data/collect/seed{seed}.parquet")
            invoke(
                "mbrl", "--seed", str(seed), "--alpha", "3.0",
                "--data", f"data/collect/seed{seed}.parquet",
                "--out-dir", f"models/csdm/A/seed{seed}-alpha3.0",
                "--curve", f"reports/mbrl/seed{seed}-alpha3.0.json",
            )  # fmt: skip
        invoke(
            "evaluate", "--models-dir", "models/csdm/A", "--metrics-out", "reports/metrics/A.json",
            "--curves-out", "reports/curves/A.csv", "--runs-out", "reports/runs/A.parquet",
            "--shapes-dir", "reports/shapes/A", "--first-actions-out", "reports/first_actions/A.csv",
        )  # fmt: skip
        invoke("generalize", "--object", "B", "--models-dir", "models/csdm/A")
        yield work
    finally:
        mp.undo()


def test_collect_is_deterministic_and_in_range(tiny: Path, tmp_path: Path) -> None:
    first = pd.read_parquet(tiny / "data/collect/seed0.parquet")
    assert len(first) == 6
    assert first["V_geom"].between(0.0, 4.0).all() and (first["V_geom"] > 0).all()
    assert not first["overcut"].any()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tiny)
        mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'other.db'}")
        invoke("collect", "--seed", "0", "--out", str(tmp_path / "again.parquet"))
    pd.testing.assert_frame_equal(first, pd.read_parquet(tmp_path / "again.parquet"))


def test_mbrl_writes_models_curve_and_registers(tiny: Path) -> None:
    folder = tiny / "models/csdm/A/seed1-alpha3.0"
    assert (folder / "episode_01").is_dir() and (folder / "episode_02").is_dir()
    data = pd.read_parquet(folder / "data.parquet")
    assert list(data["episode"].unique()) == [0, 1, 2]
    assert len(data) == 6 + 2 * 3
    curve = json.loads((tiny / "reports/mbrl/seed1-alpha3.0.json").read_text())
    assert [row["episode"] for row in curve["learning_curve"]] == [1, 2]
    info = json.loads((folder / "registered.json").read_text())
    assert info["name"] == "csdm-A" and info["alias"] == "seed1-alpha3p0"


def test_registered_csdm_predicts_like_the_local_copy(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tiny / 'mlflow.db'}")
    by_name = tracking.load_csdm("models:/csdm-A@seed2-alpha3p0")
    local = tracking.load_csdm(tiny / "models/csdm/A/seed2-alpha3.0/episode_02")
    assert by_name.inputs == ("V_geom", "roll")
    x = np.array([[0.5, -10.0], [1.5, 0.0], [2.5, 20.0]])
    for a, b in zip(by_name.predict_x(x), local.predict_x(x), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)


def test_mlflow_runs_carry_config_metrics_and_tags(tiny: Path) -> None:
    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{tiny / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["grind-mbrl"])
    assert len(runs) == 3
    assert set(runs["tags.seed"]) == {"0", "1", "2"}
    assert (runs["params.mpc.n_samples"] == "48").all()
    assert runs["tags.git_commit"].notna().all() and (runs["tags.dvc_experiment"] == "workspace").all()
    client = mlflow.MlflowClient()
    run_id = runs.iloc[0]["run_id"]
    assert [m.step for m in client.get_metric_history(run_id, "learning_curve")] == [1, 2]
    assert len(client.get_metric_history(run_id, "shape_error_ep01")) == 4  # t = 0..3
    evaluated = mlflow.search_runs(experiment_names=["grind-evaluate"])
    assert set(evaluated["tags.method"]) == {
        "Random",
        "Geometric",
        "Proposed",
        "Proposed-surface",
        "Proposed-paper",
        "Proposed-GT",
    }


def test_evaluate_and_generalize_write_metrics_with_the_keys(tiny: Path) -> None:
    for name in ("A", "B"):
        metrics = json.loads((tiny / f"reports/metrics/{name}.json").read_text())
        for method in (
            "Random",
            "Geometric",
            "Proposed",
            "Proposed-surface",
            "Proposed-paper",
            "Proposed-GT",
        ):
            assert METRIC_KEYS <= set(metrics[method]), method
        assert metrics["Proposed"]["data_steps"] > 0 and metrics["Geometric"]["data_steps"] == 0
        assert metrics["Proposed-paper"]["data_steps"] == metrics["Proposed"]["data_steps"]
        assert metrics["Proposed-surface"]["idle_candidate_fraction"] == 0.0  # every plane cuts
        assert metrics["Proposed-paper"]["idle_candidate_fraction"] > 0.0  # the paper's fixed z range
        assert metrics["Random"]["t1_prediction_error_rate_pct_mean"] is None
        curves = pd.read_csv(tiny / f"reports/curves/{name}.csv")
        assert list(curves["step"]) == [0, 1, 2, 3]
        assert (tiny / f"reports/shapes/{name}/Proposed.ply").is_file()
        runs = pd.read_parquet(tiny / f"reports/runs/{name}.parquet")
        assert runs.groupby("method")["run"].nunique().to_dict() == dict.fromkeys(
            ("Geometric", "Proposed", "Proposed-GT", "Proposed-paper", "Proposed-surface", "Random"), 6
        )
    first = pd.read_csv(tiny / "reports/first_actions/A.csv")
    assert first.groupby("method").size().to_dict() == {"Geometric": 3, "Proposed": 3}


def test_a_stage_with_a_corrupt_input_fails_cleanly_and_keeps_outputs(tiny: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not parquet at all")
    before = (tiny / "reports/mbrl/seed0-alpha3.0.json").read_bytes()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tiny)
        mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'x.db'}")
        result = CliRunner().invoke(
            app, ["mbrl", "--seed", "0", "--data", str(bad), "--out-dir", "models/csdm/A/seed0-alpha3.0",
                  "--curve", "reports/mbrl/seed0-alpha3.0.json"],
        )  # fmt: skip
    assert result.exit_code == 2
    assert "bad.parquet" in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert (tiny / "reports/mbrl/seed0-alpha3.0.json").read_bytes() == before
    assert (tiny / "models/csdm/A/seed0-alpha3.0/episode_02").is_dir()


def test_bench_prints_one_json_line_with_an_exact_fast_path(tiny: Path) -> None:
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tiny)
        result = CliRunner().invoke(
            app, ["bench", "--clouds-dir", "data/clouds", "-K", "16", "-H", "2", "--repeats", "2"]
        )
    assert result.exit_code == 0, result.output
    line = [x for x in result.stdout.splitlines() if x.startswith("{")]
    assert len(line) == 1
    data = json.loads(line[0])
    assert {"K", "H", "D", "median_s", "bruteforce_median_s", "speedup", "max_rel_cost_diff"} <= set(data)
    assert (data["K"], data["H"], data["D"]) == (16, 2, 256)
    assert data["max_rel_cost_diff"] <= 1e-6
