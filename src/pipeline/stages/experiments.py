"""``grind experiments``: queue the documented DVC experiments and collect their headline metrics.

The experiments (params.yaml section ``robustness``, docs/experiments.md) are whole-pipeline runs
of ``dvc exp run`` with a few params changed, in three groups:

``cells``
    alternative simulation cells (a softer robot, a lower force limit, more deviation noise):
    the stop model's regularisation and the MPC's penalties were chosen on the default cell,
    so the robustness table asks which orderings of the methods survive on the others.
``softer``
    a softer robot with a lower force limit, where the first MBRL episodes meet the protective
    stop more often: the first episode's shape error and stops beside the default cell's.
``statistics``
    the default cell with 30 runs per method instead of the paper's 6.

``grind experiments queue`` queues each as ``dvc exp run --queue -n <name> -S key=value ...``
(``dvc queue start -j 1`` runs them); ``grind experiments collect`` reads ``dvc exp show --json``
and writes, for the default run and every finished experiment of a configured name, its params
overrides and headline metrics, and from the experiment's commit its learning curves (first
episode) and its statistics (stds, p-values), to one JSON file that the report reads when it exists.
"""

from __future__ import annotations

import enum
import json
import re
import shlex
import subprocess
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import typer

from pipeline.console import console
from pipeline.errors import InputError
from pipeline.stages.command import fail_cleanly

GROUPS = ("cells", "softer", "statistics")
"""The groups of params.yaml section ``robustness``, in the order they are queued."""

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

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
"""An experiment name DVC accepts as a Git ref component (no spaces, slashes or ``..``)."""

ReadFile = Callable[[str, str], str | None]
"""``read(rev, path)``: the text of a repository file at a revision (``"workspace"``: on disk), or None."""


@dataclass(frozen=True)
class RobustnessConfig:
    """params.yaml section ``robustness``: experiment name -> its params overrides, per group."""

    cells: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Alternative simulation cells: the robustness table and the orderings across cells."""
    softer: dict[str, dict[str, Any]] = field(default_factory=dict)
    """A softer cell with a lower force limit: MBRL's first episode."""
    statistics: dict[str, dict[str, Any]] = field(default_factory=dict)
    """The default cell with more runs per method."""

    def validate(self) -> None:
        """Raise ValueError for a bad name, a name used twice or an override not of ``section.key``."""
        seen: set[str] = set()
        for group in GROUPS:
            for name, overrides in getattr(self, group).items():
                where = f"robustness.{group}.{name}"
                if not _NAME.match(name) or ".." in name or name == "default":
                    raise ValueError(f"{where}: '{name}' is not a usable experiment name")
                if name in seen:
                    raise ValueError(f"{where}: the name '{name}' is used twice")
                seen.add(name)
                if not overrides:
                    raise ValueError(f"{where} changes nothing")
                for key, value in overrides.items():
                    if not re.match(r"^[A-Za-z_][\w-]*(\.[\w-]+)+$", str(key)):
                        raise ValueError(f"{where}: '{key}' is not of the form section.key")
                    if isinstance(value, dict) or value is None:
                        raise ValueError(f"{where}.{key} must be a number, string, bool or list")

    def experiments(self) -> dict[str, tuple[str, dict[str, Any]]]:
        """Name -> (group, overrides), every group in :data:`GROUPS` order."""
        return {name: (g, dict(o)) for g in GROUPS for name, o in getattr(self, g).items()}


def load_config(params: Path) -> RobustnessConfig:
    """The ``robustness`` section, each override's section checked against the params file."""
    from pipeline.config import from_mapping, read_params

    data = read_params(params)
    cfg = from_mapping(RobustnessConfig, data.get("robustness"), "robustness", params)
    for name, (group, overrides) in cfg.experiments().items():
        for key in overrides:
            section = str(key).split(".", 1)[0]
            if not isinstance(data.get(section), dict):
                raise InputError(f"robustness.{group}.{name}: no section '{section}' to set {key} in", params)
    return cfg


# --- queue ----------------------------------------------------------------------------------


def _find(params: Mapping[str, Any], key: str) -> tuple[bool, Any]:
    """``(True, value)`` of the dotted ``key`` in nested ``params``; ``(False, None)`` if absent."""
    node: Any = params
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return False, None
        node = node[part]
    return True, node


def format_value(value: Any) -> str:
    """A params value as ``dvc exp run -S`` parses it (YAML): JSON for numbers, bools and lists."""
    if isinstance(value, str):
        return value if re.match(r"^[\w./+-]+$", value) else json.dumps(value)
    return json.dumps(value)


def set_param(key: str, value: Any, params: Mapping[str, Any]) -> str:
    """``key=value`` for ``dvc exp run -S``; ``+key=value`` where params.yaml lacks the key (DVC's
    Hydra overrides refuse to set a key that is not there without the ``+``)."""
    return f"{'' if _find(params, key)[0] else '+'}{key}={format_value(value)}"


def queue_commands(
    cfg: RobustnessConfig, params: Mapping[str, Any], names: Sequence[str] | None = None
) -> list[list[str]]:
    """One ``dvc exp run --queue -n <name> -S key=value ...`` argument list per experiment
    (``names``: those, in that order; default: all), against the params file's contents ``params``."""
    known = cfg.experiments()
    chosen = list(known) if not names else list(names)
    unknown = [n for n in chosen if n not in known]
    if unknown:
        raise InputError(f"no experiment '{unknown[0]}' in robustness (known: {', '.join(known)})")
    commands = []
    for name in chosen:
        settings = [a for k, v in known[name][1].items() for a in ("-S", set_param(k, v, params))]
        commands.append(["dvc", "exp", "run", "--queue", "-n", name, *settings])
    return commands


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else "no output"


