"""A self-contained HTML report: sections of text, tables and PNG figures.

Figures are referenced by relative path (they sit beside ``report.html`` in the run folder), so
the folder can be zipped, copied or served as it is.
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from agvtrack.io import atomic_write_text

STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em;
       color: #1d1d1f; line-height: 1.45; }
h1 { border-bottom: 2px solid #ccc; padding-bottom: .3em; }
h2 { margin-top: 2em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: .3em .6em; text-align: right; }
th { background: #f3f3f3; } td:first-child, th:first-child { text-align: left; }
figure { display: inline-block; margin: .5em; vertical-align: top; }
figure img { max-width: 520px; border: 1px solid #eee; }
figcaption { font-size: .85em; color: #555; max-width: 520px; }
pre { background: #f7f7f7; padding: .8em; overflow-x: auto; font-size: .85em; }
.note { background: #fff8e1; border-left: 4px solid #f0c040; padding: .5em 1em; }
"""


@dataclass
class Table:
    """A table: header row and body rows (cells already formatted as strings or numbers)."""

    header: Sequence[str]
    rows: Sequence[Sequence[object]]
    caption: str = ""


@dataclass
class Section:
    """One report section.

    Attributes
    ----------
    title : str
    paragraphs : list of str
        Plain text paragraphs (escaped); a paragraph starting with ``"NOTE:"`` is highlighted.
    tables : list of Table
    figures : list of (path, caption)
        PNG paths relative to the report folder.
    preformatted : str
        Text shown verbatim (configurations, versions).
    """

    title: str
    paragraphs: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[tuple[str, str]] = field(default_factory=list)
    preformatted: str = ""


def format_number(value: object, digits: int = 4) -> str:
    """Format numbers compactly for tables (``None`` as an en dash)."""
    if value is None:
        return "–"
    if isinstance(value, bool) or not isinstance(value, int | float):
        return html.escape(str(value))
    if value == 0 or 1e-3 <= abs(value) < 1e5:
        return f"{value:.{digits}g}"
    return f"{value:.{digits - 1}e}"


def _table_html(table: Table) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in table.header)
    body = "".join(
        "<tr>" + "".join(f"<td>{format_number(cell)}</td>" for cell in row) + "</tr>"
        for row in table.rows
    )
    caption = f"<caption>{html.escape(table.caption)}</caption>" if table.caption else ""
    return f"<table>{caption}<tr>{head}</tr>{body}</table>"


def render(title: str, sections: Sequence[Section], meta: Mapping[str, str] | None = None) -> str:
    """Render the report as an HTML document string."""
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    if meta:
        parts.append(
            "<p>"
            + " · ".join(f"{html.escape(k)}: {html.escape(v)}" for k, v in meta.items())
            + "</p>"
        )
    for section in sections:
        parts.append(f"<h2>{html.escape(section.title)}</h2>")
        for paragraph in section.paragraphs:
            if paragraph.startswith("NOTE:"):
                parts.append(f"<p class='note'>{html.escape(paragraph[5:].strip())}</p>")
            else:
                parts.append(f"<p>{html.escape(paragraph)}</p>")
        parts.extend(_table_html(table) for table in section.tables)
        for path, caption in section.figures:
            parts.append(
                f"<figure><a href='{html.escape(path)}'><img src='{html.escape(path)}' "
                f"alt='{html.escape(caption)}'></a><figcaption>{html.escape(caption)}"
                "</figcaption></figure>"
            )
        if section.preformatted:
            parts.append(f"<pre>{html.escape(section.preformatted)}</pre>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report(
    path: str | Path,
    title: str,
    sections: Sequence[Section],
    meta: Mapping[str, str] | None = None,
) -> Path:
    """Write the report to ``path`` atomically and check every figure it links exists.

    Raises
    ------
    FileNotFoundError
        If a figure path does not exist beside the report.
    """
    path = Path(path)
    for section in sections:
        for figure, _ in section.figures:
            if not (path.parent / figure).is_file():
                raise FileNotFoundError(f"report figure {figure} is missing in {path.parent}")
    return atomic_write_text(path, render(title, sections, meta))
