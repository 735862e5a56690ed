"""The HTML report of ``agvtrack reproduce``: its contents, and how it reads in a real browser.

The browser half drives Debian's headless Chromium with selenium at 1280 and 1920 px (the
``browser`` fixture of conftest.py); it is skipped with a message where Chromium, chromedriver or
selenium is missing.
"""

from __future__ import annotations

import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from agvtrack import workers
from agvtrack.experiments.paper import CONTROLLERS, METRIC_KEYS, ExperimentConfig, run_experiment
from agvtrack.report.html import parse_number
from agvtrack.report.reproduce import METRIC_COLUMNS, write_outputs

# slow: one end-to-end agvtrack reproduce run and its report
pytestmark = pytest.mark.slow

#: The paper's controllers, then the position-aware trackers reproduce adds by default.
COMPARED = (*CONTROLLERS, *ExperimentConfig().baselines)

TINY = {
    "duration": 3.0,
    "seed": 3,
    "data": {"duration": 3.0, "members_per_reference": 2, "stride": 1},
    "closed_loop": {"iterations": 1, "max_nfev": 2},
    "online": {"undertrained_epochs": 1},
}


class _Tables(HTMLParser):
    """Header rows and body rows of every table of a document, cells as text."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[dict[str, list]] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):  # noqa: ANN001
        if tag == "table":
            self.tables.append({"caption": "", "header": [], "rows": []})
        elif tag == "tr":
            self.tables[-1]["rows"].append([])
        elif tag in ("td", "th", "caption"):
            self._cell = []

    def handle_data(self, data):  # noqa: ANN001
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag):  # noqa: ANN001
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1]["rows"][-1].append("".join(self._cell))
        elif tag == "caption" and self._cell is not None:
            self.tables[-1]["caption"] = "".join(self._cell)
        if tag in ("td", "th", "caption"):
            self._cell = None


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    result = run_experiment(ExperimentConfig.model_validate(TINY))
    folder = tmp_path_factory.mktemp("reproduce_report")
    write_outputs(result, folder)
    return result, folder


def _tables(folder: Path) -> list[dict[str, list]]:
    parser = _Tables()
    parser.feed((folder / "report.html").read_text(encoding="utf-8"))
    for table in parser.tables:
        table["header"] = table["rows"].pop(0)
    return parser.tables


def test_metric_table_has_units_and_positions_in_cm(report) -> None:
    result, folder = report
    table = next(t for t in _tables(folder) if t["header"][0] == "controller")
    header = table["header"]
    assert header[1:-1] == [label for label, _ in METRIC_COLUMNS.values()]
    assert set(METRIC_COLUMNS) == set(METRIC_KEYS)
    assert all(re.search(r"\[[^\]]+\]$", h) for h in header[1:-1]), header
    # one unit per quantity: every position metric in cm, none in m
    assert [h for h in header if "position" in h] == [
        "position RMSE [cm]",
        "final position error [cm]",
    ]
    rows = {row[0]: row for row in table["rows"]}
    assert list(rows) == list(COMPARED)
    column = header.index("position RMSE [cm]")
    for name in COMPARED:
        run = result.results[name]
        rms = np.sqrt(np.trapezoid(run.position_error[0] ** 2, run.t) / (run.t[-1] - run.t[0]))
        assert parse_number(rows[name][column]) == pytest.approx(100 * rms, rel=1e-3), name


def test_online_and_closed_loop_summaries_are_tables_not_json(report) -> None:
    result, folder = report
    html = (folder / "report.html").read_text(encoding="utf-8")
    # no raw JSON anywhere: the configuration and the versions are tables too
    assert '{"' not in html and "<pre>" not in html
    captions = [t["caption"] for t in _tables(folder)]
    assert "Settings" in captions and "Versions" in captions
    tables = _tables(folder)
    online = next(t for t in tables if t["caption"].startswith("Online LM of nn_online"))
    summary = result.metrics["online"]
    assert online["caption"].endswith(f"{summary['updates']} updates")
    heading = next(r for r in online["rows"] if r[0] == "heading")
    assert parse_number(heading[1]) == pytest.approx(100 * summary["heading"]["accepted_fraction"])
    assert parse_number(heading[4]) == pytest.approx(
        summary["heading"]["window_mse_last"], rel=1e-3
    )
    closed = next(t for t in tables if t["header"][0] == "closed-loop LM")
    values = {row[0]: row[1] for row in closed["rows"]}
    assert int(values["LM iterations"]) == result.closed_loop["iterations"]
    assert parse_number(values["cost ½‖r‖², last"]) == pytest.approx(
        result.closed_loop["cost"][-1], rel=1e-3
    )


def test_wide_figures_and_figures_too_fine_for_half_the_page_are_shown_across(report) -> None:
    from PIL import Image

    from agvtrack.report.html import HALF_FIGURE_PX, SMALLEST_TEXT_KEY

    _, folder = report
    html = (folder / "report.html").read_text(encoding="utf-8")
    for match in re.finditer(r"<figure( class='wide')?><a href='([^']+)'", html):
        with Image.open(folder / match.group(2)) as image:
            image.load()
            width, height = image.size
            points, dpi = float(image.text[SMALLEST_TEXT_KEY]), image.info["dpi"][0]
        at_half_width = points * dpi / 72 * min(1.0, HALF_FIGURE_PX / width)
        expected = width >= 1.6 * height or at_half_width < 9.0
        assert bool(match.group(1)) == expected, match.group(2)


def test_figures_drawn_in_a_second_process_are_the_serial_ones(report, tmp_path, monkeypatch):
    result, folder = report
    monkeypatch.setattr(workers, "second_core_free", lambda: False)
    write_outputs(result, tmp_path)
    pngs = sorted(p.name for p in folder.glob("*.png"))
    assert pngs == sorted(p.name for p in tmp_path.glob("*.png")) and len(pngs) >= 17
    for name in pngs:
        assert (folder / name).read_bytes() == (tmp_path / name).read_bytes(), name


@pytest.mark.parametrize("width", [1280, 1920])
def test_report_reads_well_in_chromium(report, page_reader, width) -> None:
    _, folder = report
    page = page_reader(folder / "report.html", width, screenshot="reproduce")
    assert page.severe_console == [], page.severe_console
    assert len(page.images) >= 17
    broken = [src for src, loaded, natural, *_ in page.images if not (loaded and natural > 0)]
    assert broken == []
    assert width - 80 <= page.client_width <= width
    assert page.scroll_width <= page.client_width, "horizontal scroll of the whole page"
    # no text below 9 px, in the HTML and inside the figures as the page shows them
    assert page.small_html_text() == []
    assert page.small_figure_text() == []
    # no table cut, and none needs its own scroll bar either
    assert page.cut_tables() == []
    assert all(width <= client + 0.5 for width, client, *_ in page.tables), page.tables


def test_table_cells_of_numbers_and_intervals_align_as_numbers_and_prose_as_text():
    from agvtrack.report.html import _cell_html

    # a long "mean ± half-width" is still a number; a long label or sentence is text
    for numeric in ("18.28 ± 0.049", "3902 ± 2.6e+02", "0.008655 ± 0.0023", "1.5e-05"):
        assert _cell_html(numeric) == f"<td>{numeric}</td>", numeric
    for text in ("pure_pursuit_pos", "a longer sentence here", "12 ± three hundred"):
        assert _cell_html(text).startswith("<td class='text'>"), text


def test_numbers_read_as_written_by_hand_and_parse_back():
    from agvtrack.report.html import _cell_html, format_number

    cases = {
        11.94: "11.94",
        0.02012: "0.02012",
        1.903e-13: "1.903 × 10⁻¹³",
        47331.2: "47331",
        2.5e7: "2.500 × 10⁷",
        -0.0: "0",
        -3.2e-9: "-3.200 × 10⁻⁹",
    }
    for value, text in cases.items():
        assert format_number(value) == text, value
        assert parse_number(text) == pytest.approx(value, rel=1e-3, abs=0), text
    assert "e" not in "".join(format_number(v) for v in np.geomspace(1e-15, 1e15, 61))
    assert _cell_html(format_number(1.903e-13)) == "<td>1.903 × 10⁻¹³</td>"  # aligned as a number
    assert _cell_html("0.5", strong=True) == "<td><strong>0.5</strong></td>"
    with pytest.raises(ValueError):
        parse_number("about 3")


def test_relative_changes_never_read_minus_zero():
    from agvtrack.report.reproduce import relative_change

    assert relative_change(1.0000001, 1.0) == "0.00 %"
    assert relative_change(0.9999999, 1.0) == "0.00 %"
    assert relative_change(0.99, 1.0) == "-1.00 %"
    assert relative_change(1.0125, 1.0) == "+1.25 %"


def test_the_configuration_is_a_table_with_units_from_the_field_descriptions():
    from agvtrack.report.reproduce import config_rows

    rows = {row[0]: row[1:] for row in config_rows(ExperimentConfig.model_validate(TINY))}
    assert rows["duration"] == ["3", "s", "circle run (paper: 40)"]
    assert rows["data.duration"][:2] == ["3", "s"]
    assert rows["voltage_limit"][:2] == ["24", "V"]
    assert rows["data.offset_scale"][0] == "0.1, 0.1, 0.3"
    assert rows["training.goal"][:2] == ["1 × 10⁻⁵", "V²"]  # every digit given, no 1.00000
    assert rows["closed_loop.duration"][0] == "none"
    assert rows["closed_loop.enabled"][0] == "yes"
    assert set(rows) >= {"seed", "training.max_fail", "online.window", "closed_loop.max_nfev"}
