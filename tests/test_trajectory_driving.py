"""Driving options common to the references: reversing and timed speed changes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvtrack.config import load_config
from agvtrack.errors import ConfigError
from agvtrack.trajectory import (
    Circle,
    Lemniscate,
    Line,
    Reference,
    RoundedSquare,
    Sinusoid,
    Waypoints,
    make_reference,
)

PTS = [[0.0, 0.0], [1.0, 0.2], [2.0, 1.0], [1.5, 2.0], [0.0, 1.5]]
TIMES = [0.0, 4.0, 9.0, 13.0, 20.0]
H = 1e-3  # step of the 5-point central difference [s]
SCHEDULE = [[3.0, 0.6], [9.0, 0.1], [14.0, 0.35]]
RAMP = 1.5


def _forward(key: str, **driving) -> Reference:
    build = {
        "circle": lambda: Circle(**driving),
        "circle_ccw": lambda: Circle(speed=0.4, period=25.0, clockwise=False, **driving),
        "line": lambda: Line(speed=0.3, heading=2.5, **driving),
        "sinusoid": lambda: Sinusoid(amplitude=0.8, wavelength=3.0, **driving),
        "rounded_square": lambda: RoundedSquare(**driving),
        "square_cw": lambda: RoundedSquare(
            side=3.0, corner_radius=0.5, speed=0.4, clockwise=True, **driving
        ),
        "waypoints_open": lambda: Waypoints(PTS, speed=0.3, **driving),
        "waypoints_closed": lambda: Waypoints(PTS, speed=0.3, closed=True, **driving),
    }
    return build[key]()


REVERSIBLE = {
    **{key: (lambda key=key, **d: _forward(key, **d)) for key in ("circle", "line")},
    "gerono": lambda **d: Lemniscate(**d),
    "bernoulli": lambda **d: Lemniscate(kind="bernoulli", size=1.5, period=45.0, **d),
    "sinusoid": lambda **d: _forward("sinusoid", **d),
    "rounded_square": lambda **d: _forward("rounded_square", **d),
    "waypoints_open": lambda **d: _forward("waypoints_open", **d),
    "waypoints_closed": lambda **d: _forward("waypoints_closed", **d),
    "waypoints_timed": lambda **d: Waypoints(PTS, times=TIMES, **d),
}
SCHEDULED = (
    "circle",
    "circle_ccw",
    "line",
    "sinusoid",
    "rounded_square",
    "square_cw",
    "waypoints_open",
    "waypoints_closed",
)


def _path_kinks(ref: Reference, horizon: float) -> np.ndarray:
    """Path times [s, on the path's own clock] where it is only piecewise smooth."""
    if isinstance(ref, RoundedSquare):
        straight = ref.side - 2 * ref.corner_radius
        quarter = straight + 0.5 * math.pi * ref.corner_radius
        q = np.arange(-4, int(horizon * ref.speed / quarter) + 8)
        return np.concatenate([q * quarter, q * quarter + straight]) / ref.speed
    if isinstance(ref, Waypoints):
        lap = ref.knot_times[-1]
        laps = np.arange(-1, int(horizon / lap) + 3)
        return (ref.knot_times[None, :] + lap * laps[:, None]).ravel()
    return np.array([])


def _fd(ref: Reference, field: str, t: np.ndarray) -> np.ndarray:
    def f(tt):
        return getattr(ref.sample(tt), field)

    return (f(t - 2 * H) - 8 * f(t - H) + 8 * f(t + H) - f(t + 2 * H)) / (12 * H)


def _assert_kinematic(ref: Reference, t: np.ndarray, check_dv: bool = True) -> None:
    s = ref.sample(t)
    scale = max(1.0, float(np.max(np.abs(s.v))), float(np.max(np.abs(s.omega))))
    tol = 1e-8 * scale
    np.testing.assert_allclose(_fd(ref, "x", t), s.v * np.cos(s.theta), atol=tol, rtol=0)
    np.testing.assert_allclose(_fd(ref, "y", t), s.v * np.sin(s.theta), atol=tol, rtol=0)
    np.testing.assert_allclose(_fd(ref, "theta", t), s.omega, atol=tol, rtol=0)
    if check_dv:
        np.testing.assert_allclose(_fd(ref, "v", t), s.dv, atol=tol, rtol=0)
    np.testing.assert_allclose(_fd(ref, "omega", t), s.domega, atol=1e-7 * scale, rtol=0)
    # a continuous heading over a dense grid
    grid = np.linspace(0.0, 1.5 * ref.duration, 20001)
    g = ref.sample(grid)
    step = grid[1] - grid[0]
    assert np.max(np.abs(np.diff(g.theta))) <= np.max(np.abs(g.omega)) * step * 1.01 + 1e-12


def _away_from(t: np.ndarray, kinks: np.ndarray) -> np.ndarray:
    if not kinks.size:
        return t
    return t[np.min(np.abs(t[:, None] - kinks[None, :]), axis=1) > 3 * H]


@pytest.mark.parametrize("key", list(REVERSIBLE))
def test_reversing_drives_the_same_positions_backwards(key):
    forward, backward = REVERSIBLE[key](), REVERSIBLE[key](reverse=True)
    assert backward.reverse and not forward.reverse
    rng = np.random.default_rng(sum(map(ord, key)))
    t = rng.uniform(-0.1 * forward.duration, 1.6 * forward.duration, 600)
    f, b = forward.sample(t), backward.sample(t)
    np.testing.assert_array_equal(b.x, f.x)
    np.testing.assert_array_equal(b.y, f.y)
    np.testing.assert_array_equal(b.omega, f.omega)
    np.testing.assert_array_equal(b.domega, f.domega)
    np.testing.assert_array_equal(b.v, -f.v)
    np.testing.assert_array_equal(b.dv, -f.dv)
    assert np.all(b.v < 0)
    # the heading points against the direction of travel: tangent + pi
    np.testing.assert_allclose(b.theta, f.theta + math.pi, rtol=0, atol=1e-15)
    x0, y0, th0 = backward.initial_pose
    assert (x0, y0) == forward.initial_pose[:2]
    assert th0 == pytest.approx(forward.initial_pose[2] + math.pi, abs=1e-15)
    kinks = _path_kinks(forward, 1.6 * forward.duration)
    _assert_kinematic(backward, _away_from(t, kinks), check_dv=not isinstance(forward, Waypoints))


def test_reversed_references_rebuild_from_their_tables():
    for key, build in REVERSIBLE.items():
        ref = build(reverse=True)
        table = ref.to_dict()
        assert table["reverse"] is True, key
        rebuilt = make_reference(**table)
        t = np.linspace(0.0, ref.duration, 9)
        np.testing.assert_array_equal(rebuilt.sample(t).theta, ref.sample(t).theta)
        assert "reverse=True" in repr(ref)
        # driving forwards adds nothing to the table (tables written before stay the same)
        assert "reverse" not in build().to_dict()


def _scheduled_distance(t: np.ndarray, v0: float, changes, ramp: float) -> np.ndarray:
    """Distance [m] along the path at ``t`` of a half-cosine speed schedule (the oracle)."""
    t = np.asarray(t, dtype=float)
    out = v0 * t
    at, speed, covered = 0.0, v0, 0.0  # speed held since ``at``, distance covered at ``at``
    for start, target in changes:
        before_ramp = covered + speed * (start - at)
        e = np.clip(t - start, 0.0, ramp)
        in_ramp = speed * e + 0.5 * (target - speed) * (
            e - ramp / math.pi * np.sin(math.pi * e / ramp)
        )
        after = target * np.maximum(t - start - ramp, 0.0)
        out = np.where(t >= start, before_ramp + in_ramp + after, out)
        covered, at, speed = before_ramp + 0.5 * (speed + target) * ramp, start + ramp, target
    return out


@pytest.mark.parametrize("key", SCHEDULED)
def test_speed_changes_retime_the_same_path(key):
    plain = _forward(key)
    ref = _forward(key, speed_changes=SCHEDULE, speed_ramp=RAMP)
    assert ref.speed_changes == tuple(tuple(c) for c in SCHEDULE)
    speeds = [plain.speed] + [c[1] for c in SCHEDULE]
    edges = [-3.0] + [x for c in SCHEDULE for x in (c[0], c[0] + RAMP)] + [40.0]
    for k, speed in enumerate(speeds):
        # on each plateau: the plain path at the scheduled distance, at the scheduled speed
        t = np.linspace(edges[2 * k] + 1e-9, edges[2 * k + 1] - 1e-9, 101)
        s = ref.sample(t)
        p = plain.sample(_scheduled_distance(t, plain.speed, SCHEDULE, RAMP) / plain.speed)
        factor = speed / plain.speed
        for name in ("x", "y", "theta"):
            np.testing.assert_allclose(getattr(s, name), getattr(p, name), rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.v, p.v * factor, rtol=1e-12, atol=0)
        np.testing.assert_allclose(s.omega, p.omega * factor, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(s.dv, p.dv * factor**2, rtol=1e-12, atol=1e-15)
        if not isinstance(plain, Sinusoid):
            np.testing.assert_allclose(s.v, speed, rtol=1e-12)  # a speed along the path
        else:
            np.testing.assert_allclose(s.v * np.cos(s.theta), speed, rtol=1e-12)  # along x
    # smooth changes: the acceleration is bounded by the largest step over the ramp
    t = np.linspace(-3.0, 40.0, 43001)
    s = ref.sample(t)
    if not isinstance(plain, Sinusoid):
        bound = (math.pi / 2) * np.max(np.abs(np.diff(speeds))) / RAMP
        assert np.max(np.abs(s.dv)) <= bound * (1 + 1e-12)
        assert np.max(np.abs(s.dv)) >= 0.999 * bound
    # kinematics hold away from the ramps' ends and the path's own kinks
    rng = np.random.default_rng(sum(map(ord, key)) + 1)
    tq = _away_from(rng.uniform(-3.0, 40.0, 800), np.array(edges[1:-1]))
    kinks = _path_kinks(plain, 80.0)
    if kinks.size:
        path_time = _scheduled_distance(tq, plain.speed, SCHEDULE, RAMP) / plain.speed
        tq = tq[np.min(np.abs(path_time[:, None] - kinks[None, :]), axis=1) > 10 * H]
    assert tq.size > 300
    _assert_kinematic(ref, tq)
    # reversing a scheduled reference turns the scheduled motion round
    back = _forward(key, speed_changes=SCHEDULE, speed_ramp=RAMP, reverse=True)
    b = back.sample(t)
    np.testing.assert_array_equal(b.x, s.x)
    np.testing.assert_array_equal(b.v, -s.v)
    np.testing.assert_array_equal(b.theta, s.theta + math.pi)
    _assert_kinematic(back, tq)
    rebuilt = make_reference(**back.to_dict())
    np.testing.assert_array_equal(rebuilt.sample(t).y, b.y)


def test_a_schedule_starting_at_zero_and_a_single_change():
    ref = Line(speed=0.2, speed_changes=[[0.0, 0.8]], speed_ramp=4.0)
    s = ref.sample(np.array([0.0, 2.0, 4.0, 10.0]))
    np.testing.assert_allclose(s.v, [0.2, 0.5, 0.8, 0.8], rtol=1e-12)
    # distance over a ramp: the mean of its end speeds times its length, then the new speed
    np.testing.assert_allclose(s.x[-1], 0.5 * (0.2 + 0.8) * 4.0 + 0.8 * 6.0, rtol=1e-12)
    assert float(ref.sample(-1.0).x) == pytest.approx(-0.2)


@pytest.mark.parametrize(
    "changes",
    [
        "fast",
        [1.0, 0.5],
        [],
        [[-1.0, 0.5]],
        [[1.0, 0.5], [2.0, 0.3]],  # closer than the ramp
        [[5.0, 0.5], [1.0, 0.3]],  # not increasing
        [[1.0, 0.0]],
        [[1.0, -0.5]],
        [[1.0, float("nan")]],
        [[1.0, 0.5, 3.0]],
    ],
)
def test_bad_speed_changes_are_refused_naming_the_field(changes):
    with pytest.raises(ConfigError) as info:
        make_reference("circle", speed_changes=changes)
    assert info.value.field == "reference.speed_changes"
    assert "speeds > 0" in info.value.allowed


def test_driving_options_are_checked():
    for bad in ("yes", 1, None, 0.0):
        with pytest.raises(ConfigError) as info:
            make_reference("circle", reverse=bad)
        assert info.value.field == "reference.reverse"
        assert info.value.allowed == "true or false"
    with pytest.raises(ConfigError, match="reference.speed_ramp"):
        make_reference("line", speed_changes=[[1.0, 0.5]], speed_ramp=0.0)
    # timed waypoints take their speed from their times; a lemniscate has no constant speed
    with pytest.raises(ConfigError) as info:
        make_reference("waypoints", points=PTS, times=TIMES, speed_changes=[[1.0, 0.5]])
    assert info.value.field == "reference.speed_changes"
    with pytest.raises(ConfigError) as info:
        make_reference("lemniscate", speed_changes=[[1.0, 0.5]])
    assert info.value.field == "reference.speed_changes"
    assert "reverse" in info.value.allowed
    assert make_reference("lemniscate", reverse=np.bool_(True)).reverse is True


def test_csv_waypoints_take_the_driving_options(tmp_path):
    path = tmp_path / "path.csv"
    path.write_text("x,y\n" + "\n".join(f"{x},{y}" for x, y in PTS) + "\n", encoding="utf-8")
    ref = make_reference(
        "waypoints", path=str(path), speed=0.3, reverse=True, speed_changes=[[2.0, 0.5]]
    )
    same = Waypoints(PTS, speed=0.3, reverse=True, speed_changes=[[2.0, 0.5]])
    t = np.linspace(0.0, 8.0, 17)
    np.testing.assert_array_equal(ref.sample(t).theta, same.sample(t).theta)


def test_toml_reference_tables_accept_the_driving_options(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(
        '[reference]\nname = "rounded_square"\nreverse = true\n'
        "speed_changes = [[4.0, 0.5], [10.0, 0.2]]\nspeed_ramp = 3.0\n",
        encoding="utf-8",
    )
    _, _, reference = load_config(path).build()
    assert reference.reverse and reference.speed_changes == ((4.0, 0.5), (10.0, 0.2))
    assert reference.speed_ramp == 3.0
    path.write_text('[reference]\nname = "circle"\nreverse = "yes"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="reference.reverse"):
        load_config(path).build()
