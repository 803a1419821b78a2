"""The documented experiments: queueing them, reading ``dvc exp show --json`` and the report's tables.

``tests/data/dvc_exp_show.json`` is the real output of DVC 3.67.1 on a scratch clone run on the
tiny profile: ``stiff-0.7`` run in the workspace (``dvc exp run -n``), ``limit-35N`` and ``runs30``
queued and run by ``dvc queue start`` (``runs30`` failed: the tiny profile has too few episodes for
30 runs) and ``noise-0.15`` still queued; trimmed to no deps or outs, a few params sections and no
robot metrics.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.errors import InputError
from pipeline.io.dvc_experiments import (
    collect_experiments,
    details_of,
    parse_exp_show,
    run_dvc,
)
from pipeline.io.rerun_stages import headline_folders, rerun_stages, stage_times
from pipeline.io.robustness_config import RobustnessConfig, load_config, queue_commands
from pipeline.report.experiments import (
    experiments_table,
    first_episode_table,
    orderings,
    robustness_table,
    runs30_table,
    unmeasured,
)

DATA = Path(__file__).resolve().parent / "data"
SHOW = DATA / "dvc_exp_show.json"
BASELINE = "8792508c1367e68937c1f4723724e9fcc5b26c17"

CONFIG = {
    "cells": {
        "stiff-0.7": {"sim.stiffness_n_per_mm": 14.0},
        "limit-35N": {"sim.force_limit_n": 35.0},
        "noise-0.15": {"sim.noise_std_mm": 0.15},
    },
    "softer": {"softer": {"sim.stiffness_n_per_mm": 12.0, "sim.force_limit_n": 30.0}},
    "statistics": {"runs30": {"evaluate.runs": 30, "generalize.runs_per_model": 10}},
}


def write_params(tmp_path: Path, robustness: dict[str, Any] = CONFIG) -> Path:
    params = {
        "sim": {"stiffness_n_per_mm": 20.0, "force_limit_n": 45.0},  # no noise_std_mm: it takes a +
        "evaluate": {"runs": 6},
        "generalize": {"runs_per_model": 2},
        "robustness": robustness,
    }
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False), encoding="utf-8")
    return path


def invoke(*args: str) -> Any:
    return CliRunner().invoke(app, list(args))


# --- queue ----------------------------------------------------------------------------------


def test_queue_dry_run_prints_the_exact_commands(tmp_path: Path) -> None:
    params = write_params(tmp_path)
    result = invoke("experiments", "queue", "--dry-run", "--params", str(params))
    assert result.exit_code == 0, result.output
    assert result.stdout.splitlines() == [
        "dvc exp run --queue -n stiff-0.7 -S sim.stiffness_n_per_mm=14.0",
        "dvc exp run --queue -n limit-35N -S sim.force_limit_n=35.0",
        "dvc exp run --queue -n noise-0.15 -S +sim.noise_std_mm=0.15",
        "dvc exp run --queue -n softer -S sim.stiffness_n_per_mm=12.0 -S sim.force_limit_n=30.0",
        "dvc exp run --queue -n runs30 -S evaluate.runs=30 -S generalize.runs_per_model=10",
    ]


def test_queue_names_picks_and_orders_and_an_unknown_name_is_one_line(tmp_path: Path) -> None:
    params = write_params(tmp_path)
    result = invoke("experiments", "queue", "--dry-run", "--params", str(params), "--names", "runs30,softer")
    assert result.exit_code == 0, result.output
    assert [line.split()[5] for line in result.stdout.splitlines()] == ["runs30", "softer"]
    result = invoke("experiments", "queue", "--dry-run", "--params", str(params), "--names", "stiff")
    assert result.exit_code == 2
    assert result.stderr.strip().count("\n") == 0 and "no experiment 'stiff'" in result.stderr


def test_list_values_are_written_as_yaml_flow() -> None:
    cfg = RobustnessConfig(cells={"one-alpha": {"mbrl.alphas": [1.0], "mpc.optimizer": "cem"}})
    params = {"mbrl": {"alphas": [0.3, 3.0]}, "mpc": {"optimizer": "random_shooting"}}
    assert queue_commands(cfg, params) == [
        [
            "dvc",
            "exp",
            "run",
            "--queue",
            "-n",
            "one-alpha",
            "-S",
            "mbrl.alphas=[1.0]",
            "-S",
            "mpc.optimizer=cem",
        ]
    ]


def test_a_group_with_stages_queues_them_as_targets_and_one_not_in_dvc_yaml_is_one_line(
    tmp_path: Path,
) -> None:
    params = write_params(tmp_path, {**CONFIG, "stages": {"cells": ["evaluate", "generalize@B"]}})
    (tmp_path / "dvc.yaml").write_text(
        "stages:\n  evaluate: {cmd: a}\n  generalize:\n    foreach: [B]\n    do: {cmd: b}\n",
        encoding="utf-8",
    )
    result = invoke("experiments", "queue", "--dry-run", "--params", str(params))
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == "dvc exp run --queue -n stiff-0.7 -S sim.stiffness_n_per_mm=14.0 evaluate generalize@B"
    assert lines[3].endswith("-S sim.force_limit_n=30.0")  # softer has no stages: the whole pipeline
    (tmp_path / "dvc.yaml").write_text("stages:\n  evaluate: {cmd: a}\n", encoding="utf-8")
    result = invoke("experiments", "queue", "--dry-run", "--params", str(params))
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr.strip().count("\n") == 0
    assert "robustness.stages.cells: no stage 'generalize@B' in dvc.yaml" in result.stderr


@pytest.mark.parametrize(
    ("robustness", "message"),
    [
        ({"cells": {"a": {"sim.x": 1}}, "softer": {"a": {"sim.y": 2}}}, "used twice"),
        ({"cells": {"bad name": {"sim.x": 1}}}, "not a usable experiment name"),
        ({"cells": {"default": {"sim.x": 1}}}, "not a usable experiment name"),
        ({"cells": {"a": {"stiffness": 1}}}, "not of the form section.key"),
        ({"cells": {"a": {"nosuch.key": 1}}}, "no section 'nosuch'"),
        ({"cells": {"a": {}}}, "changes nothing"),
        ({"cellz": {}}, "unknown key 'robustness.cellz'"),
        ({"stages": {"cellz": ["evaluate"]}}, "'cellz' is not a group"),
        ({"stages": {"cells": []}}, "must be a non-empty list"),
        ({"stages": {"cells": ["evaluate now"]}}, "'evaluate now' is not a DVC stage name"),
    ],
)
def test_a_bad_config_is_one_line_naming_the_problem(
    tmp_path: Path, robustness: dict[str, Any], message: str
) -> None:
    with pytest.raises(InputError, match=message):
        load_config(write_params(tmp_path, robustness))


def test_the_repository_params_queue_every_documented_experiment() -> None:
    root = Path(__file__).resolve().parents[1]
    cfg = load_config(root / "params.yaml")
    assert {"stiff-0.7", "limit-35N", "noise-0.15", "softer", "runs30"} <= set(cfg.experiments())
    assert len(cfg.cells) >= 3


# --- collect --------------------------------------------------------------------------------


def test_parse_reads_the_workspace_the_baseline_and_each_experiment() -> None:
    rows = parse_exp_show(SHOW.read_text(encoding="utf-8"))
    assert [(r.kind, r.name, r.state) for r in rows] == [
        ("workspace", "workspace", "success"),
        ("baseline", "main", "success"),
        ("experiment", "limit-35N", "success"),
        ("experiment", "stiff-0.7", "success"),
        ("experiment", "runs30", "failed"),
        ("experiment", "noise-0.15", "queued"),
    ]
    assert rows[2].params["sim"] == {"force_limit_n": 35.0} and rows[2].baseline == BASELINE
    stiff = rows[3]
    assert stiff.baseline == BASELINE and stiff.rev.startswith("805782c")
    assert stiff.params["sim"] == {"stiffness_n_per_mm": 14.0}
    assert stiff.metrics["reports/headline/A/Proposed.json"]["final"] == 16.0053
    assert rows[5].metrics == {}


def test_collect_extracts_the_headline_of_the_default_and_of_each_finished_cell() -> None:
    rows = parse_exp_show(SHOW.read_text(encoding="utf-8"))
    cfg = RobustnessConfig(**CONFIG)
    data = collect_experiments(rows, cfg)
    assert data["groups"]["cells"] == ["stiff-0.7", "limit-35N", "noise-0.15"]
    assert list(data["experiments"]) == ["default", "stiff-0.7", "limit-35N"]
    assert data["missing"] == {
        "noise-0.15": "experiment queued",
        "softer": "not run",
        "runs30": "experiment failed",
    }
    default, stiff = data["experiments"]["default"], data["experiments"]["stiff-0.7"]
    assert default["rev"] == BASELINE and default["overrides"] == {}
    assert stiff["group"] == "cells" and stiff["baseline"] == BASELINE
    assert stiff["overrides"] == {"sim.stiffness_n_per_mm": 14.0}
    assert sorted(stiff["headline"]) == ["A", "B", "C", "mbrl"]
    assert {m: v["final"] for m, v in stiff["headline"]["A"].items()} == {
        "Geometric": 14.8074,
        "Proposed": 16.0053,
        "Proposed-GT": 10.9764,
        "Random": 14.4224,
    }
    assert default["headline"]["A"]["Proposed"]["final"] == 15.985
    assert stiff["headline"]["mbrl"]["seed1-alpha3.0"] == {"final": 16.0445, "data_steps": 9}

    table = robustness_table(data)
    assert list(table.columns) == ["object", "method", "default", "stiff-0.7", "limit-35N"]
    row = table[(table.object == "A") & (table.method == "Geometric")].iloc[0]
    assert (row["default"], row["stiff-0.7"], row["limit-35N"]) == ("14.1", "14.8", "15.7")
    assert list(table[table.object == "A"].method) == ["Random", "Geometric", "Proposed", "Proposed-GT"]


def test_collect_through_the_cli_writes_the_json(tmp_path: Path) -> None:
    params, out = write_params(tmp_path), tmp_path / "reports/experiments.json"
    result = invoke(
        "experiments", "collect", "--params", str(params), "--from-json", str(SHOW), "--out", str(out)
    )
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text(encoding="utf-8"))
    assert set(data["experiments"]) == {"default", "stiff-0.7", "limit-35N"}
    assert "stiff-0.7, limit-35N" in result.stderr and "noise-0.15" in result.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[{"rev": "workspace", "data": ', "not valid JSON"),
        ('{"rev": "workspace"}', "expected a list of baselines"),
        ('[{"name": "main"}]', "without 'rev'"),
        ('[{"rev": "abc", "data": {}, "experiments": [{"name": "x"}]}]', "without 'revs'"),
    ],
)
def test_malformed_output_is_one_input_error(text: str, message: str) -> None:
    with pytest.raises(InputError, match=message) as info:
        parse_exp_show(text)
    assert "\n" not in str(info.value)


def test_malformed_output_through_the_cli_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    bad, out = tmp_path / "show.json", tmp_path / "experiments.json"
    bad.write_text("[{\n", encoding="utf-8")
    result = invoke(
        "experiments", "collect", "--params", str(write_params(tmp_path)), "--from-json", str(bad),
        "--out", str(out),
    )  # fmt: skip
    assert result.exit_code == 2
    assert result.stderr.startswith("error: `dvc exp show --json` output not understood: not valid JSON")
    assert result.stderr.strip().count("\n") == 0
    assert not out.exists()


def test_collect_without_dvc_on_the_path_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    params = write_params(tmp_path)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    result = invoke("experiments", "collect", "--params", str(params), "--out", str(tmp_path / "out.json"))
    assert result.exit_code == 2
    assert result.stderr.strip() == "error: 'dvc' not found on PATH (activate the .venv, or install dvc)"


def test_collect_from_dvc_names_the_missing_ones_and_says_how_to_find_older_ones(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without --all-commits DVC shows only the current commit's experiments; collect says so
    when some are missing, and asks DVC for every commit's with the flag."""
    import pipeline.stages.experiments as stage

    asked: list[list[str]] = []

    def fake_dvc(args: list[str], cwd: Path | None = None) -> str:
        asked.append(list(args))
        return SHOW.read_text(encoding="utf-8")

    monkeypatch.setattr(stage, "run_dvc", fake_dvc)
    monkeypatch.setattr(stage, "git_reader", lambda root: lambda rev, path: None)
    params, out = write_params(tmp_path), tmp_path / "experiments.json"
    result = invoke("experiments", "collect", "--params", str(params), "--out", str(out))
    assert result.exit_code == 0, result.output
    assert "not there: noise-0.15, softer, runs30" in result.stderr and "add --all-commits" in result.stderr
    assert asked == [["dvc", "exp", "show", "--json"]]
    result = invoke("experiments", "collect", "--params", str(params), "--out", str(out), "--all-commits")
    assert result.exit_code == 0 and "add --all-commits" not in result.stderr
    assert asked[-1] == ["dvc", "exp", "show", "--json", "--all-commits"]


