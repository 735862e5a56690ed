"""Tracking-error signals and scalar performance metrics.

Two kinds of function live here.

*Error signals* (:func:`heading_error`, :func:`speed_error`, :func:`position_error`,
:func:`robot_frame_errors`, :func:`circle_path_error`) are element-wise and broadcast over any
leading batch axes; the simulator calls them at every sample.

*Scalar metrics* (:func:`iae`, :func:`ise`, :func:`itae`, :func:`itse`, :func:`rmse`,
:func:`late_rmse`, :func:`max_abs`, :func:`final_abs`, :func:`settling_time`,
:func:`recovery_time`, :func:`control_energy`, :func:`electrical_energy`, :func:`peak_voltage`,
:func:`smoothness`, :func:`voltage_tv_per_second`) reduce a time series;
:func:`compute_per_second` turns a controller's compute per step into compute per second of
control.
Signals carry time on the **last** axis, ``(..., T)``, with the time vector ``t`` of shape
``(T,)``; voltages and currents are ``(..., T, 2)`` (right motor first). Integrals use the
trapezoid rule on the given grid, and results have the leading shape ``(...)``.

Conventions
-----------
- Time-weighted integrals (ITAE, ITSE) weight by the absolute time ``t`` as given, so a run
  starting at ``t[0] = 0`` gives the textbook values (a constant error of 1 over 40 s has
  IAE = ISE = 40 and ITAE = ITSE = 800).
- :func:`rmse` is the *time-weighted* root mean square, ``sqrt(ISE / (t[-1] - t[0]))``, i.e. the
  RMS of the piecewise-linear signal's square under the trapezoid rule. On a uniform grid it
  differs from the sample RMS only by the half weight of the two end samples.
- :func:`settling_time` returns the last time at which ``|e|`` leaves the band, found by linear
  interpolation between samples; ``t[0]`` if the signal is never outside the band; and
  ``unsettled`` (``numpy.inf`` by default) if it is still outside at the final sample.
- :func:`recovery_time` is the settling time of the position error in a band of
  :data:`RECOVERY_THRESHOLD` (2 cm), except that a run that never recovers (still outside at
  the final sample) gets the end of the run ``t[-1]``, never ``inf``: the value stays finite, so
  means, confidence intervals and paired tests over seeds need no special case, and a run that
  never recovers ranks as the slowest possible.

Every scalar metric rejects non-finite input with a :class:`ValueError` rather than returning
NaN.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agvtrack.errors import ConfigError

__all__ = [
    "heading_error",
    "speed_error",
    "position_error",
    "robot_frame_errors",
    "circle_path_error",
    "wrap_angle",
    "iae",
    "ise",
    "itae",
    "itse",
    "rmse",
    "late_rmse",
    "LATE_WINDOW_START",
    "max_abs",
    "final_abs",
    "settling_time",
    "recovery_time",
    "RECOVERY_THRESHOLD",
    "control_energy",
    "electrical_energy",
    "peak_voltage",
    "smoothness",
    "voltage_tv_per_second",
    "compute_per_second",
    "tracking_summary",
    "SUMMARY_KEYS",
    "Metrics",
]

FloatArray = NDArray[np.float64]

#: Default start of the late window of :func:`late_rmse` [s]: after the start transient.
LATE_WINDOW_START = 10.0
#: Default band of :func:`recovery_time` [m]: the position error has recovered once it stays
#: within 2 cm of the reference.
RECOVERY_THRESHOLD = 0.02


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def _float(name: str, value: ArrayLike) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"{name}: expected a real numeric array, got {type(value).__name__}"
        ) from exc
    return arr


def _broadcast(**arrays: ArrayLike) -> list[FloatArray]:
    converted = {k: _float(k, v) for k, v in arrays.items()}
    try:
        shapes = np.broadcast_shapes(*(a.shape for a in converted.values()))
    except ValueError as exc:
        desc = ", ".join(f"{k} {a.shape}" for k, a in converted.items())
        raise ValueError(f"shapes do not broadcast: {desc}; expected broadcastable arrays") from exc
    del shapes  # validated only: the arithmetic that follows broadcasts by itself
    return list(converted.values())


def _time(t: ArrayLike) -> FloatArray:
    tt = _float("t", t)
    if tt.ndim != 1:
        raise ValueError(f"t: expected a 1-D time vector of shape (T,), got shape {tt.shape}")
    if tt.size < 2:
        raise ValueError(f"t: expected at least 2 samples, got {tt.size}")
    if not np.all(np.isfinite(tt)):
        raise ValueError("t: contains non-finite values; expected finite times [s]")
    if np.any(np.diff(tt) <= 0.0):
        raise ValueError("t: expected strictly increasing times [s]")
    return tt


def _signal(name: str, e: ArrayLike, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
    tt = _time(t)
    ee = _float(name, e)
    shape_ok = ee.ndim >= 1 and ee.shape[-1] == tt.size
    _check_signal(name, ee, shape_ok, f"time on the last axis, shape (..., {tt.size}) to match t")
    return ee, tt


def _motor_signal(name: str, u: ArrayLike, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
    tt = _time(t)
    uu = _float(name, u)
    shape_ok = uu.ndim >= 2 and uu.shape[-2:] == (tt.size, 2)
    _check_signal(name, uu, shape_ok, f"shape (..., {tt.size}, 2) (time, then [right, left] motor)")
    return uu, tt


def _check_signal(name: str, values: FloatArray, shape_ok: bool, expected_shape: str) -> None:
    if not shape_ok:
        raise ValueError(f"{name}: expected {expected_shape}, got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name}: contains non-finite values; expected a finite signal")


def _trapz(y: FloatArray, t: FloatArray) -> FloatArray:
    return np.trapezoid(y, x=t, axis=-1)


# --------------------------------------------------------------------------------------------
# error signals (element-wise, broadcasting)
# --------------------------------------------------------------------------------------------
def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap an angle to (−π, π] via ``atan2(sin a, cos a)``.

    Parameters
    ----------
    angle : array_like
        Angle [rad].

    Returns
    -------
    ndarray
        Wrapped angle [rad], same shape.
    """
    a = _float("angle", angle)
    return np.arctan2(np.sin(a), np.cos(a))


