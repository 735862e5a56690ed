"""A learned tracker with an online-LM correction (agvtrack.control.adaptive_tracker)."""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.control.adaptive_tracker import (
    CORRECTION_SCALES,
    AdaptiveTrackerController,
    correction_features,
    make_correction_network,
    tracking_error,
)
from agvtrack.control.base import Observation
from agvtrack.control.neural import OnlineLMSettings
from agvtrack.control.nn_tracker import NNTrackerController, feedback_features
from agvtrack.control.preview_tracker import PreviewTrackerController
from agvtrack.errors import ConfigError
from agvtrack.nn import MLP
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle, VehicleParams


def _tracker(limit=24.0):
    return NNTrackerController.from_file(voltage_limit=limit)


def _preview(limit=24.0, reference=None, saturation="steer"):
    return PreviewTrackerController.from_file(
        reference=reference, voltage_limit=limit, saturation=saturation
    )


def test_before_its_first_update_it_is_the_tracker_bit_for_bit():
    # 0.45 s = 45 samples < min_samples 50: no update yet, and the correction starts at zero
    reference = Circle(duration=0.45)
    adaptive = AdaptiveTrackerController(_tracker())
    # the adaptive controller runs the NumPy loop, so the fixed one must too for equal bits
    # (the tracker's compiled kernel agrees with it to round-off, not to the bit)
    fixed = simulate(
        Vehicle(), _tracker(), reference, pose_offset=[0.05, -0.03, 0.1], kernel="numpy"
    )
    adapted = simulate(Vehicle(), adaptive, reference, pose_offset=[0.05, -0.03, 0.1])
    np.testing.assert_array_equal(adapted.voltages, fixed.voltages)
    np.testing.assert_array_equal(adapted.state, fixed.state)
    assert adaptive.log["t"] == []


@pytest.mark.parametrize(
    ("limit", "offset", "saturation"),
    [
        # within the limit throughout
        (24.0, [0.05, -0.03, 0.1], "steer"),
        # a wide start offset against a 12 V limit: most samples clipped, so the tracker's
        # integrators hold, and they must hold on the same samples under the correction
        (12.0, [0.5, -0.3, 0.6], "clip"),
    ],
)
def test_on_nn_preview_before_its_first_update_it_is_the_tracker_bit_for_bit(
    limit, offset, saturation
):
    reference = Circle(duration=0.45)
    adaptive = AdaptiveTrackerController(_preview(limit, reference, saturation))
    fixed = simulate(
        Vehicle(),
        _preview(limit, reference, saturation),
        reference,
        pose_offset=offset,
        kernel="numpy",
    )
    adapted = simulate(Vehicle(), adaptive, reference, pose_offset=offset)
    assert (np.max(np.abs(fixed.voltages)) >= limit) == (limit == 12.0)
    np.testing.assert_array_equal(adapted.voltages, fixed.voltages)
    np.testing.assert_array_equal(adapted.state, fixed.state)
    assert adaptive.log["t"] == []
    assert adaptive.name == "nn_preview_adaptive"


def _with_common_correction(volts):
    """A correction network whose output is ``[volts, 0]`` everywhere (its output bias)."""
    net = make_correction_network()
    net.biases[1][...] = [volts, 0.0]
    return net


@pytest.mark.parametrize(("volts", "holds"), [(0.5, False), (40.0, True)])
def test_the_correction_goes_before_the_limit_and_a_cut_holds_the_tracker_integrators(volts, holds):
    # the robot 5 mm behind the reference (about 10 V per wheel from the tracker): the
    # along-track integrator runs unless held
    ref = _reference_sample(omega=0.0)
    state = np.array(
        [
            [
                ref.x - 0.005 * np.cos(ref.theta),
                ref.y - 0.005 * np.sin(ref.theta),
                ref.theta,
                ref.v,
                ref.omega,
            ]
        ]
    )
    controller = AdaptiveTrackerController(
        _preview(24.0), correction=_with_common_correction(volts)
    )
    controller.reset(1)
    alone = _preview(None)
    alone.reset(1)
    first = controller.step(Observation(0.0, state, ref))
    expected = alone.step(Observation(0.0, state, ref)) + volts
    np.testing.assert_array_equal(first, np.clip(expected, -24.0, 24.0))
    assert np.array_equal(first, expected) is not holds
    integrals = controller.tracker.integrals.copy()
    controller.step(Observation(0.01, state, ref))
    moved = not np.array_equal(controller.tracker.integrals, integrals)
    assert moved is not holds


def test_initial_correction_network_outputs_exactly_zero():
    net = make_correction_network(hidden=5, seed=3)
    x = np.random.default_rng(0).normal(size=(20, CORRECTION_SCALES.size))
    np.testing.assert_array_equal(net(x), np.zeros((20, 2)))
    assert net.layer_sizes == (4, 5, 2)


def _reference_sample(v=0.25, omega=0.1):
    sample = Circle().sample(np.array([0.0]))
    fields = {f: getattr(sample, f)[0] for f in ("t", "x", "y", "theta", "dv", "domega")}
    return type(sample)(**{**fields, "v": v, "omega": omega, "dv": 0.0, "domega": 0.0})


