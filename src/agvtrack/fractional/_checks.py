"""Input validation shared by the fractional-calculus modules."""

from __future__ import annotations

import math
import numbers

import numpy as np

from agvtrack.errors import ConfigError


def finite_real(field: str, value: object) -> float:
    """Return ``value`` as a float, or raise :class:`ConfigError` if it is not a finite real."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(field, value, "a finite real number")
    out = float(value)
    if not math.isfinite(out):
        raise ConfigError(field, value, "a finite real number")
    return out


def positive(field: str, value: object, unit: str = "") -> float:
    """Return ``value`` as a float, or raise :class:`ConfigError` unless finite and > 0."""
    suffix = f" [{unit}]" if unit else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(field, value, f"a finite number > 0{suffix}")
    out = float(value)
    if not (math.isfinite(out) and out > 0):
        raise ConfigError(field, value, f"a finite number > 0{suffix}")
    return out


def nonnegative(field: str, value: object, unit: str = "") -> float:
    """Return ``value`` as a float, or raise :class:`ConfigError` unless finite and >= 0."""
    suffix = f" [{unit}]" if unit else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(field, value, f"a finite number >= 0{suffix}")
    out = float(value)
    if not (math.isfinite(out) and out >= 0):
        raise ConfigError(field, value, f"a finite number >= 0{suffix}")
    return out


def integer_at_least(field: str, value: object, minimum: int) -> int:
    """Return ``value`` as an int, or raise :class:`ConfigError` unless an integer >= minimum."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ConfigError(field, value, f"an integer >= {minimum}")
    return int(value)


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
