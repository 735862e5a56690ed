"""Twist output and the wheel-speed loop below it: design, integral action, tracking, registry."""

from dataclasses import replace

import numpy as np
import pytest

from agvtrack.config import scenario_from_config
from agvtrack.control import make_controller
from agvtrack.control.base import Controller, Observation
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.lqr import LQRController
from agvtrack.control.pure_pursuit import PurePursuitController
from agvtrack.control.twist import (
    WHEEL_BANDWIDTH,
    TwistDrive,
    wheel_loop_gains,
    wheel_speed_model,
    wheel_speed_setpoints,
)
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import make_reference
from agvtrack.vehicle import Vehicle, VehicleParams


class ConstantTwist(Controller):
    """A twist-output law that commands the same ``[v, ω]`` at every sample (one per member)."""

    output = "twist"

    def __init__(self, twist: np.ndarray, sample_time: float = 0.01) -> None:
        self.command = np.atleast_2d(np.asarray(twist, dtype=float))
        self.sample_time = sample_time
        self.name = "constant_twist"

    def reset(self, batch_size: int) -> None:
        self.batch = batch_size

    def step(self, obs: Observation) -> np.ndarray:
        return np.broadcast_to(self.command, (obs.state.shape[0], 2)).copy()


def run_constant_twist(twist, plant=None, duration=3.0, voltage_limit=None, **drive):
    """A batch at rest under :class:`ConstantTwist` through a :class:`TwistDrive` (nominal
    model unless ``drive`` says otherwise); returns the result and the drive."""
    twist = np.atleast_2d(np.asarray(twist, dtype=float))
    controller = TwistDrive(ConstantTwist(twist), VehicleParams(), **drive)
    result = simulate(
        plant or Vehicle(),
        controller,
        make_reference("line"),
        duration=duration,
        batch_size=twist.shape[0],
        voltage_limit=voltage_limit,
        seed=None,
    )
    return result, controller


def lemniscate_rms(table):
    """Position RMS [m] on the README's ``simulate`` lemniscate at 24 V, from its start."""
    tables = {
        "controller": table,
        "reference": {"name": "lemniscate"},
        "sim": {"voltage_limit": 24.0},
    }
    result = scenario_from_config(tables).run()
    return float(np.sqrt(np.mean(result.position_error[0] ** 2)))


def test_the_wheel_speed_model_has_the_plants_time_constants_and_input_gains():
    # physics.md: τ_v = 20/13.0625 s and τ_ω = 5.25/11.1025 s, the sum and difference modes of
    # the wheels; input gains 2 k_m/(R_a r² m) and 2 L² k_m/(R_a r² (I_c + m a²)) [rad/s² per V]
    m, n = wheel_speed_model(Vehicle())
    common, differential = np.array([1.0, 1.0]) / 2, np.array([1.0, -1.0]) / 2
    assert m @ common == pytest.approx(-13.0625 / 20 * common, rel=1e-12)
    assert m @ differential == pytest.approx(-11.1025 / 5.25 * differential, rel=1e-12)
    assert n @ common == pytest.approx(2 * 0.35 / (8 * 0.01 * 20) * common, rel=1e-12)
    assert n @ differential == pytest.approx(2 * 0.36 * 0.35 / (8 * 0.01 * 5.25) * differential)


def test_inverse_kinematics_are_the_wheel_speeds_of_the_twist():
    vehicle = Vehicle()
    twist = np.array([[0.25, -0.15708], [0.0, 1.0]])
    # physics.md's circle: φ̇_R = 1.558, φ̇_L = 3.442 rad/s at v = 0.25 m/s, ω = −0.15708 rad/s
    assert wheel_speed_setpoints(vehicle, twist)[0] == pytest.approx([1.558, 3.442], abs=1e-3)
    assert wheel_speed_setpoints(vehicle, twist)[1] == pytest.approx([6.0, -6.0], rel=1e-12)


def test_the_step_response_is_the_designed_first_order_one_on_the_nominal_plant():
    # straight-line steps (ω stays 0, so the plant is exactly the linear model): each wheel's
    # speed at the samples is φ̇*(1 − e^{−ω_b t}), time constant 1/ω_b, no overshoot
    result, drive = run_constant_twist([[0.2, 0.0], [-0.05, 0.0]], feedforward=False)
    t = result.t[:-1]
    wheels = Vehicle().wheel_speeds(result.state[:, :-1])
    target = wheel_speed_setpoints(Vehicle(), drive.twist)
    designed = target[:, None, :] * (1.0 - np.exp(-WHEEL_BANDWIDTH * t))[None, :, None]
    assert np.max(np.abs(wheels - designed)) < 1e-8 * np.max(np.abs(target))
    at_tau = np.argmin(np.abs(t - 1.0 / WHEEL_BANDWIDTH))
    assert wheels[0, at_tau, 0] / target[0, 0] == pytest.approx(1 - np.exp(-1), abs=1e-8)
    assert np.all(np.abs(wheels) <= np.abs(target)[:, None, :] * (1 + 1e-12))  # no overshoot


