"""ONNX graphs of the controllers' laws (two-loop PID/FOPID/neural, Kanayama, LQR, pure pursuit,
the neural trackers), batch-first, with explicit state for the stateful laws.

The graph takes ``measurement`` ``(B, 5)`` = ``[x, y, θ, v, ω]`` and ``reference`` ``(B, 7)``
= ``[x_r, y_r, θ_r, v_r, ω_r, v̇_r, ω̇_r]`` and returns ``voltages`` ``(B, 2)`` = ``[E_R, E_L]``
[V], in float64 or float32; the preview tracker also takes ``preview`` ``(B, P, 4)``, the
reference's ``x, y, v, ω`` at each of its preview times after the sample. The laws are written
once below over :class:`Tensor`, a thin
symbolic array whose arithmetic adds ONNX nodes, in the order of operations of the Python
laws. ONNX has no ``atan2`` (and onnxruntime no float64 ``Atan``): the heading error is
wrapped by whole turns instead, which agrees with ``atan2(sin d, cos d)`` to round-off.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.export._adapters import (
    controller_law,
    is_twist,
    scalar,
    single_lqr_tables,
    steady_twist_parts,
)
from agvtrack.export._tracker_c import STEADY_TWIST_LAWS, TWIST_LAWS, model_constants

__all__ = ["ONNX_LAWS", "law_graph"]

#: ``compiled_law`` of the controllers written as ONNX graphs.
ONNX_LAWS = ("kanayama", "lqr", "nn_tracker", "pure_pursuit", "two_loop", "nn_preview")


class Builder:
    """Nodes and initialisers of one graph, constants in the graph's float type."""

    def __init__(self, onnx: Any, dtype: type) -> None:
        self.onnx = onnx
        self.dtype = np.dtype(dtype)
        self.nodes: list = []
        self.initializers: list = []
        self._count = 0

    def _name(self, stem: str) -> str:
        self._count += 1
        return f"{stem}_{self._count}"

    def const(self, value: Any, stem: str = "c", integer: bool = False) -> Tensor:
        name = self._name(stem)
        arr = np.asarray(value, dtype=np.int64 if integer else self.dtype)
        self.initializers.append(self.onnx.numpy_helper.from_array(arr, name))
        return Tensor(self, name)

    def op(self, op_type: str, *inputs: Tensor, **attrs: Any) -> Tensor:
        out = self._name(op_type.lower())
        self.nodes.append(
            self.onnx.helper.make_node(
                op_type, [t.name for t in inputs], [out], name=f"{out}_node", **attrs
            )
        )
        return Tensor(self, out)

    def int32(self, value: Any) -> Tensor:
        """An int32 constant (the type ``Cast`` of a mask gives ``ArgMax``)."""
        name = self._name("i32")
        arr = np.asarray(value, dtype=np.int32)
        self.initializers.append(self.onnx.numpy_helper.from_array(arr, name))
        return Tensor(self, name)

    def lift(self, value: Any) -> Tensor:
        return value if isinstance(value, Tensor) else self.const(value)

    def column(self, matrix: Tensor, index: int) -> Tensor:
        """Column ``index`` of a ``(B, n)`` tensor, shape ``(B,)``."""
        return self.op("Gather", matrix, self.const(index, "index", integer=True), axis=1)

    def stack(self, *columns: Tensor) -> Tensor:
        """``(B,)`` columns side by side, shape ``(B, n)``."""
        axes = self.const([1], "axes", integer=True)
        return self.op("Concat", *(self.op("Unsqueeze", c, axes) for c in columns), axis=1)

    def where(self, condition: Tensor, a: Any, b: Any) -> Tensor:
        return self.op("Where", condition, self.lift(a), self.lift(b))

    def wrap(self, angle: Tensor) -> Tensor:
        """``angle`` wrapped to ``[−π, π)`` as ``angle − 2π ⌊(angle + π) / 2π⌋`` (the value of
        ``atan2(sin a, cos a)`` to round-off; onnxruntime has no float64 ``Atan``)."""
        turns = self.op("Floor", (angle + np.pi) / (2.0 * np.pi))
        return angle - (2.0 * np.pi) * turns


class Tensor:
    """A node output of a :class:`Builder`'s graph with NumPy-like arithmetic."""

    def __init__(self, builder: Builder, name: str) -> None:
        self.builder = builder
        self.name = name

    def _binary(self, op: str, other: Any, reverse: bool = False) -> Tensor:
        other = self.builder.lift(other)
        a, b = (other, self) if reverse else (self, other)
        return self.builder.op(op, a, b)

    def __add__(self, other: Any) -> Tensor:
        return self._binary("Add", other)

    def __radd__(self, other: Any) -> Tensor:
        return self._binary("Add", other, reverse=True)

    def __sub__(self, other: Any) -> Tensor:
        return self._binary("Sub", other)

    def __rsub__(self, other: Any) -> Tensor:
        return self._binary("Sub", other, reverse=True)

    def __mul__(self, other: Any) -> Tensor:
        return self._binary("Mul", other)

    def __rmul__(self, other: Any) -> Tensor:
        return self._binary("Mul", other, reverse=True)

    def __truediv__(self, other: Any) -> Tensor:
        return self._binary("Div", other)

    def __rtruediv__(self, other: Any) -> Tensor:
        return self._binary("Div", other, reverse=True)

    def __neg__(self) -> Tensor:
        return self.builder.op("Neg", self)


def _clip(g: Builder, x: Tensor, lo: float, hi: float) -> Tensor:
    return g.op("Clip", x, g.const(lo), g.const(hi))


def _frame_errors(g: Builder, m: list[Tensor], r: list[Tensor]) -> tuple[Tensor, ...]:
    """Robot-frame errors e1, e2 [m] and the wrapped heading error e3 [rad]."""
    dx, dy = r[0] - m[0], r[1] - m[1]
    c, s = g.op("Cos", m[2]), g.op("Sin", m[2])
    d = r[2] - m[2]
    e3 = g.wrap(d)
    return c * dx + s * dy, -s * dx + c * dy, e3


def _torque_voltages(
    g: Builder, k: dict[str, float], v: Tensor, w: Tensor, a_v: Tensor, a_w: Tensor
) -> tuple[Tensor, Tensor]:
    """Computed torque through the motors at velocities ``(v, w)`` for accelerations ``a``."""
    g0 = k["M11"] * a_v + (-(k["MA"] * w)) * w + k["D11"] * v
    g1 = k["M22"] * a_w + (k["MA"] * w) * v + k["D22"] * w
    tau_r = k["BI00"] * g0 + k["BI01"] * g1
    tau_l = k["BI10"] * g0 + k["BI11"] * g1
    lw = w * k["HALF_TRACK"]
    phi_r = (v + lw) * k["INV_R"]
    phi_l = (v - lw) * k["INV_R"]
    e_r = k["RA"] * ((tau_r + k["N2BM"] * phi_r) / k["NKM"]) + k["NKB"] * phi_r
    e_l = k["RA"] * ((tau_l + k["N2BM"] * phi_l) / k["NKM"]) + k["NKB"] * phi_l
    return e_r, e_l


