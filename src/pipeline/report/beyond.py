"""The report's sections past the paper: our planner against the paper's method, idle steps and
finished parts, planners by budget, and robustness to the cell.

Each ``*_items`` function takes what :mod:`pipeline.report.build` loaded and returns page items;
a section whose inputs are absent says which stage or experiment writes them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from pipeline.report import experiments, planners, tables
from pipeline.report.page import FigureItem, Item, TableItem, TextItem

OURS = "Proposed"
SURFACE = "Proposed-surface"
PAPERS = "Proposed-paper"
STUCK_WINDOW = 10
"""A run got stuck on a stopped cut when this many steps in a row tripped the protective stop (a
stopped step leaves the state as it was, so the planner plans the same cut again)."""

PAPER_METHOD_SECTION = ("paper-method", "Proposed against the paper's method")
IDLE_SECTION = ("idle", "Idle steps and finished parts")
PLANNERS_SECTION = ("planners", "Planners by budget")
ROBUSTNESS_SECTION = ("robustness", "Robustness to the cell")


def stops_per_run(runs: pd.DataFrame, method: str) -> tuple[float, int, int]:
    """``(protective stops per run, runs stuck on a stopped cut, runs)`` of one method's runs."""
    own = runs[runs["method"] == method]
    if own.empty or "protective_stop" not in own:
        return float("nan"), 0, 0
    stops, stuck = [], 0
    for _, run in own.sort_values("t").groupby("run"):
        flags = run["protective_stop"].astype(bool).to_numpy()
        stops.append(flags.sum())
        stuck += int(longest_streak(flags) >= STUCK_WINDOW)
    return float(np.mean(stops)), stuck, len(stops)


def longest_streak(flags: np.ndarray) -> int:
    """The longest run of consecutive True values."""
    best = current = 0
    for flag in np.asarray(flags, dtype=bool):
        current = current + 1 if flag else 0
        best = max(best, current)
    return best


def _mean(m: Mapping[str, Any], method: str, key: str) -> float | None:
    v = (m.get(method) or {}).get(key)
    return float(v) if isinstance(v, (int, float)) else None


def paper_method_table(
    metrics: Mapping[str, Mapping[str, Any]], runs: Mapping[str, pd.DataFrame]
) -> pd.DataFrame:
    """Per object, Proposed (ours) beside Proposed-paper: final error, steps, stops, stuck runs."""
    rows = []
    for obj, m in metrics.items():
        for method in (OURS, SURFACE, PAPERS):
            if not isinstance(m.get(method), Mapping):
                continue
            stops, stuck, n = stops_per_run(runs.get(obj, pd.DataFrame()), method)
            rows.append({
                "object": obj, "method": method,
                "final shape error": tables.mean_cell(m, method, "final_shape_error_mean"),
                "steps to reference": tables.mean_cell(m, method, "steps_to_reference_mean", 1),
                "protective stops per run": tables.DASH if np.isnan(stops) else f"{stops:.1f}",
                f"runs stuck ({STUCK_WINDOW}+ stops in a row)": f"{stuck} / {n}" if n else tables.DASH,
                "p vs Proposed (paired t)": tables.fmt_p(m[method].get("p_value_vs_proposed")),
            })  # fmt: skip
    return pd.DataFrame(rows)


def paper_method_findings(
    metrics: Mapping[str, Mapping[str, Any]], runs: Mapping[str, pd.DataFrame]
) -> list[str]:
    """Plain sentences on what splitting Proposed from the paper's method shows, per object."""
    lines = []
    for obj, m in metrics.items():
        ours, theirs = _mean(m, OURS, "final_shape_error_mean"), _mean(m, PAPERS, "final_shape_error_mean")
        if ours is None or theirs is None:
            continue
        frame = runs.get(obj, pd.DataFrame())
        s_ours, stuck_ours, n = stops_per_run(frame, OURS)
        s_paper, stuck_paper, _ = stops_per_run(frame, PAPERS)
        p = (m.get(PAPERS) or {}).get("p_value_vs_proposed")
        sig = "significantly " if isinstance(p, (int, float)) and p < 0.05 else ""
        verdict = "lower" if ours < theirs else "higher"
        lines.append(
            f"Object {obj}: Proposed ends {sig}{verdict} than the paper's method ({ours:.3f} against "
            f"{theirs:.3f} mm², paired t p = {tables.fmt_p(p)}); protective stops per run "
            f"{s_ours:.1f} against {s_paper:.1f}; runs stuck on a stopped cut {stuck_ours} / {n} against "
            f"{stuck_paper} / {n}."
        )
    return lines


