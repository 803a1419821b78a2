"""The report stage's loading and rendering: every input file read and checked, the shapes
rendered, the report written (:mod:`pipeline.stages.report` is its command).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import pandas as pd

from pipeline.algorithms.evaluation_config import EvaluateConfig, GeneralizeConfig
from pipeline.algorithms.mbrl_config import MBRLConfig
from pipeline.config import from_mapping, read_params
from pipeline.console import console
from pipeline.errors import InputError
from pipeline.io.atomic import atomic_path, write_text_atomic
from pipeline.io.clouds import read_cloud
from pipeline.io.metadata import read_meta
from pipeline.report.build import (
    Report,
    ReportInputs,
    render_html,
    render_markdown,
)
from pipeline.report.directreg_scores import variants_of
from pipeline.report.environment import VERSION_PACKAGES, environment
from pipeline.report.figures import order_methods
from pipeline.report.readers import (
    FIRST_ACTION_COLUMNS,
    METRIC_KEYS,
    RUN_COLUMNS,
    read_curves,
    read_first_actions,
    read_json_object,
    read_learning,
    read_lock_stages,
    read_metrics,
    read_robot_learning,
    read_robot_metrics,
    read_runs,
    read_timings,
)
from pipeline.report.robot import LEARNING_COLUMNS, RobotInputs, robot_settings
from pipeline.report.sac_runs import read_sac_curve, read_sac_snapshots
from pipeline.run_names import run_tag
from pipeline.types import Cloud
from pipeline.viz.render import render_views

T = TypeVar("T")

PIPELINE_STAGES = ("prepare", "collect", "mbrl", "evaluate", "generalize", "report")
"""The stages of ``dvc.yaml``, listed when there is no ``dvc.lock``."""


def timings_by_stage(timings: dict[str, float], files: dict[str, str | None]) -> dict[str, float]:
    """``reports/timings/`` (file stem -> seconds) keyed by the ``dvc.lock`` stage that wrote each
    file (``collect-seed0`` -> ``collect@0``, :func:`read_lock_stages`); a file no stage names
    keeps its stem."""
    named = {stem: stage for stage, stem in files.items() if stem is not None}
    return {named.get(stem, stem): seconds for stem, seconds in timings.items()}


__all__ = [
    "FIRST_ACTION_COLUMNS", "METRIC_KEYS", "RUN_COLUMNS", "VERSION_PACKAGES", "attach_robot",
    "environment", "load_inputs", "load_robot", "read_curves", "read_first_actions", "read_learning",
    "read_lock_stages", "read_metrics", "read_runs", "read_timings", "render_shapes", "timings_by_stage",
    "write_report",
]  # fmt: skip
"""Readers and the environment live in :mod:`pipeline.report`; their names stay importable here."""

# --- loading --------------------------------------------------------------------------------


class _Loader:
    """Reads inputs, keeping the list of what was read and what was missing."""

    def __init__(self) -> None:
        self.seen: list[tuple[str, str, str]] = []
        self.missing: dict[str, list[str]] = {}

    def required(self, path: Path, reader: Callable[[Path], T], hint: str) -> T:
        if not path.is_file():
            raise InputError(f"required input not found ({hint})", path)
        value = reader(path)
        self.seen.append((str(path), "required", "read"))
        return value

    def optional(self, path: Path, reader: Callable[[Path], T], section: str, hint: str) -> T | None:
        if not (path.is_file() or (path.is_dir() and any(path.glob("*.json")))):
            self.seen.append((str(path), "optional", "not found"))
            if hint:
                self.note(section, f"{path} not found ({hint}).")
            return None
        value = reader(path)
        self.seen.append((str(path), "optional", "read"))
        return value

    def note(self, section: str, line: str) -> None:
        self.missing.setdefault(section, []).append(line)


BASELINES_PREFIX = "baselines-"
"""``grind baselines`` writes ``metrics/baselines-<obj>.json`` (and curves, runs, shapes) beside
the evaluation's; the report reads them as more methods of the object."""