def _kanayama(g: Builder, controller: Any, m: list[Tensor], r: list[Tensor], k: dict):
    law = controller_law(controller)
    kx, ky, kt, k4 = (
        scalar(f"controller.{key}", getattr(law, key)) for key in ("kx", "ky", "ktheta", "k4")
    )
    e1, e2, e3 = _frame_errors(g, m, r)
    vr, wr, dvr, dwr = r[3], r[4], r[5], r[6]
    v, w = m[3], m[4]
    c3, s3 = g.op("Cos", e3), g.op("Sin", e3)
    # σ k_θ of KanayamaController.commands: the heading term stays damping when reversing
    kt = g.where(g.op("Less", vr, g.const(0.0)), -kt, kt)
    v_c = vr * c3 + kx * e1
    w_c = wr + vr * (ky * e2 + kt * s3)
    de1 = w * e2 - v + vr * c3
    de2 = -w * e1 + vr * s3
    de3 = wr - w
    dv_c = dvr * c3 - vr * s3 * de3 + kx * de1
    dw_c = dwr + dvr * (ky * e2 + kt * s3) + vr * (ky * de2 + kt * c3 * de3)
    return _torque_voltages(g, k, v, w, dv_c + k4 * (v_c - v), dw_c + k4 * (w_c - w))


def _kanayama_twist(g: Builder, controller: Any, m: list[Tensor], r: list[Tensor]):
    """Kanayama's kinematic command ``v_c, ω_c`` (KanayamaController.twist)."""
    law = controller_law(controller)
    kx, ky, kt = (scalar(f"controller.{key}", getattr(law, key)) for key in ("kx", "ky", "ktheta"))
    e1, e2, e3 = _frame_errors(g, m, r)
    vr, wr = r[3], r[4]
    c3, s3 = g.op("Cos", e3), g.op("Sin", e3)
    kt = g.where(g.op("Less", vr, g.const(0.0)), -kt, kt)
    return vr * c3 + kx * e1, wr + vr * (ky * e2 + kt * s3)


def _nn_tracker(g: Builder, controller: Any, m: list[Tensor], r: list[Tensor], k: dict):
    law = controller_law(controller)
    weights = np.asarray(law.weights, float)
    if weights.shape[0] != 1:
        raise ConfigError("controller.theta", "per-member weights", "one weight vector")
    (w1, w2), (b1, b2) = controller.net.unpack(weights[0])
    e1, e2, e3 = _frame_errors(g, m, r)
    ff_r, ff_l = _torque_voltages(g, k, r[3], r[4], r[5], r[6])
    raw = g.stack(e1, e2, g.op("Sin", e3), 1.0 - g.op("Cos", e3), r[3], r[4], m[3] - r[3],
                  m[4] - r[4])  # fmt: skip
    features = raw / g.const(np.asarray(law.feature_scales, float))
    hidden = g.op("Tanh", g.op("MatMul", features, g.const(w1.T)) + g.const(b1))
    out = float(law.output_scale) * (g.op("MatMul", hidden, g.const(w2.T)) + g.const(b2))
    c0, c1 = g.column(out, 0), g.column(out, 1)
    return ff_r + (c0 + c1), ff_l + (c0 - c1)


def _lqr(g: Builder, controller: Any, m: list[Tensor], r: list[Tensor], k: dict | None):
    """``E_ff − K z`` of the scheduled LQR, or for a twist-output one (``k`` None: no model)
    the kinematic design's ``[v_r, ω_r] − K_k z`` of the three pose errors."""
    # (direction, n_v, n_w, 2, n_z): direction 0 for v_r >= 0, 1 (read at |v_r|) for v_r < 0
    law, table = single_lqr_tables(controller, "ONNX")
    n_v, n_w, _, n_z = table.shape[1:]
    speeds, yaw_rates = np.asarray(law.speeds, float), np.asarray(law.yaw_rates, float)
    e1, e2, e3 = _frame_errors(g, m, r)
    if k is None:
        z = g.stack(e1, e2, e3)  # (B, 3)
        ff_r, ff_l = r[3], r[4]
    else:
        z = g.stack(e1, e2, e3, r[3] - m[3], r[4] - m[4])  # (B, 5)
        ff_r, ff_l = _torque_voltages(g, k, r[3], r[4], r[5], r[6])
    # the first row of the reversing table in the flattened tables, for v_r < 0
    first_row = g.where(g.op("Less", r[3], g.const(0.0)), float(n_v * n_w), 0.0)
    sv = _clip(g, g.op("Abs", r[3]), speeds[0], speeds[-1])
    sw = _clip(g, r[4], yaw_rates[0], yaw_rates[-1])
    fv = (sv - speeds[0]) / (speeds[1] - speeds[0])
    fw = (sw - yaw_rates[0]) / (yaw_rates[1] - yaw_rates[0])
    iv = g.op("Min", g.op("Floor", fv), g.const(n_v - 2))
    iw = g.op("Min", g.op("Floor", fw), g.const(n_w - 2))
    tv, tw = fv - iv, fw - iw
    flat = g.const(table.reshape(2 * n_v * n_w, 2 * n_z))
    int64 = g.onnx.TensorProto.INT64

    def corner(di: int, dj: int) -> Tensor:
        index = g.op("Cast", first_row + ((iv + di) * n_w + (iw + dj)), to=int64)
        return g.op("Gather", flat, index, axis=0)  # (B, 2 n_z): gains of E_R then E_L

    axes = g.const([1], "axes", integer=True)
    tv2, tw2 = g.op("Unsqueeze", tv, axes), g.op("Unsqueeze", tw, axes)
    gains = (
        (1.0 - tv2) * (1.0 - tw2) * corner(0, 0)
        + tv2 * (1.0 - tw2) * corner(1, 0)
        + (1.0 - tv2) * tw2 * corner(0, 1)
        + tv2 * tw2 * corner(1, 1)
    )
    gains = g.op("Reshape", gains, g.const([-1, 2, n_z], "shape", integer=True))
    feedback = g.op("MatMul", gains, g.op("Unsqueeze", z, g.const([2], "axes", integer=True)))
    feedback = g.op("Reshape", feedback, g.const([-1, 2], "shape", integer=True))
    return ff_r - g.column(feedback, 0), ff_l - g.column(feedback, 1)


