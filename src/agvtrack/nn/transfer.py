"""Transfer (activation) functions with MATLAB's names, derivatives and ranges.

Each function is applied element-wise to the net input ``n`` of a layer. The derivative is
written in terms of both ``n`` and the output ``a = f(n)`` so the cheap form can be used
(``1 − a²`` for ``tansig``).

=========  ==========================  ===============  ==============  ============
name       a = f(n)                    da/dn            output range    active range
=========  ==========================  ===============  ==============  ============
tansig     2/(1 + e^(−2n)) − 1 = tanh  1 − a²           [−1, 1]         [−2, 2]
logsig     1/(1 + e^(−n))              a (1 − a)        [0, 1]          [−4, 4]
purelin    n                           1                (−∞, ∞)         (−∞, ∞)
poslin     max(0, n)   (alias relu)    1 if n > 0 else 0 [0, ∞)         [0, ∞)
=========  ==========================  ===============  ==============  ============

The active range is the net-input interval in which the function is not saturated; MATLAB's
``initnw`` spreads the Nguyen–Widrow initial weights over it and falls back to uniform random
weights when it is infinite (``purelin``, ``poslin``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "TRANSFER_FUNCTIONS",
    "TransferFunction",
    "get_transfer",
    "logsig",
    "logsig_derivative",
    "poslin",
    "poslin_derivative",
    "purelin",
    "purelin_derivative",
    "tansig",
    "tansig_derivative",
]


def tansig(n: np.ndarray) -> np.ndarray:
    """Hyperbolic tangent sigmoid ``2/(1 + exp(−2n)) − 1`` (evaluated as ``tanh``)."""
    return np.tanh(n)


def tansig_derivative(n: np.ndarray, a: np.ndarray | None = None) -> np.ndarray:
    """``d tansig / dn = 1 − a²``."""
    a = np.tanh(n) if a is None else a
    return 1.0 - a * a


def logsig(n: np.ndarray) -> np.ndarray:
    """Logistic sigmoid ``1/(1 + exp(−n))``, evaluated as ``(1 + tanh(n/2))/2`` (no overflow)."""
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(n)))


def logsig_derivative(n: np.ndarray, a: np.ndarray | None = None) -> np.ndarray:
    """``d logsig / dn = a (1 − a)``."""
    a = logsig(n) if a is None else a
    return a * (1.0 - a)


def purelin(n: np.ndarray) -> np.ndarray:
    """Linear transfer function ``a = n``."""
    return np.asarray(n)


def purelin_derivative(n: np.ndarray, a: np.ndarray | None = None) -> np.ndarray:
    """``d purelin / dn = 1``."""
    return np.ones_like(n)


def poslin(n: np.ndarray) -> np.ndarray:
    """Positive linear (ReLU) ``max(0, n)``."""
    return np.maximum(n, 0.0)


def poslin_derivative(n: np.ndarray, a: np.ndarray | None = None) -> np.ndarray:
    """``d poslin / dn``: 1 for ``n > 0``, 0 otherwise (0 at the kink, as MATLAB)."""
    return (np.asarray(n) > 0.0).astype(float)


@dataclass(frozen=True)
class TransferFunction:
    """A named transfer function with its derivative and ranges.

    Attributes
    ----------
    name : str
        MATLAB name (``"tansig"``, ...).
    apply : callable
        ``a = apply(n)``.
    derivative : callable
        ``da/dn = derivative(n, a)``.
    output_range : tuple of float
        Range of ``a``.
    active_range : tuple of float
        Non-saturated net-input range used by Nguyen–Widrow initialisation.
    """

    name: str
    apply: Callable[[np.ndarray], np.ndarray]
    derivative: Callable[[np.ndarray, np.ndarray | None], np.ndarray]
    output_range: tuple[float, float]
    active_range: tuple[float, float]


TRANSFER_FUNCTIONS: dict[str, TransferFunction] = {
    "tansig": TransferFunction("tansig", tansig, tansig_derivative, (-1.0, 1.0), (-2.0, 2.0)),
    "logsig": TransferFunction("logsig", logsig, logsig_derivative, (0.0, 1.0), (-4.0, 4.0)),
    "purelin": TransferFunction(
        "purelin", purelin, purelin_derivative, (-np.inf, np.inf), (-np.inf, np.inf)
    ),
    "poslin": TransferFunction("poslin", poslin, poslin_derivative, (0.0, np.inf), (0.0, np.inf)),
}
_ALIASES = {"relu": "poslin", "tanh": "tansig", "linear": "purelin", "sigmoid": "logsig"}


def get_transfer(name: str) -> TransferFunction:
    """Look a transfer function up by name (MATLAB names; aliases relu, tanh, linear, sigmoid).

    Raises
    ------
    ValueError
        For an unknown name; the message lists the known ones.
    """
    if not isinstance(name, str):
        raise TypeError(f"transfer: got {name!r}; expected a transfer-function name (str)")
    key = _ALIASES.get(name.lower(), name.lower())
    try:
        return TRANSFER_FUNCTIONS[key]
    except KeyError:
        known = ", ".join(sorted([*TRANSFER_FUNCTIONS, *_ALIASES]))
        raise ValueError(f"transfer: got {name!r}; expected one of {known}") from None
