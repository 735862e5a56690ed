"""Reference trajectories: pose, speed, yaw rate and their time derivatives as functions of t.

Every reference is a feasible motion of a differential-drive vehicle's axle midpoint P0: its
samples satisfy ``x' = v cos(theta)``, ``y' = v sin(theta)``, ``theta' = omega`` exactly, with
``dv = v'`` and ``domega = omega'``. Headings are continuous (never wrapped to (-pi, pi]), so
``theta`` of a clockwise circle keeps decreasing past ``-pi``. Sampling is vectorised: ``t`` may
be a scalar or an array of any shape, and every field of the returned :class:`ReferenceSample`
has the shape of ``t``.

References are defined for all ``t``; ``duration`` is the length of the run they describe (one
lap for closed paths). Closed paths repeat with a continuous heading; open paths (lines,
sinusoids, open waypoint paths) continue naturally (straight on past the ends of a waypoint
path).

Two driving options are common to the references and applied once, in
:meth:`Reference.sample`, to the path a class defines:

* ``reverse=True``: the same positions at the same times, driven backwards (reversing): the
  heading is the path tangent + pi, ``v = -|p'|``; ``omega`` is unchanged and ``dv`` changes
  sign.
* ``speed_changes=[(t_1, v_1), ...]`` (references with a constant ``speed``): a timed speed
  schedule along the same path, a list of ``[time [s], speed [m/s]]``. From ``t_i`` the speed
  moves smoothly (half a cosine, over ``speed_ramp`` seconds, > 0, :data:`DEFAULT_SPEED_RAMP`
  by default) from the previous speed to ``v_i``; it starts at ``speed``.

Use :func:`make_reference` to build one by name, as a configuration file does.
"""

from __future__ import annotations

import csv
import inspect
import io
import math
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agvtrack._validate import number as check_number
from agvtrack.errors import ConfigError

__all__ = [
    "ReferenceSample",
    "Reference",
    "Circle",
    "Line",
    "Lemniscate",
    "Sinusoid",
    "RoundedSquare",
    "Waypoints",
    "REFERENCES",
    "make_reference",
]

Array = NDArray[np.float64]
_TWO_PI = 2.0 * math.pi


#: (rule, unit) of the common reference options (see :attr:`Reference.OPTIONS`).
_SPEED, _TIME, _LENGTH, _FLAG = ("pos", "m/s"), ("pos", "s"), ("pos", "m"), ("bool", "")


@dataclass(frozen=True)
class ReferenceSample:
    """A reference sampled at times ``t``; every field has the shape of ``t``.

    Attributes
    ----------
    t, x, y : ndarray
        Time [s] and position of P0 [m].
    theta : ndarray
        Heading [rad], continuous (not wrapped).
    v : ndarray
        Forward speed [m/s].
    omega : ndarray
        Yaw rate [rad/s].
    dv : ndarray
        Time derivative of ``v`` [m/s^2].
    domega : ndarray
        Time derivative of ``omega`` [rad/s^2].
    """

    t: Array
    x: Array
    y: Array
    theta: Array
    v: Array
    omega: Array
    dv: Array
    domega: Array

    def pose(self) -> Array:
        """``[x, y, theta]`` stacked on a new last axis, shape ``t.shape + (3,)``."""
        return np.stack([self.x, self.y, self.theta], axis=-1)


def _wrap(a: Array) -> Array:
    """Wrap angles to [-pi, pi)."""
    return (a + math.pi) % _TWO_PI - math.pi


class _Unwrapper:
    """Continuous heading for arbitrary (unsorted) query points from a dense unwrapped table.

    ``theta(q) = table(nearest grid point) + wrap(atan2 - table)``, exact as long as the heading
    changes by less than pi between neighbouring grid points (checked at construction).
    """

    def __init__(self, q0: float, q1: float, heading_at: Any, n: int = 4097) -> None:
        for _ in range(6):
            grid = np.linspace(q0, q1, n)
            table = np.unwrap(heading_at(grid))
            if np.max(np.abs(np.diff(table)), initial=0.0) < 0.5:
                break
            n = 4 * n - 3
        self.q0, self.q1, self.n = q0, q1, n
        self.table = table
        self.scale = (n - 1) / (q1 - q0)
        self.span = float(table[-1] - table[0])

    def __call__(self, q: Array, wrapped: Array) -> Array:
        idx = np.clip(np.rint((q - self.q0) * self.scale), 0, self.n - 1).astype(np.intp)
        base = self.table[idx]
        return base + _wrap(wrapped - base)


def _planar(xd: Array, yd: Array, xdd: Array, ydd: Array, xddd: Array, yddd: Array):
    """Speed, yaw rate and their derivatives from time derivatives of a planar curve."""
    v2 = xd * xd + yd * yd
    v = np.sqrt(v2)
    num = xd * ydd - yd * xdd
    omega = num / v2
    dv = (xd * xdd + yd * ydd) / v
    domega = (xd * yddd - yd * xddd) / v2 - 2.0 * omega * dv / v
    return v, omega, dv, domega


#: Default time [s] a scheduled speed change takes.
DEFAULT_SPEED_RAMP = 2.0


def _reversed(s: ReferenceSample) -> ReferenceSample:
    """``s`` driven backwards: same positions, heading + pi, ``v`` and ``dv`` negated."""
    return ReferenceSample(
        t=s.t,
        x=s.x,
        y=s.y,
        theta=s.theta + math.pi,
        v=-s.v,
        omega=s.omega,
        dv=-s.dv,
        domega=s.domega,
    )


def _check_speed_changes(value: Any, ramp: float) -> tuple[tuple[float, float], ...]:
    """``((t_i, v_i), ...)``: times >= 0 at least ``ramp`` apart, speeds > 0; ConfigError."""
    where = "reference.speed_changes"
    allowed = (
        f"a list of [time [s], speed [m/s]] pairs, times >= 0 increasing at least speed_ramp = "
        f"{ramp:g} s apart, speeds > 0"
    )
    if isinstance(value, str | bytes):
        raise ConfigError(where, value, allowed)
    try:
        table = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(where, value, allowed) from None
    if table.ndim != 2 or table.shape[1] != 2 or table.shape[0] == 0:
        raise ConfigError(where, value, allowed)
    times, speeds = table[:, 0], table[:, 1]
    if not (
        np.all(np.isfinite(table))
        and times[0] >= 0.0
        and np.all(np.diff(times) >= ramp)
        and np.all(speeds > 0.0)
    ):
        raise ConfigError(where, value, allowed)
    return tuple((float(a), float(b)) for a, b in table)


