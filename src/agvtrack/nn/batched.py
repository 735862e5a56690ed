"""Per-member networks: B parameter vectors of one MLP structure, evaluated in one pass.

A parameter array ``theta (B, n_params)`` holds one network per batch member, each row in the
layout of :attr:`agvtrack.nn.MLP.params` (:func:`agvtrack.nn.network.parameter_layout`). These
are views of :mod:`agvtrack.nn.layers`, the routines :class:`~agvtrack.nn.MLP` itself runs on
(as a stack of one member), taking the structure and transfer functions from an ``MLP``: the
neural controller runs ``1 + n_params`` perturbed controllers in one simulation with them, and
the online trainer adapts every member's network at once.
"""

from __future__ import annotations

import numpy as np

from agvtrack.nn import layers
from agvtrack.nn.network import MLP

__all__ = ["forward_members", "jacobian_members", "unpack_members"]


def _check_theta(net: MLP, theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    if theta.ndim != 2 or theta.shape[1] != net.n_params:
        raise ValueError(
            f"theta: got shape {theta.shape}; expected (B, {net.n_params}) for this "
            f"{list(net.sizes)} network"
        )
    return theta


def unpack_members(net: MLP, theta: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per-member weights ``W_l (B, out, in)`` and biases ``b_l (B, out)`` of ``theta (B, N)``.

    ``theta`` rows are parameter vectors in MATLAB ``getwb`` order (per layer: bias, then the
    weight matrix column-major), as :attr:`agvtrack.nn.MLP.params`; the arrays are views.
    """
    wts, bs = layers.split(net.sizes, _check_theta(net, theta))
    return [w.transpose(0, 2, 1) for w in wts], bs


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
    xp = np.asarray(xp, dtype=float)
    return layers.forward(net.sizes, net._tf, _check_theta(net, theta), xp)[1][-1]


def jacobian_members(
    net: MLP, theta: np.ndarray, xp: np.ndarray, scale: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-member Jacobians of the processed outputs w.r.t. each member's parameters.

    :meth:`MLP.jacobian` with a leading member axis (the same routine). ``net``, ``theta`` and
    ``xp`` as :func:`forward_members`; ``scale (sizes[-1],)`` is a factor per output applied to
    the Jacobian (e.g. :meth:`MLP.output_scale`), default ones.

    Returns
    -------
    jac : ndarray, shape (B, P·M, n_params)
        Row ``p·M + m`` holds ``∂(scale_m·y_{p,m})/∂θ`` (as :meth:`agvtrack.nn.MLP.jacobian`).
    y : ndarray, shape (B, P, M)
        The outputs.
    """
    xp = np.asarray(xp, dtype=float)
    return layers.jacobian(net.sizes, net._tf, _check_theta(net, theta), xp, scale)
