"""Division of samples into training, validation and test sets (MATLAB ``divide*``).

Counts follow MATLAB: with ratios normalised to sum to one, the validation and test counts are
``round(ratio·Q)`` and the training set gets the rest (Q = 4000 at 70/15/15 gives 2800/600/600).
Index arrays are sorted.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["divideblock", "divideind", "dividerand", "dividetrain"]


def _counts(q: int, ratios: Sequence[float]) -> tuple[int, int, int]:
    r = np.asarray(ratios, dtype=float)
    if r.shape != (3,) or np.any(r < 0) or not np.all(np.isfinite(r)) or r.sum() <= 0:
        raise ValueError(
            f"ratios: got {tuple(ratios)!r}; expected three finite non-negative numbers "
            "(train, val, test) with a positive sum"
        )
    r = r / r.sum()
    n_val = int(np.floor(r[1] * q + 0.5))  # MATLAB round: halves away from zero
    n_test = int(np.floor(r[2] * q + 0.5))
    # both rounded up past q (tiny q, no training ratio): the test set gets what is left, so
    # the sets stay disjoint and the training set is empty rather than of negative size
    n_test = min(n_test, q - n_val)
    return q - n_val - n_test, n_val, n_test


def dividerand(
    q: int,
    train_ratio: float = 0.7,
    val_ratio: float = 0.15,
    test_ratio: float = 0.15,
    *,
    seed: int | np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random division of ``q`` samples (MATLAB ``dividerand``), seeded by ``seed``."""
    _, n_val, n_test = _counts(q, (train_ratio, val_ratio, test_ratio))
    rng = np.random.default_rng(seed)
    perm = rng.permutation(q)
    val = np.sort(perm[:n_val])
    test = np.sort(perm[n_val : n_val + n_test])
    train = np.sort(perm[n_val + n_test :])
    return train, val, test


def divideblock(
    q: int, train_ratio: float = 0.7, val_ratio: float = 0.15, test_ratio: float = 0.15
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contiguous blocks: training first, then validation, then test (MATLAB ``divideblock``)."""
    n_train, n_val, _ = _counts(q, (train_ratio, val_ratio, test_ratio))
    idx = np.arange(q)
    return idx[:n_train], idx[n_train : n_train + n_val], idx[n_train + n_val :]


def divideind(
    q: int,
    train_ind: Sequence[int],
    val_ind: Sequence[int] = (),
    test_ind: Sequence[int] = (),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """User-given indices (MATLAB ``divideind``), checked to lie in ``[0, q)``."""
    out = []
    for name, ind in (("train_ind", train_ind), ("val_ind", val_ind), ("test_ind", test_ind)):
        arr = np.asarray(ind, dtype=int).reshape(-1)
        if arr.size and (arr.min() < 0 or arr.max() >= q):
            raise ValueError(
                f"{name}: indices must lie in [0, {q}); got min {arr.min()}, max {arr.max()}"
            )
        out.append(arr)
    if out[0].size == 0:
        raise ValueError("train_ind: got no training samples; expected at least one index")
    return out[0], out[1], out[2]


def dividetrain(q: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All samples for training (MATLAB ``dividetrain``)."""
    return np.arange(q), np.zeros(0, dtype=int), np.zeros(0, dtype=int)
