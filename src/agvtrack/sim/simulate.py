"""The closed-loop simulator: a batch of vehicles, a sampled controller, a reference.

The plant is integrated by the classical fixed-step fourth-order Runge–Kutta method with step
``dt``. The controller is sampled every ``controller.sample_time`` seconds (an integer multiple of
``dt``) and its voltages are held constant between samples (zero-order hold), as a digital
controller driving a motor amplifier would. Load torques are held over each plant step.

Everything carries a leading batch axis: ``B`` vehicles, parameter sets, initial conditions or
references run in one simulation, which is what makes tuning, Monte-Carlo studies and closed-loop
Jacobians cheap. Controllers with a compiled kernel (:mod:`agvtrack.sim.kernels`) run the whole
loop in compiled code; every other controller runs the NumPy loop below, the reference the
kernels are tested against.
"""

from __future__ import annotations

import contextlib
import time as _time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Literal

import numpy as np

from agvtrack._validate import array as checked_array
from agvtrack._validate import check_memory, simulation_bytes
from agvtrack.control.base import Controller, Observation
from agvtrack.errors import ConfigError, SimulationDiverged
from agvtrack.sim.result import SimResult
from agvtrack.trajectory import (
    Circle,
    Lemniscate,
    Line,
    Reference,
    ReferenceSample,
    RoundedSquare,
    Sinusoid,
    Waypoints,
)
from agvtrack.vehicle import Vehicle

if TYPE_CHECKING:
    from agvtrack.sim.kernels import KernelSpec

__all__ = ["KERNELS", "LoadTorque", "PlantChanges", "simulate"]

LoadTorque = np.ndarray | Callable[[float], np.ndarray] | None
#: ``[(t_1, vehicle_1), (t_2, vehicle_2), ...]``: the plant becomes ``vehicle_i`` at ``t_i`` [s].
PlantChanges = Sequence[tuple[float, Vehicle]] | None
KERNELS: tuple[str, ...] = ("auto", "numpy")


