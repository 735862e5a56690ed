"""Weight initialisation: Nguyen–Widrow as MATLAB's ``initnw`` and uniform ``rands``.

``initnw`` (per layer, MATLAB's ``calcnw``):

1. source ranges: the processed input range for the first layer (``[−1, 1]`` per input after
   ``mapminmax``), the previous layer's transfer-function output range clipped to ``[−1, 1]``
   for later layers;
2. if the layer's transfer function has an infinite active range (``purelin``, ``poslin``) the
   weights and biases are drawn uniformly from ``[−1, 1]`` (``rands``) instead;
3. otherwise, with ``S`` neurons and ``r`` non-constant sources: ``wMag = 0.7·S^(1/r)``,
   ``W = wMag·D`` where the rows of ``D`` are random unit vectors, and
   ``b = wMag·linspace(−1, 1, S)·sign(W[:, 0])`` (``b = 0`` when ``S = 1``);
4. the net input is stretched from ``[−1, 1]`` to the active range ``[nmin, nmax]``
   (``W ← W·(nmax − nmin)/2``, ``b ← b·(nmax − nmin)/2 + (nmax + nmin)/2``) and the sources
   from their range ``[pmin, pmax]`` to ``[−1, 1]`` (``W ← W·diag(2/(pmax − pmin))``,
   ``b ← b + W_old·(1 − pmax·2/(pmax − pmin))``); constant sources get zero weights.

For a ``tansig`` layer (active range ``[−2, 2]``) on ``[−1, 1]`` inputs each neuron's weight row
therefore has Euclidean norm ``2 × 0.7·S^(1/r) = 1.4·S^(1/r)``.

MATLAB's random-number stream is not reproduced (NumPy's ``Generator`` is used), so the same
seed does not give MATLAB's numbers; the distribution and the deterministic parts are the same.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agvtrack.nn.transfer import get_transfer

__all__ = ["initialize_layers", "nguyen_widrow", "rands", "randnr"]


def rands(shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Uniform random values in ``[−1, 1]`` (MATLAB ``rands``)."""
    return rng.uniform(-1.0, 1.0, size=shape)


def randnr(s: int, r: int, rng: np.random.Generator) -> np.ndarray:
    """``s`` random row vectors of length ``r`` with unit Euclidean norm (MATLAB ``randnr``)."""
    w = rands((s, r), rng)
    norms = np.linalg.norm(w, axis=1, keepdims=True)
    norms[norms == 0.0] = 1.0
    return w / norms


def nguyen_widrow(
    n_neurons: int,
    source_range: np.ndarray,
    active_range: tuple[float, float],
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Nguyen–Widrow weights and biases of one layer, exactly MATLAB's ``calcnw``.

    Parameters
    ----------
    n_neurons : int
        Number of neurons ``S`` of the layer.
    source_range : ndarray, shape (r, 2)
        ``[min, max]`` of each source (input or previous-layer output).
    active_range : (float, float)
        Finite active net-input range of the layer's transfer function.
    rng : numpy.random.Generator
        Random source.

    Returns
    -------
    W : ndarray, shape (S, r)
    b : ndarray, shape (S,)
    """
    pr = np.array(source_range, dtype=float).reshape(-1, 2)
    big_r = pr.shape[0]
    s = int(n_neurons)
    if big_r == 0 or s == 0:
        return np.zeros((s, big_r)), np.zeros(s)
    bad = ~np.isfinite(pr[:, 0] + pr[:, 1])
    pr[bad] = [0.0, 1.0]
    ind = np.flatnonzero(pr[:, 0] != pr[:, 1])
    r = ind.size
    if r == 0:
        return np.zeros((s, big_r)), np.zeros(s)
    pr = pr[ind]
    w_mag = 0.7 * s ** (1.0 / r)
    w = w_mag * randnr(s, r, rng)
    b = np.zeros(s) if s == 1 else w_mag * np.linspace(-1.0, 1.0, s) * np.sign(w[:, 0])
    nmin, nmax = active_range
    x = 0.5 * (nmax - nmin)
    y = 0.5 * (nmax + nmin)
    w = x * w
    b = x * b + y
    xs = 2.0 / (pr[:, 1] - pr[:, 0])
    ys = 1.0 - pr[:, 1] * xs
    b = w @ ys + b
    w = w * xs[None, :]
    full = np.zeros((s, big_r))
    full[:, ind] = w
    return full, b


def _clip_range(lo: float, hi: float) -> tuple[float, float]:
    # MATLAB initnw: an infinite output range is replaced by [max(lo, -1), min(hi, 1)]
    if np.isfinite(lo) and np.isfinite(hi):
        return lo, hi
    return max(lo, -1.0), min(hi, 1.0)


def initialize_layers(
    sizes: Sequence[int],
    transfer: Sequence[str],
    input_range: np.ndarray,
    rng: np.random.Generator,
    method: str = "nguyen-widrow",
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Initial ``(W, b)`` of every layer, as MATLAB ``initlay`` + ``initnw`` (or ``rands``).

    Parameters
    ----------
    sizes : sequence of int
        ``[n_in, n_1, ..., n_out]`` (processed sizes).
    transfer : sequence of str
        Transfer function of each layer (``len(sizes) − 1`` names).
    input_range : ndarray, shape (n_in, 2)
        Range of each processed input.
    rng : numpy.random.Generator
        Random source.
    method : {"nguyen-widrow", "random"}
        ``"random"`` draws every weight and bias from ``rands``.
    """
    if method not in ("nguyen-widrow", "random"):
        raise ValueError(f"init: got {method!r}; expected 'nguyen-widrow' or 'random'")
    layers = []
    source = np.asarray(input_range, dtype=float).reshape(-1, 2)
    for l_idx, name in enumerate(transfer):
        tf = get_transfer(name)
        s, r = int(sizes[l_idx + 1]), int(sizes[l_idx])
        active = tf.active_range
        if method == "nguyen-widrow" and np.all(np.isfinite(active)):
            w, b = nguyen_widrow(s, source, active, rng)
        else:
            w, b = rands((s, r), rng), rands((s,), rng)
        layers.append((w, b))
        lo, hi = _clip_range(*tf.output_range)
        source = np.tile([lo, hi], (s, 1))
    return layers
