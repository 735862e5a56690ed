"""The training record (MATLAB's ``tr``): per-epoch history and outcome, JSON round trip."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["COLUMNS", "STOP_REASONS", "STOP_SENTENCES", "TrainingRecord", "stop_sentence"]

#: MATLAB's stop strings (``tr.stop``), kept as they are in records and JSON files.
STOP_REASONS = {
    "goal": "Performance goal met.",
    "epochs": "Maximum epoch reached.",
    "time": "Maximum time elapsed.",
    "min_grad": "Minimum gradient reached.",
    "mu_max": "Maximum MU reached.",
    "validation": "Validation stop.",
    "diverged": "Diverged.",
    "user": "User stop.",
}
#: What each stop means, as a sentence; ``{epochs}``, ``{goal}``, ``{max_fail}``, ``{min_grad}``,
#: ``{mu_max}`` and ``{time}`` are the record's :attr:`TrainingRecord.parameters` (``1e-5``,
#: not ``1e-05``).
STOP_SENTENCES = {
    "goal": "Stopped: the training error reached the performance goal ({goal}).",
    "epochs": "Stopped: the maximum number of epochs ({epochs}) was reached.",
    "time": "Stopped: the time limit ({time} s) was reached.",
    "min_grad": "Stopped: the gradient fell below its minimum ({min_grad}).",
    "mu_max": "Stopped: the damping factor mu reached its maximum ({mu_max}).",
    "validation": (
        "Stopped: validation performance did not improve for {max_fail} epochs in a row."
    ),
    "diverged": "Stopped: the training diverged.",
    "user": "Stopped on request.",
}


def stop_sentence(stop: str, parameters: dict[str, Any] | None = None) -> str:
    """MATLAB's stop string (:data:`STOP_REASONS`) as a sentence (:data:`STOP_SENTENCES`).

    Parameters
    ----------
    stop : str
        ``tr.stop``, e.g. ``"Validation stop."``.
    parameters : dict, optional
        The record's :attr:`TrainingRecord.parameters`; a sentence whose number is missing
        from it is given without the number.

    Returns
    -------
    str
        E.g. ``"Stopped: validation performance did not improve for 6 epochs in a row."``;
        a string that is not one of MATLAB's is returned as it is.
    """
    key = next((k for k, text in STOP_REASONS.items() if text == stop), None)
    if key is None:
        return stop
    template = STOP_SENTENCES[key]
    try:
        return template.format(**{k: _number(v) for k, v in (parameters or {}).items()})
    except KeyError:  # a record without its settings
        return _NUMBER_IN_SENTENCE.sub("", template)


def _number(value: Any) -> Any:
    """A setting as a sentence writes it: ``6``, ``1000``, ``1e-5``, ``1e+10``, ``inf``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return value
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e6:
        return str(int(value))
    return re.sub(r"e([-+])0*(\d)", r"e\1\2", f"{value:g}")


#: The number of a :data:`STOP_SENTENCES` template with the words that introduce it.
_NUMBER_IN_SENTENCE = re.compile(r" (\(\{\w+\}( s)?\)|for \{max_fail\} epochs in a row)")


COLUMNS = (
    "epoch",
    "time",
    "perf",
    "vperf",
    "tperf",
    "mu",
    "gradient",
    "val_fail",
    "perf_normalized",
    "perf_original",
)


def _floats(values: Any) -> np.ndarray:
    """List from JSON (None → NaN, "inf"/"-inf" strings) → float array."""
    out = []
    for v in values:
        if v is None:
            out.append(math.nan)
        else:
            out.append(float(v))
    return np.asarray(out, dtype=float)


def _scalar(v: Any) -> float:
    return math.nan if v is None else float(v)


@dataclass
class TrainingRecord:
    """Per-epoch training history and outcome (MATLAB's ``tr``).

    Per-epoch arrays (length ``num_epochs + 1``, epoch 0 is the initial network):
    ``epoch``, ``time`` [s since start], ``perf``, ``vperf``, ``tperf`` (training, validation
    and test MSE in :attr:`performance_units`; NaN for an empty set), ``mu`` (NaN for algorithms
    without μ), ``gradient`` (Euclidean norm of the gradient of the training objective, MATLAB's
    ``2·‖Jᵀe‖/N`` for MSE), ``val_fail``, ``perf_normalized`` and ``perf_original`` (training MSE on
    normalised outputs and in original units). :attr:`extra` holds algorithm-specific columns
    (``lr``; ``alpha``, ``beta``, ``gamma``, ``ssw``, ``objective`` for BR; ``nfev`` for LM: the
    cumulative number of training-set error evaluations besides the Jacobian passes, i.e. trial
    steps plus geodesic probes).
    """

    algorithm: str
    performance_units: str
    goal: float
    epoch: np.ndarray
    time: np.ndarray
    perf: np.ndarray
    vperf: np.ndarray
    tperf: np.ndarray
    mu: np.ndarray
    gradient: np.ndarray
    val_fail: np.ndarray
    perf_normalized: np.ndarray
    perf_original: np.ndarray
    best_epoch: int
    best_perf: float
    best_vperf: float
    best_tperf: float
    stop: str
    stop_detail: str = ""
    train_ind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    val_ind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    test_ind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def stop_message(self) -> str:
        """:attr:`stop` as a sentence with its number (:func:`stop_sentence`)."""
        return stop_sentence(self.stop, self.parameters)

    @property
    def num_epochs(self) -> int:
        """Number of completed epochs (the last recorded epoch index)."""
        return int(self.epoch[-1]) if self.epoch.size else 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        d: dict[str, Any] = {
            "algorithm": self.algorithm,
            "performance_units": self.performance_units,
            "goal": self.goal,
            "best_epoch": self.best_epoch,
            "best_perf": self.best_perf,
            "best_vperf": self.best_vperf,
            "best_tperf": self.best_tperf,
            "stop": self.stop,
            "stop_detail": self.stop_detail,
            "num_epochs": self.num_epochs,
            "train_ind": self.train_ind.tolist(),
            "val_ind": self.val_ind.tolist(),
            "test_ind": self.test_ind.tolist(),
            "extra": {k: v.tolist() for k, v in self.extra.items()},
            "parameters": dict(self.parameters),
        }
        for col in COLUMNS:
            d[col] = getattr(self, col).tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingRecord:
        """Inverse of :meth:`to_dict`."""
        cols = {col: _floats(d[col]) for col in COLUMNS}
        cols["epoch"] = cols["epoch"].astype(int)
        cols["val_fail"] = cols["val_fail"].astype(int)
        return cls(
            algorithm=str(d["algorithm"]),
            performance_units=str(d["performance_units"]),
            goal=_scalar(d["goal"]),
            best_epoch=int(d["best_epoch"]),
            best_perf=_scalar(d["best_perf"]),
            best_vperf=_scalar(d["best_vperf"]),
            best_tperf=_scalar(d["best_tperf"]),
            stop=str(d["stop"]),
            stop_detail=str(d.get("stop_detail", "")),
            train_ind=np.asarray(d.get("train_ind", []), dtype=int),
            val_ind=np.asarray(d.get("val_ind", []), dtype=int),
            test_ind=np.asarray(d.get("test_ind", []), dtype=int),
            extra={k: _floats(v) for k, v in d.get("extra", {}).items()},
            # JSON stores an infinite option (time, max_fail) as the string "inf"
            parameters={
                k: float(v) if v in ("inf", "-inf") else v
                for k, v in d.get("parameters", {}).items()
            },
            **cols,
        )
