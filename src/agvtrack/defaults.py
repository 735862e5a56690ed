"""Defaults shared by several modules, each defined once, with its unit and provenance.

Controller gains and weights live with their controllers; what is here is used across layers
(experiments, tuning, the command line).
"""

from __future__ import annotations

__all__ = [
    "GAIN_BOUND",
    "HEADING_NOISE",
    "MEMORY_FRACTION",
    "SENSOR_NOISE",
    "SPEED_NOISE",
    "VOLTAGE_LIMIT",
]

#: σ of the heading measurement noise [rad]: this project's default sensor (the paper gives none).
HEADING_NOISE: float = 0.002
#: σ of the speed measurement noise [m/s]: this project's default sensor.
SPEED_NOISE: float = 0.002
#: Sensor noise per state component ``(x, y, θ, v, ω)`` [m, m, rad, m/s, rad/s]: σ_θ = 2 mrad,
#: σ_v = 2 mm/s, no noise on the position and the yaw rate.
SENSOR_NOISE: tuple[float, float, float, float, float] = (0.0, 0.0, HEADING_NOISE, SPEED_NOISE, 0.0)

#: Amplifier limit of the paper's experiment and of the studies [V].
VOLTAGE_LIMIT: float = 24.0

#: Share of the physical memory one run may plan to allocate (``AGVTRACK_MEMORY_LIMIT``
#: overrides it), see :func:`agvtrack._validate.memory_limit`.
MEMORY_FRACTION: float = 0.5

#: Upper bound of every kp, ki, kd searched by ``agvtrack tune`` (the lower bound is 0).
GAIN_BOUND: float = 1000.0
