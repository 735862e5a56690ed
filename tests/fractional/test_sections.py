"""Tustin's map and the section pairing against scipy.signal itself, bit for bit.

:mod:`agvtrack.fractional._sections` writes out SciPy's ``bilinear_zpk`` and ``zpk2sos``
(``pairing="nearest"``) so that a process running a FOPID need not import :mod:`scipy.signal`;
these tests hold it to SciPy's results over drawn filters (every byte, dtype included) and
check that a FOPID run on the circle leaves :mod:`scipy.signal` (and
:mod:`scipy.interpolate`, which only waypoint paths use) unimported.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from agvtrack.control.fopid import operator_zpk
from agvtrack.fractional import discretize, oustaloup
from agvtrack.fractional._sections import bilinear_zpk, zpk2sos

SRC = Path(__file__).resolve().parents[2] / "src"


def assert_same_bits(ours, scipys) -> None:
    ours, scipys = np.asarray(ours), np.asarray(scipys)
    assert ours.dtype == scipys.dtype
    assert ours.shape == scipys.shape
    assert ours.tobytes() == scipys.tobytes(), (ours, scipys)


# Parts of roots: ordinary values over many decades, and the values where the pairing's
# comparisons decide (the origin, the unit circle, repeated parts).
_PART = st.one_of(
    st.sampled_from([0.0, 1.0, -1.0, 0.5, -0.5, 1e-3, -1e-3]),
    st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False),
    st.floats(-1.5, 1.5, allow_nan=False, allow_infinity=False),
)
_IMAG = st.one_of(
    st.sampled_from([0.5, 1.0, 1e-3]),
    st.floats(1e-6, 1e4, allow_nan=False, allow_infinity=False),
)


@st.composite
def filters(draw) -> tuple[np.ndarray, np.ndarray, float]:
    """Real roots and conjugate pairs (shuffled, some repeated), at most as many zeros as
    poles, a finite gain."""

    def roots(max_real: int, max_pairs: int) -> list[complex]:
        real = draw(st.lists(_PART, max_size=max_real))
        pairs = draw(st.lists(st.tuples(_PART, _IMAG), max_size=max_pairs))
        out = [complex(r) for r in real]
        for re, im in pairs:
            out += [complex(re, im), complex(re, -im)]
        if out and draw(st.booleans()):
            out += [out[0]] if out[0].imag == 0 else [out[0], out[0].conjugate()]
        return draw(st.permutations(out))

    poles = roots(5, 3)
    zeros = roots(4, 2)
    if len(zeros) > len(poles):
        zeros, poles = poles, zeros
    gain = draw(st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False))
    return np.asarray(zeros, dtype=complex), np.asarray(poles, dtype=complex), gain


def _compare_sections(zeros: np.ndarray, poles: np.ndarray, gain: float) -> None:
    with np.errstate(all="ignore"):  # roots mapped to infinity: the same inf and nan
        _compare_sections_quietly(zeros, poles, gain)


def _compare_sections_quietly(zeros: np.ndarray, poles: np.ndarray, gain: float) -> None:
    try:
        expected = signal.zpk2sos(zeros, poles, gain, pairing="nearest")
    except ValueError as error:
        with pytest.raises(ValueError, match=str(error)[:20]):
            zpk2sos(zeros, poles, gain)
        return
    assert_same_bits(zpk2sos(zeros, poles, gain), expected)


@settings(max_examples=400, deadline=None)
@given(filters(), st.sampled_from([100.0, 1000.0, 37.5, 1.0]))
def test_bilinear_map_and_sections_equal_scipy_bit_for_bit(zpk, fs):
    zeros, poles, gain = zpk
    with np.errstate(all="ignore"):  # a root at 2 fs maps to infinity
        ours = bilinear_zpk(zeros, poles, gain, fs)
        expected = signal.bilinear_zpk(zeros, poles, gain, fs)
    for mine, theirs in zip(ours, expected, strict=True):
        assert_same_bits(mine, theirs)
    _compare_sections(*expected)


@settings(max_examples=400, deadline=None)
@given(filters())
def test_sections_of_any_roots_equal_scipy_bit_for_bit(zpk):
    # the digital roots drawn directly: near and on the unit circle, at the origin, repeated
    _compare_sections(*zpk)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-0.99, 0.99).filter(lambda r: r != 0.0),
    st.integers(1, 10),
    st.booleans(),
    st.sampled_from([0.01, 0.001, 0.05]),
    st.one_of(st.none(), st.floats(0.1, 50.0)),
)
def test_fopid_operators_discretise_as_with_scipy(r, n, refined, dt, prewarp):
    zeros, poles, gain = operator_zpk(r, 1e-3, 1e3, n, refined=refined)
    fs = 1.0 / dt if prewarp is None else prewarp / (2.0 * np.tan(prewarp * dt / 2.0))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        expected = signal.zpk2sos(
            *signal.bilinear_zpk(np.asarray(zeros, complex), np.asarray(poles, complex), gain, fs),
            pairing="nearest",
        )
        ours = discretize((zeros, poles, gain), dt, "tustin", prewarp=prewarp).sos
    assert_same_bits(ours, expected)


@pytest.mark.parametrize("method", ["tustin", "matched"])
@pytest.mark.parametrize("alpha", [0.5, -0.3, -1.4])
def test_discretize_equals_scipy_for_oustaloup_filters(method, alpha):
    f = discretize(oustaloup(alpha, refined=True), 0.01, method=method)
    assert_same_bits(f.sos, signal.zpk2sos(*f.zpk, pairing="nearest"))


def test_sections_edge_cases_equal_scipy():
    _compare_sections(np.array([]), np.array([]), 2.5)  # a pure gain
    _compare_sections(np.array([]), np.array([0.5]), 1.0)  # one real pole, no zero
    _compare_sections(np.array([1.0, 1.0]), np.array([0.9, 0.9, 0.2]), -3.0)
    _compare_sections(np.array([]), np.array([1j, -1j]), 1.0)  # poles on the unit circle
    _compare_sections(np.array([0.3 + 0.4j]), np.array([0.5, 0.6]), 1.0)  # no conjugate


def test_fopid_runs_without_importing_scipy_signal_or_interpolate():
    # every process of agvtrack reproduce runs one: SciPy's signal, stats, interpolate,
    # optimize... would be 60 MiB of each one's resident size
    script = (
        "import sys\n"
        "import numpy as np\n"
        "from agvtrack.control.fopid import FOPIDChannel, FOPIDController\n"
        "from agvtrack.sim import simulate\n"
        "from agvtrack.trajectory import Circle\n"
        "from agvtrack.vehicle import Vehicle\n"
        "run = simulate(Vehicle(), FOPIDController.default('paper'), Circle(duration=1.0),\n"
        "               kernel='numpy')\n"
        "channel = FOPIDChannel(lam=0.7, mu=1.3, realization='refined', prewarp=10.0)\n"
        "channel.reset(2)\n"
        "out = [channel.step(np.array([1.0, -0.5]), 0.01) for _ in range(5)]\n"
        "assert np.all(np.isfinite(run.heading_error)) and np.all(np.isfinite(out))\n"
        "print('scipy.signal' in sys.modules, 'scipy.interpolate' in sys.modules)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False False"
