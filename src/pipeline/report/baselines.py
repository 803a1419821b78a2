"""The report's section on the paper's learned baselines: DirectReg-S/M/L (-A, -AB, -AC on the
other objects) and MFRL-SAC against Proposed, and the data-efficiency figure.

The paper's claims (section VI-B): DirectReg improves with data but needs more than 910K steps;
MFRL-SAC at 91K steps is comparable to DirectReg-M; Proposed, on about 0.5K steps, beats them.
What :func:`baseline_findings` says is computed from the run's numbers, whichever way they fall.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from scipy import stats

from pipeline.report import tables
from pipeline.report.figures import METHOD_COLORS, order_methods, to_png
from pipeline.report.page import FigureItem, Item, TableItem, TextItem

SECTION = ("baselines", "Learned baselines and data efficiency")
OURS = "Proposed"
DIRECTREG_PREFIX = "DirectReg-"
SAC = "MFRL-SAC"
BY_DATA = ("DirectReg-S", "DirectReg-M", "DirectReg-L")
"""The variants of one object's data in order of size: the paper's 'improves with data'."""
PAPER_FINDINGS = (
    "The paper (section VI-B, Figs. 8-10): DirectReg's task performance improves with the amount of "
    "training data but it needs more than 910K steps; MFRL-SAC at 91K steps is comparable to DirectReg-M; "
    "Proposed, on about 0.5K steps, reaches the reference line where they do not. On the project page's "
    "plot of object A, DirectReg-S and -M end about 1.2-1.4 mm² (start 1.49), DirectReg-L and MFRL-SAC "
    "between them and Proposed (0.97)."
)


def is_baseline(method: str) -> bool:
    return method.startswith(DIRECTREG_PREFIX) or method == SAC


def baselines_of(m: Mapping[str, Any]) -> list[str]:
    return order_methods(k for k, v in m.items() if isinstance(v, Mapping) and is_baseline(k))


def finals(runs: pd.DataFrame, method: str) -> np.ndarray:
    """Final shape error of each run of ``method`` (by run number) from a step table."""
    own = runs[runs["method"] == method]
    if own.empty:
        return np.zeros(0)
    last = own.sort_values("t").groupby("run")["shape_error"].last()
    return last.sort_index().to_numpy(dtype=np.float64)


def paired(runs: pd.DataFrame, a: str, b: str) -> tuple[float | None, float | None]:
    """Paired t-test and Wilcoxon p of the final errors of ``a`` and ``b`` (run r with run r)."""
    x, y = finals(runs, a), finals(runs, b)
    if len(x) != len(y) or len(x) < 2 or np.allclose(x, y):
        return None, None
    t = float(stats.ttest_rel(x, y).pvalue)
    w = float(stats.wilcoxon(x, y).pvalue) if np.any(x != y) else None
    return t, w


def baselines_table(metrics: Mapping[str, Mapping[str, Any]]) -> pd.DataFrame:
    """Per object, Proposed and each baseline: data, final error, steps, and the paired tests."""
    rows = []
    for obj, m in metrics.items():
        names = baselines_of(m)
        if not names:
            continue
        for method in [OURS, *names]:
            if not isinstance(m.get(method), Mapping):
                continue
            v = m[method]
            rows.append({
                "object": obj, "method": method,
                "training data [steps]": tables.fmt(v.get("data_steps")),
                "final shape error": tables.mean_cell(m, method, "final_shape_error_mean"),
                "steps to reference": tables.mean_cell(m, method, "steps_to_reference_mean"),
                "reached": f"{v.get('reached_reference', 0)} / {v.get('runs', 0)}",
                "p vs Proposed (t)": tables.fmt_p(v.get("p_value_vs_proposed")),
                "p vs Proposed (Wilcoxon)": tables.fmt_p(v.get("p_value_wilcoxon_vs_proposed")),
                "stops per run": tables.fmt(v.get("protective_stops_mean")),
                "ruining over-cuts per run": tables.fmt(v.get("overcuts_ruining_mean")),
            })  # fmt: skip
    return pd.DataFrame(rows)


def _final(m: Mapping[str, Any], method: str) -> float | None:
    v = (m.get(method) or {}).get("final_shape_error_mean")
    return float(v) if isinstance(v, (int, float)) else None


def _better(m: Mapping[str, Any], method: str) -> str:
    """'Proposed is significantly better than X (a vs b, p)' or what the numbers say instead."""
    ours, theirs = _final(m, OURS), _final(m, method)
    if ours is None or theirs is None:
        return ""
    v = m[method]
    p, w = v.get("p_value_vs_proposed"), v.get("p_value_wilcoxon_vs_proposed")
    sig = isinstance(p, (int, float)) and p < 0.05
    if ours < theirs:
        verdict = "significantly better than" if sig else "better than, not significantly,"
    else:
        verdict = "significantly worse than" if sig else "not better than"
    return (
        f"Proposed ({ours:.3f} mm², {m[OURS].get('data_steps')} steps of data) is {verdict} {method} "
        f"({theirs:.3f} mm², {v.get('data_steps')} steps): paired t p = {tables.fmt_p(p)}, "
        f"Wilcoxon p = {tables.fmt_p(w)}."
    )


def baseline_findings(
    metrics: Mapping[str, Mapping[str, Any]], runs: Mapping[str, pd.DataFrame]
) -> list[str]:
    """Sentences on the paper's three claims, from this run's numbers."""
    lines = []
    for obj, m in metrics.items():
        names = baselines_of(m)
        if not names:
            continue
        frame = runs.get(obj, pd.DataFrame())
        sized = [n for n in BY_DATA if n in names]
        if len(sized) >= 2:
            values = [_final(m, n) for n in sized]
            steps = ", ".join(f"{n} {v:.3f}" for n, v in zip(sized, values, strict=True) if v is not None)
            tests = []
            for a, b in itertools.pairwise(sized):
                t, w = paired(frame, a, b)
                tests.append(
                    f"{a} against {b}: paired t p = {tables.fmt_p(t)}, Wilcoxon p = {tables.fmt_p(w)}"
                )
            monotone = all(x is not None and y is not None and y < x for x, y in itertools.pairwise(values))
            lines.append(
                f"Object {obj}: DirectReg {'improves' if monotone else 'does not improve steadily'} "
                "with data "
                f"(final shape error {steps} mm²; {'; '.join(tests)})."
            )
        for method in names:
            sentence = _better(m, method)
            if sentence:
                lines.append(f"Object {obj}: {sentence}")
        if SAC in names and "DirectReg-M" in names:
            t, w = paired(frame, SAC, "DirectReg-M")
            sac, mid = _final(m, SAC), _final(m, "DirectReg-M")
            if sac is not None and mid is not None:
                lines.append(
                    f"Object {obj}: MFRL-SAC ends at {sac:.3f} against DirectReg-M's {mid:.3f} mm² "
                    f"(paired t p = {tables.fmt_p(t)}, Wilcoxon p = {tables.fmt_p(w)}); "
                    "the paper finds them comparable."
                )
    return lines


def data_efficiency_figure(m: Mapping[str, Any], obj: str) -> Figure | None:
    """Final shape error (mean, 95 % bootstrap interval) against steps of training data, log x:
    Proposed (its MBRL data), each DirectReg variant and MFRL-SAC on object ``obj``."""
    points = []
    for method in [OURS, *baselines_of(m)]:
        v = m.get(method)
        if (
            not isinstance(v, Mapping)
            or not isinstance(v.get("data_steps"), (int, float))
            or v["data_steps"] <= 0
        ):
            continue
        mean = _final(m, method)
        ci = v.get("final_shape_error_ci95") or [mean, mean]
        if mean is None:
            continue
        points.append((method, float(v["data_steps"]), mean, ci))
    if len(points) < 2:
        return None
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.add_subplot(1, 1, 1)
    for method, steps, mean, ci in points:
        lo, hi = (mean, mean) if ci[0] is None else (float(ci[0]), float(ci[1]))
        ax.errorbar(
            [steps], [mean], yerr=[[mean - lo], [hi - mean]], fmt="o", capsize=4,
            color=METHOD_COLORS.get(method, "black"), label=method,
        )  # fmt: skip
        ax.annotate(method, (steps, mean), textcoords="offset points", xytext=(6, 6), fontsize=8)
    line = m.get("reference_line")
    if isinstance(line, (int, float)):
        ax.axhline(float(line), color="grey", linestyle="--", linewidth=1, label="reference line")
    ax.set_xscale("log")
    ax.set_xlabel("training data [environment steps], log scale")
    ax.set_ylabel("final shape error [mm²]")
    ax.set_title(f"Object {obj}: data efficiency (simulation, T = 40)")
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return fig


def baselines_items(
    metrics: Mapping[str, Mapping[str, Any]], runs: Mapping[str, pd.DataFrame], training_object: str
) -> list[Item]:
    items: list[Item] = [
        TextItem(
            "DirectReg plans with the same MPC, optimizer, budget and cost as Proposed, with a point-cloud "
            "auto-encoder and a latent transition network in place of the CSAM (no GP, so no variance term); "
            "MFRL-SAC acts from stable-baselines3's SAC actor. Each ran as many times, with the same "
            "simulator seeds, as Proposed on that object, so the tests pair run r with run r "
            "(`grind baselines`)."
        ),
        TextItem(PAPER_FINDINGS),
    ]
    if not any(baselines_of(m) for m in metrics.values()):
        return [
            *items,
            TextItem(
                "No learned baseline has run: reports/metrics/baselines-<object>.json not found "
                "(`grind baselines`).",
                missing=True,
            ),
        ]
    items += [TextItem(line) for line in baseline_findings(metrics, runs)]
    m = metrics.get(training_object, {})
    fig = data_efficiency_figure(m, training_object)
    if fig is not None:
        items.append(
            FigureItem(
                "data-efficiency",
                f"Final shape error against steps of training data, object {training_object} (bars: 95 % "
                "bootstrap interval over the runs)",
                to_png(fig),
            )
        )
    items.append(TableItem("baselines", "Learned baselines against Proposed", baselines_table(metrics)))
    return items
