"""The Gymnasium environments' speed against the compiled floor, measured side by side in one run.

Run by hand (results go to docs/benchmarks.md)::

    python benchmarks/bench_env.py [--rounds 5] [--repeats 3] [--members 1000] [--samples 100]

Rows, every figure from this one process, timed in ``--rounds`` interleaved rounds (best of
``--repeats`` calls per row and round; the ratios are taken within a round, then their median):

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
- **its compiled call alone**: the default vector's one compiled call per sample
  (``SampleBuffers.step``: plant, observation, reward) without the Python around it (action
  checks, flags, autoreset, infos).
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
from agvtrack.env.core import (
    REFERENCE_FIELDS,
    observation,
    plant_step,
    position_error,
    tracking_reward,
)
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


# Each runner does a fixed amount of work per call (``members × samples`` vehicle-steps, or
# ``steps`` single steps); main() times them in interleaved rounds, so that every ratio is of
# figures measured within seconds of each other on this shared machine.
def floor_runner(members: int, samples: int):
    plant = plant_rows(Vehicle(), members)
    voltages = held_voltages(members)

    def run() -> None:
        state = np.zeros((members, 5))
        out = np.empty((members, samples + 1, 5))
        open_loop_floor(plant, state, voltages, 0.01, 1, 1e4, samples, out)

    return run


def hand_written_runner(members: int, samples: int):
    consts = plant_rows(Vehicle(), members)[0]
    voltages = held_voltages(members)

    def run() -> None:
        state = np.zeros((members, 5))
        out = np.empty((members, samples + 1, 5))
        hand_written_floor(consts, state, voltages, 0.01, samples, out)

    return run


def simulate_runner(members: int, samples: int):
    zero = {"kp": 0.0, "ki": 0.0, "kd": 0.0}
    controller = PIDController.default("paper", heading=zero, speed=zero)
    reference = Circle(duration=samples * 0.01)
    offsets = np.zeros((members, 3))

    def run() -> None:
        simulate(Vehicle(), controller, reference, pose_offset=offsets)

    return run


def vector_runner(members: int, samples: int, **settings):
    """``samples`` vector steps; the episode is reset (untimed) before it could end inside."""
    vec = TrackingVectorEnv(members, corridor_width=1e3, **settings)
    voltages = held_voltages(members)
    vec.reset(seed=0)
    left = [vec.config.n_samples]

    def run() -> None:
        if left[0] < samples + 1:
            raise RuntimeError("reset needed")  # main() resets between timings instead
        for _ in range(samples):
            vec.step(voltages)
        left[0] -= samples

    def reset() -> None:
        vec.reset(seed=0)
        left[0] = vec.config.n_samples

    run.reset = reset  # type: ignore[attr-defined]
    run.left = left  # type: ignore[attr-defined]
    run.samples = samples  # type: ignore[attr-defined]
    return run


def compiled_call_runner(members: int, samples: int):
    """The vector environment's compiled call alone (plant, observation, reward), no Python
    bookkeeping around it: what the Gymnasium layer costs is the vector row's difference."""
    vec = TrackingVectorEnv(members, corridor_width=1e3)
    voltages = held_voltages(members)
    buffers = vec._buffers
    vec.reset(seed=0)
    left = [vec.config.n_samples]

    def run() -> None:
        for _ in range(samples):
            buffers.voltages[...] = voltages
            buffers.step(buffers.everyone, vec.config.no_noise)
        left[0] -= samples

    def reset() -> None:
        vec.reset(seed=0)
        left[0] = vec.config.n_samples

    run.reset = reset  # type: ignore[attr-defined]
    run.left = left  # type: ignore[attr-defined]
    run.samples = samples  # type: ignore[attr-defined]
    return run


def single_runner(env, steps: int):
    action = np.array([3.0, 2.5])
    env.reset(seed=0)
    left = [env.unwrapped.config.n_samples]

    def run() -> None:
        for _ in range(steps):
            env.step(action)
        left[0] -= steps

    def reset() -> None:
        env.reset(seed=0)
        left[0] = env.unwrapped.config.n_samples

    run.reset = reset  # type: ignore[attr-defined]
    run.left = left  # type: ignore[attr-defined]
    run.samples = steps  # type: ignore[attr-defined]
    return run


