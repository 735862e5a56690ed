"""Fixtures of the experiments' tests: the optimiser race's tiny settings (both policy classes)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import pytest


@pytest.fixture(scope="session")
def tiny_race() -> Callable[..., Any]:
    """``tiny_race(policy="nn_tracker", **changes)``: race settings of seconds, not minutes.

    The quick race's settings for ``policy`` with two training references of 2 s (400
    vehicle-steps per weight vector: one LM Jacobian costs 91 × 400 = 36 400 for
    ``nn_tracker``, 389 × 400 = 155 600 for ``nn_preview``), a short held-out subset, one
    evaluation run of 4 s per scenario, 2 RL vehicles per reference and one seed; ``changes``
    replace any of them.
    """
    from agvtrack.experiments import race

    def tiny(policy: str = "nn_tracker", **changes: Any) -> race.RaceSettings:
        base = replace(
            race.RaceSettings.quick(policy),
            training_scenarios=("train_circle", "train_rounded_square_cw"),
            training_duration=2.0,
            holdout_duration=8.0,
            evaluation_duration=4.0,
            evaluation_runs=1,
            rl_members=2,
            seeds=1,
        )
        return replace(base, **changes)

    return tiny
