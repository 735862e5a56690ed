"""Simulator speed against a compiled floor, measured in one run.

Run by hand (results go to docs/benchmarks.md)::

    python benchmarks/bench_sim.py [--repeats 5] [--numpy-up-to 100] [--skip-compile]

For each controller with a kernel and a floor (PID, FOPID, Kanayama; LQR's one run against the
NumPy loop only):

- one 40 s paper-circle run (4000 RK4 steps of 0.01 s, controller sampled every step):
  ``agvtrack.sim.simulate`` (compiled kernel and NumPy loop) against the floor;
- batches of B = 1, 10, 100, 1000, 10000 vehicles with pose offsets, 4 s each (400 steps),
  in vehicle-steps per second, single thread and with every numba thread;

The floor (``benchmarks/sim_floor.py``) is the same plant, controller and bookkeeping written as
a plain numba loop. Ratios are agvtrack's time over the floor's, both measured here, best of
``--repeats``. First-call compile times are measured in fresh processes with an empty and with
a warm numba cache.

Targets (issue 9): one PID run <= 10x the floor, FOPID <= 20x; a batch of 1000 PID runs
>= 0.5x the floor's vehicle-steps/s on one thread.

``--calls-only`` times single calls in rounds against their floors (:func:`call_rows`, ``--rows``
a comma-separated selection of their labels' words; issue
23: a 4 s PID call <= 3x the PID floor, pure pursuit <= 10x and nn_tracker <= 5x the Kanayama
floor).

The neural rows (``--neural-only`` runs only them): the paper's NeuralController (FOPID
features, 3-7-1 tansig/purelin and 3-10-1 purelin/tansig networks with mapminmax, paper
topology) against ``sim_floor.neural_batch``, one 40 s run and batches of per-member weights
(the closed-loop LM's runs); NNTrackerController's kernel against its NumPy loop; the neural
kernel's first-call compile time. Target: one neural run <= 20x the floor.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import sim_floor  # noqa: E402

from agvtrack.control.fopid import FOPIDController  # noqa: E402
from agvtrack.control.kanayama import KanayamaController  # noqa: E402
from agvtrack.control.lqr import LQRController  # noqa: E402
from agvtrack.control.pid import PIDController  # noqa: E402
from agvtrack.sim import simulate  # noqa: E402
from agvtrack.sim.kernels import kernel_spec, plant_constants  # noqa: E402
from agvtrack.trajectory import Circle  # noqa: E402
from agvtrack.vehicle import Vehicle  # noqa: E402

DT = 0.01


def best_of(repeats: int, run) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return min(times)


def make_controllers() -> dict:
    return {
        "pid": lambda: PIDController.default("paper"),
        "fopid": lambda: FOPIDController.default("paper"),
        "kanayama": lambda: KanayamaController(),
    }


def floor_runner(name: str, controller, vehicle: Vehicle, reference, batch: int, offsets):
    """A closure running the floor for ``batch`` members (arrays allocated inside, as agvtrack
    allocates its result arrays)."""
    t = np.arange(reference_steps(reference) + 1) * DT
    ref = reference.sample(t)
    table = np.ascontiguousarray(
        np.stack([ref.x, ref.y, ref.theta, ref.v, ref.omega, ref.dv, ref.domega], axis=-1)
    )
    consts = plant_constants(vehicle, 1)[0]
    n_steps = len(t) - 1
    s0 = np.zeros((batch, 5))
    s0[:, :3] = np.asarray(reference.initial_pose) + offsets
    controller.reset(batch)
    spec = kernel_spec(controller, batch, n_steps)
    if name == "pid":
        p = spec.params[0]
        gains = np.array([p[1], p[2], p[3], p[4], p[8], p[9], p[10], p[11]])

        def run() -> None:
            states = np.empty((batch, n_steps + 1, 5))
            volts = np.empty((batch, n_steps, 2))
            sim_floor.pid_batch(s0, gains, consts, table, DT, n_steps, states, volts)

    elif name == "fopid":
        p = spec.params[0]
        gains = np.array([p[1], p[2], p[3], p[4], p[8], p[9], p[10], p[11]])
        ops = [op for ch in (controller.heading, controller.speed) for op in ch._ops]
        sec = sections(ops)

        def run() -> None:
            states = np.empty((batch, n_steps + 1, 5))
            volts = np.empty((batch, n_steps, 2))
            sim_floor.fopid_batch(s0, gains, sec, consts, table, DT, n_steps, states, volts)

    else:
        p = spec.params[0]

        def run() -> None:
            states = np.empty((batch, n_steps + 1, 5))
            volts = np.empty((batch, n_steps, 2))
            sim_floor.kanayama_batch(s0, p, consts, table, DT, n_steps, states, volts)

    return run


def sections(ops) -> np.ndarray:
    """The operators' SOS cascades as the floor steps them: (4, n_sections, 5) of b0,
    b1 - a1 b0, b2 - a2 b0, a1, a2 (the kernel's table, written out here)."""
    out = []
    for op in ops:
        b0, b1, b2, a1, a2 = (op.sos[:, k] for k in (0, 1, 2, 4, 5))
        out.append(np.stack([b0, b1 - a1 * b0, b2 - a2 * b0, a1, a2], axis=-1))
    return np.ascontiguousarray(np.stack(out))


def reference_steps(reference) -> int:
    return int(round(reference.duration / DT))


def check_floor(name: str, make, vehicle: Vehicle) -> float:
    """Largest state difference between the floor and agvtrack on a 40 s run [state units]."""
    reference = Circle()
    t = np.arange(reference_steps(reference) + 1) * DT
    ref = reference.sample(t)
    table = np.ascontiguousarray(
        np.stack([ref.x, ref.y, ref.theta, ref.v, ref.omega, ref.dv, ref.domega], axis=-1)
    )
    result = simulate(vehicle, make(), reference)
    controller = make()
    controller.reset(1)
    spec = kernel_spec(controller, 1, len(t) - 1)
    consts = plant_constants(vehicle, 1)[0]
    states = np.empty((1, len(t), 5))
    volts = np.empty((1, len(t) - 1, 2))
    s0 = np.zeros((1, 5))
    p = spec.params[0]
    gains = np.array([p[1], p[2], p[3], p[4], p[8], p[9], p[10], p[11]])
    if name == "pid":
        sim_floor.pid_batch(s0, gains, consts, table, DT, len(t) - 1, states, volts)
    elif name == "fopid":
        ops = [op for ch in (controller.heading, controller.speed) for op in ch._ops]
        sim_floor.fopid_batch(
            s0,
            gains,
            sections(ops),
            consts,
            table,
            DT,
            len(t) - 1,
            states,
            volts,
        )
    else:
        sim_floor.kanayama_batch(s0, p, consts, table, DT, len(t) - 1, states, volts)
    return float(np.max(np.abs(states - result.state)))


_COMPILE_SCRIPT = """
import sys
import time
t0 = time.perf_counter()
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDController
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle
make = {"pid": lambda: PIDController.default("paper"), "kanayama": KanayamaController}
make = make[sys.argv[1]]
t1 = time.perf_counter()
simulate(Vehicle(), make(), Circle(duration=0.1))
t2 = time.perf_counter()
simulate(Vehicle(), make(), Circle(duration=0.1))
t3 = time.perf_counter()
print(f"{t1 - t0:.3f} {t2 - t1:.3f} {t3 - t2:.4f}")
"""


def compile_times() -> None:
    src = str(Path(__file__).resolve().parents[1] / "src")
    for name in ("pid", "kanayama"):
        # a fresh cache per controller: each compiles only its own family's loop
        with tempfile.TemporaryDirectory() as cache:
            _compile_times(name, {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": src})


def _compile_times(name: str, env: dict) -> None:
    for label in ("empty cache (compiles)", "warm cache (loads)"):
        out = subprocess.run(
            [sys.executable, "-c", _COMPILE_SCRIPT, name],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        print(
            f"  {name:9s} {label:24s} import {float(out[0]):6.3f} s, first simulate"
            f" {float(out[1]):7.3f} s, second {1e3 * float(out[2]):6.1f} ms"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--numpy-up-to", type=int, default=100, help="largest B for the NumPy loop")
    parser.add_argument("--skip-compile", action="store_true")
    parser.add_argument("--neural-only", action="store_true", help="only the neural rows")
    parser.add_argument(
        "--calls-only", action="store_true", help="only the single-call rows (call_rows)"
    )
    parser.add_argument("--rounds", type=int, default=5, help="rounds of the single-call rows")
    parser.add_argument(
        "--rows",
        default="",
        help="only the single-call rows whose label contains one of these comma-separated words",
    )
    args = parser.parse_args()
    if args.neural_only:
        neural_rows(args)
        return
    if args.calls_only:
        call_rows(args)
        return
    vehicle = Vehicle()
    threads = numba.config.NUMBA_NUM_THREADS
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
        f"{platform.machine()}, {os.cpu_count()} CPUs, numba threads {threads}, "
        f"threading layer {numba.config.THREADING_LAYER}"
    )
    if not args.skip_compile:
        print("first-call compile time (fresh processes, NUMBA_CACHE_DIR in a temporary folder):")
        compile_times()
    print("floor check: max |floor state - agvtrack state| on the 40 s circle:")
    for name, make in make_controllers().items():
        print(f"  {name:9s} {check_floor(name, make, vehicle):.2e}")

    print(f"one 40 s paper-circle run (4000 steps), best of {args.repeats}, one thread:")
    numba.set_num_threads(1)
    print(f"  {'':9s} {'floor':>9s} {'kernel':>9s} {'ratio':>7s} {'numpy':>9s} {'ratio':>7s}")
    circle = Circle()
    for name, make in make_controllers().items():
        floor = floor_runner(name, make(), vehicle, circle, 1, np.zeros(3))
        floor()
        t_floor = best_of(args.repeats, floor)
        # built once, outside the timing (simulate resets it): the floor is not timed on
        # building the filters either
        controller = make()
        t_kernel = best_of(args.repeats, lambda c=controller: simulate(vehicle, c, circle))
        t_numpy = best_of(
            max(1, args.repeats // 2),
            lambda c=controller: simulate(vehicle, c, circle, kernel="numpy"),
        )
        print(
            f"  {name:9s} {1e3 * t_floor:7.2f}ms {1e3 * t_kernel:7.2f}ms {t_kernel / t_floor:6.1f}x"
            f" {1e3 * t_numpy:7.1f}ms {t_numpy / t_floor:6.0f}x"
        )
    # no floor written for these: the kernel against the NumPy loop only
    for name, make in {"lqr": lambda: LQRController()}.items():
        controller = make()
        t_kernel = best_of(args.repeats, lambda c=controller: simulate(vehicle, c, circle))
        t_numpy = best_of(
            max(1, args.repeats // 2),
            lambda c=controller: simulate(vehicle, c, circle, kernel="numpy"),
        )
        print(
            f"  {name:9s} {'':>9s} {1e3 * t_kernel:7.2f}ms {'':>7s} {1e3 * t_numpy:7.1f}ms"
            f" (numpy / kernel {t_numpy / t_kernel:.0f}x)"
        )

    short = Circle(duration=4.0)
    steps = reference_steps(short)
    rng = np.random.default_rng(0)
    for n_threads in sorted({1, threads}):
        numba.set_num_threads(n_threads)
        print(
            f"batches, 4 s runs ({steps} steps), M vehicle-steps/s, {n_threads} numba thread(s)"
            " (ratio: agvtrack's rate over the floor's):"
        )
        print(f"  {'':9s} {'B':>6s} {'floor':>8s} {'kernel':>8s} {'ratio':>6s} {'numpy':>8s}")
        for name, make in make_controllers().items():
            for batch in (1, 10, 100, 1000, 10000):
                offsets = rng.normal(0.0, 0.05, (batch, 3))
                repeats = args.repeats if batch <= 1000 else max(1, args.repeats // 3)
                floor = floor_runner(name, make(), vehicle, short, batch, offsets)
                floor()
                t_floor = best_of(repeats, floor)
                controller = make()
                t_kernel = best_of(
                    repeats,
                    lambda c=controller, offsets=offsets: simulate(
                        vehicle, c, short, pose_offset=offsets
                    ),
                )
                numpy_rate = ""
                if batch <= args.numpy_up_to and n_threads == 1:
                    t_numpy = best_of(
                        max(1, repeats // 2),
                        lambda c=controller, offsets=offsets: simulate(
                            vehicle, c, short, pose_offset=offsets, kernel="numpy"
                        ),
                    )
                    numpy_rate = f"{batch * steps / t_numpy / 1e6:8.3f}"
                r_floor = batch * steps / t_floor / 1e6
                r_kernel = batch * steps / t_kernel / 1e6
                print(
                    f"  {name:9s} {batch:6d} {r_floor:8.3f} {r_kernel:8.3f} "
                    f"{r_kernel / r_floor:5.2f}x {numpy_rate}"
                )
    neural_rows(args)


# --------------------------------------------------------------------------- single calls
def call_rows(args) -> None:
    """Single ``simulate`` calls against a floor, side by side in rounds (issue 23).

    Each round times every row and its floor best of ``--repeats`` (one numba thread) and
    takes the ratio; the table gives the median ratio over ``--rounds`` rounds and its range.
    Rows: a short PID call (4 s, B = 1) and a 40 s PID run against the PID floor; pure pursuit
    (its arc window, and on its own reference) and the shipped nn_tracker, 40 s, against the
    Kanayama floor (a model-based law with computed torque on the same plant; neither has a
    floor of its own).
    """
    from agvtrack.control.nn_tracker import NNTrackerController, load_shipped
    from agvtrack.control.pure_pursuit import PurePursuitController

    numba.set_num_threads(1)
    vehicle = Vehicle()
    circle, short = Circle(), Circle(duration=4.0)
    make = make_controllers()
    tracker = NNTrackerController(load_shipped()[0])
    rows = {
        "PID, 4 s, B = 1": ("pid", short, PIDController.default("paper")),
        "PID, 40 s": ("pid", circle, PIDController.default("paper")),
        "pure pursuit (arc window), 40 s": ("kanayama", circle, PurePursuitController()),
        "pure pursuit on its reference, 40 s": (
            "kanayama",
            circle,
            PurePursuitController(reference=circle),
        ),
        "nn_tracker (shipped), 40 s": ("kanayama", circle, tracker),
    }
    wanted = [word.strip() for word in args.rows.split(",") if word.strip()]
    if wanted:
        rows = {label: row for label, row in rows.items() if any(w in label for w in wanted)}
    floors = {
        (name, reference): floor_runner(name, make[name](), vehicle, reference, 1, np.zeros(3))
        for name, reference, _ in rows.values()
    }
    for run in floors.values():
        run()
    for _, reference, controller in rows.values():
        simulate(vehicle, controller, reference)  # loads the compiled loops
    ratios: dict[str, list[float]] = {label: [] for label in rows}
    times: dict[str, list[tuple[float, float]]] = {label: [] for label in rows}
    for _ in range(args.rounds):
        for label, (name, reference, controller) in rows.items():
            t_floor = best_of(args.repeats, floors[(name, reference)])
            t_call = best_of(
                args.repeats, lambda c=controller, r=reference: simulate(vehicle, c, r)
            )
            ratios[label].append(t_call / t_floor)
            times[label].append((t_floor, t_call))
    print(f"single calls, best of {args.repeats}, {args.rounds} rounds, one numba thread:")
    print(f"  {'':38s} {'floor':>9s} {'call':>9s} {'ratio':>7s} {'range':>13s}")
    for label in rows:
        t_floor = min(t for t, _ in times[label])
        t_call = min(t for _, t in times[label])
        low, high = min(ratios[label]), max(ratios[label])
        print(
            f"  {label:38s} {1e3 * t_floor:7.3f}ms {1e3 * t_call:7.3f}ms "
            f"{np.median(ratios[label]):6.1f}x {low:5.1f}-{high:5.1f}x"
        )


# --------------------------------------------------------------------------- neural controllers
def _fitted_net(sizes, transfer, gains, span, seed: int):
    """A configured network close to ``gains · [e, I, D]`` on a box of features (its hidden
    layer at the initial weights, the output layer fitted by least squares)."""
    from agvtrack.nn import MLP

    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (400, 3)) * np.asarray(span)
    y = (x @ np.asarray(gains, dtype=float))[:, None]
    net = MLP(sizes, transfer, seed=seed).configure(x, y)
    xp, yp = net.process_inputs(x), net.process_targets(y)
    ws, bs = net.unpack()
    hidden = net._tf[0].apply(xp @ ws[0].T + bs[0])
    target = yp if transfer[-1] == "purelin" else np.arctanh(0.95 * yp)
    solution, *_ = np.linalg.lstsq(np.c_[hidden, np.ones(len(hidden))], target, rcond=None)
    ws[1][...] = solution[:-1].T
    bs[1][...] = solution[-1]
    return net


def make_neural(batch: int = 1):
    """The paper's neural controller; ``batch > 1``: per-member weights within 1e-3 of it."""
    from agvtrack.control.neural import NeuralController

    teacher = FOPIDController.default("paper")
    h, v = teacher.heading, teacher.speed
    controller = NeuralController(
        _fitted_net((3, 7, 1), ("tansig", "purelin"), [h.kp, h.ki, h.kd], [0.5, 0.5, 5.0], 1),
        _fitted_net((3, 10, 1), ("purelin", "tansig"), [v.kp, v.ki, v.kd], [0.3, 0.3, 3.0], 2),
    )
    if batch > 1:
        rng = np.random.default_rng(batch)
        theta = controller.get_params() * (1 + 1e-3 * rng.uniform(-1, 1, (batch, 1)))
        controller.set_member_params(theta)
    return controller


def neural_floor(controller, vehicle: Vehicle, reference, batch: int, offsets):
    """A closure running ``sim_floor.neural_batch`` on the same networks and features."""
    t = np.arange(reference_steps(reference) + 1) * DT
    ref = reference.sample(t)
    table = np.ascontiguousarray(
        np.stack([ref.x, ref.y, ref.theta, ref.v, ref.omega, ref.dv, ref.domega], axis=-1)
    )
    consts = plant_constants(vehicle, 1)[0]
    n_steps = len(t) - 1
    s0 = np.zeros((batch, 5))
    s0[:, :3] = np.asarray(reference.initial_pose) + offsets
    channels = (controller.heading, controller.speed)
    ops = [op for ch in channels for op in ch.features._fopid._ops]
    sec = sections(ops)
    taus = np.array([ch.features._fopid.derivative_filter for ch in channels], dtype=float)
    in_map = np.empty((2, 3, 3))
    out_map = np.empty((2, 3))
    for i, ch in enumerate(channels):
        (step,) = [s for s in ch.net.input_chain.steps if s.name == "mapminmax"]
        in_map[i] = np.stack([step.xoffset, step.gain, np.full(3, step.ymin)], axis=-1)
        (step,) = [s for s in ch.net.output_chain.steps if s.name == "mapminmax"]
        out_map[i] = [step.xoffset[0], step.gain[0], step.ymin]
    thetas = [
        np.broadcast_to(ch.net.params if ch.params is None else ch.params, (batch, ch.net.n_params))
        for ch in channels
    ]
    th_h, th_s = (np.ascontiguousarray(t) for t in thetas)
    hidden = np.array([ch.net.sizes[1] for ch in channels], dtype=np.int64)
    codes = np.array(
        [[0 if name == "tansig" else 2 for name in ch.net.transfer] for ch in channels],
        dtype=np.int64,
    )

    def run() -> np.ndarray:
        states = np.empty((batch, n_steps + 1, 5))
        volts = np.empty((batch, n_steps, 2))
        sim_floor.neural_batch(
            s0,
            sec,
            taus,
            in_map,
            out_map,
            th_h,
            th_s,
            hidden,
            codes,
            consts,
            table,
            DT,
            n_steps,
            states,
            volts,
        )
        return states

    return run


_NEURAL_COMPILE_SCRIPT = """
import sys
import time
sys.path.insert(0, sys.argv[1])
t0 = time.perf_counter()
from bench_sim import make_neural
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle
controller = make_neural()
t1 = time.perf_counter()
simulate(Vehicle(), controller, Circle(duration=0.1))
t2 = time.perf_counter()
simulate(Vehicle(), controller, Circle(duration=0.1))
t3 = time.perf_counter()
print(f"{t1 - t0:.3f} {t2 - t1:.3f} {t3 - t2:.4f}")
"""


def neural_rows(args) -> None:
    """The neural controllers' rows (see the module docstring)."""
    from agvtrack.control.nn_tracker import NNTrackerController, load_shipped

    vehicle = Vehicle()
    circle = Circle()
    here = str(Path(__file__).resolve().parent)
    if not args.skip_compile:
        print("neural kernel, first call (fresh processes, NUMBA_CACHE_DIR in a temporary folder):")
        src = str(Path(__file__).resolve().parents[1] / "src")
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": src}
            for label in ("empty cache (compiles)", "warm cache (loads)"):
                out = subprocess.run(
                    [sys.executable, "-c", _NEURAL_COMPILE_SCRIPT, here],
                    env=env,
                    capture_output=True,
                    text=True,
                    check=True,
                ).stdout.split()
                print(
                    f"  neural    {label:24s} import+build {float(out[0]):6.3f} s, first simulate"
                    f" {float(out[1]):7.3f} s, second {1e3 * float(out[2]):6.1f} ms"
                )
    controller = make_neural()
    result = simulate(vehicle, controller, circle)
    floor_states = neural_floor(controller, vehicle, circle, 1, np.zeros(3))()
    print(
        "floor check: max |floor state - agvtrack state| on the 40 s circle: neural "
        f"{float(np.max(np.abs(floor_states - result.state))):.2e}"
    )
    numba.set_num_threads(1)
    print(f"one 40 s paper-circle run (4000 steps), best of {args.repeats}, one thread:")
    print(f"  {'':9s} {'floor':>9s} {'kernel':>9s} {'ratio':>7s} {'numpy':>9s} {'ratio':>7s}")
    floor = neural_floor(controller, vehicle, circle, 1, np.zeros(3))
    t_floor = best_of(args.repeats, floor)
    t_kernel = best_of(args.repeats, lambda: simulate(vehicle, controller, circle))
    t_numpy = best_of(
        max(1, args.repeats // 2), lambda: simulate(vehicle, controller, circle, kernel="numpy")
    )
    print(
        f"  {'neural':9s} {1e3 * t_floor:7.2f}ms {1e3 * t_kernel:7.2f}ms {t_kernel / t_floor:6.1f}x"
        f" {1e3 * t_numpy:7.1f}ms {t_numpy / t_floor:6.0f}x"
    )
    tracker = NNTrackerController(load_shipped()[0])
    simulate(vehicle, tracker, circle)  # loads its compiled loop
    t_kernel = best_of(args.repeats, lambda: simulate(vehicle, tracker, circle))
    t_numpy = best_of(
        max(1, args.repeats // 2), lambda: simulate(vehicle, tracker, circle, kernel="numpy")
    )
    print(
        f"  {'tracker':9s} {'':>9s} {1e3 * t_kernel:7.2f}ms {'':>7s} {1e3 * t_numpy:7.1f}ms"
        f" (numpy / kernel {t_numpy / t_kernel:.0f}x)"
    )
    short = Circle(duration=4.0)
    steps = reference_steps(short)
    rng = np.random.default_rng(0)
    threads = numba.config.NUMBA_NUM_THREADS
    for n_threads in sorted({1, threads}):
        numba.set_num_threads(n_threads)
        print(
            f"neural, per-member weights, 4 s runs ({steps} steps), M vehicle-steps/s, "
            f"{n_threads} numba thread(s):"
        )
        print(f"  {'':9s} {'B':>6s} {'floor':>8s} {'kernel':>8s} {'ratio':>6s} {'numpy':>8s}")
        for batch in (1, 10, 100, 1000):
            offsets = rng.normal(0.0, 0.05, (batch, 3))
            controller = make_neural(batch)
            floor = neural_floor(controller, vehicle, short, batch, offsets)
            floor()
            t_floor = best_of(args.repeats, floor)
            t_kernel = best_of(
                args.repeats,
                lambda c=controller, o=offsets: simulate(vehicle, c, short, pose_offset=o),
            )
            numpy_rate = ""
            if batch <= args.numpy_up_to and n_threads == 1:
                t_numpy = best_of(
                    max(1, args.repeats // 2),
                    lambda c=controller, o=offsets: simulate(
                        vehicle, c, short, pose_offset=o, kernel="numpy"
                    ),
                )
                numpy_rate = f"{batch * steps / t_numpy / 1e6:8.3f}"
            r_floor = batch * steps / t_floor / 1e6
            r_kernel = batch * steps / t_kernel / 1e6
            print(
                f"  {'neural':9s} {batch:6d} {r_floor:8.3f} {r_kernel:8.3f} "
                f"{r_kernel / r_floor:5.2f}x {numpy_rate}"
            )


if __name__ == "__main__":
    main()
