"""Benchmark statistics against hand-computed intervals and test statistics."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.errors import ConfigError
from agvtrack.stats import mean_ci, paired_win_rate, wilcoxon_signed_rank


def test_t_interval_of_a_tiny_sample_by_hand():
    # x = 1, 2, 3, 4: mean 2.5, s² = (2.25 + 0.25 + 0.25 + 2.25)/3 = 5/3,
    # t_{0.975, 3} = 3.182446305 (printed tables), half width = t s / √4.
    out = mean_ci([1.0, 2.0, 3.0, 4.0])
    half = 3.182446305 * math.sqrt(5.0 / 3.0) / 2.0
    assert out["n"] == 4
    assert out["mean"] == pytest.approx(2.5, abs=1e-15)
    assert out["std"] == pytest.approx(math.sqrt(5.0 / 3.0), rel=1e-14)
    assert out["half_width"] == pytest.approx(half, rel=1e-9)
    assert out["low"] == pytest.approx(2.5 - half, rel=1e-9)
    assert out["high"] == pytest.approx(2.5 + half, rel=1e-9)


def test_t_interval_90_percent_uses_its_own_quantile():
    # t_{0.95, 2} = 2.919985580 for x = 0, 3, 6: mean 3, s = 3.
    out = mean_ci([0.0, 3.0, 6.0], level=0.90)
    assert out["half_width"] == pytest.approx(2.919985580 * 3.0 / math.sqrt(3.0), rel=1e-9)


def test_one_value_has_no_interval():
    out = mean_ci([0.7])
    assert out["mean"] == 0.7 and out["low"] is None and out["half_width"] is None


@pytest.mark.parametrize(
    "values, level", [([], 0.95), ([1.0, np.nan], 0.95), ([1.0, 2.0], 1.0), ([1.0, 2.0], 0.0)]
)
def test_bad_samples_and_levels_are_config_errors(values, level):
    with pytest.raises(ConfigError):
        mean_ci(values, level)


def test_paired_win_rate_counts_ties_as_half():
    # wins at pairs 0 and 3, a tie at pair 1, a loss at pair 2: (2 + 0.5)/4
    assert paired_win_rate([1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 1.0, 5.0]) == 0.625


def test_paired_samples_must_have_equal_length():
    with pytest.raises(ConfigError, match="paired"):
        paired_win_rate([1.0, 2.0], [1.0])


def test_wilcoxon_statistic_and_exact_p_by_hand():
    a = np.array([2.5, 1.0, 5.0, 1.0, 9.0, 3.0])
    b = np.array([1.0, 1.5, 3.0, 4.0, 5.0, 3.0])
    # d = 1.5, −0.5, 2, −3, 4, 0 → the zero is dropped; |d| ranks 2, 1, 3, 4, 5;
    # W+ = 2 + 3 + 5 = 10, W− = 1 + 4 = 5, statistic min(W+, W−) = 5.
    # Exact null of W+ for n = 5 (32 sign patterns): 10 patterns have W+ <= 5
    # (sums 0, 1, 2, 3, 3, 4, 4, 5, 5, 5), so the two-sided p = 2 · 10/32 = 0.625.
    out = wilcoxon_signed_rank(a, b)
    assert out["n"] == 5
    assert out["w_plus"] == 10.0
    assert out["statistic"] == 5.0
    assert out["p_value"] == pytest.approx(0.625, abs=1e-12)


def test_wilcoxon_of_identical_samples_has_no_test():
    out = wilcoxon_signed_rank([1.0, 2.0], [1.0, 2.0])
    assert out["n"] == 0 and out["p_value"] is None


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(finite, finite), min_size=1, max_size=30))
def test_win_rates_of_a_pair_sum_to_one(pairs):
    a, b = np.array(pairs).T
    assert paired_win_rate(a, b) + paired_win_rate(b, a) == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.lists(finite, min_size=2, max_size=30), finite)
def test_interval_shifts_with_the_sample(values, shift):
    base, moved = mean_ci(values), mean_ci(np.array(values) + shift)
    assert base["low"] <= base["mean"] <= base["high"]
    assert moved["mean"] == pytest.approx(base["mean"] + shift, abs=1e-6)
    assert moved["half_width"] == pytest.approx(base["half_width"], rel=1e-6, abs=1e-6)
