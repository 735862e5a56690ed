"""The closed-loop simulator against independent references and exact steady states."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agvtrack.control.base import Controller, Observation
from agvtrack.control.open_loop import OpenLoopController
from agvtrack.control.pid import PIDController
from agvtrack.errors import ConfigError, SimulationDiverged
from agvtrack.sim import SimResult, simulate
from agvtrack.trajectory import Circle, Line
from agvtrack.vehicle import Vehicle, VehicleParams

# Piecewise-constant open-loop profile [E_R, E_L] [V], switching every 10 s.
PROFILE = np.array([[6.0, 6.0], [8.0, 3.0], [2.0, 9.0], [-3.0, 5.0]])


def profile(t: float) -> np.ndarray:
    return PROFILE[min(int(t // 10.0), len(PROFILE) - 1)]


def reference_trajectory(vehicle: Vehicle, t_eval: np.ndarray) -> np.ndarray:
    """Tight solve_ivp solution of the open-loop profile, segment by segment."""
    state = np.zeros(vehicle.n_states)
    pieces = []
    for k, voltages in enumerate(PROFILE):
        start, stop = 10.0 * k, 10.0 * (k + 1)
        mask = (t_eval >= start - 1e-12) & (t_eval < stop - 1e-12)
        if k == len(PROFILE) - 1:
            mask = t_eval >= start - 1e-12
        sol = solve_ivp(
            lambda _t, s, e=voltages: vehicle.derivative(s, e),
            (start, stop),
            state,
            method="DOP853",
            rtol=1e-12,
            atol=1e-14,
            dense_output=True,
        )
        pieces.append(sol.sol(t_eval[mask]).T)
        state = sol.y[:, -1]
    return np.concatenate(pieces)


@pytest.mark.slow
@pytest.mark.parametrize(("inductance", "dt", "tol"), [(0.0, 0.01, 5e-10), (0.05, 0.005, 2e-7)])
def test_rk4_matches_solve_ivp_to_fourth_order(inductance: float, dt: float, tol: float) -> None:
    """The default step for the paper's plant; a step below L_a/R_a for an inductive motor.

    RK4's global error on a stable linear mode exp(-lam t) is about T lam (h lam)^4 / 120 of the
    state. Mechanical mode lam = 1/1.53 s^-1 at h = 10 ms over 40 s: ~3e-10 m (measured 9e-11).
    The inductive motor's electrical mode lam = R_a/L_a = 160 s^-1 at h = 5 ms has h lam = 0.8
    and dominates (measured 2.5e-8 m in position, 5.7e-8 rad in heading).
    """
    vehicle = Vehicle(VehicleParams(armature_inductance=inductance))
    controller = OpenLoopController(profile)
    result = simulate(vehicle, controller, Line(duration=40.0), dt=dt)
    expected = reference_trajectory(vehicle, result.t)
    position_error = np.hypot(*(result.state[0, :, :2] - expected[:, :2]).T)
    assert position_error.max() < tol
    assert np.abs(result.state[0, :, 2] - expected[:, 2]).max() < tol


def test_steady_voltages_hold_the_papers_circle() -> None:
    vehicle = Vehicle()
    circle = Circle()
    omega = -2 * np.pi / 40
    voltages = vehicle.steady_voltages(0.25, omega)
    start = vehicle.initial_state(v=0.25, omega=omega)
    result = simulate(vehicle, OpenLoopController(voltages), circle, initial_state=start)
    x, y, _, v, w = result.state[0].T
    radius = 0.25 * 40 / (2 * np.pi)
    assert np.abs(np.hypot(x, y + radius) - radius).max() < 1e-9
    assert np.abs(v - 0.25).max() < 1e-12
    assert np.abs(w - omega).max() < 1e-12
    assert np.abs(result.position_error).max() < 1e-9
    # heading error stays continuous through t = 20 s, where θ_d passes −π
    assert np.abs(np.diff(result.heading_error[0])).max() < 1e-9


class _WrappedHeadingObserver(Controller):
    """Records the heading error the loop sees when θ is reported wrapped to (−π, π]."""

    sample_time = 0.01

    def __init__(self, voltages: np.ndarray) -> None:
        self.voltages = voltages
        self.errors: list[float] = []

    def reset(self, batch_size: int) -> None:
        self.errors.clear()

    def step(self, obs: Observation) -> np.ndarray:
        from agvtrack.metrics import heading_error

        wrapped = np.angle(np.exp(1j * obs.state[:, 2]))
        self.errors.append(float(heading_error(obs.reference.theta, wrapped)[0]))
        return np.tile(self.voltages, (obs.state.shape[0], 1))


@pytest.mark.slow
def test_heading_error_does_not_jump_at_twenty_seconds_when_theta_is_wrapped() -> None:
    vehicle = Vehicle()
    omega = -2 * np.pi / 40
    observer = _WrappedHeadingObserver(vehicle.steady_voltages(0.25, omega))
    simulate(vehicle, observer, Circle(), initial_state=vehicle.initial_state(v=0.25, omega=omega))
    assert np.abs(observer.errors).max() < 1e-9


def test_load_torque_lowers_the_steady_speed_as_physics_says() -> None:
    params = VehicleParams()
    vehicle = Vehicle(params)
    load, e = 0.2, 12.0
    result = simulate(
        vehicle, OpenLoopController([e, e]), Line(duration=30.0), load_torque=[load, load]
    )
    km_ra = params.torque_constant / params.armature_resistance
    r = params.wheel_radius
    expected = (2 * km_ra * e / r - 2 * load / r) / (
        params.friction_linear + 2 * km_ra * params.backemf_constant / r**2
    )
    assert result.state[0, -1, 3] == pytest.approx(expected, rel=1e-6)
    assert np.abs(result.state[0, :, 4]).max() < 1e-12


def test_batch_members_equal_separate_runs() -> None:
    vehicle = Vehicle()
    offsets = np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 0.3], [-0.3, 0.1, -0.5]])
    controller = OpenLoopController(profile)
    batch = simulate(vehicle, controller, Circle(duration=5.0), pose_offset=offsets)
    assert batch.state.shape == (3, 501, 5)
    for i, offset in enumerate(offsets):
        single = simulate(vehicle, controller, Circle(duration=5.0), pose_offset=offset)
        np.testing.assert_allclose(batch.state[i], single.state[0], rtol=0, atol=1e-12)


def test_zero_order_hold_at_the_controller_period() -> None:
    controller = OpenLoopController(lambda t: [t, -t], sample_time=0.05)
    result = simulate(Vehicle(), controller, Line(duration=1.0))
    held = result.voltages[0, :-1, 0]
    np.testing.assert_allclose(held, np.floor(result.t[:-1] / 0.05 + 1e-9) * 0.05, atol=1e-12)
    with pytest.raises(ConfigError, match="controller.sample_time"):
        simulate(Vehicle(), OpenLoopController([1, 1], sample_time=0.015), Line(), dt=0.01)


def test_a_step_too_long_for_the_armature_time_constant_is_refused() -> None:
    vehicle = Vehicle(VehicleParams(armature_inductance=1e-3))  # L_a/R_a = 0.125 ms
    with pytest.raises(
        ConfigError, match=r"sim.dt: got 0.01; expected a step below 2.5 L_a/R_a = 0.000313 s"
    ):
        simulate(vehicle, OpenLoopController([1.0, 1.0]), Line(duration=1.0))


def test_voltage_limit_saturates_the_actuator() -> None:
    result = simulate(
        Vehicle(), OpenLoopController([30.0, -40.0]), Line(duration=1.0), voltage_limit=24.0
    )
    np.testing.assert_array_equal(result.voltages[0, 0], [24.0, -24.0])


def test_measurement_noise_is_seeded_and_does_not_touch_the_plant() -> None:
    class Echo(Controller):
        sample_time = 0.01

        def reset(self, batch_size: int) -> None:
            self.seen: list[np.ndarray] = []

        def step(self, obs: Observation) -> np.ndarray:
            self.seen.append(obs.state.copy())
            return np.zeros((obs.state.shape[0], 2))

    noise = np.array([0.01, 0.01, 0.02, 0.0, 0.0])
    runs = []
    for _ in range(2):
        echo = Echo()
        result = simulate(Vehicle(), echo, Line(duration=1.0), measurement_noise=noise, seed=7)
        runs.append(np.array(echo.seen))
        np.testing.assert_array_equal(result.state[0], 0.0)  # at rest, zero voltage
    np.testing.assert_array_equal(runs[0], runs[1])
    measured = runs[0][:, 0, :]
    assert measured[:, 0].std() == pytest.approx(0.01, rel=0.2)
    np.testing.assert_array_equal(measured[:, 3:], 0.0)


class _Recorder(Controller):
    """Zero voltages; records every measured state it is given."""

    sample_time = 0.01

    def reset(self, batch_size: int) -> None:
        self.seen: list[np.ndarray] = []

    def step(self, obs: Observation) -> np.ndarray:
        self.seen.append(obs.state.copy())
        return np.zeros((obs.state.shape[0], 2))


@pytest.mark.parametrize("common", [False, True])
def test_noise_draws_follow_the_documented_stream(common: bool) -> None:
    # independent reconstruction from numpy's generator: by default one (B, n) draw per sample
    # (the behaviour before common_noise existed), with common_noise one (n,) draw broadcast
    noise = np.array([0.01, 0.02, 0.003, 0.004, 0.005])
    recorder = _Recorder()
    simulate(
        Vehicle(),
        recorder,
        Line(duration=0.5),
        batch_size=3,
        measurement_noise=noise,
        common_noise=common,
        seed=11,
    )
    rng = np.random.default_rng(11)
    shape = (5,) if common else (3, 5)
    expected = [np.zeros((3, 5)) + noise * rng.standard_normal(shape) for _ in recorder.seen]
    np.testing.assert_array_equal(np.array(recorder.seen), np.array(expected))
    first = recorder.seen[0]
    assert np.all(first[1:] == first[0]) if common else np.all(first[1:] != first[0])


def test_a_noise_series_is_what_each_member_measures_on_top_of_its_state() -> None:
    # zero voltages from rest: the state stays the start pose, so what the controller sees is
    # that pose plus the series' row of its member and sample, exactly
    series = np.random.default_rng(2).standard_normal((3, 60, 5)) * 0.01
    recorder = _Recorder()
    result = simulate(
        Vehicle(), recorder, Line(duration=0.5), batch_size=3, measurement_noise_series=series
    )
    seen = np.array(recorder.seen)  # (samples, B, n)
    assert seen.shape == (50, 3, 5) and result.info["measurement_noise_series"]
    np.testing.assert_array_equal(
        seen, result.state[:, :50].swapaxes(0, 1) + series[:, :50].swapaxes(0, 1)
    )
    np.testing.assert_array_equal(result.state[:, -1], result.state[:, 0])  # the plant untouched


@pytest.mark.parametrize(
    ("series", "extra", "match"),
    [
        (np.zeros((2, 50, 5)), {}, r"shape \(3, n, 5\)"),
        (np.zeros((3, 49, 5)), {}, "at least 50 samples"),
        (np.zeros((3, 50, 4)), {}, r"shape \(3, n, 5\)"),
        (np.full((3, 50, 5), np.nan), {}, "nan at index"),
        (np.zeros((3, 50, 5)), {"measurement_noise": [0.0] * 5}, "not together"),
    ],
)
def test_a_bad_noise_series_is_refused_naming_the_field(series, extra, match) -> None:
    with pytest.raises(ConfigError, match="sim.measurement_noise_series") as info:
        simulate(
            Vehicle(),
            _Recorder(),
            Line(duration=0.5),
            batch_size=3,
            measurement_noise_series=series,
            **extra,
        )
    assert info.match(match)


def test_common_noise_gives_equal_controllers_identical_runs() -> None:
    noise = [0.0, 0.0, 0.002, 0.002, 0.0]
    kwargs = {"batch_size": 3, "measurement_noise": noise, "seed": 4, "duration": 3.0}
    shared = simulate(
        Vehicle(), PIDController.default("mixer"), Circle(), common_noise=True, **kwargs
    )
    for member in (1, 2):
        np.testing.assert_array_equal(shared.state[member], shared.state[0])
        np.testing.assert_array_equal(shared.voltages[member], shared.voltages[0])
    # ... and a lone member sees the same realisation as the batch
    alone = simulate(
        Vehicle(),
        PIDController.default("mixer"),
        Circle(),
        common_noise=True,
        **(kwargs | {"batch_size": 1}),
    )
    np.testing.assert_array_equal(alone.voltages[0], shared.voltages[0])
    # by default every member has its own noise, so the same controller gives different runs
    own = simulate(Vehicle(), PIDController.default("mixer"), Circle(), **kwargs)
    assert not np.array_equal(own.voltages[1], own.voltages[0])


class _Exploding(Controller):
    sample_time = 0.01

    def reset(self, batch_size: int) -> None:
        self.batch = batch_size

    def step(self, obs: Observation) -> np.ndarray:
        voltages = np.zeros((self.batch, 2))
        if obs.t >= 0.5:
            voltages[1] = np.nan
        return voltages


def test_divergence_is_detected_and_reported() -> None:
    with pytest.raises(SimulationDiverged, match=r"t = 0.51 s in batch member 1: non-finite"):
        simulate(Vehicle(), _Exploding(), Line(duration=2.0), batch_size=3)
    flagged = simulate(
        Vehicle(), _Exploding(), Line(duration=2.0), batch_size=3, on_divergence="flag"
    )
    np.testing.assert_array_equal(flagged.diverged, [False, True, False])
    assert np.all(np.isfinite(flagged.state))


def test_flagged_member_stays_frozen_after_divergence() -> None:
    # member 1 is driven at 2 kV: its speed passes the bound of 50 while it moves fast, so a
    # plant that kept integrating it (under zero volts) would coast on and keep changing state
    drive = OpenLoopController(np.array([[6.0, 6.0], [2000.0, 2000.0]]))
    result = simulate(
        Vehicle(), drive, Line(duration=5.0), batch_size=2, state_bound=50.0, on_divergence="flag"
    )
    np.testing.assert_array_equal(result.diverged, [False, True])
    moving = np.any(np.diff(result.state[1], axis=0) != 0.0, axis=1)
    frozen_from = int(np.flatnonzero(moving)[-1]) + 1
    assert frozen_from < result.t.size // 2  # it diverged in the first half of the run
    assert result.state[1, frozen_from, 3] > 40.0  # and was frozen while moving fast
    assert np.all(np.abs(result.state[1]) <= 50.0)


def test_result_round_trips_through_npz_and_csv(tmp_path) -> None:
    result = simulate(Vehicle(), OpenLoopController([5.0, 4.0]), Circle(duration=2.0))
    loaded = SimResult.load(result.save(tmp_path / "run.npz"))
    np.testing.assert_array_equal(loaded.state, result.state)
    np.testing.assert_array_equal(loaded.reference.theta, result.reference.theta)
    lines = result.to_csv(tmp_path / "run.csv").read_text().splitlines()
    assert lines[0].split(",")[:6] == ["t", "x", "y", "theta", "v", "omega"]
    assert len(lines) == 1 + result.t.size
    # the CSV holds every value to 10 significant digits, read back as written
    table = np.loadtxt(tmp_path / "run.csv", delimiter=",", skiprows=1)
    n = result.state.shape[-1]
    np.testing.assert_allclose(table[:, 1 : 1 + n], result.state[0], rtol=1e-9, atol=1e-300)
    assert lines[1].split(",")[1] == f"{result.state[0, 0, 0]:.10g}"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"dt": -0.01}, "sim.dt"),
        ({"duration": float("nan")}, "sim.duration"),
        ({"pose_offset": [0.0, 1.0]}, "sim.pose_offset"),
        ({"measurement_noise": [0.1] * 4}, "sim.measurement_noise"),
        ({"voltage_limit": 0.0}, "sim.voltage_limit"),
        ({"common_noise": "yes"}, "sim.common_noise"),
    ],
)
def test_bad_settings_are_rejected_by_name(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        simulate(Vehicle(), OpenLoopController([1.0, 1.0]), Line(duration=1.0), **kwargs)


def test_array_parameters_apply_per_member_to_the_recorded_currents() -> None:
    """B == T on purpose: parameters spread over time instead of members would go unnoticed."""
    resistance = np.array([6.0, 8.0, 10.0, 12.0])
    params = VehicleParams(armature_resistance=resistance, torque_constant=0.35)
    controller = OpenLoopController([6.0, 4.0])
    batch = simulate(Vehicle(params), controller, Line(duration=0.03), batch_size=4)
    assert batch.t.size == 4
    for i, r in enumerate(resistance):
        single = simulate(
            Vehicle(VehicleParams(armature_resistance=r)), controller, Line(duration=0.03)
        )
        np.testing.assert_allclose(batch.state[i], single.state[0], rtol=0, atol=1e-14)
        np.testing.assert_allclose(batch.currents[i], single.currents[0], rtol=0, atol=1e-14)


def test_batch_size_follows_array_parameters_and_mismatches_are_named() -> None:
    params = VehicleParams(mass=np.array([18.0, 20.0, 22.0]))
    result = simulate(Vehicle(params), OpenLoopController([6.0, 6.0]), Line(duration=0.5))
    assert result.state.shape[0] == 3
    assert result.state[0, -1, 3] > result.state[2, -1, 3]  # the lighter vehicle is faster
    with pytest.raises(ConfigError, match=r"vehicle parameters: got 'arrays of shape \(3,\)'"):
        simulate(Vehicle(params), OpenLoopController([6.0, 6.0]), Line(), batch_size=2)


def test_a_duration_that_is_not_a_whole_number_of_steps_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"sim.duration: got 0.015; expected a whole number"):
        simulate(Vehicle(), OpenLoopController([1.0, 1.0]), Line(), duration=0.015)
