"""Export networks and controllers to where people use them: ONNX, C, MATLAB, python-control.

* :func:`to_onnx` — a float64 ONNX graph of an :class:`agvtrack.nn.MLP`, processing included
  (needs ``onnx``; run it with ``onnxruntime``; extra ``[export]``).
* :func:`to_c` — dependency-free C99 ``NAME.c``/``NAME.h``: ``void NAME(const double *x,
  double *y)`` for a network, a step function with explicit state for the PID, FOPID and neural
  controllers.
* :func:`to_mat` — MATLAB-style fields (``IW``, ``LW``, ``b``, transfer functions, processing
  settings) in a ``.mat`` file for :func:`scipy.io.loadmat` and MATLAB.
* :func:`to_control` — Oustaloup/refined filters, their discretisations, PID/FOPID channels and
  the linearised plant (:func:`linearize`) as python-control objects (extra ``[control]``).

The optional packages are imported only when their exporter is called.
"""

from __future__ import annotations

from typing import Any

__all__ = ["linearize", "to_c", "to_control", "to_mat", "to_onnx"]


def to_onnx(*args: Any, **kwargs: Any):
    """See :func:`agvtrack.export.onnx.to_onnx`."""
    from agvtrack.export.onnx import to_onnx as _to_onnx

    return _to_onnx(*args, **kwargs)


def to_c(*args: Any, **kwargs: Any):
    """See :func:`agvtrack.export.c.to_c`."""
    from agvtrack.export.c import to_c as _to_c

    return _to_c(*args, **kwargs)


def to_mat(*args: Any, **kwargs: Any):
    """See :func:`agvtrack.export.mat.to_mat`."""
    from agvtrack.export.mat import to_mat as _to_mat

    return _to_mat(*args, **kwargs)


def to_control(*args: Any, **kwargs: Any):
    """See :func:`agvtrack.export.control.to_control`."""
    from agvtrack.export.control import to_control as _to_control

    return _to_control(*args, **kwargs)


def linearize(*args: Any, **kwargs: Any):
    """See :func:`agvtrack.export.control.linearize`."""
    from agvtrack.export.control import linearize as _linearize

    return _linearize(*args, **kwargs)
