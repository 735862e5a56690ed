"""One set of checks for every public boundary: numbers, integers, choices, arrays, memory.

Each check takes the dotted ``field`` name the user knows (``"vehicle.mass"``, ``"--seed"``),
the received value and, for quantities, the unit, and either returns the value in its canonical
type or raises :class:`~agvtrack.errors.ConfigError` naming the field, the value and what is
allowed, e.g. ``sim.dt: got -1.0; expected a finite number > 0 [s]``.

Booleans are never numbers here (``True`` is not a gain), and strings are never parsed.

Examples
--------
>>> positive("sim.dt", 0.01, "s")
0.01
>>> integer("--seed", -1, minimum=0)
Traceback (most recent call last):
...
agvtrack.errors.ConfigError: --seed: got -1; expected an integer >= 0
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from agvtrack.errors import ConfigError

__all__ = [
    "RULES",
    "array",
    "check_memory",
    "finite",
    "format_bytes",
    "integer",
    "memory_limit",
    "nonnegative",
    "number",
    "number_or_array",
    "one_of",
    "positive",
]

#: Rule name -> text of what is allowed (the tables of field -> (rule, unit) use these names).
RULES: dict[str, str] = {
    "pos": "a finite number > 0",
    "nonneg": "a finite number >= 0",
    "any": "a finite number",
}
_PLURAL = {"pos": "finite numbers > 0", "nonneg": "finite numbers >= 0", "any": "finite numbers"}


def _unit(unit: str) -> str:
    return f" [{unit}]" if unit else ""


def number(field: str, value: object, rule: str = "any", unit: str = "") -> float:
    """A real scalar obeying ``rule`` (``"pos"``, ``"nonneg"`` or ``"any"``), as a float.

    Raises
    ------
    ConfigError
        For a non-number (bool, string, None, array), a non-finite value or one outside the rule.
    """
    allowed = RULES[rule] + _unit(unit)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(field, value, allowed)
    out = float(value)
    ok = math.isfinite(out) and (
        rule == "any" or (rule == "pos" and out > 0) or (rule == "nonneg" and out >= 0)
    )
    if not ok:
        raise ConfigError(field, value, allowed)
    return out


def finite(field: str, value: object, unit: str = "") -> float:
    """A finite real number, as a float (see :func:`number`)."""
    return number(field, value, "any", unit)


def positive(field: str, value: object, unit: str = "") -> float:
    """A finite real number > 0, as a float (see :func:`number`)."""
    return number(field, value, "pos", unit)


def nonnegative(field: str, value: object, unit: str = "") -> float:
    """A finite real number >= 0, as a float (see :func:`number`)."""
    return number(field, value, "nonneg", unit)


def integer(
    field: str, value: object, minimum: int | None = None, maximum: int | None = None
) -> int:
    """An integer (not a bool, not a float) in ``[minimum, maximum]``, as an int."""
    if minimum is not None and maximum is not None:
        allowed = f"an integer in [{minimum}, {maximum}]"
    elif minimum is not None:
        allowed = f"an integer >= {minimum}"
    elif maximum is not None:
        allowed = f"an integer <= {maximum}"
    else:
        allowed = "an integer"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ConfigError(field, value, allowed)
    out = int(value)
    if (minimum is not None and out < minimum) or (maximum is not None and out > maximum):
        raise ConfigError(field, value, allowed)
    return out


def one_of(field: str, value: object, choices: Iterable[Any]) -> Any:
    """``value`` if it is one of ``choices`` (compared with ``==``, bools never match numbers)."""
    options = list(choices)
    for choice in options:
        if type(choice) is type(value) and choice == value:
            return value
    raise ConfigError(field, value, f"one of {options}")


def _float_array(field: str, value: object, allowed: str) -> np.ndarray:
    """``value`` as a new float64 array; bools, strings, None and non-numbers are refused."""
    if isinstance(value, bool | str | bytes) or value is None:
        raise ConfigError(field, value, allowed)
    try:
        return np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(field, value, allowed) from None


def _check_elements(field: str, arr: np.ndarray, rule: str, allowed: str, what: str) -> None:
    """Raise naming the first entry of ``arr`` outside ``rule`` (its index, for arrays)."""
    if rule == "pos":
        bad = ~(np.isfinite(arr) & (arr > 0))
    elif rule == "nonneg":
        bad = ~(np.isfinite(arr) & (arr >= 0))
    else:
        bad = ~np.isfinite(arr)
    if np.any(bad):
        if arr.ndim == 0:
            raise ConfigError(field, float(arr), allowed)
        index = tuple(int(k) for k in np.argwhere(bad)[0])
        raise ConfigError(field, f"{what} {float(arr[index])!r} at index {index}", allowed)


def array(
    field: str,
    value: object,
    shape: Sequence[int | None] | None = None,
    rule: str = "any",
    unit: str = "",
) -> np.ndarray:
    """A float array of ``shape`` (``None`` entries: any length) whose entries obey ``rule``.

    Raises
    ------
    ConfigError
        For values that are not numbers, the wrong shape (the expected one is named) or an
        entry outside the rule (its index is named).
    """
    if shape is not None:
        dims = ", ".join("n" if d is None else str(d) for d in shape)
        what = f"an array of shape ({dims}{',' if len(shape) == 1 else ''}) of "
    else:
        what = "an array of "
    allowed = what + _PLURAL[rule] + _unit(unit)
    arr = _float_array(field, value, allowed)
    if shape is not None and (
        arr.ndim != len(shape)
        or any(d is not None and d != n for d, n in zip(shape, arr.shape, strict=True))
    ):
        raise ConfigError(field, f"shape {arr.shape}", allowed)
    _check_elements(field, arr, rule, allowed, "element")
    return arr


def number_or_array(field: str, value: object, rule: str = "any", unit: str = "") -> Any:
    """A float, or a read-only float array, whose every element obeys ``rule``.

    For parameters that may be batched (one value per batch member), such as the
    :class:`~agvtrack.vehicle.VehicleParams` fields.
    """
    allowed = f"{RULES[rule]}{_unit(unit)} (or an array of such numbers)"
    arr = _float_array(field, value, allowed)
    if arr.size == 0:
        raise ConfigError(field, value, allowed)
    _check_elements(field, arr, rule, allowed, "array with element")
    if arr.ndim == 0:
        return float(arr)
    arr.setflags(write=False)
    return arr


# ------------------------------------------------------------------------------------ memory
def format_bytes(size: float) -> str:
    """``1536`` -> ``"1.5 KiB"`` (binary units)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(size) < 1024 or unit == "PiB":
            return f"{size:.3g} {unit}" if unit != "B" else f"{size:.0f} B"
        size /= 1024
    return f"{size:.3g} PiB"  # pragma: no cover


