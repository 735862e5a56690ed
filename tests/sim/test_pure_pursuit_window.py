"""The compiled pure pursuit's look-ahead search computes only the arc vertices it needs.

Its answer must be that of building every vertex of the window and searching them all (the
loop's law before the search was pruned), bit for bit, wherever the vehicle is.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvtrack.sim import _loops

N = 201


def _full_search(taus, arc, px, py, big_l):
    path = np.zeros((4, N))
    for j in range(N):
        path[2, j] = -1.0
        _loops._arc_vertex(path, j, arc, taus[j], px, py)
    return _loops._lookahead_point(path, N, px, py, big_l)


def _cases(rng):
    """Reference samples and vehicle positions: on the path, near it, far from it, slow,
    standing, reversing, turning fast (past the bounds' monotone range), a window starting at
    the present."""
    for case in range(600):
        x, y, th = rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-math.pi, math.pi)
        v = rng.choice([0.25, 1.2, 0.01, 0.0, -0.3, rng.uniform(-2, 2)])
        w = rng.choice([0.0, 0.2, -0.6, 2.5, rng.uniform(-5, 5)])
        spread = rng.choice([0.0, 0.01, 0.1, 0.5, 3.0])
        px, py = x + rng.normal(0, spread + 1e-12), y + rng.normal(0, spread + 1e-12)
        big_l = rng.choice([0.1, 0.5, 1.0, 3.0])
        start = 0.0 if case % 7 == 0 else -2.0
        taus = np.linspace(start, 8.0, N)
        yield taus, np.array([x, y, math.cos(th), math.sin(th), v, w]), px, py, big_l


@pytest.mark.parametrize("seed", [0, 1])
def test_the_pruned_search_finds_the_point_of_the_full_search_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for taus, arc, px, py, big_l in _cases(rng):
        path = np.zeros((4, N))
        got = _loops._arc_lookahead(path, N, taus, arc, px, py, big_l)
        want = _full_search(taus, arc, px, py, big_l)
        assert got == want, (arc, px, py, big_l)


def test_near_the_path_it_computes_a_few_vertices():
    # the paper circle's speed and turn rate, the vehicle 1 cm off the path, L = 0.5 m
    taus = np.linspace(-2.0, 8.0, N)
    arc = np.array([1.0, 0.5, math.cos(0.3), math.sin(0.3), 0.25, 0.25])
    path = np.zeros((4, N))
    got = _loops._arc_lookahead(path, N, taus, arc, 1.007, 0.493, 0.5)
    assert got == _full_search(taus, arc, 1.007, 0.493, 0.5)
    assert np.count_nonzero(path[2] >= 0) <= 10
