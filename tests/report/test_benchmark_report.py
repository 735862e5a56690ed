"""The benchmark report's styles: eleven controllers stay apart."""

from agvtrack.experiments.benchmark import DEFAULT_CONTROLLERS, POSITION_SELECTED
from agvtrack.report.benchmark import _styles


def test_every_default_controller_has_its_own_colour_or_its_baselines_drawn_apart():
    styles = _styles(DEFAULT_CONTROLLERS)
    plain = [label for label in DEFAULT_CONTROLLERS if label not in POSITION_SELECTED]
    colours = [styles[label]["color"] for label in plain]
    assert len(set(colours)) == len(plain)
    assert not any(styles[label]["variant"] for label in plain)
    for label, base in POSITION_SELECTED.items():
        assert styles[label]["color"] == styles[base]["color"] and styles[label]["variant"]
