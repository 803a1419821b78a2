"""Assembling the report from loaded inputs, and writing it as HTML and as Markdown.

:func:`build_report` takes a :class:`ReportInputs` (everything already read from disk)
and returns a :class:`Report`: sections of text, figures (PNG bytes) and tables
(DataFrames of text). :func:`render_html` makes one self-contained page (images as
``data:image/png;base64`` URIs, styles inline); :func:`render_markdown` makes its twin,
whose images are links to the same PNGs written beside it. Nothing here reads or writes
a file.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from pipeline.report import figures, paper, tables

SECTIONS = (
    ("summary", "Summary"),
    ("learning-curves", "Learning curves"),
    ("task-performance", "Task performance"),
    ("steps-to-reference", "Steps to the reference line"),
    ("t1", "Shape prediction and deviation at t = 1"),
    ("first-actions", "First cutting surface"),
    ("renders", "Final shapes"),
    ("paper-comparison", "Against the paper"),
    ("settings", "Settings of the run"),
    ("versions", "Package versions"),
    ("timings", "Stage timings"),
    ("inputs", "Inputs"),
)
"""Section ids and titles, in page order."""


@dataclass(frozen=True)
class Environment:
    """Where and from what the run came."""

    commit: str
    """``git rev-parse HEAD``, or ``unknown``."""
    dirty: bool | None
    """Tracked files changed since the commit (``None``: unknown)."""
    versions: dict[str, str]
    """Package -> version (``not installed``)."""
    python: str
    platform: str
    generated: str
    """When the report was built (ISO 8601, UTC)."""


@dataclass
class ReportInputs:
    """Everything the report shows, read from disk by the stage."""

    training_object: str
    """``evaluate.object``: the object the CSDM was learned on."""
    objects: tuple[str, ...]
    """Every object the report covers (training object first, then ``generalize.objects``)."""
    alpha: float
    """``evaluate.alpha``: the alpha whose CSDMs Proposed uses."""
    learning: pd.DataFrame
    """Long table ``alpha, seed, episode, shape_error, protective_stops`` (``reports/mbrl``)."""
    metrics: dict[str, dict[str, Any]]
    """Object -> ``reports/metrics/<obj>.json`` (objects whose file exists)."""
    curves: dict[str, pd.DataFrame]
    """Object -> ``reports/curves/<obj>.csv``."""
    runs: dict[str, pd.DataFrame]
    """Object -> ``reports/runs/<obj>.parquet``."""
    first_actions: dict[str, pd.DataFrame] = field(default_factory=dict)
    """Object -> ``reports/first_actions/<obj>.csv``."""
    renders: dict[str, dict[str, bytes]] = field(default_factory=dict)
    """Object -> method -> PNG of the final shape (top and isometric views)."""
    params: dict[str, Any] = field(default_factory=dict)
    environment: Environment | None = None
    timings: dict[str, float] | None = None
    """``reports/timings.json`` (stage -> seconds), ``None`` when not written."""
    stages: tuple[str, ...] = ()
    """Stage names of ``dvc.lock`` (or the pipeline's own list)."""
    steps: int | None = None
    """T of the MBRL episodes, for labels."""
    inputs: list[tuple[str, str, str]] = field(default_factory=list)
    """``(path, required|optional, status)`` of every file the stage looked for."""
    missing: dict[str, list[str]] = field(default_factory=dict)
    """Section id -> lines saying which optional input was not there."""
    notes: dict[str, list[str]] = field(default_factory=dict)
    """Section id -> further lines of plain text (e.g. which renderer drew the shapes)."""


@dataclass(frozen=True)
class FigureItem:
    name: str
    """File stem of the PNG (``task_A``)."""
    caption: str
    png: bytes
    small: bool = False
    """Shown in a gallery row (renders)."""


@dataclass(frozen=True)
class TableItem:
    id: str
    caption: str
    frame: pd.DataFrame


@dataclass(frozen=True)
class TextItem:
    text: str
    missing: bool = False
    """A note that an optional input was not there."""


Item = FigureItem | TableItem | TextItem


@dataclass
class Section:
    id: str
    title: str
    items: list[Item] = field(default_factory=list)


@dataclass
class Report:
    title: str
    sections: list[Section]

    @property
    def figures(self) -> list[FigureItem]:
        return [i for s in self.sections for i in s.items if isinstance(i, FigureItem)]

    @property
    def tables(self) -> list[TableItem]:
        return [i for s in self.sections for i in s.items if isinstance(i, TableItem)]


def safe_name(text: str) -> str:
    """A file-name-safe form of a method or object name."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text)


def _missing(inputs: ReportInputs, section: str) -> list[Item]:
    notes: list[Item] = [TextItem(line) for line in inputs.notes.get(section, [])]
    return notes + [TextItem(line, missing=True) for line in inputs.missing.get(section, [])]


def _learning(inputs: ReportInputs) -> list[Item]:
    items: list[Item] = [
        TextItem(
            f"MBRL on object {inputs.training_object}: shape error after each episode's T steps, "
            f"mean and std over the {inputs.learning['seed'].nunique()} initial data sets, one line per α. "
            f"Paper: {paper.LEARNING_SOURCE}."
        )
    ]
    fig = figures.learning_curves_figure(inputs.learning, inputs.steps)
    items.append(
        FigureItem("learning_curves", "Learning curves per α (mean ± std over seeds)", figures.to_png(fig))
    )
    items.append(
        TableItem("learning", "First and final episode per α", tables.learning_table(inputs.learning))
    )
    return items + _missing(inputs, "learning-curves")


def _task(inputs: ReportInputs) -> list[Item]:
    items: list[Item] = [
        TextItem(
            "Shape error against step for every method, mean line and std band over the runs; the dashed "
            "line is the reference line (15 % above Proposed-GT's mean final error). "
            f"Paper: {paper.SIM_TASK_SOURCE}."
        )
    ]
    for obj in inputs.objects:
        curves = inputs.curves.get(obj)
        if curves is None:
            continue
        readout = paper.SIM_TASK.get(obj)
        note = (
            f" Paper: start {readout.start.text()}, reference {readout.reference.text()}."
            if readout is not None
            else ""
        )
        fig = figures.task_performance_figure(curves, obj)
        role = (
            "training object"
            if obj == inputs.training_object
            else "CSDM learned on " + inputs.training_object
        )
        items.append(
            FigureItem(f"task_{safe_name(obj)}", f"Object {obj} ({role}).{note}", figures.to_png(fig))
        )
    if inputs.metrics:
        items.append(TableItem("lines", "Start and reference line", tables.lines_table(inputs.metrics)))
        items.append(
            TableItem(
                "final-shape-error",
                "Final shape error (t = T), paired t-test against Proposed (* p < 0.05)",
                tables.final_error_table(inputs.metrics, inputs.runs),
            )
        )
    return items + _missing(inputs, "task-performance")


def _steps(inputs: ReportInputs) -> list[Item]:
    items: list[Item] = [
        TextItem(
            "Steps each method needs to reach the reference line (a run that never reaches it counts "
            f"T + 1), paired t-test against Proposed (* p < 0.05). Paper: {paper.REAL_STEPS_SOURCE}."
        )
    ]
    if inputs.metrics:
        items.append(
            TableItem("steps-to-reference", "Steps to the reference line", tables.steps_table(inputs.metrics))
        )
    return items + _missing(inputs, "steps-to-reference")


def _t1(inputs: ReportInputs) -> list[Item]:
    items: list[Item] = [
        TextItem(
            "First step from the same initial shape: shape-prediction error rate "
            "|d_CD(ŝ₁, target) − d_CD(s₁, target)| / d_CD(s₁, target) × 100 and cutting-surface "
            "deviation |dz|, "
            f"paired t-tests against Proposed (* p < 0.05). Paper: {paper.SIM_T1_SOURCE}; "
            "Random predicts nothing, so it has no rate."
        )
    ]
    if inputs.metrics:
        items.append(TableItem("t1", "t = 1 table", tables.t1_table(inputs.metrics)))
    return items + _missing(inputs, "t1")


def _first(inputs: ReportInputs) -> list[Item]:
    items: list[Item] = [
        TextItem(
            "The first cutting surface each method chooses, over repeated plannings from the initial shape "
            f"(Geometric against Proposed). Paper: {paper.FIRST_ACTION_SOURCE}: {paper.FIRST_ACTION_CLAIM}. "
            "In our frame the plane is n·p = z with +z up through the material, so a higher z is a "
            "shallower cut; the comparison reads the paper's smaller depth as a shallower cut."
        )
    ]
    for obj in inputs.objects:
        frame = inputs.first_actions.get(obj)
        if frame is None:
            continue
        fig = figures.first_actions_figure(frame, obj)
        items.append(
            FigureItem(
                f"first_actions_{safe_name(obj)}",
                f"Object {obj}: depth z, roll and pitch of the first plane",
                figures.to_png(fig),
            )
        )
    if inputs.first_actions:
        items.append(
            TableItem(
                "first-actions", "First cutting surface", tables.first_actions_table(inputs.first_actions)
            )
        )
    return items + _missing(inputs, "first-actions")


def _renders(inputs: ReportInputs) -> list[Item]:
    items: list[Item] = [
        TextItem("Each method's final shape (its first run), top and isometric views, over the target.")
    ]
    for obj in inputs.objects:
        for method in figures.order_methods(inputs.renders.get(obj, {})):
            png = inputs.renders[obj][method]
            items.append(
                FigureItem(
                    f"render_{safe_name(obj)}_{safe_name(method)}", f"Object {obj}, {method}", png, small=True
                )
            )
    return items + _missing(inputs, "renders")


def _summary(inputs: ReportInputs, comparison: pd.DataFrame) -> list[Item]:
    env = inputs.environment
    counts = comparison["verdict"].value_counts()
    held, failed = int(counts.get(tables.HOLDS, 0)), int(counts.get(tables.FAILS, 0))
    unknown = int(counts.get(tables.UNKNOWN, 0))
    ran = [o for o in inputs.objects if o in inputs.metrics]
    lines = [
        f"Reproduction of {paper.PAPER} in our simulator. Objects evaluated: {', '.join(ran) or 'none'} "
        f"(CSDM learned on {inputs.training_object}, α = {inputs.alpha:g}).",
        f"Of {len(comparison)} orderings the paper reports, {held} hold, {failed} do not hold"
        + (f" and {unknown} cannot be evaluated" if unknown else "")
        + " in this run (see Against the paper).",
    ]
    stop_penalty = (inputs.params.get("mpc") or {}).get("stop_penalty")
    if stop_penalty:
        lines.append(
            f"Past the paper: the MPC cost adds {float(stop_penalty):g} × the predicted probability of a "
            "protective stop per step (mpc.stop_penalty; 0 gives the paper's cost). Proposed learns that "
            "probability beside its CSDM from the same data, stopped steps included; Proposed-GT knows the "
            "true force limit; Geometric knows none."
        )
    elif stop_penalty is not None:
        lines.append("The MPC cost is the paper's (mpc.stop_penalty = 0: no protective-stop term).")
    if failed:
        bad = comparison[comparison["verdict"] == tables.FAILS]
        lines.append("Not holding: " + "; ".join(f"{r.section}: {r.claim}" for r in bad.itertuples()) + ".")
    if env is not None:
        dirty = " (with uncommitted changes)" if env.dirty else ""
        lines.append(f"Commit {env.commit}{dirty}; built {env.generated}.")
    return [TextItem(line) for line in lines]


def build_report(inputs: ReportInputs) -> Report:
    """The whole report: every section of :data:`SECTIONS`, in order."""
    comparison = tables.paper_comparison(
        inputs.metrics, inputs.training_object, inputs.learning, inputs.alpha, inputs.first_actions
    )
    env = inputs.environment
    run_info: dict[str, Any] = {
        "git commit": "unknown" if env is None else env.commit,
        "uncommitted changes": "unknown"
        if env is None or env.dirty is None
        else ("yes" if env.dirty else "no"),
        "built (UTC)": "unknown" if env is None else env.generated,
        "python": "unknown" if env is None else env.python,
        "platform": "unknown" if env is None else env.platform,
        "objects": ", ".join(inputs.objects),
        "training object": inputs.training_object,
        "alpha of Proposed": f"{inputs.alpha:g}",
    }
    body: dict[str, list[Item]] = {
        "summary": _summary(inputs, comparison),
        "learning-curves": _learning(inputs),
        "task-performance": _task(inputs),
        "steps-to-reference": _steps(inputs),
        "t1": _t1(inputs),
        "first-actions": _first(inputs),
        "renders": _renders(inputs),
        "paper-comparison": [
            TextItem(
                "Our simulator is ours, so absolute numbers differ from the paper's; what must hold are the "
                "orderings and ratios. Each row: the paper's numbers, ours, and whether the ordering holds."
            ),
            TableItem("paper-comparison", "Orderings of the paper against this run", comparison),
        ],
        "settings": [
            TableItem("run", "The run", tables.key_value_table(run_info, "item", "value")),
            TableItem("settings", "params.yaml", tables.settings_table(inputs.params)),
        ],
        "versions": [
            TableItem(
                "versions",
                "Installed package versions",
                tables.key_value_table({} if env is None else env.versions, "package", "version"),
            )
        ],
        "timings": [
            TableItem("timings", "Wall time per stage", tables.timings_table(inputs.timings, inputs.stages)),
            *_missing(inputs, "timings"),
        ],
        "inputs": [
            TableItem(
                "inputs",
                "Files read",
                pd.DataFrame(inputs.inputs, columns=["file", "kind", "status"]),
            )
        ],
    }
    sections = [Section(sid, title, body[sid]) for sid, title in SECTIONS]
    return Report("Learning to Shape by Grinding: reproduction report", sections)


# --- markup ---------------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;max-width:1180px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.45}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
nav ol{columns:2}table{border-collapse:collapse;margin:.6em 0 1.4em;font-size:.88em}
th,td{border:1px solid #ccc;padding:.25em .55em;text-align:left;vertical-align:top}th{background:#f3f3f3}
caption{caption-side:top;text-align:left;font-weight:600;padding:.3em 0}
figure{margin:1em 0}figure img{max-width:100%}figcaption{font-size:.9em;color:#555}
.gallery{display:flex;flex-wrap:wrap;gap:.8em}.gallery figure{margin:0;width:280px}
.missing{color:#8a5a00;background:#fff7e6;border-left:3px solid #e0a030;padding:.3em .6em}
td.holds{color:#176317;font-weight:600}td.fails{color:#a11;font-weight:600}td.unknown{color:#777}
"""


def _img(item: FigureItem) -> str:
    data = base64.b64encode(item.png).decode("ascii")
    cap = html.escape(item.caption)
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{cap}"><figcaption>{cap}</figcaption></figure>'
    )


