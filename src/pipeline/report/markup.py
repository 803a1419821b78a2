"""The report's generic tables and their markup: the settings, key-value and timing tables, and
any table as HTML or Markdown (:func:`to_html`, :func:`to_markdown`)."""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from typing import Any

import pandas as pd

from pipeline.report.cells import FAILS, HOLDS, UNKNOWN


def _flatten(prefix: str, value: Any, out: list[tuple[str, str]]) -> None:
    if isinstance(value, dict) and value:
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (list, tuple)):
        out.append((prefix, "[" + ", ".join(str(v) for v in value) + "]"))
    else:
        out.append((prefix, "{}" if isinstance(value, dict) else str(value)))


def settings_table(params: Mapping[str, Any]) -> pd.DataFrame:
    """Every params.yaml key (dotted) with its value."""
    rows: list[tuple[str, str]] = []
    _flatten("", dict(params), rows)
    return pd.DataFrame(rows, columns=["setting", "value"])


def key_value_table(items: Mapping[str, Any], key: str, value: str) -> pd.DataFrame:
    """A two-column table from a mapping."""
    return pd.DataFrame([(k, str(v)) for k, v in items.items()], columns=[key, value])


def timings_table(timings: Mapping[str, float] | None, stages: Sequence[str]) -> pd.DataFrame:
    """Seconds per stage: the stages of ``dvc.lock`` (or the pipeline's), then any others timed.

    ``timings`` is ``reports/timings.json`` (``None`` when it was not written): a stage
    without an entry says ``not recorded``.
    """
    timings = timings or {}
    names = list(dict.fromkeys([*stages, *timings]))
    rows = [(n, "not recorded" if n not in timings else f"{float(timings[n]):.1f}") for n in names]
    if timings:
        rows.append(("total (recorded)", f"{sum(float(v) for v in timings.values()):.1f}"))
    return pd.DataFrame(rows, columns=["stage", "seconds"])


# --- markup ---------------------------------------------------------------------------------


def to_html(frame: pd.DataFrame, table_id: str) -> str:
    """A plain HTML table (escaped text, no index) with an id; verdict cells get a class."""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in frame.columns)
    body = []
    for row in frame.itertuples(index=False):
        cells = []
        for c, v in zip(frame.columns, row, strict=True):
            text = str(v)
            cls = ""
            if c == "verdict":
                cls = {HOLDS: "holds", FAILS: "fails", UNKNOWN: "unknown"}.get(text, "")
            cells.append(
                f'<td class="{cls}">{html.escape(text)}</td>' if cls else f"<td>{html.escape(text)}</td>"
            )
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f'<table id="{html.escape(table_id)}"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )


def _md_cell(v: Any) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def to_markdown(frame: pd.DataFrame) -> str:
    """A GitHub-flavoured pipe table."""
    lines = [
        "| " + " | ".join(_md_cell(c) for c in frame.columns) + " |",
        "|" + "|".join(" --- " for _ in frame.columns) + "|",
    ]
    lines += ["| " + " | ".join(_md_cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)
