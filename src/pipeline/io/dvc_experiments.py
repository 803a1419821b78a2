"""Reading finished DVC experiments back: ``dvc exp show --json``, and each experiment's metrics,
learning curves and statistics from its commit, gathered into one JSON for the report.

``collect_experiments`` writes, for the default run and every finished experiment of a
configured name, its params overrides and headline metrics, and from the experiment's commit its
learning curves (first episode) and its statistics (stds, p-values).
"""

from __future__ import annotations

import json
import shlex
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from pipeline.errors import InputError
from pipeline.io.rerun_stages import ReadFile, all_stages, headline_folders, rerun_stages, stage_times
from pipeline.io.robustness_config import GROUPS, RobustnessConfig, find_key

STATISTICS_KEYS = (
    "runs",
    "final_shape_error_mean",
    "final_shape_error_std",
    "final_shape_error_ci95",
    "steps_to_reference_mean",
    "steps_to_reference_std",
    "reached_reference",
    "p_value_vs_proposed",
    "p_value_wilcoxon_vs_proposed",
    "p_value_steps_vs_proposed",
)
"""What ``collect`` keeps of each method's full metrics (``reports/metrics/<object>.json``)."""


def last_line(text: str) -> str:
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else "no output"


def run_dvc(args: Sequence[str], cwd: Path | None = None) -> str:
    """Run one dvc command and return its stdout; a missing dvc or a failure is an InputError."""
    try:
        proc = subprocess.run(list(args), cwd=cwd, capture_output=True, text=True, check=False)
    except FileNotFoundError:
        raise InputError(f"'{args[0]}' not found on PATH (activate the .venv, or install dvc)") from None
    if proc.returncode != 0:
        raise InputError(f"`{shlex.join(args)}` failed: {last_line(proc.stderr or proc.stdout)}")
    return proc.stdout


@dataclass(frozen=True)
class ShownExp:
    """One row of ``dvc exp show --json``: the workspace, a baseline commit or an experiment."""

    name: str
    """Experiment name; for a baseline its branch name (or its rev); ``"workspace"``."""
    rev: str
    """Its Git revision (``"workspace"`` for the workspace)."""
    baseline: str
    """The baseline commit it derives from (its own rev for a baseline)."""
    kind: str
    """``"workspace"``, ``"baseline"`` or ``"experiment"``."""
    state: str
    """``"success"``, ``"queued"``, ``"running"`` or ``"failed"`` (DVC's executor state)."""
    created: str | None
    """Its commit time (ISO 8601), None for the workspace."""
    params: dict[str, Any]
    """params.yaml as the experiment ran it."""
    metrics: dict[str, dict[str, Any]]
    """Metrics file path (POSIX, relative to the root) -> its contents."""


def _bad(what: str) -> InputError:
    return InputError(f"`dvc exp show --json` output not understood: {what}")


def _file_data(results: Any, where: str) -> dict[str, dict[str, Any]]:
    """``{path: {"data": {...}}}`` (DVC's FileResult) -> ``{path: {...}}``; error entries skipped."""
    if results is None:
        return {}
    if not isinstance(results, dict):
        raise _bad(f"{where} is not a mapping")
    out = {}
    for path, result in results.items():
        if isinstance(result, dict) and isinstance(result.get("data"), dict):
            out[str(path).replace("\\", "/")] = result["data"]
    return out


def _state(entry: Mapping[str, Any], executor: Any) -> str:
    if entry.get("error") or (isinstance(entry.get("data"), dict) and entry["data"].get("error")):
        return "failed"
    if isinstance(executor, dict) and executor.get("state"):
        return str(executor["state"])
    return "success" if isinstance(entry.get("data"), dict) else "failed"


def _shown(entry: Any, kind: str, baseline: str, name: str | None, executor: Any) -> ShownExp:
    if not isinstance(entry, dict) or "rev" not in entry:
        raise _bad(f"an entry without 'rev' under {baseline}")
    data: dict[str, Any] = entry["data"] if isinstance(entry.get("data"), dict) else {}
    rev = str(entry["rev"])
    params = _file_data(data.get("params"), f"params of {rev}").get("params.yaml", {})
    return ShownExp(
        name=str(name or entry.get("name") or rev),
        rev=str(data.get("rev") or rev) if kind != "workspace" else "workspace",
        baseline=baseline,
        kind=kind,
        state=_state(entry, executor),
        created=None if data.get("timestamp") is None else str(data["timestamp"]),
        params=params,
        metrics=_file_data(data.get("metrics"), f"metrics of {rev}"),
    )