def _attach_baselines(
    ld: _Loader,
    reports_dir: Path,
    obj: str,
    metrics: dict[str, dict[str, Any]],
    curves: dict[str, pd.DataFrame],
    runs: dict[str, pd.DataFrame],
) -> None:
    """Merge the learned baselines' outputs of ``obj``, where they exist, into its metrics, curves
    and runs. Their reference line must be the evaluation's (they were measured against it)."""
    name = f"{BASELINES_PREFIX}{obj}"
    extra = ld.optional(reports_dir / "metrics" / f"{name}.json", read_metrics, "baselines", "")
    if extra is None:
        ld.note(
            "baselines", f"object {obj}: no learned baselines ({reports_dir}/metrics/{name}.json not found)."
        )
        return
    path = reports_dir / "metrics" / f"{name}.json"
    if abs(float(extra["reference_line"]) - float(metrics[obj]["reference_line"])) > 1e-9:
        raise InputError(
            f"its reference line is not {obj}.json's: re-run `grind baselines --object {obj}`", path
        )
    for method, value in extra.items():
        if isinstance(value, dict):
            metrics[obj][method] = value
    extra_curves = ld.optional(reports_dir / "curves" / f"{name}.csv", read_curves, "baselines", "")
    if extra_curves is not None and obj in curves:
        base = curves[obj]
        merged = base.drop(columns=["reference_line"]).merge(
            extra_curves.drop(columns=["reference_line"]), on="step", how="left"
        )
        merged["reference_line"] = base["reference_line"].to_numpy()
        curves[obj] = merged
    extra_runs = ld.optional(reports_dir / "runs" / f"{name}.parquet", read_runs, "baselines", "")
    if extra_runs is not None and obj in runs:
        runs[obj] = pd.concat([runs[obj], extra_runs], ignore_index=True)


def _objects_and_methods(
    params: Path, raw: dict[str, Any]
) -> tuple[EvaluateConfig, GeneralizeConfig, MBRLConfig]:
    ev = from_mapping(EvaluateConfig, raw.get("evaluate"), "evaluate", params)
    gen = from_mapping(GeneralizeConfig, raw.get("generalize"), "generalize", params)
    mb = from_mapping(MBRLConfig, raw.get("mbrl"), "mbrl", params)
    return ev, gen, mb


