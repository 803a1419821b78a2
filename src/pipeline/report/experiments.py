"""The documented experiments in the report: robustness to the cell, the softer cell's first
MBRL episode and the 30-run statistics, from ``reports/experiments.json``.

That file is written by ``grind experiments collect`` (:mod:`pipeline.stages.experiments`, whose
:func:`~pipeline.stages.experiments.collect_experiments` documents its shape): ``{"groups":
{group: [names]}, "experiments": {"default" | name: record}, "missing": {name: why}}``. Every
function here is pure, takes that dict, and returns a DataFrame of formatted strings (as
:mod:`pipeline.report.tables` does) or sentences; an experiment that has not run is left out.
"""

from __future__ import annotations

import json
import re
import statistics
from collections.abc import Mapping, Sequence
from itertools import combinations
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline.errors import InputError
from pipeline.report.figures import order_methods
from pipeline.report.tables import DASH, _num, fmt, fmt_p, fmt_pm

Experiments = Mapping[str, Any]
"""The contents of ``reports/experiments.json``."""

DEFAULT = "default"
"""The name of the default run (the committed baseline) in ``experiments``."""


def load_experiments(path: str | Path) -> dict[str, Any] | None:
    """``reports/experiments.json``, or None when it does not exist; unreadable: InputError."""
    p = Path(path)
    if not p.is_file():
        return None
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc.msg} at line {exc.lineno})", p) from None
    if not isinstance(data, dict) or not isinstance(data.get("experiments"), dict):
        raise InputError("no 'experiments' mapping (write it with `grind experiments collect`)", p)
    return data


def present(data: Experiments, group: str) -> list[str]:
    """The experiments of ``group`` that have run, in params.yaml order."""
    runs = data.get("experiments", {})
    return [name for name in data.get("groups", {}).get(group, []) if name in runs]


def _headline(data: Experiments, name: str) -> Mapping[str, Any]:
    record = data.get("experiments", {}).get(name)
    return record.get("headline", {}) if isinstance(record, Mapping) else {}


def _sim_objects(data: Experiments) -> list[str]:
    """The simulated objects of the default run (headline folders other than mbrl and robot-*)."""
    return [f for f in _headline(data, DEFAULT) if not f.startswith(("mbrl", "robot-"))]


def _measured(data: Experiments, cells: Sequence[str]) -> list[str]:
    """The default run's simulated objects that at least one of ``cells`` measured."""
    return [obj for obj in _sim_objects(data) if any(_headline(data, n).get(obj) for n in cells)]


def unmeasured(data: Experiments, groups: Sequence[str] = ("cells",)) -> list[str]:
    """The default run's simulated objects (headline folders) that no experiment of ``groups``
    measured: their stages were not among those the experiments ran (``robustness.stages``)."""
    cells = [n for g in groups for n in present(data, g)]
    return [obj for obj in _sim_objects(data) if cells and obj not in _measured(data, cells)]


def _value(data: Experiments, name: str, obj: str, method: str, key: str = "final") -> float | None:
    entry = _headline(data, name).get(obj, {}).get(method)
    return _num(entry.get(key)) if isinstance(entry, Mapping) else None


def _stat(data: Experiments, name: str, obj: str, method: str, key: str) -> Any:
    record = data.get("experiments", {}).get(name, {})
    entry = record.get("statistics", {}).get(obj, {}).get(method)
    return entry.get(key) if isinstance(entry, Mapping) else None


def _methods(data: Experiments, names: Sequence[str], obj: str) -> list[str]:
    return order_methods(m for n in names for m in _headline(data, n).get(obj, {}))


def _changes(record: Mapping[str, Any]) -> str:
    overrides = record.get("overrides") or record.get("configured") or {}
    return ", ".join(f"{k} = {v}" for k, v in overrides.items()) or "params.yaml as committed"


