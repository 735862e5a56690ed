"""The neural controllers' laws for the compiled closed loop (numba), one member at a time.

Three families join the closed loop of :mod:`agvtrack.sim._loops`:

- ``KIND_NEURAL``: :class:`agvtrack.control.neural.NeuralController` (two channels, each a
  feature extractor — FOPID terms ``[e, I^λ e, D^μ e]`` through the operators of
  :func:`agvtrack.sim._loops._operator`, or tapped delays — then the input processing, an MLP
  and the reverse output processing; then the mixer and the controller's own voltage limit);
- ``KIND_NN_TRACKER``: :class:`agvtrack.control.nn_tracker.NNTrackerController` (model-based
  feed-forward at the reference velocities plus an MLP on the scaled robot-frame errors);
- ``KIND_ONLINE_NEURAL``: the per-sample law of
  :class:`agvtrack.control.neural.OnlineNeuralController`: the neural law, then its FOPID
  teacher on the same measurement (its voltages are not applied), each sample's features and
  voltages recorded in the member's state for the LM updates that run in Python between
  segments of the run (:class:`agvtrack.sim.kernels.KernelSegment`).

The packed layouts are written by :mod:`agvtrack.sim.neural_kernels`. Importing this module
registers the three families with :mod:`agvtrack.sim._loops` (their tags and a branch of the law
dispatch); it compiles nothing.

Caching: the closed loop of :mod:`agvtrack.sim._loops` is cached on disk with the stamp of that
file, which does not see edits of this one. The families' tags therefore carry a digest of this
file's source in their (record) dtype: an edit here changes the tag's type, so the loop is
compiled afresh instead of a stale cached copy being loaded. The laws here are not cached
themselves (their machine code lives in the cached loop), so an edit of ``_loops.py`` (which
invalidates the loop's cache) recompiles them with the current helpers.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
from numba import njit, types
from numba.extending import overload

from agvtrack.sim import _loops
from agvtrack.sim._loops import (
    OP_IDENTITY,
    _controller_step,
    _family_applied,
    _kanayama_step,
    _operator,
    _two_loop_applied,
    _two_loop_step,
    _wrap,
)

# Far from the numbers of _loops.py's own families, which may grow.
KIND_NEURAL = 30
KIND_NN_TRACKER = 31
KIND_ONLINE_NEURAL = 32
KIND_TEACHER_RECORD = 33

FEATURES_FOPID = 0
FEATURES_DELAYS = 1
TF_TANSIG = 0
TF_LOGSIG = 1
TF_PURELIN = 2
TF_POSLIN = 3

# neural ints: [topology, largest layer width W, block offset of channel 0, of channel 1], then
# per channel a block of CHANNEL_INTS (offsets below) followed by its selection indices and
# its layer triples (n_out, n_in, transfer).
CH_FEATURES = 0
CH_OP_I = 1  # type, size, table offset, state offset
CH_OP_D = 5
CH_STATE_OFFSET = 9
CH_N_SELECTED = 10
CH_SELECTED_OFFSET = 11
CH_N_IN_STAGES = 12
CH_IN_STAGES_OFFSET = 13  # table: stage-major (xoffset, gain, ymin) per selected input
CH_LAYERS_OFFSET = 14  # ints: number of layers, then one triple per layer
CH_WEIGHTS_OFFSET = 15  # table: the parameter vector (MATLAB getwb order)
CH_N_OUT_STAGES = 16
CH_OUT_STAGES_OFFSET = 17  # table: (xoffset, gain, ymin) per stage, applied in reverse
CHANNEL_INTS = 18
# neural channel state: integral, derivative, previous derivative input, first-sample flag,
# e(k-1), e(k-2), then the sample's three features (NeuralChannel.last_features); the
# operators' memories follow both blocks
NEURAL_CH_STATE = 9
CH_LAST_FEATURES = 6

# online ints: a header of ONLINE_HEADER numbers, then the neural ints (from ONLINE_HEADER) and
# the teacher's two-loop ints; params, table and state are the neural law's, then the
# teacher's (state: then the record of the segment's samples, ONLINE_RECORD numbers each:
# heading features, speed features, teacher E_R, E_L, network E_R, E_L)
ONLINE_TEACHER_INTS = 0  # offset of the teacher's ints
ONLINE_TEACHER_PARAMS = 1
ONLINE_TEACHER_TABLE = 2
ONLINE_TEACHER_STATE = 3
ONLINE_RECORD_STATE = 4
ONLINE_PERIOD = 5  # samples per segment (the record's slots)
ONLINE_RUN_TEACHER = 6  # 0: the targets need no teacher ("error" targets)
ONLINE_HEADER = 7
ONLINE_RECORD = 10
# teacher recording (KIND_TEACHER_RECORD): the online layout with the feature extractors'
# channel blocks in place of the neural law's (no network); the teacher's voltages are applied.
# Record per sample: heading features, speed features, the two loop errors, teacher E_R, E_L.

# tracker ints: [W, layers offset (= 2), number of layers, triples...]; params: voltage limit,
# a Kanayama parameter block with zero gains and no limit (the model's computed torque), the 8
# feature scales, the output scale [V]; table: the weights
KANAYAMA_PARAMS = 20


def _source_digest() -> str:
    return hashlib.sha1(Path(__file__).read_bytes()).hexdigest()[:16]


_DIGEST = _source_digest()
NEURAL_TAG = np.dtype([(f"neural_{_DIGEST}", np.int8)])
NN_TRACKER_TAG = np.dtype([(f"nn_tracker_{_DIGEST}", np.int8)])
ONLINE_TAG = np.dtype([(f"online_neural_{_DIGEST}", np.int8)])
TEACHER_RECORD_TAG = np.dtype([(f"teacher_record_{_DIGEST}", np.int8)])


@njit
def _transfer(code, n):
    """The MATLAB transfer functions of :mod:`agvtrack.nn.transfer` for one net input."""
    if code == TF_TANSIG:
        return math.tanh(n)
    if code == TF_LOGSIG:
        return 0.5 * (1.0 + math.tanh(0.5 * n))
    if code == TF_POSLIN:
        return max(n, 0.0)
    return n


@njit
def _network(ints, layers, weights, w_off, buf_a, buf_b):
    """An MLP's forward pass (inputs in ``buf_a``); returns the buffer holding the outputs.

    ``ints[layers]`` is the number of layers, then per layer ``(n_out, n_in, transfer)``; the
    parameters start at ``weights[w_off]`` in the layout of
    :func:`agvtrack.nn.network.parameter_layout` (per layer the bias, then the weights
    column-major).
    """
    src = buf_a
    dst = buf_b
    off = w_off
    for layer in range(ints[layers]):
        q = layers + 1 + 3 * layer
        n_out = ints[q]
        n_in = ints[q + 1]
        code = ints[q + 2]
        w = off + n_out
        for o in range(n_out):
            acc = 0.0
            for i in range(n_in):
                acc += src[i] * weights[w + i * n_out + o]
            dst[o] = _transfer(code, acc + weights[off + o])
        off += n_out * (n_in + 1)
        src, dst = dst, src
    return src


@njit
def _channel_features(c, e, ints, p, table, st, sample, dt, scratch):
    """FeatureExtractor.step of channel ``c``: its three features of the error ``e``, kept in
    the channel's state at ``CH_LAST_FEATURES`` (and returned)."""
    cb = ints[2 + c]
    so = ints[cb + CH_STATE_OFFSET]
    if ints[cb + CH_FEATURES] == FEATURES_FOPID:
        # FOPIDChannel.terms: the operators, then the unit-gain filtered derivative and sum
        g_i = e
        q = cb + CH_OP_I
        if ints[q] != OP_IDENTITY:
            g_i = _operator(
                ints[q], ints[q + 1], table, ints[q + 2], st, ints[q + 3], sample, e, scratch
            )
        g_d = e
        q = cb + CH_OP_D
        if ints[q] != OP_IDENTITY:
            g_d = _operator(
                ints[q], ints[q + 1], table, ints[q + 2], st, ints[q + 3], sample, e, scratch
            )
        if st[so + 3] != 0.0:
            st[so + 2] = g_d
            st[so + 3] = 0.0
        tau = p[1 + c]
        st[so + 1] = (tau * st[so + 1] + (g_d - st[so + 2])) / (tau + dt)
        st[so + 2] = g_d
        st[so] = st[so] + dt * g_i
        f0 = e
        f1 = st[so]
        f2 = st[so + 1]
    else:
        f0 = e
        f1 = st[so + 4]
        f2 = st[so + 5]
        st[so + 5] = f1
        st[so + 4] = e
    st[so + CH_LAST_FEATURES] = f0
    st[so + CH_LAST_FEATURES + 1] = f1
    st[so + CH_LAST_FEATURES + 2] = f2
    return f0, f1, f2


