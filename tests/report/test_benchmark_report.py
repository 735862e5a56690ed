"""The benchmark report: styles, legible numbers and fonts, the Pareto front, the targets table."""

import re
from dataclasses import replace
from html.parser import HTMLParser

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

from agvtrack.experiments.benchmark import (
    DEFAULT_CONTROLLERS,
    METRICS,
    POSITION_SELECTED,
    BenchmarkResult,
    leaderboard,
    leaderboard_markdown,
    pareto_front,
    pooled_objectives,
)
from agvtrack.experiments.suites import EVALUATION_SUITE
from agvtrack.report.benchmark import (
    _styles,
    format_statistic,
    format_value,
    plot_accuracy_effort,
    write_benchmark_report,
)


def test_every_default_controller_has_its_own_colour_or_its_baselines_drawn_apart():
    styles = _styles(DEFAULT_CONTROLLERS)
    plain = [label for label in DEFAULT_CONTROLLERS if label not in POSITION_SELECTED]
    colours = [styles[label]["color"] for label in plain]
    assert len(set(colours)) == len(plain)
    assert not any(styles[label]["variant"] for label in plain)
    for label, base in POSITION_SELECTED.items():
        assert styles[label]["color"] == styles[base]["color"] and styles[label]["variant"]


#: "-0", "-0.00", "−0.0" (not "-0.0056")
NEGATIVE_ZERO = re.compile(r"[-−]0(\.0*)?(?![\d.])")


def _synthetic_result(
    labels=DEFAULT_CONTROLLERS, seeds: int = 3, scenarios: tuple[int, ...] = (0, 2)
) -> BenchmarkResult:
    """Every default controller on some evaluation scenarios (by index; default two), metrics
    drawn at realistic scales."""
    rng = np.random.default_rng(7)
    suite = tuple(replace(EVALUATION_SUITE[k], seeds=seeds) for k in scenarios)
    scale = {
        "position_rmse": 0.02,
        "late_position_rmse": 0.002,
        "max_position_error": 0.08,
        "recovery_time": 4.0,
        "cross_track_rmse": 0.01,
        "heading_rmse": 0.05,
        "speed_rmse": 0.03,
        "position_final": 0.005,
        "control_energy": 800.0,
        "voltage_tv_per_s": 100.0,
        "saturated_share": 0.05,
        "compute_us": 200.0,
        "compute_per_second_us": 20_000.0,
        "diverged": 0.0,
    }
    t = np.linspace(0.0, 4.0, 41)
    metrics, series = {}, {}
    for sc in suite:
        metrics[sc.name], series[sc.name] = {}, {}
        for label in labels:
            runs = {m: scale[m] * rng.uniform(0.3, 3.0, seeds) for m in METRICS}
            runs["diverged"] = np.zeros(seeds)
            runs["saturated_share"][0] = -0.0  # a share of exactly zero, signed
            metrics[sc.name][label] = runs
            error = 0.05 * np.exp(-t)[None] * rng.uniform(0.5, 1.5, (seeds, 1))
            xy = np.stack((np.cos(t / 4), np.sin(t / 4)), -1)
            series[sc.name][label] = {
                "t": t,
                "position_error": error,
                "xy": np.repeat(xy[None], seeds, 0),
                "reference_xy": xy,
            }
    # a deterministic-looking metric whose seeds differ by rounding only
    metrics[suite[0].name]["pid"]["compute_us"] = 150.0 + np.array([0.0, 1e-12, -1e-12])
    info = {
        "voltage_limit": 24.0,
        "runaway_distance": 2.0,
        "sample_times": {label: (0.05 if label == "nmpc" else 0.01) for label in labels},
    }
    tables = {label: {"name": label} for label in labels}
    return BenchmarkResult(suite, tables, metrics, series, info)