def paper_method_items(
    metrics: Mapping[str, Mapping[str, Any]], runs: Mapping[str, pd.DataFrame]
) -> list[Item]:
    items: list[Item] = [
        TextItem(
            "Proposed-paper is the paper's method end to end: CSDMs learned by MBRL episodes planned "
            "with the paper's planner (`grind mbrl --planner paper`, models/csdm-paper), evaluated with "
            "the same planner (random shooting, z drawn from the fixed range) and cost (no protective-stop "
            "term, never finished, its first plane executed). Proposed adds ours, in its MBRL episodes and "
            "in its evaluation: stops priced by their expected cost over the horizon (mpc.stop_cost, "
            "mpc.stop_price), finished parts, and its best sequence executed from its first plane that "
            "cuts; Proposed-surface also draws its planes' depths below the surface. The difference "
            "between Proposed and Proposed-paper is what our planner buys, learning included; between "
            "Proposed-paper and Geometric, what learning the deviation buys."
        )
    ]
    if not any(isinstance(m.get(PAPERS), Mapping) for m in metrics.values()):
        return [*items, TextItem("Proposed-paper was not evaluated (evaluate.methods).", missing=True)]
    items += [TextItem(line) for line in paper_method_findings(metrics, runs)]
    items.append(TableItem("paper-method", "Proposed and Proposed-paper", paper_method_table(metrics, runs)))
    return items


def idle_items(metrics: Mapping[str, Mapping[str, Any]], params: Mapping[str, Any]) -> list[Item]:
    mpc = params.get("mpc") or {}
    items: list[Item] = [
        TextItem(
            "An idle step commands a plane that touches nothing (V_geom = 0): a step of the budget spent "
            "on nothing. A finished step is one where no candidate is predicted to lower the shape error "
            "by more than mpc.finish_improvement_mm2 = "
            f"{mpc.get('finish_improvement_mm2', '?')} mm², or no plan's expected cost beats leaving the "
            "part as it is, so nothing is cut (not counted as idle). Idle candidates: the share of the "
            "planner's candidates whose first plane touches nothing. With mpc.execute_first_cut = "
            f"{mpc.get('execute_first_cut', False)}, a best sequence that opens with idle planes is "
            "executed from its first plane that cuts. Depth sampling of this run: "
            f"{mpc.get('depth_sampling', 'fixed')} (Proposed-surface always samples below the surface, "
            "Proposed-paper z from the fixed range)."
        )
    ]
    if not metrics:
        return items
    items.append(
        TableItem("idle", "Idle steps, finished steps and idle candidates", tables.idle_table(metrics))
    )
    return items


def planners_items(data: Mapping[str, Any] | None) -> list[Item]:
    items: list[Item] = [
        TextItem(
            "Final shape error on the training object against the sample budget K per planning step, with "
            "Proposed-GT's deviation model so that only the planner differs; each planner evaluates at most "
            "K sequences per step over all its iterations. The paper's planner is random shooting with z "
            "from the fixed range at K = 1000."
        )
    ]
    if not data:
        return [*items, TextItem("reports/metrics/planners.json not found (`grind planners`).", missing=True)]
    items += [TextItem(line) for line in planners.planners_findings(data)]
    items.append(
        FigureItem("planners", "Final shape error against the budget K", planners.planners_figure(data))
    )
    items.append(TableItem("planners", "Planners by budget", planners.planners_table(data)))
    return items


def robustness_items(data: Mapping[str, Any] | None) -> list[Item]:
    items: list[Item] = [
        TextItem(
            "The stop model's regularisation and the MPC's prices were chosen on the default simulated cell. "
            "Each alternative cell is a DVC experiment that runs the stages `robustness.stages` names "
            "for its group, with what they depend on (docs/experiments.md: `grind experiments queue`, "
            "`dvc queue start`, then `grind experiments collect`)."
        )
    ]
    if not data:
        return [
            *items,
            TextItem(
                "reports/experiments.json not found: the robustness experiments have not been collected.",
                missing=True,
            ),
        ]
    items.append(
        TableItem(
            "experiments", "The experiments, what they ran and how long", experiments.experiments_table(data)
        )
    )
    left_out = experiments.unmeasured(data)
    if left_out:
        items.append(
            TextItem(
                "Not measured in any alternative cell (their stages were not run there): "
                f"{', '.join(left_out)}."
            )
        )
    table = experiments.robustness_table(data)
    items += [TextItem(line) for line in experiments.orderings(data)]
    items.append(TableItem("robustness", "Final shape error per method and cell", table))
    runs30 = experiments.runs30_table(data)
    if runs30 is not None and not runs30.empty:
        items.append(TableItem("runs30", "The 30-run experiment", runs30))
    first = experiments.first_episode_table(data)
    if not first.empty:
        items.append(TableItem("first-episode", "MBRL's first episode on the softer cell", first))
    return items