def test_tracking_error_signs_and_scales():
    ref = _reference_sample()
    # robot 2 cm behind the reference along its heading, 1 cm to its right, 5 mm/s slow
    th = ref.theta
    back = np.array([np.cos(th), np.sin(th)])
    left = np.array([-np.sin(th), np.cos(th)])
    pos = np.array([ref.x, ref.y]) - 0.02 * back - 0.01 * left
    state = np.array([[pos[0], pos[1], th, ref.v - 0.005, ref.omega]])
    e = tracking_error(feedback_features(state, ref))
    # e_s = e1/0.1 + (v_d − v)/0.1, e_d = e2/0.1 (reference to the left of the robot)
    np.testing.assert_allclose(e, [[0.02 / 0.1 + 0.005 / 0.1, 0.01 / 0.1]], atol=1e-12)


@pytest.mark.parametrize("tracker", [_tracker, _preview])
def test_one_update_moves_the_correction_to_the_closed_loop_error_target(tracker):
    # a constant error and a constant reference: the window targets are all g·e, and one LM
    # update (small μ, step within the limit) must bring the correction to them, whichever
    # tracker runs underneath
    settings = OnlineLMSettings(
        window=60, update_period=60, min_samples=60, target="error", error_gain=0.1, mu=1e-6
    )
    controller = AdaptiveTrackerController(tracker(None), settings)
    controller.reset(1)
    ref = _reference_sample()
    state = np.array([[ref.x - 0.01, ref.y + 0.02, ref.theta + 0.05, ref.v, ref.omega]])
    e = tracking_error(feedback_features(state, ref))
    for k in range(60):
        controller.step(Observation(0.01 * k, state, ref))
    assert len(controller.log["t"]) == 1 and controller.log["accepted"][0][0]
    psi = correction_features(ref, 1)
    correction = controller.correction.copy()
    correction.set_params(controller.theta[0])
    np.testing.assert_allclose(correction(psi), 0.1 * e, rtol=1e-3)


def test_updates_on_a_constant_error_move_the_error_down():
    # the robot behind and to the right of a straight reference, held there: the correction
    # grows along e (more common voltage, turn left), so the next step's demand moves the
    # robot toward the reference compared with the tracker alone
    settings = OnlineLMSettings(
        window=60, update_period=10, min_samples=20, target="error", error_gain=0.1
    )
    ref = _reference_sample(omega=0.0)
    th = ref.theta
    state = np.array(
        [
            [
                ref.x - 0.02 * np.cos(th) + 0.01 * np.sin(th),
                ref.y - 0.02 * np.sin(th) - 0.01 * np.cos(th),
                th,
                ref.v,
                ref.omega,
            ]
        ]
    )
    e = tracking_error(feedback_features(state, ref))
    assert np.all(e > 0)
    controller = AdaptiveTrackerController(_preview(None), settings)
    controller.reset(1)
    alone = _preview(None)
    alone.reset(1)
    for k in range(61):
        adapted = controller.step(Observation(0.01 * k, state, ref))
        fixed = alone.step(Observation(0.01 * k, state, ref))
    assert len(controller.log["t"]) >= 4
    extra = adapted - fixed
    common, differential = 0.5 * (extra[0, 0] + extra[0, 1]), 0.5 * (extra[0, 0] - extra[0, 1])
    assert common > 0 and differential > 0


def test_members_adapt_independently_as_separate_runs():
    reference = Lemniscate("bernoulli", 2.5, 40.0, duration=2.0)
    offsets = np.array([[0.05, 0.0, 0.0], [-0.02, 0.04, 0.1]])
    batch = simulate(
        Vehicle(), AdaptiveTrackerController(_tracker()), reference, pose_offset=offsets
    )
    for i in range(2):
        alone = simulate(
            Vehicle(), AdaptiveTrackerController(_tracker()), reference, pose_offset=offsets[i]
        )
        np.testing.assert_allclose(batch.state[i], alone.state[0], rtol=0, atol=1e-12)


@pytest.mark.slow
def test_adaptation_cuts_the_steady_error_of_a_heavier_plant_on_the_circle():
    # one noise-free run: 20 kg more from the start; after 25 s the adapted tracker's position
    # error is smaller than the fixed tracker's (the correction took over what the nominal
    # feed-forward misses)
    heavy = Vehicle(VehicleParams(mass=40.0, inertia=5.67))
    reference = Circle(duration=30.0)
    fixed = simulate(heavy, _tracker(), reference)
    adapted = simulate(heavy, AdaptiveTrackerController(_tracker()), reference)
    tail = slice(2500, None)
    assert np.sqrt(np.mean(adapted.position_error[0, tail] ** 2)) < np.sqrt(
        np.mean(fixed.position_error[0, tail] ** 2)
    )


def test_bad_arguments_raise_config_error():
    with pytest.raises(ConfigError, match="PreviewTrackerController"):
        AdaptiveTrackerController("nn_tracker")
    with pytest.raises(ConfigError, match="OnlineLMSettings"):
        AdaptiveTrackerController(_tracker(), settings={"window": 10})
    with pytest.raises(ConfigError, match="correction"):
        AdaptiveTrackerController(_tracker(), correction=MLP((3, 4, 2)))
    with pytest.raises(ConfigError, match="adaptive.hidden"):
        make_correction_network(0)
