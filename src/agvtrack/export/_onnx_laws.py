"""ONNX graphs of the position-aware laws (Kanayama, LQR, the neural tracker), batch-first.

The graph takes ``measurement`` ``(B, 5)`` = ``[x, y, θ, v, ω]`` and ``reference`` ``(B, 7)``
= ``[x_r, y_r, θ_r, v_r, ω_r, v̇_r, ω̇_r]`` and returns ``voltages`` ``(B, 2)`` = ``[E_R, E_L]``
[V], in float64 or float32. The laws are written once below over :class:`Tensor`, a thin
symbolic array whose arithmetic adds ONNX nodes, in the order of operations of the Python
laws. ONNX has no ``atan2`` (and onnxruntime no float64 ``Atan``): the heading error is
wrapped by whole turns instead, which agrees with ``atan2(sin d, cos d)`` to round-off.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.export._adapters import controller_law, scalar
from agvtrack.export._tracker_c import model_constants

__all__ = ["ONNX_LAWS", "law_graph"]

#: ``compiled_law`` of the controllers written as ONNX graphs.
ONNX_LAWS = ("kanayama", "lqr", "nn_tracker")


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
    v_c = vr * c3 + kx * e1
    w_c = wr + vr * (ky * e2 + kt * s3)
    de1 = w * e2 - v + vr * c3
    de2 = -w * e1 + vr * s3
    de3 = wr - w
    dv_c = dvr * c3 - vr * s3 * de3 + kx * de1
    dw_c = dwr + dvr * (ky * e2 + kt * s3) + vr * (ky * de2 + kt * c3 * de3)
    return _torque_voltages(g, k, v, w, dv_c + k4 * (v_c - v), dw_c + k4 * (w_c - w))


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


def _lqr(g: Builder, controller: Any, m: list[Tensor], r: list[Tensor], k: dict):
    law = controller_law(controller)
    if law.n_errors != 5:
        raise ConfigError(
            "controller.vehicle_params",
            "armature inductance (7 error states)",
            "a model without inductance (5 error states) for the ONNX export",
        )
    if np.unique(law.member_index).size != 1:
        raise ConfigError("controller", "per-member weights", "one design for the batch")
    table = np.asarray(law.gain_table, float)[int(law.member_index[0])]  # (n_v, n_w, 2, 5)
    n_v, n_w = table.shape[:2]
    speeds, yaw_rates = np.asarray(law.speeds, float), np.asarray(law.yaw_rates, float)
    e1, e2, e3 = _frame_errors(g, m, r)
    z = g.stack(e1, e2, e3, r[3] - m[3], r[4] - m[4])  # (B, 5)
    ff_r, ff_l = _torque_voltages(g, k, r[3], r[4], r[5], r[6])
    sv = _clip(g, r[3], speeds[0], speeds[-1])
    sw = _clip(g, r[4], yaw_rates[0], yaw_rates[-1])
    fv = (sv - speeds[0]) / (speeds[1] - speeds[0])
    fw = (sw - yaw_rates[0]) / (yaw_rates[1] - yaw_rates[0])
    iv = g.op("Min", g.op("Floor", fv), g.const(n_v - 2))
    iw = g.op("Min", g.op("Floor", fw), g.const(n_w - 2))
    tv, tw = fv - iv, fw - iw
    flat = g.const(table.reshape(n_v * n_w, 10))
    int64 = g.onnx.TensorProto.INT64

    def corner(di: int, dj: int) -> Tensor:
        index = g.op("Cast", (iv + di) * n_w + (iw + dj), to=int64)
        return g.op("Gather", flat, index, axis=0)  # (B, 10): gains of E_R then E_L

    axes = g.const([1], "axes", integer=True)
    tv2, tw2 = g.op("Unsqueeze", tv, axes), g.op("Unsqueeze", tw, axes)
    gains = (
        (1.0 - tv2) * (1.0 - tw2) * corner(0, 0)
        + tv2 * (1.0 - tw2) * corner(1, 0)
        + (1.0 - tv2) * tw2 * corner(0, 1)
        + tv2 * tw2 * corner(1, 1)
    )
    gains = g.op("Reshape", gains, g.const([-1, 2, 5], "shape", integer=True))
    feedback = g.op("MatMul", gains, g.op("Unsqueeze", z, g.const([2], "axes", integer=True)))
    feedback = g.op("Reshape", feedback, g.const([-1, 2], "shape", integer=True))
    return ff_r - g.column(feedback, 0), ff_l - g.column(feedback, 1)


def law_graph(onnx: Any, controller: Any, kind: str, dtype: type, graph_name: str) -> Any:
    """The checked ``onnx.ModelProto`` of a position-aware law in the float type ``dtype``."""
    g = Builder(onnx, dtype)
    measurement, reference = Tensor(g, "measurement"), Tensor(g, "reference")
    m = [g.column(measurement, i) for i in range(5)]
    r = [g.column(reference, i) for i in range(7)]
    law = controller_law(controller)
    constants = model_constants(law.model, "controller")
    build = {"kanayama": _kanayama, "lqr": _lqr, "nn_tracker": _nn_tracker}[kind]
    e_r, e_l = build(g, controller, m, r, constants)
    voltages = g.stack(e_r, e_l)
    if law.voltage_limit is not None:
        voltages = _clip(g, voltages, -law.voltage_limit, law.voltage_limit)
    g.nodes.append(onnx.helper.make_node("Identity", [voltages.name], ["voltages"]))
    elem = onnx.TensorProto.DOUBLE if g.dtype == np.float64 else onnx.TensorProto.FLOAT
    graph = onnx.helper.make_graph(
        g.nodes,
        graph_name,
        [
            onnx.helper.make_tensor_value_info("measurement", elem, ["B", 5]),
            onnx.helper.make_tensor_value_info("reference", elem, ["B", 7]),
        ],
        [onnx.helper.make_tensor_value_info("voltages", elem, ["B", 2])],
        initializer=g.initializers,
    )
    return graph