# ----------------------------------------------------------------------------- two-loop
class _State:
    """Slots of the graph's ``state`` input, read in order, and the values that replace them
    in ``state_out`` (a slot not replaced is passed through)."""

    def __init__(self, g: Builder, state: Tensor) -> None:
        self.g = g
        self.state = state
        self.width = 0
        self.slots: list[tuple[int, int]] = []  # (start, width)
        self.values: dict[int, Tensor] = {}
        self.initial: list[float] = []  # the state after reset

    def take(self, width: int = 1, initial: float = 0.0) -> tuple[int, Tensor]:
        """A new slot of ``width`` columns and its value: ``(B,)`` for one, else ``(B, width)``."""
        g, start = self.g, self.width
        self.width += width
        self.initial += [initial] * width
        self.slots.append((start, width))
        if width == 1:
            return len(self.slots) - 1, g.column(self.state, start)
        value = g.op(
            "Slice",
            self.state,
            g.const([start], "starts", integer=True),
            g.const([start + width], "ends", integer=True),
            g.const([1], "axes", integer=True),
        )
        return len(self.slots) - 1, value

    def set(self, slot: int, value: Tensor) -> None:
        self.values[slot] = value

    def out(self) -> Tensor:
        axes = None
        parts = []
        for slot, (start, width) in enumerate(self.slots):
            value = self.values.get(slot)
            if value is None:
                value = self.g.op(
                    "Slice",
                    self.state,
                    self.g.const([start], "starts", integer=True),
                    self.g.const([start + width], "ends", integer=True),
                    self.g.const([1], "axes", integer=True),
                )
            elif width == 1:
                axes = axes or self.g.const([1], "axes", integer=True)
                value = self.g.op("Unsqueeze", value, axes)
            parts.append(value)
        return self.g.op("Concat", *parts, axis=1)


class _PIDMemory:
    """The memory of one PID law (``PIDChannel``): integrator, filtered derivative, previous
    derivative input, the first-sample flag, and the last output and integrator step."""

    NAMES = ("integral", "derivative", "prev_input", "first", "last_output", "last_di")

    def __init__(self, state: _State) -> None:
        self._slots = {}
        for name in self.NAMES:
            self._slots[name], value = state.take(initial=1.0 if name == "first" else 0.0)
            setattr(self, name, value)

    def store(self, state: _State) -> None:
        for name in self.NAMES:
            state.set(self._slots[name], getattr(self, name))


def _pid_constants(law: Any, field: str) -> dict[str, Any]:
    dt = float(law.sample_time)
    aw_gain = 0.0
    if law.anti_windup == "back_calculation":
        aw_gain = scalar(f"{field}.tracking_time", dt / np.asarray(law.tracking_time))
    values = {
        key: scalar(f"{field}.{key}", getattr(law, key))
        for key in ("kp", "ki", "kd", "derivative_filter")
    }
    return values | {
        "dt": dt,
        "limits": law.output_limits,
        "anti_windup": law.anti_windup,
        "aw_gain": aw_gain,
    }


def _pid_feedback(g: Builder, p: dict, mem: _PIDMemory, applied: Tensor) -> None:
    """``PIDChannel.feedback``: the output actually applied after the last sample."""
    started = g.op("Equal", mem.first, g.const(0.0))
    gap = applied - mem.last_output
    if p["anti_windup"] == "clamp":
        tol = 1e-12 * (1.0 + g.op("Abs", mem.last_output))
        winding = g.op(
            "Or",
            g.op("And", g.op("Less", gap, -tol), g.op("Greater", mem.last_di, g.const(0.0))),
            g.op("And", g.op("Greater", gap, tol), g.op("Less", mem.last_di, g.const(0.0))),
        )
        winding = g.op("And", winding, started)
        mem.integral = mem.integral - g.where(winding, mem.last_di, 0.0)
        mem.last_di = g.where(winding, 0.0, mem.last_di)
    elif p["anti_windup"] == "back_calculation":
        mem.integral = g.where(started, mem.integral + p["aw_gain"] * gap, mem.integral)
    mem.last_output = g.where(started, applied, mem.last_output)


def _filter_derivative(g: Builder, mem: _PIDMemory, tau: float, gain: float, x: Tensor,
                       dt: float) -> None:  # fmt: skip
    first = g.op("Equal", mem.first, g.const(1.0))
    prev = g.where(first, x, mem.prev_input)
    mem.first = g.where(first, 0.0, mem.first)
    mem.derivative = (tau * mem.derivative + gain * (x - prev)) / (tau + dt)
    mem.prev_input = x


def _pid_advance(g: Builder, p: dict, mem: _PIDMemory, e: Tensor, integrand: Tensor,
                 dinput: Tensor) -> Tensor:  # fmt: skip
    """``PIDChannel._advance``: backward-Euler PID, filtered derivative, anti-windup."""
    dt = p["dt"]
    pterm = p["kp"] * e
    _filter_derivative(g, mem, p["derivative_filter"], p["kd"], dinput, dt)
    di = (p["ki"] * dt) * integrand
    u_unsat = pterm + mem.integral + di + mem.derivative
    u = u_unsat
    if p["limits"] is not None:
        lo, hi = p["limits"]
        u = _clip(g, u_unsat, lo, hi)
        if p["anti_windup"] == "clamp":
            winding = g.op(
                "Or",
                g.op("And", g.op("Greater", u_unsat, g.const(hi)),
                     g.op("Greater", di, g.const(0.0))),
                g.op("And", g.op("Less", u_unsat, g.const(lo)), g.op("Less", di, g.const(0.0))),
            )  # fmt: skip
            di = g.where(winding, 0.0, di)
            u = _clip(g, pterm + mem.integral + di + mem.derivative, lo, hi)
    mem.integral = mem.integral + di
    if p["anti_windup"] == "back_calculation":
        mem.integral = mem.integral + p["aw_gain"] * (u - u_unsat)
    mem.last_output = u
    mem.last_di = di
    return u