def test_one_wheels_step_leaves_the_other_wheel_nearly_still():
    # a step of the right wheel's set-point alone: the design decouples the wheels; only the
    # second-order Coriolis terms of the centre-of-mass offset (m a ω², m a ω v) couple them
    vehicle = Vehicle()
    r, half_track = 0.1, 0.6
    twist = np.array([[r * 1.0 / 2, r * 1.0 / (2 * half_track)]])  # φ̇* = [1, 0] rad/s
    result, drive = run_constant_twist(twist, feedforward=False)
    wheels = vehicle.wheel_speeds(result.state[0, :-1])
    assert drive.setpoints[0] == pytest.approx([1.0, 0.0], abs=1e-12)
    designed = 1.0 - np.exp(-WHEEL_BANDWIDTH * result.t[:-1])
    assert np.max(np.abs(wheels[:, 0] - designed)) < 0.01
    assert np.max(np.abs(wheels[:, 1])) < 0.01


def test_the_gains_are_the_discrete_pole_placement():
    gains = wheel_loop_gains(Vehicle(), WHEEL_BANDWIDTH, 0.01)
    # closed loop of the ZOH model with the PI (state: wheel speeds, integrals):
    # φ̇_{k+1} = Φ φ̇_k + Γ (K_p (r − φ̇_k) + K_i I_k), I_{k+1} = I_k + h (r − φ̇_k)
    from scipy.linalg import expm

    block = np.zeros((4, 4))
    block[:2, :2], block[:2, 2:] = gains.plant_matrix, gains.input_matrix
    phi = expm(block * 0.01)
    transition, hold = phi[:2, :2], phi[:2, 2:]
    closed = np.block(
        [[transition - hold @ gains.kp, hold @ gains.ki], [-0.01 * np.eye(2), np.eye(2)]]
    )
    poles = np.sort(np.abs(np.linalg.eigvals(closed)))
    # two at β = e^{−ω_b h} (one per wheel), two cancelling the plant's own poles e^{λ h}
    plant_poles = np.exp(np.linalg.eigvals(gains.plant_matrix) * 0.01)
    expected = np.sort(np.r_[[np.exp(-WHEEL_BANDWIDTH * 0.01)] * 2, plant_poles])
    assert poles == pytest.approx(expected, rel=1e-6)
    # and the continuous limit K_p = ω_b N⁻¹, K_i = −ω_b N⁻¹ M as h → 0
    fine = wheel_loop_gains(Vehicle(), WHEEL_BANDWIDTH, 1e-5)
    inverse = np.linalg.inv(fine.input_matrix)
    assert fine.kp == pytest.approx(WHEEL_BANDWIDTH * inverse, rel=1e-3)
    assert fine.ki == pytest.approx(-WHEEL_BANDWIDTH * inverse @ fine.plant_matrix, rel=1e-3)


@pytest.mark.parametrize("feedforward", [True, False])
def test_integral_action_removes_the_error_of_a_motor_resistance_mismatch(feedforward):
    # the plant's motors have 30 % more resistance than the model the loop was designed on
    plant = Vehicle(VehicleParams(armature_resistance=1.3 * 8.0))
    twist = np.array([[0.3, 0.2], [0.5, -0.4]])
    result, drive = run_constant_twist(twist, plant, duration=30.0, feedforward=feedforward)
    final = result.state[:, -1, 3:5]
    assert final == pytest.approx(twist, abs=1e-6)
    # the integrators carry the mismatch (the steady voltages differ from the model's)
    integral_voltages = drive.integral @ drive.gains.ki.T
    assert np.all(np.abs(integral_voltages) > 0.1)
    nominal = Vehicle().steady_voltages(twist[:, 0], twist[:, 1])
    needed = plant.steady_voltages(twist[:, 0], twist[:, 1])
    assert np.max(np.abs(needed - nominal)) > 0.1
    assert result.voltages[:, -2] == pytest.approx(needed, abs=1e-4)


class WindingDrive(TwistDrive):
    """A TwistDrive without anti-windup (ignores the saturation it is told about)."""

    def applied(self, voltages: np.ndarray) -> None:
        pass


