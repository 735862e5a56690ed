"""Discretisation of continuous filters and their realisation as second-order sections.

:func:`discretize` maps a continuous zero–pole–gain filter to the z-domain and returns a
:class:`DigitalFilter` holding second-order sections (SOS), which stay well conditioned for
filters whose roots span many decades (an Oustaloup filter over [1e-3, 1e3] rad/s). A
:class:`SOSFilter` runs the sections sample by sample on a batch (transposed direct form II, the
same arithmetic as :func:`scipy.signal.sosfilt`).

Methods
-------
``"matched"`` (matched pole–zero): every root ``s_i`` maps to ``z_i = exp(s_i dt)``,
excess poles get zeros at ``z = -1``, and the gain is matched at ``match_frequency``. Roots above
the Nyquist frequency (``π/dt``, 314 rad/s at dt = 0.01 s) map to small, harmless ``z`` (a pole at
-1e3 rad/s goes to ``exp(-10) ≈ 4.5e-5``); the response below about a tenth of Nyquist follows the
continuous one closely.

``"tustin"`` (bilinear, the default, optionally pre-warped at ``prewarp`` rad/s): stable for
every stable continuous filter, but it compresses the whole axis ``[0, ∞)`` into ``[0, π/dt)``:
a root at 1e3 rad/s lands at ``z ≈ -0.67`` and the discrete response near Nyquist bends away
from the continuous one. Exact at DC and at the pre-warping frequency. For an Oustaloup filter of
s^0.5 at dt = 0.01 s it stays within 3° of ``(jω)^0.5`` up to 100 rad/s, where matched
pole-zero is 14° off, which is why it is the default (and the FOPID channel's).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.fractional._checks import integer_at_least, positive
from agvtrack.fractional._sections import bilinear_zpk, zpk2sos
from agvtrack.fractional.oustaloup import ZPK
from agvtrack.io import atomic_write_text, write_json

__all__ = ["DigitalFilter", "SOSFilter", "discretize"]

_METHODS = ("tustin", "matched")
_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _as_zpk(zpk: ZPK) -> ZPK:
    try:
        zeros, poles, gain = zpk
    except (TypeError, ValueError):
        raise ConfigError("zpk", zpk, "a (zeros, poles, gain) triple") from None
    zeros = np.atleast_1d(np.asarray(zeros, dtype=complex))
    poles = np.atleast_1d(np.asarray(poles, dtype=complex))
    gain = float(gain)
    if not (np.all(np.isfinite(zeros)) and np.all(np.isfinite(poles)) and math.isfinite(gain)):
        raise ConfigError("zpk", zpk, "finite zeros, poles and gain")
    if len(zeros) > len(poles):
        raise ConfigError("zpk", f"{len(zeros)} zeros, {len(poles)} poles", "a proper filter")
    return zeros, poles, gain


def _default_match_frequency(zeros: np.ndarray, poles: np.ndarray, dt: float) -> float:
    """DC if the filter has no root at the origin, else the geometric centre of its roots."""
    roots = np.abs(np.concatenate([zeros, poles]))
    if not np.any(roots == 0.0):
        return 0.0
    nonzero = roots[roots > 0]
    centre = float(np.exp(np.mean(np.log(nonzero)))) if nonzero.size else 1.0
    return min(centre, 0.1 * math.pi / dt)


def _eval_s(zeros: np.ndarray, poles: np.ndarray, gain: float, s: complex) -> complex:
    return gain * np.prod(s - zeros) / np.prod(s - poles)


def discretize(
    zpk: ZPK,
    dt: float,
    method: str = "tustin",
    prewarp: float | None = None,
    *,
    match_frequency: float | None = None,
) -> DigitalFilter:
    """Discretise a continuous filter for the sampling step ``dt``.

    Parameters
    ----------
    zpk : (zeros, poles, gain)
        Continuous filter (e.g. from :func:`agvtrack.fractional.oustaloup`); must be proper.
    dt : float
        Sampling step [s].
    method : {"tustin", "matched"}
        Bilinear (Tustin, default) or matched pole–zero transform (see the module notes).
    prewarp : float, optional
        Tustin only: frequency [rad/s] below Nyquist at which the discrete response equals the
        continuous one exactly.
    match_frequency : float, optional
        Matched only: frequency [rad/s] at which the gains are matched (default: DC when the
        filter has no root at the origin, else the geometric centre of the root magnitudes,
        capped at a tenth of Nyquist).

    Returns
    -------
    DigitalFilter

    Raises
    ------
    ConfigError
        For an unknown method, ``dt <= 0``, an improper filter, or a pre-warping frequency at or
        above Nyquist.
    """
    zeros, poles, gain = _as_zpk(zpk)
    dt = positive("dt", dt, "s")
    if method not in _METHODS:
        raise ConfigError("method", method, f"one of {list(_METHODS)}")
    nyquist = math.pi / dt
    if method == "tustin":
        if match_frequency is not None:
            raise ConfigError("match_frequency", match_frequency, "unset for method='tustin'")
        if prewarp is None:
            fs = 1.0 / dt
        else:
            wp = positive("prewarp", prewarp, "rad/s")
            if wp >= nyquist:
                raise ConfigError("prewarp", prewarp, f"a frequency below Nyquist {nyquist:.6g}")
            fs = wp / (2.0 * math.tan(wp * dt / 2.0))
        zd, pd, kd = bilinear_zpk(zeros, poles, gain, fs)
    else:
        if prewarp is not None:
            raise ConfigError("prewarp", prewarp, "unset for method='matched'")
        if match_frequency is None:
            w0 = _default_match_frequency(zeros, poles, dt)
        else:
            w0 = float(match_frequency)
            if not (math.isfinite(w0) and 0.0 <= w0 < nyquist):
                raise ConfigError(
                    "match_frequency", match_frequency, f"a frequency in [0, {nyquist:.6g}) rad/s"
                )
        zd = np.exp(zeros * dt)
        pd = np.exp(poles * dt)
        zd = np.concatenate([zd, -np.ones(len(pd) - len(zd))])
        h_c = _eval_s(zeros, poles, gain, 1j * w0)
        z0 = np.exp(1j * w0 * dt)
        h_d = np.prod(z0 - zd) / np.prod(z0 - pd)
        if h_d == 0 or h_c == 0 or not np.isfinite(h_c) or not np.isfinite(h_d):
            raise ConfigError("match_frequency", w0, "a frequency that is not a root of the filter")
        kd = float(abs(h_c) / abs(h_d)) * float(np.sign(gain))
    sos = zpk2sos(zd, pd, kd)  # scipy.signal.zpk2sos(..., pairing="nearest"), bit for bit
    return DigitalFilter(
        sos=sos,
        dt=dt,
        method=method,
        prewarp=prewarp,
        continuous=(zeros, poles, gain),
        zpk=(np.asarray(zd, complex), np.asarray(pd, complex), float(kd)),
    )


def _c_literal(value: float, ctype: str) -> str:
    text = repr(float(value)) if ctype == "double" else f"{float(np.float32(value))!r}f"
    if "e" not in text and "." not in text and "inf" not in text:
        text = text.replace("f", ".0f") if ctype == "float" else text + ".0"
    return text


@dataclass(frozen=True, eq=False)
class DigitalFilter:
    """A discrete filter as second-order sections with its provenance.

    Attributes
    ----------
    sos : ndarray, shape (n_sections, 6)
        Rows ``[b0, b1, b2, 1, a1, a2]`` (the :mod:`scipy.signal` convention).
    dt : float
        Sampling step [s].
    method : str
        ``"matched"`` or ``"tustin"``.
    prewarp : float or None
        Tustin pre-warping frequency [rad/s].
    continuous : (zeros, poles, gain)
        The continuous filter that was discretised.
    zpk : (zeros, poles, gain)
        The discrete zeros, poles and gain.
    """

    sos: np.ndarray
    dt: float
    method: str
    prewarp: float | None = None
    continuous: ZPK | None = field(default=None, repr=False)
    zpk: ZPK | None = field(default=None, repr=False)

    @property
    def n_sections(self) -> int:
        """Number of second-order sections."""
        return int(self.sos.shape[0])

    def frequency_response(self, w: np.ndarray) -> np.ndarray:
        """Complex response ``H(exp(jω dt))`` at angular frequencies ``w`` [rad/s] (< Nyquist)."""
        from scipy import signal  # imports all of scipy.signal: only for the analysis

        w = np.asarray(w, dtype=float)
        _, h = signal.sosfreqz(self.sos, worN=w.ravel() * self.dt)
        return h.reshape(w.shape)

    def is_stable(self) -> bool:
        """True if every pole lies strictly inside the unit circle."""
        poles = np.concatenate([np.roots(np.r_[1.0, row[4:]]) for row in self.sos])
        return bool(np.all(np.abs(poles) < 1.0))

    def filter(self, x: np.ndarray) -> np.ndarray:
        """Filter whole signals (time on the last axis) from rest (:func:`scipy.signal.sosfilt`)."""
        from scipy import signal

        return signal.sosfilt(self.sos, np.asarray(x, dtype=float), axis=-1)

    def stream(self, batch_size: int = 1, dtype: type = np.float64) -> SOSFilter:
        """A streaming realisation of this filter for ``batch_size`` signals."""
        return SOSFilter(self.sos, batch_size=batch_size, dtype=dtype)

    def to_dict(self) -> dict:
        """Plain coefficients and provenance (JSON-able)."""
        out: dict = {
            "dt": self.dt,
            "method": self.method,
            "prewarp": self.prewarp,
            "form": "sos, rows [b0, b1, b2, a0=1, a1, a2], transposed direct form II",
            "sos": np.asarray(self.sos, float).tolist(),
        }
        if self.continuous is not None:
            z, p, k = self.continuous
            out["continuous"] = {
                "zeros": [[float(c.real), float(c.imag)] for c in z],
                "poles": [[float(c.real), float(c.imag)] for c in p],
                "gain": float(k),
            }
        return out

    def to_json(self, path: str | os.PathLike[str]) -> Path:
        """Write the coefficients as versioned JSON (kind ``"digital_filter"``), atomically."""
        return write_json(path, self.to_dict(), kind="digital_filter")

    @classmethod
    def from_json(cls, path: str | os.PathLike[str]) -> DigitalFilter:
        """Read a filter written by :meth:`to_json`."""
        from agvtrack.io import read_json

        doc = read_json(path, kind="digital_filter")
        return cls(
            sos=np.asarray(doc["sos"], dtype=float),
            dt=float(doc["dt"]),
            method=str(doc["method"]),
            prewarp=doc.get("prewarp"),
        )

    def c_header(self, name: str, ctype: str = "double") -> str:
        """Return a C header declaring the sections as ``static const`` arrays.

        Parameters
        ----------
        name : str
            C identifier prefix (letters, digits, underscores; not starting with a digit).
        ctype : {"double", "float"}
            Element type of the arrays.
        """
        if not isinstance(name, str) or not _C_IDENTIFIER.fullmatch(name):
            raise ConfigError("name", name, "a C identifier ([A-Za-z_][A-Za-z0-9_]*)")
        if ctype not in ("double", "float"):
            raise ConfigError("ctype", ctype, "'double' or 'float'")
        upper = name.upper()
        n = self.n_sections
        rows_b = ",\n".join(
            "    {" + ", ".join(_c_literal(v, ctype) for v in row[:3]) + "}" for row in self.sos
        )
        rows_a = ",\n".join(
            "    {" + ", ".join(_c_literal(v, ctype) for v in row[4:]) + "}" for row in self.sos
        )
        return (
            f"/* {name}: digital filter, {n} second-order sections, dt = {self.dt!r} s,\n"
            f" * {self.method} discretisation. Section i (transposed direct form II):\n"
            " *   y = b[i][0] x + s[i][0];\n"
            " *   s[i][0] = b[i][1] x - a[i][0] y + s[i][1];\n"
            " *   s[i][1] = b[i][2] x - a[i][1] y;\n"
            " * the output of section i is the input of section i + 1. Leading a0 = 1. */\n"
            f"#ifndef {upper}_H\n#define {upper}_H\n\n"
            f"#define {upper}_N_SECTIONS {n}\n"
            f"#define {upper}_DT {_c_literal(self.dt, 'double')}\n\n"
            f"static const {ctype} {name}_b[{n}][3] = {{\n{rows_b}\n}};\n\n"
            f"static const {ctype} {name}_a[{n}][2] = {{\n{rows_a}\n}};\n\n"
            f"#endif /* {upper}_H */\n"
        )

    def to_c_header(self, path: str | os.PathLike[str], name: str, ctype: str = "double") -> Path:
        """Write :meth:`c_header` to ``path`` atomically."""
        return atomic_write_text(path, self.c_header(name, ctype))


def _cascade_state_space(
    sos: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State-space form ``(A, B, C, D)`` of a cascade of transposed-direct-form-II sections.

    The state is the two delay registers of every section, in order, so the realisation is the
    cascade itself (same states, same conditioning), only evaluated as one matrix product per
    sample instead of a Python loop over sections. Section ``i`` sees the input
    ``u_i = g_i·x + h_i u`` with ``g_1 = 0``, ``h_1 = 1`` and ``u_{i+1} = b0_i u_i + p_i``.

    Parameters
    ----------
    sos : ndarray, shape ([B,] n_sections, 6)
        Sections normalised to ``a0 = 1``.

    Returns
    -------
    A : ndarray, shape ([B,] 2n, 2n)
    B, C : ndarray, shape ([B,] 2n)
    D : ndarray, shape ([B,])
    """
    batch_shape = sos.shape[:-2]
    n = sos.shape[-2]
    a = np.zeros((*batch_shape, 2 * n, 2 * n), dtype=sos.dtype)
    b = np.zeros((*batch_shape, 2 * n), dtype=sos.dtype)
    g = np.zeros((*batch_shape, 2 * n), dtype=sos.dtype)
    h = np.ones(batch_shape, dtype=sos.dtype)
    for i in range(n):
        b0, b1, b2, _, a1, a2 = (sos[..., i, k] for k in range(6))
        p, q = 2 * i, 2 * i + 1
        c1 = (b1 - a1 * b0)[..., None]
        c2 = (b2 - a2 * b0)[..., None]
        a[..., p, :] = c1 * g
        a[..., p, p] -= a1
        a[..., p, q] += 1.0
        a[..., q, :] = c2 * g
        a[..., q, p] -= a2
        b[..., p] = c1[..., 0] * h
        b[..., q] = c2[..., 0] * h
        g = b0[..., None] * g
        g[..., p] += 1.0
        h = b0 * h
    return a, b, g, h