def _operator(g: Builder, op: Any, state: _State, x: Tensor, field: str) -> Tensor:
    """``y = op(x)`` for one sample: identity, an SOS filter or a short-memory GL sum."""
    from agvtrack.export._adapters import sos_state_space
    from agvtrack.fractional import GLStream, SOSFilter

    if op is None:
        return x
    axes = g.const([1], "axes", integer=True)
    if isinstance(op, SOSFilter):
        a, b, c, d = sos_state_space(op)
        m = a.shape[0]
        slot, xs = state.take(m)
        y = g.op("Reshape", g.op("MatMul", xs, g.const(c[:, None])), g.const([-1], "shape",
                 integer=True)) + d * x  # fmt: skip
        state.set(slot, g.op("MatMul", xs, g.const(a.T)) + g.op("Unsqueeze", x, axes) * g.const(b))
        return y
    if isinstance(op, GLStream) and op.memory is not None and np.ndim(op.alpha) == 0:
        size = int(op.memory)
        w_rev = op.weights(size)[::-1]  # oldest-sample weight first
        slot, buffer = state.take(size)
        newest = g.op("Unsqueeze", x, axes)
        if size > 1:
            older = g.op(
                "Slice",
                buffer,
                g.const([1], "starts", integer=True),
                g.const([size], "ends", integer=True),
                g.const([1], "axes", integer=True),
            )
            buffer = g.op("Concat", older, newest, axis=1)
        else:
            buffer = newest
        y = g.op("Reshape", g.op("MatMul", buffer, g.const(w_rev[:, None])),
                 g.const([-1], "shape", integer=True))  # fmt: skip
        state.set(slot, buffer if size > 1 else x)
        return y
    raise ConfigError(
        field,
        type(op).__name__ if not isinstance(op, GLStream) else "a full-memory GL operator",
        "an Oustaloup/refined filter or a GL operator with a short memory (gl_memory) for ONNX",
    )


def _network(g: Builder, net: Any, x: Tensor) -> Tensor:
    """An MLP with its processing on ``x`` ``(B, n_inputs)``, as :mod:`agvtrack.export.onnx`."""
    from agvtrack.export._network import describe

    desc = describe(net)
    a = x
    for s in desc.input_steps:
        if s.name == "removeconstantrows":
            a = g.op("Gather", a, g.const(s.keep, "keep", integer=True), axis=1)
        else:
            a = (a - g.const(s.xoffset)) * g.const(s.gain) + float(s.ymin)
    for layer in desc.layers:
        n = g.op("MatMul", a, g.const(layer.weight.T)) + g.const(layer.bias)
        if layer.transfer == "tansig":
            a = g.op("Tanh", n)
        elif layer.transfer == "logsig":
            a = (g.op("Tanh", n * 0.5) + 1.0) * 0.5
        elif layer.transfer == "poslin":
            a = g.op("Relu", n)
        else:
            a = n
    for s in reversed(desc.output_steps):
        if s.name == "removeconstantrows":
            select = np.zeros((s.yrows, s.xrows))
            select[np.arange(s.yrows), s.keep] = 1.0
            constants = np.zeros(s.xrows)
            constants[s.remove] = s.value
            a = g.op("MatMul", a, g.const(select)) + g.const(constants)
        else:
            a = (a - float(s.ymin)) / g.const(s.gain) + g.const(s.xoffset)
    return a


@dataclass
class _Loop:
    """One loop of a two-loop law, as read from the state: its kind (``"pid"``, ``"features"``
    or ``"delays"``), its law memory, its operators' outputs for this sample, its network."""

    kind: str
    memory: _PIDMemory | None = None
    constants: dict[str, Any] | None = None
    g_i: Tensor | None = None
    g_d: Tensor | None = None
    tau: float = 0.0
    net: Any = None
    delays_slot: int = -1
    delays: Tensor | None = None

    def output(self, g: Builder, state: _State, e: Tensor, dt: float) -> Tensor:
        """The loop's output for the error ``e`` (advancing its memory)."""
        if self.kind == "pid":
            return _pid_advance(g, self.constants, self.memory, e, self.g_i, self.g_d)
        if self.kind == "features":  # FeatureExtractor.step: [e, I^λ e, D^μ e]
            mem = self.memory
            _filter_derivative(g, mem, self.tau, 1.0, self.g_d, dt)
            mem.integral = mem.integral + dt * self.g_i
            features = g.stack(e, mem.integral, mem.derivative)
        else:  # tapped delays [e(k), e(k-1), e(k-2)]
            d1, d2 = g.column(self.delays, 0), g.column(self.delays, 1)
            features = g.stack(e, d1, d2)
            state.set(self.delays_slot, g.stack(e, d1))
        return g.column(_network(g, self.net, features), 0)


def _loop(g: Builder, channel: Any, loop: str, dt: float, state: _State, e: Tensor) -> _Loop:
    """Read one loop's state and run its operators on the error ``e``."""
    from agvtrack.control.base import CHANNEL_MLP, CHANNEL_PID, compiled_law_of
    from agvtrack.export._adapters import channel_law

    field = f"controller.{loop}"
    kind = compiled_law_of(channel)
    if kind == CHANNEL_PID:
        law = channel_law(channel, field, dt)
        memory = _PIDMemory(state)
        g_i = _operator(g, law.integral_operator, state, e, f"{field}.integral_operator")
        g_d = _operator(g, law.derivative_operator, state, e, f"{field}.derivative_operator")
        return _Loop("pid", memory, _pid_constants(law, field), g_i, g_d)
    if kind == CHANNEL_MLP:
        if channel.params is not None:
            raise ConfigError(f"{field}.params", "per-member weights", "the network's own weights")
        features_law = channel_law(channel.features, f"{field}.features", dt)
        if features_law is None:
            slot, delays = state.take(2)  # e(k-1), e(k-2)
            return _Loop("delays", net=channel.net, delays_slot=slot, delays=delays)
        tau = scalar(f"{field}.features.derivative_filter", features_law.derivative_filter)
        memory = _PIDMemory(state)
        g_i = _operator(g, features_law.integral_operator, state, e, f"{field}.features")
        g_d = _operator(g, features_law.derivative_operator, state, e, f"{field}.features")
        return _Loop("features", memory, g_i=g_i, g_d=g_d, tau=tau, net=channel.net)
    raise ConfigError(field, type(channel).__name__, "a PIDChannel, FOPIDChannel or NeuralChannel")


