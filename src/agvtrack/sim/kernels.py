"""Compiled fast paths of the closed loop: which controllers have one, and how they are packed.

:func:`agvtrack.sim.simulate` with ``kernel="auto"`` (the default) asks :func:`kernel_spec` for
the controller; when it returns a :class:`KernelSpec` the whole loop (RK4 plant, zero-order
hold, noise, saturation with the anti-windup notification, loads, divergence) runs in one
numba-compiled function (the family's loop of :data:`agvtrack.sim._loops.LOOPS`), one batch
member per iteration of a parallel loop over the members. Otherwise, or with
``kernel="numpy"``, the plain NumPy loop runs; it is the reference the kernels are tested against
(``tests/sim/test_kernels.py``: state trajectories agree to 1e-12 relative).

Which controllers have a kernel
-------------------------------
The simulator imports no concrete controller: a controller class declares the family of the
compiled loop it implements in its class attribute ``compiled_law`` (a name of
:mod:`agvtrack.sim._families`), :func:`kernel_spec` picks that family's packer from
``_PACKERS``, and the packer reads only the controller's public law descriptor (``law()``, the
:class:`~agvtrack.control.base.PIDLaw` of its channels, :meth:`Vehicle.constants`). A packer
returns ``None`` for settings its loop does not implement, and the NumPy path runs. Today:

- ``"two_loop"``: :class:`~agvtrack.control.pid.PIDController`,
  :class:`~agvtrack.control.fopid.FOPIDController` and a
  :class:`~agvtrack.control.base.TwoLoopController` whose two channels declare
  :data:`~agvtrack.control.base.CHANNEL_PID` (:class:`PIDChannel`, :class:`FOPIDChannel`:
  Oustaloup, refined and Grünwald–Letnikov operators, full or short memory), per-member gains
  and orders included;
- ``"kanayama"``: :class:`~agvtrack.control.kanayama.KanayamaController` (kinematic law +
  computed torque);
- ``"lqr"``: :class:`~agvtrack.control.lqr.LQRController` (scheduled gain table, feed-forward
  by computed torque) for a model without armature inductance (5 error states);
- ``"pure_pursuit"``: :class:`~agvtrack.control.pure_pursuit.PurePursuitController`: without a
  ``reference`` of its own the path window is extrapolated as an arc from the observed
  reference sample; with one, its windows at every controller sample are sampled before the
  run (up to :data:`PATH_WINDOW_POINTS` points);
- ``"neural"``, ``"nn_tracker"``, ``"online_neural"``, ``"teacher_record"``: the neural
  controllers and the teacher recorder, packed by :mod:`agvtrack.sim.neural_kernels`;
- ``"replay"``: :class:`VoltageReplay`, no controller but recorded voltages played back (the
  benchmark's plant-only run against which it measures the compiled laws' compute time).

Only the class that sets ``compiled_law`` qualifies
(:func:`~agvtrack.control.base.compiled_law_of`): a subclass, which may override ``step``, and
every other controller (wrappers, user-written) run on the NumPy path.

Adding a controller
-------------------
Its module in :mod:`agvtrack.control` holds the NumPy law, a public ``law()`` returning a
frozen descriptor (beside the others in :mod:`agvtrack.control.base`) and
``compiled_law = "<family>"`` on the class. For a family of its own: its per-member law as
``@njit`` functions in :mod:`agvtrack.sim._loops` (its ``step`` and, if it reacts to the
actuator's saturation, its ``applied``) with a ``_LAW_*`` code and a branch of the overloads
that select it, the family's two cached loops and their :data:`~agvtrack.sim._loops.LOOPS`
entry under a new name of :mod:`agvtrack.sim._families`, and a packer here that turns the
descriptor into a :class:`KernelSpec` (:func:`packed_rows`, :func:`model_constants`,
:func:`operator_parts`), registered in ``_PACKERS`` under the family's name. A controller whose
law an existing family already runs (a new two-loop controller of PID channels, say) needs only
the class attribute. Each family's loop is compiled on its own, so a new law adds nothing to
the first-call compile time of the others.

Semantics that differ from the NumPy path
-----------------------------------------
- The actuator-saturation notification (:meth:`Controller.applied`) reaches the members whose
  voltages were clipped; the NumPy path tells every member whenever any member is clipped,
  which for the others changes nothing but the round-off of the mixer's inverse under
  back-calculation anti-windup.
- The controller object is reset but not advanced: after a kernel run its internal state
  (integrators, filter memories) is that of :meth:`Controller.reset`.
- Compilation happens on the first call in a fresh cache (measured in docs/benchmarks.md) and
  is cached on disk (``cache=True``, in ``__pycache__`` next to this module, or
  ``NUMBA_CACHE_DIR``). Importing this module compiles nothing.
- A process's first run of each compiled loop holds that loop's file lock
  (:func:`first_run_lock`) in the cache directory it fills: numba's cache index of a loop is
  read, extended and rewritten by whichever process compiles it, so two processes compiling
  the same loop at once (parallel workers on a fresh cache) could each write an entry under the
  same number; with the lock the later one finds the earlier one's entry and loads it. Each
  cached loop has an index of its own, and what it calls is compiled into it (not cached on
  its own), so different loops compile at the same time in different processes.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import tempfile
import weakref
from collections.abc import Callable, Hashable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agvtrack.control.base import (
    CHANNEL_PID,
    Channel,
    Controller,
    Observation,
    check_sample_time,
    compiled_law_of,
)
from agvtrack.errors import ConfigError
from agvtrack.sim._families import (
    FAMILY_KANAYAMA,
    FAMILY_LQR,
    FAMILY_PURE_PURSUIT,
    FAMILY_REPLAY,
    FAMILY_TWO_LOOP,
)
from agvtrack.vehicle import Vehicle

__all__ = [
    "KernelSegment",
    "KernelSpec",
    "Packer",
    "VoltageReplay",
    "first_run_lock",
    "has_kernel",
    "kernel_spec",
    "model_constants",
    "operator_parts",
    "packed_rows",
    "plant_constants",
]


@functools.cache
def _layouts():
    """:mod:`agvtrack.sim._loops`, where the packed layouts are defined with the laws that read
    them (imported on first use: it loads numba)."""
    from agvtrack.sim import _loops

    return _loops


@dataclass(frozen=True)
class KernelSegment:
    """Python work between segments of a compiled run (a controller that learns while it runs).

    Attributes
    ----------
    samples : int
        Controller samples per segment; segments start at sample 0 and every ``samples``.
    between : callable
        ``between(times, controller)`` after each segment: ``times`` [s] of its samples, and
        the packed ``(ints, params, table, state)`` the kernel runs on, which it may change in
        place (for example new weights in ``table``) before the next segment.
    """

    samples: int
    between: Callable[[np.ndarray, tuple], None]


@dataclass(frozen=True)
class KernelSpec:
    """A controller packed for the compiled loop.

    Attributes
    ----------
    family : str
        Which law of :mod:`agvtrack.sim._loops` runs (a name of :mod:`agvtrack.sim._families`).
    ints : ndarray of int64, shape (ni,)
        Shared integer settings.
    params : ndarray, shape (1 or B, nf)
        Parameters (one row shared by the batch, or one per member).
    table : ndarray, shape (1 or B, nt)
        Coefficient tables (filter matrices, Grünwald–Letnikov weights).
    state : ndarray, shape (B, ns)
        Initial controller memory of every member.
    segment : KernelSegment, optional
        Run in segments with Python work between them (``None``: in as few chunks as memory
        allows).
    """

    family: str
    ints: np.ndarray
    params: np.ndarray
    table: np.ndarray
    state: np.ndarray
    segment: KernelSegment | None = None


#: A family's packer: ``packer(controller, batch, n_samples)``, a :class:`KernelSpec` or
#: ``None`` when this controller's settings have no kernel (the NumPy path then runs).
Packer = Callable[[Controller, int, int], KernelSpec | None]


def packed_rows(columns: list, batch: int) -> np.ndarray:
    """Stack scalars and (B,) arrays as columns: shape (1, k) if all scalar, else (B, k)."""
    if columns and all(
        isinstance(c, float | int) or (isinstance(c, np.ndarray) and c.ndim == 0) for c in columns
    ):
        # the common case (numbers, and the 0-d arrays of a scalar model's matrices), without
        # broadcasting
        return np.array(columns, dtype=float)[None, :]
    per_member = any(np.ndim(c) > 0 and np.size(c) > 1 for c in columns)
    rows = batch if per_member else 1
    out = np.empty((rows, max(1, len(columns))))
    for i, c in enumerate(columns):
        out[:, i] = np.broadcast_to(np.asarray(c, dtype=float).reshape(-1), (rows,))
    return out


#: plant_constants of each live plant (a :class:`Vehicle` itself, whose coefficients are made
#: at construction) by batch size, with the parameters they were made from.
_PLANT_CONSTANTS: weakref.WeakKeyDictionary[Vehicle, tuple[object, dict[int, np.ndarray]]] = (
    weakref.WeakKeyDictionary()
)


def plant_constants(vehicle: Vehicle, batch: int) -> np.ndarray:
    """The plant's constants per member, shape (1 or B, 17): the derivative's 12 (see
    ``_loops._derivative``), then ``N k_b``, ``L``, ``1/r``, ``R_a`` for the currents, then 1.0
    where :class:`Vehicle` takes its single-vehicle path (B = 1, scalar parameters: the same
    association of the arithmetic, so the same bits), else 0.0. A new array on every call."""
    if type(vehicle) is not Vehicle:
        return _plant_columns(vehicle, batch)
    known = _PLANT_CONSTANTS.get(vehicle)
    if known is None or known[0] is not vehicle.params:
        known = (vehicle.params, {})
        _PLANT_CONSTANTS[vehicle] = known
    table = known[1].get(batch)
    if table is None:
        table = known[1][batch] = _plant_columns(vehicle, batch)
    return table.copy()


def _plant_columns(vehicle: Vehicle, batch: int) -> np.ndarray:
    c = vehicle.constants()
    columns = [
        c.coriolis_v, c.coriolis_w, c.load_v, c.load_w, c.input_v, c.input_w, c.damping_v,
        c.damping_w, c.inv_inductance, c.resistance_over_inductance, c.backemf_v, c.backemf_w,
        c.backemf_per_wheel_speed, c.half_track, c.inv_wheel_radius, c.armature_resistance,
        1.0 if batch == 1 and c.single_vehicle else 0.0,
    ]  # fmt: skip
    return packed_rows(columns, batch)


# ----------------------------------------------------------------------------- two-loop
def operator_parts(op, n_samples: int, batch: int) -> tuple[int, int, np.ndarray, int]:
    """(type, size, table of shape (k,) or (B, k), state width) of one channel operator of a
    :class:`~agvtrack.control.base.PIDLaw` (``None``, an SOS filter or a Grünwald–Letnikov
    stream), for a run of ``n_samples`` controller samples."""
    from agvtrack.fractional import GLStream, SOSFilter

    loops = _layouts()
    if op is None:
        return loops.OP_IDENTITY, 0, np.zeros(0), 0
    if isinstance(op, SOSFilter):
        # per section (b0, b1 - a1 b0, b2 - a2 b0, a1, a2): the cascade of transposed direct
        # form II sections that SOSFilter's state-space matrix evaluates, section by section
        sos = op.sos
        b0, b1, b2, a1, a2 = (sos[..., k] for k in (0, 1, 2, 4, 5))
        sections = np.stack([b0, b1 - a1 * b0, b2 - a2 * b0, a1, a2], axis=-1)
        m = 2 * sos.shape[-2]
        table = sections.reshape(*sos.shape[:-2], -1)
        return loops.OP_SOS, m, np.ascontiguousarray(table), m
    if isinstance(op, GLStream):
        if op.memory is None:
            weights = op.weights(n_samples)
            return loops.OP_GL_FULL, n_samples, np.ascontiguousarray(weights), n_samples
        weights = np.ascontiguousarray(op.weights())
        return loops.OP_GL_SHORT, op.memory, weights, op.memory
    raise TypeError(f"no kernel for the operator {type(op).__name__}")


def _channel_parts(channel: Channel, sample_time: float, batch: int):
    """(parameter block, operators, anti-windup code, has limits) of a channel whose class
    declares :data:`~agvtrack.control.base.CHANNEL_PID`, from its ``law(sample_time)`` (a
    :class:`~agvtrack.control.base.PIDLaw`); ``None`` for any other channel."""
    if compiled_law_of(channel) != CHANNEL_PID:
        return None
    try:
        law = channel.law(sample_time)
    except ConfigError:
        return None  # the NumPy path raises the error that explains it
    if law.output_limits is None:
        lo, hi, has_limits = 0.0, 0.0, 0
    else:
        (lo, hi), has_limits = law.output_limits, 1
    params = [law.kp, law.ki, law.kd, law.derivative_filter, lo, hi, law.tracking_time]
    ops = (law.integral_operator, law.derivative_operator)
    return params, ops, _layouts().ANTI_WINDUP_CODES[law.anti_windup], has_limits


def _two_loop(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    """A two-loop controller (``heading`` and ``speed`` channels, ``topology``, ``sample_time``,
    ``voltage_limit``) whose channels both have a PID law."""
    parts = [
        _channel_parts(ch, controller.sample_time, batch)
        for ch in (controller.heading, controller.speed)
    ]
    if any(p is None for p in parts):
        return None
    limit = controller.voltage_limit or 0.0
    params = packed_rows([limit, *parts[0][0], *parts[1][0]], batch)
    loops = _layouts()
    topology = loops.TOPOLOGY_CODES[controller.topology]
    ints = [topology, parts[0][2], parts[1][2], parts[0][3], parts[1][3]]
    tables: list[np.ndarray] = []
    t_off = 0
    s_off = 2 * loops.CH_STATE  # the operators' memories follow the two channel blocks
    for channel_params, ops, _, _ in parts:
        del channel_params
        for op in ops:
            kind, size, table, width = operator_parts(op, n_samples, batch)
            ints += [kind, size, t_off, s_off]
            tables.append(table)
            t_off += table.shape[-1]
            s_off += width
    per_member = any(t.ndim == 2 for t in tables)
    rows = batch if per_member else 1
    table = np.zeros((rows, max(1, t_off)))
    column = 0
    for t in tables:
        width = t.shape[-1]
        table[:, column : column + width] = t if t.ndim == 2 else t[None, :]
        column += width
    state = np.zeros((batch, s_off))
    for channel in range(2):
        state[:, channel * loops.CH_STATE + loops.CH_FIRST] = 1.0
    return KernelSpec(FAMILY_TWO_LOOP, np.asarray(ints, dtype=np.int64), params, table, state)


# ----------------------------------------------------------------------------- model-based
#: model_constants of each live model, with the parameters they were made from (a model's
#: matrices are the same for every run: a controller packed again reuses them).
_MODEL_CONSTANTS: weakref.WeakKeyDictionary[Vehicle, tuple[object, tuple]] = (
    weakref.WeakKeyDictionary()
)


def model_constants(model: Vehicle) -> list:
    """The 15 model constants of ``_loops._torque_voltages`` (computed torque and motor
    inverse), each a float, a 0-d or a (B,) array (shared between calls: not to be written)."""
    known = _MODEL_CONSTANTS.get(model)
    if known is not None and known[0] is model.params:
        return list(known[1])
    columns = _model_columns(model)
    _MODEL_CONSTANTS[model] = (model.params, tuple(columns))
    return columns


def _model_columns(model: Vehicle) -> list:
    mass = model.mass_matrix()
    friction = model.friction_matrix()
    inverse = np.linalg.inv(model.input_matrix())
    c = model.constants()
    return [
        mass[..., 0, 0],
        mass[..., 1, 1],
        friction[..., 0, 0],
        friction[..., 1, 1],
        c.coriolis_mass,
        inverse[..., 0, 0],
        inverse[..., 0, 1],
        inverse[..., 1, 0],
        inverse[..., 1, 1],
        c.half_track,
        c.inv_wheel_radius,
        c.torque_per_ampere,
        c.backemf_per_wheel_speed,
        c.reflected_motor_friction,
        c.armature_resistance,
    ]


def _kanayama(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    law = controller.law()
    gains = [law.kx, law.ky, law.ktheta, law.k4]
    columns = [*gains, law.voltage_limit or 0.0, *model_constants(law.model)]
    return KernelSpec(
        FAMILY_KANAYAMA,
        np.zeros(1, dtype=np.int64),
        packed_rows(columns, batch),
        np.zeros((1, 1)),
        np.zeros((batch, 1)),
    )


def _lqr(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    law = controller.law()
    if law.n_errors != 5:
        return None  # a model with armature inductance (7 error states) runs on the NumPy path
    speeds, yaw_rates = law.speeds, law.yaw_rates
    grid = [speeds[0], speeds[-1], speeds[1] - speeds[0]]
    grid += [yaw_rates[0], yaw_rates[-1], yaw_rates[1] - yaw_rates[0]]
    columns = [law.voltage_limit or 0.0, *model_constants(law.model), *grid]
    gains = law.gain_table  # (1 or B, n_v, n_ω, 2, 5): one table per distinct design
    designs = gains.shape[0]
    both = np.concatenate(  # forward, then reversing (_lqr_step reads that half for v_r < 0)
        (gains.reshape(designs, -1), law.reverse_gain_table.reshape(designs, -1)), axis=1
    )
    table = both[law.member_index[:designs]]
    return KernelSpec(
        FAMILY_LQR,
        np.asarray([speeds.size, yaw_rates.size], dtype=np.int64),
        packed_rows(columns, batch),
        np.ascontiguousarray(table),
        np.zeros((batch, 1)),
    )


#: The most path points a pure pursuit given a reference samples ahead of a compiled run
#: (its windows at every controller sample; more runs the NumPy loop, which samples the
#: reference window by window).
PATH_WINDOW_POINTS = 1 << 22


def _pure_pursuit(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    law = controller.law()
    gains = [law.lookahead, law.k_along, law.kp_speed, law.ki_speed, law.k_yaw_rate]
    limits = [law.voltage_limit or 0.0, law.sample_time]
    columns = [*gains, *limits, *model_constants(law.model)]
    offsets = np.ascontiguousarray(law.window_offsets)
    table = offsets[None, :]
    if law.reference is not None:
        if n_samples * offsets.size > PATH_WINDOW_POINTS:
            return None
        table = np.concatenate((offsets, _path_windows(law, n_samples).ravel()))[None, :]
    return KernelSpec(
        FAMILY_PURE_PURSUIT,
        np.array([offsets.size, law.reference is not None], dtype=np.int64),
        packed_rows(columns, batch),
        table,
        np.zeros((batch, 4)),
    )


def _path_windows(law, n_samples: int) -> np.ndarray:
    """The reference's path window at every controller sample ``k`` (time ``k h``), as the
    controller samples it (:func:`~agvtrack.control.pure_pursuit.reference_window`): shape
    (K, 2, N), x then y [m]."""
    offsets = law.window_offsets
    out = np.empty((n_samples, 2, offsets.size))
    rows = max(1, (1 << 16) // offsets.size)  # samples per call of the reference: bounded memory
    for first in range(0, n_samples, rows):
        times = np.arange(first, min(n_samples, first + rows)) * law.sample_time
        window = law.reference.sample(times[:, None] + offsets[None, :])
        out[first : first + len(times), 0] = window.x
        out[first : first + len(times), 1] = window.y
    return out


# ----------------------------------------------------------------------------- replay
class VoltageReplay(Controller):
    """Play back recorded voltages, one pair per member and controller sample.

    Not a controller but a measuring device: run in the same simulation as a closed loop
    (same plant, noise, limit, batch), it costs what the closed loop costs without the law,
    which is how the benchmark measures the compiled laws' compute time
    (:mod:`agvtrack.experiments.benchmark`). Replaying the voltages a closed-loop run applied
    reproduces its states bit for bit.

    Parameters
    ----------
    voltages : ndarray, shape (B, K, 2)
        ``[E_R, E_L]`` [V] of member ``b`` at its ``k``-th controller sample.
    sample_time : float
        Sampling period [s] of the recording.
    """

    compiled_law = FAMILY_REPLAY
    name = "voltage_replay"

    def __init__(self, voltages: np.ndarray, sample_time: float) -> None:
        table = np.asarray(voltages, dtype=float)
        if table.ndim != 3 or table.shape[-1] != 2 or not np.all(np.isfinite(table)):
            raise ConfigError("replay.voltages", f"shape {table.shape}", "finite (B, K, 2) [V]")
        self.voltages = np.ascontiguousarray(table)
        self.sample_time = check_sample_time(sample_time)
        self._sample = 0

    def reset(self, batch_size: int) -> None:
        if batch_size != self.voltages.shape[0]:
            raise ConfigError(
                "batch_size", batch_size, f"the replay's {self.voltages.shape[0]} members"
            )
        self._sample = 0

    def step(self, obs: Observation) -> np.ndarray:
        if self._sample >= self.voltages.shape[1]:
            raise ConfigError(
                "replay.voltages",
                f"{self.voltages.shape[1]} samples",
                "a voltage pair for every controller sample of the run",
            )
        out = self.voltages[:, self._sample].copy()
        self._sample += 1
        return out


def _replay(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    voltages = controller.voltages
    if voltages.shape[1] < n_samples:
        return None  # the NumPy path raises the error that says so
    table = np.ascontiguousarray(voltages[:, :n_samples].reshape(batch, 2 * n_samples))
    return KernelSpec(
        FAMILY_REPLAY, np.zeros(1, dtype=np.int64), np.zeros((1, 1)), table, np.zeros((batch, 1))
    )


#: The packer of each family, selected by the controller's ``compiled_law``.
_PACKERS: dict[str, Packer] = {
    FAMILY_TWO_LOOP: _two_loop,
    FAMILY_KANAYAMA: _kanayama,
    FAMILY_LQR: _lqr,
    FAMILY_PURE_PURSUIT: _pure_pursuit,
    FAMILY_REPLAY: _replay,
}


def kernel_spec(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    """Pack a freshly reset controller for the compiled loop, or ``None`` if it has no kernel.

    Parameters
    ----------
    controller : Controller
        Already ``reset(batch)`` (which validates per-member parameter shapes).
    batch : int
        Number of members B.
    n_samples : int
        Controller samples in the run (the length of full-memory operator histories).
    """
    packer = _PACKERS.get(compiled_law_of(controller) or "")
    return None if packer is None else packer(controller, batch, n_samples)


def has_kernel(controller: Controller, batch: int, n_samples: int) -> bool:
    """Whether :func:`agvtrack.sim.simulate` would run ``controller`` compiled for a run of
    ``batch`` members and ``n_samples`` controller samples (its settings included). Resets a
    controller whose class declares a compiled family (``reset(batch)``)."""
    if compiled_law_of(controller) not in _PACKERS:
        return False
    controller.reset(batch)
    return kernel_spec(controller, batch, n_samples) is not None


#: Compiled loops this process has run (compiled, or loaded from the cache): no lock again.
_RAN: set[Hashable] = set()


def kernel_cache_dir() -> Path:
    """The directory numba caches the compiled loops in: ``NUMBA_CACHE_DIR`` if set, else the
    ``__pycache__`` folder next to :mod:`agvtrack.sim._loops` (numba's default for an
    installed, writable package)."""
    configured = os.environ.get("NUMBA_CACHE_DIR")
    if configured:
        return Path(configured).expanduser().resolve()
    return Path(__file__).resolve().parent / "__pycache__"


def _lock_stem(key: Hashable) -> str:
    """The part of a lock file's name that names the loop ``key``: ``"<family>-serial"`` or
    ``"<family>-parallel"`` for the simulator's ``(family, serial)``, else ``str(key)``."""
    if isinstance(key, tuple) and len(key) == 2 and isinstance(key[1], bool):
        family, serial = key
        return f"{family}-{'serial' if serial else 'parallel'}"
    return str(key)


