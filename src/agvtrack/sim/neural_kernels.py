"""Packers of the neural families for the compiled closed loop (layouts of ``_loops``).

Registered in :data:`agvtrack.sim.kernels._PACKERS` under their family names; a controller
whose class declares one of them in ``compiled_law`` then runs in compiled code with
:func:`agvtrack.sim.simulate`'s ``kernel="auto"``. The packers read public attributes and
descriptors only, never a concrete controller class:

- ``"neural"`` (:class:`~agvtrack.control.neural.NeuralController`): two channels declaring
  :data:`~agvtrack.control.base.CHANNEL_MLP` on feature extractors declaring
  :data:`~agvtrack.control.base.FEATURE_EXTRACTOR` (``"fopid"`` features with any realisation
  of the operators, through their ``law(dt)``, or ``"delays"``), shared weights or per-member
  weights ``(B, n_params)``, any number of layers with ``tansig``/``logsig``/``purelin``/
  ``poslin``, and ``removeconstantrows``/``mapminmax`` processing;
- ``"nn_tracker"`` (:class:`~agvtrack.control.nn_tracker.NNTrackerController`, through its
  ``law()``), shared or per-member weights, a scalar or per-member model — **only while the
  law's ``version`` (the class's ``KERNEL_LAW``) equals** :data:`NN_TRACKER_LAW`, the version
  of the law compiled here. A changed law with a new ``KERNEL_LAW`` (or none) runs on the
  NumPy path until the kernel follows;
- ``"online_neural"`` (:class:`~agvtrack.control.neural.OnlineNeuralController`, with a
  two-loop teacher that has a kernel): the per-sample law (network, teacher, record) runs
  compiled in segments of ``settings.update_period`` samples, and between segments the
  controller pushes the recorded samples into its windows and makes its LM updates in Python
  (``learn_samples``), as its ``step`` does, then the new weights go back into the packed
  table;
- ``"teacher_record"`` (:class:`~agvtrack.control.neural.TeacherRecorder`): the teacher's law,
  the features of its loop errors, and the rows handed to its ``record_samples``;
- ``"nn_preview"`` (:class:`~agvtrack.control.preview_tracker.PreviewTrackerController`,
  through its ``law()``): features, feed-forward, network, integral action with conditional
  integration per channel and the actuator's notification, the saturation stage (the
  steering kept near the limit, or each wheel clipped), the preview from the controller's own
  reference (a table sampled once here) or the arc of the current sample, shared or
  per-member parameters and model — only while the law's ``version`` equals
  :data:`NN_PREVIEW_LAW`.

A subclass that does not declare the family again runs on the NumPy path. Nothing here
imports numba until a controller is packed.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from agvtrack.control.base import (
    CHANNEL_MLP,
    FEATURE_EXTRACTOR,
    Controller,
    compiled_law_of,
)
from agvtrack.errors import ConfigError
from agvtrack.sim._families import (
    FAMILY_NEURAL,
    FAMILY_NN_PREVIEW,
    FAMILY_NN_TRACKER,
    FAMILY_ONLINE_NEURAL,
    FAMILY_TEACHER_RECORD,
    FAMILY_TWO_LOOP,
)

if TYPE_CHECKING:
    from agvtrack.sim.kernels import KernelSpec, Packer

__all__ = [
    "NN_PREVIEW_LAW",
    "NN_TRACKER_LAW",
    "pack_neural",
    "pack_nn_preview",
    "pack_nn_tracker",
    "pack_online_neural",
    "pack_teacher_recorder",
]

#: The :attr:`NNTrackerController.KERNEL_LAW` whose law ``_loops`` implements.
NN_TRACKER_LAW = "ff-mlp-v1"
#: The :attr:`PreviewTrackerController.KERNEL_LAW` whose law ``_loops`` implements.
NN_PREVIEW_LAW = "ff-preview-mlp-integral-v2"


def _loops():
    """The compiled laws and their layouts (imported on demand: importing them loads numba)."""
    from agvtrack.sim import _loops

    return _loops


def _kernels():
    """:mod:`agvtrack.sim.kernels` (imported on use: it imports this module to register)."""
    from agvtrack.sim import kernels

    return kernels


def _input_processing(chain) -> tuple[list[int], np.ndarray] | None:
    """Raw feature of each processed input, and the ``mapminmax`` stages, shape (S, k, 3).

    Every supported step acts per feature, so a chain is the selection of its
    ``removeconstantrows`` steps followed by its affine stages, each applied as
    ``(x − xoffset)·gain + ymin`` in order (the NumPy arithmetic).
    """
    from agvtrack.nn.preprocessing import MapMinMax, RemoveConstantRows

    raw = list(range(chain.xrows))
    stages: list[dict[int, tuple[float, float, float]]] = []
    for step in chain.steps:
        if type(step) is RemoveConstantRows:
            raw = [raw[k] for k in step.keep.tolist()]
        elif type(step) is MapMinMax:
            stages.append(
                {
                    r: (float(step.xoffset[k]), float(step.gain[k]), float(step.ymin))
                    for k, r in enumerate(raw)
                }
            )
        else:
            return None
    # (S, rows, 3); a network without input processing has S = 0 stages
    table = np.array([[stage[r] for r in raw] for stage in stages], dtype=float).reshape(
        len(stages), len(raw), 3
    )
    return raw, table


def _output_processing(chain) -> np.ndarray | None:
    """``(xoffset, gain, ymin)`` of each ``mapminmax`` step of a one-output chain, (S, 3)."""
    from agvtrack.nn.preprocessing import MapMinMax, RemoveConstantRows

    stages = []
    for step in chain.steps:
        if type(step) is MapMinMax:
            stages.append((float(step.xoffset[0]), float(step.gain[0]), float(step.ymin)))
        elif type(step) is not RemoveConstantRows or step.keep.tolist() != [0]:
            return None
    return np.array(stages, dtype=float).reshape(-1, 3)


def _layer_ints(net) -> list[int] | None:
    """``[n_layers, (n_out, n_in, transfer code) per layer]`` of an MLP."""
    codes = [_loops().TRANSFER_CODES.get(name) for name in net.transfer]
    if any(code is None for code in codes):
        return None
    out = [len(codes)]
    for n_in, n_out, code in zip(net.sizes[:-1], net.sizes[1:], codes, strict=True):
        out += [int(n_out), int(n_in), int(code)]
    return out


class _Table:
    """Columns of a coefficient table, shared (1-D) or per member (2-D), and their offsets."""

    def __init__(self) -> None:
        self.parts: list[np.ndarray] = []
        self.width = 0

    def add(self, values: np.ndarray) -> int:
        values = np.asarray(values, dtype=float)
        values = values.reshape(values.shape[0], -1) if values.ndim == 2 else values.reshape(-1)
        offset = self.width
        self.parts.append(values)
        self.width += values.shape[-1]
        return offset

    def array(self, batch: int) -> np.ndarray:
        rows = batch if any(part.ndim == 2 for part in self.parts) else 1
        table = np.zeros((rows, max(1, self.width)))
        column = 0
        for part in self.parts:
            width = part.shape[-1]
            table[:, column : column + width] = part if part.ndim == 2 else part[None, :]
            column += width
        return table


# --------------------------------------------------------------------------- NeuralController
def pack_neural(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    """Pack a reset :class:`NeuralController` (or return ``None``: settings without a kernel)."""
    return _pack_neural_law(controller, batch, n_samples)


def _pack_neural_law(controller, batch: int, n_samples: int) -> KernelSpec | None:
    """The neural law of a two-loop controller whose channels are neural channels
    (:data:`~agvtrack.control.base.CHANNEL_MLP`) on feature extractors
    (:data:`~agvtrack.control.base.FEATURE_EXTRACTOR`); ``None``: no kernel."""
    channels = (controller.heading, controller.speed)
    if any(
        compiled_law_of(ch) != CHANNEL_MLP or compiled_law_of(ch.features) != FEATURE_EXTRACTOR
        for ch in channels
    ):
        return None
    return _assemble(
        FAMILY_NEURAL,
        [_neural_channel_parts, *channels],
        (controller.sample_time, controller.topology, controller.voltage_limit),
        batch,
        n_samples,
    )


def _assemble(family: str, channels: list, law: tuple, batch: int, n_samples: int):
    """The packed law of two channels in the layout ``_neural_channel`` and
    ``_channel_features`` read: ``channels`` is ``[parts_of, item, item]``, ``parts_of(item,
    sample_time, table, n_samples, batch)`` giving an item's ints block with tails, τ,
    operator state widths and widest layer (``None``: no kernel); ``law`` is ``(sample_time
    [s], topology, voltage limit [V] or None)``."""
    parts_of, *items = channels
    sample_time, topology, limit = law
    table = _Table()
    parts = [parts_of(item, sample_time, table, n_samples, batch) for item in items]
    if any(part is None for part in parts):
        return None
    loops = _loops()
    blocks: list[list[int]] = []
    taus = []
    state_width = 2 * loops.NEURAL_CH_STATE
    widest = 1
    for block, tau, op_widths, width in parts:
        # operator state offsets follow the two channel blocks
        for q, op_width in zip((loops.CH_OP_I, loops.CH_OP_D), op_widths, strict=True):
            block[q + 3] = state_width
            state_width += op_width
        blocks.append(block)
        taus.append(tau)
        widest = max(widest, width)
    ints = [loops.TOPOLOGY_CODES[topology], widest, 0, 0]
    for c, block in enumerate(blocks):
        block[loops.CH_STATE_OFFSET] = c * loops.NEURAL_CH_STATE
        ints[2 + c] = len(ints)
        start = len(ints)
        tail = block[loops.CHANNEL_INTS :]
        head = block[: loops.CHANNEL_INTS]
        n_sel = head[loops.CH_N_SELECTED]
        head[loops.CH_SELECTED_OFFSET] = start + loops.CHANNEL_INTS
        head[loops.CH_LAYERS_OFFSET] = start + loops.CHANNEL_INTS + n_sel
        ints += head + tail
    state = np.zeros((batch, max(state_width, 2 * widest)))
    for c in range(2):
        state[:, c * loops.NEURAL_CH_STATE + loops.CH_FIRST] = 1.0
    kernels = _kernels()
    params = kernels.packed_rows([limit or 0.0, *taus], batch)
    return kernels.KernelSpec(
        family, np.asarray(ints, dtype=np.int64), params, table.array(batch), state
    )


def _feature_parts(features, sample_time: float, table: _Table, n_samples: int, batch: int):
    """(ints block, τ, operator state widths, 1) of one :class:`FeatureExtractor`, or ``None``."""
    loops = _loops()
    block = [0] * loops.CHANNEL_INTS
    op_widths = [0, 0]
    tau = 0.0
    if features.kind == "fopid":
        try:
            law = features.law(sample_time)
        except ConfigError:
            return None  # the NumPy path raises the error that explains it
        if np.ndim(law.derivative_filter) != 0:
            return None
        tau = float(law.derivative_filter)
        block[loops.CH_FEATURES] = loops.FEATURES_FOPID
        ops = (law.integral_operator, law.derivative_operator)
        for i, (q, op) in enumerate(zip((loops.CH_OP_I, loops.CH_OP_D), ops, strict=True)):
            kind, size, op_table, width = _kernels().operator_parts(op, n_samples, batch)
            block[q : q + 3] = [kind, size, table.add(op_table)]
            op_widths[i] = width
    else:
        block[loops.CH_FEATURES] = loops.FEATURES_DELAYS
    return block, tau, op_widths, 1


def _neural_channel_parts(channel, sample_time: float, table: _Table, n_samples: int, batch: int):
    """(ints block with its tails, τ, operator state widths, widest layer) of one channel."""
    loops = _loops()
    features = _feature_parts(channel.features, sample_time, table, n_samples, batch)
    if features is None:
        return None
    block, tau, op_widths, _ = features
    net = channel.net
    processing = _input_processing(net.input_chain)
    out_stages = _output_processing(net.output_chain)
    layers = _layer_ints(net)
    if processing is None or out_stages is None or layers is None:
        return None
    selected, in_stages = processing
    block[loops.CH_N_SELECTED] = len(selected)
    block[loops.CH_N_IN_STAGES] = in_stages.shape[0]
    block[loops.CH_IN_STAGES_OFFSET] = table.add(in_stages.reshape(-1)) if in_stages.size else 0
    block[loops.CH_N_OUT_STAGES] = out_stages.shape[0]
    block[loops.CH_OUT_STAGES_OFFSET] = table.add(out_stages.reshape(-1)) if out_stages.size else 0
    weights = net.params if channel.params is None else channel.params
    block[loops.CH_WEIGHTS_OFFSET] = table.add(weights)
    return block + selected + layers, tau, op_widths, max(net.sizes)


# --------------------------------------------------------------------------- NNTrackerController
def pack_nn_tracker(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    """Pack a reset :class:`NNTrackerController` whose law's version is :data:`NN_TRACKER_LAW`."""
    law = controller.law()
    if law.version != NN_TRACKER_LAW:
        return None
    n_in, hidden, n_out = law.layer_sizes
    # the law is tanh then linear whatever the network's transfer names, without processing
    layers = [2, hidden, n_in, _loops().TF_TANSIG, n_out, hidden, _loops().TF_PURELIN]
    kernels = _kernels()
    # the model's computed torque in the Kanayama kernel's layout, its gains and limit zeroed
    columns = [
        law.voltage_limit or 0.0,
        *[0.0] * 5,
        *kernels.model_constants(law.model),
        *law.feature_scales.tolist(),
        law.output_scale,
    ]
    table = _Table()
    theta = law.weights
    table.add(theta[0] if theta.shape[0] == 1 else theta)
    widest = max(law.layer_sizes)
    return kernels.KernelSpec(
        FAMILY_NN_TRACKER,
        np.asarray([widest, 2, *layers], dtype=np.int64),
        kernels.packed_rows(columns, batch),
        table.array(batch),
        np.zeros((batch, 2 * widest)),
    )