def run_dvc(args: Sequence[str], cwd: Path | None = None) -> str:
    """Run one dvc command and return its stdout; a missing dvc or a failure is an InputError."""
    try:
        proc = subprocess.run(list(args), cwd=cwd, capture_output=True, text=True, check=False)
    except FileNotFoundError:
        raise InputError(f"'{args[0]}' not found on PATH (activate the .venv, or install dvc)") from None
    if proc.returncode != 0:
        raise InputError(f"`{shlex.join(args)}` failed: {_last_line(proc.stderr or proc.stdout)}")
    return proc.stdout


# --- collect: parsing `dvc exp show --json` -------------------------------------------------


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


# --- collect: what the report needs ---------------------------------------------------------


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
) -> dict[str, Any]:
    headline = headline_of(row.metrics, headline_dir)
    return {
        "group": group,
        "rev": row.rev,
        "baseline": row.baseline,
        "created": row.created,
        "configured": dict(overrides),
        "overrides": {k: _find(row.params, k)[1] for k in overrides},
        "headline": headline,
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
) -> dict[str, Any]:
    """The contents of ``reports/experiments.json``.

    ``default`` is the newest baseline commit with headline metrics (the committed default
    run), else the workspace; each configured name takes its newest successful experiment.
    Returns ``{"groups": {group: [names]}, "experiments": {"default" | name: record},
    "missing": {name: why}}``, a record being ``{"group", "rev", "baseline", "created",
    "configured", "overrides", "headline": {folder: {stem: {key: value}}}, "learning":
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
        experiments["default"] = _record(default, {}, None, headline_dir, read, metrics_dir, curves_dir)
    for name, (group, overrides) in cfg.experiments().items():
        candidates = [r for r in rows if r.kind == "experiment" and r.name == name]
        best = _newest(candidates)
        if best is None:
            states = sorted({r.state for r in candidates})
            missing[name] = f"experiment {', '.join(states)}" if states else "not run"
            continue
        experiments[name] = _record(best, overrides, group, headline_dir, read, metrics_dir, curves_dir)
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


# --- the command ----------------------------------------------------------------------------


class Action(enum.StrEnum):
    """What ``grind experiments`` does."""

    queue = "queue"
    collect = "collect"


@fail_cleanly
def command(
    action: Action = typer.Argument(..., help="queue: queue the experiments; collect: gather their metrics."),
    params: Path = typer.Option(Path("params.yaml"), help="Params file with the section `robustness`."),
    names: str = typer.Option("", help="queue: comma-separated experiment names (default: all of them)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="queue: print the dvc commands, run nothing."),
    out: Path = typer.Option(Path("reports/experiments.json"), help="collect: the JSON the report reads."),
    from_json: Path | None = typer.Option(
        None, help="collect: read this saved `dvc exp show --json` output instead of running dvc."
    ),
    all_commits: bool = typer.Option(
        False, "--all-commits", help="collect: also experiments of older commits (`dvc exp show -A`)."
    ),
    headline_dir: str = typer.Option("reports/headline", help="collect: the headline metrics folder."),
    metrics_dir: str = typer.Option("reports/metrics", help="collect: the full metrics folder."),
    curves_dir: str = typer.Option("reports/mbrl", help="collect: the MBRL learning-curve folder."),
) -> None:
    """Queue the robustness experiments (`dvc exp run --queue`), or collect their headline metrics."""
    cfg = load_config(params)
    root = params.resolve().parent
    if action is Action.queue:
        chosen = [n.strip() for n in names.split(",") if n.strip()]
        from pipeline.config import read_params

        if params_differ_from_head(params):
            console.print(
                f"experiments: warning: {params} differs from the last commit; a queued experiment "
                "runs the workspace's params and code with its own settings on top"
            )
        for cmd in queue_commands(cfg, read_params(params), chosen):
            print(shlex.join(cmd), flush=True)
            if not dry_run:
                console.print(f"  {_last_line(run_dvc(cmd, cwd=root))}")
        if not dry_run:
            console.print("experiments: queued; run them with `dvc queue start -j 1`")
        return
    from pipeline.io.atomic import write_json_atomic

    if from_json is not None:
        if not from_json.is_file():
            raise InputError("file not found", from_json)
        text = from_json.read_text(encoding="utf-8")
        read: ReadFile | None = None
    else:
        text = run_dvc(["dvc", "exp", "show", "--json", *(["--all-commits"] if all_commits else [])], root)
        read = git_reader(root)
    collected = collect_experiments(parse_exp_show(text), cfg, headline_dir, read, metrics_dir, curves_dir)
    for line in mismatches(collected):
        console.print(f"experiments: warning: {line}")
    write_json_atomic(out, collected)
    found = [n for n in collected["experiments"] if n != "default"]
    console.print(
        f"experiments: wrote {out}: default and {len(found)} experiments"
        + (f" ({', '.join(found)})" if found else "")
        + (f"; not there: {', '.join(collected['missing'])}" if collected["missing"] else "")
    )
