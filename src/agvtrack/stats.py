"""Small-sample statistics for comparing controllers over seeds (scipy imported lazily).

- :func:`mean_ci`: sample mean with a Student-t confidence interval,
  ``x̄ ± t_{1−α/2, n−1} · s/√n`` with the sample standard deviation ``s`` (``n − 1`` divisor).
- :func:`paired_win_rate`: the share of paired runs in which ``a`` is smaller than ``b`` (ties
  count one half), i.e. how often ``a`` wins on a smaller-is-better metric.
- :func:`wilcoxon_signed_rank`: the Wilcoxon signed-rank test of the paired differences
  ``a − b`` (``scipy.stats.wilcoxon``, two-sided; zero differences dropped, as Wilcoxon did).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.errors import ConfigError

__all__ = ["mean_ci", "paired_win_rate", "wilcoxon_signed_rank"]


def _sample(name: str, values: ArrayLike) -> np.ndarray:
    arr = np.asarray(values, dtype=float).ravel()
    if arr.size == 0:
        raise ConfigError(name, "an empty sample", "at least one value")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(name, "non-finite values", "finite numbers")
    return arr


def mean_ci(values: ArrayLike, level: float = 0.95) -> dict[str, Any]:
    """Mean and Student-t confidence interval of a sample.

    Parameters
    ----------
    values : array_like
        The sample (one value per seed).
    level : float
        Confidence level in (0, 1).

    Returns
    -------
    dict
        ``n``, ``mean``, ``std`` (``n − 1`` divisor), ``low``, ``high`` and ``half_width``;
        for ``n = 1`` the interval is ``None`` (one value says nothing of the spread).
    """
    if not (0.0 < level < 1.0):
        raise ConfigError("level", level, "a number in (0, 1)")
    arr = _sample("values", values)
    n = arr.size
    mean = float(np.mean(arr))
    if n == 1:
        return {"n": 1, "mean": mean, "std": None, "low": None, "high": None, "half_width": None}
    from scipy.stats import t as student_t

    std = float(np.std(arr, ddof=1))
    half = float(student_t.ppf(0.5 + level / 2.0, n - 1) * std / math.sqrt(n))
    return {
        "n": int(n),
        "mean": mean,
        "std": std,
        "low": mean - half,
        "high": mean + half,
        "half_width": half,
    }


def _pair(a: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    x, y = _sample("a", a), _sample("b", b)
    if x.shape != y.shape:
        raise ConfigError("b", f"{y.size} values", f"as many values as a ({x.size}), paired")
    return x, y


def paired_win_rate(a: ArrayLike, b: ArrayLike) -> float:
    """Share of pairs with ``a < b`` (ties count 1/2), in [0, 1]."""
    x, y = _pair(a, b)
    return float((np.sum(x < y) + 0.5 * np.sum(x == y)) / x.size)


def wilcoxon_signed_rank(a: ArrayLike, b: ArrayLike) -> dict[str, Any]:
    """Two-sided Wilcoxon signed-rank test of ``a − b``.

    Returns
    -------
    dict
        ``n`` (non-zero differences), ``statistic`` (the smaller of the rank sums W⁺, W⁻, as
        scipy reports it), ``w_plus`` (rank sum of the positive differences), ``p_value``;
        ``statistic`` and ``p_value`` are ``None`` when every difference is zero.
    """
    x, y = _pair(a, b)
    d = x - y
    nonzero = d[d != 0]
    if nonzero.size == 0:
        return {"n": 0, "statistic": None, "w_plus": 0.0, "p_value": None}
    from scipy.stats import rankdata, wilcoxon

    ranks = rankdata(np.abs(nonzero))
    w_plus = float(np.sum(ranks[nonzero > 0]))
    test = wilcoxon(x, y, zero_method="wilcox", alternative="two-sided")
    return {
        "n": int(nonzero.size),
        "statistic": float(test.statistic),
        "w_plus": w_plus,
        "p_value": float(test.pvalue),
    }
