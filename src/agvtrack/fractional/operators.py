"""Time-domain fractional operators: Grünwald–Letnikov (orders 1–3), Caputo L1, streaming GL.

All operators take the lower terminal at the first sample (``t_0 = 0``) and treat the signal as
zero before it. Batch evaluation works on the **last** axis and broadcasts over any leading batch
axes; it is a *linear* convolution, evaluated directly for short signals and by a zero-padded FFT
(:func:`scipy.signal.fftconvolve`) for long ones, so every output sample is correct, not only the
last one.

A negative order ``alpha`` gives the fractional integral ``I^{-alpha}``; ``alpha = 0`` is the
identity and ``alpha = 1`` the backward difference.

References
----------
- I. Podlubny, *Fractional Differential Equations*, Academic Press, 1999, ch. 7.
- C. Lubich, "Discretized fractional calculus", SIAM J. Math. Anal. 17 (1986) 704–719.
- J. C. P. Miller's recurrence for powers of a power series: D. E. Knuth, *The Art of Computer
  Programming* vol. 2, 4.7.
- Y. Lin, C. Xu, "Finite difference/spectral approximations for the time-fractional diffusion
  equation", J. Comput. Phys. 225 (2007) 1533–1552 (the L1 scheme).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.fractional._checks import (
    finite_real,
    gl_order,
    integer_at_least,
    positive,
    representable_scale,
    samples_array,
)

__all__ = [
    "LUBICH_GENERATORS",
    "GLStream",
    "caputo_l1",
    "gl_derivative",
    "gl_weights",
    "lubich_weights",
    "power_series_power",
]

#: Generating polynomials ``g(z) = Σ_k g_k z^k`` of the backward-difference formulas of order
#: 1, 2 and 3; the Lubich weights of order p are the power-series coefficients of ``g(z)^α``.
LUBICH_GENERATORS: dict[int, tuple[float, ...]] = {
    1: (1.0, -1.0),
    2: (1.5, -2.0, 0.5),
    3: (11.0 / 6.0, -3.0, 1.5, -1.0 / 3.0),
}

# Below this many samples the convolution is a dense Toeplitz product; above, an FFT.
_DIRECT_MAX = 512
_METHODS = ("auto", "direct", "fft")


def gl_weights(alpha: float, n: int) -> np.ndarray:
    """First-order Grünwald–Letnikov weights ``w_j = (-1)^j binom(alpha, j)``.

    Computed by the recursion ``w_0 = 1``, ``w_j = (1 - (alpha + 1)/j) w_{j-1}``, which holds for
    any real ``alpha`` (negative: fractional integral).

    Parameters
    ----------
    alpha : float
        Order of the operator (any finite real).
    n : int
        Number of weights (``n >= 1``).

    Returns
    -------
    ndarray, shape (n,)
        ``w_0 … w_{n-1}``.

    Raises
    ------
    ConfigError
        If ``alpha`` is not finite or ``n < 1``.

    Examples
    --------
    >>> gl_weights(0.5, 4)
    array([ 1.    , -0.5   , -0.125 , -0.0625])
    """
    a = finite_real("alpha", alpha)
    n = integer_at_least("n", n, 1)
    w = np.empty(n)
    w[0] = 1.0
    if n > 1:
        j = np.arange(1, n, dtype=float)
        w[1:] = np.cumprod(1.0 - (a + 1.0) / j)
    return w


def power_series_power(coefficients: Sequence[float], alpha: float, n: int) -> np.ndarray:
    """First ``n`` coefficients of ``a(z)^alpha`` for a polynomial ``a(z) = Σ_k a_k z^k``.

    J. C. P. Miller's recurrence: with ``b(z) = a(z)^alpha``,
    ``b_0 = a_0^alpha`` and
    ``b_m = 1/(m a_0) Σ_{k=1}^{min(m, p)} ((alpha + 1) k - m) a_k b_{m-k}``,
    which follows from ``a(z) b'(z) = alpha a'(z) b(z)``. It costs ``O(p)`` per coefficient.

    Parameters
    ----------
    coefficients : sequence of float
        ``a_0, a_1, …, a_p`` with ``a_0 > 0``.
    alpha : float
        Real exponent.
    n : int
        Number of coefficients wanted (``n >= 1``).

    Returns
    -------
    ndarray, shape (n,)
    """
    a = [float(c) for c in coefficients]
    if not a or not all(math.isfinite(c) for c in a) or a[0] <= 0:
        raise ConfigError("coefficients", coefficients, "finite numbers with a_0 > 0")
    alpha = finite_real("alpha", alpha)
    n = integer_at_least("n", n, 1)
    p = len(a) - 1
    a0 = a[0]
    b = [0.0] * n
    b[0] = a0**alpha
    ap1 = alpha + 1.0
    # Pure-Python loop: the recurrence is sequential (each term needs the previous p terms).
    for m in range(1, n):
        acc = 0.0
        for k in range(1, min(m, p) + 1):
            acc += (ap1 * k - m) * a[k] * b[m - k]
        b[m] = acc / (m * a0)
    return np.asarray(b)


def lubich_weights(alpha: float, n: int, order: int = 1) -> np.ndarray:
    """Convolution weights of the GL scheme of accuracy ``order`` (1, 2 or 3).

    Order 1 is the classical Grünwald–Letnikov scheme (:func:`gl_weights`); orders 2 and 3 are
    Lubich's fractional backward-difference formulas, the power-series coefficients of
    ``g(z)^alpha`` with ``g = [3/2, -2, 1/2]`` or ``[11/6, -3, 3/2, -1/3]`` (Miller recurrence,
    :func:`power_series_power`).

    Parameters
    ----------
    alpha : float
        Order of the operator (any finite real).
    n : int
        Number of weights.
    order : {1, 2, 3}
        Accuracy order of the scheme.

    Returns
    -------
    ndarray, shape (n,)
    """
    order = gl_order(order)
    if order == 1:
        return gl_weights(alpha, n)
    return power_series_power(LUBICH_GENERATORS[order], alpha, n)


def _check_method(method: str) -> str:
    if method not in _METHODS:
        raise ConfigError("method", method, f"one of {list(_METHODS)}")
    return method


def _causal_convolve(x: np.ndarray, w: np.ndarray, method: str) -> np.ndarray:
    """``y[..., m] = Σ_{j=0}^{m} w[j] x[..., m-j]`` for every ``m`` (a linear convolution)."""
    n = x.shape[-1]
    if method == "auto":
        method = "direct" if n <= _DIRECT_MAX else "fft"
    if method == "fft":
        from scipy.signal import fftconvolve  # scipy.signal is slow to import: only when used

        return fftconvolve(x, np.broadcast_to(w, (1,) * (x.ndim - 1) + (n,)), axes=-1)[..., :n]
    if n <= 4 * _DIRECT_MAX:
        # Lower-triangular Toeplitz matrix T[m, i] = w[m - i] (i <= m).
        idx = np.arange(n)
        lag = idx[:, None] - idx[None, :]
        toeplitz = np.where(lag >= 0, w[np.clip(lag, 0, None)], 0.0)
        return x @ toeplitz.T
    # Long direct sums: accumulate lag by lag (a loop over lags, vectorised over the batch).
    y = w[0] * x
    for j in range(1, n):
        if w[j] != 0.0:
            y[..., j:] += w[j] * x[..., : n - j]
    return y


def gl_derivative(
    samples: np.ndarray,
    alpha: float,
    dt: float,
    order: int = 1,
    *,
    method: str = "auto",
) -> np.ndarray:
    """Grünwald–Letnikov fractional derivative (``alpha > 0``) or integral (``alpha < 0``).

    ``D^alpha f(t_m) ≈ dt^(-alpha) Σ_{j=0}^{m} w_j f(t_{m-j})`` at every sample ``t_m = m dt``,
    with lower terminal ``t_0 = 0``. For ``alpha > 0`` this approximates the Riemann–Liouville
    derivative (which equals the Caputo derivative when ``f(0) = 0``).

    Accuracy: order 1 is ``O(dt)`` for smooth ``f``, ``O(dt^(1-alpha))`` near ``t = 0`` when
    ``f(0) != 0``. Orders 2 and 3 (Lubich) reach ``O(dt^2)``, ``O(dt^3)`` only for functions that
    vanish at 0 together with their first derivatives (otherwise add starting weights, which this
    function does not do).

    Parameters
    ----------
    samples : array_like, shape (..., N)
        ``f(t_0), …, f(t_{N-1})`` on a uniform grid; leading axes are batch axes.
    alpha : float
        Order (any finite real).
    dt : float
        Sampling step [s] (> 0).
    order : {1, 2, 3}
        Accuracy order of the weights (see :func:`lubich_weights`).
    method : {"auto", "direct", "fft"}
        ``"direct"`` sums the convolution exactly; ``"fft"`` uses a zero-padded FFT (linear
        convolution, no wrap-around); ``"auto"`` picks direct for ``N <= 512``.

    Returns
    -------
    ndarray, shape (..., N)
        The operator at every sample [units of f per s^alpha].

    Raises
    ------
    ConfigError
        For a non-finite ``alpha``, ``dt <= 0``, an order other than 1, 2, 3 or an unknown method,
        and for an ``alpha`` so large that ``dt^-alpha`` or the sum overflows a float.
    ValueError
        If ``samples`` is empty or contains NaN/inf.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 1001)
    >>> round(float(gl_derivative(t, 0.5, 1e-3)[-1]), 4)   # exact 2/sqrt(pi) = 1.1284
    1.1282
    """
    x = samples_array(samples)
    a = finite_real("alpha", alpha)
    h = positive("dt", dt, "s")
    scale = representable_scale(a, h)
    w = lubich_weights(a, x.shape[-1], order)
    with np.errstate(over="ignore", invalid="ignore"):
        out = _causal_convolve(x, w, _check_method(method)) * scale
    if not np.all(np.isfinite(out)):
        raise ConfigError(
            "alpha",
            alpha,
            f"an order whose Grünwald–Letnikov sum stays finite on {x.shape[-1]} samples of "
            f"dt = {h:g} s (the weights or the scale overflow)",
        )
    return out


def caputo_l1(samples: np.ndarray, alpha: float, dt: float, *, method: str = "auto") -> np.ndarray:
    """Caputo derivative of order ``0 < alpha < 1`` by the L1 scheme (accuracy ``2 - alpha``).

    ``D^alpha f(t_m) ≈ dt^(-alpha)/Γ(2-alpha) Σ_{j=0}^{m-1} b_j (f_{m-j} - f_{m-j-1})`` with
    ``b_j = (j+1)^(1-alpha) - j^(1-alpha)``; the scheme is exact for linear ``f``. The value at
    ``t_0`` is 0.

    Parameters
    ----------
    samples : array_like, shape (..., N)
        ``f(t_0), …, f(t_{N-1})`` on a uniform grid (lower terminal ``t_0 = 0``).
    alpha : float
        Order, ``0 < alpha < 1``.
    dt : float
        Sampling step [s].
    method : {"auto", "direct", "fft"}
        As in :func:`gl_derivative`.

    Returns
    -------
    ndarray, shape (..., N)
    """
    x = samples_array(samples)
    a = finite_real("alpha", alpha)
    if not 0.0 < a < 1.0:
        raise ConfigError("alpha", alpha, "an order 0 < alpha < 1 for the L1 scheme")
    h = positive("dt", dt, "s")
    n = x.shape[-1]
    d = np.zeros_like(x)
    d[..., 1:] = np.diff(x, axis=-1)
    j = np.arange(n, dtype=float)
    b = (j + 1.0) ** (1.0 - a) - j ** (1.0 - a)
    return _causal_convolve(d, b, _check_method(method)) * (h ** (-a) / math.gamma(2.0 - a))


class GLStream:
    """Streaming Grünwald–Letnikov operator for a batch of signals, one sample per step.

    With full memory (the default) the output equals :func:`gl_derivative` on the whole history
    at every step (cost ``O(m)`` per step at step ``m``; the history buffer grows by doubling).
    With a finite memory of ``L`` samples only the last ``L`` samples are weighted (the
    *short-memory principle*, cost ``O(L)`` per step, ring buffer), with an error bounded by
    ``M (L dt)^(-alpha) / |Γ(1-alpha)|`` for ``|f| <= M``. Short memory is unsuitable for a
    fractional *integral* (``alpha < 0``): ``I^λ`` of a constant then levels off.

    Parameters
    ----------
    alpha : float or array_like (B,)
        Order (any finite real), or one order per batch member.
    dt : float
        Sampling step [s].
    memory : int, optional
        Memory length in samples (``>= 1``); ``None`` for full memory.
    memory_time : float, optional
        Memory length in seconds (alternative to ``memory``; rounded to whole samples).
    batch_size : int
        Number of independent signals ``B``.
    order : {1, 2, 3}
        Accuracy order of the weights (:func:`lubich_weights`).
    dtype : numpy dtype
        Arithmetic precision (``float64`` or ``float32``).
    """

    def __init__(
        self,
        alpha: float | np.ndarray,
        dt: float,
        memory: int | None = None,
        *,
        memory_time: float | None = None,
        batch_size: int = 1,
        order: int = 1,
        dtype: type = np.float64,
    ) -> None:
        arr = np.asarray(alpha, dtype=float)
        if arr.ndim == 0:
            self.alpha: float | np.ndarray = finite_real("alpha", alpha)
        elif arr.ndim == 1 and arr.size >= 1 and np.all(np.isfinite(arr)):
            self.alpha = arr.copy()
        else:
            raise ConfigError("alpha", alpha, "a finite real or a 1-D array (B,) of finite reals")
        self.dt = positive("dt", dt, "s")
        self.order = gl_order(order)
        if memory is not None and memory_time is not None:
            raise ConfigError("memory_time", memory_time, "unset when memory is given")
        if memory_time is not None:
            seconds = positive("memory_time", memory_time, "s")
            memory = max(1, int(round(seconds / self.dt)))
        self.memory = None if memory is None else integer_at_least("memory", memory, 1)
        self.dtype = np.dtype(dtype)
        if self.memory is not None:
            self._w_rev = self._reversed_weights(self.memory)
        self.reset(batch_size)

    def weights(self, n: int | None = None) -> np.ndarray:
        """The scaled weights of the ``n`` newest samples (default: the memory), newest-sample
        weight first, shape (n,) or (B, n) for per-member orders [s^(-alpha)]."""
        if n is None:
            if self.memory is None:
                raise ConfigError("n", n, "a number of samples (the memory is full)")
            n = self.memory
        return self._reversed_weights(n)[..., ::-1]

    def _reversed_weights(self, n: int) -> np.ndarray:
        """Scaled weights, newest-sample weight last: shape (n,) or (B, n) for per-member orders."""
        if np.ndim(self.alpha) == 0:
            w = lubich_weights(self.alpha, n, self.order) * self.dt ** (-self.alpha)
        else:
            values, inverse = np.unique(self.alpha, return_inverse=True)
            rows = np.stack([lubich_weights(a, n, self.order) * self.dt ** (-a) for a in values])
            w = rows[inverse]
        return np.ascontiguousarray(w[..., ::-1], dtype=self.dtype)

    def reset(self, batch_size: int | None = None) -> None:
        """Forget the history (``batch_size`` changes the batch size ``B``)."""
        if batch_size is not None:
            self.batch_size = integer_at_least("batch_size", batch_size, 1)
        if np.ndim(self.alpha) == 1 and self.alpha.shape != (self.batch_size,):
            raise ConfigError(
                "alpha",
                f"array of shape {self.alpha.shape}",
                f"a number or shape ({self.batch_size},)",
            )
        self.n_steps = 0
        if self.memory is not None:
            # Every sample is written twice, at p and p + L, so the last L samples are always the
            # contiguous slice [p + 1, p + L + 1) in time order.
            self._buffer = np.zeros((self.batch_size, 2 * self.memory), dtype=self.dtype)
        else:
            self._capacity = 0
            self._grow(256)

    def _grow(self, capacity: int) -> None:
        history = np.zeros((self.batch_size, capacity), dtype=self.dtype)
        if self._capacity:
            history[:, : self._capacity] = self._history
        self._history = history
        self._w_rev = self._reversed_weights(capacity)
        self._capacity = capacity

    def _dot(self, window: np.ndarray, w_rev: np.ndarray) -> np.ndarray:
        if w_rev.ndim == 1:
            return window @ w_rev
        return np.einsum("bi,bi->b", window, w_rev)

    def step(self, x: np.ndarray) -> np.ndarray:
        """Feed one sample per signal and return the operator at that sample.

        Parameters
        ----------
        x : array_like, shape (B,)
            The newest sample of each signal.

        Returns
        -------
        ndarray, shape (B,)
        """
        x = np.asarray(x, dtype=self.dtype)
        if x.shape != (self.batch_size,):
            raise ValueError(f"x: expected shape ({self.batch_size},); got {x.shape}")
        m = self.n_steps
        if self.memory is not None:
            size = self.memory
            p = m % size
            self._buffer[:, p] = x
            self._buffer[:, p + size] = x
            y = self._dot(self._buffer[:, p + 1 : p + size + 1], self._w_rev)
        else:
            if m >= self._capacity:
                self._grow(2 * self._capacity)
            self._history[:, m] = x
            y = self._dot(self._history[:, : m + 1], self._w_rev[..., self._capacity - 1 - m :])
        self.n_steps = m + 1
        return y
