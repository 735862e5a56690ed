"""The simulator's plant over one controller sample, compiled, for code that steps the loop itself.

:func:`agvtrack.sim.simulate` runs the whole closed loop in one compiled call. A caller that
decides the voltages itself between samples (a reinforcement-learning environment, a policy in
Python) needs the plant alone: :func:`plant_sample` advances a batch of vehicles over one
controller sample with the simulator's own compiled RK4 step (``_rk4`` on ``_derivative`` in
:mod:`agvtrack.sim._loops`, the functions the closed loops call), the voltages held (zero-order
hold), clipped to the voltage limit, and a member whose state leaves the state bound frozen at
its last good state, as ``simulate(..., on_divergence="flag")`` freezes it.

The arithmetic is the closed loops', so it is :meth:`~agvtrack.vehicle.Vehicle.derivative`'s
association of the operations: one vehicle with scalar parameters takes the single-vehicle
association (plant row flag 1.0), a batch the batch one (see :func:`plant_rows`). The states
equal those of the NumPy step on ``Vehicle.derivative`` bit for bit
(``tests/env/test_env_plant.py``), and the environments built on it reproduce ``simulate``'s
trajectories bit for bit (``tests/env/test_env_agreement.py``, ``tests/env/test_env_vector.py``).

Importing this module loads numba (and compiles nothing: the first call compiles, and the
machine code is cached on disk with the closed loops').
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agvtrack.sim._loops import plant_sample
from agvtrack.sim.kernels import plant_constants
from agvtrack.vehicle import Vehicle

__all__ = ["member_row", "plant_rows", "plant_sample"]

#: Columns of a row of :func:`plant_rows` (the layout of ``plant_constants``).
PLANT_COLUMNS = 17
#: The column that selects the single-vehicle association of the derivative.
SINGLE_VEHICLE_COLUMN = 16


def plant_rows(vehicles: Vehicle | Sequence[Vehicle], batch: int | None = None) -> np.ndarray:
    """The ``plant`` argument of :func:`plant_sample`: one row, or one row per vehicle.

    Parameters
    ----------
    vehicles : Vehicle or sequence of Vehicle
        One plant for every member (its parameters numbers or ``(B,)`` arrays), or one
        scalar-parameter vehicle per member.
    batch : int, optional
        Number of members ``B`` (with a single vehicle; the sequence's length otherwise). The
        single-vehicle association of the derivative is taken when ``B == 1`` and the
        parameters are scalars, as :meth:`Vehicle.derivative` takes it.

    Returns
    -------
    ndarray, shape (1 or B, 17)
        The rows of :func:`agvtrack.sim.kernels.plant_constants`.
    """
    if isinstance(vehicles, Vehicle):
        return plant_constants(vehicles, 1 if batch is None else batch)
    count = len(vehicles)
    rows = np.empty((count, PLANT_COLUMNS))
    for i, vehicle in enumerate(vehicles):
        rows[i] = member_row(vehicle, single=count == 1)
    return rows


def member_row(vehicle: Vehicle, single: bool) -> np.ndarray:
    """One member's row of :func:`plant_rows` for a vehicle with scalar parameters.

    ``single`` selects the single-vehicle association (a batch of one vehicle with scalar
    parameters); a member of a larger batch takes the batch association, so that its row
    equals its row of ``plant_constants`` for the whole batch (the coefficients are elementwise
    arithmetic, the same bits for a number as for an array).
    """
    row = plant_constants(vehicle, 1)[0]
    row[SINGLE_VEHICLE_COLUMN] = 1.0 if single and vehicle.constants().single_vehicle else 0.0
    return row
