"""train() on NaN/inf/constant/mismatched data: a ConfigError naming X or Y, before any epoch.

Property-based (hypothesis) over where the bad value sits, which algorithm is asked for, and
whether the network was configured beforehand.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.errors import ConfigError
from agvtrack.nn import MLP, Stop, train

RNG = np.random.default_rng(0)
X = RNG.uniform(-1.0, 1.0, (30, 3))
Y = (np.sin(X[:, 0]) + X[:, 1] * X[:, 2])[:, None]
ALGORITHMS = st.sampled_from(["lm", "br", "gd", "adam"])


def _net(configured: bool) -> MLP:
    net = MLP([3, 4, 1], seed=0)
    return net.configure(X, Y) if configured else net


@settings(max_examples=40, deadline=None)
@given(
    which=st.sampled_from(["X", "Y"]),
    row=st.integers(0, 29),
    bad=st.sampled_from([np.nan, np.inf, -np.inf]),
    algorithm=ALGORITHMS,
    configured=st.booleans(),
)
def test_nonfinite_data_names_the_array_and_the_sample(which, row, bad, algorithm, configured):
    x, y = X.copy(), Y.copy()
    (x if which == "X" else y)[row, 0] = bad
    progress_calls = []
    with pytest.raises(ConfigError, match=rf"^{which}: got .*sample {row}") as info:
        train(
            _net(configured), x, y, algorithm, stop=Stop(epochs=3), progress=progress_calls.append
        )
    assert info.value.field == which and progress_calls == []


@settings(max_examples=20, deadline=None)
@given(value=st.floats(-1e3, 1e3), algorithm=ALGORITHMS, configured=st.booleans())
def test_constant_targets_are_refused(value, algorithm, configured):
    with pytest.raises(ConfigError, match="^Y: got .*constant"):
        train(_net(configured), X, np.full_like(Y, value), algorithm, stop=Stop(epochs=3))


def test_constant_inputs_are_refused():
    with pytest.raises(ConfigError, match="^X: got .*constant"):
        train(_net(False), np.ones_like(X), Y, stop=Stop(epochs=3))


@settings(max_examples=30, deadline=None)
@given(
    rows=st.integers(0, 40),
    cols=st.integers(0, 5),
    algorithm=ALGORITHMS,
)
def test_mismatched_shapes_name_the_array(rows, cols, algorithm):
    bad_x = cols != 3 or rows == 0
    x = RNG.uniform(-1.0, 1.0, (rows, cols))
    # a bad X with targets of its length; a good X with one target too many
    y = RNG.uniform(-1.0, 1.0, (rows if bad_x else rows + 1, 1))
    with pytest.raises(ConfigError, match="^X: got shape" if bad_x else "^Y: got shape"):
        train(_net(False), x, y, algorithm, stop=Stop(epochs=1))


def test_object_or_text_data_is_refused():
    with pytest.raises(ConfigError, match="^X: got"):
        train(_net(False), [["a", "b", "c"]] * 30, Y, stop=Stop(epochs=1))
