"""Headline metrics: four numbers per method, one small file each, taken from the full metrics."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.io.headline import HEADLINE_KEYS, headline, write_curve_headline, write_headline


def full_metrics() -> dict:
    method = {
        "final_shape_error_mean": 0.912345678, "steps_to_reference_mean": 15.6666667,
        "t1_prediction_error_rate_pct_mean": None, "overcut_depth_max_mm": 0.16, "p_value_vs_proposed": 0.01,
    }  # fmt: skip
    return {"Random": dict(method), "Proposed": {**method, "t1_prediction_error_rate_pct_mean": 0.5},
            "reference_line": 1.05, "object": "A"}  # fmt: skip


def test_headline_keeps_four_rounded_numbers_per_method() -> None:
    out = headline(full_metrics())
    assert set(out) == {"Random", "Proposed"}
    assert out["Proposed"] == {"final": 0.9123, "steps": 15.6667, "t1_rate_pct": 0.5, "overcut_max_mm": 0.16}
    assert out["Random"]["t1_rate_pct"] is None
    assert list(HEADLINE_KEYS) == ["final", "steps", "t1_rate_pct", "overcut_max_mm"]


def test_write_headline_replaces_the_folder_with_one_small_file_per_method(tmp_path: Path) -> None:
    folder = tmp_path / "headline/A"
    folder.mkdir(parents=True)
    (folder / "Stale.json").write_text("{}")
    write_headline(folder, full_metrics())
    assert sorted(p.name for p in folder.iterdir()) == ["Proposed.json", "Random.json"]
    for path in folder.iterdir():
        assert path.stat().st_size < 200
        assert len(json.loads(path.read_text())) == 4
    write_curve_headline(tmp_path / "curve.json", 1.234567, 495)
    assert json.loads((tmp_path / "curve.json").read_text()) == {"final": 1.2346, "data_steps": 495}