def _stage_minutes(record: Mapping[str, Any]) -> str:
    times = record.get("stage_times") or {}
    seconds = [_num(t.get("seconds")) for t in times.values() if isinstance(t, Mapping)]
    total = sum(s for s in seconds if s is not None)
    return fmt(total / 60.0) if times else DASH


def _workers(record: Mapping[str, Any]) -> str:
    times = record.get("stage_times") or {}
    counts = sorted(
        {str(t.get("workers")) for t in times.values() if isinstance(t, Mapping) and "workers" in t}
    )
    return ", ".join(counts) or DASH


def _stages_run(record: Mapping[str, Any]) -> str:
    stages = record.get("stages")
    if stages is None:
        return "every stage" if record.get("group") is None else DASH
    counts: dict[str, int] = {}
    for stage in stages:  # a foreach or matrix stage once, with its count: `collect x3`
        counts[stage.split("@", 1)[0]] = counts.get(stage.split("@", 1)[0], 0) + 1
    names = [name if n == 1 else f"{name} x{n}" for name, n in counts.items()]
    return ", ".join(names) or "none (all restored from the cache)"


def experiments_table(data: Experiments) -> pd.DataFrame:
    """One row per experiment: its group, what it changes, its state (collected, or why not:
    queued, failed, not run), its commit, when it ran, the stages it ran, their stage times
    added up (minutes) and the worker processes they ran on."""
    group_of = {n: g for g, names in data.get("groups", {}).items() for n in names}
    rows = []
    for name, record in data.get("experiments", {}).items():
        rows.append(
            {
                "experiment": name,
                "group": record.get("group") or DASH,
                "changes": _changes(record),
                "state": "collected",
                "commit": str(record.get("rev") or DASH)[:7],
                "created": str(record.get("created") or DASH)[:16],
                "stages run": _stages_run(record),
                "stage time [min]": _stage_minutes(record),
                "workers": _workers(record),
            }
        )
    for name, why in data.get("missing", {}).items():
        rows.append(
            {
                "experiment": name,
                "group": group_of.get(name, DASH),
                "changes": DASH,
                "state": str(why),
                "commit": DASH,
                "created": DASH,
                "stages run": DASH,
                "stage time [min]": DASH,
                "workers": DASH,
            }
        )
    return pd.DataFrame(rows)


def robustness_table(
    data: Experiments, groups: Sequence[str] = ("cells",), key: str = "final"
) -> pd.DataFrame:
    """Final shape error (headline ``key``, mm²) per simulated object and method (rows), on the
    default cell and each alternative cell that has run (columns). Empty when none has run."""
    cells = [n for g in groups for n in present(data, g)]
    if not cells or DEFAULT not in data.get("experiments", {}):
        return pd.DataFrame()
    rows = []
    for obj in _measured(data, cells):
        for method in _methods(data, [DEFAULT, *cells], obj):
            row = {"object": obj, "method": method}
            row.update({name: fmt(_value(data, name, obj, method, key)) for name in [DEFAULT, *cells]})
            rows.append(row)
    return pd.DataFrame(rows)


