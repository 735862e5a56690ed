"""Tests of agvtrack.control.mpc: the CasADi model against Vehicle.derivative, the prediction
against the simulator, tracking within the voltage bounds, warm starts and the solve records."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

# slow: nonlinear MPC solves (CasADi/IPOPT) over whole runs
pytestmark = pytest.mark.slow

pytest.importorskip("casadi")

from agvtrack.control import make_controller  # noqa: E402
from agvtrack.control.base import Controller, Observation  # noqa: E402
from agvtrack.control.mpc import (  # noqa: E402
    NMPCController,
    import_casadi,
    model_coefficients,
    model_derivative,
)
from agvtrack.errors import ConfigError  # noqa: E402
from agvtrack.sim import simulate  # noqa: E402
from agvtrack.trajectory import Circle, Line  # noqa: E402
from agvtrack.vehicle import Vehicle, VehicleParams  # noqa: E402

MODELS = {
    "paper": VehicleParams(),
    "inductance": VehicleParams(armature_inductance=0.02),
    "rotor+friction+gear": VehicleParams(rotor_inertia=1e-4, motor_friction=0.01, gear_ratio=5.0),
    "full-track": VehicleParams(track_reading="full", com_offset=-0.1),
    "all": VehicleParams(
        armature_inductance=0.005, rotor_inertia=2e-4, motor_friction=0.02, gear_ratio=3.0
    ),
}


@pytest.mark.parametrize("model", list(MODELS), ids=list(MODELS))
def test_casadi_model_equals_vehicle_derivative_at_random_states(model):
    vehicle = Vehicle(MODELS[model])
    ctl = NMPCController(vehicle, horizon=2, rk4_steps=40)
    f = ctl.model_function()
    rng = np.random.default_rng(11)
    n = vehicle.n_states
    for _ in range(50):
        state = rng.normal(scale=[5, 5, 4, 1.5, 2, 3, 3][:n])
        volts = rng.uniform(-30, 30, 2)
        expected = vehicle.derivative(state, volts)
        got = np.asarray(f(state, volts)).ravel()
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
        numeric = np.array(model_derivative(state, volts, model_coefficients(vehicle)))
        np.testing.assert_allclose(numeric, expected, rtol=1e-12, atol=1e-12)


class _Recorder(Controller):
    """Runs an NMPC controller and keeps every plan it solved (before the output clip)."""

    def __init__(self, inner: NMPCController) -> None:
        self.inner = inner
        self.sample_time = inner.sample_time
        self.plans: list[np.ndarray] = []
        self.predictions: list[np.ndarray] = []

    def reset(self, batch_size: int) -> None:
        self.inner.reset(batch_size)

    def step(self, obs: Observation) -> np.ndarray:
        out = self.inner.step(obs)
        self.plans.append(self.inner.plans.copy())
        self.predictions.append(self.inner.predicted_states.copy())
        return out

    def applied(self, voltages: np.ndarray) -> None:
        self.inner.applied(voltages)


def test_prediction_is_the_simulator_when_the_rk4_steps_match():
    # 5 RK4 steps per 0.05 s interval are the simulator's own steps at dt = 0.01 s: the NLP's
    # transition must reproduce the simulated state to round-off, and the solved plan's first
    # predicted state must match it up to IPOPT's constraint tolerance
    ctl = _Recorder(NMPCController(horizon=10, rk4_steps=5))
    r = simulate(Vehicle(), ctl, Circle(duration=0.5), pose_offset=[0.05, -0.05, 0.1])
    transition = ctl.inner.discrete_model
    for k, predicted in enumerate(ctl.predictions[:-1]):
        after = r.state[0, 5 * (k + 1)]
        exact = np.asarray(transition(r.state[0, 5 * k], r.voltages[0, 5 * k])).ravel()
        np.testing.assert_allclose(exact, after, rtol=0, atol=1e-13)
        np.testing.assert_allclose(predicted[0, 1], after, rtol=0, atol=1e-8)


@pytest.fixture(scope="module")
def circle_run():
    # long horizon: 40 intervals of 0.05 s = 2 s, more than the speed time constant (1.5 s)
    ctl = _Recorder(NMPCController(horizon=40, voltage_limit=24.0))
    result = simulate(Vehicle(), ctl, Circle(duration=10.0))  # no actuator clip in the sim
    return ctl, result


def test_long_horizon_tracks_the_circle_within_the_voltage_bounds(circle_run):
    ctl, r = circle_run
    plans = np.array(ctl.plans)
    # IPOPT keeps the iterates inside the bounds up to its bound relaxation (1e-8 relative)
    assert np.max(np.abs(plans)) <= 24.0 * (1 + 1e-7)
    assert np.max(np.abs(r.voltages)) <= 24.0
    assert np.max(np.abs(r.voltages)) > 23.9  # the bound is active in the start-up
    err = r.position_error[0]
    # from rest the vehicle needs ≥ 0.24 s at 24 V to reach 0.25 m/s: a start-up lag of a few
    # centimetres is physical; afterwards the error must vanish (measured: 8.4 mm RMS, 40 mm
    # max, 6e-8 m final)
    assert err.max() < 0.05
    assert np.max(err[r.t >= 5.0]) < 1e-3
    assert err[-1] < 1e-5
    assert ctl.inner.failures == 0


def test_warm_start_reduces_ipopt_iterations(circle_run):
    ctl, _ = circle_run
    iterations = np.array(ctl.inner.iterations)
    assert np.mean(iterations[1:]) < 0.5 * iterations[0]  # measured 3.0 against 11
    cold = NMPCController(horizon=40, warm_start=False)
    simulate(Vehicle(), cold, Circle(duration=2.0))
    warm_two_seconds = iterations[1:40]
    assert np.mean(warm_two_seconds) < np.mean(cold.iterations[1:])  # measured 3.0 against 5.4


def test_solve_times_are_recorded_per_member_and_step(circle_run):
    ctl, r = circle_run
    inner = ctl.inner
    steps = round(10.0 / 0.05)
    assert len(inner.solve_times) == steps and len(inner.iterations) == steps
    assert all(t > 0 for t in inner.solve_times)
    cfg = inner.config()
    assert cfg["solves"] == steps
    assert cfg["mean_solve_time"] == pytest.approx(np.mean(inner.solve_times), rel=1e-12)
    assert cfg["mean_iterations"] == pytest.approx(np.mean(inner.iterations), rel=1e-12)


def test_batch_members_are_solved_independently_with_their_own_weights():
    offsets = np.array([[0.0, 0.1, 0.0], [0.0, 0.1, 0.0]])
    both = NMPCController(horizon=10, q_position=np.array([1e3, 1e4]))
    r = simulate(Vehicle(), both, Line(), pose_offset=offsets, duration=1.0)
    single = NMPCController(horizon=10, q_position=1e4)
    s = simulate(Vehicle(), single, Line(), pose_offset=offsets[1], duration=1.0)
    assert len(both.solve_times) == 2 * len(single.solve_times)
    np.testing.assert_allclose(r.state[1], s.state[0], rtol=0, atol=1e-9)
    assert not np.allclose(r.state[0], r.state[1])


def test_missing_casadi_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)  # makes `import casadi` fail
    with pytest.raises(ConfigError, match=r"agvtrack\[nmpc\]"):
        import_casadi()
    with pytest.raises(ConfigError, match=r"agvtrack\[nmpc\]"):
        NMPCController()


def test_registry_and_config():
    ctl = make_controller({"name": "nmpc", "horizon": 5, "q_speed": 10.0}, VehicleParams())
    assert isinstance(ctl, NMPCController)
    cfg = ctl.config()
    assert cfg["horizon"] == 5 and cfg["q_speed"] == 10.0 and cfg["voltage_limit"] == 24.0
    assert cfg["mean_solve_time"] is None and cfg["solves"] == 0


@settings(max_examples=20, deadline=None)
@given(
    field=st.sampled_from(list(NMPCController.TUNABLE)),
    value=st.one_of(st.floats(max_value=-1e-9, allow_nan=False), st.just(float("nan"))),
)
def test_bad_weights_raise_a_config_error_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        NMPCController(**{field: value})


def test_bad_configuration_raises():
    with pytest.raises(ConfigError, match="horizon"):
        NMPCController(horizon=0)
    with pytest.raises(ConfigError, match="rk4_steps"):
        NMPCController(rk4_steps=1.5)
    with pytest.raises(ConfigError, match="reference"):
        NMPCController(reference="circle")
    with pytest.raises(ConfigError, match="rk4_steps.*at least 8"):
        # L_a/R_a = 2.5 ms: steps of 0.05 s / k must stay below 6.25 ms
        NMPCController(VehicleParams(armature_inductance=0.02))
    with pytest.raises(ConfigError, match="vehicle_params"):
        NMPCController(VehicleParams(mass=np.array([1.0, 2.0])))
    with pytest.raises(ConfigError, match="q_position"):
        NMPCController(horizon=2, q_position=np.ones(3)).reset(2)
    with pytest.raises(RuntimeError, match="reset"):
        NMPCController(horizon=2).step(Observation(0.0, np.zeros((1, 5)), Circle().sample(0.0)))


def test_controllers_of_one_structure_share_a_solver_and_agree_with_a_fresh_build(monkeypatch):
    import agvtrack.control.mpc as mpc

    monkeypatch.setattr(mpc, "_SOLVERS", {})
    first = NMPCController(horizon=10, q_position=1e3)
    second = NMPCController(horizon=10, q_position=1e4, voltage_limit=12.0)
    assert second._solver is first._solver  # weights and bounds are inputs of a solve
    assert NMPCController(horizon=12)._solver is not first._solver
    heavier = NMPCController(horizon=10, vehicle_params=VehicleParams(mass=30.0))
    assert heavier._solver is not first._solver
    offset = np.array([0.05, -0.05, 0.1])
    shared = [
        simulate(Vehicle(), ctl, Circle(), pose_offset=offset, duration=1.5, voltage_limit=24.0)
        for ctl in (first, second)
    ]
    monkeypatch.setattr(mpc, "_SOLVERS", {})
    fresh = [
        simulate(Vehicle(), ctl, Circle(), pose_offset=offset, duration=1.5, voltage_limit=24.0)
        for ctl in (
            NMPCController(horizon=10, q_position=1e3),
            NMPCController(horizon=10, q_position=1e4, voltage_limit=12.0),
        )
    ]
    for a, b in zip(shared, fresh, strict=True):
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.voltages, b.voltages)
    assert np.max(np.abs(shared[1].voltages)) <= 12.0 < np.max(np.abs(shared[0].voltages))


def test_solver_cache_is_bounded(monkeypatch):
    import agvtrack.control.mpc as mpc

    monkeypatch.setattr(mpc, "_SOLVERS", {})
    for horizon in range(1, mpc._SOLVER_CACHE_SIZE + 3):
        NMPCController(horizon=horizon)
    assert len(mpc._SOLVERS) == mpc._SOLVER_CACHE_SIZE
    assert max(key[2] for key in mpc._SOLVERS) == mpc._SOLVER_CACHE_SIZE + 2  # newest kept
