"""A scenario: vehicle + reference(s) + controller + simulation settings, runnable as one object.

Built directly or from a configuration mapping with the ``[vehicle]``, ``[reference]``,
``[controller]`` and ``[sim]`` tables of :mod:`agvtrack.config` (the same schema as
``agvtrack simulate --config``), so that the library, not each command, assembles a run::

    >>> from agvtrack.sim import Scenario
    >>> config = {"controller": {"name": "pid"}, "sim": {"duration": 1.0}}
    >>> scenario = Scenario.from_config(config)
    >>> result = scenario.run()
    >>> result.state.shape
    (1, 101, 5)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from agvtrack.control.base import Controller
from agvtrack.errors import ConfigError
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

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> Scenario:
        """Build from a configuration mapping (tables ``vehicle``, ``reference``, ``controller``,
        ``sim``; every one optional, defaults as in ``agvtrack simulate``).

        Raises
        ------
        ConfigError
            Naming the field, for unknown tables or options and invalid values.
        """
        from agvtrack.config import RunConfig

        if not isinstance(config, Mapping):
            raise ConfigError("config", type(config).__name__, "a mapping of tables")
        run = RunConfig.from_mapping(config)
        vehicle, controller, reference = run.build()
        return cls(vehicle, reference, controller, run.sim.simulate_kwargs())

    def run(self, **overrides: Any) -> SimResult:
        """Simulate the scenario; ``overrides`` replace settings for this run only."""
        return simulate(
            self.vehicle, self.controller, self.reference, **{**self.settings, **overrides}
        )
