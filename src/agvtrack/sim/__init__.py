"""The closed-loop simulator: :func:`simulate`, its results and scenarios.

- :mod:`agvtrack.sim.simulate`: the loop (:func:`simulate`), one reference or one per member;
- :mod:`agvtrack.sim.kernels`: the compiled fast paths and which controllers have one;
- :mod:`agvtrack.sim.plant`: the compiled plant over one controller sample, for code that steps
  the loop itself (the Gymnasium environments);
- :mod:`agvtrack.sim.result`: :class:`SimResult` and the typed :class:`Metrics`;
- :mod:`agvtrack.sim.scenario`: :class:`Scenario`, vehicle + reference(s) + controller + settings,
  built from a configuration.

Importing this package loads neither numba nor the configuration layer (both load on first use),
so that ``agvtrack --help`` stays quick.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from agvtrack.sim.result import STATE_LABELS, Metrics, SimResult
from agvtrack.sim.simulate import KERNELS, LoadTorque, simulate

if TYPE_CHECKING:
    from agvtrack.sim.scenario import Scenario

__all__ = ["KERNELS", "STATE_LABELS", "LoadTorque", "Metrics", "Scenario", "SimResult", "simulate"]


def __getattr__(name: str) -> Any:
    if name == "Scenario":
        from agvtrack.sim.scenario import Scenario

        return Scenario
    raise AttributeError(f"module 'agvtrack.sim' has no attribute {name!r}")
