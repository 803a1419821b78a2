"""The whole pipeline through ``dvc repro`` on the tiny profile, in a scratch copy of the repo.

Then: the outputs hold what the profile asks for (numbers in range, T steps per run, curves
from the initial shape error), a second ``dvc repro`` does nothing, ``dvc metrics show`` reads
the metrics, and a ``dvc exp run --temp -S ...`` experiment logs to the same MLflow store as the
workspace.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run(cmd: list[str], cwd: Path, env: dict[str, str]) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=3000)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    if shutil.which("dvc", path=str(BIN)) is None or not (ROOT / "data/objects").is_dir():
        pytest.skip("needs dvc in the environment and data/objects")
    work = tmp_path_factory.mktemp("dvcrepo")
    for name in ("dvc.yaml", ".dvcignore", "pyproject.toml"):
        shutil.copy(ROOT / name, work / name)
    shutil.copy(ROOT / "params.tiny.yaml", work / "params.yaml")
    (work / ".dvc").mkdir()
    shutil.copy(ROOT / ".dvc/config", work / ".dvc/config")
    shutil.copytree(ROOT / "data/objects", work / "data/objects")
    shutil.copytree(ROOT / "src", work / "src", ignore=shutil.ignore_patterns("__pycache__"))
    (work / ".gitignore").write_text("/mlflow.db\n/mlartifacts/\n.dvc/tmp\n.dvc/cache\n", encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "DVC_"))}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(work / "src")
    env["MPLBACKEND"] = "Agg"
    env["GRIND_RENDER_BACKEND"] = "matplotlib"
    git = ["git", "-c", "user.name=test", "-c", "user.email=test@localhost"]
    run(["git", "init", "-q"], work, env)
    run([*git, "add", "-A"], work, env)
    run([*git, "commit", "-qm", "tiny"], work, env)
    run(["dvc", "repro"], work, env)
    run([*git, "add", "-A"], work, env)
    run([*git, "commit", "-qm", "repro"], work, env)
    return work, env


def test_repro_makes_every_output(project: tuple[Path, dict[str, str]]) -> None:
    work, _ = project
    for name in ("A", "B", "C"):
        metrics = json.loads((work / f"reports/metrics/{name}.json").read_text())
        assert {"Random", "Geometric", "Proposed", "Proposed-paper", "Proposed-GT", "reference_line"} <= set(
            metrics
        )
    planners = json.loads((work / "reports/metrics/planners.json").read_text())
    assert "random_shooting@fixed" in planners or "random_shooting" in planners
    assert (work / "reports/report.html").is_file() and (work / "reports/report.md").is_file()
    assert sorted(p.stem for p in (work / "reports/timings").glob("*.json")) == sorted(
        ["prepare", "collect-seed0", "collect-seed1", "collect-seed2", "mbrl", "mbrl-paper",
         "evaluate", "generalize-B", "generalize-C",
         "planners",
         "robot-collect", "robot-mbrl",
         "robot-evaluate-A",
         "robot-evaluate-B", "sac-train", "directreg-data-DirectReg-S", "directreg-data-DirectReg-M",
         "directreg-train-DirectReg-S", "directreg-train-DirectReg-M", "baselines-A", "baselines-B",
         "baselines-C",
         *(f"directreg-{step}-DirectReg-{v}" for step in ("data", "train") for v in ("L", "AB", "AC"))]
    )  # fmt: skip
    baselines = json.loads((work / "reports/metrics/baselines-A.json").read_text())
    assert {"DirectReg-S", "DirectReg-M", "MFRL-SAC"} <= set(baselines)
    assert baselines["DirectReg-M"]["p_value_vs_proposed"] is not None
    assert {"DirectReg-A"} <= set(json.loads((work / "reports/metrics/baselines-B.json").read_text()))
    assert "Learned baselines and data efficiency" in (work / "reports/report.md").read_text()
    for name in ("A", "B"):
        metrics = json.loads((work / f"reports/metrics/robot-{name}.json").read_text())
        assert {"Random", "Geometric", "Proposed", "Proposed-2in", "Proposed-paper", "reference_line"} <= set(
            metrics
        )
        assert metrics["reference_method"] == "Proposed"
    bags = sorted(p.name for p in (work / "data/robot/mbrl/6in-seed0").iterdir())
    assert bags == ["episode_01", "episode_01.truth.json", "episode_02", "episode_02.truth.json"]
    assert (work / "dvc.lock").is_file()


def _number(value: object) -> float:
    assert isinstance(value, int | float) and math.isfinite(value), value
    return float(value)


def test_repro_outputs_hold_what_the_tiny_profile_asks_for(project: tuple[Path, dict[str, str]]) -> None:
    """What the outputs hold, not only that they exist: per object, every method's numbers are
    finite and in range, Geometric, Proposed and Proposed-GT end below the initial shape error of
    data/clouds/<obj>/meta.json, the reference line is 15 % above Proposed-GT's mean final error,
    the curves run t = 0..T from the initial error to each method's mean final error, the run
    tables hold T steps for each of the runs, and the report's tables name every method."""
    work, _ = project
    params = yaml.safe_load((work / "params.yaml").read_text(encoding="utf-8"))
    seeds = params["mbrl"]["seeds"]
    plan = {params["evaluate"]["object"]: (params["evaluate"]["steps"], params["evaluate"]["runs"])}
    for obj in params["generalize"]["objects"]:
        plan[obj] = (params["generalize"]["steps"], params["generalize"]["runs_per_model"] * len(seeds))
    report = (work / "reports/report.md").read_text(encoding="utf-8")
    assert "**Orderings of the paper against this run**" in report
    for obj, (steps, runs) in plan.items():
        meta = json.loads((work / f"data/clouds/{obj}/meta.json").read_text())
        initial = _number(meta["initial_shape_error"])
        metrics = json.loads((work / f"reports/metrics/{obj}.json").read_text())
        methods = [k for k, v in metrics.items() if isinstance(v, dict)]
        assert {"Random", "Geometric", "Proposed", "Proposed-paper", "Proposed-GT"} <= set(methods)
        assert initial > 0 and _number(metrics["initial_shape_error"]) == pytest.approx(initial, rel=1e-12)
        final = {m: _number(metrics[m]["final_shape_error_mean"]) for m in methods}
        for m in methods:
            row = metrics[m]
            assert row["runs"] == runs, (obj, m)
            assert 0.0 < final[m] <= 1.5 * initial, (obj, m)
            assert 0.0 <= _number(row["final_shape_error_std"]), (obj, m)
            assert 1.0 <= _number(row["steps_to_reference_mean"]) <= steps + 1, (obj, m)
            assert 0 <= row["reached_reference"] <= runs, (obj, m)
            assert 0.0 <= _number(row["t1_deviation_mm_mean"]), (obj, m)
            p = row["p_value_vs_proposed"]
            assert (p is None) if m == "Proposed" else (0.0 <= _number(p) <= 1.0), (obj, m)
            assert f"| {obj} | {m} | {runs} | " in report, (obj, m)  # the final-shape-error table
        for m in ("Geometric", "Proposed", "Proposed-GT"):
            assert final[m] < initial, (obj, m, final[m], initial)
        assert _number(metrics["reference_line"]) == pytest.approx(1.15 * final["Proposed-GT"], rel=1e-9)

        curves = pd.read_csv(work / f"reports/curves/{obj}.csv")
        assert curves["step"].tolist() == list(range(steps + 1))
        np.testing.assert_allclose(curves["reference_line"], metrics["reference_line"], rtol=1e-12)
        for m in methods:
            assert np.isfinite(curves[m]).all() and (curves[f"{m}_std"] >= 0).all(), (obj, m)
            assert curves[m].iloc[0] == pytest.approx(initial, rel=1e-9), (obj, m)
            assert curves[m].iloc[-1] == pytest.approx(final[m], rel=1e-9), (obj, m)

        table = pd.read_parquet(work / f"reports/runs/{obj}.parquet")
        assert set(table["method"]) == set(methods)
        per_run = table.groupby(["method", "run"])["t"]
        assert per_run.size().eq(steps).all() and len(per_run.size()) == len(methods) * runs
        assert (per_run.apply(sorted).map(list) == [list(range(1, steps + 1))] * len(per_run.size())).all()
        assert np.isfinite(table["shape_error"]).all() and (table["shape_error"] > 0).all()
        last = table[table["t"] == steps].groupby("method")["shape_error"].mean()
        for m in methods:
            assert last[m] == pytest.approx(final[m], rel=1e-9), (obj, m)
    for seed in seeds:
        for alpha in params["mbrl"]["alphas"]:
            curve = json.loads((work / f"reports/mbrl/seed{seed}-alpha{alpha}.json").read_text())
            errors = [_number(e["shape_error"]) for e in curve["learning_curve"]]
            assert [e["episode"] for e in curve["learning_curve"]] == list(
                range(1, params["mbrl"]["n_episodes"] + 1)
            )
            assert all(e > 0 for e in errors) and curve["final_shape_error"] == errors[-1]