def load_inputs(
    params: Path, reports_dir: Path, clouds_dir: Path, lock: Path
) -> tuple[ReportInputs, dict[str, dict[str, tuple[Cloud, Cloud | None, float | None]]]]:
    """Read every input; returns the report inputs and the clouds to render.

    The second value maps object -> method -> ``(final cloud, target or None, base_top_mm)``.
    """
    raw = read_params(params)
    ev, gen, mb = _objects_and_methods(params, raw)
    objects = tuple(dict.fromkeys([ev.object, *gen.objects]))
    methods = {ev.object: ev.methods, **{o: gen.methods for o in gen.objects if o != ev.object}}
    ld = _Loader()
    ld.seen.append((str(params), "required", "read"))

    rows = []
    for alpha in mb.alphas:
        for seed in mb.seeds:
            path = reports_dir / "mbrl" / f"{run_tag(seed, alpha)}.json"
            for r in ld.required(path, read_learning, "run `grind mbrl` for this seed and alpha"):
                rows.append({"alpha": float(alpha), "seed": int(seed), **r})
    learning = pd.DataFrame(rows)

    metrics: dict[str, dict[str, Any]] = {}
    curves: dict[str, pd.DataFrame] = {}
    runs: dict[str, pd.DataFrame] = {}
    for obj in objects:
        names = (f"metrics/{obj}.json", f"curves/{obj}.csv", f"runs/{obj}.parquet")
        readers: tuple[Callable[[Path], Any], ...] = (read_metrics, read_curves, read_runs)
        stores: tuple[dict[str, Any], ...] = (metrics, curves, runs)
        for name, reader, store in zip(names, readers, stores, strict=True):
            path = reports_dir / name
            if obj == ev.object:
                store[obj] = ld.required(path, reader, "run `grind evaluate`")
            else:
                value = ld.optional(
                    path, reader, "task-performance", f"`grind generalize` has not run for {obj}"
                )
                if value is not None:
                    store[obj] = value
    for obj in objects:
        if obj in metrics:
            _attach_baselines(ld, reports_dir, obj, metrics, curves, runs)
    for obj in objects:
        if obj not in metrics:
            for section in ("steps-to-reference", "t1"):
                ld.note(section, f"object {obj}: {reports_dir / 'metrics' / f'{obj}.json'} not found.")

    first_actions: dict[str, pd.DataFrame] = {}
    for obj in objects:
        hint = "written by `grind evaluate`" if obj == ev.object else ""
        frame = ld.optional(
            reports_dir / "first_actions" / f"{obj}.csv", read_first_actions, "first-actions", hint
        )
        if frame is not None:
            first_actions[obj] = frame

    to_render: dict[str, dict[str, tuple[Cloud, Cloud | None, float | None]]] = {}
    for obj in objects:
        found: dict[str, Cloud] = {}
        absent = []
        wanted = order_methods(
            [*methods[obj], *(k for k, v in metrics.get(obj, {}).items() if isinstance(v, dict))]
        )
        for method in wanted:
            path = reports_dir / "shapes" / obj / f"{method}.ply"
            if not path.is_file():
                path = reports_dir / "shapes" / f"{BASELINES_PREFIX}{obj}" / f"{method}.ply"
            cloud = ld.optional(path, read_cloud, "renders", "")
            if cloud is None:
                absent.append(method)
            else:
                found[method] = cloud
        if absent:
            ld.note(
                "renders",
                f"object {obj}: no final shape for {', '.join(absent)} "
                f"({reports_dir / 'shapes' / obj}/<method>.ply not found).",
            )
        if not found:
            continue
        target = ld.optional(
            clouds_dir / obj / "target.ply", read_cloud, "renders", "renders drawn without it"
        )
        meta = ld.optional(clouds_dir / obj / "meta.json", read_meta, "renders", "")
        base = meta.get("base_top_mm") if meta else None
        base_top = float(base) if isinstance(base, (int, float)) else None
        to_render[obj] = {m: (c, target, base_top) for m, c in found.items()}

    planners = ld.optional(reports_dir / "metrics" / "planners.json", read_json_object, "planners", "")
    experiments = ld.optional(reports_dir / "experiments.json", read_json_object, "robustness", "")
    sac_sweep = ld.optional(reports_dir / "sac" / "sweep.json", read_json_object, "baselines", "")
    sac_curve = ld.optional(reports_dir / "sac" / "learning_curve.csv", read_sac_curve, "baselines", "")
    sac_snapshots = ld.optional(reports_dir / "sac" / "snapshots.csv", read_sac_snapshots, "baselines", "")
    scores = {v: ld.optional(reports_dir / "directreg" / f"{v}.json", read_json_object, "baselines", "")
              for v in variants_of(raw)}  # fmt: skip
    timings = ld.optional(reports_dir / "timings", read_timings, "timings", "stage times not recorded")
    files = ld.optional(lock, read_lock_stages, "timings", "")
    stages = list(files) if files else []
    if timings and files:
        timings = timings_by_stage(timings, files)
    inputs = ReportInputs(
        training_object=ev.object,
        objects=objects,
        alpha=ev.alpha,
        learning=learning,
        metrics=metrics,
        curves=curves,
        runs=runs,
        first_actions=first_actions,
        params=raw,
        environment=environment(params.resolve().parent),
        timings=timings,
        stages=tuple(stages) if stages else PIPELINE_STAGES,
        steps=mb.steps,
        inputs=ld.seen,
        missing=ld.missing,
        planners=planners,
        experiments=experiments,
        sac_sweep=sac_sweep,
        sac_curve=sac_curve,
        sac_snapshots=sac_snapshots,
        directreg={v: doc for v, doc in scores.items() if doc is not None},
    )
    return inputs, to_render


def _absent(paths: list[Path]) -> str:
    return ", ".join(str(p) for p in paths)


