"""The two trained networks printed in the paper (Section 5), as constants.

Both are 2-layer MATLAB networks: ``y = f2(LW·f1(IW·x + b1) + b2)`` with ``x`` the 3 inputs of
the FOPID-derived controller data. The paper does not print the ``mapminmax`` settings its
MATLAB networks used, so :func:`orientation_net` and :func:`velocity_net` apply the weights to
the values given (processed units) unless settings are supplied.

Transcription notes
-------------------
* Orientation net (#1), 3-7-1, ``tansig`` hidden, ``purelin`` output. Its ``weights2`` is
  printed as two ragged rows "−9.1761 0.0020 −3.3567 0.0024 / −6.9362 0.0016 −1.7127": seven
  numbers, read here as the seven hidden-to-output weights in printed order.
* Velocity net (#2), 3-10-1, ``purelin`` hidden, ``tansig`` output. Its ``weights2`` is printed
  as two rows of five: the ten hidden-to-output weights in printed order. Its input weights
  have an all-zero middle column, so the second input has no effect on the output. A MATLAB
  weight stays exactly zero when the Nguyen–Widrow initialisation gives zero weights to a
  constant input and that input is identically 0 (its Jacobian column then vanishes), which
  suggests the second input was constant zero in the training data. With a ``purelin`` hidden
  layer the network reduces to ``tansig(c·x + d)`` for one row vector ``c`` and scalar ``d``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agvtrack.nn.network import MLP

__all__ = [
    "ORIENTATION_B1",
    "ORIENTATION_B2",
    "ORIENTATION_IW",
    "ORIENTATION_LW",
    "ORIENTATION_TRANSFER",
    "VELOCITY_B1",
    "VELOCITY_B2",
    "VELOCITY_IW",
    "VELOCITY_LW",
    "VELOCITY_TRANSFER",
    "orientation_net",
    "velocity_net",
]

ORIENTATION_IW = np.array(
    [
        [-0.1057, -0.085, -0.1008],
        [2.0921, -0.1116, 0.0255],
        [-0.1352, -0.1311, -0.1392],
        [-0.4273, 0.5521, -1.0398],
        [-0.1101, -0.1114, -0.1095],
        [-0.9518, 1.0621, 1.1808],
        [-0.4648, -0.4036, -0.4663],
    ]
)
ORIENTATION_B1 = np.array([1.6743, 4.8324, 0.4940, 0.3517, -0.6441, 1.4443, -4.4652])
ORIENTATION_LW = np.array([[-9.1761, 0.0020, -3.3567, 0.0024, -6.9362, 0.0016, -1.7127]])
ORIENTATION_B2 = np.array([4.4342])
ORIENTATION_TRANSFER = ("tansig", "purelin")

VELOCITY_IW = np.array(
    [
        [-0.0585, 0.0, -2.666],
        [0.6865, 0.0, 1.8055],
        [-2.0203, 0.0, 2.8419],
        [0.0777, 0.0, 0.1210],
        [-0.0607, 0.0, -0.9775],
        [-0.8962, 0.0, -2.0130],
        [-1.4326, 0.0, 0.4341],
        [-1.199, 0.0, -1.1419],
        [0.0095, 0.0, 0.0396],
        [-3.866, 0.0, -3.9976],
    ]
)
VELOCITY_B1 = np.array([4.808, 3.134, 7.407, -5.789, -3.565, -3.179, -3.458, -2.550, 0.427, 7.531])
VELOCITY_LW = np.array(
    [[-15.55, -1.676, -18.58, 36.65, 9.25, -14.34, -16.79, -13.26, 13.39, -15.40]]
)
VELOCITY_B2 = np.array([2.405])
VELOCITY_TRANSFER = ("purelin", "tansig")


#: ``(IW, b1, LW, b2, transfer)`` of each network, the arguments of :meth:`MLP.from_matlab`.
_ORIENTATION = (
    ORIENTATION_IW,
    ORIENTATION_B1,
    ORIENTATION_LW,
    ORIENTATION_B2,
    ORIENTATION_TRANSFER,
)
_VELOCITY = (VELOCITY_IW, VELOCITY_B1, VELOCITY_LW, VELOCITY_B2, VELOCITY_TRANSFER)


def orientation_net(input_settings: Any = None, output_settings: Any = None) -> MLP:
    """The paper's orientation network #1 (3-7-1, tansig/purelin) as an :class:`MLP`."""
    return MLP.from_matlab(
        *_ORIENTATION, input_settings=input_settings, output_settings=output_settings
    )


def velocity_net(input_settings: Any = None, output_settings: Any = None) -> MLP:
    """The paper's velocity network #2 (3-10-1, purelin/tansig) as an :class:`MLP`."""
    return MLP.from_matlab(
        *_VELOCITY, input_settings=input_settings, output_settings=output_settings
    )