def parse_exp_show(text: str) -> list[ShownExp]:
    """Every row of ``dvc exp show --json`` (DVC 3: a list of baselines, each with its experiments).

    A baseline is ``{"rev", "name", "data": {"timestamp", "params", "metrics", ...}, "error",
    "experiments": [{"name", "executor": {"state"}, "revs": [<same as a baseline>]}] | null}``;
    ``params`` and ``metrics`` map a file path to ``{"data": {...}}``. Raises InputError (one
    line) on text that is not JSON or not of that shape.
    """
    try:
        entries = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _bad(f"not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    if not isinstance(entries, list):
        raise _bad(f"expected a list of baselines, got {type(entries).__name__}")
    rows: list[ShownExp] = []
    for entry in entries:
        if not isinstance(entry, dict) or "rev" not in entry:
            raise _bad("a top-level entry without 'rev'")
        rev = str(entry["rev"])
        kind = "workspace" if rev == "workspace" else "baseline"
        base = _shown(entry, kind, rev, entry.get("name") or rev, None)
        rows.append(base)
        ranges = entry.get("experiments") or []
        if not isinstance(ranges, list):
            raise _bad(f"'experiments' of {rev} is not a list")
        for exp_range in ranges:
            if not isinstance(exp_range, dict) or not isinstance(exp_range.get("revs"), list):
                raise _bad(f"an experiment of {rev} without 'revs'")
            for exp in exp_range["revs"][:1]:  # the newest commit of the experiment
                name = exp_range.get("name") or (exp.get("name") if isinstance(exp, dict) else None)
                rows.append(_shown(exp, "experiment", base.rev, name, exp_range.get("executor")))
    return rows


def headline_of(metrics: Mapping[str, Mapping[str, Any]], headline_dir: str) -> dict[str, dict[str, Any]]:
    """``{"<headline_dir>/<folder>/<stem>.json": {...}}`` -> ``{folder: {stem: {...}}}``.

    ``folder`` is an object (``A``, ``robot-A``) or ``mbrl`` / ``robot-mbrl``; ``stem`` a method
    or a seed and alpha (``seed0-alpha3.0``). Other metrics files are left out.
    """
    root = PurePosixPath(headline_dir.replace("\\", "/").strip("/"))
    out: dict[str, dict[str, Any]] = {}
    for path, numbers in metrics.items():
        p = PurePosixPath(path.removeprefix("./"))
        if (
            p.suffix != ".json"
            or len(p.parts) != len(root.parts) + 2
            or p.parts[: len(root.parts)] != root.parts
        ):
            continue
        out.setdefault(p.parts[-2], {})[p.stem] = dict(numbers)
    return {folder: dict(sorted(stems.items())) for folder, stems in sorted(out.items())}


def _sim_objects(headline: Mapping[str, Any]) -> list[str]:
    return [f for f in headline if f != "mbrl" and not f.startswith("robot-")]


def _read_json(read: ReadFile | None, rev: str, path: str) -> dict[str, Any] | None:
    if read is None:
        return None
    text = read(rev, path)
    if text is None:
        return None
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return None
    return data if isinstance(data, dict) else None


def details_of(
    rev: str, headline: Mapping[str, Any], read: ReadFile | None, metrics_dir: str, curves_dir: str
) -> dict[str, Any]:
    """From the experiment's commit: the first and last learning-curve episode of each MBRL run
    (``<curves_dir>/<seed-alpha>.json``) and each simulated object's statistics
    (``<metrics_dir>/<object>.json``, the keys of :data:`STATISTICS_KEYS`). Absent files are left out."""
    learning: dict[str, Any] = {}
    for stem in headline.get("mbrl", {}):
        curve = _read_json(read, rev, f"{curves_dir}/{stem}.json")
        episodes = [e for e in (curve or {}).get("learning_curve", []) if isinstance(e, dict)]
        if episodes:
            learning[stem] = {
                "first": episodes[0].get("shape_error"),
                "first_stops": episodes[0].get("protective_stops"),
                "final": episodes[-1].get("shape_error"),
                "stops": sum(int(e.get("protective_stops") or 0) for e in episodes),
                "episodes": len(episodes),
            }
    statistics: dict[str, Any] = {}
    for obj in _sim_objects(headline):
        full = _read_json(read, rev, f"{metrics_dir}/{obj}.json")
        if full is None:
            continue
        statistics[obj] = {
            method: {k: stats.get(k) for k in STATISTICS_KEYS if k in stats}
            for method, stats in full.items()
            if isinstance(stats, dict) and "final_shape_error_mean" in stats
        }
    return {"learning": learning, "statistics": statistics}


def _record(
    row: ShownExp,
    overrides: Mapping[str, Any],
    group: str | None,
    headline_dir: str,
    read: ReadFile | None,
    metrics_dir: str,
    curves_dir: str,
    timings_dir: str,
) -> dict[str, Any]:
    headline = headline_of(row.metrics, headline_dir)
    ran = None if group is None else rerun_stages(read, row.rev, row.baseline)
    kept = None if ran is None else headline_folders(ran, headline_dir)
    not_rerun = sorted(set(headline) - kept) if kept is not None else []
    headline = {f: stems for f, stems in headline.items() if f not in not_rerun}
    timed = all_stages(read, row.rev) if group is None else ran
    times = stage_times(read, row.rev, timed or {}, timings_dir)
    return {
        "group": group,
        "rev": row.rev,
        "baseline": row.baseline,
        "created": row.created,
        "configured": dict(overrides),
        "overrides": {k: find_key(row.params, k)[1] for k in overrides},
        "headline": headline,
        "not_rerun": not_rerun,
        "stages": sorted(ran) if ran is not None else None,
        "stage_times": times,
        **details_of(row.rev, headline, read, metrics_dir, curves_dir),
    }


def _newest(rows: Iterable[ShownExp]) -> ShownExp | None:
    done = [r for r in rows if r.state == "success" and r.metrics]
    return max(done, key=lambda r: r.created or "") if done else None


def collect_experiments(
    rows: Sequence[ShownExp],
    cfg: RobustnessConfig,
    headline_dir: str = "reports/headline",
    read: ReadFile | None = None,
    metrics_dir: str = "reports/metrics",
    curves_dir: str = "reports/mbrl",
    timings_dir: str = "reports/timings",
) -> dict[str, Any]:
    """The contents of ``reports/experiments.json``.

    ``default`` is the newest baseline commit with headline metrics (the committed default
    run), else the workspace; each configured name takes its newest successful experiment.
    Returns ``{"groups": {group: [names]}, "experiments": {"default" | name: record},
    "missing": {name: why}}``, a record being ``{"group", "rev", "baseline", "created",
    "configured", "overrides", "headline": {folder: {stem: {key: value}}}, "not_rerun":
    [folders of the stages the experiment did not run, left out of its headline], "stages": [the stages
    it ran] (None for the default run, or where dvc.lock cannot be read), "stage_times": {stage:
    {"seconds", "workers", ...}} (of every stage for the default run), "learning":
    {seed-alpha: {"first", "first_stops", "final", "stops", "episodes"}}, "statistics":
    {object: {method: {...}}}}``.
    """
    experiments: dict[str, Any] = {}
    missing: dict[str, str] = {}
    baselines = [r for r in rows if r.kind == "baseline" and headline_of(r.metrics, headline_dir)]
    workspace = [r for r in rows if r.kind == "workspace" and headline_of(r.metrics, headline_dir)]
    default = baselines[0] if baselines else (workspace[0] if workspace else None)
    if default is None:
        missing["default"] = "no baseline commit or workspace with headline metrics"
    else:
        experiments["default"] = _record(
            default, {}, None, headline_dir, read, metrics_dir, curves_dir, timings_dir
        )
    for name, (group, overrides) in cfg.experiments().items():
        candidates = [r for r in rows if r.kind == "experiment" and r.name == name]
        best = _newest(candidates)
        if best is None:
            states = sorted({r.state for r in candidates})
            missing[name] = f"experiment {', '.join(states)}" if states else "not run"
            continue
        experiments[name] = _record(
            best, overrides, group, headline_dir, read, metrics_dir, curves_dir, timings_dir
        )
    groups = {g: list(getattr(cfg, g)) for g in GROUPS}
    return {"groups": groups, "experiments": experiments, "missing": missing}


def mismatches(collected: Mapping[str, Any]) -> list[str]:
    """One line per experiment whose params differ from what params.yaml configures for it, or
    that derives from another commit than the default run."""
    lines = []
    default = collected["experiments"].get("default", {}).get("rev")
    for name, record in collected["experiments"].items():
        if default is not None and name != "default" and record["baseline"] != default:
            lines.append(f"{name}: derives from {record['baseline'][:7]}, the default run is {default[:7]}")
        for key, wanted in record.get("configured", {}).items():
            got = record["overrides"].get(key)
            if got != wanted:
                lines.append(f"{name}: {key} is {got!r} in the experiment, {wanted!r} in params.yaml")
    return lines


def params_differ_from_head(params: Path) -> bool:
    """Whether the params file is committed and changed since (``git status``; False outside git)."""
    try:
        proc = subprocess.run(
            ["git", "status", "--porcelain", "--", params.name],
            cwd=params.resolve().parent,
            capture_output=True,
            text=True,
            check=False,
        )
    except FileNotFoundError:
        return False
    status = proc.stdout.strip()
    return proc.returncode == 0 and bool(status) and not status.startswith("??")


def git_reader(root: Path) -> ReadFile:
    """:data:`ReadFile` through ``git show <rev>:<path>`` (read-only); the workspace from disk."""

    def read(rev: str, path: str) -> str | None:
        if rev == "workspace":
            p = root / path
            return p.read_text(encoding="utf-8") if p.is_file() else None
        try:
            proc = subprocess.run(
                ["git", "show", f"{rev}:{path}"], cwd=root, capture_output=True, text=True, check=False
            )
        except FileNotFoundError:
            return None
        return proc.stdout if proc.returncode == 0 else None

    return read