def _speed_schedule(
    t: Array, initial: float, changes: tuple[tuple[float, float], ...], ramp: float
) -> tuple[Array, Array, Array]:
    """Distance [m], speed [m/s] and acceleration [m/s^2] at ``t`` of a speed schedule.

    The speed is ``initial`` up to the first change; over ``[t_i, t_i + ramp]`` it moves from
    the previous speed ``u`` to ``v_i`` as ``u + (v_i - u) (1 - cos(pi f)) / 2``, ``f`` the
    fraction of the ramp done, so the acceleration is continuous (zero at both ends of a ramp).
    """
    distance, speed, accel = initial * t, np.full_like(t, initial), np.zeros_like(t)
    previous, held_from, held_distance = initial, 0.0, 0.0
    for time, target in changes:
        start = held_distance + previous * (time - held_from)  # distance as the ramp starts
        delta = target - previous
        f = np.clip((t - time) / ramp, 0.0, 1.0)
        begun = t >= time
        ramping = begun & (t <= time + ramp)
        distance = np.where(
            begun,
            start
            + previous * ramp * f
            + 0.5 * delta * ramp * (f - np.sin(math.pi * f) / math.pi)
            + target * np.maximum(t - time - ramp, 0.0),
            distance,
        )
        speed = np.where(begun, previous + 0.5 * delta * (1.0 - np.cos(math.pi * f)), speed)
        accel = np.where(ramping, 0.5 * delta * math.pi / ramp * np.sin(math.pi * f), accel)
        previous, held_from = target, time + ramp
        held_distance = start + (previous - 0.5 * delta) * ramp
    return distance, speed, accel


class Reference(ABC):
    """A reference trajectory for P0.

    Attributes
    ----------
    name : str
        Registry name (``"circle"``, ...).
    duration : float
        Length of the run the reference describes [s].
    """

    name: ClassVar[str] = "reference"
    duration: float
    #: The options in :meth:`to_dict` order: name -> (rule, unit), the rule one of
    #: :data:`agvtrack._validate.RULES`, ``"bool"``, or ``""`` for an option the class checks.
    OPTIONS: ClassVar[dict[str, tuple[str, str]]] = {}
    #: Driven backwards (see :meth:`sample`).
    reverse: bool = False
    #: Timed speed schedule ``((t_i, v_i), ...)`` [s, m/s] and its ramp time [s].
    speed_changes: tuple[tuple[float, float], ...] = ()
    speed_ramp: float = DEFAULT_SPEED_RAMP
    #: The path's own speed the schedule scales [m/s] (``speed`` of the class).
    _path_speed: float = 1.0

    def sample(self, t: ArrayLike) -> ReferenceSample:
        """Sample the reference at times ``t`` [s] (scalar or array of any shape).

        The class's path (:meth:`_sample_path`), retimed by :attr:`speed_changes` and turned
        round by :attr:`reverse` when they are set (see the module docstring).
        """
        t = self._times(t)
        if not self.speed_changes and not self.reverse:
            return self._sample_path(t)
        s = self._retimed(t) if self.speed_changes else self._sample_path(t)
        if self.reverse:
            s = _reversed(s)
        return s

    def _sample_path(self, t: Array) -> ReferenceSample:
        """The forward path at its own timing, at finite times ``t`` [s]."""
        raise NotImplementedError(f"{type(self).__name__} defines no path")

    def _retimed(self, t: Array) -> ReferenceSample:
        """The path at the scheduled speed: sampled at ``tau(t)`` with ``tau' = v(t)/speed``."""
        nominal = self._path_speed
        distance, speed, accel = _speed_schedule(t, nominal, self.speed_changes, self.speed_ramp)
        rate, rate_dot = speed / nominal, accel / nominal
        s = self._sample_path(distance / nominal)
        return ReferenceSample(
            t=t,
            x=s.x,
            y=s.y,
            theta=s.theta,
            v=s.v * rate,
            omega=s.omega * rate,
            dv=s.dv * rate * rate + s.v * rate_dot,
            domega=s.domega * rate * rate + s.omega * rate_dot,
        )

    def _set_driving(
        self,
        reverse: bool,
        speed_changes: ArrayLike | None = None,
        speed_ramp: float = DEFAULT_SPEED_RAMP,
    ) -> None:
        """Check and store the driving options (after the class's own, ``speed`` included)."""
        if not isinstance(reverse, bool | np.bool_):
            raise ConfigError("reference.reverse", reverse, "true or false")
        self.reverse = bool(reverse)
        self.speed_ramp = check_number("reference.speed_ramp", speed_ramp, "pos", "s")
        if speed_changes is None:
            return
        path_speed = getattr(self, "speed", None)
        if path_speed is None:
            raise ConfigError(
                "reference.speed_changes",
                speed_changes,
                "no speed changes on a reference without a constant speed (waypoint times "
                "set the speed)",
            )
        self._path_speed = float(path_speed)
        self.speed_changes = _check_speed_changes(speed_changes, self.speed_ramp)

    def _driving_options(self) -> dict[str, Any]:
        """The driving options that differ from driving forwards at the path's own timing."""
        out: dict[str, Any] = {}
        if self.speed_changes:
            out["speed_changes"] = [list(change) for change in self.speed_changes]
            out["speed_ramp"] = self.speed_ramp
        if self.reverse:
            out["reverse"] = True
        return out

    @property
    def initial_pose(self) -> tuple[float, float, float]:
        """``(x, y, theta)`` at ``t = 0`` [m, m, rad]."""
        s = self.sample(0.0)
        return float(s.x), float(s.y), float(s.theta)

    def to_dict(self) -> dict[str, Any]:
        """``{"name": ..., **options}`` such that ``make_reference(**d)`` rebuilds it."""
        return {"name": self.name, **self._options(), **self._driving_options()}

    def _options(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.OPTIONS}

    def _checked(self, name: str, value: Any) -> Any:
        """``value`` of option ``name`` checked against :attr:`OPTIONS` (float or bool)."""
        rule, unit = self.OPTIONS[name]
        if rule == "bool":
            if not isinstance(value, bool | np.bool_):
                raise ConfigError(f"reference.{name}", value, "true or false")
            return bool(value)
        return check_number(f"reference.{name}", value, rule, unit)

    def _set_options(self, **values: Any) -> None:
        """Check and store options, in the order given."""
        for name, value in values.items():
            setattr(self, name, self._checked(name, value))

    def __repr__(self) -> str:
        options = {**self._options(), **self._driving_options()}
        opts = ", ".join(f"{k}={v!r}" for k, v in options.items())
        return f"{type(self).__name__}({opts})"

    @staticmethod
    def _times(t: ArrayLike) -> Array:
        t = np.asarray(t, dtype=np.float64)
        if not np.all(np.isfinite(t)):
            raise ValueError("reference sample times must be finite")
        return t


