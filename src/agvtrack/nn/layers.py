"""The MLP's layer equations, parameter layout, forward pass and Jacobian: the one implementation.

Everything here works on a **stack of B parameter vectors** ``theta (B, n_params)``, one network
per member, each evaluated on its own samples ``xp (B, P, n_in)``. :class:`agvtrack.nn.MLP` is
the stack of one (``theta[None]``, ``xp[None]``): its training, the per-member networks of
:mod:`agvtrack.nn.batched` (the neural controller, its online trainer, closed-loop LM) and any
kernel reading :func:`parameter_layout` share these routines, so they cannot drift apart.

Layer ``l`` computes ``n_l = W_l a_{l−1} + b_l``, ``a_l = f_l(n_l)`` with ``W_l (out, in)``.
Each member's vector is in MATLAB's ``getwb`` order: per layer its bias, then ``W_l``
column-major, so the C-ordered ``(in, out)`` view of the weight slice is ``W_lᵀ`` and a layer is
one ``np.matmul`` of ``(B, P, in)`` by ``(B, in, out)`` (a stack of BLAS products; with B = 1 the
same call as a plain 2-D product, so the plain network keeps its bits).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from agvtrack.nn.transfer import TransferFunction, purelin, tansig

__all__ = ["forward", "jacobian", "n_params", "parameter_layout", "split"]


def n_params(sizes: Sequence[int]) -> int:
    """Number of weights and biases of a network with processed layer sizes ``sizes``."""
    return int(sum(sizes[i + 1] * (sizes[i] + 1) for i in range(len(sizes) - 1)))


def parameter_layout(sizes: Sequence[int]) -> list[tuple[int, int, int, int]]:
    """Where each layer lives in the flat parameter vector (MATLAB ``getwb`` order).

    Parameters
    ----------
    sizes : sequence of int
        Processed layer sizes ``[n_in, hidden..., n_out]`` (:attr:`MLP.sizes`).

    Returns
    -------
    list of (bias offset, weight offset, n_out, n_in)
        Per layer; the weights ``W_l (n_out, n_in)`` are stored column-major from the weight
        offset, so the ``(n_in, n_out)`` C-ordered view of that slice is ``W_lᵀ``.
    """
    out, off = [], 0
    for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
        out.append((off, off + n_out, n_out, n_in))
        off += n_out * (n_in + 1)
    return out


@lru_cache(maxsize=256)
def _layout(sizes: tuple[int, ...]) -> tuple[tuple[int, int, int, int], ...]:
    # every pass needs it; a network of one member spends a visible share of a pass on it
    return tuple(parameter_layout(sizes))


def split(sizes: Sequence[int], theta: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Views ``W_lᵀ (B, in, out)`` and ``b_l (B, out)`` into the stacked parameters ``theta``."""
    b = theta.shape[0]
    wts, bs = [], []
    for ob, ow, n_out, n_in in _layout(tuple(sizes)):
        bs.append(theta[:, ob : ob + n_out])
        wts.append(theta[:, ow : ow + n_in * n_out].reshape(b, n_in, n_out))
    return wts, bs


