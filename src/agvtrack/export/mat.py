"""MATLAB ``.mat`` export of an :class:`agvtrack.nn.MLP` with the fields of a MATLAB network.

The file holds one struct (default variable name ``net``) laid out as MATLAB's ``network``
object, samples as **columns** (MATLAB's convention; agvtrack uses rows):

==========================  ==========================================================
field                       content
==========================  ==========================================================
``numLayers``               number of weight layers ``L``
``IW``                      cell ``L × 1``: ``IW{1,1}`` the input weights ``(S1 × R)``
``LW``                      cell ``L × L``: ``LW{i+1,i}`` the weights from layer ``i``
``b``                       cell ``L × 1``: biases (column vectors)
``transferFcn``             cell ``L × 1``: ``'tansig'``, ``'logsig'``, ``'purelin'``, ``'poslin'``
``inputs``, ``outputs``     structs with ``processFcns`` (cell of names) and
                            ``processSettings`` (cell of structs, in order)
``layerSizes``              processed sizes ``[R, S1, …, SL]`` (after removeconstantrows)
``rawSizes``                sizes in original units
==========================  ==========================================================

``mapminmax`` settings carry ``xmin``, ``xmax``, ``xrange``, ``ymin``, ``ymax``, ``yrange``,
``gain``, ``xoffset`` (column vectors, ``y = (x − xoffset)·gain + ymin``); ``removeconstantrows``
settings carry ``keep``, ``remove`` (**1-based**, as MATLAB), ``value``, ``max_range``. In
MATLAB::

    s = load('net.mat'); n = s.net;
    a = x;                                   % R-by-Q, original units
    for k = 1:numel(n.inputs.processFcns)   % e.g. removeconstantrows, then mapminmax
        ps = n.inputs.processSettings{k};
        if strcmp(ps.name, 'mapminmax'), a = (a - ps.xoffset) .* ps.gain + ps.ymin;
        else, a = a(ps.keep, :); end
    end
    a = feval(n.transferFcn{1}, n.IW{1,1} * a + n.b{1});
    for i = 2:n.numLayers, a = feval(n.transferFcn{i}, n.LW{i,i-1} * a + n.b{i}); end
    % then the output settings in reverse order: (a - ymin) ./ gain + xoffset, re-insert rows
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np
from scipy.io import savemat

from agvtrack.errors import ConfigError
from agvtrack.export._files import check_destination, write_export
from agvtrack.export._network import ProcessStep, describe
from agvtrack.nn import MLP

__all__ = ["mat_struct", "to_mat"]

_MATLAB_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}")


def _column(values: np.ndarray) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(-1, 1)


def _settings(step: ProcessStep) -> dict:
    if step.name == "mapminmax":
        return {
            "name": "mapminmax",
            "xrows": float(step.xrows),
            "yrows": float(step.yrows),
            "xmin": _column(step.xmin),
            "xmax": _column(step.xmax),
            "xrange": _column(step.xmax - step.xmin),
            "ymin": float(step.ymin),
            "ymax": float(step.ymax),
            "yrange": float(step.ymax - step.ymin),
            "gain": _column(step.gain),
            "xoffset": _column(step.xoffset),
            "no_change": float(np.all(step.gain == 1.0) and np.all(step.xoffset == step.ymin)),
        }
    return {
        "name": "removeconstantrows",
        "xrows": float(step.xrows),
        "yrows": float(step.yrows),
        "keep": (step.keep + 1).astype(float).reshape(1, -1),
        "remove": (step.remove + 1).astype(float).reshape(1, -1),
        "value": _column(step.value),
        "max_range": 0.0,
        "no_change": float(step.remove.size == 0),
    }


def _cell(items: list, shape: tuple[int, int]) -> np.ndarray:
    out = np.empty(shape, dtype=object)
    flat = out.reshape(-1, order="F")
    for k in range(flat.size):
        flat[k] = items[k] if k < len(items) else np.zeros((0, 0))
    return flat.reshape(shape, order="F")


def _processing(steps: tuple[ProcessStep, ...]) -> dict:
    return {
        "processFcns": _cell([s.name for s in steps], (1, len(steps))),
        "processSettings": _cell([_settings(s) for s in steps], (1, len(steps))),
    }


def mat_struct(net: MLP) -> dict:
    """The MATLAB-style struct of ``net`` as the nested dict that :func:`scipy.io.savemat` writes.

    Weights are copies; ``removeconstantrows`` indices are 1-based.
    """
    desc = describe(net)
    n_layers = len(desc.layers)
    lw = np.empty((n_layers, n_layers), dtype=object)
    for i in range(n_layers):
        for j in range(n_layers):
            lw[i, j] = np.zeros((0, 0))
    for i in range(1, n_layers):
        lw[i, i - 1] = desc.layers[i].weight.copy()
    iw = _cell([desc.layers[0].weight.copy()], (n_layers, 1))
    sizes = [desc.layers[0].weight.shape[1], *(layer.weight.shape[0] for layer in desc.layers)]
    return {
        "numLayers": float(n_layers),
        "numInputs": 1.0,
        "IW": iw,
        "LW": lw,
        "b": _cell([_column(layer.bias) for layer in desc.layers], (n_layers, 1)),
        "transferFcn": _cell([layer.transfer for layer in desc.layers], (n_layers, 1)),
        "inputs": _processing(desc.input_steps),
        "outputs": _processing(desc.output_steps),
        "layerSizes": np.asarray(sizes, dtype=float).reshape(1, -1),
        "rawSizes": np.asarray(net.layer_sizes, dtype=float).reshape(1, -1),
        "producer": "agvtrack",
    }


def to_mat(
    net: MLP, path: str | os.PathLike[str], *, variable: str = "net", force: bool = False
) -> Path:
    """Write ``net`` as a MATLAB ``.mat`` file (format 5) with MATLAB network fields.

    The struct ``variable`` (a MATLAB identifier, default ``net``) holds :func:`mat_struct`'s
    fields. ``path`` is replaced if it is an earlier, unchanged export of agvtrack (its record
    ``NAME.mat.agvtrack.json`` is written beside it), another file only with ``force=True``.
    Returns the path written.
    """
    if not isinstance(variable, str) or not _MATLAB_NAME.fullmatch(variable):
        raise ConfigError("variable", variable, "a MATLAB variable name ([A-Za-z][A-Za-z0-9_]*)")
    path = check_destination(path, "mat", force)
    struct = mat_struct(net)
    buffer = io.BytesIO()
    savemat(buffer, {variable: struct}, format="5", oned_as="column")
    write_export(path, buffer.getvalue(), "mat")
    return path