def test_a_failing_dvc_command_reports_its_last_line() -> None:
    with pytest.raises(InputError, match=r"failed: ERROR: not a dvc repository$"):
        run_dvc([sys.executable, "-c", "import sys; sys.exit('warning: x\\nERROR: not a dvc repository')"])


def test_of_two_experiments_with_one_name_the_newest_counts() -> None:
    shown = json.loads(SHOW.read_text(encoding="utf-8"))
    ranges = shown[1]["experiments"]
    older = json.loads(json.dumps(next(r for r in ranges if r["name"] == "stiff-0.7")))
    older["revs"][0]["data"]["timestamp"] = "2026-12-14T10:00:00"
    older["revs"][0]["data"]["metrics"]["reports/headline/A/Proposed.json"]["data"]["final"] = 99.0
    shown[1]["experiments"] = [*ranges, older]
    data = collect_experiments(parse_exp_show(json.dumps(shown)), RobustnessConfig(**CONFIG))
    assert data["experiments"]["stiff-0.7"]["headline"]["A"]["Proposed"]["final"] == 16.0053


def test_details_read_the_first_episode_and_the_statistics_from_the_experiment_commit() -> None:
    files = {
        ("abc", "reports/mbrl/seed0-alpha3.0.json"): json.dumps(
            {
                "learning_curve": [
                    {"episode": 1, "shape_error": 1.5, "protective_stops": 4},
                    {"episode": 2, "shape_error": 1.0, "protective_stops": 1},
                ]
            }
        ),
        ("abc", "reports/metrics/A.json"): json.dumps(
            {"Proposed": {"final_shape_error_mean": 0.9, "final_shape_error_std": 0.01, "runs": 30, "x": 1}}
        ),
    }
    headline = {"A": {"Proposed": {"final": 0.9}}, "mbrl": {"seed0-alpha3.0": {"final": 1.0}}}
    details = details_of(
        "abc", headline, lambda rev, path: files.get((rev, path)), "reports/metrics", "reports/mbrl"
    )
    assert details["learning"] == {
        "seed0-alpha3.0": {"first": 1.5, "first_stops": 4, "final": 1.0, "stops": 5, "episodes": 2}
    }
    assert details["statistics"] == {
        "A": {"Proposed": {"final_shape_error_mean": 0.9, "final_shape_error_std": 0.01, "runs": 30}}
    }