def heading_error(theta_ref: ArrayLike, theta: ArrayLike) -> FloatArray:
    """Heading error ``atan2(sin d, cos d)`` with ``d = theta_ref − theta``.

    Wrapping the difference (never θ alone) keeps the error continuous when the reference
    heading passes −π (at t = 20 s on the paper's circle).

    Parameters
    ----------
    theta_ref, theta : array_like
        Reference and actual heading [rad], broadcastable.

    Returns
    -------
    ndarray
        Heading error in (−π, π] [rad].
    """
    tr, th = _broadcast(theta_ref=theta_ref, theta=theta)
    d = tr - th
    return np.arctan2(np.sin(d), np.cos(d))


def speed_error(v_ref: ArrayLike, v: ArrayLike) -> FloatArray:
    """Speed error ``v_ref − v`` [m/s] (broadcasting)."""
    vr, vv = _broadcast(v_ref=v_ref, v=v)
    return vr - vv


def position_error(x_ref: ArrayLike, y_ref: ArrayLike, x: ArrayLike, y: ArrayLike) -> FloatArray:
    """Euclidean distance between the reference point and P0 [m] (broadcasting)."""
    xr, yr, xx, yy = _broadcast(x_ref=x_ref, y_ref=y_ref, x=x, y=y)
    return np.hypot(xr - xx, yr - yy)


