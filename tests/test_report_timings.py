"""The report's stage times: each under the dvc.lock stage that wrote it."""

from __future__ import annotations

from pathlib import Path

import yaml

from pipeline.report.loading import timings_by_stage
from pipeline.report.markup import timings_table
from pipeline.report.readers import read_lock_stages, read_timings

ROOT = Path(__file__).resolve().parents[1]


def test_a_matrix_stage_gets_the_time_of_the_file_it_wrote(tmp_path: Path) -> None:
    lock = {
        "schema": "2.0",
        "stages": {
            "prepare": {
                "cmd": "x",
                "outs": [{"path": "data/clouds"}, {"path": "reports/timings/prepare.json"}],
            },
            "collect@0": {"cmd": "x", "outs": [{"path": "reports/timings/collect-seed0.json"}]},
            "report": {"cmd": "x", "outs": [{"path": "reports/report.html"}]},
        },
    }
    (tmp_path / "dvc.lock").write_text(yaml.safe_dump(lock, sort_keys=False))
    files = read_lock_stages(tmp_path / "dvc.lock")
    assert files == {"prepare": "prepare", "collect@0": "collect-seed0", "report": None}
    timings = timings_by_stage({"prepare": 1.5, "collect-seed0": 8.0, "bench": 3.0}, files)
    assert timings == {"prepare": 1.5, "collect@0": 8.0, "bench": 3.0}
    table = timings_table(timings, list(files))
    assert table.values.tolist() == [
        ["prepare", "1.5"], ["collect@0", "8.0"], ["report", "not recorded"], ["bench", "3.0"],
        ["total (recorded)", "12.5"],
    ]  # fmt: skip


def test_every_committed_timing_file_belongs_to_a_stage_of_the_committed_lock() -> None:
    files = read_lock_stages(ROOT / "dvc.lock")
    timings = timings_by_stage(read_timings(ROOT / "reports/timings"), files)
    assert set(timings) <= set(files), sorted(set(timings) - set(files))
    assert {s for s, stem in files.items() if stem is None} == {"report"}