def two_loop_graph(g: Builder, controller: Any, m: list[Tensor], r: list[Tensor],
                   state_in: Tensor, applied: Tensor) -> tuple[Tensor, Tensor, list]:  # fmt: skip
    """``(voltages, state_out, the state after reset)`` of a :class:`TwoLoopController`.

    ``applied`` are the voltages actually applied after the previous sample; their anti-windup
    feedback (``TwoLoopController.applied``) runs first, which is where the Python controller
    runs it too (after its last step, before this one).
    """
    from agvtrack.control.base import TwoLoopController

    if not isinstance(controller, TwoLoopController):
        raise ConfigError("controller", type(controller).__name__, "a TwoLoopController")
    dt = float(controller.sample_time)
    state = _State(g, state_in)
    errors = {"heading": g.wrap(r[2] - m[2]), "speed": r[3] - m[3]}
    loops = {
        name: _loop(g, getattr(controller, name), name, dt, state, e) for name, e in errors.items()
    }

    def feed_back(volts: Tensor) -> None:
        """``TwoLoopController.applied``: unmix, then each PID law's feedback."""
        v0, v1 = g.column(volts, 0), g.column(volts, 1)
        if controller.topology == "paper":
            per_loop = {"heading": v0, "speed": v1}
        else:
            per_loop = {"heading": 0.5 * (v0 - v1), "speed": 0.5 * (v0 + v1)}
        for name, loop in loops.items():
            if loop.kind == "pid":
                _pid_feedback(g, loop.constants, loop.memory, per_loop[name])

    feed_back(applied)
    u = {name: loop.output(g, state, errors[name], dt) for name, loop in loops.items()}
    if controller.topology == "paper":
        voltages = g.stack(u["heading"], u["speed"])
    else:
        voltages = g.stack(u["speed"] + u["heading"], u["speed"] - u["heading"])
    if controller.voltage_limit is not None:
        voltages = _clip(g, voltages, -controller.voltage_limit, controller.voltage_limit)
        feed_back(voltages)
    for loop in loops.values():
        if loop.memory is not None:
            loop.memory.store(state)
    return voltages, state.out(), state.initial


def _lookahead_point(g: Builder, px: Tensor, py: Tensor, m: list[Tensor], lookahead: float,
                     n: int, axes: Tensor, zero: Tensor) -> tuple[Tensor, Tensor]:  # fmt: skip
    """``(tx, ty)`` ``(B,)``: :func:`agvtrack.control.pure_pursuit.lookahead_point` on the
    window ``px, py`` ``(B, n)`` from the measured position (``axes``: [1], ``zero``: 0, the
    caller's constants)."""
    x0, y0 = g.op("Unsqueeze", m[0], axes), g.op("Unsqueeze", m[1], axes)
    dx, dy = px - x0, py - y0
    dist = g.op("Sqrt", dx * dx + dy * dy)
    nearest = g.op("ArgMin", dist, axis=1, keepdims=1)  # (B, 1), first minimum
    positions = g.const(np.arange(n)[None, :], "positions", integer=True)
    ahead = g.op("Greater", positions, nearest)
    previous = g.op("Concat", _columns(g, dist, 0, 1), _columns(g, dist, 0, n - 1), axis=1)
    big_l = g.const(lookahead)
    cross = g.op("And", ahead, g.op("And", g.op("GreaterOrEqual", dist, big_l),
                                     g.op("Less", previous, big_l)))  # fmt: skip
    cross_int = g.op("Cast", cross, to=g.onnx.TensorProto.INT32)
    has_cross = g.op("Greater", g.op("ReduceMax", cross_int, axes=[1], keepdims=1),
                     g.int32(0))  # fmt: skip
    j = g.where(has_cross, g.op("ArgMax", cross_int, axis=1, keepdims=1),
                g.const([[1]], integer=True))  # fmt: skip
    j_prev = j - g.const([[1]], integer=True)

    def at(data: Tensor, index: Tensor) -> Tensor:
        return g.op("GatherElements", data, index, axis=1)

    ax, ay = at(px, j) - at(px, j_prev), at(py, j) - at(py, j_prev)
    bx, by = at(dx, j_prev), at(dy, j_prev)
    aa = ax * ax + ay * ay
    ab = ax * bx + ay * by
    bb_l = bx * bx + by * by - lookahead**2
    disc = g.op("Max", ab * ab - aa * bb_l, zero)
    sv = (-ab + g.op("Sqrt", disc)) / g.where(g.op("Greater", aa, zero), aa, 1.0)
    sv = _clip(g, sv, 0.0, 1.0)
    cx, cy = at(px, j_prev) + sv * ax, at(py, j_prev) + sv * ay
    seg_x = _columns(g, px, 1, n) - _columns(g, px, 0, n - 1)
    seg_y = _columns(g, py, 1, n) - _columns(g, py, 0, n - 1)
    seg = g.op("Sqrt", seg_x * seg_x + seg_y * seg_y)
    arc = g.op("Concat", _columns(g, zero * dist, 0, 1),
               g.op("CumSum", seg, g.const(1, integer=True)), axis=1)  # fmt: skip
    beyond = g.op("And", ahead, g.op("GreaterOrEqual", arc - at(arc, nearest), big_l))
    beyond_int = g.op("Cast", beyond, to=g.onnx.TensorProto.INT32)
    any_beyond = g.op("Greater", g.op("ReduceMax", beyond_int, axes=[1], keepdims=1), g.int32(0))
    kk = g.where(any_beyond, g.op("ArgMax", beyond_int, axis=1, keepdims=1),
                 g.const([[n - 1]], integer=True))  # fmt: skip
    tx = g.where(has_cross, cx, at(px, kk))
    ty = g.where(has_cross, cy, at(py, kk))
    tx, ty = _flat(g, tx), _flat(g, ty)
    return tx, ty