def test_one_worker_writes_the_bytes_two_workers_wrote(project: tuple[Path, dict[str, str]]) -> None:
    """``dvc repro`` ran evaluate on two worker processes (params.tiny.yaml's ``compute``); the
    same stage in one process writes the same curves, step table and first planes, byte for byte,
    and the same metrics but for the stage's wall time."""
    work, env = project
    params = yaml.safe_load((work / "params.yaml").read_text(encoding="utf-8"))
    assert params["compute"]["workers"] == 2
    params["compute"] = {"workers": 1}
    one = work.parent / f"{work.name}-one-worker"
    one.mkdir()
    (one / "params.yaml").write_text(yaml.safe_dump(params), encoding="utf-8")
    env = {**env, "MLFLOW_TRACKING_URI": f"sqlite:///{one / 'mlflow.db'}"}
    out = {
        "metrics": one / "A.json",
        "curves": one / "A.csv",
        "runs": one / "A.parquet",
        "first": one / "first.csv",
    }
    run(
        [str(BIN / "grind"), "evaluate", "--params", str(one / "params.yaml"), "--clouds-dir", "data/clouds",
         "--models-dir", "models/csdm/A", "--paper-models-dir", "models/csdm-paper/A",
         "--metrics-out", str(out["metrics"]),
         "--curves-out", str(out["curves"]), "--runs-out", str(out["runs"]),
         "--shapes-dir", str(one / "shapes"), "--first-actions-out", str(out["first"])],
        work, env,
    )  # fmt: skip
    assert out["curves"].read_bytes() == (work / "reports/curves/A.csv").read_bytes()
    assert out["runs"].read_bytes() == (work / "reports/runs/A.parquet").read_bytes()
    assert out["first"].read_bytes() == (work / "reports/first_actions/A.csv").read_bytes()
    mine, theirs = (json.loads(p.read_text()) for p in (out["metrics"], work / "reports/metrics/A.json"))
    assert {k: v for k, v in mine.items() if k != "elapsed_s"} == {
        k: v for k, v in theirs.items() if k != "elapsed_s"
    }