def _listing(names: Sequence[str]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def _p_against(data: Experiments, name: str, obj: str, a: str, b: str) -> Any:
    """The paired p-value of the pair on ``name``'s cell, where one of them is Proposed."""
    other = b if a == "Proposed" else a if b == "Proposed" else None
    return None if other is None else _stat(data, name, obj, other, "p_value_vs_proposed")


def _interval(data: Experiments, name: str, obj: str, method: str) -> tuple[float, float] | None:
    """The 95 % interval of the mean final shape error: the headline's ``final_ci95_lo/hi``, else
    the statistics' ``final_shape_error_ci95``; None where neither is there."""
    lo, hi = (
        _value(data, name, obj, method, "final_ci95_lo"),
        _value(data, name, obj, method, "final_ci95_hi"),
    )
    if lo is None or hi is None:
        ci = _stat(data, name, obj, method, "final_shape_error_ci95")
        lo, hi = (_num(ci[0]), _num(ci[1])) if isinstance(ci, Sequence) and len(ci) == 2 else (None, None)
    return None if lo is None or hi is None else (lo, hi)


def _spread(data: Experiments, name: str, obj: str, a: str, b: str) -> str:
    """``, p = 0.31`` (paired, where one is Proposed), else ``, 95 % intervals overlap`` (or
    ``apart``) where both have one, else nothing."""
    p = _num(_p_against(data, name, obj, a, b))
    if p is not None:
        return f", p = {fmt_p(p)}"
    ia, ib = _interval(data, name, obj, a), _interval(data, name, obj, b)
    if ia is None or ib is None:
        return ""
    return f", 95 % intervals {'overlap' if ia[0] <= ib[1] and ib[0] <= ia[1] else 'apart'}"


def _pairs(methods: Sequence[str]) -> list[tuple[str, str]]:
    """Every pair with Proposed in it (every pair when there is no Proposed)."""
    pairs = list(combinations(methods, 2))
    with_proposed = [p for p in pairs if "Proposed" in p]
    return with_proposed or pairs


def orderings(
    data: Experiments,
    groups: Sequence[str] = ("cells",),
    key: str = "final",
    pairs: Sequence[tuple[str, str]] | None = None,
) -> list[str]:
    """Which orderings of the default cell's headline ``key`` (lower is better) survive the others.

    One sentence per simulated object and pair of methods (by default every pair with Proposed):
    ``A: Proposed < Geometric holds in every cell (default, stiff-0.7 and limit-35N).`` or ``A:
    Proposed-GT < Proposed on the default cell flips in limit-35N (0.95 vs 0.91, p = 0.31); holds in
    stiff-0.7.`` Beside a flip of the final shape error: the paired p-value against Proposed where
    the experiment has it, else whether the two 95 % intervals overlap. Empty when no alternative
    cell has run.
    """
    cells = [n for g in groups for n in present(data, g)]
    if not cells or DEFAULT not in data.get("experiments", {}):
        return []
    sentences = []
    for obj in _measured(data, cells):
        methods = _methods(data, [DEFAULT], obj)
        for a, b in pairs if pairs is not None else _pairs(methods):
            va, vb = _value(data, DEFAULT, obj, a, key), _value(data, DEFAULT, obj, b, key)
            if va is None or vb is None or va == vb:
                continue
            lo, hi = (a, b) if va < vb else (b, a)
            holds: list[str] = []
            flips: list[str] = []
            ties: list[str] = []
            unmeasured: list[str] = []
            for name in cells:
                x, y = _value(data, name, obj, lo, key), _value(data, name, obj, hi, key)
                if x is None or y is None:
                    unmeasured.append(name)
                elif x < y:
                    holds.append(name)
                else:
                    detail = (
                        f"{fmt(x)} vs {fmt(y)}{_spread(data, name, obj, lo, hi) if key == 'final' else ''}"
                    )
                    (flips if x > y else ties).append(f"{name} ({detail})")
            order = f"{obj}: {lo} < {hi}"
            if not flips and not ties and not unmeasured:
                sentences.append(f"{order} holds in every cell ({_listing([DEFAULT, *cells])}).")
                continue
            parts = []
            if flips:
                parts.append(f"flips in {_listing(flips)}")
            if ties:
                parts.append(f"ties in {_listing(ties)}")
            if holds:
                parts.append(f"holds in {_listing(holds)}")
            if unmeasured:
                parts.append(f"is not measured in {_listing(unmeasured)}")
            sentences.append(f"{order} on the default cell {'; '.join(parts)}.")
    return sentences


def runs30_table(data: Experiments, name: str | None = None) -> pd.DataFrame:
    """The default run (the paper's 6 runs per method) beside the statistics experiment
    (``name``, default the first of group ``statistics`` that has run): runs, final shape error
    (mean ± std, 95 % interval), paired t-test and Wilcoxon p against Proposed, steps to the
    reference line.
    Empty when it has not run."""
    chosen = name if name is not None else next(iter(present(data, "statistics")), None)
    if chosen is None or chosen not in data.get("experiments", {}) or DEFAULT not in data["experiments"]:
        return pd.DataFrame()
    rows = []
    for obj in _measured(data, [chosen]):
        for method in _methods(data, [DEFAULT, chosen], obj):
            row: dict[str, str] = {"object": obj, "method": method}
            for run in (DEFAULT, chosen):
                mean = _stat(data, run, obj, method, "final_shape_error_mean")
                mean = _value(data, run, obj, method) if mean is None else mean
                steps = _stat(data, run, obj, method, "steps_to_reference_mean")
                steps = _value(data, run, obj, method, "steps") if steps is None else steps
                row[f"{run}: runs"] = fmt(_stat(data, run, obj, method, "runs"))
                row[f"{run}: final [mm²]"] = fmt_pm(
                    mean, _stat(data, run, obj, method, "final_shape_error_std")
                )
                interval = _interval(data, run, obj, method)
                row[f"{run}: 95 % CI"] = (
                    DASH if interval is None else f"[{fmt(interval[0])}, {fmt(interval[1])}]"
                )
                row[f"{run}: p vs Proposed"] = fmt_p(_stat(data, run, obj, method, "p_value_vs_proposed"))
                row[f"{run}: Wilcoxon p"] = fmt_p(
                    _stat(data, run, obj, method, "p_value_wilcoxon_vs_proposed")
                )
                row[f"{run}: steps to reference"] = fmt_pm(
                    steps, _stat(data, run, obj, method, "steps_to_reference_std")
                )
            rows.append(row)
    return pd.DataFrame(rows)


_SEED_ALPHA = re.compile(r"^seed(?P<seed>\d+)-alpha(?P<alpha>.+)$")


def _mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else None)


