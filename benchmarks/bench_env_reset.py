"""Episode starts of the vector environment against its step, per member and per vehicle-step.

Run by hand (results go to docs/benchmarks.md, "Episode starts")::

    python benchmarks/bench_env_reset.py [--members 100] [--rounds 5] [--repeats 3]

For four settings (the default env; random references and nothing else drawn; the learning
settings of ``bench_env.py``: random references, noise, two perturbed plant fields, start
offsets; the race's: a fixed reference, six perturbed plant fields, noise, start offsets, 2.5 s
episodes as ``agvtrack race --quick`` trains on), each row of one process, timed in
``--rounds`` interleaved rounds, best of ``--repeats`` calls per row and round, medians of the
rounds:

- **start, batched**: ``TrackingVectorEnv.reset()`` without a seed (what autoreset does),
  per member: every member draws from its own streams, then all start at once (one batch of
  perturbed plants, validated and turned into plant rows in one go);
- **start, one member at a time**: the same draws, each member's own ``VehicleParams``
  (validated), ``Vehicle`` and plant row, as the vector environment started members before
  (and as the single environment still does);
- **step**: ``TrackingVectorEnv.step`` per vehicle-step (the same members, held voltages);
- **start / episode**: the batched start spread over the episode's samples, per vehicle-step,
  and its ratio to the step.

Then the random reference alone, per kind of the family (``--members`` references of that
kind per call, the same rounds): **build**, ``random_reference`` (the draws and the class's
construction), and **table**, ``TrackingConfig.reference_table`` of the new reference (its
samples at the episode's 4001 sample times), per reference.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numba
import numpy as np

from agvtrack.env import TrackingVectorEnv
from agvtrack.env.core import RANDOM_KINDS, TrackingConfig, random_reference

LEARNING = {
    "reference": "random",
    "measurement_noise": [0.001, 0.001, 0.002, 0.002, 0.001],
    "parameter_variations": {"mass": 0.2, "torque_constant": 0.1},
    "initial_pose_std": [0.02, 0.02, 0.05],
}
RACE = {
    "reference": {"name": "circle"},
    "duration": 2.5,
    "measurement_noise": [0.001, 0.001, 0.002, 0.002, 0.001],
    "parameter_variations": dict.fromkeys(
        (
            "mass",
            "inertia",
            "friction_linear",
            "friction_angular",
            "armature_resistance",
            "torque_constant",
        ),
        0.2,
    ),
    "initial_pose_std": [0.05, 0.05, 0.05],
}
SETTINGS = {
    "default": {},
    "random references": {"reference": "random"},
    "learning settings": LEARNING,
    "race settings": RACE,
}


def best_of(repeats: int, run) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return min(times)


def one_at_a_time(vec: TrackingVectorEnv) -> None:
    """The previous start: draw_episode and start_member of each member in turn."""
    cfg, buffers = vec.config, vec._buffers
    for i in range(vec.num_envs):
        reference, params, state = cfg.draw_episode(vec._episode_rngs[i])
        buffers.start_member(i, reference, params, state)
    buffers.compute_outputs(vec._noise_draw())


def reference_rows(members: int, rounds: int, repeats: int) -> dict[str, tuple[float, float]]:
    """Per kind: medians over the rounds of best-of-``repeats`` build and table times per
    reference [s] (``members`` new references of the kind per call)."""
    configs = {
        kind: TrackingConfig(reference="random", reference_kinds=(kind,)) for kind in RANDOM_KINDS
    }
    times: dict[str, dict[str, list[float]]] = {k: {"build": [], "table": []} for k in configs}
    for round_ in range(rounds):
        for kind, cfg in configs.items():
            built: list = []

            def build(cfg=cfg, round_=round_, built=built) -> None:
                rng = np.random.default_rng(round_)
                built[:] = [
                    random_reference(rng, cfg.reference_kinds, cfg.duration) for _ in range(members)
                ]

            def table(cfg=cfg, built=built) -> None:
                for reference in built:
                    cfg._last_table = (None, None)  # every table sampled, none cached
                    cfg.reference_table(reference)

            times[kind]["build"].append(best_of(repeats, build) / members)
            times[kind]["table"].append(best_of(repeats, table) / members)
    return {
        k: (float(np.median(v["build"])), float(np.median(v["table"]))) for k, v in times.items()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--members", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    numba.set_num_threads(1)
    m, r, k = args.members, args.repeats, args.steps
    print(
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"NumPy {np.__version__}, numba {numba.__version__}, load average "
        + " ".join(f"{x:.1f}" for x in os.getloadavg())
    )
    envs = {}
    for name, settings in SETTINGS.items():
        vec = TrackingVectorEnv(m, corridor_width=1e6, **settings)
        vec.reset(seed=0)
        vec.step(np.zeros((m, 2)))  # compile, warm up
        envs[name] = vec
    voltages = np.random.default_rng(0).uniform(-6.0, 6.0, (m, 2))
    rows: dict[str, dict[str, list[float]]] = {
        name: {"batched": [], "one": [], "step": []} for name in SETTINGS
    }
    for _ in range(args.rounds):
        for name, vec in envs.items():
            rows[name]["batched"].append(best_of(r, vec.reset) / m)
            rows[name]["one"].append(best_of(r, lambda vec=vec: one_at_a_time(vec)) / m)
            vec.reset()

            def steps(vec=vec) -> None:
                for _ in range(k):
                    vec.step(voltages)

            if vec.config.n_samples < r * k:  # no episode ends inside the timed steps
                raise SystemExit(f"{name}: episodes of {vec.config.n_samples} samples < steps")
            rows[name]["step"].append(best_of(r, steps) / (m * k))
            vec.reset()
    print(f"\n{m} members, medians of {args.rounds} rounds of best-of-{r} [us]")
    header = ("settings", "start, batched", "one at a time", "step", "start/episode", "ratio")
    print(f"{header[0]:<20}" + "".join(f"{h:>16}" for h in header[1:]))
    for name, vec in envs.items():
        batched, one, step = (
            np.median(rows[name][key]) * 1e6 for key in ("batched", "one", "step")
        )
        spread = batched / vec.config.n_samples
        print(
            f"{name:<20}{batched:>16.1f}{one:>16.1f}{step:>16.2f}{spread:>16.3f}"
            f"{spread / step:>16.2f}"
        )
    print(f"\nrandom references, {m} per call, medians of {args.rounds} rounds of best-of-{r} [us]")
    print(f"{'kind':<20}{'build':>16}{'table':>16}{'both':>16}")
    for kind, (build, table) in reference_rows(m, args.rounds, r).items():
        print(f"{kind:<20}{build * 1e6:>16.1f}{table * 1e6:>16.1f}{(build + table) * 1e6:>16.1f}")
    print("load average at the end " + " ".join(f"{x:.1f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