@njit
def _neural_channel(c, e, ints, p, table, st, sample, dt, scratch):
    """One neural channel: features of the error, processing, network, reverse processing."""
    cb = ints[2 + c]
    width = ints[1]
    f0, f1, f2 = _channel_features(c, e, ints, p, table, st, sample, dt, scratch)
    buf_a = scratch[:width]
    buf_b = scratch[width : 2 * width]
    n_sel = ints[cb + CH_N_SELECTED]
    stages = ints[cb + CH_N_IN_STAGES]
    t_in = ints[cb + CH_IN_STAGES_OFFSET]
    for k in range(n_sel):
        raw = ints[ints[cb + CH_SELECTED_OFFSET] + k]
        x = f0 if raw == 0 else (f1 if raw == 1 else f2)
        for s in range(stages):
            t = t_in + 3 * (s * n_sel + k)
            x = (x - table[t]) * table[t + 1] + table[t + 2]
        buf_a[k] = x
    out = _network(
        ints, ints[cb + CH_LAYERS_OFFSET], table, ints[cb + CH_WEIGHTS_OFFSET], buf_a, buf_b
    )
    y = out[0]
    t_out = ints[cb + CH_OUT_STAGES_OFFSET]
    for s in range(ints[cb + CH_N_OUT_STAGES] - 1, -1, -1):
        t = t_out + 3 * s
        y = (y - table[t + 2]) / table[t + 1] + table[t]
    return y