def lock(**stages: dict[str, Any]) -> str:
    """A dvc.lock with these stages, each ``{"params": ..., "outs": [paths]}``."""
    entries = {
        name: {"cmd": name, "params": e["params"], "outs": [{"path": p, "md5": "0"} for p in e["outs"]]}
        for name, e in stages.items()
    }
    return yaml.safe_dump({"schema": "2.0", "stages": entries})


def test_an_experiment_keeps_only_the_headline_of_the_stages_it_ran() -> None:
    """stiff-0.7 ran evaluate (its dvc.lock entry changed) but not generalize@B, whose headline
    files in its commit are still the baseline's: they measure the default cell and are left out."""
    rows = parse_exp_show(SHOW.read_text(encoding="utf-8"))
    stiff = next(r for r in rows if r.name == "stiff-0.7")
    evaluate_outs = ["reports/headline/A", "reports/metrics/A.json", "reports/timings/evaluate.json"]
    base_lock = lock(
        evaluate={"params": {"sim": 20.0}, "outs": evaluate_outs},
        **{"generalize@B": {"params": {"sim": 20.0}, "outs": ["reports/headline/B"]}},
        **{"generalize@C": {"params": {"sim": 20.0}, "outs": ["reports/headline/C"]}},
        mbrl={"params": {"sim": 20.0}, "outs": ["reports/headline/mbrl"]},
    )
    exp_lock = base_lock.replace("sim: 20.0", "sim: 14.0", 1)  # only evaluate's entry changes
    timing = {"stage": "evaluate", "seconds": 184.3, "compute": {"workers": 2, "threads_per_worker": 1}}
    files = {
        (BASELINE, "dvc.lock"): base_lock,
        (stiff.rev, "dvc.lock"): exp_lock,
        (stiff.rev, "reports/timings/evaluate.json"): json.dumps(timing),
    }

    def read(rev: str, path: str) -> str | None:
        return files.get((rev, path))

    ran = rerun_stages(read, stiff.rev, BASELINE)
    assert ran == {"evaluate": evaluate_outs}
    assert headline_folders(ran, "reports/headline") == {"A"}
    assert stage_times(read, stiff.rev, ran, "reports/timings") == {
        "evaluate": {"seconds": 184.3, "workers": 2, "threads_per_worker": 1}
    }
    data = collect_experiments(rows, RobustnessConfig(**CONFIG), read=read)
    record = data["experiments"]["stiff-0.7"]
    assert sorted(record["headline"]) == ["A"] and record["not_rerun"] == ["B", "C", "mbrl"]
    assert record["stages"] == ["evaluate"] and record["stage_times"]["evaluate"]["seconds"] == 184.3
    assert sorted(data["experiments"]["default"]["headline"]) == ["A", "B", "C", "mbrl"]
    assert data["experiments"]["default"]["stages"] is None
    assert any(s.startswith("B: Proposed") and "is not measured in stiff-0.7" in s for s in orderings(data))
    # without a readable dvc.lock nothing can be told apart, and everything is kept
    assert rerun_stages(lambda rev, path: None, stiff.rev, BASELINE) is None
    limit = data["experiments"]["limit-35N"]
    assert limit["not_rerun"] == [] and limit["stages"] is None


