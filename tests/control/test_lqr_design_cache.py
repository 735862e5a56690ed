"""Tests of the LQR's gain tables shared within a process by design: a controller built again
for the same design gets the same bits without solving again; any change of the design (a
weight, the grid, the sample time, the model, the output, even a zero's sign) designs anew."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import agvtrack.control.lqr as lqr_module
from agvtrack.control.lqr import LQRController
from agvtrack.vehicle import Vehicle, VehicleParams

SMALL = {"grid": (3, 4)}  # 24 Riccati solutions per controller: a quick design


@pytest.fixture
def empty_cache(monkeypatch):
    """An empty process cache for the test (the module's is left as it was)."""
    monkeypatch.setattr(lqr_module, "_DESIGNED_TABLES", type(lqr_module._DESIGNED_TABLES)())


@pytest.fixture
def solves(monkeypatch):
    """Counts the discrete Riccati solutions."""
    calls = []
    original = scipy.linalg.solve_discrete_are

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", counted)
    return calls


def _tables(controller: LQRController, batch: int = 1) -> tuple[np.ndarray, np.ndarray]:
    controller.reset(batch)  # builds the forward and reversing tables of every design
    return controller._gain_table, controller._reverse_gain_table


def test_the_same_design_is_solved_once_and_gives_the_same_bits(empty_cache, solves):
    first = _tables(LQRController(**SMALL))
    assert len(solves) == 2 * 3 * 4
    second = _tables(LQRController(**SMALL))
    assert len(solves) == 2 * 3 * 4  # nothing solved again
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
        assert a.tobytes() == b.tobytes()


def test_a_shared_table_equals_a_fresh_design_bit_for_bit(empty_cache, monkeypatch):
    cached = _tables(LQRController(**SMALL))
    cached = _tables(LQRController(**SMALL))
    monkeypatch.setattr(lqr_module, "_DESIGNED_TABLES", type(lqr_module._DESIGNED_TABLES)())
    fresh = _tables(LQRController(**SMALL))
    for a, b in zip(cached, fresh, strict=True):
        assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize(
    "change",
    [
        {"q_cross": 2500.0 * (1 + 2**-52)},  # one bit of one weight
        {"r_voltage": 1.0 / 100.0},
        {"grid": (3, 5)},
        {"speed_range": (0.05, 1.0)},
        {"yaw_rate_limit": 1.5},
        {"sample_time": 0.02},
        {"vehicle_params": VehicleParams(mass=21.0)},
        {"vehicle_params": VehicleParams(com_offset=0.0)},
        {"output": "twist"},
    ],
)
def test_any_change_of_the_design_designs_anew(empty_cache, solves, change):
    settings = SMALL | change
    _tables(LQRController(**SMALL))
    before = len(solves)
    changed = _tables(LQRController(**settings))
    assert len(solves) > before
    unshared = LQRController(**settings)
    unshared._design_key = lambda member, direction: None  # never shared
    for a, b in zip(changed, _tables(unshared), strict=True):
        assert a.tobytes() == b.tobytes()


def test_the_sign_of_a_zero_parameter_is_part_of_the_design(empty_cache, solves):
    _tables(LQRController(VehicleParams(com_offset=0.0), **SMALL))
    before = len(solves)
    _tables(LQRController(VehicleParams(com_offset=-0.0), **SMALL))
    assert len(solves) > before


def test_per_member_weights_share_the_tables_of_their_designs(empty_cache, solves):
    weights = np.array([400.0, 900.0, 400.0])
    per_member = _tables(LQRController(q_along=weights, **SMALL), batch=3)
    assert len(solves) == 2 * 2 * 3 * 4  # two distinct designs
    alone = _tables(LQRController(q_along=900.0, **SMALL))
    assert len(solves) == 2 * 2 * 3 * 4
    assert per_member[0][1].tobytes() == alone[0][0].tobytes()
    assert per_member[1][1].tobytes() == alone[1][0].tobytes()


def test_a_vehicle_subclass_is_never_shared(empty_cache, solves):
    class Heavier(Vehicle):
        pass

    _tables(LQRController(Heavier(), **SMALL))
    before = len(solves)
    _tables(LQRController(Heavier(), **SMALL))
    assert len(solves) == 2 * before


def test_shared_tables_are_read_only_and_the_controller_s_own_are_copies(empty_cache):
    controller = LQRController(**SMALL)
    gains, _ = _tables(controller)
    gains[...] = 0.0  # the controller's stacked copy
    again, _ = _tables(LQRController(**SMALL))
    assert np.any(again != 0.0)  # the shared table was not zeroed with it
    (shared, *_) = lqr_module._DESIGNED_TABLES.values()
    assert not shared.flags.writeable


def test_the_cache_is_bounded(empty_cache, monkeypatch):
    monkeypatch.setattr(lqr_module, "_DESIGN_CACHE_SIZE", 4)
    for weight in (100.0, 200.0, 300.0, 400.0):
        _tables(LQRController(q_along=weight, **SMALL))
    assert len(lqr_module._DESIGNED_TABLES) == 4