def _as_batch(value: np.ndarray, batch_size: int, width: int, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape == (width,):
        array = np.broadcast_to(array, (batch_size, width))
    if array.shape != (batch_size, width):
        raise ConfigError(
            name, f"array of shape {array.shape}", f"shape ({width},) or ({batch_size}, {width})"
        )
    if not np.all(np.isfinite(array)):
        raise ConfigError(name, "non-finite values", "finite numbers")
    return np.array(array)


def _infer_batch_size(batch_size: int | None, *candidates: object) -> int:
    if batch_size is not None:
        if int(batch_size) != batch_size or batch_size < 1:
            raise ConfigError("batch_size", batch_size, "an integer >= 1")
        return int(batch_size)
    for candidate in candidates:
        if candidate is not None and not callable(candidate):
            array = np.asarray(candidate)
            if array.ndim == 2:
                return array.shape[0]
    return 1


def _check_voltage_output(controller: Controller) -> None:
    """Refuse a twist law: its step returns ``[v, ω]``, not volts; the plant needs a wheel-speed
    loop below it."""
    if getattr(controller, "output", "voltage") == "twist":
        raise ConfigError(
            "controller.output",
            "twist",
            "a controller of motor voltages: wrap a twist law in "
            "agvtrack.control.twist.TwistDrive (make_controller does for output = 'twist')",
        )


def _reference_at(ref: ReferenceSample, k: int) -> ReferenceSample:
    """The reference at sample ``k``: scalar fields, or (B,) fields for per-member references."""
    return ReferenceSample(
        **{f.name: getattr(ref, f.name)[..., k] for f in fields(ReferenceSample)}
    )


def _as_references(reference: Reference | Sequence[Reference]) -> list[Reference] | None:
    """``None`` for one reference shared by the batch, else the list of per-member references."""
    if isinstance(reference, Reference):
        return None
    if isinstance(reference, Sequence) and not isinstance(reference, str | bytes):
        references = list(reference)
        if references and all(isinstance(r, Reference) for r in references):
            return references
    raise ConfigError(
        "reference", type(reference).__name__, "a Reference or a non-empty sequence of them"
    )


def _step_count(duration: float | None, natural: float, dt: float) -> tuple[float, int]:
    """Duration [s] and number of RK4 steps.

    An explicit ``duration`` must be a whole number of steps (within 1e-9 relative). A
    reference's natural duration (``duration=None``) is rounded to the nearest step grid point,
    halves up, and at least one step: 12.3456 s at dt = 0.01 s runs 1235 steps, 12.35 s.
    """
    if duration is None:
        if not (np.isfinite(natural) and natural > 0):
            raise ConfigError("reference.duration", natural, "a finite number > 0 [s]")
        if not (np.isfinite(dt) and 0 < dt):
            raise ConfigError("sim.dt", dt, "a finite number > 0 [s]")
        n_steps = max(1, int(np.floor(natural / dt + 0.5)))
        return n_steps * dt, n_steps
    if not (np.isfinite(duration) and duration > 0):
        raise ConfigError("sim.duration", duration, "a finite number > 0 [s]")
    if not (np.isfinite(dt) and 0 < dt <= duration):
        raise ConfigError("sim.dt", dt, f"a number in (0, duration = {duration}] [s]")
    n_steps = round(duration / dt)
    if abs(n_steps * dt - duration) > 1e-9 * duration:
        raise ConfigError("sim.duration", duration, f"a whole number of steps dt = {dt} s")
    return duration, n_steps


def simulate(
    vehicle: Vehicle,
    controller: Controller,
    reference: Reference | Sequence[Reference],
    *,
    duration: float | None = None,
    dt: float = 0.01,
    batch_size: int | None = None,
    initial_state: np.ndarray | None = None,
    pose_offset: np.ndarray | None = None,
    voltage_limit: float | None = None,
    measurement_noise: np.ndarray | None = None,
    common_noise: bool = False,
    measurement_noise_series: np.ndarray | None = None,
    load_torque: LoadTorque = None,
    seed: int | None = 0,
    state_bound: float = 1e4,
    on_divergence: Literal["raise", "flag"] = "raise",
    progress: bool = False,
    kernel: Literal["auto", "numpy"] = "auto",
    plant_changes: PlantChanges = None,
) -> SimResult:
    """Simulate a batch of vehicles under a sampled controller tracking a reference.

    Parameters
    ----------
    vehicle : Vehicle
        The plant (its parameters may be arrays of shape ``(B,)`` for parameter studies).
    controller : Controller
        Sampled every ``controller.sample_time`` seconds, which must be a multiple of ``dt``.
    reference : Reference or sequence of Reference
        Desired trajectory: one for the whole batch, or one per member (then B is the length
        of the sequence, and member ``i`` tracks ``reference[i]`` exactly as in a separate run).
    duration : float, optional
        Simulated time [s], a whole number of steps ``dt``. By default the reference's natural
        duration, rounded to the nearest step (halves up). Per-member references must then all
        have the same rounded duration; with an explicit ``duration`` they may differ (each
        reference continues past its own end as its ``sample`` defines).
    dt : float
        RK4 step [s]. The default 0.01 s keeps the position error against a tight
        ``solve_ivp`` below 1e-6 m over 40 s.
    batch_size : int, optional
        Number of vehicles B; inferred from ``initial_state``, ``pose_offset``, ``load_torque``,
        array-valued vehicle parameters or the number of references if omitted.
    initial_state : array_like, shape (n,) or (B, n), optional
        Initial plant state. By default each vehicle starts at rest on its reference's initial
        pose (currents zero).
    pose_offset : array_like, shape (3,) or (B, 3), optional
        Added to the initial ``[x, y, θ]`` [m, m, rad].
    voltage_limit : float, optional
        Actuator saturation: applied voltages are clipped to ±``voltage_limit`` [V].
    measurement_noise : array_like, shape (n,), optional
        Standard deviations of white Gaussian noise added to the state the controller sees
        (units of each state component). Seeded by ``seed``.
    common_noise : bool
        Every batch member sees the same noise realisation: one ``(n,)`` draw per controller
        sample, broadcast to the batch, so members that differ only in their controller are
        compared under identical noise (a fair comparison of tuning candidates). With the
        default ``False`` each member gets its own ``(B, n)`` draw per sample. Without
        ``measurement_noise`` it has no effect.
    measurement_noise_series : array_like, shape (B, K, n), optional
        Precomputed noise added to the state member ``b`` measures at its ``k``-th controller
        sample (units of each state component; ``K`` at least the run's number of samples,
        ``ceil(duration / sample_time)``). A member's noise is then the same in whatever batch
        it runs, which a generator drawing ``(B, n)`` per sample cannot give. Not together with
        ``measurement_noise``.
    load_torque : array_like of shape (2,) or (B, 2), or callable ``t -> array``, optional
        Load torque ``T_L`` on each wheel ``[right, left]`` [N·m], opposing motion (eq. 25).
    seed : int, optional
        Seed of the measurement-noise generator.
    state_bound : float
        A state component whose magnitude exceeds this (or any non-finite value) is divergence.
    on_divergence : {"raise", "flag"}
        ``"raise"`` raises :class:`~agvtrack.errors.SimulationDiverged`; ``"flag"`` freezes the
        diverged members, marks them in ``SimResult.diverged`` and carries on (for tuning).
    progress : bool
        Show a progress bar.
    kernel : {"auto", "numpy"}
        ``"auto"`` runs the compiled kernel when the controller has one
        (:mod:`agvtrack.sim.kernels`), the NumPy loop otherwise; ``"numpy"`` always runs the
        NumPy loop. ``SimResult.info["kernel"]`` says which ran.
    plant_changes : sequence of (float, Vehicle), optional
        A plant that changes during the run (a payload picked up, a motor that wears):
        ``[(t_1, vehicle_1), ...]`` with increasing times in ``(0, duration)`` [s]; from the
        first step starting at or after ``t_i`` (``k·dt ≥ t_i``) the plant is ``vehicle_i``
        (same state layout, parameters numbers or ``(B,)`` arrays), the state carrying over.
        The controller is not told. Runs the NumPy loop (``kernel="auto"`` falls back to it);
        the result equals separate runs of the segments, each started from the state where
        the previous one ended.

    Returns
    -------
    SimResult
    """
    if kernel not in KERNELS:
        raise ConfigError("sim.kernel", kernel, f"one of {list(KERNELS)}")
    _check_voltage_output(controller)
    references = _as_references(reference)
    duration, n_steps = _run_length(reference, references, duration, dt)
    hold_steps = _hold_steps(controller.sample_time, dt)
    if on_divergence not in ("raise", "flag"):
        raise ConfigError("sim.on_divergence", on_divergence, "'raise' or 'flag'")
    if voltage_limit is not None and not (np.isfinite(voltage_limit) and voltage_limit > 0):
        raise ConfigError("sim.voltage_limit", voltage_limit, "a number > 0 [V] or none")

    changes = _check_plant_changes(plant_changes, vehicle, duration, dt)
    for plant in [vehicle, *(v for _, v in changes)]:
        _check_armature_step(plant, dt)
    n = vehicle.n_states
    batch = _run_batch_size(
        batch_size, vehicle, changes, references, (initial_state, pose_offset, load_torque)
    )
    check_memory(
        "sim.duration",
        duration,
        simulation_bytes(n_steps, batch, n),
        f"the time series of {batch} member(s) × {n_steps} steps",
    )
    t = np.arange(n_steps + 1) * dt
    ref = _sampled_reference(reference, references, t)
    state = _initial_state(reference, references, ref, initial_state, pose_offset, (batch, n))

    n_samples = -(-n_steps // hold_steps)
    noise_std = _noise_std(measurement_noise, n)
    if not isinstance(common_noise, bool | np.bool_):
        raise ConfigError("sim.common_noise", common_noise, "True or False")
    noise_shape = (n,) if common_noise else (batch, n)
    rng = _noise_generator(seed, noise_std is not None)
    noise_series = _check_noise_series(measurement_noise_series, noise_std, (batch, n_samples, n))
    constant_load = None
    if load_torque is not None and not callable(load_torque):
        constant_load = _as_batch(load_torque, batch, 2, "sim.load_torque")

    controller.reset(batch)
    compiled = kernel == "auto" and not changes
    spec = _compiled_spec(controller, batch, n_samples) if compiled else None
    wall_start = _time.perf_counter()
    bar = _ProgressBar(n_steps, f"simulating {batch} × {duration:g} s") if progress else None
    # the fields' order of _RunSettings
    settings = _RunSettings(
        vehicle, t, ref, hold_steps, dt, controller.sample_time, voltage_limit, noise_std,
        noise_shape, rng, load_torque, constant_load, state_bound, on_divergence, bar,
        tuple(changes), noise_series,
    )  # fmt: skip
    states, volts, currents, diverged, compiled = _run_loop(spec, controller, state, settings)
    wall_time = _time.perf_counter() - wall_start
    names = reference.name if references is None else [r.name for r in references]
    info = _run_info(controller, names, settings, duration, (batch, common_noise), wall_time)
    info |= {"kernel": "compiled" if spec is not None else "numpy", "compiled_time": compiled}
    return SimResult(t, states, ref, volts, currents, diverged, info)


def _compiled_spec(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    """The controller packed for the compiled loop, or ``None`` (it has no kernel)."""
    from agvtrack.sim.kernels import kernel_spec

    return kernel_spec(controller, batch, n_samples)


def _run_loop(
    spec: KernelSpec | None, controller: Controller, state: np.ndarray, run: _RunSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float | None]:
    """Run the compiled loop (with a ``spec``) or the NumPy loop, closing the progress bar:
    states, voltages [V], currents [A], divergence flags and the wall time spent in compiled
    code [s] (``None`` for the NumPy loop)."""
    compiled_time = None
    try:
        if spec is not None:
            states, voltages_log, currents, diverged, compiled_time = _run_kernel(spec, state, run)
        else:
            states, voltages_log, currents, diverged = _run_numpy(controller, state, run)
    except BaseException:  # a raised divergence or Ctrl-C must not leave the bar running
        if run.bar is not None:
            run.bar.close(failed=True)
        raise
    if run.bar is not None:
        run.bar.close()
    if currents is None:
        currents = _plant_currents(run.vehicle, list(run.plant_steps), states, voltages_log)
    return states, voltages_log, currents, diverged, compiled_time


def _run_info(
    controller: Controller,
    reference_names: str | list[str],
    run: _RunSettings,
    duration: float,
    members: tuple[int, bool],
    wall_time: float,
) -> dict:
    """``SimResult.info`` of a run (the ``kernel`` entry aside): ``members`` is the batch size
    and whether the members share one noise realisation, ``wall_time`` the loop's [s]."""
    batch, common_noise = members
    info = {
        "dt": run.dt,
        "duration": duration,
        "batch_size": batch,
        "sample_time": controller.sample_time,
        "voltage_limit": run.voltage_limit,
        "measurement_noise": None if run.noise_std is None else run.noise_std.tolist(),
        "common_noise": bool(common_noise),
        "measurement_noise_series": run.noise_series is not None,
        "controller": controller.config(),
        "reference": reference_names,
        "kernel": None,
        "wall_time": wall_time,
    }
    if run.plant_steps:
        info["plant_changes"] = [
            {"t": float(run.t[k]), "params": v.params.to_dict()} for k, v in run.plant_steps
        ]
    return info


def _run_length(
    reference: Reference | Sequence[Reference],
    references: list[Reference] | None,
    duration: float | None,
    dt: float,
) -> tuple[float, int]:
    """The run's duration [s] and number of steps ``dt`` [s] (:func:`_step_count`): per-member
    references without an explicit ``duration`` must all round to the same number of steps."""
    if references is None:
        natural = reference.duration
    else:
        naturals = [r.duration for r in references]
        natural = naturals[0]
        if duration is None:
            counts = {_step_count(None, d, dt)[1] for d in naturals}
            if len(counts) > 1:
                raise ConfigError(
                    "sim.duration",
                    None,
                    "a duration [s] for references of different durations "
                    f"({min(naturals):g} to {max(naturals):g} s)",
                )
    duration, n_steps = _step_count(duration, natural, dt)
    if not (np.isfinite(dt) and 0 < dt <= duration):
        raise ConfigError("sim.dt", dt, f"a number in (0, duration = {duration}] [s]")
    return duration, n_steps


def _hold_steps(sample_time: float, dt: float) -> int:
    """Plant steps ``dt`` [s] per controller sample of ``sample_time`` [s] (a whole number)."""
    ratio = sample_time / dt
    hold_steps = round(ratio)
    if hold_steps < 1 or abs(ratio - hold_steps) > 1e-9 * max(1.0, ratio):
        raise ConfigError(
            "controller.sample_time",
            sample_time,
            f"an integer multiple of the simulation step dt = {dt} s",
        )
    return hold_steps


def _run_batch_size(
    batch_size: int | None,
    vehicle: Vehicle,
    changes: list[tuple[int, Vehicle]],
    references: list[Reference] | None,
    candidates: tuple[object, ...],
) -> int:
    """The number of members B: given, or inferred from the arrays of ``candidates`` (initial
    state, pose offset, load), the vehicle's per-member parameters or the references; every
    plant's parameters must be numbers or (B,) arrays."""
    batch = _infer_batch_size(batch_size, *candidates)
    parameter_shape = _parameter_shape(vehicle)
    if parameter_shape and batch_size is None and batch == 1:
        batch = parameter_shape[0]
    if references is not None:
        if batch_size is None and batch == 1:
            batch = len(references)
        if len(references) != batch:
            raise ConfigError(
                "reference",
                f"a sequence of {len(references)} references",
                f"one reference, or {batch} (one per batch member)",
            )
    for field, shape in [
        ("vehicle parameters", parameter_shape),
        *(
            (f"sim.plant_changes[{i}] parameters", _parameter_shape(v))
            for i, (_, v) in enumerate(changes)
        ),
    ]:
        if shape not in ((), (1,), (batch,)):
            raise ConfigError(
                field,
                f"arrays of shape {shape}",
                f"numbers or arrays of shape ({batch},), one value per batch member",
            )
    return batch


#: The references whose ``sample`` at ``t = 0`` is, bit for bit, the first row of their
#: sample over a run's time grid (each sample is computed point by point, at ``t = 0`` from
#: exact zeros): their initial pose is taken from the run's sample instead of sampled again
#: (``tests/sim/test_call_overhead.py``). Any other class, a subclass included, is asked for
#: its ``initial_pose``.
_POINTWISE_REFERENCES: frozenset[type] = frozenset(
    {Circle, Line, Lemniscate, Sinusoid, RoundedSquare, Waypoints}
)


def _initial_state(
    reference: Reference | Sequence[Reference],
    references: list[Reference] | None,
    ref: ReferenceSample,
    initial_state: np.ndarray | None,
    pose_offset: np.ndarray | None,
    shape: tuple[int, int],
) -> np.ndarray:
    """The (B, n) initial plant state: given, or at rest on each reference's initial pose
    (``ref``: the references sampled on the run's time grid); plus the pose offset
    [m, m, rad]."""
    batch, n = shape
    if initial_state is None:
        state = np.zeros((batch, n))
        members = [reference] if references is None else references
        if all(type(r) in _POINTWISE_REFERENCES for r in members):
            # the sample's first time is 0: its first row is each reference's initial pose
            state[:, 0] = ref.x[..., 0]
            state[:, 1] = ref.y[..., 0]
            state[:, 2] = ref.theta[..., 0]
        else:
            state[:, :3] = np.asarray([r.initial_pose for r in members], dtype=float)
    else:
        state = _as_batch(initial_state, batch, n, "sim.initial_state")
    if pose_offset is not None:
        state[:, :3] += _as_batch(pose_offset, batch, 3, "sim.pose_offset")
    return state


def _noise_generator(seed: object, draws: bool) -> np.random.Generator | None:
    """The measurement noise's generator (``np.random.default_rng(seed)``) for a run that
    ``draws`` noise, else ``None``; a seed NumPy would refuse is refused either way, with
    NumPy's error (a run without noise skips building the generator it would not use)."""
    if draws or not (seed is None or (type(seed) is int and seed >= 0)):
        return np.random.default_rng(seed)
    return None


def _noise_std(measurement_noise: np.ndarray | None, n: int) -> np.ndarray | None:
    """The measurement noise's standard deviations (n,), checked; ``None`` without noise."""
    if measurement_noise is None:
        return None
    noise_std = np.asarray(measurement_noise, dtype=float)
    if noise_std.shape != (n,) or np.any(noise_std < 0) or not np.all(np.isfinite(noise_std)):
        raise ConfigError("sim.measurement_noise", measurement_noise, f"{n} finite stds >= 0")
    return noise_std


def _sampled_reference(
    reference: Reference | Sequence[Reference], references: list[Reference] | None, t: np.ndarray
) -> ReferenceSample:
    """The reference sampled at the times ``t`` [s]: scalar series, or (B, T) per member."""
    if references is None:
        return reference.sample(t)
    samples = [r.sample(t) for r in references]
    return ReferenceSample(
        **{
            f.name: (t if f.name == "t" else np.stack([getattr(s, f.name) for s in samples]))
            for f in fields(ReferenceSample)
        }
    )


def _plant_currents(
    vehicle: Vehicle,
    changes: list[tuple[int, Vehicle]],
    states: np.ndarray,
    voltages_log: np.ndarray,
) -> np.ndarray:
    """The armature currents (B, T + 1, 2) [A] of a NumPy run, each segment by its plant."""
    batch, steps = states.shape[:2]
    # Array parameters of shape (B,) broadcast against the trailing batch axis, so the
    # (B, T) series is evaluated as (T, B): each member's parameters meet its own samples.
    currents = np.empty((batch, steps, 2))
    bounds = [0, *(k for k, _ in changes), steps]
    plants = [vehicle, *(v for _, v in changes)]
    for plant, lo, hi in zip(plants, bounds[:-1], bounds[1:], strict=True):
        currents[:, lo:hi] = plant.currents(
            states[:, lo:hi].swapaxes(0, 1), voltages_log[:, lo:hi].swapaxes(0, 1)
        ).swapaxes(0, 1)
    return currents


@dataclass(frozen=True, slots=True)
class _RunSettings:
    """What both loops need besides the controller and the initial state (validated by
    :func:`simulate`): the plant, the time grid [s] and sampled reference, ``hold_steps`` plant
    steps of ``dt`` [s] per controller sample of ``sample_time`` [s], the actuator limit [V],
    the noise (standard deviations, draw shape and generator, or a precomputed series of shape
    (samples, B, n)), the loads (callable or constant (B, 2) [N·m]), the divergence settings and
    an optional progress bar."""

    vehicle: Vehicle
    t: np.ndarray
    ref: ReferenceSample
    hold_steps: int
    dt: float
    sample_time: float
    voltage_limit: float | None
    noise_std: np.ndarray | None
    noise_shape: tuple[int, ...]
    rng: np.random.Generator | None
    load_torque: LoadTorque
    constant_load: np.ndarray | None
    state_bound: float
    on_divergence: str
    bar: _ProgressBar | None
    plant_steps: tuple[tuple[int, Vehicle], ...] = ()
    noise_series: np.ndarray | None = None


def _run_numpy(
    controller: Controller, state: np.ndarray, run: _RunSettings
) -> tuple[np.ndarray, np.ndarray, None, np.ndarray]:
    """The reference loop: one vectorised RK4 step of the whole batch at a time.

    ``plant_steps``: ``(k, vehicle)`` pairs, the plant from step ``k`` on (increasing ``k``).
    """
    from threadpoolctl import threadpool_limits

    batch, n = state.shape
    n_steps = len(run.t) - 1
    states = np.empty((batch, n_steps + 1, n))
    voltages_log = np.empty((batch, n_steps + 1, 2))
    diverged = np.zeros(batch, dtype=bool)
    frozen = np.empty_like(state)
    derivative = run.vehicle.derivative
    pending = list(run.plant_steps)
    voltages = np.zeros((batch, 2))
    # Small matrix products inside controllers (filter state spaces) must not depend on the
    # BLAS thread count: pin it to one thread for the loop.
    with threadpool_limits(limits=1, user_api="blas"):
        for k in range(n_steps):
            states[:, k] = state
            while pending and pending[0][0] <= k:
                derivative = pending.pop(0)[1].derivative
            if k % run.hold_steps == 0:
                if run.noise_series is not None:
                    measured = state + run.noise_series[k // run.hold_steps]
                elif run.noise_std is not None:
                    measured = state + run.noise_std * run.rng.standard_normal(run.noise_shape)
                else:
                    measured = state
                voltages = np.asarray(
                    controller.step(Observation(run.t[k], measured, _reference_at(run.ref, k))),
                    float,
                )
                if run.voltage_limit is not None:
                    clipped = np.clip(voltages, -run.voltage_limit, run.voltage_limit)
                    if not np.array_equal(clipped, voltages):
                        controller.applied(clipped)
                    voltages = clipped
                if diverged.any():
                    voltages = np.where(diverged[:, None], 0.0, voltages)
            voltages_log[:, k] = voltages
            load = run.constant_load
            if run.load_torque is not None and run.constant_load is None:
                load = _as_batch(run.load_torque(run.t[k]), batch, 2, "sim.load_torque(t)")

            k1 = derivative(state, voltages, load)
            k2 = derivative(state + (0.5 * run.dt) * k1, voltages, load)
            k3 = derivative(state + (0.5 * run.dt) * k2, voltages, load)
            k4 = derivative(state + run.dt * k3, voltages, load)
            new_state = state + (run.dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)

            if not np.abs(new_state).max() <= run.state_bound:
                bad = ~np.all(np.abs(new_state) <= run.state_bound, axis=1) & ~diverged
                if bad.any():
                    first = int(np.flatnonzero(bad)[0])
                    if run.on_divergence == "raise":
                        raise SimulationDiverged(
                            float(run.t[k + 1]),
                            first,
                            _divergence_detail(new_state[first], run.state_bound),
                        )
                    frozen[bad] = state[bad]
                    diverged |= bad
            if diverged.any():
                # frozen members stay frozen, also on steps where they are back within the bound
                new_state[diverged] = frozen[diverged]
            state = new_state
            if run.bar is not None:
                run.bar.advance(k)
    states[:, -1] = state
    voltages_log[:, -1] = voltages
    return states, voltages_log, None, diverged


def _check_noise_series(
    series: np.ndarray | None, noise_std: np.ndarray | None, needed: tuple[int, int, int]
) -> np.ndarray | None:
    """The ``measurement_noise_series`` as (samples, B, n), contiguous; ``None`` without one."""
    if series is None:
        return None
    if noise_std is not None:
        raise ConfigError(
            "sim.measurement_noise_series", "an array", "not together with sim.measurement_noise"
        )
    batch, samples, n = needed
    arr = checked_array("sim.measurement_noise_series", series, (batch, None, n))
    if arr.shape[1] < samples:
        raise ConfigError(
            "sim.measurement_noise_series",
            f"shape {arr.shape}",
            f"at least {samples} samples (the run's controller samples) on axis 1",
        )
    return np.ascontiguousarray(arr[:, :samples].swapaxes(0, 1))


#: The parameter shape of each live plant with the parameters it was found from (a
#: ``VehicleParams`` is frozen: the same object has the same shape).
_PARAMETER_SHAPES: weakref.WeakKeyDictionary[Vehicle, tuple[object, tuple[int, ...]]] = (
    weakref.WeakKeyDictionary()
)


def _parameter_shape(vehicle: Vehicle) -> tuple[int, ...]:
    """The broadcast shape of the plant's parameters (``()`` for numbers), found once per
    plant and parameter object."""
    params = vehicle.params
    cacheable = type(vehicle) is Vehicle
    if cacheable:
        known = _PARAMETER_SHAPES.get(vehicle)
        if known is not None and known[0] is params:
            return known[1]
    values = (getattr(params, f.name) for f in fields(params))
    # numbers (the usual case) have no shape to broadcast
    shapes = [np.shape(v) for v in values if not isinstance(v, str | float | int)]
    shape = np.broadcast_shapes(*shapes) if shapes else ()
    if cacheable:
        _PARAMETER_SHAPES[vehicle] = (params, shape)
    return shape


def _check_armature_step(vehicle: Vehicle, dt: float) -> None:
    if isinstance(vehicle.params.armature_inductance, float | int):
        if vehicle.params.armature_inductance <= 0:
            return  # no armature inductance (the usual model): no electrical time constant
    inductance = np.asarray(vehicle.params.armature_inductance, dtype=float)
    if np.any(inductance > 0):
        # RK4's stability interval on the real axis is |λ dt| < 2.785; the armature pole is R/L.
        inductance, resistance = np.broadcast_arrays(
            inductance, np.asarray(vehicle.params.armature_resistance, dtype=float)
        )
        tau_e = float(np.min(inductance[inductance > 0] / resistance[inductance > 0]))
        if dt > 2.5 * tau_e:
            raise ConfigError(
                "sim.dt",
                dt,
                f"a step below 2.5 L_a/R_a = {2.5 * tau_e:.3g} s: the armature time constant "
                f"L_a/R_a = {tau_e:.3g} s makes larger RK4 steps unstable",
            )


def _check_plant_changes(
    plant_changes: PlantChanges, vehicle: Vehicle, duration: float, dt: float
) -> list[tuple[int, Vehicle]]:
    """``(first step, vehicle)`` of each change, validated."""
    if plant_changes is None:
        return []
    allowed = "a sequence of (time [s], Vehicle) pairs with increasing times in (0, duration)"
    if isinstance(plant_changes, str | bytes) or not isinstance(plant_changes, Sequence):
        raise ConfigError("sim.plant_changes", type(plant_changes).__name__, allowed)
    out: list[tuple[int, Vehicle]] = []
    previous = 0.0
    for i, entry in enumerate(plant_changes):
        field = f"sim.plant_changes[{i}]"
        if not (isinstance(entry, Sequence) and len(entry) == 2):
            raise ConfigError(field, repr(entry), "a (time [s], Vehicle) pair")
        time, plant = entry
        if not isinstance(plant, Vehicle):
            raise ConfigError(field, type(plant).__name__, "a Vehicle as the second item")
        if plant.n_states != vehicle.n_states:
            raise ConfigError(
                field,
                f"a plant of {plant.n_states} states",
                f"the {vehicle.n_states} states of the simulated vehicle",
            )
        if (
            isinstance(time, bool)
            or not isinstance(time, int | float | np.integer | np.floating)
            or not (previous < time < duration)
        ):
            raise ConfigError(
                field, time, f"a time in ({previous:g}, {duration:g}) [s], increasing"
            )
        previous = float(time)
        out.append((int(np.ceil(float(time) / dt - 1e-9)), plant))
    return out


def _divergence_detail(bad_state: np.ndarray, state_bound: float) -> str:
    if not np.all(np.isfinite(bad_state)):
        return "non-finite state"
    return f"a state component exceeded ±{state_bound:g}"


# Fewer members than this run on one thread.
_PARALLEL_FROM = 4

# Noise and time-varying loads are drawn or evaluated in Python, a chunk of samples at a time,
# so that their memory stays bounded for large batches (about this many numbers per chunk).
_CHUNK_NUMBERS = 1 << 21


#: The context of the chunks after a run's first (a nullcontext can be entered again).
_NO_LOCK = contextlib.nullcontext()


def _run_kernel(
    spec: KernelSpec, state: np.ndarray, run: _RunSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """The compiled loop (:mod:`agvtrack.sim.kernels`), chunk by chunk over time; the last
    item is the wall time of the compiled calls [s]."""

    from agvtrack.sim._loops import closed_loop
    from agvtrack.sim.kernels import first_run_lock, plant_constants

    batch, n = state.shape
    n_steps = len(run.t) - 1
    names = ("x", "y", "theta", "v", "omega", "dv", "domega")
    ref_table = np.empty((*np.shape(run.ref.x), len(names)))
    for i, name in enumerate(names):
        ref_table[..., i] = getattr(run.ref, name)
    if ref_table.ndim == 2:
        ref_table = ref_table[None]
    plant = plant_constants(run.vehicle, batch)
    state = np.ascontiguousarray(state, dtype=float)
    held = np.zeros((batch, 2))
    states = np.empty((batch, n_steps + 1, n))
    voltages_log = np.empty((batch, n_steps + 1, 2))
    currents = np.empty((batch, n_steps + 1, 2))
    diverged = np.zeros(batch, dtype=np.bool_)
    div_step = np.full(batch, -1, dtype=np.int64)
    frozen = np.zeros((batch, n))
    controller = (spec.ints, spec.params, spec.table, np.ascontiguousarray(spec.state))
    carry = (state, held, diverged, div_step, frozen)
    outputs = (states, voltages_log, currents)
    settings = (
        float(run.dt),
        float(run.sample_time),
        0.0 if run.voltage_limit is None else float(run.voltage_limit),
        float(run.state_bound),
    )
    if run.noise_series is not None:
        noise_std = np.ones(n)  # the kernel measures s + std · row: here s + series exactly
    else:
        noise_std = np.zeros(n) if run.noise_std is None else run.noise_std

    per_sample = (int(np.prod(run.noise_shape)) if run.noise_std is not None else 0) + (
        2 * batch * run.hold_steps
        if run.load_torque is not None and run.constant_load is None
        else 0
    )
    samples_per_chunk = -(-n_steps // run.hold_steps)
    if per_sample:
        samples_per_chunk = max(1, min(samples_per_chunk, _CHUNK_NUMBERS // per_sample))
    if run.bar is not None:
        samples_per_chunk = max(1, min(samples_per_chunk, -(-n_steps // run.hold_steps) // 100))
    if spec.segment is not None:
        samples_per_chunk = spec.segment.samples
    chunk = samples_per_chunk * run.hold_steps
    empty_noise = np.zeros((0, 1, n))
    # Members run in parallel over numba's threads; a handful of members do not pay for waking
    # the other threads (on a busy machine that costs more than the run), nor do the short
    # segments of a learning controller between its Python updates (measured: B = 7 online
    # LM runs took 2.6 times as long on two threads as on one). Those run serially, without
    # starting the threading layer at all (which lets reproduce fork after such runs).
    serial = batch < _PARALLEL_FROM or spec.segment is not None
    compiled_time = 0.0
    for k0 in range(0, n_steps, chunk):
        k1 = min(n_steps, k0 + chunk)
        n_samples = -(-(k1 - k0) // run.hold_steps)
        if run.noise_series is not None:
            first = k0 // run.hold_steps
            noise = run.noise_series[first : first + n_samples]
        elif run.noise_std is None:
            noise = empty_noise
        else:
            noise = run.rng.standard_normal((n_samples, *run.noise_shape))
            noise = noise.reshape(n_samples, 1 if len(run.noise_shape) == 1 else batch, n)
        if run.load_torque is None:
            loads, load_mode = np.zeros((1, 1, 2)), 0
        elif run.constant_load is not None:
            loads, load_mode = run.constant_load[None], 1
        else:
            loads = np.stack(
                [
                    _as_batch(run.load_torque(run.t[k]), batch, 2, "sim.load_torque(t)")
                    for k in range(k0, k1)
                ]
            )
            load_mode = 2
        with first_run_lock((spec.family, serial)) if k0 == 0 else _NO_LOCK:
            loop_start = _time.perf_counter()
            closed_loop(
                spec.family,
                serial,
                controller,
                (k0, k1, run.hold_steps),
                (*settings, load_mode, run.on_divergence == "flag"),
                (plant, ref_table, noise_std, noise, loads),
                carry,
                outputs,
            )
            compiled_time += _time.perf_counter() - loop_start
        if run.on_divergence == "raise" and div_step.max() >= 0:
            first = int(np.argmin(np.where(div_step >= 0, div_step, np.iinfo(np.int64).max)))
            detail = _divergence_detail(frozen[first], run.state_bound)
            raise SimulationDiverged(float(run.t[div_step[first]]), first, detail)
        if spec.segment is not None:
            spec.segment.between(run.t[k0 : k1 : run.hold_steps], controller)
        if run.bar is not None:
            run.bar.advance(k1 - 1)
    states[:, -1] = state
    voltages_log[:, -1] = held
    currents[:, -1] = run.vehicle.batch_currents(state, held)
    return states, voltages_log, currents, diverged, compiled_time


class _ProgressBar:
    """A rich progress bar that updates about a hundred times per run."""

    def __init__(self, total: int, description: str) -> None:
        from agvtrack.progress import progress_bar

        self._progress = progress_bar(transient=True)
        self._task = self._progress.add_task(description, total=total)
        self._every = max(1, total // 100)
        self._progress.start()

    def advance(self, k: int) -> None:
        if (k + 1) % self._every == 0:
            self._progress.update(self._task, completed=k + 1)

    def close(self, failed: bool = False) -> None:
        """Stop the bar; after a failure, off a terminal, without a last line (the error's
        own line follows)."""
        from agvtrack.progress import LineProgress

        if failed and isinstance(self._progress, LineProgress):
            self._progress.stop(flush=False)
        else:
            self._progress.stop()
