"""``grind report``: one self-contained HTML page of the run's results, and its Markdown twin.

Reads (``R`` = ``--reports-dir``, ``D`` = ``--clouds-dir``; objects from ``evaluate.object``
and ``generalize.objects``, seeds and alphas from ``mbrl``):

required
    ``--params``; ``R/metrics/<training>.json``, ``R/curves/<training>.csv``,
    ``R/runs/<training>.parquet`` (``grind evaluate``); ``R/mbrl/seed<S>-alpha<A>.json`` for
    every seed and alpha (``grind mbrl``).
optional (reported as missing on the page)
    ``R/metrics|curves|runs/<obj>`` of the other objects (``grind generalize``);
    ``R/shapes/<obj>/<method>.ply``, each method's final cloud (its first run) for the renders,
    with ``D/<obj>/target.ply`` and ``base_top_mm`` of ``D/<obj>/meta.json``;
    ``R/first_actions/<obj>.csv`` (columns ``method, roll, pitch, z``: one row per planning of
    the first step from the initial shape); ``R/timings/*.json`` (one ``{stage, seconds}`` per stage run);
    ``--lock`` (``dvc.lock``, for the list of stages).

A missing required input, or any input that is there but unreadable, is one line naming the
file (exit status 2) and nothing is written. Writes the PNGs to ``--figures-dir``, then the
Markdown, then the HTML, each atomically.
"""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import pandas as pd
import typer
import yaml

from pipeline.config import from_mapping, read_params
from pipeline.errors import InputError
from pipeline.io.atomic import atomic_path, write_text_atomic
from pipeline.io.clouds import read_cloud
from pipeline.io.metadata import read_meta
from pipeline.report.build import (
    Environment,
    Report,
    ReportInputs,
    build_report,
    render_html,
    render_markdown,
)
from pipeline.report.figures import order_methods
from pipeline.stages.common import console, fail_cleanly
from pipeline.stages.evaluate import EvaluateConfig
from pipeline.stages.generalize import GeneralizeConfig
from pipeline.stages.mbrl import MBRLConfig
from pipeline.stages.shared import run_tag
from pipeline.types import Cloud
from pipeline.viz.render import render_views

T = TypeVar("T")

PIPELINE_STAGES = ("prepare", "collect", "mbrl", "evaluate", "generalize", "report")
"""The stages of ``dvc.yaml``, listed when there is no ``dvc.lock``."""

VERSION_PACKAGES = (
    "csa-mbrl-grinding", "numpy", "scipy", "torch", "numba", "scikit-learn", "open3d-cpu", "trimesh",
    "mlflow", "dvc", "pandas", "matplotlib",
)  # fmt: skip
"""Packages whose installed versions the report lists."""

METRIC_KEYS = (
    "final_shape_error_mean", "final_shape_error_std", "steps_to_reference_mean", "steps_to_reference_std",
    "reached_reference", "p_value_vs_proposed", "p_value_steps_vs_proposed",
    "t1_prediction_error_rate_pct_mean", "t1_prediction_error_rate_pct_std", "p_value_t1_rate_vs_proposed",
    "t1_deviation_mm_mean", "t1_deviation_mm_std", "p_value_t1_deviation_vs_proposed", "data_steps", "runs",
)  # fmt: skip
"""Keys of every method's entry in ``reports/metrics/<obj>.json`` (values may be null)."""

RUN_COLUMNS = ("method", "run", "t", "shape_error", "protective_stop", "overcut")
FIRST_ACTION_COLUMNS = ("method", "roll", "pitch", "z")


# --- readers: each one names the file in a one-line InputError ------------------------------


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", path) from None
    except OSError as exc:
        raise InputError(f"cannot be read ({exc.strerror})", path) from None


def read_metrics(path: Path) -> dict[str, Any]:
    """``reports/metrics/<obj>.json``: method entries with :data:`METRIC_KEYS`, and ``reference_line``."""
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
    if not isinstance(data.get("reference_line"), (int, float)):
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


