"""The whole pipeline through ``dvc repro`` on the tiny profile, in a scratch copy of the repo.

Then: a second ``dvc repro`` does nothing, ``dvc metrics show`` reads the metrics, and a
``dvc exp run --temp -S ...`` experiment logs to the same MLflow store as the workspace.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run(cmd: list[str], cwd: Path, env: dict[str, str]) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=1500)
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
        ["prepare", "collect-seed0", "collect-seed1", "collect-seed2", "mbrl-seed0-alpha3.0",
         "mbrl-seed1-alpha3.0", "mbrl-seed2-alpha3.0", "evaluate", "generalize-B", "generalize-C", "planners",
         "robot-collect-seed0", "robot-mbrl-6in-seed0", "robot-mbrl-2in-seed0", "robot-evaluate-A",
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
        assert {"Random", "Geometric", "Proposed", "Proposed-2in", "reference_line"} <= set(metrics)
        assert metrics["reference_method"] == "Proposed"
    bags = sorted(p.name for p in (work / "data/robot/mbrl/6in-seed0").iterdir())
    assert bags == ["episode_01", "episode_01.truth.json", "episode_02", "episode_02.truth.json"]
    assert (work / "dvc.lock").is_file()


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
