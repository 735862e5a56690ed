"""Small multi-layer perceptrons trained like MATLAB's ``trainlm``.

* :class:`MLP` — network with MATLAB-ordered flat parameters, input/output processing,
  analytic Jacobian, gradient and Hessian, JSON save/load and :meth:`MLP.from_matlab`.
* :mod:`~agvtrack.nn.layers` — the one implementation of the layer equations, parameter layout,
  forward pass and Jacobian, for a stack of B parameter vectors; :class:`MLP` is the stack of
  one, and :mod:`~agvtrack.nn.batched` the same network with one weight vector per batch member
  (for the neural controller and its online trainer).
* :func:`train` — ``"lm"`` (``trainlm``), ``"br"`` (``trainbr``), ``"gauss-newton"``,
  ``"newton"``, ``"gd"``/``"gdm"``/``"gda"``/``"gdx"``, ``"adam"``; returns the best network
  and a :class:`TrainingRecord`, with its settings as options objects (:class:`Stop`,
  :class:`LMOptions`, :class:`GDOptions`, :class:`AdamOptions`, :class:`NewtonOptions`,
  :class:`Division`, :class:`Evaluation`; :mod:`~agvtrack.nn.options`). It validates and runs
  the shared loop; one epoch of each
  algorithm is in :mod:`~agvtrack.nn.algorithms`, the shared objective in
  :mod:`~agvtrack.nn.objective`, the record in :mod:`~agvtrack.nn.record`.
* :mod:`~agvtrack.nn.preprocessing`, :mod:`~agvtrack.nn.division`, :mod:`~agvtrack.nn.init`,
  :mod:`~agvtrack.nn.transfer` — the MATLAB building blocks; :mod:`~agvtrack.nn.paper_weights`
  — the two networks printed in the paper.
"""

from agvtrack.nn.division import divideblock, divideind, dividerand, dividetrain
from agvtrack.nn.init import initialize_layers, nguyen_widrow
from agvtrack.nn.network import MLP
from agvtrack.nn.options import (
    AdamOptions,
    Division,
    Evaluation,
    GDOptions,
    LMOptions,
    NewtonOptions,
    Stop,
)
from agvtrack.nn.preprocessing import (
    MapMinMax,
    ProcessChain,
    RemoveConstantRows,
    mapminmax,
    removeconstantrows,
)
from agvtrack.nn.train import ALGORITHMS, STOP_REASONS, TrainingRecord, train
from agvtrack.nn.transfer import TRANSFER_FUNCTIONS, get_transfer

__all__ = [
    "ALGORITHMS",
    "MLP",
    "AdamOptions",
    "Division",
    "Evaluation",
    "GDOptions",
    "LMOptions",
    "NewtonOptions",
    "Stop",
    "MapMinMax",
    "ProcessChain",
    "RemoveConstantRows",
    "STOP_REASONS",
    "TRANSFER_FUNCTIONS",
    "TrainingRecord",
    "divideblock",
    "divideind",
    "dividerand",
    "dividetrain",
    "get_transfer",
    "initialize_layers",
    "mapminmax",
    "nguyen_widrow",
    "removeconstantrows",
    "train",
]
