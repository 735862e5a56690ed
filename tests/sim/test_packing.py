"""The packers' row builder: numbers, 0-d arrays and (B,) arrays give the same rows."""

from __future__ import annotations

import numpy as np

from agvtrack.sim.kernels import model_constants, packed_rows
from agvtrack.vehicle import Vehicle, VehicleParams


def test_zero_d_arrays_pack_as_their_numbers():
    columns = model_constants(Vehicle())
    assert any(isinstance(c, np.ndarray) and c.ndim == 0 for c in columns)
    numbers = [float(c) for c in columns]
    packed = packed_rows([1.5, *columns], batch=4)
    assert packed.shape == (1, 1 + len(columns))
    assert packed.tobytes() == packed_rows([1.5, *numbers], batch=4).tobytes()


def test_a_per_member_column_gives_one_row_per_member():
    masses = np.array([18.0, 20.0, 22.0])
    columns = model_constants(Vehicle(VehicleParams(mass=masses)))
    packed = packed_rows([0.0, *columns], batch=3)
    assert packed.shape == (3, 1 + len(columns))
    for member in range(3):
        alone = model_constants(Vehicle(VehicleParams(mass=float(masses[member]))))
        row = packed_rows([0.0, *alone], batch=1)[0]
        np.testing.assert_array_equal(packed[member], row)
