"""Input/output processing as MATLAB's ``removeconstantrows`` and ``mapminmax``.

MATLAB stores samples as columns and calls features "rows"; agvtrack stores samples as rows
(shape ``(P, n)``), so a MATLAB "row" is a **column** here. The formulas are MATLAB's:

* ``removeconstantrows``: features with ``max − min <= max_range`` (default 0) are dropped;
  ``reverse`` re-inserts them with the constant value seen when fitting.
* ``mapminmax``: ``y = (x − xoffset)·gain + ymin`` with ``xoffset = xmin`` and
  ``gain = (ymax − ymin)/(xmax − xmin)``; ``reverse`` is ``x = (y − ymin)/gain + xoffset``.
  A feature with ``xmax == xmin`` (or a gain above 1e14, or a non-finite range) gets
  ``gain = 1, xoffset = ymin``, i.e. it passes unchanged, as MATLAB.

Settings are fitted once (on the data passed to :func:`agvtrack.nn.train`, like MATLAB's
``configure``) and stored with the network.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = [
    "MapMinMax",
    "ProcessChain",
    "RemoveConstantRows",
    "PROCESS_FUNCTIONS",
    "mapminmax",
    "removeconstantrows",
]


def _as_2d(x: Any, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 2:
        raise ValueError(f"{name}: got an array of shape {arr.shape}; expected (P, n)")
    return arr


@dataclass
class RemoveConstantRows:
    """Settings of ``removeconstantrows`` (features constant on the fitting data are dropped).

    Attributes
    ----------
    xrows : int
        Number of features before processing.
    keep : ndarray of int
        Indices of the kept features.
    remove : ndarray of int
        Indices of the removed (constant) features.
    value : ndarray
        Constant value of each removed feature (used by ``reverse``).
    max_range : float
        A feature is constant when ``max − min <= max_range``.
    """

    xrows: int
    keep: np.ndarray
    remove: np.ndarray
    value: np.ndarray
    max_range: float = 0.0
    name: str = field(default="removeconstantrows", init=False)

    @classmethod
    def fit(cls, x: np.ndarray, max_range: float = 0.0) -> RemoveConstantRows:
        """Find the constant features of ``x`` (shape ``(P, n)``)."""
        x = _as_2d(x, "x")
        if x.shape[0] == 0:
            raise ValueError("x: got 0 samples; expected at least one to fit removeconstantrows")
        spread = x.max(axis=0) - x.min(axis=0)
        constant = spread <= max_range
        remove = np.flatnonzero(constant)
        return cls(
            xrows=x.shape[1],
            keep=np.flatnonzero(~constant),
            remove=remove,
            value=x[0, remove].copy(),
            max_range=float(max_range),
        )

    @property
    def yrows(self) -> int:
        """Number of features after processing."""
        return int(self.keep.size)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Drop the constant features: ``(P, xrows) -> (P, yrows)``."""
        return x[:, self.keep]

    def reverse(self, y: np.ndarray) -> np.ndarray:
        """Re-insert the constant features: ``(P, yrows) -> (P, xrows)``."""
        x = np.empty((y.shape[0], self.xrows))
        x[:, self.keep] = y
        x[:, self.remove] = self.value
        return x

    def reverse_gain(self) -> np.ndarray:
        """``dx/dy`` of the kept features (ones: the map is a selection)."""
        return np.ones(self.yrows)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings."""
        return {
            "name": self.name,
            "xrows": self.xrows,
            "keep": self.keep.tolist(),
            "remove": self.remove.tolist(),
            "value": self.value.tolist(),
            "max_range": self.max_range,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "removeconstantrows") -> RemoveConstantRows:
        """Inverse of :meth:`to_dict`; every field is checked (``where`` prefixes the messages).

        Raises
        ------
        ValueError
            Naming the field: a missing or non-integer ``xrows``, indices that are not a
            partition of ``range(xrows)``, a non-finite ``value`` or ``max_range``.
        """
        xrows = _count(d, "xrows", where)
        keep = _indices(d, "keep", xrows, where)
        remove = _indices(d, "remove", xrows, where)
        if sorted([*keep.tolist(), *remove.tolist()]) != list(range(xrows)):
            raise ValueError(
                f"{where}.keep/remove: got {keep.tolist()} and {remove.tolist()}; expected "
                f"together each of the {xrows} feature indices once"
            )
        value = _finite_vector(d, "value", remove.size, where)
        max_range = float(
            _finite_vector({"max_range": [d.get("max_range", 0.0)]}, "max_range", 1, where)[0]
        )
        return cls(xrows=xrows, keep=keep, remove=remove, value=value, max_range=max_range)


@dataclass
class MapMinMax:
    """Settings of ``mapminmax``: per-feature affine map of ``[xmin, xmax]`` onto ``[ymin, ymax]``.

    Attributes
    ----------
    xmin, xmax : ndarray, shape (n,)
        Per-feature range of the fitting data.
    ymin, ymax : float
        Target range (MATLAB default −1, 1).
    gain, xoffset : ndarray, shape (n,)
        ``y = (x − xoffset)·gain + ymin``.
    """

    xmin: np.ndarray
    xmax: np.ndarray
    ymin: float = -1.0
    ymax: float = 1.0
    gain: np.ndarray = field(default=None)  # type: ignore[assignment]
    xoffset: np.ndarray = field(default=None)  # type: ignore[assignment]
    name: str = field(default="mapminmax", init=False)

    def __post_init__(self) -> None:
        self.xmin = np.asarray(self.xmin, dtype=float).reshape(-1)
        self.xmax = np.asarray(self.xmax, dtype=float).reshape(-1)
        if self.xmin.shape != self.xmax.shape:
            raise ValueError(
                f"mapminmax: xmin has {self.xmin.size} entries, xmax {self.xmax.size}; "
                "expected equal sizes"
            )
        if not self.ymax > self.ymin:
            raise ValueError(f"mapminmax: got ymin={self.ymin}, ymax={self.ymax}; need ymax > ymin")
        if self.gain is None or self.xoffset is None:
            xrange = self.xmax - self.xmin
            with np.errstate(divide="ignore", invalid="ignore"):
                gain = (self.ymax - self.ymin) / xrange
            xoffset = self.xmin.copy()
            fix = (np.abs(gain) > 1e14) | ~np.isfinite(xrange) | (xrange == 0) | ~np.isfinite(gain)
            gain[fix] = 1.0
            xoffset[fix] = self.ymin
            self.gain, self.xoffset = gain, xoffset
        else:
            self.gain = np.asarray(self.gain, dtype=float).reshape(-1)
            self.xoffset = np.asarray(self.xoffset, dtype=float).reshape(-1)

    @classmethod
    def fit(cls, x: np.ndarray, ymin: float = -1.0, ymax: float = 1.0) -> MapMinMax:
        """Fit the per-feature ranges of ``x`` (shape ``(P, n)``)."""
        x = _as_2d(x, "x")
        if x.shape[0] == 0:
            raise ValueError("x: got 0 samples; expected at least one to fit mapminmax")
        return cls(xmin=x.min(axis=0), xmax=x.max(axis=0), ymin=float(ymin), ymax=float(ymax))

    @property
    def xrows(self) -> int:
        """Number of features."""
        return int(self.xmin.size)

    @property
    def yrows(self) -> int:
        """Number of features after processing (unchanged)."""
        return int(self.xmin.size)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``y = (x − xoffset)·gain + ymin``."""
        return (x - self.xoffset) * self.gain + self.ymin

    def reverse(self, y: np.ndarray) -> np.ndarray:
        """``x = (y − ymin)/gain + xoffset``."""
        return (y - self.ymin) / self.gain + self.xoffset

    def reverse_gain(self) -> np.ndarray:
        """``dx/dy = 1/gain`` per feature."""
        return 1.0 / self.gain

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings: ``name``, then the fields in order (arrays as lists)."""
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}
        return {"name": self.name} | {
            key: value.tolist() if isinstance(value, np.ndarray) else value
            for key, value in values.items()
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "mapminmax") -> MapMinMax:
        """Inverse of :meth:`to_dict`; every field is checked (``where`` prefixes the messages).

        ``gain`` and ``xoffset`` are recomputed from ``xmin``/``xmax`` when both keys are
        absent (MATLAB settings given as ranges only); a key that is present must hold finite
        numbers, one per feature, and ``gain`` must be non-zero (``null`` is refused, not
        recomputed).

        Raises
        ------
        ValueError
            Naming the field: missing, ``null``, of the wrong size, non-finite, or a zero gain.
        """
        if "xmin" not in d:
            raise ValueError(f"{where}.xmin: missing; expected one finite number per feature")
        size = np.size(d["xmin"]) if isinstance(d["xmin"], list) else -1
        xmin = _finite_vector(d, "xmin", size, where)
        xmax = _finite_vector(d, "xmax", xmin.size, where)
        ymin = float(_finite_vector({"ymin": [d.get("ymin", -1.0)]}, "ymin", 1, where)[0])
        ymax = float(_finite_vector({"ymax": [d.get("ymax", 1.0)]}, "ymax", 1, where)[0])
        if not ymax > ymin:
            raise ValueError(f"{where}.ymax: got {ymax}; expected a number > ymin = {ymin}")
        if "gain" not in d and "xoffset" not in d:
            return cls(xmin=xmin, xmax=xmax, ymin=ymin, ymax=ymax)
        gain = _finite_vector(d, "gain", xmin.size, where)
        if np.any(gain == 0):
            raise ValueError(f"{where}.gain: got {gain.tolist()}; expected non-zero numbers")
        xoffset = _finite_vector(d, "xoffset", xmin.size, where)
        return cls(xmin=xmin, xmax=xmax, ymin=ymin, ymax=ymax, gain=gain, xoffset=xoffset)


PROCESS_FUNCTIONS: dict[str, type] = {
    "removeconstantrows": RemoveConstantRows,
    "mapminmax": MapMinMax,
}


def removeconstantrows(
    x: np.ndarray, max_range: float = 0.0
) -> tuple[np.ndarray, RemoveConstantRows]:
    """MATLAB ``[y, ps] = removeconstantrows(x)``, samples as rows: returns ``(y, settings)``."""
    settings = RemoveConstantRows.fit(x, max_range)
    return settings.apply(np.asarray(x, dtype=float)), settings


def mapminmax(x: np.ndarray, ymin: float = -1.0, ymax: float = 1.0) -> tuple[np.ndarray, MapMinMax]:
    """MATLAB ``[y, ps] = mapminmax(x, ymin, ymax)``, samples as rows: ``(y, settings)``."""
    settings = MapMinMax.fit(x, ymin, ymax)
    return settings.apply(np.asarray(x, dtype=float)), settings


class ProcessChain:
    """An ordered list of fitted processing steps (MATLAB ``processFcns`` + ``processSettings``).

    Parameters
    ----------
    steps : sequence of RemoveConstantRows | MapMinMax
        Fitted steps, applied in order; ``reverse`` undoes them in reverse order.
    xrows : int
        Number of raw features (needed for an empty chain).
    """

    def __init__(self, steps: Sequence[RemoveConstantRows | MapMinMax], xrows: int) -> None:
        self.steps = list(steps)
        self.xrows = int(xrows)
        rows = self.xrows
        for step in self.steps:
            if step.xrows != rows:
                raise ValueError(
                    f"processing step {step.name!r} expects {step.xrows} features; "
                    f"the previous step gives {rows}"
                )
            rows = step.yrows
        self.yrows = rows

    @classmethod
    def fit(cls, x: np.ndarray, names: Sequence[str]) -> ProcessChain:
        """Fit the steps ``names`` in order on ``x`` (shape ``(P, n)``)."""
        x = _as_2d(x, "x")
        steps: list[RemoveConstantRows | MapMinMax] = []
        for name in names:
            if name not in PROCESS_FUNCTIONS:
                raise ValueError(
                    f"processing: got {name!r}; expected one of {', '.join(PROCESS_FUNCTIONS)}"
                )
            step = PROCESS_FUNCTIONS[name].fit(x)
            steps.append(step)
            x = step.apply(x)
        return cls(steps, xrows=x.shape[1] if not steps else steps[0].xrows)

    @classmethod
    def identity(cls, xrows: int) -> ProcessChain:
        """A chain with no steps."""
        return cls([], xrows)

    @property
    def names(self) -> list[str]:
        """Names of the steps."""
        return [s.name for s in self.steps]

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Raw ``(P, xrows)`` → processed ``(P, yrows)``."""
        for step in self.steps:
            x = step.apply(x)
        return x

    def reverse(self, y: np.ndarray) -> np.ndarray:
        """Processed ``(P, yrows)`` → raw ``(P, xrows)``."""
        for step in reversed(self.steps):
            y = step.reverse(y)
        return y

    def reverse_gain(self) -> np.ndarray:
        """``d raw / d processed`` of each processed feature, shape ``(yrows,)``.

        All supported steps are per-feature affine maps or selections, so the reverse map is
        diagonal: the processed feature ``k`` comes from one raw feature with this slope.
        """
        gain = np.ones(self.xrows)
        for step in self.steps:
            if step.name == "removeconstantrows":
                gain = gain[step.keep]
            else:
                gain = gain * step.reverse_gain()
        return gain

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"xrows": self.xrows, "steps": [s.to_dict() for s in self.steps]}

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "processing") -> ProcessChain:
        """Inverse of :meth:`to_dict`; every step is checked (``where`` prefixes the messages)."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: got {d!r}; expected an object with xrows and steps")
        xrows = _count(d, "xrows", where)
        if not isinstance(d.get("steps"), list):
            raise ValueError(f"{where}.steps: got {d.get('steps')!r}; expected a list")
        steps = []
        for i, sd in enumerate(d["steps"]):
            step_where = f"{where}.steps[{i}]"
            name = sd.get("name") if isinstance(sd, dict) else None
            if name not in PROCESS_FUNCTIONS:
                raise ValueError(
                    f"{step_where}.name: got {name!r}; expected one of "
                    f"{', '.join(PROCESS_FUNCTIONS)}"
                )
            steps.append(PROCESS_FUNCTIONS[name].from_dict(sd, step_where))
        return cls(steps, xrows)


def _count(d: dict[str, Any], key: str, where: str) -> int:
    """A non-negative integer field of a settings object."""
    value = d.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{where}.{key}: got {value!r}; expected an integer >= 0")
    return value


def _indices(d: dict[str, Any], key: str, limit: int, where: str) -> np.ndarray:
    """A list of integer indices in ``[0, limit)``."""
    value = d.get(key)
    ok = isinstance(value, list) and all(
        isinstance(v, int) and not isinstance(v, bool) and 0 <= v < limit for v in value
    )
    if not ok:
        raise ValueError(
            f"{where}.{key}: got {value!r}; expected a list of indices in [0, {limit})"
        )
    return np.asarray(value, dtype=int).reshape(-1)


def _finite_vector(d: dict[str, Any], key: str, size: int, where: str) -> np.ndarray:
    """A list of ``size`` finite numbers (``size < 0``: any length >= 1)."""
    value = d.get(key)
    expected = f"{size} finite numbers" if size >= 0 else "a list of finite numbers"
    ok = isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    )
    if ok:
        arr = np.asarray(value, dtype=float).reshape(-1)
        ok = (arr.size == size if size >= 0 else arr.size >= 1) and bool(np.all(np.isfinite(arr)))
    if not ok:
        raise ValueError(f"{where}.{key}: got {value!r}; expected {expected}")
    return arr