def numpy_step_runner(steps: int):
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
            info = {
                "t": float(row[0]),
                "state": state.copy(),
                "measured_state": measured,
                "reference": {name: float(row[j]) for j, name in enumerate(REFERENCE_FIELDS)},
                "voltages": voltages.copy(),
            }
            del obs, reward, terminated, info

    return run


def timed(run, repeats: int) -> float:
    """Best of ``repeats`` calls of ``run`` [s], resetting an environment (untimed) first when
    its episode would end inside the calls."""
    if hasattr(run, "reset") and run.left[0] < repeats * run.samples + 1:
        run.reset()
    return best_of(repeats, run)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--members", type=int, default=1000)
    parser.add_argument("--samples", type=int, default=100)
    parser.add_argument("--single-steps", type=int, default=200)
    args = parser.parse_args()
    numba.set_num_threads(1)
    m, k, r = args.members, args.samples, args.repeats
    import gymnasium

    print(
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"NumPy {np.__version__}, numba {numba.__version__}, load average "
        + " ".join(f"{x:.1f}" for x in os.getloadavg())
    )
    batch = {
        "floor (compiled, open loop)": floor_runner(m, k),
        "hand-written plant loop": hand_written_runner(m, k),
        "simulate, zero-gain PID, 1 thread": simulate_runner(m, k),
        "vector env, default": vector_runner(m, k),
        "  its compiled call alone": compiled_call_runner(m, k),
        "vector env, learning settings": vector_runner(m, k, **LEARNING),
    }
    steps = args.single_steps
    single = {
        "TrackingEnv.step": single_runner(TrackingEnv(), steps),
        "gymnasium.make(...).step": single_runner(gymnasium.make("agvtrack/Tracking-v0"), steps),
        "TrackingEnv.step, learning settings": single_runner(TrackingEnv(**LEARNING), steps),
        "NumPy step (previous version)": numpy_step_runner(steps),
    }
    floor_1 = floor_runner(1, steps)
    for run in (*batch.values(), *single.values(), floor_1):
        if hasattr(run, "reset"):
            run.reset()
        run()  # compile, warm up

    rates: dict[str, list[float]] = {name: [] for name in batch}
    ratios: dict[str, list[float]] = {name: [] for name in batch}
    micros: dict[str, list[float]] = {name: [] for name in (*single, "floor, one member")}
    for _ in range(args.rounds):
        seconds = {name: timed(run, r) for name, run in batch.items()}
        floor = seconds["floor (compiled, open loop)"]
        for name, value in seconds.items():
            rates[name].append(m * k / value / 1e6)
            ratios[name].append(floor / value)
        for name, run in single.items():
            micros[name].append(timed(run, 5 * r) / steps * 1e6)
        micros["floor, one member"].append(timed(floor_1, 5 * r) / steps * 1e6)

    print(
        f"\nM = {m} members, {k} samples per call (dt = sample time = 0.01 s), one thread; "
        f"medians of {args.rounds} rounds of best-of-{r} [min-max of the rounds]"
    )
    print(f"{'row':<36} {'M vehicle-steps/s':>18} {'/ floor':>8} {'range':>12}")
    for name in batch:
        lo, hi = min(ratios[name]), max(ratios[name])
        print(
            f"{name:<36} {np.median(rates[name]):>18.2f} {np.median(ratios[name]):>8.2f}"
            f" {f'{lo:.2f}-{hi:.2f}':>12}"
        )
    print(f"\nsingle environment: us per step, medians of {args.rounds} rounds [min-max]")
    for name, values in micros.items():
        label = "floor, one member, per sample" if name == "floor, one member" else name
        lo, hi = min(values), max(values)
        print(f"{label:<36} {np.median(values):>8.2f} {f'{lo:.2f}-{hi:.2f}':>14}")

    # an episode's start is Python work per member (reference, perturbed plant)
    for name, settings in (("default", {}), ("learning settings", LEARNING)):
        vec = TrackingVectorEnv(100, **settings)
        vec.reset(seed=0)
        seconds = best_of(r, lambda vec=vec: vec.reset())
        print(f"reset without a seed, {name}: {seconds * 1e6 / 100:.0f} us per member")
    print("load average at the end " + " ".join(f"{x:.1f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
