"""Stage ``baselines``: the learned baselines paired with Proposed's evaluation runs, and the
report's section on them, on hand-made runs whose answers are known."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from typer.testing import CliRunner

from pipeline.algorithms.comparison import episodes_from_table, summarize_baselines
from pipeline.algorithms.episode import STEP_COLUMNS, Episode
from pipeline.algorithms.evaluation import summarize
from pipeline.cli import app
from pipeline.report import baselines as report_baselines
from pipeline.stages.baselines import protocol_for

T = 4
PROPOSED = [1.00, 1.02, 0.98, 1.01, 0.99, 1.00]
DIRECTREG_S = [1.30, 1.25, 1.35, 1.28, 1.32, 1.27]
DIRECTREG_M = [1.20, 1.18, 1.22, 1.19, 1.21, 1.17]


def _episode(final: float, r: int) -> Episode:
    errors = np.array([10.0, 6.0 + 0.1 * r, 3.0, 1.5, final])
    steps = pd.DataFrame(0.0, index=range(T), columns=list(STEP_COLUMNS))
    steps["t"] = np.arange(1, T + 1)
    steps["shape_error"] = errors[1:]
    steps["predicted_shape_error"] = errors[1:] * 1.01
    steps["dz"] = -1.0
    steps["protective_stop"] = False
    steps["overcut"] = False
    steps["finished"] = False
    steps["V_geom"] = 0.5
    return Episode(steps, errors, np.zeros((1, 3)))


def _runs(finals: list[float]) -> list[Episode]:
    return [_episode(f, r) for r, f in enumerate(finals)]


def _evaluation() -> tuple[dict, pd.DataFrame]:
    runs = {"Proposed": _runs(PROPOSED), "Proposed-GT": _runs([0.9] * 6)}
    metrics, _, table = summarize(runs, 0.15, {"Proposed": 364}, seed=1000)
    metrics["initial_shape_error"] = 10.0
    return metrics, table


def test_proposed_runs_read_back_from_the_step_table_are_the_runs_written() -> None:
    _, table = _evaluation()
    back = episodes_from_table(table.sample(frac=1.0, random_state=0), "Proposed", 10.0)  # any row order
    assert len(back) == len(PROPOSED)
    for r, (episode, final) in enumerate(zip(back, PROPOSED, strict=True)):
        np.testing.assert_allclose(episode.errors, _episode(final, r).errors)
        assert episode.steps["t"].tolist() == list(range(1, T + 1))


def test_baselines_are_paired_with_proposed_and_measured_on_its_line() -> None:
    evaluation, table = _evaluation()
    proposed = episodes_from_table(table, "Proposed", 10.0)
    episodes = {"DirectReg-S": _runs(DIRECTREG_S), "DirectReg-M": _runs(DIRECTREG_M)}
    metrics, curves, steps = summarize_baselines(
        episodes, proposed, evaluation, {"DirectReg-S": 4500, "DirectReg-M": 91000}, 0.1
    )
    assert "Proposed" not in metrics and metrics["paired_with"] == "Proposed"
    assert metrics["reference_line"] == pytest.approx(evaluation["reference_line"])
    s = metrics["DirectReg-S"]
    assert s["final_shape_error_mean"] == pytest.approx(np.mean(DIRECTREG_S))
    assert s["p_value_vs_proposed"] == pytest.approx(stats.ttest_rel(DIRECTREG_S, PROPOSED).pvalue)
    assert s["p_value_wilcoxon_vs_proposed"] == pytest.approx(stats.wilcoxon(DIRECTREG_S, PROPOSED).pvalue)
    assert s["data_steps"] == 4500
    # reference line 1.15 * 0.9 = 1.035: DirectReg never reaches it (T + 1), Proposed at t = 4
    assert s["steps_to_reference_mean"] == T + 1 and s["runs_censored"] == 6
    assert not any(c == "Proposed" or c.startswith("Proposed_") for c in curves.columns)
    assert set(steps["method"]) == {"DirectReg-S", "DirectReg-M"}


def test_runs_that_do_not_pair_are_refused() -> None:
    evaluation, table = _evaluation()
    proposed = episodes_from_table(table, "Proposed", 10.0)
    with pytest.raises(ValueError, match="do not pair"):
        summarize_baselines({"DirectReg-S": _runs(DIRECTREG_S[:5])}, proposed, evaluation, {}, 0.1)


def test_protocol_is_evaluate_on_the_training_object_and_generalize_elsewhere(tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text(
        "evaluate: {object: A, runs: 6, steps: 40, seed: 1000}\n"
        "generalize: {objects: [B, C], runs_per_model: 2, steps: 30, seed: 2000}\n"
        "mbrl: {seeds: [0, 1, 2]}\n",
        encoding="utf-8",
    )
    a, b = protocol_for(params, "A"), protocol_for(params, "B")
    assert (a.runs, a.steps, a.seed, a.stage) == (6, 40, 1000, "evaluate")
    assert (b.runs, b.steps, b.seed, b.stage) == (6, 30, 2000, "generalize")


def _one_line_error(result, name: str) -> None:
    assert result.exit_code != 0
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and name in lines[0], result.stderr
    assert "Traceback" not in result.output


def test_cli_without_the_evaluation_names_what_is_missing(tmp_path: Path) -> None:
    (tmp_path / "params.yaml").write_text("evaluate: {object: A}\n", encoding="utf-8")
    args = [
        "baselines",
        "--params",
        str(tmp_path / "params.yaml"),
        "--reports-dir",
        str(tmp_path / "reports"),
    ]
    _one_line_error(CliRunner().invoke(app, args), "metrics/A.json")


def test_cli_refuses_an_evaluation_with_other_runs(tmp_path: Path) -> None:
    evaluation, table = _evaluation()
    (tmp_path / "params.yaml").write_text("evaluate: {object: A, runs: 4}\n", encoding="utf-8")
    rep = tmp_path / "reports"
    (rep / "metrics").mkdir(parents=True)
    (rep / "runs").mkdir()
    (rep / "metrics" / "A.json").write_text(json.dumps(evaluation), encoding="utf-8")
    table.to_parquet(rep / "runs" / "A.parquet")
    args = ["baselines", "--params", str(tmp_path / "params.yaml"), "--reports-dir", str(rep)]
    result = CliRunner().invoke(app, args)
    _one_line_error(result, "runs/A.parquet")
    assert "6 runs" in result.stderr


def _baseline_table(finals: dict[str, list[float]]) -> pd.DataFrame:
    rows = []
    for method, values in finals.items():
        for r, final in enumerate(values):
            for t in range(1, T + 1):
                rows.append({"method": method, "run": r, "t": t, "shape_error": final if t == T else 5.0})
    return pd.DataFrame(rows)


def test_paired_test_of_two_baselines_is_scipys_on_the_final_errors() -> None:
    runs = _baseline_table({"DirectReg-S": DIRECTREG_S, "DirectReg-M": DIRECTREG_M})
    t, w = report_baselines.paired(runs.sample(frac=1.0, random_state=1), "DirectReg-S", "DirectReg-M")
    assert t == pytest.approx(stats.ttest_rel(DIRECTREG_S, DIRECTREG_M).pvalue)
    assert w == pytest.approx(stats.wilcoxon(DIRECTREG_S, DIRECTREG_M).pvalue)
    assert report_baselines.paired(runs, "DirectReg-S", "MFRL-SAC") == (None, None)


def _metrics(finals: dict[str, list[float]], data: dict[str, int]) -> dict:
    runs = {m: _runs(v) for m, v in finals.items()}
    metrics, _, _ = summarize(runs, 0.0, data, reference_line=1.1, seed=0)
    return metrics


def test_findings_say_whether_directreg_improves_with_data_and_whether_proposed_wins() -> None:
    finals = {"Proposed": PROPOSED, "DirectReg-S": DIRECTREG_S, "DirectReg-M": DIRECTREG_M}
    data = {"Proposed": 364, "DirectReg-S": 4500, "DirectReg-M": 91000}
    runs = _baseline_table(finals)
    lines = report_baselines.baseline_findings({"A": _metrics(finals, data)}, {"A": runs})
    assert any("DirectReg improves with data" in line for line in lines)
    assert any("significantly better than DirectReg-M" in line for line in lines)
    swapped = {"Proposed": PROPOSED, "DirectReg-S": DIRECTREG_M, "DirectReg-M": DIRECTREG_S}
    lines = report_baselines.baseline_findings(
        {"A": _metrics(swapped, data)}, {"A": _baseline_table(swapped)}
    )
    assert any("does not improve steadily" in line for line in lines)
    table = report_baselines.baselines_table({"A": _metrics(finals, data)})
    assert table["method"].tolist() == ["Proposed", "DirectReg-S", "DirectReg-M"]
    assert table["training data [steps]"].tolist() == ["364", "4500", "91000"]


def test_data_efficiency_figure_needs_two_methods_with_data() -> None:
    finals = {"Proposed": PROPOSED, "DirectReg-S": DIRECTREG_S}
    fig = report_baselines.data_efficiency_figure(
        _metrics(finals, {"Proposed": 364, "DirectReg-S": 4500}), "A"
    )
    assert fig is not None and fig.axes[0].get_xscale() == "log"
    assert report_baselines.data_efficiency_figure(_metrics(finals, {"Proposed": 364}), "A") is None
