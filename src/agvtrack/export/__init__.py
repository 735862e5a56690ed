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

The optional packages (``onnx``, ``control``) are imported only when their exporter is called.
"""

from agvtrack.export.c import to_c
from agvtrack.export.control import linearize, to_control
from agvtrack.export.mat import to_mat
from agvtrack.export.onnx import to_onnx

__all__ = ["linearize", "to_c", "to_control", "to_mat", "to_onnx"]
