"""Headline metrics: seven numbers per method, one small file each, taken from the full metrics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.io.headline import HEADLINE_KEYS, headline, write_curve_headline, write_headline


def full_metrics() -> dict:
    method = {
        "final_shape_error_mean": 0.912345678, "final_shape_error_ci95": [0.861234, 0.95],
        "steps_to_reference_mean": 15.6666667, "t1_prediction_error_rate_pct_mean": None,
        "overcut_depth_max_mm": 0.16, "p_value_vs_proposed": 0.01, "idle_fraction_first10": 0.3,
    }  # fmt: skip
    old = {k: v for k, v in method.items() if k not in ("final_shape_error_ci95", "idle_fraction_first10")}
    return {"Random": dict(method), "Proposed": {**method, "t1_prediction_error_rate_pct_mean": 0.5},
            "Old": old, "reference_line": 1.05, "object": "A", "pairing": "by run"}  # fmt: skip


def test_headline_keeps_seven_rounded_numbers_per_method() -> None:
    out = headline(full_metrics())
    assert set(out) == {"Random", "Proposed", "Old"}
    assert out["Proposed"] == {
        "final": 0.9123, "final_ci95_lo": 0.8612, "final_ci95_hi": 0.95, "steps": 15.6667,
        "t1_rate_pct": 0.5, "overcut_max_mm": 0.16, "idle_first10": 0.3,
    }  # fmt: skip
    assert out["Random"]["t1_rate_pct"] is None
    assert list(HEADLINE_KEYS) == [
        "final", "final_ci95_lo", "final_ci95_hi", "steps", "t1_rate_pct", "overcut_max_mm", "idle_first10",
    ]  # fmt: skip
    # Older metrics without an interval or idle steps: null, never a crash or a non-number.
    assert out["Old"]["final_ci95_lo"] is None and out["Old"]["idle_first10"] is None
    assert out["Old"]["final"] == 0.9123


def test_headline_holds_numbers_only() -> None:
    metrics = full_metrics()
    metrics["Random"].update(
        final_shape_error_ci95=None, steps_to_reference_mean=float("nan"),
        overcut_depth_max_mm=True, idle_fraction_first10=np.float32(0.25),
    )  # fmt: skip
    out = headline(metrics)["Random"]
    assert out["final_ci95_lo"] is None and out["final_ci95_hi"] is None
    assert out["steps"] is None and out["overcut_max_mm"] is None
    assert out["idle_first10"] == 0.25
    for numbers in headline(full_metrics()).values():
        assert all(v is None or isinstance(v, float) for v in numbers.values())


def test_write_headline_replaces_the_folder_with_one_small_file_per_method(tmp_path: Path) -> None:
    folder = tmp_path / "headline/A"
    folder.mkdir(parents=True)
    (folder / "Stale.json").write_text("{}")
    write_headline(folder, full_metrics())
    assert sorted(p.name for p in folder.iterdir()) == ["Old.json", "Proposed.json", "Random.json"]
    for path in folder.iterdir():
        assert path.stat().st_size < 300
        assert len(json.loads(path.read_text())) == len(HEADLINE_KEYS)
    write_curve_headline(tmp_path / "curve.json", 1.234567, 495)
    assert json.loads((tmp_path / "curve.json").read_text()) == {"final": 1.2346, "data_steps": 495}