def render_html(report: Report) -> str:
    """One self-contained HTML page: inline styles, images embedded as base64 PNG."""
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(report.title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(report.title)}</h1>",
        "<nav><ol>"
        + "".join(f'<li><a href="#{s.id}">{html.escape(s.title)}</a></li>' for s in report.sections)
        + "</ol></nav>",
    ]
    for section in report.sections:
        out.append(f'<section id="{section.id}"><h2>{html.escape(section.title)}</h2>')
        gallery: list[str] = []
        for item in [*section.items, None]:
            if isinstance(item, FigureItem) and item.small:
                gallery.append(_img(item))
                continue
            if gallery:
                out.append('<div class="gallery">' + "".join(gallery) + "</div>")
                gallery = []
            if item is None:
                break
            if isinstance(item, TextItem):
                cls = ' class="missing"' if item.missing else ""
                out.append(f"<p{cls}>{html.escape(item.text)}</p>")
            elif isinstance(item, FigureItem):
                out.append(_img(item))
            else:
                table = tables.to_html(item.frame, item.id)
                caption = f"<caption>{html.escape(item.caption)}</caption>"
                out.append(table.replace("<thead>", caption + "<thead>", 1))
        out.append("</section>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def render_markdown(report: Report, figure_links: Mapping[str, str]) -> str:
    """The Markdown twin; ``figure_links[name]`` is the PNG's path relative to the Markdown file."""
    out = [f"# {report.title}", ""]
    out += [f"{i}. [{s.title}](#{s.id})" for i, s in enumerate(report.sections, 1)]
    for section in report.sections:
        out += ["", f'<a id="{section.id}"></a>', "", f"## {section.title}", ""]
        for item in section.items:
            if isinstance(item, TextItem):
                out += [f"> **missing:** {item.text}" if item.missing else item.text, ""]
            elif isinstance(item, FigureItem):
                link = figure_links.get(item.name, f"{item.name}.png")
                out += [f"![{item.caption}]({link})", "", f"*{item.caption}*", ""]
            else:
                out += [f"**{item.caption}**", "", tables.to_markdown(item.frame), ""]
    return "\n".join(out).rstrip() + "\n"