def load_robot(
    params: dict[str, Any], reports_dir: Path, clouds_dir: Path
) -> tuple[RobotInputs, dict[str, dict[str, tuple[Cloud, Cloud | None, float | None]]], _Loader]:
    """Read what exists of the robot stages' outputs (every one optional).

    Returns the robot inputs, the clouds to render (object -> method -> ``(final scan, target
    as the sensor sees it, base_top_mm)``) and the loader, whose ``missing["robot"]`` lists
    what was not there, grouped by object and input set.
    """
    cfg = robot_settings(params)
    ld = _Loader()
    rob = RobotInputs(settings=cfg, looked_in=str(reports_dir))
    specs: tuple[tuple[str, str, Callable[[Path], Any], dict[str, Any]], ...] = (
        ("metrics", "json", read_robot_metrics, rob.metrics),
        ("curves", "csv", read_curves, rob.curves),
        ("runs", "parquet", read_runs, rob.runs),
    )
    for obj in cfg.objects:
        absent = []
        for sub, ext, reader, store in specs:
            path = reports_dir / sub / f"robot-{obj}.{ext}"
            value = ld.optional(path, reader, "robot", "")
            if value is None:
                absent.append(path)
            else:
                store[obj] = value
        if absent:
            ld.note("robot", f"object {obj}: {_absent(absent)} not found (`grind robot-evaluate`).")
    rows = []
    for name in cfg.inputs:
        absent = []
        for seed in cfg.seeds:
            path = reports_dir / "robot" / "mbrl" / f"{name}-seed{seed}.json"
            curve = ld.optional(path, read_robot_learning, "robot", "")
            if curve is None:
                absent.append(path)
            rows += [{"inputs": name, "seed": seed, **r} for r in curve or []]
        if absent:
            ld.note("robot", f"robot MBRL, inputs {name}: {_absent(absent)} not found (`grind robot-mbrl`).")
    if rows:
        rob.learning = pd.DataFrame(rows, columns=list(LEARNING_COLUMNS))
    to_render: dict[str, dict[str, tuple[Cloud, Cloud | None, float | None]]] = {}
    for obj in cfg.objects:
        folder = reports_dir / "shapes" / f"robot-{obj}"
        found: dict[str, Cloud] = {}
        methods = order_methods(
            [*cfg.methods, *(k for k, v in rob.metrics.get(obj, {}).items() if isinstance(v, dict))]
        )
        for method in methods:
            cloud = ld.optional(folder / f"{method}.ply", read_cloud, "robot", "")
            if cloud is not None:
                found[method] = cloud
        if len(found) < len(methods):
            lacking = ", ".join(m for m in methods if m not in found)
            ld.note("robot", f"object {obj}: no final shape for {lacking} ({folder}/<method>.ply not found).")
        if not found:
            continue
        target = ld.optional(folder / "target.ply", read_cloud, "robot", "renders drawn without it")
        meta = ld.optional(clouds_dir / obj / "meta.json", read_meta, "robot", "")
        base = meta.get("base_top_mm") if meta else None
        base_top = float(base) if isinstance(base, (int, float)) else None
        to_render[obj] = {m: (c, target, base_top) for m, c in found.items()}
    rob.found = sum(1 for _, _, status in ld.seen if status == "read")
    return rob, to_render, ld


def attach_robot(
    inputs: ReportInputs, reports_dir: Path, clouds_dir: Path
) -> dict[str, dict[str, tuple[Cloud, Cloud | None, float | None]]]:
    """Load the robot outputs into ``inputs.robot``; returns the robot clouds to render.

    The files looked for join the Inputs table, and what is missing the robot section, only
    when some robot output exists (none: the section says the robot stages have not run).
    """
    rob, to_render, ld = load_robot(inputs.params, reports_dir, clouds_dir)
    inputs.robot = rob
    if rob.found:
        inputs.inputs.extend(ld.seen)
        for section, lines in ld.missing.items():
            inputs.missing.setdefault(section, []).extend(lines)
    return to_render


def render_shapes(
    to_render: dict[str, dict[str, tuple[Cloud, Cloud | None, float | None]]],
    label: str = "Object",
) -> tuple[dict[str, dict[str, bytes]], list[str], list[str]]:
    """PNG bytes of every final shape (top and isometric views), which backend drew them, and failures.

    Each picture's title is ``<label> <object>: <method>``.
    """
    out: dict[str, dict[str, bytes]] = {}
    failed: list[str] = []
    backends: set[str] = set()
    with tempfile.TemporaryDirectory(prefix="grind-report-") as tmp:
        for obj, by_method in to_render.items():
            for method, (cloud, target, base_top) in by_method.items():
                console.print(f"report: rendering {label.lower()} {obj} / {method}")
                path = Path(tmp) / f"{obj}-{method}.png"
                try:
                    title = f"{label} {obj}: {method}"
                    backends.add(str(render_views(cloud, target, base_top, title, path)))
                    out.setdefault(obj, {})[method] = path.read_bytes()
                except (RuntimeError, OSError, ValueError) as exc:
                    failed.append(f"object {obj}, {method}: render failed ({type(exc).__name__}: {exc}).")
    used = [f"Drawn by the {', '.join(sorted(backends))} renderer (pipeline.viz.render)."] if backends else []
    return out, used, failed


def write_report(report: Report, out: Path, markdown: Path, figures_dir: Path) -> None:
    """PNGs, then the Markdown, then the HTML; each file atomically."""
    links = {}
    for fig in report.figures:
        path = figures_dir / f"{fig.name}.png"
        with atomic_path(path) as tmp:
            tmp.write_bytes(fig.png)
        links[fig.name] = Path(os.path.relpath(path, markdown.parent)).as_posix()
    write_text_atomic(markdown, render_markdown(report, links))
    write_text_atomic(out, render_html(report))