@njit
def _clip(u, limit):
    """``u`` clipped to ±``limit`` (``limit`` 0: no limit)."""
    return min(max(u, -limit), limit) if limit > 0.0 else u


@njit
def _neural_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    u_h = _neural_channel(0, _wrap(ref[2] - meas[2]), ints, p, table, st, sample, dt, scratch)
    u_s = _neural_channel(1, ref[3] - meas[3], ints, p, table, st, sample, dt, scratch)
    # the mixer of agvtrack.control.base.mix, then the controller's own limit
    paper = ints[0] == 0
    out[0] = _clip(u_h if paper else u_s + u_h, p[0])
    out[1] = _clip(u_s if paper else u_s - u_h, p[0])


@njit
def _nn_tracker_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """NNTrackerController.step: feed-forward at the reference velocities + mix(MLP) [V]."""
    limit = p[0]
    # feedforward_voltages: Kanayama's computed torque with zero gains, measured at the
    # reference itself, is the inverse dynamics at the reference velocities and accelerations
    _kanayama_step(p[1 : 1 + KANAYAMA_PARAMS], ref, ref, out)
    ff_r = out[0]
    ff_l = out[1]
    x, y, th, v, w = meas[0], meas[1], meas[2], meas[3], meas[4]
    xr, yr, tr, vr, wr = ref[0], ref[1], ref[2], ref[3], ref[4]
    # feedback_features: robot-frame errors, scaled
    width = ints[0]
    buf_a = scratch[:width]
    buf_b = scratch[width : 2 * width]
    # robot_frame_errors (along-track, cross-track, heading), then the inputs' scales
    c, s = math.cos(th), math.sin(th)
    buf_a[0] = (c * (xr - x) + s * (yr - y)) / p[21]
    buf_a[1] = (-s * (xr - x) + c * (yr - y)) / p[22]
    e3 = _wrap(tr - th)
    buf_a[2] = math.sin(e3) / p[23]
    buf_a[3] = (1.0 - math.cos(e3)) / p[24]
    buf_a[4] = vr / p[25]
    buf_a[5] = wr / p[26]
    buf_a[6] = (v - vr) / p[27]
    buf_a[7] = (w - wr) / p[28]
    net = _network(ints, ints[1], table, 0, buf_a, buf_b)
    du_s = p[29] * net[0]
    du_d = p[29] * net[1]
    out[0] = _clip(ff_r + (du_s + du_d), limit)
    out[1] = _clip(ff_l + (du_s - du_d), limit)


@njit
def _first_law(ints, p, table, st):
    """The blocks of the law ahead of the teacher in a with-teacher layout (views)."""
    return (
        ints[ONLINE_HEADER : ints[ONLINE_TEACHER_INTS]],
        p[: ints[ONLINE_TEACHER_PARAMS]],
        table[: ints[ONLINE_TEACHER_TABLE]],
        st[: ints[ONLINE_TEACHER_STATE]],
    )


@njit
def _teacher_views(ints, p, st):
    """The teacher's ints, parameters and state in a with-teacher layout (views)."""
    return (
        ints[ints[ONLINE_TEACHER_INTS] :],
        p[ints[ONLINE_TEACHER_PARAMS] :],
        st[ints[ONLINE_TEACHER_STATE] : ints[ONLINE_RECORD_STATE]],
    )


