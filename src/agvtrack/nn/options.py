"""Options of :func:`agvtrack.nn.train`: one frozen object per algorithm family, and shared ones.

As ``scipy.optimize.minimize(..., options=...)`` takes the method's options apart from the
common arguments, :func:`~agvtrack.nn.train` takes

* ``stop`` — :class:`Stop`, the stop criteria every algorithm shares;
* ``options`` — the algorithm family's own settings: :class:`LMOptions` (``"lm"``, ``"br"``),
  :class:`GDOptions` (``"gd"``, ``"gdm"``, ``"gda"``, ``"gdx"``), :class:`AdamOptions`
  (``"adam"``), :class:`NewtonOptions` (``"newton"``, ``"gauss-newton"``: nothing to set);
* ``division`` — :class:`Division`, how the samples are split into training, validation, test;
* ``evaluation`` — :class:`Evaluation`, the units of the performance and the Jacobian's memory.

Each class declares its constraints once (``CONSTRAINTS``, checked by
:func:`agvtrack._validate.check_fields` at construction), so an object that exists holds valid
values; a bad one raises :class:`~agvtrack.errors.ConfigError` naming the field. Each may also be
given as a mapping of its field names (``stop={"epochs": 50}``); unknown names are refused.

Examples
--------
>>> LMOptions(mu=1e-2, damping="delayed").mu_dec is None
True
>>> LMOptions(mu="0.001")
Traceback (most recent call last):
...
agvtrack.errors.ConfigError: mu: got '0.001'; expected a finite number > 0 or None
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from numbers import Integral, Real
from typing import Any, ClassVar, TypeVar

import numpy as np

from agvtrack._validate import (
    NONE,
    ArrayLike,
    Boolean,
    InstanceOf,
    Interval,
    Pair,
    Rule,
    StrOptions,
    check_fields,
    refuse_unknown,
)
from agvtrack.errors import ConfigError
from agvtrack.optim.lm import SolverOptions

__all__ = [
    "AdamOptions",
    "Division",
    "Evaluation",
    "GDOptions",
    "LMOptions",
    "NewtonOptions",
    "Stop",
    "options_class",
]

_POSITIVE = Interval(Real, 0, None, closed="neither")
_POSITIVE_OR_INF = Interval(Real, 0, None, closed="neither", allow_inf=True)
_NONNEGATIVE = Interval(Real, 0, None, closed="left")

_Options = TypeVar("_Options", bound="_Checked")


class _Checked:
    """Base of the options classes: fields checked against ``CONSTRAINTS`` at construction."""

    CONSTRAINTS: ClassVar[dict[str, Rule]] = {}
    #: Prepended to the field names in errors where a name alone would be unclear.
    FIELD_PREFIX: ClassVar[str] = ""

    def __post_init__(self) -> None:
        check_fields(self, self.CONSTRAINTS, self.FIELD_PREFIX)

    @classmethod
    def coerce(cls: type[_Options], field: str, value: Any) -> _Options:
        """``value`` as an instance: itself, the defaults for ``None``, or built from a mapping.

        Raises
        ------
        ConfigError
            Naming ``field`` for another type, ``field.key`` for an unknown key.
        """
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            refuse_unknown(field, value, [f.name for f in fields(cls)])  # type: ignore[arg-type]
            return cls(**value)
        raise ConfigError(field, value, f"a {cls.__name__}, a mapping of its fields, or None")


@dataclass(frozen=True)
class Stop(_Checked):
    """Stop criteria of :func:`~agvtrack.nn.train` (MATLAB ``trainParam`` names and defaults).

    Training stops at the first of: non-finite performance, ``perf <= goal``, ``epochs``
    epochs, ``time`` elapsed, gradient ``<= min_grad``, μ ``>= mu_max`` (:class:`LMOptions`),
    ``max_fail`` validation failures in a row, or the ``progress`` callback returning ``True``.

    Parameters
    ----------
    epochs : int
        Maximum number of epochs (>= 0).
    goal : float
        Performance goal (MSE, in the performance units) (>= 0).
    max_fail : float, optional
        Validation failures in a row before stopping (> 0; ``inf`` disables the test). Default
        6, and ``inf`` for ``"br"`` (as ``trainbr``).
    min_grad : float
        Gradient norm below which training stops (>= 0).
    time : float
        Time budget [s] (>= 0, ``inf``: none).
    """

    epochs: int = 1000
    goal: float = 0.0
    max_fail: float | None = None
    min_grad: float = 1e-7
    time: float = math.inf

    CONSTRAINTS: ClassVar[dict[str, Rule]] = {
        "epochs": Interval(Integral, 0, None, closed="left"),
        "goal": _NONNEGATIVE,
        "max_fail": (_POSITIVE_OR_INF, NONE),
        "min_grad": _NONNEGATIVE,
        "time": Interval(Real, 0, None, closed="left", allow_inf=True, unit="s"),
    }


@dataclass(frozen=True)
class LMOptions(_Checked):
    """Levenberg–Marquardt (``"lm"``, MATLAB ``trainlm``) and Bayesian regularisation (``"br"``).

    Parameters
    ----------
    mu : float, optional
        Initial μ (> 0); default 1e-3, and 5e-3 for ``"br"`` (as ``trainbr``).
    mu_dec, mu_inc : float, optional
        Factors applied to μ on accepted (in (0, 1)) and rejected (> 1) steps; default 0.1 and
        10, 1/3 and 2 for ``damping="delayed"``; not allowed with ``"nielsen"``.
    mu_max : float
        Training stops when μ reaches it (> 0, ``inf`` allowed).
    damping : {"matlab", "delayed", "nielsen"}
        μ update of ``"lm"`` (:class:`agvtrack.optim.lm.DampingRule`): MATLAB ``trainlm``
        (÷10 on accept, ×10 on reject, default), delayed gratification (÷3 / ×2) or Nielsen's
        gain-ratio rule. ``"br"`` takes the default only.
    geodesic : bool
        ``"lm"`` only: Transtrum's geodesic acceleration (see :func:`~agvtrack.nn.train`).
    geodesic_step, geodesic_alpha : float
        ``h`` (0.1, > 0) and ``α`` (0.75, > 0, ``inf`` allowed) of the geodesic acceleration.
    """

    mu: float | None = None
    mu_dec: float | None = None
    mu_inc: float | None = None
    mu_max: float = 1e10
    damping: str = "matlab"
    geodesic: bool = False
    geodesic_step: float = 0.1
    geodesic_alpha: float = 0.75

    # the training runs the solver's damping rule and geodesic acceleration, so these fields
    # obey the solver's rules (``mu`` is its ``mu0``)
    CONSTRAINTS: ClassVar[dict[str, Rule]] = {
        "mu": SolverOptions.CONSTRAINTS["mu0"],
        **{
            name: SolverOptions.CONSTRAINTS[name]
            for name in (
                "mu_dec",
                "mu_inc",
                "mu_max",
                "damping",
                "geodesic",
                "geodesic_step",
                "geodesic_alpha",
            )
        },
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.damping == "nielsen" and (self.mu_inc is not None or self.mu_dec is not None):
            raise ConfigError(
                "mu_inc/mu_dec",
                (self.mu_inc, self.mu_dec),
                "None with damping='nielsen' (ρ-based rule)",
            )


@dataclass(frozen=True)
class GDOptions(_Checked):
    """Gradient descent: ``"gd"`` (``traingd``), ``"gdm"``, ``"gda"``, ``"gdx"``.

    Parameters
    ----------
    lr : float
        Learning rate (> 0).
    momentum : float, optional
        Momentum constant in [0, 1); default 0.9 for ``"gdm"``/``"gdx"``, else 0.
    adaptive_lr : bool, optional
        Adaptive learning rate (``traingda``); default on for ``"gda"``/``"gdx"``.
    lr_inc, lr_dec : float
        Factors (> 0) of the adaptive rate after an improving step and after a refused one.
    max_perf_inc : float
        Largest performance ratio (> 0) of a step the adaptive rate accepts.
    """

    lr: float = 0.01
    momentum: float | None = None
    adaptive_lr: bool | None = None
    lr_inc: float = 1.05
    lr_dec: float = 0.7
    max_perf_inc: float = 1.04

    CONSTRAINTS: ClassVar[dict[str, Rule]] = {
        "lr": _POSITIVE,
        "momentum": (Interval(Real, 0, 1, closed="left"), NONE),
        "adaptive_lr": (Boolean(), NONE),
        "lr_inc": _POSITIVE,
        "lr_dec": _POSITIVE,
        "max_perf_inc": _POSITIVE,
    }


@dataclass(frozen=True)
class AdamOptions(_Checked):
    """Full-batch Adam (``"adam"``).

    Parameters
    ----------
    lr : float
        Step size (> 0).
    adam_betas : (float, float)
        Decay rates of the first and second moments, each in [0, 1).
    adam_eps : float
        Offset of the denominator (> 0).
    """

    lr: float = 1e-3
    adam_betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8

    CONSTRAINTS: ClassVar[dict[str, Rule]] = {
        "lr": _POSITIVE,
        "adam_betas": Pair(Interval(Real, 0, 1, closed="left")),
        "adam_eps": _POSITIVE,
    }


@dataclass(frozen=True)
class NewtonOptions(_Checked):
    """Pure Newton (``"newton"``) and Gauss–Newton (``"gauss-newton"``): no step control and
    nothing to set."""

    CONSTRAINTS: ClassVar[dict[str, Rule]] = {}


@dataclass(frozen=True)
class Division(_Checked):
    """Sample division (MATLAB ``dividerand``, ``divideblock``, ``divideind``, ``dividetrain``).

    Parameters
    ----------
    method : {"random", "block", "index", "none"}
        How samples are divided.
    ratios : (float, float, float)
        Train, validation and test fractions (``"random"``, ``"block"``).
    indices : sequence of index arrays, optional
        ``(train_ind, val_ind, test_ind)`` (``"index"``).
    seed : int or numpy.random.Generator, optional
        Seeds ``dividerand``.
    """

    method: str = "random"
    ratios: Any = (0.7, 0.15, 0.15)
    indices: Any = None
    seed: int | np.random.Generator | None = None

    FIELD_PREFIX: ClassVar[str] = "division."
    CONSTRAINTS: ClassVar[dict[str, Rule]] = {
        "method": StrOptions(("random", "block", "index", "none")),
        "ratios": ArrayLike("three numbers (train, val, test), e.g. (0.7, 0.15, 0.15)"),
        "indices": (ArrayLike("(train_ind, val_ind, test_ind) index arrays"), NONE),
        "seed": (
            Interval(Integral, 0, None, closed="left"),
            InstanceOf(np.random.Generator, "a numpy.random.Generator"),
            NONE,
        ),
    }


@dataclass(frozen=True)
class Evaluation(_Checked):
    """How the performance and its derivatives are evaluated.

    Parameters
    ----------
    normalization : {"none", "standard"}
        Units of the performance: original target units (MATLAB default) or normalised outputs.
    memory : {"full", "lean"}
        ``"full"`` forms the whole Jacobian (P·M × N); ``"lean"`` accumulates JᵀJ and Jᵀe over
        row blocks of ``block_size`` samples (memory O(N² + block·M·N)), same steps to round-off.
    block_size : int
        Samples per block of ``"lean"`` (>= 1).
    """

    normalization: str = "none"
    memory: str = "full"
    block_size: int = 8192

    CONSTRAINTS: ClassVar[dict[str, Rule]] = {
        "normalization": StrOptions(("none", "standard")),
        "memory": StrOptions(("full", "lean")),
        "block_size": Interval(Integral, 1, None, closed="left"),
    }


_FAMILIES: dict[str, type[_Checked]] = {
    "lm": LMOptions,
    "br": LMOptions,
    "gauss-newton": NewtonOptions,
    "newton": NewtonOptions,
    **dict.fromkeys(("gd", "gdm", "gda", "gdx"), GDOptions),
    "adam": AdamOptions,
}


def options_class(algorithm: str) -> type[_Checked]:
    """The options class of ``algorithm`` (one of :data:`agvtrack.nn.train.ALGORITHMS`)."""
    return _FAMILIES[algorithm]
