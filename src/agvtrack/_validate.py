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

Constraint tables
-----------------
A public function or options class declares what each parameter accepts once, as a table of
parameter name -> constraint (or tuple of alternatives), in the manner of scikit-learn's
``_parameter_constraints``; :func:`check_constraints` applies it and returns the canonical
values. The constraints are :class:`Interval` (numbers and integers, bounds open or closed),
:class:`Boolean`, :class:`StrOptions`, :class:`Pair`, :class:`InstanceOf`, :class:`Callable_`,
:class:`ArrayLike` and :data:`NONE`, and each one's text is what the ``ConfigError`` says is
allowed:

>>> TABLE = {"mu": Interval(numbers.Real, 0, None, closed="neither")}
>>> check_constraints(TABLE, {"mu": 1e-3})
{'mu': 0.001}
>>> check_constraints(TABLE, {"mu": True})
Traceback (most recent call last):
...
agvtrack.errors.ConfigError: mu: got True; expected a finite number > 0
"""

from __future__ import annotations

import functools
import math
import numbers
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from agvtrack.errors import ConfigError

__all__ = [
    "NONE",
    "RULES",
    "ArrayLike",
    "Boolean",
    "Callable_",
    "Constraint",
    "InstanceOf",
    "Interval",
    "Pair",
    "StrOptions",
    "array",
    "check_constraints",
    "check_fields",
    "check_memory",
    "check_value",
    "csv_table_bytes",
    "finite",
    "format_bytes",
    "integer",
    "memory_limit",
    "nonnegative",
    "number",
    "number_or_array",
    "one_of",
    "parsed_text_bytes",
    "positive",
    "refuse_unknown",
    "release_free_memory",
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


# ------------------------------------------------------------------------- constraint tables
class Constraint:
    """What one parameter accepts: :meth:`accepts` tests a value, :meth:`convert` canonicalises
    an accepted one, and :attr:`text` says what is allowed (the ``ConfigError``'s ``allowed``)."""

    text: str = ""

    def accepts(self, value: object) -> bool:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    def convert(self, value: Any) -> Any:
        return value


@dataclass(frozen=True)
class Interval(Constraint):
    """A real number (``kind=numbers.Real``) or an integer (``numbers.Integral``) in a range.

    Booleans are never accepted; an integer interval refuses floats (``2.0`` too). ``None``
    bounds are unbounded. Real values must be finite unless ``allow_inf`` (then ``±inf`` are
    accepted where the bounds allow them); NaN never is.

    Parameters
    ----------
    kind : numbers.Real or numbers.Integral
        Numbers (converted to ``float``) or integers (converted to ``int``).
    left, right : float, optional
        Bounds.
    closed : {"both", "left", "right", "neither"}
        Which bounds belong to the interval.
    allow_inf : bool
        Accept infinite reals (``inf`` for "no limit", e.g. a time budget).
    unit : str
        Unit named in the message (``"s"``).
    """

    kind: type
    left: float | None
    right: float | None
    closed: Literal["both", "left", "right", "neither"] = "both"
    allow_inf: bool = False
    unit: str = ""

    def accepts(self, value: object) -> bool:
        if isinstance(value, bool | np.bool_) or not isinstance(value, self.kind):
            return False
        number_ = float(value)  # type: ignore[arg-type]
        if math.isnan(number_) or (not self.allow_inf and math.isinf(number_)):
            return False
        if self.left is not None and (
            number_ < self.left or (number_ == self.left and self.closed in ("right", "neither"))
        ):
            return False
        return self.right is None or not (
            number_ > self.right or (number_ == self.right and self.closed in ("left", "neither"))
        )

    def convert(self, value: Any) -> Any:
        return int(value) if self.kind is numbers.Integral else float(value)

    @property
    def text(self) -> str:  # type: ignore[override]
        what = (
            "an integer"
            if self.kind is numbers.Integral
            else ("a number" if self.allow_inf else "a finite number")
        )
        left_in = self.closed in ("both", "left")
        right_in = self.closed in ("both", "right")
        if self.left is not None and self.right is not None:
            bounds = f" in {'[' if left_in else '('}{_num(self.left)}, {_num(self.right)}"
            bounds += "]" if right_in else ")"
        elif self.left is not None:
            bounds = f" {'>=' if left_in else '>'} {_num(self.left)}"
        elif self.right is not None:
            bounds = f" {'<=' if right_in else '<'} {_num(self.right)}"
        else:
            bounds = ""
        return what + bounds + _unit(self.unit)


def _num(bound: float) -> str:
    return str(int(bound)) if float(bound).is_integer() else repr(float(bound))


@dataclass(frozen=True)
class Boolean(Constraint):
    """``True`` or ``False`` (a Python or NumPy bool, never the integers 0 and 1)."""

    text: str = "True or False"

    def accepts(self, value: object) -> bool:
        return isinstance(value, bool | np.bool_)

    def convert(self, value: Any) -> bool:
        return bool(value)


@dataclass(frozen=True)
class StrOptions(Constraint):
    """One string of ``options`` (compared exactly)."""

    options: tuple[str, ...]

    def accepts(self, value: object) -> bool:
        return isinstance(value, str) and value in self.options

    @property
    def text(self) -> str:  # type: ignore[override]
        return f"one of {', '.join(self.options)}"


@dataclass(frozen=True)
class Pair(Constraint):
    """A sequence of exactly two values, each obeying ``item`` (converted to a tuple)."""

    item: Constraint

    def accepts(self, value: object) -> bool:
        if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
            return False
        return len(value) == 2 and all(self.item.accepts(v) for v in value)

    def convert(self, value: Any) -> tuple[Any, Any]:
        return tuple(self.item.convert(v) for v in value)  # type: ignore[return-value]

    @property
    def text(self) -> str:  # type: ignore[override]
        return f"two values, each {self.item.text}"


@dataclass(frozen=True)
class InstanceOf(Constraint):
    """An instance of ``kind`` (described as ``what``)."""

    kind: type | tuple[type, ...]
    what: str

    def accepts(self, value: object) -> bool:
        return isinstance(value, self.kind) and not isinstance(value, bool)

    @property
    def text(self) -> str:  # type: ignore[override]
        return self.what


@dataclass(frozen=True)
class Callable_(Constraint):
    """A callable (a function, a bound method, an object with ``__call__``)."""

    text: str = "a callable"

    def accepts(self, value: object) -> bool:
        return callable(value)


@dataclass(frozen=True)
class ArrayLike(Constraint):
    """Array data, checked further by the function itself (its shape and values)."""

    text: str = "an array"

    def accepts(self, value: object) -> bool:
        return value is not None and not isinstance(value, str | bytes | bool)


@dataclass(frozen=True)
class _NoneConstraint(Constraint):
    text: str = "None"

    def accepts(self, value: object) -> bool:
        return value is None


#: ``None`` (an option left at its default).
NONE: Constraint = _NoneConstraint()

#: A table entry: one constraint, or alternatives (the first that accepts the value wins).
Rule = Constraint | tuple[Constraint, ...]


def check_value(field: str, value: object, rule: Rule) -> Any:
    """``value`` canonicalised by the first alternative of ``rule`` that accepts it.

    Raises
    ------
    ConfigError
        Naming ``field``, the value and every alternative (``"a finite number > 0 or None"``).
    """
    alternatives = rule if isinstance(rule, tuple) else (rule,)
    for constraint in alternatives:
        if constraint.accepts(value):
            return constraint.convert(value)
    raise ConfigError(field, value, " or ".join(c.text for c in alternatives))


def check_constraints(
    table: Mapping[str, Rule], values: Mapping[str, Any], prefix: str = ""
) -> dict[str, Any]:
    """Check ``values`` against ``table`` (parameter name -> constraint or alternatives).

    Parameters
    ----------
    table : mapping
        The declared constraints.
    values : mapping
        Parameter name -> value; names missing from ``table`` are refused.
    prefix : str
        Prepended to the field names in the errors (``"--"`` for a command's flags).

    Returns
    -------
    dict
        The values in their canonical types (floats, ints, bools, tuples), in ``values``' order.

    Raises
    ------
    ConfigError
        Naming the first bad (or unknown) field.
    """
    out = {}
    for name, value in values.items():
        if name not in table:
            raise ConfigError(prefix + name, value, f"one of the options {', '.join(table)}")
        out[name] = check_value(prefix + name, value, table[name])
    return out


def refuse_unknown(field: str, given: Iterable[str], known: Iterable[str]) -> None:
    """Raise naming the first of ``given`` not in ``known`` (scipy refuses unknown options)."""
    allowed = list(known)
    for name in given:
        if name not in allowed:
            raise ConfigError(f"{field}.{name}", name, f"one of {', '.join(allowed)}")


def check_fields(instance: Any, table: Mapping[str, Rule], prefix: str = "") -> None:
    """Check a frozen dataclass's fields against ``table`` and store their canonical values.

    Called from ``__post_init__`` of the options classes, so an options object that exists is
    a valid one; ``prefix`` as for :func:`check_constraints`.
    """
    values = {name: getattr(instance, name) for name in table}
    for name, value in check_constraints(table, values, prefix).items():
        object.__setattr__(instance, name, value)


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
    physical = _physical_memory()
    if physical is None:
        return 4 * 1024**3
    return int(MEMORY_FRACTION * physical)


@functools.cache
def _physical_memory() -> int | None:
    """The size of the physical memory [bytes], ``None`` where it is unknown (read once per
    process: every simulated run checks its memory against it)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(
    field: str, value: object, estimate: float, what: str, *, smaller: str = "run"
) -> None:
    """Refuse a run whose planned memory ``estimate`` [bytes] exceeds :func:`memory_limit`.

    Parameters
    ----------
    field, value : str, object
        The option that sets the size (``"sim.duration"``, ``1e12``), named in the message.
    estimate : float
        Bytes the run would allocate.
    what : str
        What would be allocated (``"the time series of 1 member × 1e14 steps"``).
    smaller : str
        What the user should make smaller (``"run"``, ``"file"``): the message says
        ``expected a smaller run: ...``.
    """
    limit = memory_limit()
    if not estimate <= limit:
        raise ConfigError(
            field,
            value,
            f"a smaller {smaller}: {what} needs about {format_bytes(estimate)}, above the memory "
            f"limit {format_bytes(limit)} (set AGVTRACK_MEMORY_LIMIT to change it)",
        )


def release_free_memory() -> None:
    """Give the memory this process has freed back to the system (glibc's ``malloc_trim``).

    Arrays of many small blocks (a stage's per-step records, a training's temporaries) leave
    free pages inside the heap that ``free`` keeps for later allocations, so the resident
    size stays at the stage's peak; ``malloc_trim(0)`` returns every whole free page of every
    arena. Called between the stages of long runs (``agvtrack reproduce``); it frees nothing
    in use and changes no result. A no-op where the C library has no ``malloc_trim``.
    """
    import ctypes
    import ctypes.util

    global _MALLOC_TRIM
    if _MALLOC_TRIM is None:
        name = ctypes.util.find_library("c")
        try:
            _MALLOC_TRIM = getattr(ctypes.CDLL(name), "malloc_trim", False) if name else False
        except OSError:
            _MALLOC_TRIM = False
    if _MALLOC_TRIM:
        _MALLOC_TRIM(0)


_MALLOC_TRIM: Any = None


def simulation_bytes(steps: float, batch: float, n_states: int) -> float:
    """Planned memory of one simulation with time series kept [bytes].

    The simulator keeps the states and voltages of every member and step, the time grid and the
    sampled reference; the factor 2 covers the result's derived arrays (errors, metrics).
    """
    per_step = 8.0 * (batch * (n_states + 2) + 16)
    return 2.0 * per_step * (steps + 1.0)


#: Most memory parsing a JSON or TOML text takes, per byte of the file [bytes/byte]: the file's
#: bytes, the decoded text and the objects built (measured with ``tracemalloc`` on the worst
#: cases found: JSON lists of empty objects ``[{},{},...]`` take 26 bytes per byte, TOML files
#: of empty tables ``[a1]\n[a2]\n...`` 95 bytes per byte while ``tomllib`` parses them).
PARSED_BYTES_PER_BYTE: dict[str, float] = {"json": 32.0, "toml": 128.0}
#: Planned memory of one row and of one cell of a CSV table read whole [bytes]: a row is a list
#: (and its slot in the list of rows), a cell a string object and its slot; the text of the
#: cells is counted in the file's size.
CSV_ROW_BYTES = 64.0
CSV_CELL_BYTES = 80.0


def parsed_text_bytes(size: float, kind: str) -> float:
    """Planned memory of parsing a ``kind`` (``"json"``, ``"toml"``) file of ``size`` bytes
    [bytes] (see :data:`PARSED_BYTES_PER_BYTE`)."""
    return PARSED_BYTES_PER_BYTE[kind] * float(size)


def csv_table_bytes(size: float, rows: float, cells: float, kept: float = 0.0) -> float:
    """Planned memory of reading a CSV table whole [bytes].

    Parameters
    ----------
    size : float
        The file's size [bytes]; it is held three times (the bytes, the decoded text, the cells'
        characters).
    rows, cells : float
        Lines and cells of the file (a bound: quoted separators count as cells).
    kept : float
        Numbers kept per row besides the text (as Python floats, 40 bytes each with their slot).
    """
    return 3.0 * size + CSV_ROW_BYTES * rows + CSV_CELL_BYTES * cells + 40.0 * rows * kept
