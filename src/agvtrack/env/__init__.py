"""Gymnasium environments: the AGV plant tracking a reference, one vehicle or a batch.

``import agvtrack`` registers ``agvtrack/Tracking-v0`` with Gymnasium (when Gymnasium is
imported, which ``import agvtrack`` itself does not do), and so does importing this package::

    import gymnasium
    import agvtrack

    env = gymnasium.make("agvtrack/Tracking-v0", voltage_limit=24.0)
    vec = gymnasium.make_vec("agvtrack/Tracking-v0", num_envs=8,
                             vectorization_mode="vector_entry_point")

Gymnasium is the optional extra ``agvtrack[env]``; nothing outside this package imports it.
See ``docs/env.md`` for the observation, action, reward and termination conventions.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError:  # pragma: no cover - depends on the installation
    raise ImportError(
        "agvtrack.env needs Gymnasium, which is not installed; install the extra with "
        "pip install 'agvtrack[env]'"
    ) from None

from agvtrack._env_registration import ENV_ID, register
from agvtrack.env.core import (
    DEFAULT_REFERENCE_RANGES,
    DEFAULT_WEIGHTS,
    OBSERVATION_LABELS,
    OBSERVATION_UNITS,
    TrackingConfig,
    observation,
    random_reference,
    tracking_reward,
)
from agvtrack.env.policy import ControllerPolicy
from agvtrack.env.tracking import TrackingEnv
from agvtrack.env.vector import TrackingVectorEnv

__all__ = [
    "ENV_ID",
    "DEFAULT_REFERENCE_RANGES",
    "DEFAULT_WEIGHTS",
    "OBSERVATION_LABELS",
    "OBSERVATION_UNITS",
    "ControllerPolicy",
    "TrackingConfig",
    "TrackingEnv",
    "TrackingVectorEnv",
    "observation",
    "random_reference",
    "tracking_reward",
]

register(gymnasium)
