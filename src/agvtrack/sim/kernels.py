"""Compiled fast paths of the closed loop: which controllers have one, and how they are packed.

:func:`agvtrack.sim.simulate` with ``kernel="auto"`` (the default) asks :func:`kernel_spec` for
the controller; when it returns a :class:`KernelSpec` the whole loop (RK4 plant, zero-order
hold, noise, saturation with the anti-windup notification, loads, divergence) runs in one
numba-compiled function (:func:`agvtrack.sim._loops.closed_loop`), one batch member per
iteration of a parallel loop over the members. Otherwise, or with ``kernel="numpy"``, the plain
NumPy loop runs; it is the reference the kernels are tested against
(``tests/sim/test_kernels.py``: state trajectories agree to 1e-12 relative).

Controllers with a kernel
-------------------------
- :class:`~agvtrack.control.pid.PIDController`, :class:`~agvtrack.control.fopid.FOPIDController`
  and a :class:`~agvtrack.control.base.TwoLoopController` of :class:`PIDChannel` /
  :class:`FOPIDChannel` channels (Oustaloup, refined and Grünwald–Letnikov operators, full or
  short memory), per-member gains and orders included;
- :class:`~agvtrack.control.kanayama.KanayamaController` (kinematic law + computed torque);
- :class:`~agvtrack.control.lqr.LQRController` (scheduled gain table, feed-forward by computed
  torque) for a model without armature inductance (5 error states);
- :class:`~agvtrack.control.pure_pursuit.PurePursuitController` without a ``reference`` of its
  own (the path window extrapolated as an arc from the observed reference sample);
- :class:`~agvtrack.control.neural.NeuralController` and
  :class:`~agvtrack.control.nn_tracker.NNTrackerController` (the law its ``KERNEL_LAW`` names),
  packed by :mod:`agvtrack.sim.neural_kernels`.

Only these exact classes qualify: a subclass (which may override ``step``) and every other
controller (online-trained, wrappers, user-written) run on the NumPy path.

Adding a controller
-------------------
Write its per-member law as an ``@njit(cache=True)`` function in
:mod:`agvtrack.sim._loops` with a new kind number, a tag dtype in ``_FAMILY_DTYPES`` and a branch
in the overloads of ``_controller_step`` (and of ``_controller_applied`` if it reacts to the
actuator's saturation), then a packer here that turns the controller object into a
:class:`KernelSpec`, registered in ``_PACKERS``. The closed loop is compiled per family (the tag's
dtype), so a new law adds nothing to the first-call compile time of the others.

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
- A process's first run of each family holds a file lock (:func:`first_run_lock`): numba's
  cache index is read, extended and rewritten by whichever process compiles, so two processes
  compiling different families at once (``agvtrack reproduce``'s forked stages, dask workers)
  could each write their entry under the same number, and a later process would load one
  family's machine code for another's and crash.
- A forked child names what it compiles apart from its parent
  (:func:`agvtrack.sim.simulate.numba_names_of_its_own`, an ``os.register_at_fork`` hook):
  numba's names come from a per-process counter that a child would otherwise continue from
  its parent's value, and two cache entries with the same internal names crash the process
  that loads both.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Callable, Hashable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agvtrack.control.base import Controller, TwoLoopController
from agvtrack.control.fopid import FOPIDChannel, FOPIDController, _Identity
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDChannel, PIDController
from agvtrack.vehicle import Vehicle

__all__ = ["KernelSegment", "KernelSpec", "first_run_lock", "kernel_spec", "plant_constants"]

KIND_TWO_LOOP = 1  # the numbers of agvtrack.sim._loops (not imported here: that loads numba)
KIND_KANAYAMA = 2
KIND_LQR = 3
KIND_PURE_PURSUIT = 4
_AW = {"clamp": 0, "back_calculation": 1, "none": 2}
_TOPOLOGY = {"paper": 0, "mixer": 1}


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
    kind : int
        Which law of :mod:`agvtrack.sim._loops` runs.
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

    kind: int
    ints: np.ndarray
    params: np.ndarray
    table: np.ndarray
    state: np.ndarray
    segment: KernelSegment | None = None


def _rows(columns: list, batch: int) -> np.ndarray:
    """Stack scalars and (B,) arrays as columns: shape (1, k) if all scalar, else (B, k)."""
    per_member = any(np.ndim(c) > 0 and np.size(c) > 1 for c in columns)
    rows = batch if per_member else 1
    out = np.empty((rows, max(1, len(columns))))
    for i, c in enumerate(columns):
        out[:, i] = np.broadcast_to(np.asarray(c, dtype=float).reshape(-1), (rows,))
    return out


def plant_constants(vehicle: Vehicle, batch: int) -> np.ndarray:
    """The plant's constants per member, shape (1 or B, 17): the derivative's 12 (see
    ``_loops._derivative``), then ``N k_b``, ``L``, ``1/r``, ``R_a`` for the currents, then 1.0
    where :class:`Vehicle` takes its single-vehicle path (B = 1, scalar parameters: the same
    association of the arithmetic, so the same bits), else 0.0."""
    names = ["_cv", "_cw", "_tv", "_tw", "_gv", "_gw", "_dv", "_dw"]
    columns = [getattr(vehicle, k) for k in names]
    if vehicle.has_inductance:
        columns += [getattr(vehicle, k) for k in ("_inv_la", "_ra_la", "_kv_la", "_kw_la")]
    else:
        columns += [0.0, 0.0, 0.0, 0.0]
    columns += [getattr(vehicle, k) for k in ("_nkb", "_L", "_inv_r", "_ra")]
    columns.append(1.0 if batch == 1 and vehicle._scalar else 0.0)
    return _rows(columns, batch)


# ----------------------------------------------------------------------------- two-loop
def _operator_parts(op, n_samples: int, batch: int) -> tuple[int, int, np.ndarray, int]:
    """(type, size, table of shape (k,) or (B, k), state width) of one channel operator."""
    from agvtrack.fractional import GLStream, SOSFilter

    if op is None or isinstance(op, _Identity):
        return 0, 0, np.zeros(0), 0
    if isinstance(op, SOSFilter):
        # per section (b0, b1 - a1 b0, b2 - a2 b0, a1, a2): the cascade of transposed direct
        # form II sections that SOSFilter's state-space matrix evaluates, section by section
        sos = op.sos
        b0, b1, b2, a1, a2 = (sos[..., k] for k in (0, 1, 2, 4, 5))
        sections = np.stack([b0, b1 - a1 * b0, b2 - a2 * b0, a1, a2], axis=-1)
        m = 2 * sos.shape[-2]
        table = sections.reshape(*sos.shape[:-2], -1)
        return 1, m, np.ascontiguousarray(table), m
    if isinstance(op, GLStream):
        if op.memory is None:
            weights = op._reversed_weights(n_samples)[..., ::-1]
            return 2, n_samples, np.ascontiguousarray(weights), n_samples
        weights = np.ascontiguousarray(op._w_rev[..., ::-1])
        return 3, op.memory, weights, op.memory
    raise TypeError(f"no kernel for the operator {type(op).__name__}")


def _channel_parts(channel: PIDChannel, sample_time: float, batch: int):
    if type(channel) is PIDChannel:
        ops: tuple = (None, None)
    elif type(channel) is FOPIDChannel:
        if channel.sample_time is None or channel._ops is None:
            return None
        if abs(channel.sample_time - sample_time) > 1e-9 * sample_time:
            return None  # the NumPy path raises the error that explains it
        ops = channel._ops
    else:
        return None
    if channel.output_limits is None:
        lo, hi, has_limits = 0.0, 0.0, 0
    else:
        (lo, hi), has_limits = channel.output_limits, 1
    tracking = channel._tracking_time(sample_time)
    params = [channel.kp, channel.ki, channel.kd, channel.derivative_filter, lo, hi, tracking]
    return params, ops, _AW[channel.anti_windup], has_limits


def _two_loop(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    if type(controller) not in (TwoLoopController, PIDController, FOPIDController):
        return None
    parts = [
        _channel_parts(ch, controller.sample_time, batch)
        for ch in (controller.heading, controller.speed)
    ]
    if any(p is None for p in parts):
        return None
    limit = controller.voltage_limit or 0.0
    params = _rows([limit, *parts[0][0], *parts[1][0]], batch)
    ints = [_TOPOLOGY[controller.topology], parts[0][2], parts[1][2], parts[0][3], parts[1][3]]
    tables: list[np.ndarray] = []
    t_off = 0
    s_off = 14  # two channel blocks of 7
    for channel_params, ops, _, _ in parts:
        del channel_params
        for op in ops:
            kind, size, table, width = _operator_parts(op, n_samples, batch)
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
    state[:, 3] = 1.0  # "first sample" flags of both channels
    state[:, 10] = 1.0
    return KernelSpec(KIND_TWO_LOOP, np.asarray(ints, dtype=np.int64), params, table, state)


# ----------------------------------------------------------------------------- model-based
def _model_block(model: Vehicle) -> list:
    """The 15 model constants of ``_loops._torque_voltages`` (computed torque and motor inverse)."""
    mass = model.mass_matrix()
    friction = model.friction_matrix()
    inverse = np.linalg.inv(model.input_matrix())
    return [
        mass[..., 0, 0],
        mass[..., 1, 1],
        friction[..., 0, 0],
        friction[..., 1, 1],
        model._ma,
        inverse[..., 0, 0],
        inverse[..., 0, 1],
        inverse[..., 1, 0],
        inverse[..., 1, 1],
        model._L,
        model._inv_r,
        model._nkm,
        model._nkb,
        model._n2bm,
        model._ra,
    ]


def _kanayama(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    if type(controller) is not KanayamaController:
        return None
    gains = [controller.kx, controller.ky, controller.ktheta, controller.k4]
    columns = [*gains, controller.voltage_limit or 0.0, *_model_block(controller.vehicle)]
    return KernelSpec(
        KIND_KANAYAMA,
        np.zeros(1, dtype=np.int64),
        _rows(columns, batch),
        np.zeros((1, 1)),
        np.zeros((batch, 1)),
    )


def _lqr(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    lqr = sys.modules.get("agvtrack.control.lqr")  # not imported here: it loads scipy.linalg
    if lqr is None or type(controller) is not lqr.LQRController or controller.n_errors != 5:
        return None  # a model with armature inductance (7 error states) runs on the NumPy path
    speeds, yaw_rates = controller._speeds, controller._yaw_rates
    grid = [speeds[0], speeds[-1], speeds[1] - speeds[0]]
    grid += [yaw_rates[0], yaw_rates[-1], yaw_rates[1] - yaw_rates[0]]
    columns = [controller.voltage_limit or 0.0, *_model_block(controller.vehicle), *grid]
    gains = controller._gain_table  # (1 or B, n_v, n_ω, 2, 5): one table per distinct design
    table = gains.reshape(gains.shape[0], -1)[controller._member_index[: gains.shape[0]]]
    return KernelSpec(
        KIND_LQR,
        np.asarray(controller.grid, dtype=np.int64),
        _rows(columns, batch),
        np.ascontiguousarray(table),
        np.zeros((batch, 1)),
    )


def _pure_pursuit(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    module = sys.modules.get("agvtrack.control.pure_pursuit")
    if module is None or type(controller) is not module.PurePursuitController:
        return None
    if controller.reference is not None:
        return None  # a Reference object is sampled in Python: the NumPy path
    gains = [controller.lookahead, controller.k_along, controller.kp_speed]
    gains += [controller.ki_speed, controller.k_yaw_rate]
    limits = [controller.voltage_limit or 0.0, controller.sample_time]
    columns = [*gains, *limits, *_model_block(controller.vehicle)]
    return KernelSpec(
        KIND_PURE_PURSUIT,
        np.array([controller.window_points], dtype=np.int64),
        _rows(columns, batch),
        np.ascontiguousarray(controller._tau)[None, :],
        np.zeros((batch, 4)),
    )


_PACKERS: list[Callable[[Controller, int, int], KernelSpec | None]] = [
    _two_loop,
    _kanayama,
    _lqr,
    _pure_pursuit,
]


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
    for packer in _PACKERS:
        spec = packer(controller, batch, n_samples)
        if spec is not None:
            return spec
    return None


#: Compiled loops this process has run (compiled, or loaded from the cache): no lock again.
_RAN: set[Hashable] = set()


def compile_lock_path() -> Path:
    """The file :func:`first_run_lock` locks (one per user, in the temporary directory)."""
    user = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"agvtrack-kernels-{user}.lock"


@contextlib.contextmanager
def first_run_lock(key: Hashable) -> Iterator[None]:
    """Hold the kernels' compile lock around this process's first run of the loop ``key``
    (a family, serial or parallel).

    The first call of a family compiles it or loads it from numba's on-disk cache, and
    compiling rewrites the cache's index: with the lock, processes that compile at the same
    time do so one after the other, and the later one finds the earlier one's entries. A POSIX
    record lock (``fcntl.lockf``), so a forked child does not inherit its parent's hold. Later
    runs of the family in this process (and in children forked after it) take no lock. Where
    ``fcntl`` is missing (Windows) nothing is locked.
    """
    try:
        import fcntl
    except ImportError:
        fcntl = None
    if key in _RAN or fcntl is None:
        yield
        return
    with open(compile_lock_path(), "a") as handle:
        fcntl.lockf(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.lockf(handle, fcntl.LOCK_UN)
    _RAN.add(key)


# The neural controllers' packers (their laws: agvtrack.sim._neural_loops).
from agvtrack.sim.neural_kernels import PACKERS as _NEURAL_PACKERS  # noqa: E402

_PACKERS += _NEURAL_PACKERS
