"""The compiled nn_tracker's feed-forward skips the trigonometry of Kanayama's law.

It must be that law with zero gains measured at the reference itself (how the loop computed it
before), bit for bit, signed zeros included, on any reference: standing, reversing, turning,
zero or negative-zero velocities and accelerations, huge headings, and non-finite fields.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvtrack.sim import _loops
from agvtrack.sim.kernels import model_constants
from agvtrack.vehicle import Vehicle, VehicleParams

SPECIAL = [0.0, -0.0, 1e-300, -1e-300, 5e-324, 1.0, -1.0, 0.25, -2 * math.pi / 40, 1e8, -1e8]


def _block(model: Vehicle, limit: float = 0.0) -> np.ndarray:
    """The tracker's parameter row up to its Kanayama block: its limit, then zero gains, the
    block's own limit and the model constants (as pack_nn_tracker writes it)."""
    return np.array([limit, 0.0, 0.0, 0.0, 0.0, 0.0, *model_constants(model)], dtype=float)


def _references(rng: np.random.Generator, count: int) -> np.ndarray:
    rows = np.empty((count, 7))
    for i in range(count):
        for f in range(7):
            kind = rng.integers(4)
            if kind == 0:
                rows[i, f] = SPECIAL[rng.integers(len(SPECIAL))]
            elif kind == 1:
                rows[i, f] = rng.normal() * 10.0 ** rng.integers(-12, 12)
            else:
                rows[i, f] = rng.uniform(-3, 3)
    return rows


def _models(rng: np.random.Generator):
    yield Vehicle()
    yield Vehicle(VehicleParams(com_offset=0.0))
    yield Vehicle(VehicleParams(com_offset=-0.0, friction_linear=0.0, friction_angular=0.0))
    for _ in range(6):
        yield Vehicle(
            VehicleParams(
                mass=rng.uniform(5, 80),
                inertia=rng.uniform(0.5, 20),
                com_offset=rng.uniform(-0.3, 0.3),
                half_track=rng.uniform(0.2, 1.0),
                wheel_radius=rng.uniform(0.03, 0.3),
                motor_friction=rng.choice([0.0, rng.uniform(0, 0.01)]),
                gear_ratio=rng.choice([1.0, rng.uniform(1, 50)]),
            )
        )


def _both(p: np.ndarray, ref: np.ndarray) -> tuple[bytes, bytes]:
    law = np.empty(2)
    fast = np.empty(2)
    _loops._kanayama_step(p[1 : 1 + _loops.KANAYAMA_PARAMS], ref, ref, law)
    _loops._reference_feedforward(p, 1, ref, fast)
    return law.tobytes(), fast.tobytes()


@pytest.mark.parametrize("seed", [0, 1])
def test_the_feedforward_is_the_zero_gain_law_at_the_reference_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for model in _models(rng):
        p = _block(model)
        for ref in _references(rng, 400):
            law, fast = _both(p, ref)
            assert law == fast, (ref.tolist(), model.params)


def test_every_sign_of_zero_velocities_and_accelerations_is_kept():
    # standing still: the sum of signed zeros is where the feed-forward's ``+ 0.0`` matters
    zeros = (0.0, -0.0)
    for model in (Vehicle(), Vehicle(VehicleParams(com_offset=-0.0))):
        p = _block(model)
        for pose in ((0.0, 0.0, 0.0), (-0.0, -0.0, -0.0), (3.0, -1.0, -2.5)):
            for v in zeros:
                for w in zeros:
                    for dv in (*zeros, 0.5):
                        for dw in (*zeros, -0.5):
                            law, fast = _both(p, np.array([*pose, v, w, dv, dw]))
                            assert law == fast, (pose, v, w, dv, dw)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_reference_field_gives_the_law_s_own_result(bad):
    p = _block(Vehicle())
    for field in range(7):
        ref = np.array([1.0, -2.0, 0.3, 0.25, -0.1, 0.01, -0.02])
        ref[field] = bad
        law, fast = _both(p, ref)
        assert law == fast, field