def test_format_value_shows_three_digits_without_exponents_or_negative_zero():
    for value in (-0.0, -1e-12, 1.033e-12, 4.9e-4, -4.9e-4):
        assert format_value(value) == "0"
    cases = {0.02482: "0.0248", 5e-4: "0.0005", 12.345: "12.3", 999.4: "999", 19530.2: "19530"}
    for value, text in cases.items():
        assert format_value(value) == text
    for value in np.geomspace(5e-4, 1e7, 200) * np.array([1, -1] * 100):
        text = format_value(value)
        assert "e" not in text and not NEGATIVE_ZERO.search(text), (value, text)
        assert float(text) == pytest.approx(value, rel=5e-3, abs=1e-9), (value, text)
    assert format_value(None) == "–" and format_value(float("inf")) == "∞"


def test_statistics_show_in_the_units_an_engineer_reads():
    assert format_statistic({"mean": 0.0248, "half_width": 0.0031}, "m") == ("24.8 ± 3.1", "mm")
    assert format_statistic({"mean": 0.1, "half_width": None}, "1") == ("10", "%")
    assert format_statistic({"mean": -0.0, "half_width": 0.0}, "1") == ("0", "%")
    # a half-width of rounding noise is left out rather than shown as ± 1.03e-12
    assert format_statistic({"mean": 150.0, "half_width": 1.033e-12}, "µs") == ("150", "µs")
    assert format_statistic({"mean": 19530.0, "half_width": 120.0}, "µs/s") == (
        "19.5 ± 0.12",
        "ms/s",
    )


def test_accuracy_plot_rings_the_pooled_pareto_front_and_reads_at_9_pt_or_more():
    result = _synthetic_result()
    fig = plot_accuracy_effort(result)
    ax = fig.axes[0]
    points = {label: pooled_objectives(result, label) for label in result.controllers}
    front = pareto_front({label: list(p.values()) for label, p in points.items()})
    assert 0 < len(front) < len(points)
    rings = [c for c in ax.collections if c.get_label().startswith("Pareto front")]
    assert len(rings) == 1
    expected = [[points[k]["voltage_tv_per_s"], 1e3 * points[k]["position_rmse"]] for k in front]
    np.testing.assert_allclose(rings[0].get_offsets(), expected)
    FigureCanvasAgg(fig).draw()
    small = [
        (t.get_text(), t.get_fontsize())
        for t in fig.findobj(Text)
        if t.get_visible() and t.get_text() and t.get_fontsize() < 9
    ]
    assert small == []
    labels = [t.get_text() for t in ax.get_xticklabels() + ax.get_yticklabels()]
    assert not any("10^" in text or "times" in text for text in labels), labels


class _Tables(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tables: list[dict] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):  # noqa: ANN001
        if tag == "table":
            self.tables.append({"caption": "", "rows": []})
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
    result = _synthetic_result()
    board = leaderboard(result)
    folder = tmp_path_factory.mktemp("benchmark_report")
    write_benchmark_report(folder, result, board)
    return board, folder


def test_report_holds_the_targets_table_and_the_pareto_marks(report):
    board, folder = report
    parser = _Tables()
    parser.feed((folder / "report.html").read_text())
    by_caption = {t["caption"]: t["rows"] for t in parser.tables}
    assert board["headline"] == "nn_preview"  # the second tracker, raced by default
    targets = by_caption["Targets of the learned tracker (nn_preview) on this suite"]
    assert targets[0] == ["target", "measured", "threshold", "status"]
    assert len(targets) == 1 + len(board["tracker_targets"])
    statuses = {"holds", "MISSED", "not measured"}
    assert all(row[3] in statuses for row in targets[1:])
    for name, entry in board["scenarios"].items():
        rows = by_caption[name]
        assert rows[0][-1] == "Pareto front" and rows[0][1] == "position RMSE [mm]"
        marked = [row[0] for row in rows[1:] if row[-1] == "●"]
        assert marked == entry["pareto_front"]
    cells = [cell for table in parser.tables for row in table["rows"][1:] for cell in row]
    assert not [c for c in cells if re.search(r"\d[eE][-+]?\d", c) or NEGATIVE_ZERO.search(c)]


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    """The report of every default controller on the whole evaluation suite (17 scenarios:
    the widest figures and the longest tables a benchmark run writes)."""
    result = _synthetic_result(seeds=2, scenarios=tuple(range(len(EVALUATION_SUITE))))
    folder = tmp_path_factory.mktemp("full_benchmark_report")
    write_benchmark_report(folder, result, leaderboard(result))
    return folder


