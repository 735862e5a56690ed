"""The one place where the exporters read the internals of agvtrack's controller classes.

Exporting a controller means reproducing exactly what its ``step`` computes, which needs a few
values that the classes keep private (the filters a FOPID channel built, the state-space matrices
an :class:`~agvtrack.fractional.SOSFilter` steps with, the tracking time of back-calculation).
Each function below reads one class; if a class changes its internals, only its function here
changes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agvtrack.errors import ConfigError

__all__ = [
    "feature_fopid",
    "fopid_operators",
    "is_identity",
    "pid_law",
    "scalar",
    "sos_state_space",
]


def scalar(field_name: str, value: Any) -> float:
    """``value`` as one float; a ConfigError naming ``field_name`` for per-member arrays."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size != 1:
        raise ConfigError(field_name, f"array of shape {np.shape(value)}", "one scalar value")
    return float(arr[0])


def pid_law(channel: Any, field_name: str, dt: float) -> dict[str, Any]:
    """The discrete-law constants of a :class:`PIDChannel` (or subclass) at sample time ``dt``.

    ``aw_gain`` is the back-calculation factor ``dt / T_t`` (0 for the other modes).
    """
    law = {
        "kp": scalar(f"{field_name}.kp", channel.kp),
        "ki": scalar(f"{field_name}.ki", channel.ki),
        "kd": scalar(f"{field_name}.kd", channel.kd),
        "tau": scalar(f"{field_name}.derivative_filter", channel.derivative_filter),
        "limits": channel.output_limits,
        "anti_windup": channel.anti_windup,
        "aw_gain": 0.0,
    }
    if channel.anti_windup == "back_calculation":
        law["aw_gain"] = scalar(f"{field_name}.tracking_time", dt / channel._tracking_time(dt))
    return law


def fopid_operators(channel: Any, field_name: str) -> tuple[Any, Any]:
    """The streaming operators ``(s^(1−λ), s^(μ−1))`` a :class:`FOPIDChannel` runs."""
    if channel.sample_time is None or getattr(channel, "_ops", None) is None:
        raise ConfigError(
            f"{field_name}.sample_time", None, "a sample time (the filters are designed for it)"
        )
    return channel._ops


def is_identity(op: Any) -> bool:
    """Whether ``op`` is the pass-through operator of an order-0 FOPID path."""
    return type(op).__name__ == "_Identity"


def sos_state_space(op: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """``(A, B, C, D)`` of the state-space form a :class:`SOSFilter` steps with."""
    a, b, c, d = op._a_matrix, op._b_vector, op._c_vector, op._d
    if np.ndim(a) != 2:
        raise ConfigError("export", "per-member filters", "one filter shared by the batch")
    return np.asarray(a, float), np.asarray(b, float), np.asarray(c, float), float(d)


def feature_fopid(extractor: Any) -> Any:
    """The :class:`FOPIDChannel` whose ``terms`` a ``"fopid"`` feature extractor returns."""
    return extractor._fopid