# ----------------------------------------------------------------------------- pure pursuit
def _pure_pursuit(g: Builder, controller: Any, m: list[Tensor], r: list[Tensor],
                  state_in: Tensor, applied: Tensor | None
                  ) -> tuple[Tensor, Tensor, list]:  # fmt: skip
    """``(voltages, state_out, the state after reset)`` of pure pursuit (see
    :mod:`agvtrack.control.pure_pursuit`); state ``[integral, increment, E_R, E_L command,
    samples since reset]``. For a twist-output one (``applied`` None: no anti-windup)
    ``(twist, state_out, initial)``, the pursuit command ``[v_r + k_along e1, κ v_c]`` and the
    state ``[samples since reset]``."""
    twist = applied is None
    law = controller_law(controller)
    h = float(law.sample_time)
    lookahead, k_along = (
        scalar(f"controller.{key}", getattr(law, key)) for key in ("lookahead", "k_along")
    )
    tau = np.asarray(law.window_offsets, float)
    n = tau.size
    state = _State(g, state_in)
    if not twist:
        k = model_constants(law.model, "controller")
        kp, ki, k_yaw = (
            scalar(f"controller.{key}", getattr(law, key))
            for key in ("kp_speed", "ki_speed", "k_yaw_rate")
        )
        s_integral, integral = state.take()
        s_increment, increment = state.take()
        s_command, command = state.take(2)
    s_steps, steps = state.take()
    int64 = g.onnx.TensorProto.INT64
    axes = g.const([1], "axes", integer=True)
    zero = g.const(0.0)

    # anti-windup for the voltages applied after the previous sample (PurePursuit.applied)
    def undo(volts: Tensor, integral: Tensor, increment: Tensor) -> tuple[Tensor, Tensor]:
        lower = g.op("Less", volts, command)
        higher = g.op("Greater", volts, command)
        high = g.op("Greater", g.op("ReduceMax", g.op("Cast", lower, to=int64), axes=[1],
                                    keepdims=0), g.const(0, integer=True))  # fmt: skip
        low = g.op("Greater", g.op("ReduceMax", g.op("Cast", higher, to=int64), axes=[1],
                                   keepdims=0), g.const(0, integer=True))  # fmt: skip
        undone = g.op(
            "Or",
            g.op("And", high, g.op("Greater", increment, zero)),
            g.op("And", low, g.op("Less", increment, zero)),
        )
        return g.where(undone, integral - increment, integral), g.where(undone, 0.0, increment)

    if not twist:
        integral, increment = undo(applied, integral, increment)
    # the path window
    if law.reference is None:
        taus = g.const(tau[None, :])
        x, y, th, v, w = (g.op("Unsqueeze", r[i], axes) for i in range(5))
        u = w * taus
        half = 0.5 * u
        nonzero = g.op("Not", g.op("Equal", u, zero))
        sinc = g.where(nonzero, g.op("Sin", u) / g.where(nonzero, u, 1.0), 1.0)
        sinc_half = g.where(nonzero, g.op("Sin", half) / g.where(nonzero, half, 1.0), 1.0)
        cosc = half * (sinc_half * sinc_half)
        dist = v * taus
        c, sn = g.op("Cos", th), g.op("Sin", th)
        px = x + dist * (c * sinc - sn * cosc)
        py = y + dist * (sn * sinc + c * cosc)
    else:
        steps_of = tau / h
        stride = (tau[1] - tau[0]) / h
        if not (
            np.allclose(steps_of, np.round(steps_of), atol=1e-9)
            and abs(stride - round(stride)) < 1e-9
        ):
            raise ConfigError(
                "controller.window",
                list(controller.window),
                "a window whose points fall on the controller's samples (for the path table)",
            )
        first, stride = int(round(steps_of[0])), int(round(stride))
        last = int(round(steps_of[-1]))
        n_table = int(round(float(law.reference.duration) / h)) + last - first + 1
        times = (first + np.arange(n_table)) * h
        sample = law.reference.sample(times)
        table_x = g.const(np.broadcast_to(sample.x, times.shape))
        table_y = g.const(np.broadcast_to(sample.y, times.shape))
        offsets = g.const((np.arange(n) * stride)[None, :], "offsets", integer=True)
        index = g.op("Cast", g.op("Unsqueeze", steps, axes), to=int64) + offsets
        # past the table's end the window holds its last sample (the C code returns -1)
        index = g.op("Min", index, g.const(n_table - 1, integer=True))
        px, py = g.op("Gather", table_x, index, axis=0), g.op("Gather", table_y, index, axis=0)
    tx, ty = _lookahead_point(g, px, py, m, lookahead, n, axes, zero)
    # steering and the velocity loops
    dx0, dy0 = tx - m[0], ty - m[1]
    c, sn = g.op("Cos", m[2]), g.op("Sin", m[2])
    lateral = -sn * dx0 + c * dy0
    d2 = dx0 * dx0 + dy0 * dy0
    positive = g.op("Greater", d2, zero)
    kappa = g.where(positive, 2.0 * lateral / g.where(positive, d2, 1.0), 0.0)
    e1, _, _ = _frame_errors(g, m, r)
    v_c = r[3] + k_along * e1
    w_c = kappa * v_c
    if twist:
        state.set(s_steps, steps + 1.0)
        return g.stack(v_c, w_c), state.out(), state.initial
    e_v = v_c - m[3]
    increment = (ki * h) * e_v
    integral = integral + increment
    a_v = r[5] + kp * e_v + integral
    a_w = r[6] + k_yaw * (w_c - m[4])
    e_r, e_l = _torque_voltages(g, k, m[3], m[4], a_v, a_w)
    raw = g.stack(e_r, e_l)
    command = raw
    voltages = raw
    if law.voltage_limit is not None:
        voltages = _clip(g, raw, -law.voltage_limit, law.voltage_limit)
        integral, increment = undo(voltages, integral, increment)
    state.set(s_integral, integral)
    state.set(s_increment, increment)
    state.set(s_command, command)
    state.set(s_steps, steps + 1.0)
    return voltages, state.out(), state.initial


# ----------------------------------------------------------------------------- preview tracker
def _any_column(g: Builder, mask: Tensor) -> Tensor:
    """``(B,)`` booleans: whether any entry of a row of the ``(B, n)`` boolean ``mask`` holds."""
    as_int = g.op("Cast", mask, to=g.onnx.TensorProto.INT64)
    return g.op(
        "Greater", g.op("ReduceMax", as_int, axes=[1], keepdims=0), g.const(0, integer=True)
    )


