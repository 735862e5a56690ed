"""A self-contained HTML report: sections of text, tables and PNG figures.

Figures are referenced by relative path (they sit beside ``report.html`` in the run folder), so
the folder can be zipped, copied or served as it is.
"""

from __future__ import annotations

import html
import math
import re
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from agvtrack.io import atomic_write_text

STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1180px; margin: 2em auto; padding: 0 1em;
       color: #1d1d1f; line-height: 1.45; }
h1 { border-bottom: 2px solid #ccc; padding-bottom: .3em; }
h2 { margin-top: 2em; border-bottom: 1px solid #ddd; }
.table-wrap { max-width: 100%; overflow-x: auto; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
caption { text-align: left; font-weight: 600; padding-bottom: .3em; }
th, td { border: 1px solid #ccc; padding: .3em .5em; text-align: right; }
th { background: #f3f3f3; vertical-align: bottom; max-width: 9em; }
td { font-variant-numeric: tabular-nums; white-space: nowrap; }
td.text { text-align: left; white-space: normal; }
td:first-child, th:first-child { text-align: left; }
figure { display: inline-block; margin: .5em; vertical-align: top; width: calc(50% - 1.2em); }
figure.wide { display: block; width: auto; max-width: 100%; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: .85em; color: #555; }
pre { background: #f7f7f7; padding: .8em; overflow-x: auto; font-size: .85em; }
.note { background: #fff8e1; border-left: 4px solid #f0c040; padding: .5em 1em; }
"""


@dataclass
class Table:
    """A table: header row and body rows (cells already formatted as strings or numbers).

    ``emphasis`` holds the ``(row, column)`` indices of body cells shown in bold (the best
    value of a column, say), rows counted from 0 after the header.
    """

    header: Sequence[str]
    rows: Sequence[Sequence[object]]
    caption: str = ""
    emphasis: Collection[tuple[int, int]] = ()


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


_SUPERSCRIPT = str.maketrans("0123456789-+", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺")


def format_number(value: object, digits: int = 4) -> str:
    """A number for a table or a sentence, to ``digits`` significant digits.

    From 0.001 to 99 999 as a decimal (``11.94``, ``0.02012``), otherwise as a power of ten
    written as people write it (``1.903 × 10⁻¹³``, not ``1.903e-13``); zero, signed or not, as
    ``0``; ``None`` as an en dash; anything else as its escaped text.
    """
    if value is None:
        return "–"
    if isinstance(value, bool) or not isinstance(value, int | float):
        return html.escape(str(value))
    if value == 0:
        return "0"
    if not math.isfinite(value):
        return "∞" if value > 0 else ("−∞" if value < 0 else "NaN")
    if 1e-3 <= abs(value) < 1e5:
        whole = abs(value) >= 10**digits - 0.5  # 47331, not 4.733e+04
        return f"{value:.0f}" if whole else f"{value:.{digits}g}"
    mantissa, exponent = f"{value:.{digits - 1}e}".split("e")
    return f"{mantissa} × 10{str(int(exponent)).translate(_SUPERSCRIPT)}"


def parse_number(text: str) -> float:
    """The number :func:`format_number` wrote (``"1.903 × 10⁻¹³"``, ``"11.94"``, ``"0"``).

    Raises
    ------
    ValueError
        If ``text`` is not such a number.
    """
    mantissa, times, power = str(text).partition(" × 10")
    if not times:
        return float(mantissa)
    digits = power.translate(
        {ord(c): d for c, d in zip("⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺", "0123456789-+", strict=True)}
    )
    return float(f"{mantissa}e{int(digits)}")


#: A table cell written as a number, or as "mean ± half-width": aligned as a number.
_NUMERIC_CELL = re.compile(
    r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+| × 10[⁻⁺]?[⁰¹²³⁴⁵⁶⁷⁸⁹]+)?"
    r"( ± (\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)?"
)


def _cell_html(cell: object, strong: bool = False) -> str:
    if isinstance(cell, str) and len(cell) > 12 and not _NUMERIC_CELL.fullmatch(cell):
        css, text = " class='text'", html.escape(cell)
    else:
        css, text = "", format_number(cell)
    return f"<td{css}><strong>{text}</strong></td>" if strong else f"<td{css}>{text}</td>"


def _table_html(table: Table) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in table.header)
    emphasis = set(table.emphasis)
    body = "".join(
        "<tr>"
        + "".join(_cell_html(cell, (i, j) in emphasis) for j, cell in enumerate(row))
        + "</tr>"
        for i, row in enumerate(table.rows)
    )
    caption = f"<caption>{html.escape(table.caption)}</caption>" if table.caption else ""
    return f"<div class='table-wrap'><table>{caption}<tr>{head}</tr>{body}</table></div>"


#: A figure at least this much wider than tall is shown across the page.
WIDE_ASPECT = 1.6
#: The page's content width [CSS px] (``body``'s ``max-width`` in :data:`STYLE`; the same from
#: a 1280 px window up).
CONTENT_WIDTH_PX = 1180
#: The width a figure shown two per row gets [CSS px]: ``calc(50% - 1.2em)`` of 16 px text.
HALF_FIGURE_PX = CONTENT_WIDTH_PX / 2 - 1.2 * 16
#: The smallest text a reader should meet [CSS px].
MIN_TEXT_PX = 9.0
#: Key of the PNG text chunk :func:`agvtrack.report.figures.save_figure` writes: the size of
#: the figure's smallest text [pt].
SMALLEST_TEXT_KEY = "Smallest text [pt]"


def png_size(path: str | Path) -> tuple[int, int] | None:
    """Width and height [pixel] of a PNG file from its header, or ``None`` if it is not a PNG."""
    with open(path, "rb") as handle:
        head = handle.read(24)
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def png_chunks(path: str | Path) -> dict[str, list[bytes]]:
    """The ancillary chunks before the image data of a PNG file, by type (``tEXt``, ``pHYs``)."""
    chunks: dict[str, list[bytes]] = {}
    with open(path, "rb") as handle:
        if handle.read(8) != b"\x89PNG\r\n\x1a\n":
            return chunks
        while True:
            head = handle.read(8)
            if len(head) < 8:
                return chunks
            length, kind = int.from_bytes(head[:4], "big"), head[4:].decode("latin-1")
            if kind in ("IDAT", "IEND"):
                return chunks
            chunks.setdefault(kind, []).append(handle.read(length))
            handle.read(4)  # CRC


def figure_text_px(path: str | Path, shown_width: float) -> float | None:
    """The smallest text of a figure saved by :func:`agvtrack.report.figures.save_figure` when
    the PNG is shown ``shown_width`` CSS px wide [CSS px]; ``None`` if the file does not say.
    """
    chunks = png_chunks(path)
    text = dict(
        chunk.decode("latin-1").split("\0", 1) for chunk in chunks.get("tEXt", []) if b"\0" in chunk
    )
    size = png_size(path)
    if SMALLEST_TEXT_KEY not in text or size is None or not chunks.get("pHYs"):
        return None
    phys = chunks["pHYs"][0]
    dots_per_metre = int.from_bytes(phys[:4], "big")
    dpi = dots_per_metre * 0.0254 if phys[8:9] == b"\x01" else 72.0
    return float(text[SMALLEST_TEXT_KEY]) * dpi / 72.0 * min(1.0, shown_width / size[0])


def shown_across(path: str | Path) -> bool:
    """Whether the report shows a figure across the page: it is wide (:data:`WIDE_ASPECT`), or
    its smallest text would read below :data:`MIN_TEXT_PX` two per row."""
    size = png_size(path)
    if size is None:
        return False
    if size[0] >= WIDE_ASPECT * size[1]:
        return True
    smallest = figure_text_px(path, HALF_FIGURE_PX)
    return smallest is not None and smallest < MIN_TEXT_PX


def render(
    title: str,
    sections: Sequence[Section],
    meta: Mapping[str, str] | None = None,
    wide: Collection[str] = (),
) -> str:
    """Render the report as an HTML document string.

    Figures whose path is in ``wide`` are shown across the page, the others two per row.
    """
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        "<link rel='icon' href='data:,'>",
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
            css = " class='wide'" if path in wide else ""
            parts.append(
                f"<figure{css}><a href='{html.escape(path)}'><img src='{html.escape(path)}' "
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
    wide = set()
    for section in sections:
        for figure, _ in section.figures:
            if not (path.parent / figure).is_file():
                raise FileNotFoundError(f"report figure {figure} is missing in {path.parent}")
            if shown_across(path.parent / figure):
                wide.add(figure)
    return atomic_write_text(path, render(title, sections, meta, wide))