class Circle(Reference):
    """The paper's circle: constant speed and yaw rate, starting at the origin heading +x.

    ``R = speed * period / (2 pi)``; with ``s = -1`` (clockwise) or ``+1``:
    ``theta = s 2 pi t / period``, ``x = R sin(2 pi t/period)``,
    ``y = s R (1 - cos(2 pi t/period))`` (centre ``(0, s R)``).

    Parameters
    ----------
    speed : float
        Forward speed [m/s], > 0 (paper: 0.25).
    period : float
        Time per lap [s], > 0 (paper: 40).
    clockwise : bool
        Turn direction (paper: clockwise, ``omega < 0``).
    duration : float
        Run length [s], > 0.
    reverse, speed_changes, speed_ramp
        The driving options of every reference (see the module docstring).
    """

    name = "circle"
    OPTIONS = {"speed": _SPEED, "period": _TIME, "clockwise": _FLAG, "duration": _TIME}

    def __init__(
        self,
        speed: float = 0.25,
        period: float = 40.0,
        clockwise: bool = True,
        duration: float = 40.0,
        *,
        reverse: bool = False,
        speed_changes: ArrayLike | None = None,
        speed_ramp: float = DEFAULT_SPEED_RAMP,
    ) -> None:
        self._set_options(speed=speed, period=period, clockwise=clockwise, duration=duration)
        self._set_driving(reverse, speed_changes, speed_ramp)
        self.radius = self.speed * self.period / _TWO_PI
        self.omega = (-1.0 if self.clockwise else 1.0) * _TWO_PI / self.period

    @property
    def centre(self) -> tuple[float, float]:
        """Centre of the circle [m]."""
        return 0.0, (-self.radius if self.clockwise else self.radius)

    def _sample_path(self, t: Array) -> ReferenceSample:
        sgn = -1.0 if self.clockwise else 1.0
        phase = (_TWO_PI / self.period) * t
        x = self.radius * np.sin(phase)
        y = sgn * self.radius * (1.0 - np.cos(phase)) + 0.0  # + 0.0 turns -0.0 into 0.0
        z = np.zeros_like(t)
        return ReferenceSample(
            t=t,
            x=x,
            y=y,
            theta=sgn * phase + 0.0,
            v=np.full_like(t, self.speed),
            omega=np.full_like(t, self.omega),
            dv=z,
            domega=z.copy(),
        )


class Line(Reference):
    """A straight line from the origin at constant speed.

    Parameters
    ----------
    speed : float
        Forward speed [m/s], > 0.
    heading : float
        Direction of travel [rad].
    duration : float
        Run length [s], > 0.
    reverse, speed_changes, speed_ramp
        The driving options of every reference (see the module docstring).
    """

    name = "line"
    OPTIONS = {"speed": _SPEED, "heading": ("any", "rad"), "duration": _TIME}

    def __init__(
        self,
        speed: float = 0.25,
        heading: float = 0.0,
        duration: float = 40.0,
        *,
        reverse: bool = False,
        speed_changes: ArrayLike | None = None,
        speed_ramp: float = DEFAULT_SPEED_RAMP,
    ) -> None:
        self._set_options(speed=speed, heading=heading, duration=duration)
        self._set_driving(reverse, speed_changes, speed_ramp)

    def _sample_path(self, t: Array) -> ReferenceSample:
        z = np.zeros_like(t)
        d = self.speed * t
        return ReferenceSample(
            t=t,
            x=d * math.cos(self.heading),
            y=d * math.sin(self.heading),
            theta=np.full_like(t, self.heading),
            v=np.full_like(t, self.speed),
            omega=z,
            dv=z.copy(),
            domega=z.copy(),
        )


class _CurveReference(Reference):
    """A reference given by closed-form ``x(t), y(t)`` with derivatives up to third order."""

    period: float | None = None

    def _setup_heading(self) -> None:
        if self.period is not None:

            def heading(t: Array) -> Array:
                xd, yd = self._velocity(t)
                return np.arctan2(yd, xd)

            self._unwrap = _Unwrapper(0.0, self.period, heading)

    def _velocity(self, t: Array) -> tuple[Array, Array]:
        """``(x', y')`` at times ``t``, the same numbers as :meth:`_derivs` gives (a class may
        compute them alone: the heading table needs nothing else)."""
        d = self._derivs(t)
        return d[2], d[3]

    @abstractmethod
    def _derivs(self, t: Array) -> tuple[Array, ...]:
        """``(x, y, x', y', x'', y'', x''', y''')`` at times ``t``."""

    def _sample_path(self, t: Array) -> ReferenceSample:
        x, y, xd, yd, xdd, ydd, xddd, yddd = self._derivs(t)
        v, omega, dv, domega = _planar(xd, yd, xdd, ydd, xddd, yddd)
        wrapped = np.arctan2(yd, xd)
        if self.period is None:
            theta = wrapped
        else:
            laps = np.floor(t / self.period)
            theta = self._unwrap(t - laps * self.period, wrapped) + laps * self._unwrap.span
        return ReferenceSample(t=t, x=x, y=y, theta=theta, v=v, omega=omega, dv=dv, domega=domega)