@pytest.mark.slow
@pytest.mark.parametrize("width", [1280, 1920])
def test_report_reads_well_in_chromium(full_report, page_reader, width):
    folder = full_report
    page = page_reader(folder / "report.html", width, screenshot="benchmark")
    assert len(page.images) == 4
    assert all(loaded and natural > 0 for _, loaded, natural, *_ in page.images)
    assert page.scroll_width <= page.client_width
    assert page.small_html_text() == []
    assert page.small_figure_text() == []
    assert page.cut_tables() == []


def test_report_says_its_targets_in_words_and_marks_each_columns_best(report):
    board, folder = report
    html = (folder / "report.html").read_text()
    for key in board["targets"]:
        assert key not in html, key  # no raw identifier such as never_diverges: holds
    assert "MISSED" not in re.sub(r"<td[^>]*>MISSED</td>", "", html)  # a status cell only
    parser = _Tables()
    parser.feed(html)
    headline = next(t for t in parser.tables if t["caption"].startswith("Headline targets"))
    assert headline["rows"][0] == ["target", "measured", "status"]
    assert len(headline["rows"]) == 1 + len(board["targets"])
    assert all(row[0].startswith(board["headline"]) for row in headline["rows"][1:])
    assert "--quick" not in html  # a full run has no --quick note
    # the best (lowest) mean of each column is bold: check position RMSE of every scenario
    for name, entry in board["scenarios"].items():
        means = {label: v["position_rmse"]["mean"] for label, v in entry["metrics"].items()}
        best = min(means, key=means.__getitem__)
        table = html.split(f"<caption>{name}</caption>")[1].split("</table>")[0]
        row = next(r for r in table.split("<tr>") if r.startswith(f"<td>{best}</td>"))
        assert row.split("</td>")[1].startswith("<td><strong>"), row
        bold_rows = [r for r in table.split("<tr>")[2:] if "<td><strong>" in r.split("</td>")[1]]
        assert len(bold_rows) == 1


def test_the_markdown_leaderboard_says_its_targets_in_the_words_of_the_report(report):
    board, folder = report
    text = leaderboard_markdown(board)
    for key in board["targets"]:
        assert key not in text, key  # no raw identifier such as never_diverges: MISSED
    assert "MISSED" not in re.sub(r"\| MISSED \|$", "", text, flags=re.MULTILINE)
    parser = _Tables()
    parser.feed((folder / "report.html").read_text())
    html_rows = {
        t["caption"]: t["rows"][1:]
        for t in parser.tables
        if t["caption"].startswith(("Headline targets", "Targets of"))
    }
    assert len(html_rows) == 2
    lines = text.splitlines()
    for rows in html_rows.values():
        for row in rows:  # the same sentence, measured value, threshold and status
            assert "| " + " | ".join(row) + " |" in lines, row
    assert not [c for c in text.split("## Headline")[1].split("|") if re.search(r"\d[eE]-", c)]
    assert "--quick" not in text


def test_a_quick_run_says_it_is_not_held_to_the_targets(tmp_path):
    result = _synthetic_result()
    result.info["quick"] = True
    write_benchmark_report(tmp_path, result, leaderboard(result))
    html = (tmp_path / "report.html").read_text()
    assert html.count("a --quick run") == 2 and "not held to the targets" in html
    text = leaderboard_markdown(leaderboard(result))
    assert text.count("a --quick run") == 2 and "not held to the targets" in text


def test_path_panels_have_axes_with_units():
    from agvtrack.report.benchmark import plot_error_bands, plot_paths

    result = _synthetic_result()
    for fig in (plot_paths(result), plot_error_bands(result)):
        for ax in fig.axes:
            assert re.search(r"\[\w+\]$", ax.get_xlabel()) and re.search(
                r"\[\w+\]$", ax.get_ylabel()
            )
    paths = plot_paths(result)
    labels = [t.get_text() for legend in paths.legends for t in legend.get_texts()]
    # the synthetic paths all coincide: every controller after the first says so
    assert labels[1] == "pid" and all(label.endswith("(= pid)") for label in labels[2:])