def test_anti_windup_at_the_voltage_limit_stops_the_overshoot():
    # a 0.6 m/s step asks for ~60 V at first (it holds at 8.96 V): clipped at 10 V for a while
    limit, speed = 10.0, 0.6
    result, _ = run_constant_twist(
        [[speed, 0.0]], duration=8.0, voltage_limit=limit, feedforward=False
    )
    v = result.state[0, :, 3]
    assert np.max(np.abs(result.voltages[0, :-1])) == pytest.approx(limit)
    assert np.max(v) < speed  # no overshoot
    # after the saturation the wheels' own slow mode (τ_v = 1.53 s, cancelled by the design
    # rather than moved) brings the last fraction in: within 0.5 % after 8 s
    assert v[-1] == pytest.approx(speed, rel=5e-3)
    winding = WindingDrive(ConstantTwist([[speed, 0.0]]), VehicleParams(), feedforward=False)
    wound = simulate(
        Vehicle(), winding, make_reference("line"), duration=8.0, voltage_limit=limit, seed=None
    )
    assert np.max(wound.state[0, :, 3]) > 1.05 * speed  # the integrator wound up: overshoot


def test_twist_kanayama_tracks_the_default_lemniscate_within_2_cm():
    table = {"name": "kanayama", "output": "twist"}
    assert isinstance(make_controller(table, VehicleParams()), TwistDrive)
    rms = lemniscate_rms(table)
    assert rms < 0.02
    # the wheel loop is what makes the twist good: without any wheel-speed feedback worth the
    # name (a bandwidth 50 times lower) the same law misses by much more
    assert lemniscate_rms(table | {"wheel_bandwidth": 0.1}) > 2 * rms


@pytest.mark.parametrize("name", ["lqr", "pure_pursuit"])
def test_twist_lqr_and_pure_pursuit_track_the_default_lemniscate(name):
    assert lemniscate_rms({"name": name, "output": "twist"}) < 0.02


def test_the_kinematic_lqr_is_the_unicycle_error_design():
    ctl = LQRController(output="twist")
    a, b = ctl.linearisation(0.25, -0.15708)
    assert a == pytest.approx(np.array([[0, -0.15708, 0], [0.15708, 0, 0.25], [0, 0, 0]]))
    assert b == pytest.approx(np.array([[-1.0, 0], [0, 0], [0, -1.0]]))
    q, r = ctl.weight_matrices()
    assert np.diag(q) == pytest.approx([400.0, 2500.0, 400.0])  # Bryson: 5 cm, 2 cm, 0.05 rad
    assert np.diag(r) == pytest.approx([100.0, 25.0])  # 0.1 m/s, 0.2 rad/s
    # the discrete closed loop is stable, and the twist is the reference's on the reference
    ad, bd = ctl.discrete_model(0.25, -0.15708)
    k = ctl.gain(0.25, -0.15708)
    assert np.max(np.abs(np.linalg.eigvals(ad - bd @ k))) < 1.0
    ctl.reset(1)
    ref = make_reference("circle").sample(3.0)
    state = np.array([[ref.x, ref.y, ref.theta, 0.0, 0.0]], dtype=float)
    twist = ctl.step(Observation(3.0, state, ref))
    assert twist[0] == pytest.approx([float(ref.v), float(ref.omega)], abs=1e-12)


def test_twist_commands_are_the_kinematic_commands_before_the_torque():
    ref = make_reference("lemniscate").sample(2.0)
    state = np.array([[ref.x + 0.03, ref.y - 0.02, ref.theta + 0.1, 0.2, 0.0]])
    obs = Observation(2.0, state, ref)
    kanayama = KanayamaController(output="twist")
    kanayama.reset(1)
    v_c, w_c, _, _ = KanayamaController().commands(obs)
    assert kanayama.step(obs)[0] == pytest.approx([v_c[0], w_c[0]], rel=1e-15)
    pursuit = PurePursuitController(output="twist")
    pursuit.reset(1)
    twist = pursuit.step(obs)
    kappa = PurePursuitController().steering(obs)
    assert twist[0, 1] == pytest.approx(kappa[0] * twist[0, 0], rel=1e-15)


def test_voltage_output_is_the_default_and_unchanged():
    reference = make_reference("lemniscate")
    for cls in (KanayamaController, LQRController, PurePursuitController):
        explicit, default = cls(output="voltage"), cls()
        assert explicit.config() == default.config()
        assert "output" not in default.config()  # run records as before
        runs = [
            simulate(Vehicle(), ctl, reference, duration=3.0, pose_offset=[0.05, -0.05, 0.1])
            for ctl in (explicit, default)
        ]
        assert np.array_equal(runs[0].state, runs[1].state)
        assert np.array_equal(runs[0].voltages, runs[1].voltages)
    for name in ("kanayama", "lqr", "pure_pursuit", "pid"):
        built = make_controller({"name": name, "output": "voltage"}, VehicleParams())
        assert not isinstance(built, TwistDrive)
        assert built.config() == make_controller({"name": name}, VehicleParams()).config()