def robot_frame_errors(
    x_ref: ArrayLike,
    y_ref: ArrayLike,
    theta_ref: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Pose error expressed in the robot frame (Kanayama et al., 1990).

    With ``Δx = x_ref − x``, ``Δy = y_ref − y``::

        e1 =  cos θ Δx + sin θ Δy      (along-track, positive: reference ahead)
        e2 = −sin θ Δx + cos θ Δy      (cross-track, positive: reference to the left)
        e3 = wrap(θ_ref − θ)

    Parameters
    ----------
    x_ref, y_ref, theta_ref : array_like
        Reference pose [m, m, rad].
    x, y, theta : array_like
        Actual pose of P0 [m, m, rad]. All six broadcast together.

    Returns
    -------
    e1, e2, e3 : ndarray
        Along-track [m], cross-track [m] and heading [rad] errors.
    """
    xr, yr, tr, xx, yy, th = _broadcast(
        x_ref=x_ref, y_ref=y_ref, theta_ref=theta_ref, x=x, y=y, theta=theta
    )
    # the pose error rotated into the vehicle frame, e3 wrapped to (-pi, pi]
    dx, dy, c, s = xr - xx, yr - yy, np.cos(th), np.sin(th)
    e3 = np.arctan2(np.sin(tr - th), np.cos(tr - th))
    return c * dx + s * dy, -s * dx + c * dy, e3


def circle_path_error(
    x: ArrayLike, y: ArrayLike, centre: ArrayLike, radius: ArrayLike
) -> FloatArray:
    """Signed distance from P0 to a circle: positive outside, negative inside [m].

    Parameters
    ----------
    x, y : array_like
        Position of P0 [m].
    centre : array_like
        Circle centre, shape ``(..., 2)`` as ``(x_c, y_c)`` [m]; the leading axes broadcast
        with ``x``.
    radius : array_like
        Circle radius [m], > 0.

    Returns
    -------
    ndarray
        ``hypot(x − x_c, y − y_c) − radius`` [m].
    """
    c = _float("centre", centre)
    if c.ndim < 1 or c.shape[-1] != 2:
        raise ValueError(f"centre: expected shape (..., 2) as (x_c, y_c), got shape {c.shape}")
    r = _float("radius", radius)
    if np.any(~np.isfinite(r)) or np.any(r <= 0):
        raise ValueError(f"radius: got {radius!r}; expected a finite value > 0 [m]")
    xx, yy, cx, cy, rr = _broadcast(x=x, y=y, centre_x=c[..., 0], centre_y=c[..., 1], radius=r)
    return np.hypot(xx - cx, yy - cy) - rr


# --------------------------------------------------------------------------------------------
# scalar metrics of one signal, time on the last axis
# --------------------------------------------------------------------------------------------
def iae(e: ArrayLike, t: ArrayLike) -> FloatArray:
    """Integral of absolute error ``∫|e| dt`` (trapezoid). Units: [e]·s."""
    ee, tt = _signal("e", e, t)
    return _trapz(np.abs(ee), tt)


def ise(e: ArrayLike, t: ArrayLike) -> FloatArray:
    """Integral of squared error ``∫e² dt`` (trapezoid). Units: [e]²·s."""
    ee, tt = _signal("e", e, t)
    return _trapz(ee * ee, tt)


def itae(e: ArrayLike, t: ArrayLike) -> FloatArray:
    """Integral of time-weighted absolute error ``∫t|e| dt`` (trapezoid). Units: [e]·s²."""
    ee, tt = _signal("e", e, t)
    return _trapz(tt * np.abs(ee), tt)


def itse(e: ArrayLike, t: ArrayLike) -> FloatArray:
    """Integral of time-weighted squared error ``∫t e² dt`` (trapezoid). Units: [e]²·s²."""
    ee, tt = _signal("e", e, t)
    return _trapz(tt * ee * ee, tt)


def rmse(e: ArrayLike, t: ArrayLike) -> FloatArray:
    """Time-weighted root mean square ``sqrt(ISE / (t[-1] − t[0]))``. Units: [e]."""
    ee, tt = _signal("e", e, t)
    return np.sqrt(_trapz(ee * ee, tt) / (tt[-1] - tt[0]))


def late_rmse(e: ArrayLike, t: ArrayLike, start: float = LATE_WINDOW_START) -> FloatArray:
    """Time-weighted RMS of the samples at ``t >= start`` (the late window). Units: [e].

    The error after the start transient: :func:`rmse` of the samples from the first one at or
    after ``start`` to the end (no interpolation to ``start`` itself), so a start offset that a
    controller has removed by ``start`` no longer counts.

    Parameters
    ----------
    e, t : array_like
        Signal, shape ``(..., T)``, and its time [s], shape ``(T,)``.
    start : float, optional
        Start of the window [s] (default :data:`LATE_WINDOW_START`, 10 s).

    Returns
    -------
    ndarray
        RMS over the window, shape ``(...)``.

    Raises
    ------
    ConfigError
        If fewer than two samples lie at or after ``start`` (the window has no length).
    """
    ee, tt = _signal("e", e, t)
    start = float(start)
    window = tt >= start
    if not np.isfinite(start) or np.count_nonzero(window) < 2:
        raise ConfigError(
            "start",
            start,
            f"a time [s] with at least two samples at or after it (t[-2] = {tt[-2]:g} s)",
        )
    return rmse(ee[..., window], tt[window])


def max_abs(e: ArrayLike, t: ArrayLike) -> FloatArray:
    """Largest ``|e|`` over the samples. Units: [e]."""
    ee, _ = _signal("e", e, t)
    return np.max(np.abs(ee), axis=-1)


def final_abs(e: ArrayLike, t: ArrayLike) -> FloatArray:
    """``|e|`` at the final sample. Units: [e]."""
    ee, _ = _signal("e", e, t)
    return np.abs(ee[..., -1])


def settling_time(
    e: ArrayLike, t: ArrayLike, band: float, *, unsettled: float = np.inf
) -> FloatArray:
    """Last time at which ``|e|`` leaves the band ``[−band, band]`` [s].

    If the last out-of-band sample is ``k`` (``|e_k| > band ≥ |e_{k+1}|``), the settling time is
    the linearly interpolated crossing ``t_k + (|e_k| − band)/(|e_k| − |e_{k+1}|)·(t_{k+1} − t_k)``.

    Parameters
    ----------
    e : array_like
        Signal, shape ``(..., T)``.
    t : array_like
        Time [s], shape ``(T,)``.
    band : float
        Half-width of the band, > 0, in the units of ``e``.
    unsettled : float, optional
        Returned where ``|e|`` is still outside the band at the final sample (default
        ``numpy.inf``).

    Returns
    -------
    ndarray
        Settling time [s], shape ``(...)``; ``t[0]`` where the signal never leaves the band.
    """
    ee, tt = _signal("e", e, t)
    band = float(band)
    if not np.isfinite(band) or band <= 0:
        raise ValueError(f"band: got {band!r}; expected a finite value > 0")
    a = np.abs(ee)
    outside = a > band
    n = tt.size
    # index of the last out-of-band sample (-1 if none)
    rev = outside[..., ::-1]
    any_out = np.any(outside, axis=-1)
    last = np.where(any_out, n - 1 - np.argmax(rev, axis=-1), -1)
    k = np.clip(last, 0, n - 2)
    a_k = np.take_along_axis(a, k[..., None], axis=-1)[..., 0]
    a_k1 = np.take_along_axis(a, (k + 1)[..., None], axis=-1)[..., 0]
    denom = np.where(a_k - a_k1 > 0, a_k - a_k1, 1.0)
    frac = np.clip((a_k - band) / denom, 0.0, 1.0)
    crossing = tt[k] + frac * (tt[k + 1] - tt[k])
    result = np.where(last < 0, tt[0], crossing)
    return np.where(last == n - 1, float(unsettled), result)


def recovery_time(e: ArrayLike, t: ArrayLike, threshold: float = RECOVERY_THRESHOLD) -> FloatArray:
    """First time after which ``|e|`` stays at or below ``threshold`` until the end [s].

    The :func:`settling_time` of the band ``[−threshold, threshold]`` (crossing interpolated
    linearly between samples; ``t[0]`` if ``|e|`` never exceeds it), except for a run that
    never recovers, still outside at the final sample: its recovery time is the end of the run
    ``t[-1]`` (the run's duration when ``t[0] = 0``), not ``inf``. It stays finite, so statistics
    over seeds need no special case; such a run ties with the slowest possible recovery.

    Parameters
    ----------
    e : array_like
        Error signal, shape ``(..., T)``, typically the position error [m].
    t : array_like
        Time [s], shape ``(T,)``.
    threshold : float, optional
        Half-width of the band, > 0, in the units of ``e`` (default
        :data:`RECOVERY_THRESHOLD`, 0.02 m).

    Returns
    -------
    ndarray
        Recovery time [s], shape ``(...)``, in ``[t[0], t[-1]]``.
    """
    tt = _time(t)
    return settling_time(e, tt, threshold, unsettled=float(tt[-1]))


# --------------------------------------------------------------------------------------------
# actuator metrics, voltages/currents (..., T, 2)
# --------------------------------------------------------------------------------------------
def control_energy(voltages: ArrayLike, t: ArrayLike) -> FloatArray:
    """Control effort ``∫(E_R² + E_L²) dt`` [V²·s].

    Parameters
    ----------
    voltages : array_like
        ``(..., T, 2)`` motor voltages [V], right first.
    t : array_like
        ``(T,)`` time [s].
    """
    u, tt = _motor_signal("voltages", voltages, t)
    return _trapz(np.sum(u * u, axis=-1), tt)


def electrical_energy(voltages: ArrayLike, currents: ArrayLike, t: ArrayLike) -> FloatArray:
    """Electrical energy drawn ``∫(E_R i_R + E_L i_L) dt`` [J] (negative parts regenerate).

    Parameters
    ----------
    voltages, currents : array_like
        ``(..., T, 2)`` [V] and [A], right motor first.
    t : array_like
        ``(T,)`` time [s].
    """
    u, tt = _motor_signal("voltages", voltages, t)
    i, _ = _motor_signal("currents", currents, t)
    if i.shape != u.shape:
        raise ValueError(f"currents: expected the shape of voltages {u.shape}, got shape {i.shape}")
    return _trapz(np.sum(u * i, axis=-1), tt)


def peak_voltage(voltages: ArrayLike, t: ArrayLike) -> FloatArray:
    """Largest ``|E|`` over time and both motors [V]."""
    u, _ = _motor_signal("voltages", voltages, t)
    return np.max(np.abs(u), axis=(-2, -1))


def smoothness(voltages: ArrayLike, t: ArrayLike) -> FloatArray:
    """Total variation ``Σ_k Σ_motor |E_{k+1} − E_k|`` [V] (smaller is smoother)."""
    u, _ = _motor_signal("voltages", voltages, t)
    return np.sum(np.abs(np.diff(u, axis=-2)), axis=(-2, -1))


def voltage_tv_per_second(voltages: ArrayLike, t: ArrayLike) -> FloatArray:
    """Voltage total variation per second ``smoothness / (t[-1] − t[0])`` [V/s].

    The :func:`smoothness` of both motors divided by the run's length, so runs of different
    durations compare (a chattering controller scores hundreds of V/s, a smooth one a few).
    ``voltages`` ``(..., T, 2)`` [V] and ``t`` ``(T,)`` [s] as for :func:`control_energy`.
    """
    u, tt = _motor_signal("voltages", voltages, t)
    return smoothness(u, tt) / (tt[-1] - tt[0])


def compute_per_second(compute_per_step: ArrayLike, sample_time: ArrayLike) -> FloatArray:
    """Compute per second of control: compute per step × steps per second [unit/s].

    A controller sampled every ``sample_time`` seconds steps ``1 / sample_time`` times per
    second, so an NMPC at 20 Hz and a tracker at 100 Hz compare on what they cost a processor
    for the same second of driving, not per call.

    Parameters
    ----------
    compute_per_step : array_like
        Compute time of one control step (any time unit, e.g. µs), ≥ 0; any shape.
    sample_time : array_like
        The controller's sample time [s], > 0, broadcastable with ``compute_per_step``.

    Returns
    -------
    ndarray
        Compute per second of control, in the unit of ``compute_per_step`` per second
        (µs/s for µs per step).
    """
    per_step, period = _broadcast(compute_per_step=compute_per_step, sample_time=sample_time)
    if not np.all(np.isfinite(per_step)) or np.any(per_step < 0):
        raise ConfigError("compute_per_step", compute_per_step, "finite values >= 0")
    if not np.all(np.isfinite(period)) or np.any(period <= 0):
        raise ConfigError("sample_time", sample_time, "finite values > 0 [s]")
    return per_step / period


# --------------------------------------------------------------------------------------------
# summary
# --------------------------------------------------------------------------------------------
SUMMARY_KEYS: tuple[str, ...] = (
    "heading_rmse",
    "heading_iae",
    "heading_ise",
    "heading_itae",
    "heading_max",
    "heading_final",
    "speed_rmse",
    "speed_iae",
    "speed_ise",
    "speed_itae",
    "speed_max",
    "speed_final",
    "position_rmse",
    "position_max",
    "position_final",
    "cross_track_rmse",
    "heading_settling",
    "speed_settling",
    "control_energy",
    "electrical_energy",
    "peak_voltage",
    "smoothness",
)
"""Keys of :func:`tracking_summary`, in order."""


def tracking_summary(
    t: ArrayLike,
    heading_error: ArrayLike,
    speed_error: ArrayLike,
    position_error: ArrayLike,
    cross_track: ArrayLike,
    voltages: ArrayLike,
    currents: ArrayLike,
    *,
    heading_band: float = 0.02,
    speed_band: float = 0.01,
) -> dict[str, FloatArray]:
    """All standard metrics of a closed-loop run.

    Parameters
    ----------
    t : array_like
        ``(T,)`` time [s].
    heading_error, speed_error, position_error, cross_track : array_like
        ``(..., T)`` error signals [rad, m/s, m, m], all of one shape.
    voltages, currents : array_like
        ``(..., T, 2)`` [V] and [A].
    heading_band : float, optional
        Band of ``heading_settling`` [rad] (default 0.02).
    speed_band : float, optional
        Band of ``speed_settling`` [m/s] (default 0.01).

    Returns
    -------
    dict[str, ndarray]
        One array of the leading shape ``(...)`` (``(B,)`` for simulator results) per key of
        :data:`SUMMARY_KEYS`. ``*_settling`` is ``inf`` for a member still outside its band at
        the end (see :func:`settling_time`).
    """
    tt = _time(t)
    signals: dict[str, Any] = {
        "heading_error": heading_error,
        "speed_error": speed_error,
        "position_error": position_error,
        "cross_track": cross_track,
    }
    checked = {k: _signal(k, v, tt)[0] for k, v in signals.items()}
    lead = checked["heading_error"].shape
    for k, v in checked.items():
        if v.shape != lead:
            raise ValueError(
                f"{k}: expected the shape of heading_error {lead}, got shape {v.shape}"
            )
    u, _ = _motor_signal("voltages", voltages, tt)
    if u.shape[:-1] != lead:
        raise ValueError(
            f"voltages: expected shape {lead + (2,)} to match heading_error, got shape {u.shape}"
        )
    h = checked["heading_error"]
    s = checked["speed_error"]
    p = checked["position_error"]
    c = checked["cross_track"]
    return {
        "heading_rmse": rmse(h, tt),
        "heading_iae": iae(h, tt),
        "heading_ise": ise(h, tt),
        "heading_itae": itae(h, tt),
        "heading_max": max_abs(h, tt),
        "heading_final": final_abs(h, tt),
        "speed_rmse": rmse(s, tt),
        "speed_iae": iae(s, tt),
        "speed_ise": ise(s, tt),
        "speed_itae": itae(s, tt),
        "speed_max": max_abs(s, tt),
        "speed_final": final_abs(s, tt),
        "position_rmse": rmse(p, tt),
        "position_max": max_abs(p, tt),
        "position_final": final_abs(p, tt),
        "cross_track_rmse": rmse(c, tt),
        "heading_settling": settling_time(h, tt, heading_band),
        "speed_settling": settling_time(s, tt, speed_band),
        "control_energy": control_energy(u, tt),
        "electrical_energy": electrical_energy(u, currents, tt),
        "peak_voltage": peak_voltage(u, tt),
        "smoothness": smoothness(u, tt),
    }


@dataclass(frozen=True, eq=False)
class Metrics(Mapping[str, FloatArray]):
    """The summary of :func:`tracking_summary`, typed: one attribute per metric.

    Every field is an array of the leading shape of the signals (``(B,)`` for simulator
    results). Errors are in rad (heading), m/s (speed) and m (position, cross-track); ITAE in
    unit·s², ISE in unit²·s, IAE in unit·s; settling times in s (``inf``: not settled);
    ``control_energy`` in V²·s, ``electrical_energy`` in J, ``peak_voltage`` in V and
    ``smoothness`` in V (a total variation over the run; :func:`voltage_tv_per_second` makes
    it V/s) (see the functions of the same names).

    It is also a read-only mapping, so code written for the dict of
    :meth:`agvtrack.sim.SimResult.metrics` (``m["heading_rmse"]``, ``m.items()``) works on it.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> e = np.ones((1, 11))
    >>> m = Metrics.from_summary(tracking_summary(t, e, e, e, e, np.zeros((1, 11, 2)),
    ...                                          np.zeros((1, 11, 2))))
    >>> float(m.heading_iae[0]), float(m["heading_iae"][0])
    (1.0, 1.0)
    """

    heading_rmse: FloatArray
    heading_iae: FloatArray
    heading_ise: FloatArray
    heading_itae: FloatArray
    heading_max: FloatArray
    heading_final: FloatArray
    speed_rmse: FloatArray
    speed_iae: FloatArray
    speed_ise: FloatArray
    speed_itae: FloatArray
    speed_max: FloatArray
    speed_final: FloatArray
    position_rmse: FloatArray
    position_max: FloatArray
    position_final: FloatArray
    cross_track_rmse: FloatArray
    heading_settling: FloatArray
    speed_settling: FloatArray
    control_energy: FloatArray
    electrical_energy: FloatArray
    peak_voltage: FloatArray
    smoothness: FloatArray

    @classmethod
    def from_summary(cls, summary: Mapping[str, ArrayLike]) -> Metrics:
        """Build from a :func:`tracking_summary` dict (extra keys are refused)."""
        missing = [k for k in SUMMARY_KEYS if k not in summary]
        extra = [k for k in summary if k not in SUMMARY_KEYS]
        if missing or extra:
            raise ValueError(
                f"summary: missing keys {missing}, unknown keys {extra}; expected {SUMMARY_KEYS}"
            )
        return cls(**{k: np.asarray(summary[k], dtype=float) for k in SUMMARY_KEYS})

    def member(self, index: int) -> dict[str, float]:
        """The metrics of one batch member as plain floats."""
        return {k: float(np.asarray(getattr(self, k))[index]) for k in SUMMARY_KEYS}

    def to_dict(self) -> dict[str, FloatArray]:
        """A mutable dict of the arrays (what :meth:`SimResult.metrics` returns)."""
        return {k: getattr(self, k) for k in SUMMARY_KEYS}

    def __getitem__(self, key: str) -> FloatArray:
        if key not in SUMMARY_KEYS:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(SUMMARY_KEYS)

    def __len__(self) -> int:
        return len(SUMMARY_KEYS)
