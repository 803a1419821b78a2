"""The report's readers: each reads one input file of ``grind report`` and checks its shape.

A file that is there but unreadable, or lacks what the report needs, is an
:class:`~pipeline.errors.InputError` naming the file, in one line. This is the one module of
:mod:`pipeline.report` that reads files; the stage (:mod:`pipeline.stages.report`) decides
which files are required and which optional.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from pipeline.errors import InputError

METRIC_KEYS = (
    "final_shape_error_mean", "final_shape_error_std", "steps_to_reference_mean", "steps_to_reference_std",
    "reached_reference", "p_value_vs_proposed", "p_value_steps_vs_proposed",
    "t1_prediction_error_rate_pct_mean", "t1_prediction_error_rate_pct_std", "p_value_t1_rate_vs_proposed",
    "t1_deviation_mm_mean", "t1_deviation_mm_std", "p_value_t1_deviation_vs_proposed", "data_steps", "runs",
)  # fmt: skip
"""Keys of every method's entry in ``reports/metrics/<obj>.json`` (values may be null)."""

RUN_COLUMNS = ("method", "run", "t", "shape_error", "protective_stop", "overcut")
"""Columns every runs table has; newer ones also carry ``overcut_depth_mm`` (mm into the target)."""
CURVE_STAT_SUFFIXES = ("_std", "_p10", "_p90")
"""Suffixes of a curves file's statistics columns: ``<method>_std`` (always), ``<method>_p10`` and
``<method>_p90`` (the 10th and 90th percentile over the runs, in files written since they were
added); every other column besides ``step`` and ``reference_line`` is a method's mean."""
FIRST_ACTION_COLUMNS = ("method", "roll", "pitch", "z")


# --- readers: each one names the file in a one-line InputError ------------------------------


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", path) from None
    except OSError as exc:
        raise InputError(f"cannot be read ({exc.strerror})", path) from None


def read_json_object(path: Path) -> dict[str, Any]:
    """A JSON file holding one object (``reports/metrics/planners.json``, ``reports/experiments.json``)."""
    data = _read_json(path)
    if not isinstance(data, dict):
        raise InputError("expected a JSON object", path)
    return data


def read_metrics(path: Path, reference_may_be_null: bool = False) -> dict[str, Any]:
    """``reports/metrics/<obj>.json``: method entries with :data:`METRIC_KEYS`, and ``reference_line``
    (a number; or null, with ``reference_may_be_null``)."""
    data = _read_json(path)
    if not isinstance(data, dict):
        raise InputError("expected a JSON object of methods", path)
    methods = [k for k, v in data.items() if isinstance(v, dict)]
    if not methods:
        raise InputError("no method entries (expected e.g. 'Proposed': {...})", path)
    for m in methods:
        absent = [k for k in METRIC_KEYS if k not in data[m]]
        if absent:
            raise InputError(f"method '{m}' lacks key '{absent[0]}'", path)
    ref = data.get("reference_line")
    if not (isinstance(ref, (int, float)) or (ref is None and reference_may_be_null)):
        raise InputError("no numeric 'reference_line'", path)
    return data


def _read_csv(path: Path, needed: tuple[str, ...]) -> pd.DataFrame:
    try:
        frame = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"not a readable CSV file ({type(exc).__name__})", path) from None
    absent = [c for c in needed if c not in frame.columns]
    if absent:
        raise InputError(f"missing columns {absent}", path)
    return frame


def curve_methods(curves: pd.DataFrame) -> list[str]:
    """The method (mean) columns of a curves table, in its order (:data:`CURVE_STAT_SUFFIXES`)."""
    return [
        str(c)
        for c in curves.columns
        if c not in ("step", "reference_line") and not str(c).endswith(CURVE_STAT_SUFFIXES)
    ]


def read_curves(path: Path) -> pd.DataFrame:
    """``reports/curves/<obj>.csv``: ``step``, ``<method>``, ``<method>_std``, optionally
    ``<method>_p10`` and ``<method>_p90``, and ``reference_line``."""
    frame = _read_csv(path, ("step", "reference_line"))
    means = curve_methods(frame)
    if not means or frame.empty:
        raise InputError("no method columns or no rows", path)
    try:
        frame[[*means, "step", "reference_line"]].astype("float64")
    except (TypeError, ValueError):
        raise InputError("non-numeric values in the curves", path) from None
    return frame


def read_runs(path: Path) -> pd.DataFrame:
    """``reports/runs/<obj>.parquet``: one row per executed step of every run."""
    try:
        frame = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a corrupt file
        raise InputError(f"not a readable parquet file ({type(exc).__name__})", path) from None
    absent = [c for c in RUN_COLUMNS if c not in frame.columns]
    if absent:
        raise InputError(f"missing columns {absent}", path)
    return frame


