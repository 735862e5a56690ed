"""The closed-loop simulator: a batch of vehicles, a sampled controller, a reference.

The plant is integrated by the classical fixed-step fourth-order Runge–Kutta method with step
``dt``. The controller is sampled every ``controller.sample_time`` seconds (an integer multiple of
``dt``) and its voltages are held constant between samples (zero-order hold), as a digital
controller driving a motor amplifier would. Load torques are held over each plant step.

Everything carries a leading batch axis: ``B`` vehicles, parameter sets or initial conditions run
in one vectorised simulation, which is what makes tuning, Monte-Carlo studies and closed-loop
Jacobians cheap.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Literal

import numpy as np

from agvtrack import metrics as _metrics
from agvtrack.control.base import Controller, Observation
from agvtrack.errors import ConfigError, SimulationDiverged
from agvtrack.io import atomic_write_text, read_npz, write_npz
from agvtrack.trajectory import Reference, ReferenceSample
from agvtrack.vehicle import Vehicle

LoadTorque = np.ndarray | Callable[[float], np.ndarray] | None
STATE_LABELS = ("x", "y", "theta", "v", "omega", "i_R", "i_L")


@dataclass
class SimResult:
    """Time series of one batched closed-loop run.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Time grid [s].
    state : ndarray, shape (B, T, n)
        True plant state ``[x, y, θ, v, ω(, i_R, i_L)]``.
    reference : ReferenceSample
        Reference on the time grid (fields of shape ``(T,)``).
    voltages : ndarray, shape (B, T, 2)
        Applied motor voltages ``[E_R, E_L]`` [V] (after saturation); the value at sample k is
        the one held over ``[t_k, t_{k+1})``; the last sample repeats the previous one.
    currents : ndarray, shape (B, T, 2)
        Armature currents [A].
    diverged : ndarray of bool, shape (B,)
        Members whose simulation diverged (only with ``on_divergence="flag"``; their state is
        frozen from the first bad step on).
    info : dict
        Settings and wall time of the run.
    """

    t: np.ndarray
    state: np.ndarray
    reference: ReferenceSample
    voltages: np.ndarray
    currents: np.ndarray
    diverged: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def batch_size(self) -> int:
        """Number of batch members B."""
        return self.state.shape[0]

    @property
    def heading_error(self) -> np.ndarray:
        """Wrapped heading error ``θ_d − θ`` [rad], shape (B, T)."""
        return _metrics.heading_error(self.reference.theta, self.state[..., 2])

    @property
    def speed_error(self) -> np.ndarray:
        """Speed error ``v_d − v`` [m/s], shape (B, T)."""
        return _metrics.speed_error(self.reference.v, self.state[..., 3])

    @property
    def position_error(self) -> np.ndarray:
        """Distance from the reference point at the same time [m], shape (B, T)."""
        ref = self.reference
        return _metrics.position_error(ref.x, ref.y, self.state[..., 0], self.state[..., 1])

    def robot_frame_errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Along-track, cross-track [m] and heading [rad] errors in the robot frame, each (B, T)."""
        ref = self.reference
        s = self.state
        return _metrics.robot_frame_errors(ref.x, ref.y, ref.theta, s[..., 0], s[..., 1], s[..., 2])

    @property
    def along_track(self) -> np.ndarray:
        """Along-track error [m], shape (B, T)."""
        return self.robot_frame_errors()[0]

    @property
    def cross_track(self) -> np.ndarray:
        """Cross-track error [m], shape (B, T)."""
        return self.robot_frame_errors()[1]

    def metrics(self) -> dict[str, np.ndarray]:
        """Tracking metrics of every batch member (see :func:`agvtrack.metrics.tracking_summary`).

        Returns
        -------
        dict of str to ndarray of shape (B,)
        """
        return _metrics.tracking_summary(
            self.t,
            self.heading_error,
            self.speed_error,
            self.position_error,
            self.cross_track,
            self.voltages,
            self.currents,
        )

    def to_csv(self, path: str | Path, member: int = 0) -> Path:
        """Write one batch member's time series as CSV (one row per sample), atomically."""
        if not 0 <= member < self.batch_size:
            raise ConfigError("member", member, f"an index in [0, {self.batch_size})")
        ref = self.reference
        n = self.state.shape[-1]
        columns = {"t": self.t}
        columns |= {STATE_LABELS[i]: self.state[member, :, i] for i in range(n)}
        columns |= {f"{name}_ref": getattr(ref, name) for name in ("x", "y", "theta", "v", "omega")}
        columns |= {
            "E_R": self.voltages[member, :, 0],
            "E_L": self.voltages[member, :, 1],
            "i_R": self.currents[member, :, 0],
            "i_L": self.currents[member, :, 1],
            "heading_error": self.heading_error[member],
            "speed_error": self.speed_error[member],
            "position_error": self.position_error[member],
            "cross_track": self.cross_track[member],
        }
        table = np.column_stack(list(columns.values()))
        lines = [",".join(columns)]
        lines += [",".join(f"{value:.10g}" for value in row) for row in table]
        return atomic_write_text(path, "\n".join(lines) + "\n")

    def save(self, path: str | Path) -> Path:
        """Save the whole result as a versioned NPZ file (no pickle)."""
        arrays = {
            "t": self.t,
            "state": self.state,
            "voltages": self.voltages,
            "currents": self.currents,
            "diverged": self.diverged,
        }
        arrays |= {
            f"reference_{f.name}": getattr(self.reference, f.name) for f in fields(ReferenceSample)
        }
        return write_npz(path, arrays, kind="sim_result")

    @classmethod
    def load(cls, path: str | Path) -> SimResult:
        """Load a result written by :meth:`save`."""
        arrays = read_npz(path, kind="sim_result")
        reference = ReferenceSample(
            **{f.name: arrays[f"reference_{f.name}"] for f in fields(ReferenceSample)}
        )
        return cls(
            t=arrays["t"],
            state=arrays["state"],
            reference=reference,
            voltages=arrays["voltages"],
            currents=arrays["currents"],
            diverged=arrays["diverged"],
        )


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


