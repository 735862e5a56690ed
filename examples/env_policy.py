"""An agvtrack controller as a policy in the Gymnasium environment, checked against simulate.

Each controller drives ``agvtrack/Tracking-v0`` on the paper's circle with the project's sensor
noise and a 24 V limit, through :class:`agvtrack.env.ControllerPolicy`; the same controller is
then simulated by :func:`agvtrack.sim.simulate` with the same seed. The two trajectories are
the same bits. Prints one line per controller and writes nothing::

    python examples/env_policy.py            # one 40 s lap
    python examples/env_policy.py --quick    # 5 s (what CI runs)

Exit status 1 if a trajectory differs.
"""

from __future__ import annotations

import argparse
import sys

import gymnasium
import numpy as np

import agvtrack.env  # noqa: F401  (registers agvtrack/Tracking-v0)
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDController
from agvtrack.env import ControllerPolicy
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

NOISE = [0.0, 0.0, 0.002, 0.002, 0.0]  # σ_θ = 2 mrad, σ_v = 2 mm/s
CONTROLLERS = {
    "Kanayama + computed torque": KanayamaController,
    "PID, mixer topology": lambda: PIDController.default("mixer"),
}


def run_in_env(make_controller, duration: float, seed: int) -> tuple[np.ndarray, float]:
    """States ``(T, 5)`` and the return of one episode with the controller as the policy."""
    env = gymnasium.make(
        "agvtrack/Tracking-v0",
        reference=Circle(duration=duration),
        measurement_noise=NOISE,
        voltage_limit=24.0,
    )
    policy = ControllerPolicy(make_controller(), env)
    _, info = env.reset(seed=seed)
    policy.reset()
    states, total = [info["state"]], 0.0
    done = False
    while not done:
        _, reward, terminated, truncated, info = env.step(policy(info))
        states.append(info["state"])
        total += reward
        done = terminated or truncated
    env.close()
    return np.array(states), total


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 s instead of one 40 s lap")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    duration = 5.0 if args.quick else 40.0
    print(f"{'controller':28s} {'samples':>7s} {'max |env - simulate|':>21s} {'return':>10s}")
    status = 0
    for name, make in CONTROLLERS.items():
        states, total = run_in_env(make, duration, args.seed)
        result = simulate(
            Vehicle(),
            make(),
            Circle(duration=duration),
            voltage_limit=24.0,
            measurement_noise=NOISE,
            seed=args.seed,
        )
        same_shape = states.shape == result.state[0].shape
        difference = np.abs(states - result.state[0]).max() if same_shape else np.inf
        print(f"{name:28s} {len(states):7d} {difference:21.3g} {total:10.4g}")
        if difference != 0.0:
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
