"""A voltage law's command as the twist its voltages hold at steady state (SteadyStateTwist):
the inverse of steady_voltages, and the neural trackers driving a TwistDrive through it."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.control import make_controller
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.twist import SteadyStateTwist, SteadyTwistMap, TwistDrive, steady_twist
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Lemniscate
from agvtrack.vehicle import Vehicle, VehicleParams


@pytest.mark.parametrize("params", [VehicleParams(), VehicleParams().replace(com_offset=0.4)])
def test_steady_twist_inverts_steady_voltages(params):
    vehicle = Vehicle(params)
    rng = np.random.default_rng(5)
    twist = np.c_[rng.uniform(-0.8, 0.8, 200), rng.uniform(-1.5, 1.5, 200)]
    voltages = vehicle.steady_voltages(twist[:, 0], twist[:, 1])
    assert np.max(np.abs(voltages)) > 10.0  # a range of commands, not only small ones
    np.testing.assert_allclose(steady_twist(vehicle, voltages), twist, rtol=0.0, atol=1e-10)


def test_steady_state_twist_takes_a_voltage_law_only():
    with pytest.raises(ConfigError, match="controller.output"):
        SteadyStateTwist(KanayamaController(output="twist"))
    drive = TwistDrive(SteadyStateTwist(KanayamaController()))
    assert drive.planner.output == "twist" and drive.name == "kanayama_twist"


def _rms_mm(controller) -> float:
    """Position RMS [mm] on the README lemniscate (60 s, at rest on the reference, 24 V)."""
    result = simulate(Vehicle(), controller, Lemniscate(), duration=60.0, voltage_limit=24.0,
                      kernel="numpy")  # fmt: skip
    assert not np.any(result.diverged)
    return 1e3 * float(np.sqrt(np.mean(np.asarray(result.position_error)[0] ** 2)))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nn_tracker", "nn_preview"])
def test_a_neural_tracker_through_its_steady_twist_tracks_as_in_voltage_mode(name):
    """Measured (docs/twist.md): nn_tracker 3.50 mm in voltage mode, 3.54 mm through a
    TwistDrive (3.53 mm without its feed-forward); nn_preview 3.48, 3.47 and 3.46 mm."""
    voltage = _rms_mm(make_controller({"name": name}, None))
    for feedforward in (True, False):
        twist = _rms_mm(
            TwistDrive(SteadyStateTwist(make_controller({"name": name}, None)),
                       feedforward=feedforward)  # fmt: skip
        )
        print(f"{name}: voltage {voltage:.2f} mm, twist (feed-forward {feedforward}) "
              f"{twist:.2f} mm")  # fmt: skip
        assert twist <= 1.05 * voltage and twist < 5.0


@pytest.mark.parametrize("params", [VehicleParams(), VehicleParams().replace(com_offset=0.4)])
def test_steady_twist_is_the_exact_inverse_on_the_motors_range(params):
    """The closed form (SteadyTwistMap) against the model, on every voltage pair of a 24 V
    limit, and the same bits whatever batch a member is in."""
    vehicle = Vehicle(params)
    rng = np.random.default_rng(11)
    voltages = rng.uniform(-24.0, 24.0, (400, 2))
    voltages[:4] = [[24.0, 24.0], [-24.0, -24.0], [24.0, -24.0], [0.0, 0.0]]
    twist = steady_twist(vehicle, voltages)
    np.testing.assert_allclose(
        vehicle.steady_voltages(twist[:, 0], twist[:, 1]), voltages, rtol=0.0, atol=1e-12
    )
    assert np.array_equal(twist[3], [0.0, 0.0])
    for i in (0, 1, 17):
        assert np.array_equal(steady_twist(vehicle, voltages[i : i + 1])[0], twist[i])


def test_steady_twist_branches_linear_cardano_and_no_unique_state():
    # without a centre-of-mass offset the map is linear: the steady voltages are
    centred = Vehicle(VehicleParams().replace(com_offset=0.0))
    assert SteadyTwistMap.of(centred).cubic == 0.0
    twist = np.array([[0.4, -0.7], [-0.2, 1.1]])
    back = steady_twist(centred, centred.steady_voltages(twist[:, 0], twist[:, 1]))
    np.testing.assert_allclose(back, twist, rtol=0.0, atol=1e-14)
    # far in reverse (E_R + E_L below -αβ/μ) the cubic is no longer monotone: where its root
    # is still the only one it is found; where three yaw rates hold the voltages, the middle
    # one (nearest zero: straight motion for equal voltages)
    vehicle = Vehicle(VehicleParams().replace(com_offset=0.4))
    m = SteadyTwistMap.of(vehicle)
    threshold = -m.beta / m.mu_over_alpha  # [V] of E_R + E_L
    assert -48.0 < threshold < -40.0
    single = np.array([[-1.2, 0.9], [-1.0, -1.4], [-0.9, 1.3]])
    volts = vehicle.steady_voltages(single[:, 0], single[:, 1])
    assert np.all(volts.sum(axis=1) < threshold)
    np.testing.assert_allclose(steady_twist(vehicle, volts), single, rtol=0.0, atol=1e-12)
    for twist in ([-1.5, 0.0], [-1.5, 0.05]):  # three steady states: the middle one
        volts = vehicle.steady_voltages(*twist)[None]
        back = steady_twist(vehicle, volts)
        np.testing.assert_allclose(back[0], twist, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(vehicle.steady_voltages(*back[0]), volts[0], atol=1e-12)
    # the three roots of c ω³ + q ω = D there, against numpy's: the middle one is returned
    volts = np.array([[-40.0 + 1e-3, -40.0 - 1e-3]])
    stiffness = m.beta + m.mu_over_alpha * volts.sum()
    roots = np.sort(np.roots([m.cubic, 0.0, stiffness, -(volts[0, 0] - volts[0, 1])]).real)
    assert steady_twist(vehicle, volts)[0, 1] == pytest.approx(roots[1], abs=1e-12)


@pytest.mark.parametrize("name", ["nn_tracker", "nn_preview"])
def test_the_twist_table_of_a_neural_tracker_is_its_steady_twist_in_a_wheel_loop(name):
    """``output = "twist"`` builds TwistDrive(SteadyStateTwist(law)); its closed loop is the
    hand-built one bit for bit, and the wheel options reach the drive."""
    built = make_controller({"name": name, "output": "twist"}, None)
    assert isinstance(built, TwistDrive) and isinstance(built.planner, SteadyStateTwist)
    assert built.name == f"{name}_twist" and built.feedforward
    assert built.gains.bandwidth == 5.0
    by_hand = TwistDrive(SteadyStateTwist(make_controller({"name": name}, None)))
    runs = [
        simulate(Vehicle(), ctl, Lemniscate(), duration=4.0, voltage_limit=24.0,
                 pose_offset=np.array([0.05, -0.04, 0.1]), kernel="numpy")  # fmt: skip
        for ctl in (built, by_hand)
    ]
    assert np.array_equal(runs[0].state, runs[1].state)
    assert np.array_equal(runs[0].voltages, runs[1].voltages)
    tuned = make_controller(
        {"name": name, "output": "twist", "wheel_bandwidth": 8.0, "wheel_feedforward": False},
        None,
    )
    assert tuned.gains.bandwidth == 8.0 and not tuned.feedforward
    voltage = make_controller({"name": name, "output": "voltage"}, None)
    assert voltage.config() == make_controller({"name": name}, None).config()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nn_tracker", "nn_preview"])
def test_a_twist_neural_tracker_from_its_table_tracks_the_lemniscate_within_2_cm(name):
    from agvtrack.config import scenario_from_config

    tables = {
        "controller": {"name": name, "output": "twist"},
        "reference": {"name": "lemniscate"},
        "sim": {"voltage_limit": 24.0},
    }
    result = scenario_from_config(tables).run()
    rms = float(np.sqrt(np.mean(np.asarray(result.position_error)[0] ** 2)))
    print(f"{name}, output = 'twist': lemniscate RMS {1e3 * rms:.2f} mm")
    assert rms < 0.02