def _reference_at(ref: ReferenceSample, k: int) -> ReferenceSample:
    return ReferenceSample(**{f.name: getattr(ref, f.name)[k] for f in fields(ReferenceSample)})


def simulate(
    vehicle: Vehicle,
    controller: Controller,
    reference: Reference,
    *,
    duration: float | None = None,
    dt: float = 0.01,
    batch_size: int | None = None,
    initial_state: np.ndarray | None = None,
    pose_offset: np.ndarray | None = None,
    voltage_limit: float | None = None,
    measurement_noise: np.ndarray | None = None,
    common_noise: bool = False,
    load_torque: LoadTorque = None,
    seed: int | None = 0,
    state_bound: float = 1e4,
    on_divergence: Literal["raise", "flag"] = "raise",
    progress: bool = False,
) -> SimResult:
    """Simulate a batch of vehicles under a sampled controller tracking a reference.

    Parameters
    ----------
    vehicle : Vehicle
        The plant (its parameters may be arrays of shape ``(B,)`` for parameter studies).
    controller : Controller
        Sampled every ``controller.sample_time`` seconds, which must be a multiple of ``dt``.
    reference : Reference
        Desired trajectory.
    duration : float, optional
        Simulated time [s]; the reference's duration by default.
    dt : float
        RK4 step [s]. The default 0.01 s keeps the position error against a tight
        ``solve_ivp`` below 1e-6 m over 40 s.
    batch_size : int, optional
        Number of vehicles B; inferred from ``initial_state`` or ``pose_offset`` if omitted.
    initial_state : array_like, shape (n,) or (B, n), optional
        Initial plant state. By default each vehicle starts at rest on the reference's initial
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

    Returns
    -------
    SimResult
    """
    duration = reference.duration if duration is None else duration
    if not (np.isfinite(duration) and duration > 0):
        raise ConfigError("sim.duration", duration, "a finite number > 0 [s]")
    if not (np.isfinite(dt) and 0 < dt <= duration):
        raise ConfigError("sim.dt", dt, f"a number in (0, duration = {duration}] [s]")
    ratio = controller.sample_time / dt
    hold_steps = round(ratio)
    if hold_steps < 1 or abs(ratio - hold_steps) > 1e-9 * max(1.0, ratio):
        raise ConfigError(
            "controller.sample_time",
            controller.sample_time,
            f"an integer multiple of the simulation step dt = {dt} s",
        )
    if on_divergence not in ("raise", "flag"):
        raise ConfigError("sim.on_divergence", on_divergence, "'raise' or 'flag'")
    if voltage_limit is not None and not (np.isfinite(voltage_limit) and voltage_limit > 0):
        raise ConfigError("sim.voltage_limit", voltage_limit, "a number > 0 [V] or none")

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
    n_steps = round(duration / dt)
    if abs(n_steps * dt - duration) > 1e-9 * duration:
        raise ConfigError("sim.duration", duration, f"a whole number of steps dt = {dt} s")
    t = np.arange(n_steps + 1) * dt
    n = vehicle.n_states
    batch = _infer_batch_size(batch_size, initial_state, pose_offset, load_torque)
    parameter_shape = np.broadcast_shapes(
        *(
            np.shape(getattr(vehicle.params, f.name))
            for f in fields(vehicle.params)
            if not isinstance(getattr(vehicle.params, f.name), str)
        )
    )
    if parameter_shape and batch_size is None and batch == 1:
        batch = parameter_shape[0]
    if parameter_shape not in ((), (1,), (batch,)):
        raise ConfigError(
            "vehicle parameters",
            f"arrays of shape {parameter_shape}",
            f"numbers or arrays of shape ({batch},), one value per batch member",
        )

    if initial_state is None:
        x0, y0, theta0 = reference.initial_pose
        state0 = np.zeros(n)
        state0[:3] = (x0, y0, theta0)
        state = np.tile(state0, (batch, 1))
    else:
        state = _as_batch(initial_state, batch, n, "sim.initial_state")
    if pose_offset is not None:
        state[:, :3] += _as_batch(pose_offset, batch, 3, "sim.pose_offset")

    noise_std = None
    if measurement_noise is not None:
        noise_std = np.asarray(measurement_noise, dtype=float)
        if noise_std.shape != (n,) or np.any(noise_std < 0) or not np.all(np.isfinite(noise_std)):
            raise ConfigError("sim.measurement_noise", measurement_noise, f"{n} finite stds >= 0")
    if not isinstance(common_noise, bool | np.bool_):
        raise ConfigError("sim.common_noise", common_noise, "True or False")
    noise_shape = (n,) if common_noise else (batch, n)
    rng = np.random.default_rng(seed)

    constant_load = None
    if load_torque is not None and not callable(load_torque):
        constant_load = _as_batch(load_torque, batch, 2, "sim.load_torque")

    ref = reference.sample(t)
    states = np.empty((batch, n_steps + 1, n))
    voltages_log = np.empty((batch, n_steps + 1, 2))
    diverged = np.zeros(batch, dtype=bool)
    frozen = np.empty_like(state)

    derivative = vehicle.derivative
    controller.reset(batch)
    voltages = np.zeros((batch, 2))
    wall_start = _time.perf_counter()
    bar = _ProgressBar(n_steps, f"simulating {batch} × {duration:g} s") if progress else None

    for k in range(n_steps):
        states[:, k] = state
        if k % hold_steps == 0:
            measured = (
                state if noise_std is None else state + noise_std * rng.standard_normal(noise_shape)
            )
            voltages = np.asarray(
                controller.step(Observation(t[k], measured, _reference_at(ref, k))), float
            )
            if voltage_limit is not None:
                clipped = np.clip(voltages, -voltage_limit, voltage_limit)
                if not np.array_equal(clipped, voltages):
                    controller.applied(clipped)
                voltages = clipped
            if diverged.any():
                voltages = np.where(diverged[:, None], 0.0, voltages)
        voltages_log[:, k] = voltages
        load = constant_load
        if load_torque is not None and constant_load is None:
            load = _as_batch(load_torque(t[k]), batch, 2, "sim.load_torque(t)")

        k1 = derivative(state, voltages, load)
        k2 = derivative(state + (0.5 * dt) * k1, voltages, load)
        k3 = derivative(state + (0.5 * dt) * k2, voltages, load)
        k4 = derivative(state + dt * k3, voltages, load)
        new_state = state + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)

        if not np.abs(new_state).max() <= state_bound:
            bad = ~np.all(np.abs(new_state) <= state_bound, axis=1) & ~diverged
            if bad.any():
                first = int(np.flatnonzero(bad)[0])
                detail = (
                    "non-finite state"
                    if not np.all(np.isfinite(new_state[first]))
                    else f"a state component exceeded ±{state_bound:g}"
                )
                if on_divergence == "raise":
                    raise SimulationDiverged(float(t[k + 1]), first, detail)
                frozen[bad] = state[bad]
                diverged |= bad
        if diverged.any():
            # frozen members stay frozen, also on steps where they are back within the bound
            new_state[diverged] = frozen[diverged]
        state = new_state
        if bar is not None:
            bar.advance(k)

    states[:, -1] = state
    voltages_log[:, -1] = voltages
    if bar is not None:
        bar.close()
    wall_time = _time.perf_counter() - wall_start

    # Array parameters of shape (B,) broadcast against the trailing batch axis, so the (B, T)
    # series is evaluated as (T, B): each member's parameters meet its own samples.
    currents = vehicle.currents(states.swapaxes(0, 1), voltages_log.swapaxes(0, 1)).swapaxes(0, 1)
    info = {
        "dt": dt,
        "duration": duration,
        "batch_size": batch,
        "sample_time": controller.sample_time,
        "voltage_limit": voltage_limit,
        "measurement_noise": None if noise_std is None else noise_std.tolist(),
        "common_noise": bool(common_noise),
        "controller": controller.config(),
        "reference": reference.name,
        "wall_time": wall_time,
    }
    return SimResult(t, states, ref, voltages_log, currents, diverged, info)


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

    def close(self) -> None:
        self._progress.stop()
