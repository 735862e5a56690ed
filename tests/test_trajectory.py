"""Tests of the reference trajectories (agvtrack.trajectory)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvtrack.errors import ConfigError
from agvtrack.trajectory import (
    REFERENCES,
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
LOOP = PTS + [[0.0, 0.0]]
TIMES = [0.0, 4.0, 9.0, 13.0, 20.0, 26.0]

H = 1e-3  # step of the 5-point central difference [s]


def _references() -> dict[str, Reference]:
    return {
        "circle_cw": Circle(),
        "circle_ccw": Circle(speed=0.4, period=25.0, clockwise=False, duration=60.0),
        "line": Line(speed=0.3, heading=2.5),
        "gerono": Lemniscate(),
        "bernoulli": Lemniscate(kind="bernoulli", size=1.5, period=45.0),
        "sinusoid": Sinusoid(amplitude=0.8, wavelength=3.0),
        "square_ccw": RoundedSquare(),
        "square_cw": RoundedSquare(side=3.0, corner_radius=0.5, speed=0.4, clockwise=True),
        "waypoints_open": Waypoints(PTS, speed=0.3),
        "waypoints_closed": Waypoints(PTS, speed=0.3, closed=True),
        "waypoints_timed": Waypoints(PTS, times=TIMES[:5]),
        "waypoints_timed_closed": Waypoints(LOOP, times=TIMES, closed=True),
    }


def _kinks(ref: Reference) -> np.ndarray:
    """Times where the reference is only piecewise smooth (third derivative of x jumps)."""
    if isinstance(ref, RoundedSquare):
        straight = ref.side - 2 * ref.corner_radius
        quarter = straight + 0.5 * math.pi * ref.corner_radius
        ends = [q * quarter for q in range(-4, 20)] + [
            q * quarter + straight for q in range(-4, 20)
        ]
        return np.array(ends) / ref.speed
    if isinstance(ref, Waypoints):
        lap = ref.knot_times[-1]
        return np.concatenate([ref.knot_times + k * lap for k in range(-1, 3)])
    return np.array([])


def _fd(ref: Reference, field: str, t: np.ndarray) -> np.ndarray:
    def f(tt):
        return getattr(ref.sample(tt), field)

    return (f(t - 2 * H) - 8 * f(t - H) + 8 * f(t + H) - f(t + 2 * H)) / (12 * H)


@pytest.mark.parametrize("key", list(_references()))
def test_kinematic_consistency_by_finite_differences(key):
    ref = _references()[key]
    rng = np.random.default_rng(sum(map(ord, key)))
    t = rng.uniform(-0.1 * ref.duration, 1.6 * ref.duration, 600)
    kinks = _kinks(ref)
    if kinks.size:
        t = t[np.min(np.abs(t[:, None] - kinks[None, :]), axis=1) > 3 * H]
    s = ref.sample(t)
    scale = max(1.0, float(np.max(np.abs(s.v))), float(np.max(np.abs(s.omega))))
    tol = 1e-8 * scale
    np.testing.assert_allclose(_fd(ref, "x", t), s.v * np.cos(s.theta), atol=tol, rtol=0)
    np.testing.assert_allclose(_fd(ref, "y", t), s.v * np.sin(s.theta), atol=tol, rtol=0)
    np.testing.assert_allclose(_fd(ref, "theta", t), s.omega, atol=tol, rtol=0)
    np.testing.assert_allclose(_fd(ref, "v", t), s.dv, atol=tol, rtol=0)
    np.testing.assert_allclose(_fd(ref, "omega", t), s.domega, atol=1e-7 * scale, rtol=0)
    # heading is continuous over a dense grid (never wrapped) and the start pose is reported
    grid = np.linspace(0.0, 2.5 * ref.duration, 20001)
    g = ref.sample(grid)
    step = grid[1] - grid[0]
    assert np.max(np.abs(np.diff(g.theta))) <= np.max(np.abs(g.omega)) * step * 1.01 + 1e-12
    x0, y0, th0 = ref.initial_pose
    s0 = ref.sample(0.0)
    assert (float(s0.x), float(s0.y), float(s0.theta)) == (x0, y0, th0)
    assert s0.x.shape == ()


def test_sampling_is_vectorised_over_any_shape():
    for ref in _references().values():
        t = np.linspace(0, ref.duration, 12).reshape(3, 4)
        s = ref.sample(t)
        flat = ref.sample(t.ravel())
        for name in ("x", "y", "theta", "v", "omega", "dv", "domega"):
            assert getattr(s, name).shape == (3, 4)
            np.testing.assert_allclose(getattr(s, name).ravel(), getattr(flat, name), atol=1e-13)
        assert s.pose().shape == (3, 4, 3)


def test_paper_circle_closed_form():
    ref = Circle()
    radius = 0.25 * 40 / (2 * math.pi)
    assert radius == pytest.approx(1.5915, abs=5e-5)
    assert ref.radius == pytest.approx(radius, rel=1e-15)
    assert ref.centre == (0.0, pytest.approx(-radius))
    assert ref.initial_pose == (0.0, 0.0, 0.0)
    s10 = ref.sample(10.0)
    assert (float(s10.x), float(s10.y), float(s10.theta)) == pytest.approx(
        (radius, -radius, -math.pi / 2), abs=1e-14
    )
    s20 = ref.sample(20.0)
    assert float(s20.theta) == pytest.approx(-math.pi, abs=1e-14)  # continuous: not +pi
    assert (float(s20.x), float(s20.y)) == pytest.approx((0.0, -2 * radius), abs=1e-14)
    assert float(ref.sample(40.0).theta) == pytest.approx(-2 * math.pi, abs=1e-14)
    t = np.linspace(0, 40, 401)
    s = ref.sample(t)
    np.testing.assert_allclose(np.hypot(s.x, s.y + radius), radius, rtol=1e-14)
    np.testing.assert_allclose(s.omega, -2 * math.pi / 40)
    np.testing.assert_allclose(s.v, 0.25)
    np.testing.assert_allclose(s.theta, -2 * math.pi * t / 40, atol=1e-14)


def test_rounded_square_geometry():
    ref = RoundedSquare(side=2.0, corner_radius=0.4, speed=0.25)
    perimeter = 4 * (2.0 - 0.8) + 2 * math.pi * 0.4
    assert ref.duration == pytest.approx(perimeter / 0.25)
    end = ref.sample(ref.duration)
    assert (float(end.x), float(end.y)) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert float(end.theta) == pytest.approx(2 * math.pi, abs=1e-12)
    # bounding box of the path is side x side, starting at the bottom side
    s = ref.sample(np.linspace(0, ref.duration, 20001))
    assert float(s.x.min()) == pytest.approx(-0.4, abs=1e-6)
    assert float(s.x.max()) == pytest.approx(1.6, abs=1e-6)
    assert float(s.y.min()) == pytest.approx(0.0, abs=1e-12)
    assert float(s.y.max()) == pytest.approx(2.0, abs=1e-6)
    assert set(np.unique(np.round(s.omega, 12))) == {0.0, round(0.25 / 0.4, 12)}
    # one corner arc: omega jumps exactly where the first straight ends
    t_end = 1.2 / 0.25
    assert float(ref.sample(t_end - 1e-9).omega) == 0.0
    assert float(ref.sample(t_end + 1e-9).omega) == pytest.approx(0.625)
    with pytest.raises(ConfigError, match="reference.corner_radius"):
        RoundedSquare(side=1.0, corner_radius=0.6)


def test_rounded_square_with_half_side_radius_is_a_circle_at_every_sample():
    # corner_radius = side/2 leaves no straight: the yaw rate is speed/radius everywhere,
    # including t = 0 and the quarter points where one arc hands over to the next
    ref = RoundedSquare(side=2.0, corner_radius=1.0, speed=0.37)
    quarters = np.arange(-8, 40) * ref.duration / 4
    t = np.concatenate([quarters, np.linspace(0, 9 * ref.duration, 999)])
    np.testing.assert_array_equal(ref.sample(t).omega, np.full(t.shape, 0.37))
    circle = Circle(speed=0.37, period=ref.duration, clockwise=False).sample(t)
    np.testing.assert_allclose(ref.sample(t).theta, circle.theta, rtol=0, atol=1e-12)


def test_lemniscates_are_closed_figure_eights():
    for kind in ("gerono", "bernoulli"):
        ref = Lemniscate(kind=kind, size=2.0, period=60.0)
        assert ref.initial_pose == pytest.approx((0.0, 0.0, math.pi / 4))
        s = ref.sample(np.array([15.0, 30.0, 45.0, 60.0]))
        np.testing.assert_allclose(s.x, [2.0, 0.0, -2.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(s.y, 0.0, atol=1e-12)
        assert float(s.theta[-1]) == pytest.approx(math.pi / 4, abs=1e-12)  # net turning zero
    # Bernoulli's defining property: (x^2 + y^2)^2 = c^2 (x^2 - y^2) with c = size
    s = Lemniscate(kind="bernoulli", size=1.5, period=10.0).sample(np.linspace(0, 10, 101))
    r2 = s.x**2 + s.y**2
    np.testing.assert_allclose(r2**2, 1.5**2 * (s.x**2 - s.y**2), atol=1e-13)


def test_sinusoid_closed_form():
    ref = Sinusoid(speed=0.5, amplitude=0.3, wavelength=2.0)
    t = np.linspace(0, 40, 81)
    s = ref.sample(t)
    np.testing.assert_allclose(s.x, 0.5 * t)
    np.testing.assert_allclose(s.y, 0.3 * np.sin(2 * math.pi * 0.5 * t / 2.0), atol=1e-15)
    slope = 0.3 * 2 * math.pi / 2.0 * np.cos(2 * math.pi * s.x / 2.0)
    np.testing.assert_allclose(s.v, 0.5 * np.sqrt(1 + slope**2), rtol=1e-14)


@pytest.mark.slow
def test_waypoint_spline_passes_through_the_points_at_constant_speed():
    for closed in (False, True):
        ref = Waypoints(PTS, speed=0.3, closed=closed)
        expected = np.array(LOOP if closed else PTS)
        assert ref.knot_times.shape == (len(expected),)
        s = ref.sample(ref.knot_times)
        np.testing.assert_allclose(np.stack([s.x, s.y], -1), expected, atol=1e-12)
        # the arc length agrees with an independent polyline length of a dense sampling
        t = np.linspace(0.0, ref.duration, 200001)
        d = ref.sample(t)
        polyline = float(np.sum(np.hypot(np.diff(d.x), np.diff(d.y))))
        assert ref.length == pytest.approx(polyline, rel=1e-9)
        assert ref.duration == pytest.approx(ref.length / 0.3, rel=1e-14)
        step = np.hypot(np.diff(d.x), np.diff(d.y))
        np.testing.assert_allclose(step, 0.3 * (t[1] - t[0]), rtol=1e-6)
    closed = Waypoints(PTS, speed=0.3, closed=True)
    lap = closed.sample(np.array([0.0, closed.duration, 2 * closed.duration]))
    np.testing.assert_allclose(lap.x, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.diff(lap.theta), 2 * math.pi, atol=1e-12)  # counter-clockwise


def test_timed_waypoints_hit_their_times():
    ref = Waypoints(LOOP, times=[t + 5.0 for t in TIMES], closed=True)  # shifted to start at 0
    s = ref.sample(np.array(TIMES))
    np.testing.assert_allclose(np.stack([s.x, s.y], -1), LOOP, atol=1e-12)
    assert ref.duration == 26.0
    with pytest.raises(ConfigError, match=r"reference.times\[2\]"):
        Waypoints(PTS, times=[0, 2, 2, 5, 6])
    with pytest.raises(ConfigError, match="reference.speed"):
        Waypoints(PTS, times=[0, 1, 2, 3, 4], speed=0.2)
    with pytest.raises(ConfigError, match=r"reference.points\[2\]"):
        Waypoints([[0, 0], [1, 1], [1, 1]])
    with pytest.raises(ConfigError, match="at least 2 waypoints"):
        Waypoints([[0, 0]])


def _write(tmp_path, text, name="path.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_from_csv_reads_columns_in_any_order(tmp_path):
    path = _write(tmp_path, "y, x\n0,0\n0.2,1\n1,2\n2,1.5\n1.5,0\n")
    ref = Waypoints.from_csv(path, speed=0.3)
    np.testing.assert_allclose(ref.points, PTS)
    np.testing.assert_allclose(ref.sample(ref.duration).x, 0.0, atol=1e-12)
    timed = _write(
        tmp_path,
        "t,x,y\n" + "\n".join(f"{t},{x},{y}" for t, (x, y) in zip(TIMES, LOOP, strict=True)),
    )
    ref = make_reference("waypoints", path=timed, closed=True)
    assert ref.duration == 26.0
    np.testing.assert_allclose(ref.sample(9.0).y, 1.0, atol=1e-12)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "x,z\n0,0\n1,1\n",
            "header: got ['x', 'z']; expected columns x and y (and optionally t); missing y",
        ),
        ("x,y\n0,0\n", "got '1 data row(s)'; expected at least 2 waypoints"),
        ("x,y\n0,0\n1,nan\n2,2\n", "line 3 column y: got 'nan'; expected a finite number"),
        ("x,y\n0,0\n1,abc\n", "line 3 column y: got 'abc'; expected a number"),
        (
            "x,y\n0,0\n1,1\n1,1\n",
            "line 4: got [1.0, 1.0]; expected a point different from the previous row",
        ),
        (
            "x,y,t\n0,0,0\n1,1,2\n2,0,1\n",
            "line 4 column t: got 1.0; expected a time > the previous",
        ),
        ("", "got 'an empty file'"),
    ],
)
def test_from_csv_errors_name_the_file_and_the_problem(tmp_path, text, message):
    path = _write(tmp_path, text, "bad.csv")
    with pytest.raises(ConfigError) as info:
        Waypoints.from_csv(path)
    text_ = str(info.value)
    assert f"waypoints file '{path}'" in text_
    assert message in text_


def test_from_csv_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="waypoints file .*nowhere.csv.*expected a readable CSV"):
        Waypoints.from_csv(tmp_path / "nowhere.csv")


def test_make_reference_registry_and_errors():
    assert set(REFERENCES) == {
        "circle",
        "line",
        "lemniscate",
        "sinusoid",
        "rounded_square",
        "waypoints",
    }
    ref = make_reference("circle", speed=0.5, period=20.0)
    assert isinstance(ref, Circle) and ref.radius == pytest.approx(0.5 * 20 / (2 * math.pi))
    for original in _references().values():
        rebuilt = make_reference(**original.to_dict())
        t = np.linspace(0, original.duration, 7)
        np.testing.assert_allclose(rebuilt.sample(t).theta, original.sample(t).theta)
        assert type(rebuilt) is type(original)
    with pytest.raises(ConfigError) as info:
        make_reference("spiral")
    assert "reference.name: got 'spiral'" in str(info.value)
    assert "circle, line, lemniscate, sinusoid, rounded_square, waypoints" in str(info.value)
    with pytest.raises(ConfigError) as info:
        make_reference("circle", radius=2.0)
    assert "reference.radius: got 2.0" in str(info.value)
    assert "speed, period, clockwise, duration" in str(info.value)
    with pytest.raises(ConfigError, match="reference.speed: got -1"):
        make_reference("line", speed=-1)
    with pytest.raises(ConfigError, match="reference.kind: got 'cassini'"):
        make_reference("lemniscate", kind="cassini")
    with pytest.raises(ConfigError, match="reference.points: got None"):
        make_reference("waypoints")


@pytest.mark.parametrize(
    "points",
    [
        [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]],  # out and back along one line
        [[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [1.0, 1.0], [0.0, 0.0]],  # a mirrored return
    ],
)
def test_a_hairpin_is_refused_at_construction(points):
    # Before: built, then NaN headings and an IndexError deep inside sampling.
    with pytest.raises(ConfigError) as info:
        Waypoints(points)
    assert "doubles back" in info.value.allowed


def test_a_sharp_but_smooth_turn_is_accepted_and_finite():
    ref = Waypoints([[0.0, 0.0], [1.0, 0.0], [0.0, 0.3]])
    s = ref.sample(np.linspace(0.0, ref.duration, 2001))
    assert all(np.all(np.isfinite(getattr(s, name))) for name in ("x", "y", "theta", "v", "omega"))


def test_waypoint_times_must_be_nonnegative_and_bounded():
    from agvtrack.trajectory import MAX_WAYPOINT_TIME, Waypoints

    points = [[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]]
    with pytest.raises(ConfigError, match=r"reference.times\[0\]: got -1.0; expected a time in"):
        Waypoints(points, times=[-1.0, 1.0, 2.0])
    with pytest.raises(ConfigError, match=r"reference.times\[2\]"):
        Waypoints(points, times=[0.0, 1.0, 10 * MAX_WAYPOINT_TIME])
    with pytest.raises(ConfigError, match=r"reference.times\[2\]: got 0.5; expected a time >"):
        Waypoints(points, times=[0.0, 1.0, 0.5])


def test_waypoint_coordinates_and_count_are_bounded():
    from agvtrack.trajectory import MAX_WAYPOINTS, Waypoints

    with pytest.raises(ConfigError, match=r"reference.points\[1\].*\|x\|, \|y\| <= 1e\+06"):
        Waypoints([[0.0, 0.0], [1e300, 0.0], [2e300, 1.0]])
    many = np.column_stack([np.arange(MAX_WAYPOINTS + 1.0), np.zeros(MAX_WAYPOINTS + 1)])
    with pytest.raises(ConfigError, match=f"at most {MAX_WAYPOINTS} waypoints"):
        Waypoints(many)


def test_from_csv_refuses_devices_and_negative_times(tmp_path):
    with pytest.raises(ConfigError, match="regular file"):
        Waypoints.from_csv("/dev/zero")
    path = tmp_path / "w.csv"
    path.write_text("x,y,t\n0,0,-2\n1,0,1\n2,1,2\n")
    with pytest.raises(ConfigError, match="line 2 column t: got '-2'; expected a time >= 0"):
        Waypoints.from_csv(path)


def test_a_path_that_doubles_back_between_samples_is_refused(tmp_path):
    from agvtrack.trajectory import Waypoints

    # back and forth on a line: the spline turns back between grid points, never exactly at one
    with pytest.raises(ConfigError, match="doubles back on itself"):
        Waypoints([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ConfigError, match="keeps moving"):
        Waypoints([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 0.0]], times=[0.0, 1.0, 2.0, 3.5])
    path = tmp_path / "w.csv"
    path.write_text("x,y\n0,0\n1,0\n0,0\n1,0\n0,0\n1,0\n")
    with pytest.raises(ConfigError, match="doubles back on itself"):
        Waypoints.from_csv(path)
