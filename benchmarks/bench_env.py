"""The Gymnasium environments' speed against the compiled floor, measured side by side in one run.

Run by hand (results go to docs/benchmarks.md)::

    python benchmarks/bench_env.py [--repeats 5] [--members 1000] [--samples 200]

Rows, best of ``--repeats`` each, every figure from this one process:

- **floor**: the simulator's compiled plant step over a whole run in one compiled call, with a
  trivial law (open loop: each member's voltages held over the run): per member and controller
  sample one ``_hold_sample`` (RK4 on the simulator's compiled derivative, divergence check), the
  state stored at every sample, as the simulator's loop stores it; members one after the other
  on one thread (the environments step on the calling thread). ``M`` members, ``--samples``
  samples.
- **hand-written**: the same open loop on ``bench_sim``'s hand-written plant
  (``sim_floor._rk4``: no divergence check, no reference counting of its arguments), for
  reference.
- **simulate**: :func:`agvtrack.sim.simulate` itself on the same ``M`` vehicles with a
  zero-gain PID (a law that holds 0 V: the simulator's compiled loop with its bookkeeping and
  its Python set-up), one numba thread. For reference; the target is judged against the floor.
- **vector env**: ``TrackingVectorEnv(M).step`` with the same held voltages, vehicle-steps per
  second and the ratio to the floor (issue 21's target: >= 0.3 at M = 1000), with the default
  settings (the paper circle, no noise) and with the settings of a learning run (random
  references, measurement noise, perturbed plants, start offsets); no episode ends inside the
  timed steps. An episode's start (drawing and sampling a random reference, the perturbed
  plant) is Python work per member, timed apart as ``reset`` per member: amortised over an
  episode of ``K`` samples it adds ``reset / K`` per vehicle-step.
- **single env**: ``TrackingEnv.step`` in microseconds per call (target: <= 20 us), unwrapped
  and through ``gymnasium.make``'s wrappers, with the NumPy step of the previous version
  (``agvtrack.env.core``'s ``plant_step``, ``observation``, ``tracking_reward``, the reference
  functions that the compiled step is tested against) beside it.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numba
import numpy as np
from numba import njit

import agvtrack.env  # noqa: F401  (registers agvtrack/Tracking-v0)
from agvtrack.control.pid import PIDController
from agvtrack.env import TrackingEnv, TrackingVectorEnv
from agvtrack.env.core import observation, plant_step, position_error, tracking_reward
from agvtrack.sim import simulate
from agvtrack.sim._loops import _hold_sample
from agvtrack.sim.plant import plant_rows
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

sys.path.insert(0, str(Path(__file__).resolve().parent))

import sim_floor  # noqa: E402

LEARNING = {
    "reference": "random",
    "measurement_noise": [0.001, 0.001, 0.002, 0.002, 0.001],
    "parameter_variations": {"mass": 0.2, "torque_constant": 0.1},
    "initial_pose_std": [0.02, 0.02, 0.05],
}


@njit
def open_loop_floor(plant, state, voltages, dt, steps, state_bound, n_samples, states_out):
    """The floor: every member over ``n_samples`` samples under held voltages, one call."""
    n = state.shape[1]
    work = np.empty((6, n))
    for j in range(state.shape[0]):
        s = state[j]
        for k in range(n_samples):
            for i in range(n):
                states_out[j, k, i] = s[i]
            if _hold_sample(
                s, voltages[j, 0], voltages[j, 1], plant[0], dt, steps, state_bound, work
            ):
                break
        for i in range(n):
            states_out[j, n_samples, i] = s[i]


@njit
def hand_written_floor(c, state, voltages, dt, n_samples, states_out):
    """bench_sim's hand-written plant (sim_floor._rk4: no bookkeeping, no divergence check)."""
    k = np.empty((5, 5))
    for j in range(state.shape[0]):
        s = state[j]
        for step in range(n_samples):
            states_out[j, step] = s
            sim_floor._rk4(s, voltages[j, 0], voltages[j, 1], c, dt, k)
        states_out[j, n_samples] = s


def best_of(repeats: int, run) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return min(times)


def held_voltages(members: int) -> np.ndarray:
    """Per-member constant voltages [V] that keep every vehicle finite and moving."""
    rng = np.random.default_rng(0)
    return np.ascontiguousarray(rng.uniform(-6.0, 6.0, (members, 2)))


def floor_seconds(members: int, samples: int, repeats: int) -> float:
    vehicle = Vehicle()
    plant = plant_rows(vehicle, members)
    voltages = held_voltages(members)

    def run() -> None:
        state = np.zeros((members, 5))
        out = np.empty((members, samples + 1, 5))
        open_loop_floor(plant, state, voltages, 0.01, 1, 1e4, samples, out)

    run()
    return best_of(repeats, run)


def hand_written_seconds(members: int, samples: int, repeats: int) -> float:
    consts = plant_rows(Vehicle(), members)[0]
    voltages = held_voltages(members)

    def run() -> None:
        state = np.zeros((members, 5))
        out = np.empty((members, samples + 1, 5))
        hand_written_floor(consts, state, voltages, 0.01, samples, out)

    run()
    return best_of(repeats, run)


