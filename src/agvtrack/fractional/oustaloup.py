"""Oustaloup and refined-Oustaloup rational approximations of ``s^alpha``.

A filter is returned as a continuous zero–pole–gain triple ``(zeros, poles, gain)`` in the
convention of :mod:`scipy.signal` (``H(s) = gain · Π(s - z_i) / Π(s - p_i)``).

The integer part of the order is exact: ``s^alpha = s^⌊alpha⌋ · s^(alpha - ⌊alpha⌋)``, with
``s^⌊alpha⌋`` as ``⌊alpha⌋`` zeros at the origin (or ``-⌊alpha⌋`` poles there) and the fractional
part ``0 < r < 1`` by the filter of ``2n + 1`` zero/pole pairs,

    s^r ≈ wh^r Π_{k=-n}^{n} (s + w'_k)/(s + w_k),
    w'_k = wb (wh/wb)^((k + n + (1 - r)/2)/(2n + 1)),
    w_k  = wb (wh/wb)^((k + n + (1 + r)/2)/(2n + 1)).

The refined filter (Xue, Zhao & Chen 2006, as in FOMCON's ``new_fod``) uses the gain
``(d wh/b)^r`` and multiplies by ``(d s² + b wh s)/(d (1 - r) s² + b wh s + d r)``, with
``b = 10``, ``d = 9``. It improves the phase near the band edges (in-band phase error 0.18°
instead of 2.75° for r = 0.5) but carries a constant in-band magnitude offset of
``20 r log10(d/b)`` dB (−0.46 dB for r = 0.5) and has an exact zero at ``s = 0``.

References
----------
- A. Oustaloup, F. Levron, B. Mathieu, F. M. Nanot, "Frequency-band complex noninteger
  differentiator: characterization and synthesis", IEEE Trans. Circuits Syst. I 47 (2000) 25–39.
- D. Xue, C. Zhao, Y. Q. Chen, "A modified approximation method of fractional order system",
  Proc. IEEE ICMA 2006, 1043–1048.
"""

from __future__ import annotations

import math

import numpy as np

from agvtrack.fractional._checks import band, finite_real, integer_at_least

__all__ = ["ZPK", "oustaloup", "split_order"]

#: A continuous or discrete zero–pole–gain triple ``(zeros, poles, gain)``.
ZPK = tuple[np.ndarray, np.ndarray, float]

_REFINED_B = 10.0
_REFINED_D = 9.0


def split_order(alpha: float) -> tuple[int, float]:
    """Split ``alpha`` into ``(⌊alpha⌋, alpha - ⌊alpha⌋)`` with the fractional part in [0, 1)."""
    a = finite_real("alpha", alpha)
    k = math.floor(a)
    return k, a - k


def _fractional_zpk(r: float, wb: float, wh: float, n: int, refined: bool) -> ZPK:
    """The filter of ``s^r`` for ``0 < r < 1``."""
    k = np.arange(-n, n + 1, dtype=float)
    ratio = wh / wb
    w_zero = wb * ratio ** ((k + n + 0.5 * (1.0 - r)) / (2 * n + 1))
    w_pole = wb * ratio ** ((k + n + 0.5 * (1.0 + r)) / (2 * n + 1))
    zeros = -w_zero.astype(complex)
    poles = -w_pole.astype(complex)
    if not refined:
        return zeros, poles, wh**r
    b, d = _REFINED_B, _REFINED_D
    # (d s^2 + b wh s) / (d (1 - r) s^2 + b wh s + d r)
    extra_zeros = np.array([0.0, -b * wh / d], dtype=complex)
    extra_poles = np.roots([d * (1.0 - r), b * wh, d * r]).astype(complex)
    gain = (d * wh / b) ** r * d / (d * (1.0 - r))
    return np.concatenate([zeros, extra_zeros]), np.concatenate([poles, extra_poles]), gain


def oustaloup(
    alpha: float,
    wb: float = 1e-3,
    wh: float = 1e3,
    n: int = 5,
    refined: bool = False,
) -> ZPK:
    """Continuous rational approximation of ``s^alpha`` for any real ``alpha``.

    Parameters
    ----------
    alpha : float
        Order (any finite real; negative for a fractional integral).
    wb, wh : float
        Lower and upper edges of the approximation band [rad/s], ``0 < wb < wh``.
    n : int
        The filter has ``2n + 1`` zero/pole pairs (``n >= 1``); FOMCON's default is 5.
    refined : bool
        Use the refined (Xue–Zhao–Chen) filter with ``b = 10``, ``d = 9`` (two more zeros and
        poles).

    Returns
    -------
    zeros, poles : ndarray of complex
        Roots of numerator and denominator [rad/s].
    gain : float
        ``H(s) = gain Π(s - zeros) / Π(s - poles)``.

    Raises
    ------
    ConfigError
        For a non-finite ``alpha``, a band with ``wb >= wh`` or non-positive edges, or ``n < 1``.

    Notes
    -----
    With the defaults and ``alpha = 0.5`` the error against ``(jω)^0.5`` is at most 0.024 dB and
    2.75° over [1e-2, 1e2] rad/s, growing to 1.4 dB and 22.5° at the band edges. Below ``wb`` the
    plain filter is flat (gain ``wb^r``), above ``wh`` flat (gain ``wh^r``).

    Examples
    --------
    >>> z, p, k = oustaloup(0.5)
    >>> len(z), len(p), round(k, 6)
    (11, 11, 31.622777)
    """
    integer, r = split_order(alpha)
    lo, hi = band(wb, wh)
    n = integer_at_least("n", n, 1)
    if r > 0.0:
        zeros, poles, gain = _fractional_zpk(r, lo, hi, n, bool(refined))
    else:
        zeros, poles, gain = np.zeros(0, complex), np.zeros(0, complex), 1.0
    if integer > 0:
        zeros = np.concatenate([zeros, np.zeros(integer, complex)])
    elif integer < 0:
        poles = np.concatenate([poles, np.zeros(-integer, complex)])
    return zeros, poles, float(gain)