def _nn_preview(g: Builder, controller: Any, m: list[Tensor], r: list[Tensor], preview: Tensor,
                state_in: Tensor, applied: Tensor | None
                ) -> tuple[Tensor, Tensor, list]:  # fmt: skip
    """``(voltages, state_out, the state after reset)`` of the preview tracker
    (:mod:`agvtrack.control.preview_tracker`) on ``preview`` ``(B, P, 4)`` (x, y, v, ω of the
    reference at each preview time); state ``[z_along, z_cross, held_along, held_cross, E_R,
    E_L]``: the integrals, whether each holds on the next sample (1) or moves (0), and the
    last output. ``applied`` None: no actuator feedback (inside a ``SteadyStateTwist``)."""
    law = controller_law(controller)
    weights = np.asarray(law.weights, float)
    gains = np.asarray(law.integral_gains, float)
    if weights.shape[0] != 1 or gains.shape[0] != 1:
        raise ConfigError("controller.theta", "per-member parameters", "one parameter vector")
    k = model_constants(law.model, "controller")
    (w1, w2), (b1, b2) = controller.net.unpack(weights[0])
    scales = np.asarray(law.feature_scales, float)
    bound = float(law.integral_limit)
    n_points = np.asarray(law.preview_times).size
    state = _State(g, state_in)
    s_integral, integral = state.take(2)
    s_held, last_held = state.take(2)
    s_output, output = state.take(2)
    axes = g.const([1], "axes", integer=True)
    held = g.op("Greater", last_held, g.const(0.0))
    if applied is not None:
        # the actuator's notification (PreviewTrackerController.applied) holds both channels
        clipped = _any_column(g, g.op("Not", g.op("Equal", applied, output)))
        held = g.op("Or", held, g.op("Unsqueeze", clipped, axes))
    e1, e2, e3 = _frame_errors(g, m, r)
    d = g.where(g.op("Less", r[3], g.const(0.0)), -1.0, 1.0)
    current = g.stack(d * e1, d * e2, g.op("Sin", e3), 1.0 - g.op("Cos", e3), d, d * r[3], r[4],
                      d * (m[3] - r[3]), m[4] - r[4])  # fmt: skip

    def field(i: int) -> Tensor:  # (B, P): one of x, y, v, ω of every point ahead
        return g.op("Gather", preview, g.const(i, "index", integer=True), axis=2)

    px, py, pv, pw = (field(i) for i in range(4))
    dx, dy = px - g.op("Unsqueeze", m[0], axes), py - g.op("Unsqueeze", m[1], axes)
    cd = g.op("Unsqueeze", d * g.op("Cos", m[2]), axes)
    sd = g.op("Unsqueeze", d * g.op("Sin", m[2]), axes)
    d_column = g.op("Unsqueeze", d, axes)
    last = g.const([2], "axes", integer=True)
    ahead = g.op(
        "Concat",
        *(g.op("Unsqueeze", t, last)
          for t in (cd * dx + sd * dy, -sd * dx + cd * dy, d_column * pv, pw)),
        axis=2,
    )  # fmt: skip
    ahead = g.op("Reshape", ahead, g.const([-1, 4 * n_points], "shape", integer=True))
    features = g.op("Concat", current, ahead, axis=1) / g.const(scales)
    # integral action: conditional integration, each integral held where its term is ±bound
    errors = _columns(g, features, 0, 2) * g.const(scales[:2])
    moving = g.op("Not", held)
    integral = g.where(moving, integral + float(law.sample_time) * errors, integral)
    terms = g.const(gains) * integral
    at_bound = g.op("Greater", g.op("Abs", terms), g.const(bound))
    safe_gains = np.where(gains == 0.0, 1.0, gains)
    integral = g.where(at_bound, (g.op("Sign", terms) * bound) / g.const(safe_gains), integral)
    integral_terms = _clip(g, terms, -bound, bound)
    hidden = g.op("Tanh", g.op("MatMul", features, g.const(w1.T)) + g.const(b1))
    net = float(law.output_scale) * (g.op("MatMul", hidden, g.const(w2.T)) + g.const(b2))
    correction = net + integral_terms
    c0, c1 = g.column(correction, 0) * d, g.column(correction, 1)
    ff_r, ff_l = _torque_voltages(g, k, r[3], r[4], r[5], r[6])
    voltages = g.stack(ff_r + (c0 + c1), ff_l + (c0 - c1))
    if law.voltage_limit is not None:
        voltages, held = _preview_limit(g, law, voltages, ff_r, ff_l)
    else:
        held = g.where(held, 0.0, 0.0)  # only the next ``applied`` holds the integrators
    state.set(s_integral, integral)
    state.set(s_held, held)
    state.set(s_output, voltages)
    return voltages, state.out(), state.initial


def _preview_limit(g: Builder, law: Any, voltages: Tensor, ff_r: Tensor,
                   ff_l: Tensor) -> tuple[Tensor, Tensor]:  # fmt: skip
    """PreviewTrackerController.limit_voltages: the voltages ``(B, 2)`` within the limit and
    whether the along- and cross-track integrators hold on the next sample ``(B, 2)`` (1 or
    0), for the demand ``voltages`` and the feed-forward ``ff_r, ff_l`` ``(B,)`` [V]."""
    proto = g.onnx.TensorProto
    as_float = proto.DOUBLE if g.dtype == np.float64 else proto.FLOAT

    def flag(mask: Tensor) -> Tensor:
        return g.op("Cast", mask, to=as_float)

    limit = float(law.voltage_limit)
    magnitude = g.op("Abs", voltages)
    at_limit = flag(_any_column(g, g.op("GreaterOrEqual", magnitude, g.const(limit))))
    clipped = _clip(g, voltages, -limit, limit)
    if law.saturation == "clip":
        return clipped, g.stack(at_limit, at_limit)
    if law.saturation != "steer":
        raise ConfigError("controller.saturation", law.saturation, "one of ('steer', 'clip')")
    # near the limit a demand beyond it keeps its steering u_d and gives up common mode u_s
    ff_max = g.op("Max", g.op("Abs", ff_r), g.op("Abs", ff_l))
    near_limit = g.op("Less", limit - ff_max, g.const(float(law.steering_margin)))
    beyond = _any_column(g, g.op("Greater", magnitude, g.const(limit)))
    keep_steering = g.op("And", near_limit, beyond)
    e_r, e_l = g.column(voltages, 0), g.column(voltages, 1)
    common = 0.5 * (e_r + e_l)
    differential = 0.5 * (e_r - e_l)
    kept = _clip(g, differential, -limit, limit)
    room = limit - g.op("Abs", kept)
    steered = g.op("Min", g.op("Max", common, -room), room)
    hold_along = g.where(
        keep_steering, flag(g.op("GreaterOrEqual", g.op("Abs", common), room)), at_limit
    )
    hold_cross = g.where(
        keep_steering,
        flag(g.op("GreaterOrEqual", g.op("Abs", differential), g.const(limit))),
        at_limit,
    )
    keep_rows = g.op("Unsqueeze", keep_steering, g.const([1], "axes", integer=True))
    voltages = g.where(keep_rows, g.stack(steered + kept, steered - kept), clipped)
    return voltages, g.stack(hold_along, hold_cross)


def _columns(g: Builder, matrix: Tensor, start: int, stop: int) -> Tensor:
    return g.op(
        "Slice",
        matrix,
        g.const([start], "starts", integer=True),
        g.const([stop], "ends", integer=True),
        g.const([1], "axes", integer=True),
    )


def _flat(g: Builder, column: Tensor) -> Tensor:
    return g.op("Reshape", column, g.const([-1], "shape", integer=True))


