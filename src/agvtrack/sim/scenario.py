"""A scenario: vehicle + reference(s) + controller + simulation settings, runnable as one object.

Built directly, or from a configuration mapping with the ``[vehicle]``, ``[reference]``,
``[controller]`` and ``[sim]`` tables (the same schema as ``agvtrack simulate --config``) by
:func:`agvtrack.config.scenario_from_config`, so that the library, not each command, assembles a
run. The settings layer sits above the simulator, so the builder lives there, not here::

    >>> from agvtrack.config import scenario_from_config
    >>> config = {"controller": {"name": "pid"}, "sim": {"duration": 1.0}}
    >>> scenario = scenario_from_config(config)
    >>> result = scenario.run()
    >>> result.state.shape
    (1, 101, 5)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from agvtrack.control.base import Controller
from agvtrack.sim.result import SimResult
from agvtrack.sim.simulate import simulate
from agvtrack.trajectory import Reference
from agvtrack.vehicle import Vehicle

__all__ = ["Scenario"]


@dataclass
class Scenario:
    """Everything one closed-loop run needs.

    Attributes
    ----------
    vehicle : Vehicle
        The plant.
    reference : Reference or sequence of Reference
        One reference for the batch or one per member (see :func:`agvtrack.sim.simulate`).
    controller : Controller
    settings : dict
        Keyword arguments of :func:`agvtrack.sim.simulate` (``duration``, ``dt``,
        ``voltage_limit``, ``measurement_noise``, ...).
    """

    vehicle: Vehicle
    reference: Reference | Sequence[Reference]
    controller: Controller
    settings: dict[str, Any] = field(default_factory=dict)

    def run(self, **overrides: Any) -> SimResult:
        """Simulate the scenario; ``overrides`` replace settings for this run only."""
        return simulate(
            self.vehicle, self.controller, self.reference, **{**self.settings, **overrides}
        )