def compile_lock_path(key: Hashable) -> Path:
    """The file :func:`first_run_lock` locks around the first run of the loop ``key``: one per
    loop and kernel cache, inside that cache (``agvtrack-kernels-<loop>.lock``; where the
    directory is not writable, as for a package installed read-only, whose loops numba then
    caches in the user's cache directory: a file in the temporary directory named after it).

    Per loop, not per cache: numba keeps one cache index per cached function, and the laws
    and helpers a family's loop calls are compiled into that loop's entry, not cached on their
    own, so processes compiling different loops never write the same file. (The environments'
    step, ``"env.tracking_sample"``, is one key for the three cached functions it compiles.)
    """
    cache = kernel_cache_dir()
    name = f"agvtrack-kernels-{_lock_stem(key)}.lock"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        writable = os.access(cache, os.W_OK)
    except OSError:
        writable = False
    if not writable:
        digest = hashlib.sha256(str(cache).encode()).hexdigest()[:16]
        return Path(tempfile.gettempdir()) / f"{digest}-{name}"
    return cache / name


@contextlib.contextmanager
def first_run_lock(key: Hashable) -> Iterator[None]:
    """Hold the lock of the loop ``key`` (a family, serial or parallel) in the kernel cache
    around this process's first run of it.

    The first call of a loop compiles it or loads it from numba's on-disk cache, and compiling
    rewrites that loop's cache index: with the lock, processes that compile the same loop into
    the same cache at the same time do so one after the other, and the later one finds the
    earlier one's entry. Different loops have different locks (:func:`compile_lock_path`), so
    two processes compile two families at once. A POSIX record lock (``fcntl.lockf``), so a
    forked child does not inherit its parent's hold. Later runs of the loop in this process
    take no lock. Where ``fcntl`` is missing (Windows) nothing is locked.
    """
    try:
        import fcntl
    except ImportError:
        fcntl = None
    if key in _RAN or fcntl is None:
        yield
        return
    with open(compile_lock_path(key), "a") as handle:
        fcntl.lockf(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.lockf(handle, fcntl.LOCK_UN)
    _RAN.add(key)


# The neural families' packers (their laws are in agvtrack.sim._loops too).
from agvtrack.sim.neural_kernels import PACKERS as _NEURAL_PACKERS  # noqa: E402

_PACKERS.update(_NEURAL_PACKERS)
