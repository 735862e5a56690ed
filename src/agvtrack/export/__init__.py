"""Export networks and controllers to where people use them: ONNX, C, MATLAB, python-control,
and back into the simulated loop.

* :func:`to_onnx` — an ONNX graph of an :class:`agvtrack.nn.MLP`, processing included, or of
  a controller's law, in float64 or float32 (needs ``onnx``; run it with ``onnxruntime``;
  extra ``[export]``).
* :func:`to_c` — dependency-free C99 ``NAME.c``/``NAME.h``: ``void NAME(const double *x,
  double *y)`` for a network; for a controller (PID, FOPID, neural, Kanayama, LQR, pure
  pursuit, the neural trackers) a step function ``NAME_update(measurement, reference,
  state_in, voltages, state_out)`` (the preview tracker's also takes ``preview``, the
  reference ahead, after ``reference``), in float64 or float32.
* :func:`load_c` / :func:`load_onnx` — an exported controller compiled (ctypes) or run
  (onnxruntime) as a :class:`~agvtrack.control.base.Controller` for
  :func:`agvtrack.sim.simulate`: software in the loop.
* :func:`to_fmu` — an FMI 2.0 co-simulation FMU of a controller (model description, C sources
  and a linux64 binary built at export) for Simulink, Dymola, OpenModelica and FMPy.
* :func:`to_mat` — MATLAB-style fields (``IW``, ``LW``, ``b``, transfer functions, processing
  settings) in a ``.mat`` file for :func:`scipy.io.loadmat` and MATLAB.
* :func:`to_control` — Oustaloup/refined filters, their discretisations, PID/FOPID channels and
  the linearised plant (:func:`linearize`) as python-control objects (extra ``[control]``).

The optional packages (``onnx``, ``onnxruntime``, ``control``) are imported only when needed.
"""

from agvtrack.export.c import to_c
from agvtrack.export.control import linearize, to_control
from agvtrack.export.fmu import to_fmu
from agvtrack.export.mat import to_mat
from agvtrack.export.onnx import to_onnx
from agvtrack.export.sil import load_c, load_onnx

__all__ = [
    "linearize",
    "load_c",
    "load_onnx",
    "to_c",
    "to_control",
    "to_fmu",
    "to_mat",
    "to_onnx",
]