@njit
def _teacher_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """The teacher's two-loop law of a with-teacher layout, its voltages in ``out``."""
    t_ints, t_p, t_st = _teacher_views(ints, p, st)
    t_table = table[ints[ONLINE_TEACHER_TABLE] :]
    _two_loop_step(t_ints, t_p, t_table, t_st, sample, dt, meas, ref, scratch, out)


@njit
def _record_at(ints, sample):
    """Where this sample's record starts in the member's state."""
    return ints[ONLINE_RECORD_STATE] + (sample % ints[ONLINE_PERIOD]) * ONLINE_RECORD


@njit
def _online_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """OnlineNeuralController.step without its updates: the neural law, the teacher, the record."""
    neural, n_p, n_table, n_st = _first_law(ints, p, table, st)
    _neural_step(neural, n_p, n_table, n_st, sample, dt, meas, ref, scratch, out)
    r = _record_at(ints, sample)
    net_r = out[0]
    net_l = out[1]
    for c in range(2):
        so = neural[neural[2 + c] + CH_STATE_OFFSET] + CH_LAST_FEATURES
        for i in range(3):
            st[r + 3 * c + i] = st[so + i]
    if ints[ONLINE_RUN_TEACHER] != 0:
        _teacher_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)
        st[r + 6] = out[0]
        st[r + 7] = out[1]
    st[r + 8] = net_r
    st[r + 9] = net_l
    out[0] = net_r
    out[1] = net_l


@njit
def _teacher_record_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """TeacherRecorder.step: the teacher's law (applied), the features of its loop errors."""
    _teacher_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)
    features, f_p, f_table, f_st = _first_law(ints, p, table, st)
    r = _record_at(ints, sample)
    errors = (_wrap(ref[2] - meas[2]), ref[3] - meas[3])
    for c in range(2):
        f = _channel_features(c, errors[c], features, f_p, f_table, f_st, sample, dt, scratch)
        for i in range(3):
            st[r + 3 * c + i] = f[i]
    st[r + 6] = errors[0]
    st[r + 7] = errors[1]
    st[r + 8] = out[0]
    st[r + 9] = out[1]


def _is_tag(tag, dtype: np.dtype) -> bool:
    return isinstance(tag.dtype, types.Record) and tuple(tag.dtype.fields) == dtype.names


#: Each family's tag and its per-member law (one signature for all).
_LAWS = (
    (NEURAL_TAG, _neural_step),
    (NN_TRACKER_TAG, _nn_tracker_step),
    (ONLINE_TAG, _online_step),
    (TEACHER_RECORD_TAG, _teacher_record_step),
)


@overload(_controller_step)
def _neural_laws(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    law = next((law for family, law in _LAWS if _is_tag(tag, family)), None)
    if law is None:
        return None

    def step(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
        law(ints, p, table, st, sample, dt, meas, ref, scratch, out)

    return step


@njit
def _teacher_record_applied(ints, p, st, dt, e_r, e_l):
    t_ints, t_p, t_st = _teacher_views(ints, p, st)
    _two_loop_applied(t_ints, t_p, t_st, dt, e_r, e_l)


@overload(_family_applied)
def _neural_applied(tag, ints, p, st, dt, e_r, e_l):
    # the teacher recording's teacher is told of the actuator's saturation (the other neural
    # families are not registered as reacting: _loops's default, no reaction)
    if _is_tag(tag, TEACHER_RECORD_TAG):

        def teacher_record(tag, ints, p, st, dt, e_r, e_l):
            _teacher_record_applied(ints, p, st, dt, e_r, e_l)

        return teacher_record
    return None


# The neural and online families' saturation notification is _loops's default (nothing): their
# state does not react to clipped voltages, on the NumPy path either (the online law's teacher
# sees its own limit, inside its step, as TwoLoopController.step does); the teacher recording
# tells its teacher, as the Recorder wrapper does.
_loops._FAMILY_DTYPES[KIND_NEURAL] = NEURAL_TAG
_loops._FAMILY_DTYPES[KIND_NN_TRACKER] = NN_TRACKER_TAG
_loops._FAMILY_DTYPES[KIND_ONLINE_NEURAL] = ONLINE_TAG
_loops._FAMILY_DTYPES[KIND_TEACHER_RECORD] = TEACHER_RECORD_TAG
_loops._REACTING_FAMILIES.add(TEACHER_RECORD_TAG.names)
