"""A plain description of an :class:`agvtrack.nn.MLP` for the exporters.

Every exporter (ONNX, C, ``.mat``) works from this description, built from the network's public
attributes only (:attr:`~agvtrack.nn.MLP.weights`, :attr:`~agvtrack.nn.MLP.biases`,
:attr:`~agvtrack.nn.MLP.transfer`, :attr:`~agvtrack.nn.MLP.input_chain`,
:attr:`~agvtrack.nn.MLP.output_chain`), so that it does not depend on how the network stores
its parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.nn import MLP, get_transfer

__all__ = ["EXPORTABLE_TRANSFER", "Layer", "NetworkDescription", "ProcessStep", "describe"]

#: Transfer functions every exporter can write (MATLAB names, after alias resolution).
EXPORTABLE_TRANSFER: tuple[str, ...] = ("tansig", "logsig", "purelin", "poslin")


@dataclass(frozen=True)
class ProcessStep:
    """One fitted processing step.

    Attributes
    ----------
    name : {"removeconstantrows", "mapminmax"}
    xrows, yrows : int
        Features before and after the step.
    keep, remove : ndarray of int
        ``removeconstantrows``: 0-based indices of the kept and removed features.
    value : ndarray
        ``removeconstantrows``: constant value of each removed feature.
    xmin, xmax, gain, xoffset : ndarray
        ``mapminmax``: ``y = (x − xoffset)·gain + ymin``, reverse ``x = (y − ymin)/gain + xoffset``.
    ymin, ymax : float
        ``mapminmax`` target range.
    """

    name: str
    xrows: int
    yrows: int
    keep: np.ndarray | None = None
    remove: np.ndarray | None = None
    value: np.ndarray | None = None
    xmin: np.ndarray | None = None
    xmax: np.ndarray | None = None
    gain: np.ndarray | None = None
    xoffset: np.ndarray | None = None
    ymin: float = -1.0
    ymax: float = 1.0


@dataclass(frozen=True)
class Layer:
    """``a = f(W a_prev + b)`` with ``W`` of shape ``(out, in)``."""

    weight: np.ndarray
    bias: np.ndarray
    transfer: str


@dataclass(frozen=True)
class NetworkDescription:
    """Everything needed to evaluate the network outside agvtrack.

    ``y = reverse(output_steps)(layers(apply(input_steps)(x)))``: input steps applied in order,
    output steps reversed in reverse order.
    """

    n_inputs: int
    n_outputs: int
    input_steps: tuple[ProcessStep, ...]
    layers: tuple[Layer, ...]
    output_steps: tuple[ProcessStep, ...]


def _step(step: object, field: str) -> ProcessStep:
    name = getattr(step, "name", None)
    if name == "removeconstantrows":
        return ProcessStep(
            name=name,
            xrows=int(step.xrows),
            yrows=int(step.yrows),
            keep=np.asarray(step.keep, dtype=np.int64).reshape(-1),
            remove=np.asarray(step.remove, dtype=np.int64).reshape(-1),
            value=np.asarray(step.value, dtype=float).reshape(-1),
        )
    if name == "mapminmax":
        return ProcessStep(
            name=name,
            xrows=int(step.xrows),
            yrows=int(step.yrows),
            xmin=np.asarray(step.xmin, dtype=float).reshape(-1),
            xmax=np.asarray(step.xmax, dtype=float).reshape(-1),
            gain=np.asarray(step.gain, dtype=float).reshape(-1),
            xoffset=np.asarray(step.xoffset, dtype=float).reshape(-1),
            ymin=float(step.ymin),
            ymax=float(step.ymax),
        )
    raise ConfigError(field, name, "processing steps among removeconstantrows, mapminmax")


def describe(net: MLP) -> NetworkDescription:
    """The network's layers and processing as plain arrays (copies).

    Raises
    ------
    ConfigError
        If ``net`` is not an :class:`~agvtrack.nn.MLP`, has a transfer function no exporter can
        write, or non-finite weights.
    """
    if not isinstance(net, MLP):
        raise ConfigError("net", type(net).__name__, "an agvtrack.nn.MLP")
    layers = []
    for i, (w, b, name) in enumerate(zip(net.weights, net.biases, net.transfer, strict=True)):
        canonical = get_transfer(name).name
        if canonical not in EXPORTABLE_TRANSFER:
            raise ConfigError(
                f"net.transfer[{i}]", name, f"one of {', '.join(EXPORTABLE_TRANSFER)}"
            )
        w = np.array(w, dtype=float)
        b = np.array(b, dtype=float).reshape(-1)
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ConfigError(f"net.layer[{i}]", "non-finite weights", "finite weights")
        layers.append(Layer(weight=w, bias=b, transfer=canonical))
    input_steps = tuple(_step(s, "net.input_processing") for s in net.input_chain.steps)
    output_steps = tuple(_step(s, "net.output_processing") for s in net.output_chain.steps)
    return NetworkDescription(
        n_inputs=int(net.n_inputs),
        n_outputs=int(net.n_outputs),
        input_steps=input_steps,
        layers=tuple(layers),
        output_steps=output_steps,
    )