def test_one_process_learns_what_the_fanned_out_mbrl_stage_learned(
    project: tuple[Path, dict[str, str]],
) -> None:
    """``dvc repro`` ran the MBRL seeds on two worker processes (one thread each); seed 1 alone
    in one process gives the same learning curve and the same training data."""
    work, env = project
    params = yaml.safe_load((work / "params.yaml").read_text(encoding="utf-8"))
    params["compute"] = {"workers": 1}
    one = work.parent / f"{work.name}-one-mbrl"
    one.mkdir()
    (one / "params.yaml").write_text(yaml.safe_dump(params), encoding="utf-8")
    env = {**env, "MLFLOW_TRACKING_URI": f"sqlite:///{one / 'mlflow.db'}"}
    run(
        [str(BIN / "grind"), "mbrl", "--params", str(one / "params.yaml"), "--seed", "1",
         "--out-dir", str(one / "models/{tag}"), "--curve", str(one / "{tag}.json")],
        work, env,
    )  # fmt: skip
    tag = f"seed1-alpha{float(params['evaluate']['alpha'])}"
    mine = json.loads((one / f"{tag}.json").read_text())
    theirs = json.loads((work / f"reports/mbrl/{tag}.json").read_text())
    assert mine["learning_curve"] == theirs["learning_curve"]
    pd.testing.assert_frame_equal(
        pd.read_parquet(one / f"models/{tag}/data.parquet"),
        pd.read_parquet(work / f"models/csdm/A/{tag}/data.parquet"),
    )