def simulate_seconds(members: int, samples: int, repeats: int) -> float:
    zero = {"kp": 0.0, "ki": 0.0, "kd": 0.0}
    controller = PIDController.default("paper", heading=zero, speed=zero)
    reference = Circle(duration=samples * 0.01)
    offsets = np.zeros((members, 3))

    def run() -> None:
        simulate(Vehicle(), controller, reference, pose_offset=offsets)

    run()
    return best_of(repeats, run)


def vector_seconds(members: int, samples: int, repeats: int, **settings) -> tuple[float, float]:
    """Seconds of ``samples`` vector steps (no episode ends inside them), and of one reset."""
    vec = TrackingVectorEnv(members, corridor_width=1e3, **settings)
    voltages = held_voltages(members)
    reset = best_of(repeats, lambda: vec.reset(seed=0))
    vec.step(voltages)

    def run() -> None:
        for _ in range(samples):
            vec.step(voltages)

    return best_of(repeats, run), reset


def single_microseconds(env, steps: int, repeats: int) -> float:
    action = np.array([3.0, 2.5])

    def run() -> None:
        env.reset(seed=0)
        for _ in range(steps):
            env.step(action)

    run()
    reset = best_of(repeats, lambda: env.reset(seed=0))
    return (best_of(repeats, run) - reset) / steps * 1e6


def numpy_step_microseconds(steps: int, repeats: int) -> float:
    """The previous version's step: NumPy plant step, observation, reward, info (no Gymnasium)."""
    env = TrackingEnv()
    env.reset(seed=0)
    cfg = env.config
    vehicle = Vehicle(cfg.vehicle)
    table = cfg.reference_table(cfg.reference)
    action = np.array([3.0, 2.5])

    def run() -> None:
        state = np.zeros(5)
        for k in range(steps):
            voltages = np.clip(np.asarray(action, dtype=np.float64), -24.0, 24.0)
            state, _ = plant_step(vehicle.derivative, state, voltages, 0.01, 1, 1e4)
            row = table[k + 1]
            measured = state.copy()
            obs = observation(row, measured)
            reward = float(tracking_reward(row, state, voltages, cfg.weights))
            terminated = bool(position_error(row, state) > cfg.corridor_width)
            info = {"t": float(row[0]), "state": state.copy(), "measured_state": measured}
            del obs, reward, terminated, info

    return best_of(repeats, run) / steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--members", type=int, default=1000)
    parser.add_argument("--samples", type=int, default=200)
    parser.add_argument("--single-steps", type=int, default=2000)
    args = parser.parse_args()
    numba.set_num_threads(1)
    m, k, r = args.members, args.samples, args.repeats

    print(
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"NumPy {np.__version__}, numba {numba.__version__}, load average "
        + " ".join(f"{x:.1f}" for x in os.getloadavg())
    )
    floor = floor_seconds(m, k, r)
    rate = m * k / floor
    print(f"\nM = {m} members, {k} samples (dt = sample time = 0.01 s), best of {r}")
    print(f"{'row':<34} {'M vehicle-steps/s':>18} {'/ floor':>8}")
    print(f"{'floor (compiled, open loop)':<34} {rate / 1e6:>18.2f} {1.0:>8.2f}")
    hand = hand_written_seconds(m, k, r)
    print(f"{'hand-written plant loop':<34} {m * k / hand / 1e6:>18.2f} {floor / hand:>8.2f}")
    sim = simulate_seconds(m, k, r)
    print(
        f"{'simulate, zero-gain PID, 1 thread':<34} {m * k / sim / 1e6:>18.2f} {floor / sim:>8.2f}"
    )
    resets: dict[str, float] = {}
    for name, settings in (
        ("vector env, default", {}),
        ("vector env, learning settings", LEARNING),
    ):
        seconds, resets[name] = vector_seconds(m, k, r, **settings)
        print(f"{name:<34} {m * k / seconds / 1e6:>18.2f} {floor / seconds:>8.2f}")
    for name, seconds in resets.items():
        print(f"{name}: reset {seconds * 1e6 / m:.1f} us per member")

    steps = args.single_steps
    print(f"\nsingle environment, {steps} steps, best of {r}: us per step")
    unwrapped = single_microseconds(TrackingEnv(), steps, r)
    import gymnasium

    made = single_microseconds(gymnasium.make("agvtrack/Tracking-v0"), steps, r)
    noisy = single_microseconds(TrackingEnv(**LEARNING), steps, r)
    numpy_step = numpy_step_microseconds(steps, r)
    floor_1 = floor_seconds(1, steps, r) / steps * 1e6
    print(f"{'TrackingEnv.step':<34} {unwrapped:>8.2f}")
    print(f"{'gymnasium.make(...).step':<34} {made:>8.2f}")
    print(f"{'TrackingEnv.step, learning settings':<34} {noisy:>8.2f}")
    print(f"{'NumPy step (previous version)':<34} {numpy_step:>8.2f}")
    print(f"{'floor, one member, per sample':<34} {floor_1:>8.2f}")
    print("load average at the end " + " ".join(f"{x:.1f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