# --------------------------------------------------------------------------- PreviewTracker
def pack_nn_preview(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    """Pack a reset :class:`PreviewTrackerController` whose law's version is
    :data:`NN_PREVIEW_LAW`.

    With a reference of its own the points ahead are sampled here, once, at every controller
    sample's time ``s · sample_time`` plus each preview time (the instants the NumPy loop
    observes when ``dt`` is the sample time, to round-off of the time otherwise), into a table
    the loop indexes by sample; without one the loop extrapolates the current sample's arc.
    """
    law = controller.law()
    if law.version != NN_PREVIEW_LAW:
        return None
    loops = _loops()
    kernels = _kernels()
    n_in, hidden, n_out = law.layer_sizes
    taus = np.asarray(law.preview_times, dtype=float)
    n_points = taus.size
    if n_in != loops.PV_CURRENT + 4 * n_points or n_out != 2:
        return None
    steer_mode = loops.PV_SATURATION_CODES.get(law.saturation)
    if steer_mode is None:
        return None
    columns = [
        law.voltage_limit or 0.0,
        *[0.0] * 5,
        *kernels.model_constants(law.model),
        *np.asarray(law.feature_scales, dtype=float).tolist(),
        law.output_scale,
        law.integral_limit,
        law.steering_margin,
        *taus.tolist(),
    ]
    shared = kernels.packed_rows(columns, batch)
    width = shared.shape[1]
    # the parameter vectors [gains, weights] after the shared columns: one row, or one per
    # member (then the rows of the shared columns repeat)
    theta = np.concatenate((law.integral_gains, law.weights), axis=1)
    params = np.ascontiguousarray(_side_by_side(shared, theta))
    offsets = [loops.PV_SCALES + n_in, loops.PV_SCALES + n_in + 3, width, width + 2]
    layers = [2, hidden, n_in, loops.TF_TANSIG, n_out, hidden, loops.TF_PURELIN]
    widest = max(law.layer_sizes)
    from_table = law.reference is not None
    if from_table:
        times = (law.sample_time * np.arange(n_samples))[:, None] + taus[None, :]
        # one flat array of instants, as the NumPy law samples its P instants each step
        ahead = law.reference.sample(times.reshape(-1))
        points = np.stack(
            [np.broadcast_to(getattr(ahead, k), (times.size,)) for k in ("x", "y", "v", "omega")],
            axis=-1,
        )
        table = np.ascontiguousarray(points.reshape(1, -1), dtype=float)
    else:
        table = np.zeros((1, 1))
    ints = [widest, n_points, int(from_table), *offsets, steer_mode, *layers]
    return kernels.KernelSpec(
        FAMILY_NN_PREVIEW,
        np.asarray(ints, dtype=np.int64),
        params,
        table,
        np.zeros((batch, loops.PV_STATE + 2 * widest)),
    )


# --------------------------------------------------------------------------- OnlineNeuralController
def pack_online_neural(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    """Pack a reset :class:`OnlineNeuralController` (its law and, as a
    :class:`~agvtrack.sim.kernels.KernelSegment`, its updates between segments)."""
    neural = _pack_neural_law(controller, batch, n_samples)
    if neural is None:
        return None
    loops = _loops()
    period = controller.settings.update_period
    run_teacher = controller.settings.target == "fopid"
    packed = _with_teacher(FAMILY_ONLINE_NEURAL, neural, controller, period, run_teacher, n_samples)
    if packed is None:
        return None
    spec, record_at = packed
    ints = spec.ints[loops.ONLINE_HEADER :]
    weights = [int(ints[ints[2 + c] + loops.CH_WEIGHTS_OFFSET]) for c in range(2)]

    def between(times: np.ndarray, packed: tuple) -> None:
        rows = _recorded(packed[3], record_at, batch, times.size)
        changed = controller.learn_samples(
            times, rows[..., 0:3], rows[..., 3:6], rows[..., 6:8], rows[..., 8:10]
        )
        if changed:
            table = packed[2]
            channels = (controller.heading, controller.speed)
            for offset, channel in zip(weights, channels, strict=True):
                table[:, offset : offset + channel.params.shape[1]] = channel.params

    return replace(spec, segment=_kernels().KernelSegment(period, between))


# --------------------------------------------------------------------------- TeacherRecorder
#: Samples per segment of a teacher recording (the record held in the members' state).
RECORD_SEGMENT = 100


def pack_teacher_recorder(controller: Controller, batch: int, n_samples: int) -> KernelSpec | None:
    """Pack a reset :class:`TeacherRecorder` (the teacher's law, the features of its loop
    errors, and the rows handed back to the recorder after every segment)."""
    extractors = [controller.extractors[loop] for loop in ("heading", "speed")]
    if any(compiled_law_of(extractor) != FEATURE_EXTRACTOR for extractor in extractors):
        return None
    # the teacher's limit acts inside its own law: the features' block has none
    features = _assemble(
        FAMILY_TEACHER_RECORD,
        [_feature_parts, *extractors],
        (controller.sample_time, "paper", None),
        batch,
        n_samples,
    )
    if features is None:
        return None
    period = min(RECORD_SEGMENT, max(1, n_samples))
    packed = _with_teacher(FAMILY_TEACHER_RECORD, features, controller, period, True, n_samples)
    if packed is None:
        return None
    spec, record_at = packed

    def between(times: np.ndarray, packed: tuple) -> None:
        controller.record_samples(times, _recorded(packed[3], record_at, batch, times.size))

    return replace(spec, segment=_kernels().KernelSegment(period, between))


def _with_teacher(
    family: str, first: KernelSpec, controller, period: int, run_teacher: bool, n_samples: int
):
    """``first`` (a packed law at offset 0) with ``controller.teacher``'s two-loop law and a
    record of ``period`` samples after it, under the header of ``_loops``; with the
    record's column in the state. ``None`` if the teacher has no two-loop kernel."""
    kernels = _kernels()
    loops = _loops()
    teacher = kernels.kernel_spec(controller.teacher, first.state.shape[0], n_samples)
    if teacher is None or teacher.family != FAMILY_TWO_LOOP:
        return None
    if abs(controller.teacher.sample_time - controller.sample_time) > 1e-9 * controller.sample_time:
        return None  # the NumPy path runs both at the controller's sample time
    header = [0] * loops.ONLINE_HEADER
    header[loops.ONLINE_TEACHER_INTS] = loops.ONLINE_HEADER + first.ints.size
    header[loops.ONLINE_TEACHER_PARAMS] = first.params.shape[1]
    header[loops.ONLINE_TEACHER_TABLE] = first.table.shape[1]
    header[loops.ONLINE_TEACHER_STATE] = first.state.shape[1]
    record_at = first.state.shape[1] + teacher.state.shape[1]
    header[loops.ONLINE_RECORD_STATE] = record_at
    header[loops.ONLINE_PERIOD] = period
    header[loops.ONLINE_RUN_TEACHER] = int(run_teacher)
    batch = first.state.shape[0]
    record = np.zeros((batch, period * loops.ONLINE_RECORD))
    spec = kernels.KernelSpec(
        family,
        np.concatenate([np.asarray(header, dtype=np.int64), first.ints, teacher.ints]),
        _side_by_side(first.params, teacher.params),
        _side_by_side(first.table, teacher.table),
        np.concatenate([first.state, teacher.state, record], axis=1),
    )
    return spec, record_at


def _recorded(state: np.ndarray, record_at: int, batch: int, n: int) -> np.ndarray:
    """The first ``n`` samples of the record in the members' state, shape (B, n, record)."""
    width = _loops().ONLINE_RECORD
    return state[:, record_at : record_at + n * width].reshape(batch, n, width)


def _side_by_side(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Two (1 or B, k) blocks as one (rows, k1 + k2) array (a shared row repeated if needed)."""
    rows = max(first.shape[0], second.shape[0])
    return np.concatenate(
        [
            np.broadcast_to(first, (rows, first.shape[1])),
            np.broadcast_to(second, (rows, second.shape[1])),
        ],
        axis=1,
    )


#: The packer of each neural family (merged into :data:`agvtrack.sim.kernels._PACKERS`).
PACKERS: dict[str, Packer] = {
    FAMILY_NEURAL: pack_neural,
    FAMILY_NN_TRACKER: pack_nn_tracker,
    FAMILY_ONLINE_NEURAL: pack_online_neural,
    FAMILY_TEACHER_RECORD: pack_teacher_recorder,
    FAMILY_NN_PREVIEW: pack_nn_preview,
}
