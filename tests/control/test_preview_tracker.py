"""The preview tracker: its inputs in closed form, integral action, anti-windup, per-member laws."""

import numpy as np
import pytest

from agvtrack.control.base import Observation
from agvtrack.control.preview_tracker import (
    FEATURE_SCALES,
    INTEGRAL_LIMIT,
    N_FEATURES,
    PREVIEW_TIMES,
    PreviewTrackerController,
    load_weights,
    make_network,
    preview_features,
    preview_window,
)
from agvtrack.errors import ConfigError, ModelFileError
from agvtrack.nn.network import MLP
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate, Line, ReferenceSample
from agvtrack.vehicle import Vehicle, VehicleParams


def _silent(hidden: int = 4, gains=(0.0, 0.0), **options) -> PreviewTrackerController:
    """The law with the network's output held at zero (feed-forward and integral terms only)."""
    net = make_network(hidden, seed=2)
    net.set_params(np.zeros(net.n_params))
    return PreviewTrackerController(net, gains, **options)


def _sample(reference, t: float) -> ReferenceSample:
    return reference.sample(np.array([t]))


def test_preview_of_a_straight_line_from_on_the_path_is_the_distance_ahead():
    line = Line(speed=0.4, duration=10.0)
    sample = _sample(line, 2.0)
    state = np.array([[sample.x[0], sample.y[0], sample.theta[0], 0.4, 0.0]])
    phi = preview_features(state, sample, preview_window(line, 2.0, sample, 1)) * FEATURE_SCALES
    ahead = phi[0, 9:].reshape(-1, 4)
    np.testing.assert_allclose(ahead[:, 0], 0.4 * PREVIEW_TIMES, atol=1e-12)
    np.testing.assert_allclose(ahead[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(ahead[:, 2], 0.4)
    np.testing.assert_allclose(phi[0, :4], 0.0, atol=1e-12)  # no error
    assert phi[0, 4] == 1.0  # forwards


def test_preview_of_a_circle_is_the_chord_in_the_robot_frame():
    circle = Circle(speed=0.3, period=30.0, clockwise=False, duration=40.0)
    radius, omega = 0.3 * 30.0 / (2 * np.pi), 2 * np.pi / 30.0
    sample = _sample(circle, 7.0)
    state = np.array([[sample.x[0], sample.y[0], sample.theta[0], 0.3, omega]])
    phi = preview_features(state, sample, preview_window(circle, 7.0, sample, 1)) * FEATURE_SCALES
    ahead = phi[0, 9:].reshape(-1, 4)
    np.testing.assert_allclose(ahead[:, 0], radius * np.sin(omega * PREVIEW_TIMES), atol=1e-12)
    np.testing.assert_allclose(
        ahead[:, 1], radius * (1 - np.cos(omega * PREVIEW_TIMES)), atol=1e-12
    )
    np.testing.assert_allclose(ahead[:, 3], omega)


def test_without_a_reference_the_arc_extrapolation_is_exact_on_a_circle():
    circle = Circle(speed=0.35, period=25.0, clockwise=True, duration=40.0)
    sample = _sample(circle, 4.0)
    state = np.array([[0.1, -0.05, 0.3, 0.2, 0.1], [0.0, 0.02, -0.1, 0.4, -0.2]])
    given = preview_features(state, sample, preview_window(circle, 4.0, sample, 2))
    extrapolated = preview_features(state, sample, preview_window(None, 4.0, sample, 2))
    np.testing.assert_allclose(extrapolated, given, atol=1e-12)


def test_feedforward_alone_holds_the_nominal_circle_from_the_exact_start():
    circle = Circle(speed=0.3, period=45.0, duration=30.0)
    start = np.array([0.0, 0.0, 0.0, 0.3, circle.omega])
    result = simulate(Vehicle(), _silent(reference=circle), circle, initial_state=start)
    assert np.max(result.position_error) < 1e-6


def test_the_law_drives_a_lemniscate_in_reverse_on_its_feedforward():
    # a reference driven backwards: negative v_d. The feed-forward holds it from the exact start
    # as it holds it forwards (the same inverse dynamics with the speed's sign).
    forward = Lemniscate(size=2.0, period=60.0, duration=15.0)
    s0 = forward.sample(np.array([0.0]))

    class Reversed(Lemniscate):
        def sample(self, t):
            s = super().sample(t)
            return ReferenceSample(
                t=s.t,
                x=s.x,
                y=s.y,
                theta=s.theta + np.pi,
                v=-s.v,
                omega=s.omega,
                dv=-s.dv,
                domega=s.domega,
            )

    backward = Reversed(size=2.0, period=60.0, duration=15.0)
    start = np.array([0.0, 0.0, s0.theta[0] + np.pi, -s0.v[0], s0.omega[0]])
    result = simulate(Vehicle(), _silent(reference=backward), backward, initial_state=start)
    assert np.max(result.position_error) < 5e-3
    assert np.all(result.state[:, 1:, 3] < 0)  # it reverses, it does not turn round


def _along_track_pd(kp: float, kv: float, gains=(0.0, 0.0), **options):
    """A network that is (to first order) ``u_s = kp·e1 − kv·(v − v_d)`` [V], ``u_d = 0``."""
    eps = 1e-3
    w1 = np.zeros((2, N_FEATURES))
    w1[0, 0], w1[1, 7] = eps, eps  # e1 / 0.1 m and (v − v_d) / 0.1 m/s
    weights = [w1, np.array([[kp * 0.1 / (10.0 * eps), -kv * 0.1 / (10.0 * eps)], [0.0, 0.0]])]
    net = MLP.from_weights(weights, [np.zeros(2), np.zeros(2)], ("tansig", "purelin"))
    return PreviewTrackerController(net, gains, **options)


def test_integral_action_removes_the_steady_error_under_a_weaker_motor():
    # Motor resistance +30 %: the nominal feed-forward is too weak and a proportional law keeps
    # the robot behind the reference by a constant distance; the integral term removes it.
    line = Line(speed=0.3, duration=40.0)
    nominal = VehicleParams()
    plant = Vehicle(nominal.replace(armature_resistance=1.3 * nominal.armature_resistance))
    start = np.array([0.0, 0.0, 0.0, 0.3, 0.0])
    runs = [
        simulate(
            plant, _along_track_pd(200.0, 50.0, gains, reference=line), line, initial_state=start
        )
        for gains in ((0.0, 0.0), (100.0, 0.0))
    ]
    late = runs[0].t >= 30.0
    proportional, integral = (r.position_error[0, late] for r in runs)
    assert np.ptp(proportional) < 0.01 * np.mean(proportional)  # a steady offset
    assert np.mean(proportional) > 1e-3
    assert np.max(integral) < 0.02 * np.mean(proportional)


def test_integrators_stop_at_the_voltage_limit_and_at_their_bound():
    controller = _silent(gains=(100.0, 50.0), voltage_limit=24.0)
    controller.reset(2)
    sample = ReferenceSample(t=0.0, x=1.0, y=0.2, theta=0.0, v=0.3, omega=0.0, dv=0.0, domega=0.0)
    state = np.zeros((2, 5))
    controller.step(Observation(0.0, state, sample))
    np.testing.assert_allclose(controller.integrals, 0.01 * np.array([[1.0, 0.2]] * 2))
    # the actuator clipped member 0's output: its integrators hold on the next sample
    applied = controller._output.copy()
    applied[0] = 0.0
    controller.applied(applied)
    before = controller.integrals.copy()
    controller.step(Observation(0.01, state, sample))
    np.testing.assert_array_equal(controller.integrals[0], before[0])
    assert np.all(controller.integrals[1] > before[1])
    # far from the path for long: each term stops at its bound, the store does not grow
    for k in range(2000):
        controller.step(Observation(0.02 + 0.01 * k, state, sample))
    terms = controller._gains * controller.integrals
    np.testing.assert_allclose(np.abs(terms), INTEGRAL_LIMIT)


def test_per_member_parameters_equal_separate_runs():
    net = make_network(4, seed=3)
    theta = np.concatenate((net.get_params(), [20.0, 5.0]))
    thetas = np.stack([theta, 0.5 * theta])
    ref = Circle(duration=3.0)
    batched = simulate(
        Vehicle(), PreviewTrackerController(net, theta=thetas, reference=ref), ref, batch_size=2
    )
    for k in range(2):
        same = simulate(
            Vehicle(),
            PreviewTrackerController(net, theta=thetas[[k, k]], reference=ref),
            ref,
            batch_size=2,
        )
        np.testing.assert_array_equal(batched.state[k], same.state[0])
    assert not np.array_equal(batched.state[0], batched.state[1])


def test_bad_networks_parameters_and_files_are_named(tmp_path):
    with pytest.raises(ConfigError, match="controller.net"):
        PreviewTrackerController(make_network(4).copy() if False else object())
    net = make_network(4)
    with pytest.raises(ConfigError, match="controller.theta"):
        PreviewTrackerController(net, theta=np.zeros(net.n_params))
    with pytest.raises(ConfigError, match="controller.gains"):
        PreviewTrackerController(net, gains=(1.0, np.nan))
    assert net.layer_sizes[0] == N_FEATURES
    with pytest.raises(ConfigError, match="controller.path"):
        load_weights(tmp_path / "missing.json")
    foreign = tmp_path / "foreign.json"
    foreign.write_text('{"schema_version": 1, "kind": "preview_tracker_weights", "hidden": 3}')
    with pytest.raises(ModelFileError, match="not a preview-tracker file"):
        load_weights(foreign)


def test_reversing_is_driving_forwards_with_the_body_turned_round():
    # A forward situation and its mirror (reference and robot turned by π, speeds negated):
    # the inputs are the same but for d, so a network blind to d gives the same differential
    # correction and the opposite common-mode one.
    net = make_network(5, seed=4)
    theta = net.get_params()
    weights, biases = net.unpack(theta)
    weights[0][:, 4] = 0.0  # blind to d
    blind = MLP.from_weights(weights, biases, ("tansig", "purelin"))
    forward = ReferenceSample(t=0.0, x=1.0, y=0.5, theta=0.3, v=0.4, omega=0.2, dv=0.0, domega=0.0)
    mirrored = ReferenceSample(
        t=0.0, x=1.0, y=0.5, theta=0.3 + np.pi, v=-0.4, omega=0.2, dv=0.0, domega=0.0
    )
    state = np.array([[0.95, 0.52, 0.25, 0.38, 0.15]])
    turned = state * [1, 1, 1, -1, 1] + [0, 0, np.pi, 0, 0]
    outputs = []
    for sample, s in ((forward, state), (mirrored, turned)):
        phi = preview_features(s, sample, preview_window(None, 0.0, sample, 1))
        controller = PreviewTrackerController(blind)
        controller.reset(1)
        outputs.append((phi, controller.feedback(phi)))
    (phi_f, out_f), (phi_r, out_r) = outputs
    np.testing.assert_allclose(np.delete(phi_r, 4, axis=1), np.delete(phi_f, 4, axis=1), atol=1e-12)
    np.testing.assert_allclose(out_r, out_f, atol=1e-12)  # the network's own output
    assert phi_f[0, 4] == 1.0 and phi_r[0, 4] == -1.0


def test_shipped_parameters_load_with_their_teacher():
    from agvtrack.control import make_controller

    net, gains, provenance = load_weights()
    assert net.layer_sizes[0] == N_FEATURES and gains.shape == (2,)
    teacher = provenance["teacher"]
    assert teacher["name"] == "nmpc" and teacher["sample_time"] == 0.01
    assert teacher["horizon"] * teacher["sample_time"] >= 1.0  # sees a second ahead
    controller = make_controller({"name": "nn_preview"}, VehicleParams())
    np.testing.assert_array_equal(controller.theta[0, -2:], gains)


def test_shipped_law_reverses_along_a_circle_from_a_start_offset():
    from agvtrack.control import make_controller

    circle = Circle(speed=0.3, period=40.0, reverse=True, duration=20.0)
    controller = make_controller(
        {"name": "nn_preview", "reference": circle, "voltage_limit": 24.0}, VehicleParams()
    )
    result = simulate(
        Vehicle(),
        controller,
        circle,
        pose_offset=np.array([0.05, -0.05, 0.05]),
        voltage_limit=24.0,
    )
    late = result.t >= 10.0
    assert np.max(result.position_error[0, late]) < 2e-3
    assert np.all(result.state[0, 100:, 3] < 0)  # it drives backwards, it does not turn round


def test_shipped_integral_action_holds_the_line_under_a_weaker_motor():
    from agvtrack.control import make_controller

    line = Line(speed=0.4, duration=30.0)
    nominal = VehicleParams()
    plant = Vehicle(nominal.replace(armature_resistance=1.3 * nominal.armature_resistance))
    late = {}
    for label in ("with", "without"):
        controller = make_controller(
            {"name": "nn_preview", "reference": line, "voltage_limit": 24.0}, nominal
        )
        if label == "without":
            theta = controller.theta.copy()
            theta[:, -2:] = 0.0
            controller = PreviewTrackerController(
                controller.net, theta=theta, reference=line, voltage_limit=24.0
            )
        result = simulate(plant, controller, line, voltage_limit=24.0)
        late[label] = np.mean(result.position_error[0, result.t >= 20.0])
    assert late["with"] < 0.2 * late["without"]


def test_near_the_limit_a_saturated_demand_keeps_its_steering_and_gives_up_speed():
    controller = _silent(voltage_limit=24.0)
    demand = np.array([[25.0, 21.0], [25.0, 21.0], [23.5, 22.0], [30.0, -30.0]])
    feedforward = np.array([[22.0, 22.0], [10.0, 10.0], [22.0, 22.0], [22.0, 22.0]])
    voltages, held = controller.limit_voltages(demand, controller.near_limit(feedforward))
    # 1 V of margin: u_d = 2 V kept, u_s = 23 V cut to 22 V
    np.testing.assert_array_equal(voltages[0], [24.0, 20.0])
    np.testing.assert_array_equal(held[0], [True, False])
    # 14 V of margin: each wheel clipped, both integrators hold
    np.testing.assert_array_equal(voltages[1], [24.0, 21.0])
    np.testing.assert_array_equal(held[1], [True, True])
    # within the limit: the demand itself, bit for bit, nothing held
    assert voltages[2].tobytes() == demand[2].tobytes()
    np.testing.assert_array_equal(held[2], [False, False])
    # the steering alone beyond the limit: u_d cut to V, u_s to zero, both hold
    np.testing.assert_array_equal(voltages[3], [24.0, -24.0])
    np.testing.assert_array_equal(held[3], [True, True])
    clip = _silent(voltage_limit=24.0, saturation="clip")
    voltages, held = clip.limit_voltages(demand, clip.near_limit(feedforward))
    np.testing.assert_array_equal(voltages, np.clip(demand, -24.0, 24.0))
    np.testing.assert_array_equal(held, np.array([[True] * 2, [True] * 2, [False] * 2, [True] * 2]))
    with pytest.raises(ConfigError, match="controller.saturation"):
        _silent(voltage_limit=24.0, saturation="priority")


def test_away_from_the_limit_keeping_the_steering_changes_no_bit():
    from agvtrack.control import make_controller

    lemniscate = Lemniscate(duration=20.0)
    runs = {}
    for mode in ("steer", "clip"):
        controller = make_controller(
            {
                "name": "nn_preview",
                "reference": lemniscate,
                "voltage_limit": 24.0,
                "saturation": mode,
            },
            VehicleParams(),
        )
        runs[mode] = simulate(
            Vehicle(),
            controller,
            lemniscate,
            pose_offset=np.array([0.1, -0.1, 0.2]),
            voltage_limit=24.0,
        )
    assert np.max(np.abs(runs["clip"].voltages)) == 24.0  # the start transient saturates
    np.testing.assert_array_equal(runs["steer"].state, runs["clip"].state)


def test_behind_a_reference_that_needs_nearly_all_the_voltage_it_slows_instead_of_leaving():
    from agvtrack.control import make_controller

    # 1.2 m/s on a 7.64 m circle: 22.9 V in steady state, 1.1 V below the limit
    circle = Circle(speed=1.2, period=40.0, clockwise=False, duration=40.0)
    path = {}
    for mode in ("steer", "clip"):
        controller = make_controller(
            {"name": "nn_preview", "reference": circle, "voltage_limit": 24.0, "saturation": mode},
            VehicleParams(),
        )
        result = simulate(
            Vehicle(),
            controller,
            circle,
            pose_offset=np.array([-0.3, 0.0, 0.0]),
            voltage_limit=24.0,
        )
        curve = np.stack((result.reference.x, result.reference.y), axis=-1)
        xy = result.state[0, ::10, :2]
        path[mode] = np.min(np.linalg.norm(xy[:, None, :] - curve[None, :, :], axis=-1), axis=1)
        if mode == "steer":
            assert result.position_error[0, -1] < 0.01  # it has caught up by the end
    assert np.max(path["steer"]) < 0.3
    assert path["clip"][-1] > 5.0  # clipping each wheel loses the steering and the curve


def test_the_law_descriptor_holds_every_parameter_per_member_and_is_frozen():
    import dataclasses

    net = make_network(4, seed=3)
    theta = np.concatenate((net.get_params(), [20.0, 5.0]))
    ref = Circle(duration=3.0)
    controller = PreviewTrackerController(
        net, theta=np.stack([theta, 0.5 * theta]), reference=ref, voltage_limit=24.0
    )
    law = controller.law()
    assert law.version == PreviewTrackerController.KERNEL_LAW
    assert law.layer_sizes == (N_FEATURES, 4, 2)
    np.testing.assert_array_equal(law.weights, [theta[:-2], 0.5 * theta[:-2]])
    np.testing.assert_array_equal(law.integral_gains, [[20.0, 5.0], [10.0, 2.5]])
    assert law.integral_limit == INTEGRAL_LIMIT
    np.testing.assert_array_equal(law.feature_scales, FEATURE_SCALES)
    np.testing.assert_array_equal(law.preview_times, PREVIEW_TIMES)
    assert law.reference is controller.reference
    assert (law.voltage_limit, law.sample_time, law.output_scale) == (24.0, 0.01, 10.0)
    assert law.model is controller.vehicle
    with pytest.raises(dataclasses.FrozenInstanceError):
        law.voltage_limit = 12.0  # type: ignore[misc]
    # the descriptor is a copy: changing it does not change the controller
    law.weights[:] = 0.0
    assert np.array_equal(controller.theta[0], theta)


def test_both_neural_trackers_run_the_one_feedback_network():
    from agvtrack.control.nn_tracker import member_layers, network_feedback

    net = make_network(4, seed=5)
    thetas = net.get_params() * np.array([[1.0], [0.5]])
    controller = PreviewTrackerController(net, theta=np.c_[thetas, np.zeros((2, 2))])
    controller.reset(2)
    phi = np.random.default_rng(0).normal(size=(2, N_FEATURES))
    expected = np.stack(
        [10.0 * net.forward_normalized(phi[k : k + 1], thetas[k])[0] for k in range(2)]
    )
    np.testing.assert_allclose(controller.feedback(phi), expected, rtol=1e-13)
    np.testing.assert_array_equal(
        controller.feedback(phi), network_feedback(member_layers(net, thetas), phi)
    )


def test_without_a_limit_of_its_own_an_actuator_clip_holds_the_integrators_one_sample():
    # the actuator's notification holds the integrators on the next sample only: later
    # samples that were not clipped integrate again
    controller = _silent(gains=(100.0, 50.0))
    controller.reset(1)
    sample = ReferenceSample(t=0.0, x=1.0, y=0.2, theta=0.0, v=0.3, omega=0.0, dv=0.0, domega=0.0)
    state = np.zeros((1, 5))
    controller.step(Observation(0.0, state, sample))
    controller.applied(np.zeros((1, 2)))  # clipped by the actuator
    held = controller.integrals.copy()
    controller.step(Observation(0.01, state, sample))
    np.testing.assert_array_equal(controller.integrals, held)
    controller.step(Observation(0.02, state, sample))
    np.testing.assert_allclose(controller.integrals, held + 0.01 * np.array([[1.0, 0.2]]))