class Lemniscate(_CurveReference):
    """A figure eight through the origin, traversed once per ``period``.

    With ``p = 2 pi t / period`` and half-width ``A = size``:

    * ``kind="gerono"``: ``x = A sin p``, ``y = A sin p cos p``;
    * ``kind="bernoulli"``: ``x = A sin p / (1 + cos^2 p)``, ``y = A sin p cos p / (1 + cos^2 p)``.

    Both start at the crossing point (the origin) heading ``pi/4``. The speed varies along the
    path; the heading swings back and forth (net turning per lap is zero).

    Parameters
    ----------
    kind : {"gerono", "bernoulli"}
    size : float
        Half-width ``A`` [m], > 0 (the curve spans ``-A <= x <= A``).
    period : float
        Time per figure eight [s], > 0.
    duration : float, optional
        Run length [s]; one period by default.
    reverse : bool
        Drive the path backwards (reversing): heading + pi, negative speed.
    """

    name = "lemniscate"
    KINDS = ("gerono", "bernoulli")
    OPTIONS = {"kind": ("", ""), "size": _LENGTH, "period": _TIME, "duration": _TIME}

    def __init__(
        self,
        kind: str = "gerono",
        size: float = 2.0,
        period: float = 60.0,
        duration: float | None = None,
        *,
        reverse: bool = False,
    ) -> None:
        if kind not in self.KINDS:
            raise ConfigError("reference.kind", kind, "one of 'gerono', 'bernoulli'")
        self.kind = kind
        self._set_options(size=size, period=period)
        self.duration = self.period if duration is None else self._checked("duration", duration)
        self._set_driving(reverse)
        self._setup_heading()

    def _derivs(self, t: Array) -> tuple[Array, ...]:
        w = _TWO_PI / self.period
        a = self.size
        p = w * t
        s, c = np.sin(p), np.cos(p)
        if self.kind == "gerono":
            s2, c2 = np.sin(2 * p), np.cos(2 * p)
            x = a * s
            y = 0.5 * a * s2
            return (
                x,
                y,
                a * w * c,
                a * w * c2,
                -a * w**2 * s,
                -2 * a * w**2 * s2,
                -a * w**3 * c,
                -4 * a * w**3 * c2,
            )
        # Bernoulli: x = a s g, y = a s c g with g = 1/(1 + c^2); Leibniz rule on jets
        # (derivatives with respect to p, scaled by w^k at the end)
        q = 1.0 + c * c
        q1 = -2.0 * s * c  # dq/dp = -sin(2p)
        q2 = -2.0 * (c * c - s * s)  # = -2 cos(2p)
        q3 = 8.0 * s * c  # = 4 sin(2p)
        g = 1.0 / q
        g1 = -q1 * g * g
        g2 = (2.0 * q1 * q1 - q * q2) * g**3
        g3 = (-6.0 * q1**3 + 6.0 * q * q1 * q2 - q * q * q3) * g**4
        f = (s, c, -s, -c)  # sin p and its derivatives
        s2, c2 = np.sin(2 * p), np.cos(2 * p)
        h = (0.5 * s2, c2, -2.0 * s2, -4.0 * c2)  # sin p cos p and its derivatives
        gj = (g, g1, g2, g3)

        def leibniz(u: tuple[Array, ...]) -> list[Array]:
            return [
                u[0] * gj[0],
                u[1] * gj[0] + u[0] * gj[1],
                u[2] * gj[0] + 2 * u[1] * gj[1] + u[0] * gj[2],
                u[3] * gj[0] + 3 * u[2] * gj[1] + 3 * u[1] * gj[2] + u[0] * gj[3],
            ]

        xs = leibniz(f)
        ys = leibniz(h)
        return (
            a * xs[0],
            a * ys[0],
            a * w * xs[1],
            a * w * ys[1],
            a * w**2 * xs[2],
            a * w**2 * ys[2],
            a * w**3 * xs[3],
            a * w**3 * ys[3],
        )

    def _velocity(self, t: Array) -> tuple[Array, Array]:
        """``(x', y')`` of :meth:`_derivs`, operation for operation (the same bits), without
        the higher derivatives: the heading table built at construction needs only these."""
        w = _TWO_PI / self.period
        a = self.size
        p = w * t
        if self.kind == "gerono":
            return a * w * np.cos(p), a * w * np.cos(2 * p)
        s, c = np.sin(p), np.cos(p)
        q = 1.0 + c * c
        q1 = -2.0 * s * c
        g = 1.0 / q
        g1 = -q1 * g * g
        s2, c2 = np.sin(2 * p), np.cos(2 * p)
        # the first-order Leibniz terms of (sin p) g and (sin p cos p) g, as in _derivs
        return a * w * (c * g + s * g1), a * w * (c2 * g + 0.5 * s2 * g1)


class Sinusoid(_CurveReference):
    """A sine wave along +x: ``x = speed t``, ``y = amplitude sin(2 pi x / wavelength)``.

    The forward speed along x is constant; the speed along the path is
    ``speed sqrt(1 + (dy/dx)^2)``. The heading stays within (-pi/2, pi/2).

    Parameters
    ----------
    speed : float
        Speed along x [m/s], > 0.
    amplitude : float
        Lateral amplitude [m], >= 0.
    wavelength : float
        Wavelength along x [m], > 0.
    duration : float
        Run length [s], > 0.
    reverse, speed_changes, speed_ramp
        The driving options of every reference (see the module docstring); here
        ``speed_changes`` schedules the speed along x.
    """

    name = "sinusoid"
    OPTIONS = {
        "speed": _SPEED,
        "amplitude": ("nonneg", "m"),
        "wavelength": _LENGTH,
        "duration": _TIME,
    }

    def __init__(
        self,
        speed: float = 0.25,
        amplitude: float = 0.5,
        wavelength: float = 4.0,
        duration: float = 40.0,
        *,
        reverse: bool = False,
        speed_changes: ArrayLike | None = None,
        speed_ramp: float = DEFAULT_SPEED_RAMP,
    ) -> None:
        self._set_options(
            speed=speed, amplitude=amplitude, wavelength=wavelength, duration=duration
        )
        self.period = None
        self._set_driving(reverse, speed_changes, speed_ramp)

    def _derivs(self, t: Array) -> tuple[Array, ...]:
        k = _TWO_PI * self.speed / self.wavelength  # rad/s
        a = self.amplitude
        s, c = np.sin(k * t), np.cos(k * t)
        z = np.zeros_like(t)
        return (
            self.speed * t,
            a * s,
            np.full_like(t, self.speed),
            a * k * c,
            z,
            -a * k * k * s,
            z,
            -a * k**3 * c,
        )


