"""The report's claims table: each ordering the paper reports, our numbers beside, and whether
it holds (the simulation sections; the robot section's are in :mod:`pipeline.report.robot_tables`)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import pandas as pd

from pipeline.report import paper
from pipeline.report.tables import (
    DASH,
    FAILS,
    HOLDS,
    UNKNOWN,
    Metrics,
    _get,
    _num,
    fmt,
    fmt_p,
    methods_of,
)  # fmt: skip

LEARNED_BASELINES = (
    "DirectReg-S",
    "DirectReg-M",
    "DirectReg-L",
    "DirectReg-A",
    "DirectReg-AB",
    "DirectReg-AC",
    "MFRL-SAC",
)
"""The paper's learned baselines (``grind baselines``), where the run has them."""
DIRECTREG_BY_DATA = ("DirectReg-S", "DirectReg-M", "DirectReg-L")


def _verdict(ok: bool | None) -> str:
    return UNKNOWN if ok is None else (HOLDS if ok else FAILS)


def _less(a: float | None, b: float | None, strict: bool = True) -> bool | None:
    if a is None or b is None:
        return None
    return a < b if strict else a <= b


def _claim(section: str, claim: str, paper_text: str, ours: str, ok: bool | None) -> dict[str, str]:
    return {"section": section, "claim": claim, "paper": paper_text, "ours": ours, "verdict": _verdict(ok)}


def _pair_text(a: float | None, b: float | None, op: str, unit: str = "", p: Any = None) -> str:
    text = f"{fmt(a)} {op} {fmt(b)}{unit}"
    return text if _num(p) is None else f"{text} (p = {fmt_p(p)})"


def _paper_order(readout: paper.TaskReadout | None, a: str, b: str, op: str) -> str:
    """``≈0.91 ≤ ≈0.97`` when the plot gives both values, else what it shows of each."""
    if readout is None:
        return "not in the paper"
    if a in readout.final and b in readout.final:
        return f"{readout.final[a].text()} {op} {readout.final[b].text()}"
    parts = []
    for m in (a, b):
        if m in readout.final:
            parts.append(f"{m} {readout.final[m].text()}")
        else:
            parts.append(f"{m} {readout.notes.get(m, 'not read off the plot')}")
    return "; ".join(parts)


def _task_claims(obj: str, m: Metrics) -> list[dict[str, str]]:
    section = f"task performance {obj}"
    readout = paper.SIM_TASK.get(obj)
    final = {k: _get(m, k, "final_shape_error_mean") for k in methods_of(m)}
    gt, prop = final.get("Proposed-GT"), final.get("Proposed")
    out = [
        _claim(
            section,
            "final error: Proposed-GT ≤ Proposed",
            _paper_order(readout, "Proposed-GT", "Proposed", "≤"),
            _pair_text(gt, prop, "≤"),
            _less(gt, prop, strict=False),
        )
    ]
    # Geometric and Random always (an absent one is not evaluable); the learned baselines where run.
    others = ["Geometric", "Random", *(k for k in LEARNED_BASELINES if final.get(k) is not None)]
    for other in others:
        out.append(
            _claim(
                section,
                f"final error: Proposed < {other}",
                _paper_order(readout, "Proposed", other, "<"),
                _pair_text(prop, final.get(other), "<", p=_get(m, other, "p_value_vs_proposed")),
                _less(prop, final.get(other)),
            )
        )
    sized = [k for k in DIRECTREG_BY_DATA if final.get(k) is not None]
    if len(sized) >= 2:
        values = [final[k] for k in sized]
        out.append(
            _claim(
                section,
                "DirectReg improves with data: " + " > ".join(sized),
                "improves with data, needs more than 910K steps",
                " > ".join(fmt(v) for v in values),
                all(_less(b, a) for a, b in itertools.pairwise(values)),
            )
        )
    papers = final.get("Proposed-paper")
    if papers is not None:
        for other in ("Geometric", "Random"):
            out.append(
                _claim(
                    section,
                    f"final error: Proposed-paper (the paper's method exactly) < {other}",
                    _paper_order(readout, "Proposed", other, "<"),
                    _pair_text(papers, final.get(other), "<"),
                    _less(papers, final.get(other)),
                )
            )
    limit = paper.PROPOSED_NEAR_GT_FRACTION
    ours_gap = None if gt is None or prop is None or gt == 0 else (prop - gt) / gt
    paper_gap = None
    if readout is not None and {"Proposed", "Proposed-GT"} <= set(readout.final):
        g, p_ = readout.final["Proposed-GT"].mid, readout.final["Proposed"].mid
        paper_gap = (p_ - g) / g
    out.append(
        _claim(
            section,
            f"Proposed's final error within {limit:.0%} of Proposed-GT's",
            DASH if paper_gap is None else f"{paper_gap:+.1%}",
            DASH if ours_gap is None else f"{ours_gap:+.1%}",
            None if ours_gap is None else ours_gap <= limit,
        )
    )
    ref = _num(m.get("reference_line"))
    out.append(
        _claim(
            section,
            "Proposed ends at or below the reference line",
            DASH
            if readout is None or "Proposed" not in readout.final
            else f"{readout.final['Proposed'].text()} ≤ {readout.reference.text()}",
            _pair_text(prop, ref, "≤"),
            _less(prop, ref, strict=False),
        )
    )
    steps = {k: _get(m, k, "steps_to_reference_mean") for k in ("Geometric", "Proposed")}
    real = paper.REAL_STEPS_TO_REFERENCE.get(obj)
    out.append(
        _claim(
            f"steps to reference {obj}",
            "steps to the reference line: Proposed < Geometric",
            "not in the paper"
            if real is None
            else f"{real['Proposed'].text()} < {real['Geometric'].text()} (real robot, p < 0.05)",
            _pair_text(
                steps["Proposed"],
                steps["Geometric"],
                "<",
                p=_get(m, "Geometric", "p_value_steps_vs_proposed"),
            ),
            _less(steps["Proposed"], steps["Geometric"]),
        )
    )
    return out


