"""Any agvtrack controller as a policy of the tracking environments."""

from __future__ import annotations

from typing import Any

import numpy as np

from agvtrack.control.base import Controller, Observation
from agvtrack.env.core import reference_sample
from agvtrack.errors import ConfigError

__all__ = ["ControllerPolicy"]


class ControllerPolicy:
    """Drive a :class:`~agvtrack.env.TrackingEnv` with an agvtrack controller.

    The policy reads what the simulator gives a controller from the environment's ``info``
    (``t``, ``measured_state``, ``reference``), calls ``controller.step`` and, when the voltage
    limit clips the output, tells the controller through ``controller.applied`` (anti-windup),
    as :func:`agvtrack.sim.simulate` does. Run in the environment, it gives the trajectory of
    ``simulate(vehicle, controller, reference, voltage_limit=..., seed=...)``.

    Parameters
    ----------
    controller : Controller
        Its ``sample_time`` must equal the environment's.
    env : gymnasium.Env
        The environment (wrappers allowed), for its voltage limit and sample time.

    Examples
    --------
    >>> policy = ControllerPolicy(controller, env)          # doctest: +SKIP
    >>> obs, info = env.reset(seed=0); policy.reset()       # doctest: +SKIP
    >>> obs, reward, terminated, truncated, info = env.step(policy(info))  # doctest: +SKIP
    """

    def __init__(self, controller: Controller, env: Any) -> None:
        if not isinstance(controller, Controller):
            raise ConfigError("policy.controller", type(controller).__name__, "a Controller")
        base = getattr(env, "unwrapped", env)
        sample_time = getattr(base, "sample_time", None)
        if sample_time is None or not hasattr(base, "voltage_limit"):
            raise ConfigError("policy.env", type(base).__name__, "an agvtrack TrackingEnv")
        if controller.sample_time != sample_time:
            raise ConfigError(
                "controller.sample_time",
                controller.sample_time,
                f"the environment's sample_time = {sample_time} s",
            )
        self.controller = controller
        self.voltage_limit = float(base.voltage_limit)

    def reset(self) -> None:
        """Clear the controller for a new episode (call after ``env.reset``)."""
        self.controller.reset(1)

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        """The action ``[E_R, E_L]`` [V], shape (2,), for the sample described by ``info``."""
        measured = np.asarray(info["measured_state"], dtype=np.float64)[None, :]
        obs = Observation(info["t"], measured, reference_sample(info["reference"]))
        voltages = np.asarray(self.controller.step(obs), dtype=float)
        clipped = np.clip(voltages, -self.voltage_limit, self.voltage_limit)
        if not np.array_equal(clipped, voltages):
            self.controller.applied(clipped)
        return clipped[0]
