"""ONNX export of an :class:`agvtrack.nn.MLP`, processing included, and of the controllers'
laws (:func:`controller_model`), in float64 or float32.

The graph takes ``x`` of shape ``(N, n_inputs)`` in original units and returns ``y`` of shape
``(N, n_outputs)`` in original units, the same as ``net(x)``:

* ``removeconstantrows``: ``Gather`` of the kept columns; on the output side the removed
  constants come back through ``y @ S + c`` (``S`` a 0/1 selection matrix, ``c`` the constants),
  which is exact in floating point;
* ``mapminmax``: ``Sub``, ``Mul``, ``Add`` (reverse ``Sub``, ``Div``, ``Add``) in the order
  :class:`agvtrack.nn.MapMinMax` computes them;
* layers: ``MatMul`` by ``Wᵀ`` then ``Add`` of the bias; ``tansig`` → ``Tanh``, ``logsig`` →
  ``0.5·(1 + tanh(0.5 n))`` (as agvtrack evaluates it), ``poslin`` → ``Relu``, ``purelin`` → none.

Needs the optional ``onnx`` package (``pip install agvtrack[export]``); running the model needs
``onnxruntime``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.export._files import check_destination, write_export
from agvtrack.export._network import NetworkDescription, describe
from agvtrack.nn import MLP

__all__ = ["OPSET", "PRECISIONS", "controller_model", "onnx_model", "to_onnx"]

#: ONNX operator set the graph is written for (every operator used exists unchanged since).
OPSET = 17
#: Element types of the graphs.
PRECISIONS = ("float64", "float32")


def _onnx():
    try:
        import onnx
    except ImportError:
        raise ConfigError(
            "export.format", "onnx", "the onnx package installed (pip install agvtrack[export])"
        ) from None
    return onnx


class _Graph:
    """Accumulates nodes and constant initialisers with unique names."""

    def __init__(self, onnx, dtype: type = np.float64) -> None:
        self.onnx = onnx
        self.dtype = np.dtype(dtype)
        self.nodes: list = []
        self.initializers: list = []
        self._count = 0

    def name(self, stem: str) -> str:
        self._count += 1
        return f"{stem}_{self._count}"

    def const(self, stem: str, value: np.ndarray) -> str:
        name = self.name(stem)
        arr = np.asarray(value)
        arr = arr.astype(np.int64 if arr.dtype.kind in "iu" else self.dtype)
        self.initializers.append(self.onnx.numpy_helper.from_array(arr, name))
        return name

    def op(self, op_type: str, inputs: list[str], stem: str, **attrs) -> str:
        out = self.name(stem)
        self.nodes.append(
            self.onnx.helper.make_node(op_type, inputs, [out], name=f"{out}_{op_type}", **attrs)
        )
        return out


def _build(desc: NetworkDescription, graph_name: str, dtype: type = np.float64):
    onnx = _onnx()
    g = _Graph(onnx, dtype)
    a = "x"
    for s in desc.input_steps:
        if s.name == "removeconstantrows":
            a = g.op("Gather", [a, g.const("keep", s.keep)], "in_kept", axis=1)
        else:
            a = g.op("Sub", [a, g.const("in_xoffset", s.xoffset)], "in_centred")
            a = g.op("Mul", [a, g.const("in_gain", s.gain)], "in_scaled")
            a = g.op("Add", [a, g.const("in_ymin", np.float64(s.ymin))], "in_mapped")
    for i, layer in enumerate(desc.layers, start=1):
        n = g.op("MatMul", [a, g.const(f"W{i}T", layer.weight.T)], f"layer{i}_product")
        n = g.op("Add", [n, g.const(f"b{i}", layer.bias)], f"layer{i}_net")
        if layer.transfer == "tansig":
            a = g.op("Tanh", [n], f"layer{i}_out")
        elif layer.transfer == "logsig":
            half = g.const("half", np.float64(0.5))
            t = g.op("Tanh", [g.op("Mul", [n, half], f"layer{i}_half")], f"layer{i}_tanh")
            t = g.op("Add", [t, g.const("one", np.float64(1.0))], f"layer{i}_shift")
            a = g.op("Mul", [t, half], f"layer{i}_out")
        elif layer.transfer == "poslin":
            a = g.op("Relu", [n], f"layer{i}_out")
        else:  # purelin
            a = n
    for s in reversed(desc.output_steps):
        if s.name == "removeconstantrows":
            select = np.zeros((s.yrows, s.xrows))
            select[np.arange(s.yrows), s.keep] = 1.0
            constants = np.zeros(s.xrows)
            constants[s.remove] = s.value
            a = g.op("MatMul", [a, g.const("out_select", select)], "out_spread")
            a = g.op("Add", [a, g.const("out_constants", constants)], "out_full")
        else:
            a = g.op("Sub", [a, g.const("out_ymin", np.float64(s.ymin))], "out_shifted")
            a = g.op("Div", [a, g.const("out_gain", s.gain)], "out_scaled")
            a = g.op("Add", [a, g.const("out_xoffset", s.xoffset)], "out_raw")
    g.nodes.append(onnx.helper.make_node("Identity", [a], ["y"], name="y_Identity"))
    elem = onnx.TensorProto.DOUBLE if g.dtype == np.float64 else onnx.TensorProto.FLOAT
    graph = onnx.helper.make_graph(
        g.nodes,
        graph_name,
        [onnx.helper.make_tensor_value_info("x", elem, ["N", desc.n_inputs])],
        [onnx.helper.make_tensor_value_info("y", elem, ["N", desc.n_outputs])],
        initializer=g.initializers,
    )
    return _checked_model(onnx, graph)


def _checked_model(onnx, graph, metadata: dict[str, str] | None = None):
    """A checked model of ``graph`` for :data:`OPSET`, with ``metadata`` properties."""
    model = onnx.helper.make_model(
        graph,
        producer_name="agvtrack",
        opset_imports=[onnx.helper.make_opsetid("", OPSET)],
    )
    model.ir_version = 8  # the IR of opset 17; readable by every onnxruntime since 1.13
    if metadata:
        onnx.helper.set_model_props(model, metadata)
    onnx.checker.check_model(model, full_check=True)
    return model


def onnx_model(net: MLP, graph_name: str = "agvtrack_mlp", precision: str = "float64"):
    """The network as an in-memory, checked ``onnx.ModelProto`` (float64, processing included).

    Parameters
    ----------
    net : MLP
        A configured (or explicitly built) network.
    graph_name : str
        Name of the ONNX graph.
    precision : {"float64", "float32"}
        Element type of the graph's tensors and constants.

    Returns
    -------
    onnx.ModelProto
        Input ``x`` ``(N, n_inputs)``, output ``y`` ``(N, n_outputs)``, double (or float), in
        the network's original units.
    """
    return _build(describe(net), graph_name, _dtype(precision))


def _dtype(precision: str) -> type:
    if precision not in PRECISIONS:
        raise ConfigError("precision", precision, f"one of {list(PRECISIONS)}")
    return np.float64 if precision == "float64" else np.float32


def controller_model(controller, graph_name: str | None = None, precision: str = "float64"):
    """A controller's law as a checked ONNX model: the PID, FOPID and neural two-loop
    controllers, Kanayama, LQR, pure pursuit, the neural tracker and the preview tracker.

    Inputs ``measurement`` ``(B, 5)`` = ``[x, y, θ, v, ω]`` [m, m, rad, m/s, rad/s] and
    ``reference`` ``(B, 7)`` = ``[x_r, y_r, θ_r, v_r, ω_r, v̇_r, ω̇_r]``; output ``voltages``
    ``(B, 2)`` = ``[E_R, E_L]`` [V]. A stateful law (two-loop, pure pursuit) also takes
    ``state`` ``(B, n)`` and
    ``applied`` ``(B, 2)`` (the voltages actually applied after the previous sample, for its
    anti-windup) and returns ``state_out``. The metadata properties say what
    :func:`load_onnx` needs (``kind``, ``name``, ``law``, ``sample_time``, ``precision``,
    ``n_state``, ``initial_state``: the state after reset, a JSON list). The preview tracker
    also takes ``preview`` ``(B, P, 4)`` (the reference's ``x, y, v, ω`` at each time of the
    ``preview_times`` property, a JSON list [s], after the sample) and keeps a state. A
    twist-output Kanayama, LQR or pure pursuit returns ``twist`` ``(B, 2)`` = ``[v, ω]``
    [m/s, rad/s] instead (property ``output = "twist"``); its pure pursuit takes ``state``
    (the sample count) but no ``applied`` (no anti-windup). So does a
    :class:`~agvtrack.control.twist.SteadyStateTwist` of the neural tracker or the preview
    tracker: its law's graph, then the twist those voltages hold at steady state (the preview
    tracker's without ``applied``: the law inside is not told the actuator's clip).
    """
    from agvtrack.control.base import TwoLoopController, compiled_law_of
    from agvtrack.control.neural import OnlineNeuralController
    from agvtrack.export._adapters import deployed_law, steady_twist_parts
    from agvtrack.export._onnx_laws import ONNX_LAWS, law_graph

    controller = deployed_law(controller)
    onnx = _onnx()
    dtype = _dtype(precision)
    steady = steady_twist_parts(controller)
    law = controller if steady is None else steady[0]  # a SteadyStateTwist's voltage law
    kind = compiled_law_of(law)
    if isinstance(controller, TwoLoopController) and not isinstance(
        controller, OnlineNeuralController
    ):
        kind = "two_loop"
    if kind not in ONNX_LAWS:
        raise ConfigError(
            "controller",
            type(controller).__name__,
            "an agvtrack.nn.MLP, a PID, FOPID or neural two-loop controller, or a Kanayama, "
            "LQR, pure pursuit, neural tracker or preview tracker controller for ONNX",
        )
    name = str(controller.name)
    graph, initial = law_graph(onnx, controller, kind, dtype, graph_name or f"agvtrack_{kind}")
    metadata = {
        "kind": "agvtrack_controller",
        "name": name,
        "law": kind,
        "controller": type(controller).__name__,
        "sample_time": repr(float(controller.sample_time)),
        "precision": precision,
        "n_state": str(len(initial)),
        "initial_state": json.dumps(initial),
    }
    if kind == "nn_preview":
        metadata["preview_times"] = json.dumps([float(t) for t in law.law().preview_times])
    if getattr(controller, "output", "voltage") == "twist":  # a voltage law's stays as it was
        metadata["output"] = "twist"
    return _checked_model(onnx, graph, metadata)


def to_onnx(
    net: Any,
    path: str | os.PathLike[str],
    *,
    precision: str = "float64",
    force: bool = False,
) -> Path:
    """Write a network (processing included) or a controller's law as an ONNX model.

    Parameters
    ----------
    net : MLP or Controller
        The network, or a controller (see
        :func:`controller_model`; run it in the loop with :func:`agvtrack.export.load_onnx`).
    path : path-like
        Destination ``.onnx`` file; its record ``NAME.onnx.agvtrack.json`` is written beside
        it. An existing file is replaced only if it is an earlier, unchanged export of
        agvtrack (or with ``force=True``).
    precision : {"float64", "float32"}
        Element type of the graph.
    force : bool
        Replace an existing file of another kind.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ConfigError
        Without the ``onnx`` package, for a transfer function ONNX export does not support,
        or for a destination that may not be replaced.

    Examples
    --------
    >>> import numpy as np, onnxruntime as ort, tempfile, pathlib
    >>> from agvtrack.nn import MLP
    >>> net = MLP([2, 4, 1], seed=0)
    >>> path = to_onnx(net, pathlib.Path(tempfile.mkdtemp()) / "net.onnx")
    >>> session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    >>> x = np.array([[0.1, -0.2]])
    >>> bool(np.allclose(session.run(None, {"x": x})[0], net(x), rtol=1e-12, atol=0))
    True
    """
    path = check_destination(path, "onnx", force)
    if isinstance(net, MLP):
        model = onnx_model(net, precision=precision)
    else:
        model = controller_model(net, precision=precision)
    write_export(path, model.SerializeToString(), "onnx")
    return path