def test_bad_output_values_and_options_are_refused_naming_the_field():
    for cls in (KanayamaController, LQRController, PurePursuitController):
        for bad in ("speed", "Twist", None, 1):
            with pytest.raises(ConfigError, match="controller.output"):
                cls(output=bad)
    for name in ("pid", "fopid", "nn", "nmpc", "open_loop"):
        with pytest.raises(ConfigError, match="controller.output") as info:
            make_controller({"name": name, "output": "twist"}, VehicleParams())
        assert "kanayama, lqr, pure_pursuit, nn_tracker, nn_preview" in info.value.allowed
    with pytest.raises(ConfigError, match="trained on voltages"):
        make_controller({"name": "nn", "output": "twist"}, VehicleParams())
    for name in ("nn_tracker", "nn_preview"):  # through SteadyStateTwist (test_twist_neural)
        for bad in ("speed", None, 1):
            with pytest.raises(ConfigError, match="controller.output"):
                make_controller({"name": name, "output": bad}, VehicleParams())
        with pytest.raises(ConfigError, match="controller.wheel_bandwidth"):
            make_controller({"name": name, "wheel_bandwidth": 5.0}, VehicleParams())
    with pytest.raises(ConfigError, match="controller.wheel_bandwidth"):
        make_controller({"name": "kanayama", "wheel_bandwidth": 5.0}, VehicleParams())
    for bad in (0.0, -1.0, float("nan"), "fast"):
        with pytest.raises(ConfigError, match="controller.wheel_bandwidth"):
            make_controller(
                {"name": "lqr", "output": "twist", "wheel_bandwidth": bad}, VehicleParams()
            )
    with pytest.raises(ConfigError, match="controller.wheel_feedforward"):
        make_controller(
            {"name": "kanayama", "output": "twist", "wheel_feedforward": 1}, VehicleParams()
        )
    # a voltage law below a TwistDrive, and a twist law where voltages belong, are refused
    with pytest.raises(ConfigError, match="controller.output"):
        TwistDrive(KanayamaController())
    with pytest.raises(ConfigError, match="controller.output"):
        simulate(Vehicle(), KanayamaController(output="twist"), make_reference("circle"))
    with pytest.raises(ConfigError, match="controller.vehicle_params"):
        TwistDrive(KanayamaController(VehicleParams(mass=np.array([20.0, 25.0])), output="twist"))


def test_the_drive_is_batch_first_and_members_are_independent():
    twists = np.array([[0.3, 0.2], [0.1, -0.5], [0.0, 0.0]])
    together, _ = run_constant_twist(twists, duration=1.0)
    for i in range(3):
        alone, _ = run_constant_twist(twists[i : i + 1], duration=1.0)
        # the same run to round-off (the plant's batched and single-member arithmetic differ
        # by an ulp); any coupling between members would show at the size of the commands
        assert np.max(np.abs(alone.state[0] - together.state[i])) < 1e-12


def test_the_benchmark_races_both_modes():
    from agvtrack.experiments.benchmark import run_benchmark
    from agvtrack.experiments.suites import EVALUATION_SUITE

    suite = (replace(EVALUATION_SUITE[0], duration=1.0, seeds=5),)
    tables = {
        "kanayama": {"name": "kanayama"},
        "kanayama_twist": {"name": "kanayama", "output": "twist"},
    }
    result = run_benchmark(tables, suite)
    metrics = result.metrics[suite[0].name]
    assert set(metrics) == set(tables)
    voltage, twist = (metrics[label]["position_rmse"] for label in tables)
    assert np.all(np.isfinite(twist)) and not np.array_equal(voltage, twist)


def test_the_benchmark_command_takes_twist_labels_with_the_tuned_gains():
    from agvtrack.app.benchmark import BenchmarkSettings, controller_tables
    from agvtrack.cli.benchmark import parse_controller_list

    names = parse_controller_list("kanayama,kanayama_twist,lqr_twist,pure_pursuit_twist")
    tables, _ = controller_tables(BenchmarkSettings(names=names, names_given=True))
    assert tables["kanayama_twist"] == tables["kanayama"] | {"output": "twist"}
    assert "output" not in tables["kanayama"]
    for label, name in (("lqr_twist", "lqr"), ("pure_pursuit_twist", "pure_pursuit")):
        assert tables[label]["name"] == name and tables[label]["output"] == "twist"
        assert isinstance(make_controller(tables[label], VehicleParams()), TwistDrive)
    untuned, _ = controller_tables(BenchmarkSettings(names=["lqr_twist"], untuned=True))
    assert untuned == {"lqr_twist": {"name": "lqr", "output": "twist"}}
    with pytest.raises(ConfigError, match="--controllers"):
        parse_controller_list("pid_twist")


def test_a_bare_twist_law_is_refused_by_the_simulator_not_run_as_volts():
    reference = make_reference("lemniscate", duration=1.0)
    for kernel in ("auto", "numpy"):
        with pytest.raises(ConfigError, match="controller.output"):
            simulate(Vehicle(), KanayamaController(output="twist"), reference, kernel=kernel)