def _episode_values(runs: Mapping[str, Any], stems: Sequence[str], key: str) -> list[float]:
    """``runs[stem][key]`` of each stem that has a number there."""
    got = [_num(runs[s].get(key)) if isinstance(runs.get(s), Mapping) else None for s in stems]
    return [v for v in got if v is not None]


def first_episode_table(data: Experiments, groups: Sequence[str] = ("softer",)) -> pd.DataFrame:
    """MBRL's first episode on the default cell and on each experiment of ``groups`` that has run,
    per alpha, over seeds: shape error after the first episode (mean ± std), protective stops in
    it and in all episodes (mean per seed), and the last episode's shape error. Empty when none
    of ``groups`` has run."""
    names = [n for g in groups for n in present(data, g)]
    if not names or DEFAULT not in data.get("experiments", {}):
        return pd.DataFrame()
    rows = []
    for name in [DEFAULT, *names]:
        record = data["experiments"][name]
        learning = record.get("learning", {})
        by_alpha: dict[str, list[str]] = {}
        for stem in _headline(data, name).get("mbrl", {}):
            match = _SEED_ALPHA.match(stem)
            by_alpha.setdefault(match.group("alpha") if match else stem, []).append(stem)
        for alpha, stems in by_alpha.items():
            finals = _episode_values(learning, stems, "final")
            finals = finals or _episode_values(_headline(data, name)["mbrl"], stems, "final")
            stops_first = _mean_std(_episode_values(learning, stems, "first_stops"))[0]
            stops_all = _mean_std(_episode_values(learning, stems, "stops"))[0]
            rows.append(
                {
                    "experiment": name,
                    "changes": _changes(record),
                    "alpha": alpha,
                    "seeds": str(len(stems)),
                    "first episode [mm²]": fmt_pm(*_mean_std(_episode_values(learning, stems, "first"))),
                    "stops in episode 1 (per seed)": fmt(stops_first),
                    "stops, all episodes (per seed)": fmt(stops_all),
                    "last episode [mm²]": fmt_pm(*_mean_std(finals)),
                }
            )
    return pd.DataFrame(rows)
