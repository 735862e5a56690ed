"""Frequency responses of fractional operators, FOPID laws and their approximations.

Ideal responses use the principal branch ``(jω)^alpha = ω^alpha exp(j alpha π/2)``. Numbers
only: the Bode plot of these responses is :func:`agvtrack.report.fractional_plots.bode_plot`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from agvtrack.fractional._checks import band as check_band
from agvtrack.fractional._checks import finite_real
from agvtrack.fractional.discrete import DigitalFilter
from agvtrack.fractional.oustaloup import ZPK

__all__ = [
    "BandEdgeWarning",
    "approximation_error",
    "approximation_response",
    "crossover_warning",
    "fopid_frequency_response",
    "fractional_power_response",
    "gain_crossovers",
    "zpk_frequency_response",
]


class BandEdgeWarning(UserWarning):
    """A loop crossover lies close to (or outside) the band of a fractional approximation."""


def _frequencies(w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=float)
    if not (np.all(np.isfinite(w)) and np.all(w > 0)):
        raise ValueError("w: expected finite angular frequencies > 0 [rad/s]")
    return w


def fractional_power_response(alpha: float, w: np.ndarray) -> np.ndarray:
    """``(jω)^alpha = ω^alpha exp(j alpha π/2)`` at angular frequencies ``w`` [rad/s]."""
    a = finite_real("alpha", alpha)
    w = _frequencies(w)
    return w**a * np.exp(1j * a * math.pi / 2)


def fopid_frequency_response(
    kp: float, ki: float, kd: float, lam: float, mu: float, w: np.ndarray
) -> np.ndarray:
    """Ideal FOPID response ``C(jω) = Kp + Ki (jω)^(-λ) + Kd (jω)^μ`` (paper eq. 30).

    Parameters
    ----------
    kp, ki, kd : float
        Proportional, integral and derivative gains.
    lam, mu : float
        Integral and derivative orders.
    w : array_like
        Angular frequencies [rad/s] (> 0).

    Returns
    -------
    ndarray of complex, shape of ``w``

    Examples
    --------
    >>> complex(fopid_frequency_response(1, 1, 1, 0.5, 0.5, 1.0))   # 1 + sqrt(2)
    (2.414213562373095+0j)
    """
    kp, ki, kd = (finite_real(n, v) for n, v in (("kp", kp), ("ki", ki), ("kd", kd)))
    return (
        kp
        + ki * fractional_power_response(-finite_real("lam", lam), w)
        + kd * fractional_power_response(finite_real("mu", mu), w)
    )


def zpk_frequency_response(zpk: ZPK, w: np.ndarray) -> np.ndarray:
    """Response of a continuous ``(zeros, poles, gain)`` filter at ``w`` [rad/s]."""
    from scipy import signal  # imports all of scipy.signal: only for the analysis

    zeros, poles, gain = zpk
    w = _frequencies(w)
    _, h = signal.freqs_zpk(np.asarray(zeros), np.asarray(poles), float(gain), worN=w.ravel())
    return h.reshape(w.shape)


def approximation_error(approx: np.ndarray, ideal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude error [dB] and phase error [deg] of ``approx`` relative to ``ideal``.

    Both are computed from the ratio ``approx / ideal``, so the phase error is wrapped into
    (-180°, 180°].
    """
    ratio = np.asarray(approx, dtype=complex) / np.asarray(ideal, dtype=complex)
    return 20.0 * np.log10(np.abs(ratio)), np.degrees(np.angle(ratio))


def gain_crossovers(w: np.ndarray, response: np.ndarray) -> np.ndarray:
    """Frequencies where ``|response|`` crosses 1, interpolated linearly in log-log coordinates.

    Parameters
    ----------
    w : array_like, shape (K,)
        Increasing angular frequencies [rad/s].
    response : array_like, shape (K,)
        Complex loop response ``L(jω)`` at ``w``.

    Returns
    -------
    ndarray
        Crossover frequencies [rad/s], increasing (empty if none).
    """
    w = _frequencies(w)
    mag = np.log10(np.abs(np.asarray(response)))
    sign = np.sign(mag)
    idx = np.nonzero(sign[:-1] * sign[1:] < 0)[0]
    exact = w[:-1][mag[:-1] == 0.0]
    lw = np.log10(w)
    frac = mag[idx] / (mag[idx] - mag[idx + 1])
    crossings = 10 ** (lw[idx] + frac * (lw[idx + 1] - lw[idx]))
    return np.sort(np.concatenate([crossings, exact]))


def crossover_warning(
    crossover: float | np.ndarray, wb: float, wh: float, *, warn: bool = True
) -> str | None:
    """Warn when a loop crossover lies within a decade of either edge of the band.

    The Oustaloup filter is accurate only well inside ``[wb, wh]`` (1.4 dB and 22.5° of error at
    the edges for r = 0.5), so a crossover in ``[wb, 10 wb]`` or ``[wh/10, wh]``, or outside the
    band, makes the stability margins of the realised loop differ from the designed ones.

    Parameters
    ----------
    crossover : float or array_like
        Crossover frequency or frequencies [rad/s].
    wb, wh : float
        Band of the approximation [rad/s].
    warn : bool
        Issue a :class:`BandEdgeWarning` (otherwise only return the message).

    Returns
    -------
    str or None
        The warning message, or ``None`` if every crossover is safely inside the band.
    """
    lo, hi = check_band(wb, wh)
    wc = np.atleast_1d(np.asarray(crossover, dtype=float))
    bad = wc[~((wc >= 10.0 * lo) & (wc <= hi / 10.0))]
    if bad.size == 0:
        return None
    listed = ", ".join(f"{v:.4g}" for v in bad)
    message = (
        f"crossover at {listed} rad/s lies within a decade of (or outside) the approximation "
        f"band [{lo:.4g}, {hi:.4g}] rad/s; widen the band (wb, wh) or raise n"
    )
    if warn:
        warnings.warn(message, BandEdgeWarning, stacklevel=2)
    return message


def approximation_response(item: object, w: np.ndarray) -> np.ndarray:
    """Frequency response of an approximation given in any of the forms agvtrack produces.

    Parameters
    ----------
    item : ndarray, ZPK or DigitalFilter
        A complex response of the shape of ``w``, a continuous ``(zeros, poles, gain)``
        triple, or a :class:`DigitalFilter` (NaN at and above its Nyquist frequency).
    w : array_like
        Angular frequencies [rad/s] (> 0).

    Returns
    -------
    ndarray of complex, shape of ``w``
    """
    w = _frequencies(w)
    if isinstance(item, DigitalFilter):
        out = np.full(w.shape, np.nan, dtype=complex)
        ok = w < math.pi / item.dt
        out[ok] = item.frequency_response(w[ok])
        return out
    if isinstance(item, tuple) and len(item) == 3:
        return zpk_frequency_response(item, w)
    arr = np.asarray(item, dtype=complex)
    if arr.shape != w.shape:
        raise ValueError(f"approximation: expected a response of shape {w.shape}; got {arr.shape}")
    return arr
