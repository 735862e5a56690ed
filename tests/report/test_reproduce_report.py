"""The HTML report of ``agvtrack reproduce``: its contents, and how it reads in a real browser.

The browser half drives Debian's headless Chromium with selenium; it is skipped with a message
where Chromium, chromedriver or selenium is missing.
"""

from __future__ import annotations

import re
import shutil
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from agvtrack import workers
from agvtrack.experiments.paper import CONTROLLERS, METRIC_KEYS, ExperimentConfig, run_experiment
from agvtrack.report.html import png_size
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
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")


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
        assert float(rows[name][column]) == pytest.approx(100 * rms, rel=1e-3), name


def test_online_and_closed_loop_summaries_are_tables_not_json(report) -> None:
    result, folder = report
    html = (folder / "report.html").read_text(encoding="utf-8")
    assert '{"' not in html.split("<pre>")[0], "no raw JSON outside the configuration block"
    tables = _tables(folder)
    online = next(t for t in tables if t["caption"].startswith("Online LM of nn_online"))
    summary = result.metrics["online"]
    assert online["caption"].endswith(f"{summary['updates']} updates")
    heading = next(r for r in online["rows"] if r[0] == "heading")
    assert float(heading[1]) == pytest.approx(100 * summary["heading"]["accepted_fraction"])
    assert float(heading[4]) == pytest.approx(summary["heading"]["window_mse_last"], rel=1e-3)
    closed = next(t for t in tables if t["header"][0] == "closed-loop LM")
    values = {row[0]: row[1] for row in closed["rows"]}
    assert int(values["LM iterations"]) == result.closed_loop["iterations"]
    assert float(values["cost ½‖r‖², last"]) == pytest.approx(
        result.closed_loop["cost"][-1], rel=1e-3
    )


def test_wide_figures_are_marked_from_their_png_size(report) -> None:
    _, folder = report
    html = (folder / "report.html").read_text(encoding="utf-8")
    for match in re.finditer(r"<figure( class='wide')?><a href='([^']+)'", html):
        width, height = png_size(folder / match.group(2))
        assert bool(match.group(1)) == (width >= 1.6 * height), match.group(2)


def test_figures_drawn_in_a_second_process_are_the_serial_ones(report, tmp_path, monkeypatch):
    result, folder = report
    monkeypatch.setattr(workers, "second_core_free", lambda: False)
    write_outputs(result, tmp_path)
    pngs = sorted(p.name for p in folder.glob("*.png"))
    assert pngs == sorted(p.name for p in tmp_path.glob("*.png")) and len(pngs) >= 17
    for name in pngs:
        assert (folder / name).read_bytes() == (tmp_path / name).read_bytes(), name


def _browser_or_skip():
    if not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()):
        pytest.skip(f"browser test needs Debian's chromium and chromedriver ({CHROMIUM})")
    webdriver = pytest.importorskip(
        "selenium.webdriver", reason="browser test needs selenium (pip install selenium)"
    )
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--window-size=1280,900",
    ):
        options.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="agvtrack-chromium-")
    options.add_argument(f"--user-data-dir={profile}")
    options.binary_location = str(CHROMIUM)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    return driver, profile


def test_report_reads_well_in_chromium_at_1280_px(report) -> None:
    _, folder = report
    driver, profile = _browser_or_skip()
    try:
        driver.set_window_size(1280, 900)
        driver.get((folder / "report.html").as_uri())
        driver.execute_script("window.scrollTo(0, document.body.scrollHeight)")
        images = driver.execute_script(
            "return Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, "
            "i.naturalWidth])"
        )
        severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        client = driver.execute_script("return document.documentElement.clientWidth")
        scroll = driver.execute_script("return document.documentElement.scrollWidth")
        tables = driver.execute_script(
            "return Array.from(document.querySelectorAll('.table-wrap')).map("
            "w => [w.scrollWidth, w.clientWidth])"
        )
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
    assert severe == [], severe
    assert len(images) >= 17
    broken = [src for src, complete, width in images if not (complete and width > 0)]
    assert broken == []
    assert 1200 <= client <= 1280
    assert scroll <= client, f"horizontal scroll: {scroll} px of content in {client} px"
    # no table needs its own scroll bar either
    assert all(inner <= outer for inner, outer in tables), tables


def test_table_cells_of_numbers_and_intervals_align_as_numbers_and_prose_as_text():
    from agvtrack.report.html import _cell_html

    # a long "mean ± half-width" is still a number; a long label or sentence is text
    for numeric in ("18.28 ± 0.049", "3902 ± 2.6e+02", "0.008655 ± 0.0023", "1.5e-05"):
        assert _cell_html(numeric) == f"<td>{numeric}</td>", numeric
    for text in ("pure_pursuit_pos", "a longer sentence here", "12 ± three hundred"):
        assert _cell_html(text).startswith("<td class='text'>"), text