def _parse_size(text: str) -> int:
    text = text.strip().upper().replace(" ", "").removesuffix("B").removesuffix("I")
    scale = {"K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}
    if text and text[-1] in scale:
        return int(float(text[:-1]) * scale[text[-1]])
    return int(float(text))


def memory_limit() -> int:
    """The largest allocation agvtrack plans for one run [bytes].

    ``AGVTRACK_MEMORY_LIMIT`` (bytes, or with a suffix: ``512M``, ``8G``) if set, else
    :data:`agvtrack.defaults.MEMORY_FRACTION` of the physical memory (4 GiB where the size of
    the physical memory is unknown).

    Raises
    ------
    ConfigError
        If ``AGVTRACK_MEMORY_LIMIT`` is set but is not a size > 0.
    """
    from agvtrack.defaults import MEMORY_FRACTION

    text = os.environ.get("AGVTRACK_MEMORY_LIMIT")
    if text:
        try:
            limit = _parse_size(text)
        except ValueError:
            limit = 0
        if limit <= 0:
            raise ConfigError(
                "AGVTRACK_MEMORY_LIMIT", text, "a size > 0 in bytes or with K, M, G, T (8G)"
            )
        return limit
    try:
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 4 * 1024**3
    return int(MEMORY_FRACTION * physical)


def check_memory(field: str, value: object, estimate: float, what: str) -> None:
    """Refuse a run whose planned memory ``estimate`` [bytes] exceeds :func:`memory_limit`.

    Parameters
    ----------
    field, value : str, object
        The option that sets the size (``"sim.duration"``, ``1e12``), named in the message.
    estimate : float
        Bytes the run would allocate.
    what : str
        What would be allocated (``"the time series of 1 member × 1e14 steps"``).
    """
    limit = memory_limit()
    if not estimate <= limit:
        raise ConfigError(
            field,
            value,
            f"a smaller run: {what} needs about {format_bytes(estimate)}, above the memory "
            f"limit {format_bytes(limit)} (set AGVTRACK_MEMORY_LIMIT to change it)",
        )


def simulation_bytes(steps: float, batch: float, n_states: int) -> float:
    """Planned memory of one simulation with time series kept [bytes].

    The simulator keeps the states and voltages of every member and step, the time grid and the
    sampled reference; the factor 2 covers the result's derived arrays (errors, metrics).
    """
    per_step = 8.0 * (batch * (n_states + 2) + 16)
    return 2.0 * per_step * (steps + 1.0)