# --- the report's tables --------------------------------------------------------------------


def record(finals: dict[str, dict[str, float]], **extra: Any) -> dict[str, Any]:
    headline = {obj: {m: {"final": v} for m, v in methods.items()} for obj, methods in finals.items()}
    return {
        "group": None,
        "rev": "0" * 40,
        "baseline": "0" * 40,
        "overrides": {},
        "headline": headline,
        **extra,
    }


def hand_made() -> dict[str, Any]:
    """Default: GT < Proposed < Geometric < Random on A and B; in limit-35N, Proposed and
    Proposed-GT swap on A (p = 0.3), and noise-0.15 has no B."""
    base = {"Random": 1.4, "Geometric": 1.2, "Proposed": 0.95, "Proposed-GT": 0.9}
    swapped = {"Random": 1.5, "Geometric": 1.3, "Proposed": 0.93, "Proposed-GT": 0.97}
    stats = {"A": {"Proposed-GT": {"p_value_vs_proposed": 0.3}}}
    return {
        "groups": {"cells": ["stiff-0.7", "limit-35N", "noise-0.15"], "softer": [], "statistics": ["runs30"]},
        "experiments": {
            "default": record({"A": base, "B": base}),
            "stiff-0.7": record({"A": base, "B": base}, group="cells"),
            "limit-35N": record({"A": swapped, "B": base}, group="cells", statistics=stats),
            "noise-0.15": record({"A": base}, group="cells"),
        },
        "missing": {},
    }


