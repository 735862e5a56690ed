"""The lemniscate's heading table from its velocity alone: every sample the same bits as when
the table was built from all of its derivatives (as before ``_CurveReference._velocity``)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from agvtrack.trajectory import Lemniscate, ReferenceSample, _Unwrapper

#: The random references' sample times: 40 s at 0.01 s (an env episode's 4001 samples).
EPISODE_TIMES = np.arange(4001) * 0.01
FIELDS = tuple(ReferenceSample.__dataclass_fields__)


def _table_from_every_derivative(reference: Lemniscate) -> _Unwrapper:
    """The heading table as it was built before: ``atan2(y', x')`` of the full ``_derivs``."""

    def heading(t: np.ndarray) -> np.ndarray:
        d = reference._derivs(t)
        return np.arctan2(d[3], d[2])

    return _Unwrapper(0.0, reference.period, heading)


def _drawn(seed: int) -> Lemniscate:
    """A lemniscate of either kind with options drawn from ``seed`` (wider than the env's
    random family: sizes 0.2-6 m, periods 5-150 s, either direction of driving)."""
    rng = np.random.default_rng(seed)
    return Lemniscate(
        kind=Lemniscate.KINDS[int(rng.integers(2))],
        size=float(rng.uniform(0.2, 6.0)),
        period=float(rng.uniform(5.0, 150.0)),
        duration=40.0,
        reverse=bool(rng.integers(2)),
    )


@pytest.mark.parametrize("kind", Lemniscate.KINDS)
def test_velocity_is_the_derivatives_velocity_bit_for_bit(kind: str) -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        reference = Lemniscate(
            kind=kind, size=float(rng.uniform(0.2, 6.0)), period=float(rng.uniform(5.0, 150.0))
        )
        t = rng.uniform(-200.0, 200.0, 1001)
        xd, yd = reference._velocity(t)
        d = reference._derivs(t)
        assert np.array_equal(xd, d[2]) and np.array_equal(yd, d[3])


def test_sampled_lemniscates_are_as_before_over_many_seeds() -> None:
    kinds = set()
    for seed in range(200):
        reference = _drawn(seed)
        kinds.add(reference.kind)
        before = _table_from_every_derivative(reference)
        assert before.n == reference._unwrap.n
        assert np.array_equal(before.table, reference._unwrap.table)
        # sampled at an episode's times: the reference as it was and as it is
        old = copy.copy(reference)
        old._unwrap = before
        a, b = old.sample(EPISODE_TIMES), reference.sample(EPISODE_TIMES)
        assert all(np.array_equal(getattr(a, name), getattr(b, name)) for name in FIELDS)
    assert kinds == set(Lemniscate.KINDS)