def forward(
    sizes: Sequence[int],
    transfer: Sequence[TransferFunction],
    theta: np.ndarray,
    xp: np.ndarray,
    out: Sequence[np.ndarray] | None = None,
    tiles: Sequence[np.ndarray] | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Net inputs ``n_l`` and outputs ``a_0 = xp, a_1, ..., a_L`` of B networks.

    Parameters
    ----------
    sizes : sequence of int
        Processed layer sizes.
    transfer : sequence of TransferFunction
        One per layer.
    theta : ndarray, shape (B, n_params)
        One parameter vector per member.
    xp : ndarray, shape (B, P, sizes[0])
        Processed inputs, P samples per member.
    out : sequence of ndarray, optional
        Preallocated ``(B, P, sizes[l])`` arrays, one per layer, that receive the layers (no
        allocation). A ``tansig`` layer is then evaluated in place: its net input ``ns[l]`` is
        the array of its output ``acts[l + 1]`` (its derivative needs only the output).
    tiles : sequence of ndarray, optional
        With ``out`` and B = 1: per layer a ``(k, sizes[l])`` scratch array; the bias is added
        through a ``(P/k, k·out)`` view with the bias tiled ``k`` times (the same additions as
        broadcasting, with long inner loops instead of one of length ``out`` per sample).

    Returns
    -------
    ns, acts : lists of ndarray
        Shapes ``(B, P, sizes[l + 1])`` and ``(B, P, sizes[l])``.
    """
    b = theta.shape[0]
    a = xp
    ns, acts = [], [xp]
    for layer, ((ob, ow, n_out, n_in), tf) in enumerate(
        zip(_layout(tuple(sizes)), transfer, strict=True)
    ):
        w_t = theta[:, ow : ow + n_in * n_out].reshape(b, n_in, n_out)
        bias = theta[:, ob : ob + n_out]
        if out is None:
            n = np.matmul(a, w_t)
        else:
            n = np.matmul(a, w_t, out=out[layer])
        if tiles is not None and n.shape[0] == 1:
            _add_bias_tiled(n[0], bias[0], tiles[layer])
        else:
            n += bias[:, None, :]
        if out is not None and tf.apply is tansig:
            a = np.tanh(n, out=n)
        elif out is not None and tf.apply is purelin:
            a = n
        else:
            a = tf.apply(n)
        ns.append(n)
        acts.append(a)
    return ns, acts


def _add_bias_tiled(n: np.ndarray, b: np.ndarray, tile: np.ndarray) -> None:
    """``n += b`` over the rows of C-contiguous ``n (P, out)`` through a ``tile``-row tiled bias."""
    k = tile.shape[0]
    q = (n.shape[0] // k) * k
    if k > 1 and q > 0:
        tile[...] = b
        body = n[:q].reshape(q // k, k * n.shape[1])
        body += tile.reshape(-1)
        n[q:] += b
    else:
        n += b


def jacobian(
    sizes: Sequence[int],
    transfer: Sequence[TransferFunction],
    theta: np.ndarray,
    xp: np.ndarray,
    scale: np.ndarray | None = None,
    out: np.ndarray | None = None,
    passes: tuple[list[np.ndarray], list[np.ndarray]] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-member Jacobians of ``scale·y`` w.r.t. each member's parameters, by back-propagation.

    Parameters
    ----------
    sizes, transfer, theta, xp
        As :func:`forward`.
    scale : ndarray, shape (sizes[-1],), optional
        Factor per output (e.g. d(raw)/d(processed)); default ones.
    out : ndarray, shape (B, P·M, n_params), optional
        Preallocated result.
    passes : (ns, acts), optional
        The result of :func:`forward` for ``xp`` at ``theta`` when the caller has it.

    Returns
    -------
    jac : ndarray, shape (B, P·M, n_params)
        Row ``p·M + m`` holds ``∂(scale_m·y_{p,m})/∂θ``, columns in parameter order.
    y : ndarray, shape (B, P, M)
        The outputs (unscaled).
    """
    ns, acts = forward(sizes, transfer, theta, xp) if passes is None else passes
    wts, _ = split(sizes, theta)
    b, p = xp.shape[:2]
    m = sizes[-1]
    n = n_params(sizes)
    jac = np.empty((b, p * m, n)) if out is None else out
    j4 = jac.reshape(b, p, m, n)
    d = transfer[-1].derivative(ns[-1], acts[-1])
    if scale is not None:
        d = d * scale
    sens = np.zeros((b, p, m, m))
    sens[:, :, np.arange(m), np.arange(m)] = d
    layout = _layout(tuple(sizes))
    for layer in range(len(layout) - 1, -1, -1):
        ob, ow, n_out, n_in = layout[layer]
        j4[..., ob : ob + n_out] = sens
        block = j4[..., ow : ow + n_out * n_in].reshape(b, p, m, n_in, n_out)
        np.multiply(acts[layer][:, :, None, :, None], sens[:, :, :, None, :], out=block)
        if layer > 0:
            fprime = transfer[layer - 1].derivative(ns[layer - 1], acts[layer])
            w = wts[layer].transpose(0, 2, 1)  # W_l (B, out, in)
            sens = np.matmul(sens.reshape(b, p * m, n_out), w).reshape(b, p, m, n_in)
            sens *= fprime[:, :, None, :]
    return jac, acts[-1]
