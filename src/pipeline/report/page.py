"""The page: its items (text, figures, tables) in sections, and their markup as HTML and Markdown.

A :class:`Report` is a list of :class:`Section` of :data:`Item`; :func:`render_html` makes one
self-contained page of it (images as ``data:image/png;base64`` URIs, styles inline) and
:func:`render_markdown` its twin, whose images are links to the same PNGs written beside it.
Nothing here reads or writes a file.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping
from dataclasses import dataclass, field

import pandas as pd

from pipeline.report import tables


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
