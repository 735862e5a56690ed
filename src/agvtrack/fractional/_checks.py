"""Checks of the fractional-calculus modules, on top of :mod:`agvtrack._validate`."""

from __future__ import annotations

import math
import numbers

import numpy as np

from agvtrack import _validate
from agvtrack.errors import ConfigError

__all__ = [
    "band",
    "finite_real",
    "gl_order",
    "integer_at_least",
    "nonnegative",
    "positive",
    "representable_scale",
    "samples_array",
]

finite_real = _validate.finite
positive = _validate.positive
nonnegative = _validate.nonnegative


def integer_at_least(field: str, value: object, minimum: int) -> int:
    """Return ``value`` as an int, or raise :class:`ConfigError` unless an integer >= minimum."""
    return _validate.integer(field, value, minimum=minimum)


def gl_order(value: object) -> int:
    """Validate the accuracy order of a Grünwald–Letnikov scheme (1, 2 or 3)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value not in (1, 2, 3):
        raise ConfigError("order", value, "1 (Grünwald–Letnikov), 2 or 3 (Lubich)")
    return int(value)


def band(wb: object, wh: object) -> tuple[float, float]:
    """Validate an approximation band ``0 < wb < wh`` [rad/s]."""
    lo = positive("wb", wb, "rad/s")
    hi = positive("wh", wh, "rad/s")
    if not lo < hi:
        raise ConfigError("wb", wb, f"a frequency below wh = {hi!r} [rad/s]")
    return lo, hi


def representable_scale(alpha: float, dt: float) -> float:
    """``dt ** -alpha``, or a :class:`ConfigError` on ``alpha`` when it overflows a float.

    ``|alpha| ln(1/dt)`` must stay below ``ln(max float) ≈ 709.8``.
    """
    exponent = -alpha * math.log(dt)
    limit = math.log(np.finfo(float).max)
    if exponent > limit:
        bound = limit / abs(math.log(dt))
        raise ConfigError(
            "alpha",
            alpha,
            f"an order with dt^-alpha representable: |alpha| <= {bound:.4g} for dt = {dt:g} s",
        )
    return math.exp(exponent)


def samples_array(samples: object) -> np.ndarray:
    """Return ``samples`` as a float array with at least one axis and finite entries."""
    x = np.asarray(samples, dtype=float)
    if x.ndim == 0:
        raise ValueError("samples: expected an array with time on the last axis; got a scalar")
    if x.shape[-1] == 0:
        raise ValueError("samples: the last (time) axis is empty")
    if not np.all(np.isfinite(x)):
        raise ValueError("samples: contains non-finite values (NaN or inf)")
    return x