class SOSFilter:
    """Streaming second-order-section filter for a batch of signals.

    The realisation of :func:`scipy.signal.sosfilt` (transposed direct form II sections in
    cascade), one sample per :meth:`step`, state kept between calls; the cascade is evaluated as
    one state-space matrix product per sample (see :func:`_cascade_state_space`).

    Parameters
    ----------
    sos : array_like, shape (n_sections, 6) or (B, n_sections, 6)
        Sections ``[b0, b1, b2, a0, a1, a2]`` (normalised to ``a0 = 1``), shared by the batch or
        one set per batch member.
    batch_size : int
        Number of independent signals ``B``.
    dtype : numpy dtype
        ``float64`` (default) or ``float32`` for single-precision targets. In single precision
        poles within ~1e-5 of ``z = 1`` (an Oustaloup filter with ``wb = 1e-3`` rad/s at
        dt = 0.01 s) lose digits: the response below about ``10 wb`` degrades.
    """

    def __init__(self, sos: np.ndarray, batch_size: int = 1, dtype: type = np.float64) -> None:
        sos = np.asarray(sos, dtype=float)
        if sos.ndim == 1:
            sos = sos[None, :]
        if sos.ndim not in (2, 3) or sos.shape[-1] != 6 or sos.shape[-2] < 1:
            raise ValueError(
                f"sos: expected shape (n_sections, 6) or (B, n_sections, 6); got {sos.shape}"
            )
        if not np.all(np.isfinite(sos)) or np.any(sos[..., 3] == 0):
            raise ValueError("sos: contains non-finite coefficients or a zero a0")
        sos = sos / sos[..., 3:4]
        self.dtype = np.dtype(dtype)
        self.sos = sos.astype(self.dtype)
        # Per-section coefficients: scalars, or (B,) arrays for per-member filters.
        self._n_sections = self.sos.shape[-2]
        self._a_matrix, self._b_vector, self._c_vector, self._d = _cascade_state_space(self.sos)
        self.reset(batch_size)

    @property
    def n_sections(self) -> int:
        """Number of sections."""
        return self._n_sections

    def reset(self, batch_size: int | None = None) -> None:
        """Set the state to rest (``batch_size`` changes ``B``)."""
        if batch_size is not None:
            self.batch_size = integer_at_least("batch_size", batch_size, 1)
        if self.sos.ndim == 3 and self.sos.shape[0] != self.batch_size:
            raise ValueError(
                f"sos: per-member sections for {self.sos.shape[0]} signals; batch_size is "
                f"{self.batch_size}"
            )
        self.state = np.zeros((self.batch_size, 2 * self.n_sections), dtype=self.dtype)

    def step(self, x: np.ndarray) -> np.ndarray:
        """Filter one sample per signal: ``x`` of shape (B,) in, the outputs (B,) out."""
        y = np.asarray(x, dtype=self.dtype)
        if y.shape != (self.batch_size,):
            raise ValueError(f"x: expected shape ({self.batch_size},); got {y.shape}")
        x = self.state
        if self._a_matrix.ndim == 2:
            out = x @ self._c_vector + self._d * y
            self.state = x @ self._a_matrix.T + y[:, None] * self._b_vector
        else:
            out = np.einsum("bi,bi->b", x, self._c_vector) + self._d * y
            self.state = np.einsum("bij,bj->bi", self._a_matrix, x) + y[:, None] * self._b_vector
        return out
