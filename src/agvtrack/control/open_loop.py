"""Open-loop voltage profiles, for experiments on the plant and for tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agvtrack.control.base import Controller, Observation, check_sample_time
from agvtrack.errors import ConfigError


class OpenLoopController(Controller):
    """Apply a prescribed voltage profile, ignoring the measurements.

    Parameters
    ----------
    voltages : array_like of shape (2,) or (B, 2), or callable ``t -> array``
        Constant voltages ``[E_R, E_L]`` [V], or a function of time [s] returning them.
    sample_time : float
        Sampling period [s] (the profile is held between samples).
    """

    name = "open_loop"

    def __init__(
        self,
        voltages: np.ndarray | Callable[[float], np.ndarray],
        sample_time: float = 0.01,
    ) -> None:
        if not callable(voltages):
            constant = np.asarray(voltages, dtype=float)
            if constant.shape[-1:] != (2,) or not np.all(np.isfinite(constant)):
                raise ConfigError("controller.voltages", voltages, "finite [E_R, E_L] values [V]")
        self.voltages = voltages
        self.sample_time = check_sample_time(sample_time)
        self._batch = 1

    def reset(self, batch_size: int) -> None:
        self._batch = batch_size

    def step(self, obs: Observation) -> np.ndarray:
        value = self.voltages(obs.t) if callable(self.voltages) else self.voltages
        return np.broadcast_to(np.asarray(value, dtype=float), (self._batch, 2)).copy()
