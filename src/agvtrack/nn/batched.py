"""Per-member networks: B parameter vectors of one MLP structure, evaluated in one pass.

A parameter array ``theta (B, n_params)`` holds one network per batch member, each row in the
layout of :attr:`agvtrack.nn.MLP.params` (:func:`agvtrack.nn.network.parameter_layout`). The
forward pass and the Jacobian here are the batched forms of :meth:`MLP.forward_normalized` and
:meth:`MLP.jacobian` (same layer equations, same layout, a leading member axis): the neural
controller runs ``1 + n_params`` perturbed controllers in one simulation with them, and the
online trainer adapts every member's network at once.
"""

from __future__ import annotations

import numpy as np

from agvtrack.nn.network import MLP, parameter_layout

__all__ = ["forward_members", "jacobian_members", "unpack_members"]


def unpack_members(net: MLP, theta: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per-member weights ``W_l (B, out, in)`` and biases ``b_l (B, out)`` of ``theta (B, N)``.

    ``theta`` rows are parameter vectors in MATLAB ``getwb`` order (per layer: bias, then the
    weight matrix column-major), as :attr:`agvtrack.nn.MLP.params`.
    """
    theta = np.asarray(theta, dtype=float)
    if theta.ndim != 2 or theta.shape[1] != net.n_params:
        raise ValueError(
            f"theta: got shape {theta.shape}; expected (B, {net.n_params}) for this "
            f"{list(net.sizes)} network"
        )
    b = theta.shape[0]
    ws, bs = [], []
    for ob, ow, n_out, n_in in parameter_layout(net.sizes):
        bs.append(theta[:, ob : ob + n_out])
        ws.append(theta[:, ow : ow + n_in * n_out].reshape(b, n_in, n_out).transpose(0, 2, 1))
    return ws, bs


def _forward_members(
    net: MLP, theta: np.ndarray, xp: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    ws, bs = unpack_members(net, theta)
    a = xp
    ns, acts = [], [xp]
    for w, bias, tf in zip(ws, bs, net._tf, strict=True):
        n = np.einsum("bpi,boi->bpo", a, w) + bias[:, None, :]
        a = tf.apply(n)
        ns.append(n)
        acts.append(a)
    return ws, ns, acts


def forward_members(net: MLP, theta: np.ndarray, xp: np.ndarray) -> np.ndarray:
    """Outputs of B networks (one per row of ``theta``) in processed units.

    Parameters
    ----------
    net : MLP
        Structure, transfer functions (its own weights are ignored).
    theta : ndarray, shape (B, n_params)
    xp : ndarray, shape (B, P, sizes[0])
        Processed inputs, P samples per member.

    Returns
    -------
    ndarray, shape (B, P, sizes[-1])
    """
    return _forward_members(net, theta, xp)[2][-1]


def jacobian_members(net: MLP, theta: np.ndarray, xp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-member Jacobians of the processed outputs w.r.t. each member's parameters.

    The back-propagation of :meth:`MLP.jacobian` with a leading member axis.

    Returns
    -------
    jac : ndarray, shape (B, P·M, n_params)
        Row ``p·M + m`` holds ``∂y_{p,m}/∂θ`` (as :meth:`agvtrack.nn.MLP.jacobian`).
    y : ndarray, shape (B, P, M)
        The outputs.
    """
    ws, ns, acts = _forward_members(net, theta, xp)
    b, p = xp.shape[:2]
    m = net.sizes[-1]
    tfs = net._tf
    jac = np.empty((b, p, m, net.n_params))
    d = tfs[-1].derivative(ns[-1], acts[-1])  # (B, P, M)
    sens = np.zeros((b, p, m, m))
    sens[:, :, np.arange(m), np.arange(m)] = d
    layout = parameter_layout(net.sizes)
    for layer in range(len(ws) - 1, -1, -1):
        ob, ow, n_out, n_in = layout[layer]
        jac[..., ob : ob + n_out] = sens
        jac[..., ow : ow + n_in * n_out] = (
            acts[layer][:, :, None, :, None] * sens[:, :, :, None, :]
        ).reshape(b, p, m, n_in * n_out)
        if layer > 0:
            fprime = tfs[layer - 1].derivative(ns[layer - 1], acts[layer])
            sens = np.einsum("bpmo,boi->bpmi", sens, ws[layer]) * fprime[:, :, None, :]
    return jac.reshape(b, p * m, net.n_params), acts[-1]