def test_orderings_name_the_cell_where_one_flips() -> None:
    sentences = orderings(hand_made())
    flip = [s for s in sentences if "flips" in s]
    assert flip == [
        "A: Proposed-GT < Proposed on the default cell flips in limit-35N (0.97 vs 0.93, p = 0.3); "
        "holds in stiff-0.7 and noise-0.15."
    ]
    assert (
        "A: Proposed < Geometric holds in every cell (default, stiff-0.7, limit-35N and noise-0.15)."
        in sentences
    )
    assert (
        "A: Proposed < Random holds in every cell (default, stiff-0.7, limit-35N and noise-0.15)."
        in sentences
    )
    assert (
        "B: Proposed < Geometric on the default cell holds in stiff-0.7 and limit-35N; "
        "is not measured in noise-0.15." in sentences
    )
    assert len(sentences) == 6  # 3 pairs with Proposed x 2 objects


def test_an_object_no_cell_measured_is_named_and_left_out_of_the_table_and_orderings() -> None:
    data = hand_made()
    data["experiments"]["default"]["headline"]["baselines-A"] = {"DirectReg-M": {"final": 0.95}}
    assert unmeasured(data) == ["baselines-A"]
    assert "baselines-A" not in set(robustness_table(data).object)
    assert not [s for s in orderings(data) if s.startswith("baselines-A")]
    data["experiments"]["stiff-0.7"]["headline"]["baselines-A"] = {"DirectReg-M": {"final": 0.97}}
    assert unmeasured(data) == [] and "baselines-A" in set(robustness_table(data).object)