def read_learning(path: Path) -> list[dict[str, float]]:
    """``reports/mbrl/seed<S>-alpha<A>.json``: its ``learning_curve`` rows."""
    data = _read_json(path)
    rows = data.get("learning_curve") if isinstance(data, dict) else None
    if not isinstance(rows, list) or not rows:
        raise InputError("no 'learning_curve' list", path)
    out = []
    for row in rows:
        try:
            out.append(
                {
                    "episode": int(row["episode"]),
                    "shape_error": float(row["shape_error"]),
                    "protective_stops": float(row.get("protective_stops", 0)),
                }
            )
        except (KeyError, TypeError, ValueError, AttributeError):
            raise InputError(
                "each learning_curve row needs numeric 'episode' and 'shape_error'", path
            ) from None
    return out


def read_first_actions(path: Path) -> pd.DataFrame:
    """``reports/first_actions/<obj>.csv``: ``method, roll, pitch, z`` per planning."""
    frame = _read_csv(path, FIRST_ACTION_COLUMNS)
    try:
        frame[["roll", "pitch", "z"]] = frame[["roll", "pitch", "z"]].astype("float64")
    except (TypeError, ValueError):
        raise InputError("non-numeric roll, pitch or z", path) from None
    frame["method"] = frame["method"].astype(str)
    return frame


def read_timings(folder: Path) -> dict[str, float]:
    """``reports/timings/*.json``, one per stage run: ``{"stage": ..., "seconds": ...}``.

    Keyed by file name (``mbrl-seed0-alpha3.0``), in file-name order.
    """
    out: dict[str, float] = {}
    for path in sorted(folder.glob("*.json")):
        data = _read_json(path)
        try:
            out[path.stem] = float(data["seconds"])
        except (TypeError, KeyError, ValueError):
            raise InputError('expected {"stage": ..., "seconds": <number>}', path) from None
    if not out:
        raise FileNotFoundError(folder)
    return out


def read_lock_stages(path: Path) -> dict[str, str | None]:
    """The stage names of ``dvc.lock``, each with the stem of its timing file (the out it writes
    under ``reports/timings/``: ``collect@0`` writes ``collect-seed0``), None for a stage without."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid YAML ({str(exc).splitlines()[0]})", path) from None
    stages = data.get("stages") if isinstance(data, dict) else None
    if not isinstance(stages, dict):
        raise InputError("no 'stages' mapping", path)
    out: dict[str, str | None] = {}
    for name, entry in stages.items():
        outs = entry.get("outs", []) if isinstance(entry, dict) else []
        paths = [Path(str(o.get("path", ""))) for o in outs if isinstance(o, dict)]
        timed = [p.stem for p in paths if p.parent.name == "timings" and p.suffix == ".json"]
        out[str(name)] = timed[0] if timed else None
    return out


# --- the robot experiment (the virtual robot cell) ------------------------------------------


def read_robot_metrics(path: Path) -> dict[str, Any]:
    """``reports/metrics/robot-<obj>.json``: as :func:`read_metrics`; its reference line may be
    null (no Proposed run to set it), and its method entries may carry ``protective_stops_mean``,
    ``true_final_shape_error_mean`` and ``p_value_wilcoxon_vs_proposed``."""
    return read_metrics(path, reference_may_be_null=True)


ROBOT_LEARNING_KEYS = ("shape_error", "true_shape_error", "protective_stops", "data_steps")
"""Keys of a robot learning-curve row besides ``episode``; only ``shape_error`` is required."""


def _robot_row(row: Any, episode: Any, path: Path) -> dict[str, float]:
    try:
        out = {"episode": float(int(episode)), "shape_error": float(row["shape_error"])}
        for key in ROBOT_LEARNING_KEYS[1:]:
            value = row.get(key)
            out[key] = float("nan") if value is None else float(value)
    except (KeyError, TypeError, ValueError, AttributeError):
        raise InputError(
            "each learning_curve row needs numeric 'episode' and 'shape_error' (and numbers or null "
            f"for {', '.join(ROBOT_LEARNING_KEYS[1:])})",
            path,
        ) from None
    return out


def read_robot_learning(path: Path) -> list[dict[str, float]]:
    """``reports/robot/mbrl/<inputs>-seed<S>.json``: its ``learning_curve`` rows, and its
    ``initial`` entry (the CSDM of the random data alone) as episode 0 when the curve lacks one.

    Each row: ``episode, shape_error, true_shape_error, protective_stops, data_steps`` (NaN
    where the file gives null).
    """
    data = _read_json(path)
    rows = data.get("learning_curve") if isinstance(data, dict) else None
    if not isinstance(rows, list) or not rows:
        raise InputError("no 'learning_curve' list", path)
    out = [_robot_row(r, r.get("episode") if isinstance(r, dict) else None, path) for r in rows]
    initial = data.get("initial")
    if isinstance(initial, dict) and all(r["episode"] != 0 for r in out):
        out.insert(0, _robot_row(initial, initial.get("episode", 0), path))
    return sorted(out, key=lambda r: r["episode"])
