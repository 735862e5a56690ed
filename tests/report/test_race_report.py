"""The HTML report of ``agvtrack race``: its figures record their smallest text, and the page
reads well in headless Chromium (the ``browser`` fixture of conftest.py skips where Chromium,
chromedriver or selenium is missing)."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.experiments.race import INITIALISATIONS, LEADERBOARD_HEADER
from agvtrack.report.figures import SMALLEST_TEXT_KEY
from agvtrack.report.html import HALF_FIGURE_PX, figure_text_px, png_chunks, shown_across
from agvtrack.report.race import write_race_report

OPTIMIZERS = ("lm", "adam", "cma", "ppo")
SEEDS = 5
CHECKPOINTS = 6
RUNS_PER_POLICY = 15


def _synthetic_payload() -> dict:
    """A race.json of the default race's shape (every optimiser, both starts, five seeds):
    learning curves that fall from about 5 cm, a ran-away seed, CPU times from 0.05 s to
    minutes (the symmetric-log axis over both its linear and its log range)."""
    rng = np.random.default_rng(3)
    steps = np.linspace(0.0, 6e5, CHECKPOINTS)
    conditions, final = {}, {}
    for condition in INITIALISATIONS:
        optimizers, evaluation = {}, {}
        for k, name in enumerate(OPTIMIZERS):
            runs = []
            for seed in range(SEEDS):
                rmse = 0.05 * np.exp(-steps / (2e5 * (k + 1))) * rng.uniform(0.8, 1.2) + 0.005
                if name == "ppo" and seed == 0:
                    rmse[-1] = np.inf  # a run that ran away at its last checkpoint
                cpu = 0.05 + steps / 6e5 * 10.0 ** (k + rng.uniform(0.0, 0.3))
                runs.append(
                    {
                        "seed": seed,
                        "sim_steps": steps.tolist(),
                        "steps_used": steps.tolist(),
                        "cpu_s": cpu.tolist(),
                        "holdout_rmse": [float(v) for v in rmse],
                    }
                )
            optimizers[name] = {"runs": runs}
            values = 0.012 * rng.lognormal(0.0, 0.4, RUNS_PER_POLICY)
            entry = {
                "position_rmse": values.tolist(),
                "median_position_rmse": float(np.median(values)),
                "interval_95": [float(np.quantile(values, 0.2)), float(np.quantile(values, 0.8))],
                "diverged": 0,
            }
            if name != "lm":
                entry["wilcoxon_against_lm"] = {"p_value": 0.0017}
                entry["win_rate_against_lm"] = 1 / 3
            evaluation[name] = entry
        conditions[condition] = {"optimizers": optimizers}
        final[condition] = {"runs_per_policy": RUNS_PER_POLICY, "optimizers": evaluation}
    return {
        "primary_initialisation": INITIALISATIONS[0],
        "settings": {"budget": 600000, "seeds": SEEDS},
        "conditions": conditions,
        "final_evaluation": final,
        "info": {"date": "2026-12-25 05:52 UTC", "command": "agvtrack race --seeds 5"},
    }


@pytest.fixture(scope="module")
def race_report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("race_report")
    write_race_report(folder, _synthetic_payload())
    return folder


def test_race_figures_record_their_smallest_text_readable_where_the_report_shows_them(
    race_report,
):
    for name in ("curves_steps.png", "curves_cpu.png"):
        path = race_report / name
        texts = [chunk.split(b"\0", 1)[0] for chunk in png_chunks(path).get("tEXt", [])]
        assert SMALLEST_TEXT_KEY.encode("latin-1") in texts, name
        # at most the page's content width (1180 px) when across, half of it otherwise
        shown = 1180.0 if shown_across(path) else HALF_FIGURE_PX
        assert figure_text_px(path, shown) >= 9.0, name


def test_race_report_holds_each_starts_tables(race_report):
    html = (race_report / "report.html").read_text()
    for condition in INITIALISATIONS:
        assert f"Start: {condition}" in html
    assert html.count("<caption>leaderboard</caption>") == len(INITIALISATIONS)
    assert all(header in html for header in LEADERBOARD_HEADER)


@pytest.mark.parametrize("width", [1280, 1920])
def test_race_report_reads_well_in_chromium(race_report, page_reader, width):
    page = page_reader(race_report / "report.html", width, screenshot="race")
    assert page.severe_console == [], page.severe_console
    assert len(page.images) == 2
    assert all(loaded and natural > 0 for _, loaded, natural, *_ in page.images)
    assert page.scroll_width <= page.client_width, "horizontal scroll of the whole page"
    # no text below 9 px, in the HTML and inside the figures as the page shows them
    assert page.small_html_text() == []
    assert page.small_figure_text() == []
    assert page.cut_tables() == []