class RoundedSquare(Reference):
    """A square with rounded corners at constant speed, starting at the origin heading +x.

    Four straight sides of length ``side - 2 corner_radius`` joined by quarter circles of radius
    ``corner_radius``; the heading is continuous (C1 path). The yaw rate is piecewise constant
    (0 on the sides, ``+-speed/corner_radius`` on the arcs) and *jumps* where a side meets an
    arc; ``dv`` and ``domega`` are reported as 0 everywhere (the impulses of ``omega`` at the
    junctions are left out).

    Parameters
    ----------
    side : float
        Outer side length [m], > 0.
    corner_radius : float
        Corner radius [m], ``0 < corner_radius <= side/2`` (``side/2`` gives a circle).
    speed : float
        Forward speed [m/s], > 0.
    clockwise : bool
        Turn direction (counter-clockwise, left turns, by default).
    duration : float, optional
        Run length [s]; one lap by default (at ``speed``).
    reverse, speed_changes, speed_ramp
        The driving options of every reference (see the module docstring).
    """

    name = "rounded_square"
    OPTIONS = {
        "side": _LENGTH,
        "corner_radius": _LENGTH,
        "speed": _SPEED,
        "clockwise": _FLAG,
        "duration": _TIME,
    }

    def __init__(
        self,
        side: float = 2.0,
        corner_radius: float = 0.4,
        speed: float = 0.25,
        clockwise: bool = False,
        duration: float | None = None,
        *,
        reverse: bool = False,
        speed_changes: ArrayLike | None = None,
        speed_ramp: float = DEFAULT_SPEED_RAMP,
    ) -> None:
        self._set_options(side=side, corner_radius=corner_radius)
        if self.corner_radius > self.side / 2:
            raise ConfigError(
                "reference.corner_radius", corner_radius, f"a number in (0, side/2 = {side / 2}]"
            )
        self._set_options(speed=speed, clockwise=clockwise)
        rc = self.corner_radius
        self._straight = self.side - 2.0 * rc
        self._arc = 0.5 * math.pi * rc
        self._quarter = self._straight + self._arc
        self.lap_length = 4.0 * self._quarter
        self.duration = (
            self.lap_length / self.speed
            if duration is None
            else self._checked("duration", duration)
        )
        sg = -1.0 if self.clockwise else 1.0
        self._sign = sg
        th = sg * 0.5 * math.pi * np.arange(5)
        starts = np.zeros((4, 2))
        for q in range(3):
            starts[q + 1] = starts[q] + self._straight * np.array(
                [math.cos(th[q]), math.sin(th[q])]
            )
            starts[q + 1] += (
                sg
                * rc
                * np.array(
                    [
                        math.sin(th[q + 1]) - math.sin(th[q]),
                        -(math.cos(th[q + 1]) - math.cos(th[q])),
                    ]
                )
            )
        self._starts = starts
        self._theta0 = th[:4]
        self._set_driving(reverse, speed_changes, speed_ramp)

    def _sample_path(self, t: Array) -> ReferenceSample:
        sg, rc = self._sign, self.corner_radius
        s = self.speed * t
        laps = np.floor(s / self.lap_length)
        s_lap = s - laps * self.lap_length
        q = np.clip(np.floor(s_lap / self._quarter), 0, 3).astype(np.intp)
        d = s_lap - q * self._quarter
        d_line = np.minimum(d, self._straight)
        d_arc = np.maximum(d - self._straight, 0.0)
        th0 = self._theta0[q]
        theta = th0 + sg * d_arc / rc
        x = self._starts[q, 0] + d_line * np.cos(th0) + sg * rc * (np.sin(theta) - np.sin(th0))
        y = self._starts[q, 1] + d_line * np.sin(th0) - sg * rc * (np.cos(theta) - np.cos(th0))
        # arcs are [straight, quarter) like the quarters [q, q + 1); with no straight (a circle)
        # every sample is on an arc, also where rounding puts d a hair below 0
        on_arc = (d >= self._straight) | (self._straight == 0.0)
        omega = np.where(on_arc, sg * self.speed / rc, 0.0)
        z = np.zeros_like(t)
        return ReferenceSample(
            t=t,
            x=x,
            y=y,
            theta=theta + laps * sg * _TWO_PI,
            v=np.full_like(t, self.speed),
            omega=omega,
            dv=z,
            domega=z.copy(),
        )


# ---------------------------------------------------------------------------- waypoints

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)
_SUBDIV = 16  # arc-length table points per spline segment


#: Largest |x|, |y| of a waypoint [m] and largest waypoint time [s]: beyond these the spline's
#: arithmetic overflows or loses the centimetres a tracking error is measured in.
MAX_WAYPOINT_COORDINATE = 1e6
MAX_WAYPOINT_TIME = 1e7
#: Most waypoints of one path (the arc-length tables grow 16 entries per waypoint).
MAX_WAYPOINTS = 100_000


def _first_repeated_point(pts: Array) -> int | None:
    """Index of the first point of ``pts`` (shape (n, 2)) equal to the one before it, or None."""
    step = np.hypot(*np.diff(pts, axis=0).T)
    repeated = np.flatnonzero(step == 0)
    return int(repeated[0]) + 1 if repeated.size else None


