"""A voltage law's command as the twist its voltages hold at steady state (SteadyStateTwist):
the inverse of steady_voltages, and the neural trackers driving a TwistDrive through it."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.control import make_controller
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.twist import SteadyStateTwist, TwistDrive, steady_twist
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