def _t1_claims(obj: str, m: Metrics) -> list[dict[str, str]]:
    out = []
    specs = (
        ("prediction error rate", "t1_prediction_error_rate_pct", "p_value_t1_rate_vs_proposed", " %",
         paper.SIM_T1_RATE_PCT),
        ("cutting-surface deviation", "t1_deviation_mm", "p_value_t1_deviation_vs_proposed", " mm",
         paper.SIM_T1_DEVIATION_MM),
    )  # fmt: skip
    for label, key, p_key, unit, readings in specs:
        a, b = _get(m, "Proposed", f"{key}_mean"), _get(m, "Geometric", f"{key}_mean")
        ratio = "" if a is None or b is None or a <= 0 else f"; Geometric / Proposed = {b / a:.3g}×"
        pa, pb = readings["Proposed"], readings["Geometric"]
        out.append(
            _claim(
                f"t = 1 ({obj})",
                f"{label} at t = 1: Proposed < Geometric",
                f"{pa.text()} < {pb.text()}{unit} "
                f"(p < 0.05; Geometric / Proposed = {pb.value / pa.value:.3g}×)",
                _pair_text(a, b, "<", unit, _get(m, "Geometric", p_key)) + ratio,
                _less(a, b),
            )
        )
    return out


def _learning_claims(curves: pd.DataFrame, alpha: float) -> list[dict[str, str]]:
    sub = curves[curves["alpha"] == alpha]
    if sub.empty:
        return [_claim("learning curves", f"{paper.LEARNING_CLAIM}", paper.LEARNING_SOURCE, DASH, None)]
    first, last = sub["episode"].min(), sub["episode"].max()
    a = float(sub[sub["episode"] == first]["shape_error"].mean())
    b = float(sub[sub["episode"] == last]["shape_error"].mean())
    return [
        _claim(
            "learning curves",
            f"final-episode error < first-episode error (α = {alpha:g}, mean over seeds)",
            "falls over the episodes (Fig. 6)",
            f"{fmt(b)} < {fmt(a)} (episode {int(last)} vs {int(first)})",
            _less(b, a) if last > first else None,
        )
    ]


def _first_action_claims(obj: str, actions: pd.DataFrame) -> list[dict[str, str]]:
    g = actions[actions["method"] == "Geometric"]
    p = actions[actions["method"] == "Proposed"]
    if g.empty or p.empty:
        return []
    section = f"first step ({obj})"
    src = "real robot, Fig. 14"
    zg, zp = float(g["z"].mean()), float(p["z"].mean())
    out = [
        _claim(
            section,
            "Proposed's first planes cut shallower than Geometric's (mean z higher: less depth)",
            f"Proposed: smaller depth ({src})",
            f"{fmt(zp, 4)} > {fmt(zg, 4)} mm",
            zp > zg,
        )
    ]
    for col in ("roll", "pitch"):
        a, b = float(p[col].abs().mean()), float(g[col].abs().mean())
        out.append(
            _claim(
                section,
                f"Proposed's first planes tilt more than Geometric's (mean |{col}|)",
                f"Proposed: larger {col} ({src})",
                f"{fmt(a)} > {fmt(b)} deg",
                a > b,
            )
        )
    return out


def paper_comparison(
    metrics: Mapping[str, Metrics],
    training_object: str,
    learning: pd.DataFrame | None = None,
    alpha: float = 3.0,
    first_actions: Mapping[str, pd.DataFrame] | None = None,
) -> pd.DataFrame:
    """Each ordering the paper reports, our numbers beside the paper's, and whether it holds.

    Columns ``section, claim, paper, ours, verdict``; ``verdict`` is ``holds``, ``does not
    hold`` or ``not evaluable`` (a method or a value missing from our run).
    """
    rows: list[dict[str, str]] = []
    if learning is not None and not learning.empty:
        rows += _learning_claims(learning, alpha)
    for obj, m in metrics.items():
        rows += _task_claims(obj, m)
    if training_object in metrics:
        rows += _t1_claims(training_object, metrics[training_object])
    for obj, frame in (first_actions or {}).items():
        if obj == training_object:
            rows += _first_action_claims(obj, frame)
    return pd.DataFrame(rows, columns=["section", "claim", "paper", "ours", "verdict"])


# --- settings, versions, timings ------------------------------------------------------------