def _validate_points(points: Any, where: str) -> Array:
    """(n, 2) finite points, 2 <= n <= :data:`MAX_WAYPOINTS`, |x|, |y| <=
    :data:`MAX_WAYPOINT_COORDINATE`, no two consecutive equal; ConfigError naming ``where``."""
    try:
        pts = np.array(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(where, points, "an (n, 2) array of finite numbers") from None
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ConfigError(where, f"array of shape {pts.shape}", "an (n, 2) array of (x, y) [m]")
    if pts.shape[0] < 2:
        raise ConfigError(where, f"{pts.shape[0]} point(s)", "at least 2 waypoints")
    bad = ~np.isfinite(pts)
    if np.any(bad):
        k = int(np.argwhere(bad)[0][0])
        raise ConfigError(f"{where}[{k}]", pts[k].tolist(), "finite x and y")
    if pts.shape[0] > MAX_WAYPOINTS:
        raise ConfigError(where, f"{pts.shape[0]} points", f"at most {MAX_WAYPOINTS} waypoints")
    big = np.abs(pts) > MAX_WAYPOINT_COORDINATE
    if np.any(big):
        k = int(np.argwhere(big)[0][0])
        raise ConfigError(
            f"{where}[{k}]", pts[k].tolist(), f"|x|, |y| <= {MAX_WAYPOINT_COORDINATE:g} [m]"
        )
    k = _first_repeated_point(pts)
    if k is not None:
        raise ConfigError(
            f"{where}[{k}]",
            pts[k].tolist(),
            f"a point different from the previous one (duplicate of waypoint {k - 1})",
        )
    return pts


def _tangent_reversal(velocity: Array) -> int | None:
    """Index of the first sample after which the direction of ``velocity`` (shape (n, 2))
    turns by more than 120 degrees to the next sample, or None."""
    norm = np.linalg.norm(velocity, axis=-1)
    unit = velocity / np.where(norm > 0, norm, 1.0)[:, None]
    cosine = np.sum(unit[:-1] * unit[1:], axis=-1)
    sharp = np.flatnonzero(cosine < -0.5)
    return int(sharp[0]) if sharp.size else None


class Waypoints(Reference):
    """A smooth path through user waypoints.

    Without ``times`` the path is a cubic spline through the points parametrised by chord
    length, re-parametrised by its true arc length (Gauss-Legendre quadrature and Newton
    inversion) and traversed at constant ``speed``. With ``times`` the spline is in time,
    ``x(t), y(t)``, and the speed follows from it.

    ``closed=False`` uses a natural spline (zero curvature at the ends); past the ends the
    reference continues straight on along the end tangent, so ``omega`` stays continuous.
    ``closed=True`` uses a periodic spline (the first point is appended if the last point
    differs from it; with ``times`` the last row must repeat the first point, its time closing
    the lap) and the reference repeats lap after lap with a continuous heading.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Waypoints ``(x, y)`` [m]; no two consecutive points equal. The path starts at the first.
    speed : float, optional
        Constant speed along the path [m/s], > 0; 0.25 by default. Not allowed with ``times``.
    times : array_like, shape (n,), optional
        Strictly increasing times [s] of the waypoints; shifted so that the first is t = 0.
    closed : bool
        Closed (periodic) path.
    duration : float, optional
        Run length [s]; by default the time to traverse the path once (at ``speed``).
    reverse, speed_changes, speed_ramp
        The driving options of every reference (see the module docstring); no
        ``speed_changes`` with ``times``.

    Attributes
    ----------
    length : float
        Path length of one traversal [m].
    knot_times : ndarray
        Times [s] at which the reference passes the waypoints (for a closed path the last one
        is the return to the first point).

    Raises
    ------
    ConfigError
        For invalid points, times or options, or a timed spline whose speed vanishes.
    """

    name = "waypoints"

    def __init__(
        self,
        points: ArrayLike,
        speed: float | None = None,
        times: ArrayLike | None = None,
        closed: bool = False,
        duration: float | None = None,
        *,
        reverse: bool = False,
        speed_changes: ArrayLike | None = None,
        speed_ramp: float = DEFAULT_SPEED_RAMP,
        _where: str | None = None,
    ) -> None:
        pw = "reference.points" if _where is None else f"{_where} rows"
        tw = "reference.times" if _where is None else f"{_where} column t"
        pts = _validate_points(points, pw)
        if not isinstance(closed, bool | np.bool_):
            raise ConfigError("reference.closed", closed, "true or false")
        self.closed = bool(closed)
        self.points = pts
        if times is not None:
            if speed is not None:
                raise ConfigError(
                    "reference.speed", speed, "no speed when waypoint times are given"
                )
            tt = np.array(times, dtype=np.float64)
            if tt.shape != (pts.shape[0],):
                raise ConfigError(tw, f"shape {tt.shape}", f"one time per waypoint ({len(pts)})")
            bad = ~(np.isfinite(tt) & (tt >= 0) & (tt <= MAX_WAYPOINT_TIME))
            if np.any(bad):
                k = int(np.flatnonzero(bad)[0])
                raise ConfigError(
                    f"{tw}[{k}]", float(tt[k]), f"a time in [0, {MAX_WAYPOINT_TIME:g}] [s]"
                )
            dt = np.diff(tt)
            if np.any(dt <= 0):
                k = int(np.flatnonzero(dt <= 0)[0]) + 1
                raise ConfigError(
                    f"{tw}[{k}]", float(tt[k]), f"a time > the previous one ({tt[k - 1]})"
                )
            self.times = tt - tt[0]
            self.speed = None
            self._setup_timed(pw, tw)
        else:
            self.times = None
            self.speed = (
                0.25 if speed is None else check_number("reference.speed", speed, "pos", "m/s")
            )
            self._setup_arclength(pw)
        self.duration = (
            self._lap_time
            if duration is None
            else check_number("reference.duration", duration, "pos", "s")
        )
        self._set_driving(reverse, speed_changes, speed_ramp)

    # --- construction ---------------------------------------------------------------------
    def _closed_points(self, where: str, timed: bool) -> Array:
        pts = self.points
        if not self.closed:
            return pts
        if timed:
            if not np.array_equal(pts[0], pts[-1]) or len(pts) < 4:
                raise ConfigError(
                    where,
                    f"{len(pts)} points ending at {pts[-1].tolist()}",
                    "a closed timed path: at least 3 distinct points and a last row repeating "
                    "the first point (its time closes the lap)",
                )
            return pts
        if np.array_equal(pts[0], pts[-1]):
            pts = pts[:-1]
        if len(pts) < 3:
            raise ConfigError(where, f"{len(pts)} distinct points", "at least 3 for a closed path")
        return np.vstack([pts, pts[:1]])

    def _setup_arclength(self, where: str) -> None:
        pts = self._closed_points(where, timed=False)
        chord = np.hypot(*np.diff(pts, axis=0).T)
        u = np.concatenate([[0.0], np.cumsum(chord)])
        from scipy.interpolate import CubicSpline  # 35 MiB of SciPy: only for waypoint paths

        self._spline = CubicSpline(u, pts, axis=0, bc_type="periodic" if self.closed else "natural")
        self._u_end = float(u[-1])
        # arc-length table on a refined grid of the spline parameter
        grid = np.concatenate(
            [np.linspace(u[k], u[k + 1], _SUBDIV, endpoint=False) for k in range(len(chord))]
            + [[u[-1]]]
        )
        du = np.diff(grid)
        nodes = grid[:-1, None] + 0.5 * du[:, None] * (_GL_NODES + 1.0)
        speed = np.linalg.norm(self._spline(nodes, 1), axis=-1)
        # A path that doubles back on itself (a hairpin) has a cusp, typically exactly at a
        # waypoint, which the quadrature nodes never hit: check the grid points too.
        grid_velocity = self._spline(grid, 1)
        grid_speed = np.linalg.norm(grid_velocity, axis=-1)
        slowest = min(float(np.min(speed)), float(np.min(grid_speed)))
        # A cusp between two grid points shows as the tangent turning almost back on itself
        # from one grid point to the next (a smooth path turns a few degrees there).
        reversal = _tangent_reversal(grid_velocity)
        if reversal is not None or not slowest > 1e-6 * float(np.max(speed)):
            at = int(np.argmin(grid_speed)) if reversal is None else reversal
            k = at // _SUBDIV
            raise ConfigError(
                where,
                self.points.tolist(),
                f"waypoints giving a smooth path (it doubles back on itself near waypoint {k}: "
                "a cusp where the heading is undefined)",
            )
        seg = 0.5 * du * (speed @ _GL_WEIGHTS)
        self._ugrid = grid
        self._sgrid = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self._sgrid[-1])
        self._lap_time = self.length / self.speed
        self.knot_times = self._sgrid[::_SUBDIV] / self.speed

        def heading(uq: Array) -> Array:
            d = self._spline(uq, 1)
            return np.arctan2(d[..., 1], d[..., 0])

        self._unwrap = _Unwrapper(0.0, self._u_end, heading, n=16 * len(grid) + 1)
        d0, d1 = self._spline(0.0, 1), self._spline(self._u_end, 1)
        self._tan0 = d0 / np.linalg.norm(d0)
        self._tan1 = d1 / np.linalg.norm(d1)

    def _setup_timed(self, where_points: str, where: str) -> None:
        pts = self._closed_points(where_points, timed=True)
        tt = self.times
        from scipy.interpolate import CubicSpline  # 35 MiB of SciPy: only for waypoint paths

        self._spline = CubicSpline(
            tt, pts, axis=0, bc_type="periodic" if self.closed else "natural"
        )
        self._lap_time = float(tt[-1])
        self.knot_times = tt.copy()
        dense = np.linspace(0.0, tt[-1], 64 * len(tt) + 1)
        vel = self._spline(dense, 1)
        speed = np.linalg.norm(vel, axis=-1)
        scale = np.max(speed)
        k = int(np.argmin(speed))
        reversal = _tangent_reversal(vel)  # a stop between two samples: the path turns back
        if reversal is not None:
            k = reversal
        if reversal is not None or speed[k] < 1e-6 * scale:
            raise ConfigError(
                where,
                self.times.tolist(),
                f"times giving a path that keeps moving (the spline stops near t = "
                f"{dense[k]:.4g} s)",
            )
        self.length = float(np.trapezoid(speed, dense))

        def heading(tq: Array) -> Array:
            d = self._spline(tq, 1)
            return np.arctan2(d[..., 1], d[..., 0])

        self._unwrap = _Unwrapper(0.0, self._lap_time, heading, n=64 * len(tt) + 1)

    @classmethod
    def from_csv(
        cls,
        path: str | os.PathLike[str],
        speed: float | None = None,
        closed: bool = False,
        duration: float | None = None,
        *,
        reverse: bool = False,
        speed_changes: ArrayLike | None = None,
        speed_ramp: float = DEFAULT_SPEED_RAMP,
    ) -> Waypoints:
        """Read waypoints from a CSV file with a header naming columns ``x, y`` and optionally
        ``t`` (any order, other columns ignored).

        Parameters
        ----------
        path : path-like
            The CSV file.
        speed, closed, duration, reverse, speed_changes, speed_ramp
            As for :class:`Waypoints` (``speed`` and ``speed_changes`` only without a ``t``
            column).

        Raises
        ------
        ConfigError
            Naming the file and the problem: unreadable file, missing columns, fewer than two
            points, non-finite or non-numeric entries, duplicate consecutive points, times not
            increasing.
        """
        from agvtrack.io import (
            MAX_FILE_BYTES,
            check_path_length,
            plan_table_memory,
            read_limited,
        )

        name = os.fspath(path)
        where = f"waypoints file {name!r}"
        check_path_length("waypoints file", name)
        data_bytes = read_limited(
            name,
            MAX_FILE_BYTES["waypoints"],
            lambda reason: ConfigError(
                where,
                "no such file" if reason == "an existing file" else name,
                "a readable CSV file" + ("" if reason == "an existing file" else f", {reason}"),
            ),
            planned=plan_table_memory(where, name, kept=3),
        )
        try:
            text = data_bytes.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(where, f"not UTF-8 ({exc.reason})", "a UTF-8 CSV file") from None
        rows = []
        try:
            for row in csv.reader(io.StringIO(text, newline="")):
                if any(c.strip() for c in row):
                    rows.append(row)
                    if len(rows) > MAX_WAYPOINTS + 1:
                        raise ConfigError(
                            where,
                            f"more than {MAX_WAYPOINTS} rows",
                            f"at most {MAX_WAYPOINTS} waypoints",
                        )
        except csv.Error as exc:
            raise ConfigError(where, str(exc), "a well-formed CSV file") from None
        if not rows:
            raise ConfigError(where, "an empty file", "a header with columns x,y[,t] and rows")
        header = [c.strip().lower() for c in rows[0]]
        missing = [c for c in ("x", "y") if c not in header]
        if missing:
            raise ConfigError(
                f"{where} header",
                rows[0],
                f"columns x and y (and optionally t); missing {', '.join(missing)}",
            )
        cols = {c: header.index(c) for c in ("x", "y", "t") if c in header}
        data = {c: [] for c in cols}
        for lineno, row in enumerate(rows[1:], start=2):
            for c, j in cols.items():
                text = row[j].strip() if j < len(row) else ""
                try:
                    val = float(text)
                except ValueError:
                    raise ConfigError(
                        f"{where} line {lineno} column {c}", text, "a number"
                    ) from None
                if not math.isfinite(val):
                    raise ConfigError(f"{where} line {lineno} column {c}", text, "a finite number")
                if c == "t" and val < 0:
                    raise ConfigError(f"{where} line {lineno} column t", text, "a time >= 0 [s]")
                data[c].append(val)
        n = len(data["x"])
        if n < 2:
            raise ConfigError(f"{where}", f"{n} data row(s)", "at least 2 waypoints")
        pts = np.column_stack([data["x"], data["y"]])
        k = _first_repeated_point(pts)
        if k is not None:
            raise ConfigError(
                f"{where} line {k + 2}",
                pts[k].tolist(),
                f"a point different from the previous row (duplicate of line {k + 1})",
            )
        times = data.get("t")
        if times is not None:
            dt = np.diff(times)
            if np.any(dt <= 0):
                k = int(np.flatnonzero(dt <= 0)[0]) + 1
                raise ConfigError(
                    f"{where} line {k + 2} column t",
                    times[k],
                    f"a time > the previous row's ({times[k - 1]})",
                )
        obj = cls(
            pts,
            speed=speed,
            times=times,
            closed=closed,
            duration=duration,
            reverse=reverse,
            speed_changes=speed_changes,
            speed_ramp=speed_ramp,
            _where=where,
        )
        obj.source = name
        return obj

    def _options(self) -> dict[str, Any]:
        out: dict[str, Any] = {"points": self.points.tolist()}
        if self.times is not None:
            out["times"] = self.times.tolist()
        else:
            out["speed"] = self.speed
        out["closed"] = self.closed
        out["duration"] = self.duration
        return out

    # --- sampling -------------------------------------------------------------------------
    def _u_of_s(self, s: Array) -> Array:
        """Spline parameter at arc length ``s`` in [0, length] (Newton on exact quadrature)."""
        sg, ug = self._sgrid, self._ugrid
        s = np.asarray(s)
        j = np.clip(np.searchsorted(sg, s, side="right") - 1, 0, len(sg) - 2)
        lo, hi = np.asarray(ug[j]), np.asarray(ug[j + 1])
        s_lo = np.asarray(sg[j])
        u = lo + (s - s_lo) / (sg[j + 1] - s_lo) * (hi - lo)
        for _ in range(4):
            half = 0.5 * (u - lo)
            nodes = lo[..., None] + half[..., None] * (_GL_NODES + 1.0)
            sp = np.linalg.norm(self._spline(nodes, 1), axis=-1)
            s_u = s_lo + half * (sp @ _GL_WEIGHTS)
            speed_u = np.linalg.norm(self._spline(u, 1), axis=-1)
            u = np.clip(u - (s_u - s) / speed_u, lo, hi)
        return u

    def _sample_path(self, t: Array) -> ReferenceSample:
        if self.times is not None:
            return self._sample_timed(t)
        return self._sample_arclength(t)

    def _sample_arclength(self, t: Array) -> ReferenceSample:
        V = self.speed
        s = V * t
        if self.closed:
            laps = np.floor(s / self.length)
            s_in = s - laps * self.length
        else:
            laps = np.zeros_like(s)
            s_in = np.clip(s, 0.0, self.length)
        u = self._u_of_s(s_in)
        p = self._spline(u)
        d1 = self._spline(u, 1)
        d2 = self._spline(u, 2)
        d3 = self._spline(u, 3)
        xp, yp = d1[..., 0], d1[..., 1]
        q = np.hypot(xp, yp)
        num = xp * d2[..., 1] - yp * d2[..., 0]
        dnum = xp * d3[..., 1] - yp * d3[..., 0]
        dq = (xp * d2[..., 0] + yp * d2[..., 1]) / q
        kappa = num / q**3
        dkappa_du = dnum / q**3 - 3.0 * num * dq / q**4
        theta = self._unwrap(u, np.arctan2(yp, xp)) + laps * self._unwrap.span
        omega = V * kappa
        domega = V * V * dkappa_du / q
        x, y = p[..., 0], p[..., 1]
        if not self.closed:
            before = s < 0.0
            after = s > self.length
            if np.any(before) or np.any(after):
                ext = np.where(before, s, np.where(after, s - self.length, 0.0))
                tx = np.where(before, self._tan0[0], self._tan1[0])
                ty = np.where(before, self._tan0[1], self._tan1[1])
                out = before | after
                x = np.where(out, x + ext * tx, x)
                y = np.where(out, y + ext * ty, y)
                omega = np.where(out, 0.0, omega)
                domega = np.where(out, 0.0, domega)
        return ReferenceSample(
            t=t,
            x=x,
            y=y,
            theta=theta,
            v=np.full_like(t, V),
            omega=omega,
            dv=np.zeros_like(t),
            domega=domega,
        )

    def _sample_timed(self, t: Array) -> ReferenceSample:
        T = self._lap_time
        if self.closed:
            laps = np.floor(t / T)
            t_in = t - laps * T
        else:
            laps = np.zeros_like(t)
            t_in = np.clip(t, 0.0, T)
        p = self._spline(t_in)
        d1 = self._spline(t_in, 1)
        d2 = self._spline(t_in, 2)
        d3 = self._spline(t_in, 3)
        x, y = p[..., 0], p[..., 1]
        if not self.closed:
            # natural spline: zero acceleration at the ends, so continue at the end velocity
            ext = (t - t_in)[..., None]
            out = ext != 0.0
            x = x + ext[..., 0] * d1[..., 0]
            y = y + ext[..., 0] * d1[..., 1]
            d2 = np.where(out, 0.0, d2)
            d3 = np.where(out, 0.0, d3)
        v, omega, dv, domega = _planar(
            d1[..., 0], d1[..., 1], d2[..., 0], d2[..., 1], d3[..., 0], d3[..., 1]
        )
        theta = self._unwrap(t_in, np.arctan2(d1[..., 1], d1[..., 0])) + laps * self._unwrap.span
        return ReferenceSample(t=t, x=x, y=y, theta=theta, v=v, omega=omega, dv=dv, domega=domega)


