"""An agvtrack controller run as a policy in the environment gives simulate's trajectory.

Same controller, same seed: the environment's plant step is the simulator's RK4 on
Vehicle.derivative with the voltages held over a sample, so the trajectories agree bit for bit,
with and without sensor noise, with saturation and anti-windup, and with a sample time of
several plant steps. The integration itself is checked against solve_ivp.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

gymnasium = pytest.importorskip("gymnasium")

import agvtrack.env  # noqa: F401  (registers the environment)
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDController
from agvtrack.env import ControllerPolicy, TrackingEnv
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate, Line
from agvtrack.vehicle import Vehicle, VehicleParams

NOISE = [0.001, 0.001, 0.002, 0.002, 0.001]


def run_policy(env, controller, seed, options=None):
    policy = ControllerPolicy(controller, env)
    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    states, voltages, observations = [info["state"]], [], [obs]
    done = False
    while not done:
        action = policy(info)
        obs, _, terminated, truncated, info = env.step(action)
        states.append(info["state"])
        voltages.append(info["voltages"])
        observations.append(obs)
        done = terminated or truncated
    return np.array(states), np.array(voltages), np.array(observations)


CASES = {
    "kanayama-circle-noise-off": dict(
        make=lambda: KanayamaController(sample_time=0.01),
        reference=Circle(duration=10.0),
        noise=None,
        voltage_limit=24.0,
        sample_time=0.01,
    ),
    "kanayama-circle-noise-on": dict(
        make=lambda: KanayamaController(sample_time=0.01),
        reference=Circle(duration=10.0),
        noise=NOISE,
        voltage_limit=24.0,
        sample_time=0.01,
    ),
    "pid-saturated-lemniscate-noise-on-hold-2": dict(
        make=lambda: PIDController.default("paper", sample_time=0.02),
        reference=Lemniscate(duration=10.0),
        noise=NOISE,
        voltage_limit=6.0,
        sample_time=0.02,
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_controller_as_policy_reproduces_simulate_bit_for_bit(case):
    c = CASES[case]
    env = gymnasium.make(
        "agvtrack/Tracking-v0",
        reference=c["reference"],
        measurement_noise=c["noise"],
        voltage_limit=c["voltage_limit"],
        sample_time=c["sample_time"],
        dt=0.01,
        corridor_width=10.0,
    )
    states, voltages, _ = run_policy(env, c["make"](), seed=11)
    result = simulate(
        Vehicle(),
        c["make"](),
        c["reference"],
        dt=0.01,
        voltage_limit=c["voltage_limit"],
        measurement_noise=c["noise"],
        seed=11,
        kernel="numpy",  # the environment steps in NumPy: the same operations, the same bits
    )
    hold = round(c["sample_time"] / 0.01)
    assert states.shape == result.state[0, ::hold].shape
    assert np.array_equal(states, result.state[0, ::hold])
    assert np.array_equal(voltages, result.voltages[0, :-1:hold])
    if c["voltage_limit"] == 6.0:
        assert np.abs(voltages).max() == 6.0  # saturation (and its anti-windup) was exercised


def test_observation_errors_are_the_simulator_robot_frame_errors():
    env = TrackingEnv(reference=Circle(duration=5.0), corridor_width=10.0)
    _, _, observations = run_policy(env, KanayamaController(), seed=0, options=None)
    result = simulate(Vehicle(), KanayamaController(), Circle(duration=5.0), voltage_limit=24.0)
    e1, e2, e3 = result.robot_frame_errors()
    np.testing.assert_allclose(observations[:, 0], e1[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(observations[:, 1], e2[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(observations[:, 2], np.sin(e3[0]), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(observations[:, 6:], result.state[0, :, 3:5])


def test_initial_state_and_inductive_motor_match_simulate():
    params = VehicleParams(armature_inductance=0.05)
    start = np.array([0.05, -0.03, 0.1, 0.0, 0.0, 0.0, 0.0])
    env = TrackingEnv(reference=Circle(duration=4.0), vehicle=params, corridor_width=10.0)
    states, _, _ = run_policy(
        env, KanayamaController(params), seed=2, options={"initial_state": start}
    )
    result = simulate(
        Vehicle(params),
        KanayamaController(params),
        Circle(duration=4.0),
        initial_state=start,
        voltage_limit=24.0,
    )
    assert states.shape[1] == 7
    assert np.array_equal(states, result.state[0])


def test_plant_step_against_solve_ivp():
    # constant voltages from rest: the RK4 plant step against a tight DOP853 solution
    vehicle = Vehicle()
    env = TrackingEnv(reference=Line(duration=10.0), corridor_width=100.0)
    env.reset(seed=0)
    voltages = np.array([8.0, 3.0])
    states = [np.zeros(5)]
    for _ in range(1000):
        *_, info = env.step(voltages)
        states.append(info["state"])
    t = np.arange(1001) * 0.01
    sol = solve_ivp(
        lambda _t, s: vehicle.derivative(s, voltages),
        (0.0, 10.0),
        np.zeros(5),
        method="DOP853",
        t_eval=t,
        rtol=1e-12,
        atol=1e-14,
    )
    error = np.hypot(*(np.array(states)[:, :2] - sol.y[:2].T).T)
    assert error.max() < 1e-6


def test_policy_refuses_a_controller_with_another_sample_time():
    env = TrackingEnv(sample_time=0.02)
    with pytest.raises(ConfigError, match="controller.sample_time"):
        ControllerPolicy(KanayamaController(sample_time=0.01), env)