def read_curves(path: Path) -> pd.DataFrame:
    """``reports/curves/<obj>.csv``: ``step``, ``<method>``, ``<method>_std``, ``reference_line``."""
    frame = _read_csv(path, ("step", "reference_line"))
    means = [c for c in frame.columns if c not in ("step", "reference_line") and not c.endswith("_std")]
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


def read_lock_stages(path: Path) -> list[str]:
    """The stage names of ``dvc.lock``."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid YAML ({str(exc).splitlines()[0]})", path) from None
    stages = data.get("stages") if isinstance(data, dict) else None
    if not isinstance(stages, dict):
        raise InputError("no 'stages' mapping", path)
    return [str(s) for s in stages]


# --- environment ----------------------------------------------------------------------------


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=20, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def environment(repo: Path) -> Environment:
    """The git commit of ``repo`` (``unknown`` outside a repository), versions, interpreter."""
    commit = _git(["rev-parse", "HEAD"], repo)
    status = _git(["status", "--porcelain", "--untracked-files=no"], repo) if commit else None
    versions = {}
    for name in VERSION_PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return Environment(
        commit=commit or "unknown",
        dirty=None if status is None else bool(status),
        versions=versions,
        python=sys.version.split()[0],
        platform=platform.platform(),
        generated=dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
    )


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
            cloud = ld.optional(reports_dir / "shapes" / obj / f"{method}.ply", read_cloud, "renders", "")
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

    timings = ld.optional(reports_dir / "timings", read_timings, "timings", "stage times not recorded")
    stages = ld.optional(lock, read_lock_stages, "timings", "")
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
    )
    return inputs, to_render


def render_shapes(
    to_render: dict[str, dict[str, tuple[Cloud, Cloud | None, float | None]]],
) -> tuple[dict[str, dict[str, bytes]], list[str], list[str]]:
    """PNG bytes of every final shape (top and isometric views), which backend drew them, and failures."""
    out: dict[str, dict[str, bytes]] = {}
    failed: list[str] = []
    backends: set[str] = set()
    with tempfile.TemporaryDirectory(prefix="grind-report-") as tmp:
        for obj, by_method in to_render.items():
            for method, (cloud, target, base_top) in by_method.items():
                console.print(f"report: rendering {obj} / {method}")
                path = Path(tmp) / f"{obj}-{method}.png"
                try:
                    backends.add(str(render_views(cloud, target, base_top, f"Object {obj}: {method}", path)))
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


@fail_cleanly
def command(
    params: Path = typer.Option(Path("params.yaml"), help="Params file (its folder is the git repository)."),
    reports_dir: Path = typer.Option(
        Path("reports"), help="Folder of the stage outputs (metrics, curves, ...)."
    ),
    clouds_dir: Path = typer.Option(Path("data/clouds"), help="Output folder of `grind prepare` (targets)."),
    lock: Path = typer.Option(Path("dvc.lock"), help="DVC lock file, for the list of stages (optional)."),
    out: Path = typer.Option(Path("reports/report.html"), help="The self-contained HTML report."),
    markdown: Path = typer.Option(Path("reports/report.md"), help="Its Markdown twin."),
    figures_dir: Path = typer.Option(Path("reports/figures"), help="Folder for the PNGs the Markdown links."),
) -> None:
    """Build the report page: learning curves, task performance, tables beside the paper's."""
    inputs, to_render = load_inputs(params, reports_dir, clouds_dir, lock)
    n_missing = sum(1 for _, _, status in inputs.inputs if status != "read")
    console.print(f"report: read {len(inputs.inputs) - n_missing} inputs ({n_missing} optional not found)")
    renders, used, failed = render_shapes(to_render)
    inputs.renders = renders
    inputs.notes["renders"] = used
    inputs.missing.setdefault("renders", []).extend(failed)
    console.print("report: building figures and tables")
    report = build_report(inputs)
    write_report(report, out, markdown, figures_dir)
    console.print(
        f"report: wrote {out} ({len(report.figures)} figures, {len(report.tables)} tables), "
        f"{markdown} and {len(report.figures)} PNGs in {figures_dir}"
    )
