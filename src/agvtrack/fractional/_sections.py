"""Tustin's map of zeros, poles and gain, and their pairing into second-order sections.

The arithmetic of :func:`scipy.signal.bilinear_zpk` and of :func:`scipy.signal.zpk2sos` with
``pairing="nearest"`` for a digital filter (SciPy 1.17), operation for operation, so that the
sections are SciPy's bit for bit (``tests/fractional/test_sections.py`` compares them over
drawn filters). They are written out here because importing any part of :mod:`scipy.signal`
imports all of it, with :mod:`scipy.stats`, :mod:`scipy.integrate` and :mod:`scipy.ndimage`
(about 25 MiB resident): every process that runs a FOPID would carry them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["bilinear_zpk", "zpk2sos"]

def bilinear_zpk(
    zeros: np.ndarray, poles: np.ndarray, gain: float, fs: float
) -> tuple[np.ndarray, np.ndarray, np.floating]:
    """Map a continuous filter to the z-domain by Tustin's substitution ``s = 2 fs (z−1)/(z+1)``.

    Each root ``r`` goes to ``(2 fs + r)/(2 fs − r)``, the zeros at infinity (one per excess
    pole) to ``z = −1``, and the gain is multiplied by ``Π(2 fs − z_i)/Π(2 fs − p_i)`` (its real
    part).

    Parameters
    ----------
    zeros, poles : ndarray, shape (m,), (n,)
        Continuous zeros and poles [rad/s], ``m <= n``.
    gain : float
        Continuous gain.
    fs : float
        Sampling rate [Hz] (``1/dt``, or the pre-warped rate).

    Returns
    -------
    zeros, poles : ndarray, shape (n,)
        Discrete zeros and poles.
    gain : float
        Discrete gain.
    """
    zeros = np.atleast_1d(np.asarray(zeros))
    poles = np.atleast_1d(np.asarray(poles))
    degree = poles.shape[0] - zeros.shape[0]
    if degree < 0:
        raise ValueError("Improper transfer function: more zeros than poles")
    fs2 = 2.0 * float(fs)
    discrete_zeros = (fs2 + zeros) / (fs2 - zeros)
    discrete_poles = (fs2 + poles) / (fs2 - poles)
    discrete_zeros = np.concatenate((discrete_zeros, -np.ones(degree)))
    discrete_gain = gain * np.real(np.prod(fs2 - zeros) / np.prod(fs2 - poles))
    return discrete_zeros, discrete_poles, discrete_gain


def _split_conjugates(roots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The complex roots (one of each conjugate pair, positive imaginary part, the pair
    averaged) and the real ones, each sorted (SciPy's ``_cplxreal``)."""
    roots = np.atleast_1d(roots)
    if roots.size == 0:
        return roots, roots
    # the relative tolerance for realness and conjugate pairs
    tolerance = 100 * np.finfo((1.0 * roots).dtype).eps
    roots = roots[np.lexsort((abs(roots.imag), roots.real))]
    real_indices = abs(roots.imag) <= tolerance * abs(roots)
    real = roots[real_indices].real
    if len(real) == len(roots):
        return np.array([]), real
    roots = roots[~real_indices]
    upper = roots[roots.imag > 0]
    lower = roots[roots.imag < 0]
    if len(upper) != len(lower):
        raise ValueError("Array contains complex value with no matching conjugate.")
    same_real = np.diff(upper.real) <= tolerance * abs(upper[:-1])
    diffs = np.diff(np.concatenate(([0], same_real, [0])))
    run_starts = np.nonzero(diffs > 0)[0]
    run_stops = np.nonzero(diffs < 0)[0]
    for start, stop in zip(run_starts, run_stops + 1, strict=True):
        for chunk in (upper[start:stop], lower[start:stop]):
            chunk[...] = chunk[np.lexsort([abs(chunk.imag)])]
    if any(abs(upper - lower.conj()) > tolerance * abs(lower)):
        raise ValueError("Array contains complex value with no matching conjugate.")
    return (upper + lower.conj()) / 2, real


def _polynomial(roots: list) -> np.ndarray:
    """Coefficients of ``Π(x − r)``, highest power first, real when the roots come in
    conjugate pairs (SciPy's ``_polyutils.poly``)."""
    roots_array = np.atleast_1d(np.asarray(roots))
    if roots_array.shape[0] == 0:
        return np.asarray(1.0, dtype=np.real(roots_array).dtype)
    coefficients = np.ones((1,), dtype=roots_array.dtype)
    one = np.ones_like(roots_array[0])
    for root in roots_array:
        coefficients = np.convolve(coefficients, np.stack((one, -root)), mode="full")
    if np.iscomplexobj(coefficients):
        as_complex = np.asarray(roots_array, dtype=np.complex128)
        if np.all(np.sort(np.imag(as_complex)) == np.sort(np.imag(np.conj(as_complex)))):
            coefficients = np.asarray(np.real(coefficients), copy=True)
    return coefficients