REFERENCES: dict[str, type[Reference]] = {
    "circle": Circle,
    "line": Line,
    "lemniscate": Lemniscate,
    "sinusoid": Sinusoid,
    "rounded_square": RoundedSquare,
    "waypoints": Waypoints,
}


def make_reference(name: str, **kwargs: Any) -> Reference:
    """Build a reference by registry name.

    Parameters
    ----------
    name : str
        One of ``circle``, ``line``, ``lemniscate``, ``sinusoid``, ``rounded_square``,
        ``waypoints``.
    **kwargs
        The reference's options (see each class). For ``waypoints``, ``path=`` reads a CSV file
        through :meth:`Waypoints.from_csv` instead of ``points=``.

    Raises
    ------
    ConfigError
        For an unknown name, an unknown option or an invalid value.
    """
    if name not in REFERENCES:
        raise ConfigError("reference.name", name, f"one of {', '.join(REFERENCES)}")
    cls = REFERENCES[name]
    factory: Any = cls
    if cls is Waypoints and "path" in kwargs:
        factory = Waypoints.from_csv
    params = [
        p
        for p in inspect.signature(factory).parameters.values()
        if not p.name.startswith("_") and p.kind is not inspect.Parameter.VAR_KEYWORD
    ]
    allowed = [p.name for p in params]
    for key, value in kwargs.items():
        if key not in allowed:
            extra = " (or path= for a CSV file)" if cls is Waypoints else ""
            raise ConfigError(
                f"reference.{key}", value, f"an option of {name}: {', '.join(allowed)}{extra}"
            )
    required = [p.name for p in params if p.default is inspect.Parameter.empty]
    for key in required:
        if key not in kwargs:
            raise ConfigError(f"reference.{key}", None, f"a value (required by {name})")
    return factory(**kwargs)