def test_nothing_to_say_before_any_cell_has_run() -> None:
    data = hand_made()
    data["experiments"] = {"default": data["experiments"]["default"]}
    assert orderings(data) == []
    assert robustness_table(data).empty and runs30_table(data).empty and first_episode_table(data).empty


def test_runs30_table_sets_the_statistics_beside_the_default() -> None:
    data = hand_made()
    stats = {"A": {"Proposed": {"runs": 30, "final_shape_error_mean": 0.951, "final_shape_error_std": 0.02}}}
    data["experiments"]["runs30"] = record({"A": {"Proposed": 0.951}}, group="statistics", statistics=stats)
    table = runs30_table(data)
    row = table[(table.object == "A") & (table.method == "Proposed")].iloc[0]
    assert row["runs30: runs"] == "30" and row["runs30: final [mm²]"] == "0.951 ± 0.02"
    assert row["default: final [mm²]"] == "0.95"


def test_first_episode_table_per_experiment_and_alpha() -> None:
    data = hand_made()
    data["groups"]["softer"] = ["softer"]
    learning = {
        f"seed{s}-alpha3.0": {
            "first": 1.0 + s,
            "first_stops": s,
            "final": 0.9,
            "stops": 2 * s,
            "episodes": 12,
        }
        for s in range(3)
    }
    mbrl = {stem: {"final": 0.9, "data_steps": 495} for stem in learning}
    softer = record({}, group="softer", learning=learning, overrides={"sim.force_limit_n": 30.0})
    softer["headline"]["mbrl"] = mbrl
    data["experiments"]["softer"] = softer
    data["experiments"]["default"]["headline"]["mbrl"] = mbrl
    table = first_episode_table(data)
    assert list(table.experiment) == ["default", "softer"]
    row = table.iloc[1]
    assert row["alpha"] == "3.0" and row["seeds"] == "3" and row["changes"] == "sim.force_limit_n = 30.0"
    assert row["first episode [mm²]"] == "2 ± 1" and row["stops in episode 1 (per seed)"] == "1"
    assert table.iloc[0]["first episode [mm²]"] == "—"  # the default's curves not read
    data["missing"] = {"runs30": "experiment failed"}
    table = experiments_table(data)
    assert len(table) == 6
    assert table.iloc[-1].to_dict() == {
        "experiment": "runs30", "group": "statistics", "changes": "—", "state": "experiment failed",
        "commit": "—", "created": "—", "stages run": "—", "stage time [min]": "—", "workers": "—",
    }  # fmt: skip
    times = {"evaluate": {"seconds": 120.0, "workers": 2}, "mbrl": {"seconds": 60.0, "workers": 2}}
    stages = ["collect@0", "collect@1", "evaluate", "mbrl"]
    data["experiments"]["softer"].update(stages=stages, stage_times=times)
    row = experiments_table(data).set_index("experiment").loc["softer"]
    assert (row["stages run"], row["stage time [min]"], row["workers"]) == (
        "collect x2, evaluate, mbrl",
        "3",
        "2",
    )
    assert experiments_table(data).set_index("experiment").loc["default", "stages run"] == "every stage"