def _section(zeros: list, poles: list) -> np.ndarray:
    """One section ``[b0, b1, b2, 1, a1, a2]`` of up to two zeros and poles, unit gain."""
    section = np.zeros(6)
    zeros_array = np.atleast_1d(np.asarray(zeros))
    poles_array = np.atleast_1d(np.asarray(poles))
    unit = np.atleast_1d(
        np.asarray(1, dtype=np.result_type(np.real(zeros_array), np.real(poles_array), 1))
    )
    numerator = np.multiply(unit, _polynomial(zeros_array))
    denominator = np.atleast_1d(np.asarray(_polynomial(poles_array)))
    section[3 - len(numerator) : 3] = numerator
    section[6 - len(denominator) : 6] = denominator
    return section


def _nearest(roots: np.ndarray, target: complex, which: str) -> np.intp:
    """Index of the root nearest ``target`` among all (``"any"``), the real or the complex."""
    order = np.argsort(np.abs(roots - target))
    if which == "any":
        return order[0]
    mask = np.isreal(roots[order])
    if which == "complex":
        mask = ~mask
    return order[np.nonzero(mask)[0][0]]


def _worst(poles: np.ndarray) -> np.intp:
    """Index of the pole closest to the unit circle."""
    return np.argmin(np.abs(1 - np.abs(poles)))


def zpk2sos(zeros: np.ndarray, poles: np.ndarray, gain: float) -> np.ndarray:
    """Second-order sections of a discrete filter, roots paired as SciPy's ``"nearest"``.

    The poles closest to the unit circle go into the last sections, each with the zeros
    nearest to it; the gain goes into the first section.

    Parameters
    ----------
    zeros, poles : ndarray
        Discrete zeros and poles (complex ones in conjugate pairs).
    gain : float
        Discrete gain.

    Returns
    -------
    ndarray, shape (n_sections, 6)
        Rows ``[b0, b1, b2, 1, a1, a2]``.
    """
    zeros = np.asarray(zeros)
    poles = np.asarray(poles)
    gain_array = np.asarray(gain)
    if len(zeros) == len(poles) == 0:
        return np.asarray([[gain_array, 0.0, 0.0, 1.0, 0.0, 0.0]])
    poles = np.concatenate((poles, np.zeros(max(len(zeros) - len(poles), 0))))
    zeros = np.concatenate((zeros, np.zeros(max(len(poles) - len(zeros), 0))))
    n_sections = (max(len(poles), len(zeros)) + 1) // 2
    if len(poles) % 2 == 1:
        poles = np.concatenate((poles, [0.0]))
        zeros = np.concatenate((zeros, [0.0]))
    zeros = np.concatenate(_split_conjugates(zeros))
    poles = np.concatenate(_split_conjugates(poles))
    if not np.isreal(gain_array):
        raise ValueError("k must be real")
    gain_array = gain_array.real

    sos = np.zeros((n_sections, 6))
    for si in range(n_sections - 1, -1, -1):
        p1_idx = _worst(poles)
        p1 = poles[p1_idx]
        poles = np.delete(poles, p1_idx)
        if np.isreal(p1) and np.isreal(poles).sum() == 0:
            # the last real pole
            z1_idx = _nearest(zeros, p1, "real")
            z1 = zeros[z1_idx]
            zeros = np.delete(zeros, z1_idx)
            sos[si] = _section([z1, 0], [p1, 0])
        elif (
            len(poles) + 1 == len(zeros)
            and not np.isreal(p1)
            and np.isreal(poles).sum() == 1
            and np.isreal(zeros).sum() == 1
        ):
            # one real pole and one real zero left: this complex pole takes a complex zero
            z1_idx = _nearest(zeros, p1, "complex")
            z1 = zeros[z1_idx]
            zeros = np.delete(zeros, z1_idx)
            sos[si] = _section([z1, z1.conj()], [p1, p1.conj()])
        else:
            if np.isreal(p1):
                real_idx = np.flatnonzero(np.isreal(poles))
                p2_idx = real_idx[_worst(poles[real_idx])]
                p2 = poles[p2_idx]
                poles = np.delete(poles, p2_idx)
            else:
                p2 = p1.conj()
            if len(zeros) > 0:
                z1_idx = _nearest(zeros, p1, "any")
                z1 = zeros[z1_idx]
                zeros = np.delete(zeros, z1_idx)
                if not np.isreal(z1):
                    sos[si] = _section([z1, z1.conj()], [p1, p2])
                elif len(zeros) > 0:
                    z2_idx = _nearest(zeros, p1, "real")
                    z2 = zeros[z2_idx]
                    zeros = np.delete(zeros, z2_idx)
                    sos[si] = _section([z1, z2], [p1, p2])
                else:
                    sos[si] = _section([z1], [p1, p2])
            else:
                sos[si] = _section([], [p1, p2])
    sos[0][:3] *= gain_array
    return sos