def _steady_twist(g: Builder, steady_map: Any, voltages: Tensor) -> Tensor:
    """``[v, ω]`` ``(B, 2)`` whose steady-state voltages are ``voltages`` (SteadyTwistMap.twist).

    onnxruntime has no float64 ``Sinh``/``Asinh``/``Acosh``: with ``a = |x|``,
    ``2 sinh(asinh(a)/3) = u − 1/u`` for ``u = ∛(a + √(a² + 1))`` and
    ``2 cosh(acosh(a)/3) = u + 1/u`` for ``u = ∛(a + √(a² − 1))``, equal to round-off in the
    size of ``s`` (the hyperbolic forms are exact in ``ω``'s relative precision). The middle
    root of three (``q < 0``, ``|x| <= 1``: ``asin`` has no float64 kernel either) is NaN.
    """
    e_r, e_l = g.column(voltages, 0), g.column(voltages, 1)
    total, difference = e_r + e_l, e_r - e_l
    if steady_map.cubic == 0.0:
        omega = difference / float(steady_map.beta)
    else:
        cubic = float(steady_map.cubic)
        stiffness = float(steady_map.beta) + float(steady_map.mu_over_alpha) * total
        root = g.op("Sqrt", g.op("Abs", stiffness) / (3.0 * cubic))
        ratio = difference / ((2.0 * cubic) * (root * root * root))
        size, sign = g.op("Abs", ratio), g.op("Sign", ratio)
        third = g.const(1.0 / 3.0)
        grow = g.op("Pow", size + g.op("Sqrt", size * size + 1.0), third)
        monotone = sign * (root * (grow - 1.0 / grow))
        lone = g.op("Pow", size + g.op("Sqrt", size * size - 1.0), third)
        single = sign * (root * (lone + 1.0 / lone))
        flat_ratio = difference / cubic
        flat = g.op("Sign", flat_ratio) * g.op("Pow", g.op("Abs", flat_ratio), third)
        negative = g.where(
            g.op("Greater", size, g.const(1.0)), single, g.const(float("nan")) * size
        )
        omega = g.where(
            g.op("Greater", stiffness, g.const(0.0)),
            monotone,
            g.where(g.op("Less", stiffness, g.const(0.0)), negative, flat),
        )
    speed = (total + float(steady_map.kappa) * (omega * omega)) / float(steady_map.alpha)
    return g.stack(speed, omega)


def law_graph(
    onnx: Any, controller: Any, kind: str, dtype: type, graph_name: str
) -> tuple[Any, list[float]]:
    """The graph of a controller's law in the float type ``dtype`` and its state after reset
    (empty for a stateless law). A ``SteadyStateTwist``'s is its law's graph without
    ``applied``, then the steady twist of the voltages, as output ``twist``."""
    steady = steady_twist_parts(controller)
    steady_map = None
    if steady is not None:
        controller, steady_map = steady
        if kind not in STEADY_TWIST_LAWS:
            raise ConfigError(
                "controller.law", kind, f"a law of {list(STEADY_TWIST_LAWS)} (SteadyStateTwist)"
            )
    g = Builder(onnx, dtype)
    measurement, reference = Tensor(g, "measurement"), Tensor(g, "reference")
    m = [g.column(measurement, i) for i in range(5)]
    r = [g.column(reference, i) for i in range(7)]
    elem = onnx.TensorProto.DOUBLE if g.dtype == np.float64 else onnx.TensorProto.FLOAT
    inputs = [
        onnx.helper.make_tensor_value_info("measurement", elem, ["B", 5]),
        onnx.helper.make_tensor_value_info("reference", elem, ["B", 7]),
    ]
    output = "twist" if is_twist(controller) or steady_map is not None else "voltages"
    outputs = [onnx.helper.make_tensor_value_info(output, elem, ["B", 2])]
    initial: list[float] = []
    if is_twist(controller):
        if kind not in TWIST_LAWS:
            raise ConfigError("controller.output", "twist", f"a law of {list(TWIST_LAWS)}")
        if kind == "pure_pursuit":
            voltages, state_out, initial = _pure_pursuit(
                g, controller, m, r, Tensor(g, "state"), None
            )
            g.nodes.append(onnx.helper.make_node("Identity", [state_out.name], ["state_out"]))
            inputs.append(onnx.helper.make_tensor_value_info("state", elem, ["B", len(initial)]))
            outputs.append(
                onnx.helper.make_tensor_value_info("state_out", elem, ["B", len(initial)])
            )
        elif kind == "lqr":
            voltages = g.stack(*_lqr(g, controller, m, r, None))
        else:
            voltages = g.stack(*_kanayama_twist(g, controller, m, r))
    elif kind == "nn_preview":
        n_points = np.asarray(controller_law(controller).preview_times).size
        applied = None if steady_map is not None else Tensor(g, "applied")
        voltages, state_out, initial = _nn_preview(
            g, controller, m, r, Tensor(g, "preview"), Tensor(g, "state"), applied
        )
        g.nodes.append(onnx.helper.make_node("Identity", [state_out.name], ["state_out"]))
        n = len(initial)
        inputs += [
            onnx.helper.make_tensor_value_info("preview", elem, ["B", n_points, 4]),
            onnx.helper.make_tensor_value_info("state", elem, ["B", n]),
        ]
        if applied is not None:
            inputs.append(onnx.helper.make_tensor_value_info("applied", elem, ["B", 2]))
        outputs.append(onnx.helper.make_tensor_value_info("state_out", elem, ["B", n]))
    elif kind in ("two_loop", "pure_pursuit"):
        build_stateful = two_loop_graph if kind == "two_loop" else _pure_pursuit
        voltages, state_out, initial = build_stateful(
            g, controller, m, r, Tensor(g, "state"), Tensor(g, "applied")
        )
        g.nodes.append(onnx.helper.make_node("Identity", [state_out.name], ["state_out"]))
        n = len(initial)
        inputs += [
            onnx.helper.make_tensor_value_info("state", elem, ["B", n]),
            onnx.helper.make_tensor_value_info("applied", elem, ["B", 2]),
        ]
        outputs.append(onnx.helper.make_tensor_value_info("state_out", elem, ["B", n]))
    else:
        law = controller_law(controller)
        constants = model_constants(law.model, "controller")
        build = {"kanayama": _kanayama, "lqr": _lqr, "nn_tracker": _nn_tracker}[kind]
        e_r, e_l = build(g, controller, m, r, constants)
        voltages = g.stack(e_r, e_l)
        if law.voltage_limit is not None:
            voltages = _clip(g, voltages, -law.voltage_limit, law.voltage_limit)
    if steady_map is not None:
        voltages = _steady_twist(g, steady_map, voltages)
    g.nodes.append(onnx.helper.make_node("Identity", [voltages.name], [output]))
    graph = onnx.helper.make_graph(g.nodes, graph_name, inputs, outputs, initializer=g.initializers)
    return graph, initial