def test_a_flip_without_a_p_value_says_whether_the_95_percent_intervals_overlap() -> None:
    data = hand_made()
    noise = data["experiments"]["noise-0.15"]["headline"]["A"]
    noise["Geometric"].update(final=1.45, final_ci95_lo=1.3, final_ci95_hi=1.6)
    noise["Random"].update(final_ci95_lo=1.35, final_ci95_hi=1.45)
    assert orderings(data, pairs=[("Geometric", "Random")])[0] == (
        "A: Geometric < Random on the default cell flips in noise-0.15 "
        "(1.45 vs 1.4, 95 % intervals overlap); holds in stiff-0.7 and limit-35N."
    )


# --- the committed experiments --------------------------------------------------------------


def test_the_committed_experiments_ran_what_params_yaml_configures() -> None:
    """reports/experiments.json holds every documented experiment, each run with the settings
    params.yaml gives it, on the stages robustness.stages names, and the report's tables of them."""
    from pipeline.report.beyond import robustness_items
    from pipeline.report.experiments import load_experiments

    root = Path(__file__).resolve().parents[1]
    data = load_experiments(root / "reports/experiments.json")
    assert data is not None and data["missing"] == {}
    cfg = load_config(root / "params.yaml")
    for name, (group, overrides) in cfg.experiments().items():
        record = data["experiments"][name]
        assert record["group"] == group and record["overrides"] == overrides == record["configured"]
        ran = {stage.split("@", 1)[0] for stage in record["stages"]}
        assert set(cfg.targets(group)) <= ran, name
        assert all(t["seconds"] > 0 and t["workers"] >= 1 for t in record["stage_times"].values())
    for name in cfg.cells:
        assert {"A", "B", "C"} <= set(data["experiments"][name]["headline"]), name
    runs30 = data["experiments"]["runs30"]["statistics"]["A"]["Proposed"]
    assert runs30["runs"] == 30
    assert data["experiments"]["default"]["statistics"]["A"]["Proposed"]["runs"] == 6
    assert len(data["experiments"]["softer"]["learning"]) == len(data["experiments"]["default"]["learning"])
    ids = {item.id for item in robustness_items(data) if hasattr(item, "id")}
    assert {"experiments", "robustness", "runs30", "first-episode"} <= ids