def test_second_repro_does_nothing(project: tuple[Path, dict[str, str]]) -> None:
    work, env = project
    out = run(["dvc", "repro"], work, env)
    assert "Running stage" not in out


def test_metrics_show_reads_the_headline_and_fits_a_terminal(project: tuple[Path, dict[str, str]]) -> None:
    work, env = project
    shown = json.loads(run(["dvc", "metrics", "show", "--json"], work, env))
    files = next(iter(shown.values()))["data"]
    assert (
        "reports/headline/A/Proposed.json" in files and "reports/headline/robot-B/Proposed-2in.json" in files
    )
    numbers = files["reports/headline/A/Proposed-GT.json"]["data"]
    assert set(numbers) == {
        "final", "steps", "t1_rate_pct", "overcut_max_mm", "final_ci95_lo", "final_ci95_hi", "idle_first10"
    }  # fmt: skip
    full = json.loads((work / "reports/metrics/A.json").read_text())
    assert numbers["final"] == round(full["Proposed-GT"]["final_shape_error_mean"], 4)
    assert not any(path.startswith("reports/metrics/") for path in files)  # the full statistics are no metric
    table = run(["dvc", "metrics", "show"], work, env)
    assert max(len(line) for line in table.splitlines()) <= 200, table


def test_plots_show_draws_one_line_per_method(project: tuple[Path, dict[str, str]]) -> None:
    work, env = project
    proc = subprocess.run(
        ["dvc", "plots", "show", "--json", "--split"], cwd=work, env=env, capture_output=True, text=True
    )
    assert proc.returncode == 0 and "failed" not in proc.stderr, proc.stderr
    plots = json.loads(proc.stdout)["data"]
    assert {"task-A", "task-B", "robot-A"} <= set(plots)
    assert any(key.startswith("reports/mbrl/") for key in plots)
    assert any(key.startswith("reports/robot/mbrl/") for key in plots)
    spec = json.dumps(plots["task-A"])
    for method in (
        "Random",
        "Geometric",
        "Proposed",
        "Proposed-GT",
        "reference_line",
        "DirectReg-M",
        "MFRL-SAC",
    ):
        assert method in spec


def test_temp_experiment_logs_to_the_workspace_store(project: tuple[Path, dict[str, str]]) -> None:
    import mlflow

    work, env = project
    mlflow.set_tracking_uri(f"sqlite:///{work / 'mlflow.db'}")
    before = len(mlflow.search_runs(experiment_names=["grind-evaluate"]))
    run(["dvc", "exp", "run", "--temp", "-S", "evaluate.first_step_plannings=2"], work, env)
    runs = mlflow.search_runs(experiment_names=["grind-evaluate"])
    assert len(runs) == before + 36  # 6 methods x 6 runs, in the workspace's store
    assert (runs["tags.dvc_experiment"] != "workspace").any()
    changed = run(["dvc", "exp", "show", "--only-changed", "--no-pager"], work, env)
    assert max(len(line) for line in changed.splitlines()) <= 200, changed
