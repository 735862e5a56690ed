"""Small readers of the public law descriptors shared by the exporters.

Every exporter reads a controller through its public law (``channel.law(dt)``, a
:class:`~agvtrack.control.base.PIDLaw`; ``controller.law()``; :meth:`Vehicle.constants`);
the helpers below turn those descriptors into the scalars and matrices the generated code needs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agvtrack.errors import ConfigError

__all__ = [
    "channel_law",
    "controller_law",
    "deployed_law",
    "is_twist",
    "scalar",
    "sos_state_space",
    "steady_twist_parts",
]


def scalar(field_name: str, value: Any) -> float:
    """``value`` as one float; a ConfigError naming ``field_name`` for per-member arrays."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size != 1:
        raise ConfigError(field_name, f"array of shape {np.shape(value)}", "one scalar value")
    return float(arr[0])


def channel_law(channel: Any, field_name: str, dt: float) -> Any:
    """The :class:`~agvtrack.control.base.PIDLaw` of a PID/FOPID channel (or of ``"fopid"``
    features) at the sampling period ``dt`` [s], its error re-labelled with ``field_name``."""
    try:
        return channel.law(dt)
    except ConfigError as exc:
        field = exc.field.split(".", 1)[-1]
        raise ConfigError(f"{field_name}.{field}", exc.value, exc.allowed) from None


def sos_state_space(op: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """``(A, B, C, D)`` of the state-space form a :class:`SOSFilter` steps with, from its
    public ``sos`` sections (the cascade of transposed direct form II sections)."""
    from agvtrack.fractional.discrete import _cascade_state_space

    sos = np.asarray(op.sos, dtype=float)
    if sos.ndim != 2:
        raise ConfigError("export", "per-member filters", "one filter shared by the batch")
    a, b, c, d = _cascade_state_space(sos)
    return np.asarray(a, float), np.asarray(b, float), np.asarray(c, float), float(d)


def single_lqr_tables(controller: Any, artefact: str) -> tuple[Any, np.ndarray]:
    """The LQR's law and its one design's gain tables, forward and reversing, for an export.

    Returns ``(law, table)`` with ``table`` of shape ``(2, n_v, n_w, 2, n)``: direction 0 for
    ``v_r >= 0``, 1 (read at ``|v_r|``) for ``v_r < 0``; ``n = 5`` errors for the voltage
    design, 3 (the pose errors) for the kinematic design of a twist-output LQR.

    Raises
    ------
    ConfigError
        For a model with armature inductance (7 error states) or per-member designs, naming
        ``artefact`` (``"C"``, ``"ONNX"``).
    """
    law = controller_law(controller)
    if not is_twist(controller) and law.n_errors != 5:  # a twist's design: 3 pose errors
        raise ConfigError(
            "controller.vehicle_params",
            "armature inductance (7 error states)",
            f"a model without inductance (5 error states) for the {artefact} export",
        )
    if np.unique(law.member_index).size != 1:
        raise ConfigError("controller", "per-member weights", "one design for the batch")
    member = int(law.member_index[0])
    table = np.stack(
        (
            np.asarray(law.gain_table, float)[member],
            np.asarray(law.reverse_gain_table, float)[member],
        )
    )
    return law, table


def deployed_law(controller: Any) -> Any:
    """What an export of ``controller`` writes: a :class:`~agvtrack.control.twist.TwistDrive`'s
    twist law (its ``planner``: the wheel-speed loop below it is the base's, not exported), any
    other controller itself."""
    from agvtrack.control.twist import TwistDrive

    return controller.planner if isinstance(controller, TwistDrive) else controller


def is_twist(controller: Any) -> bool:
    """Whether ``controller`` commands a body twist ``[v, ω]`` (``output="twist"``)."""
    return getattr(controller, "output", "voltage") == "twist"


def controller_law(controller: Any) -> Any:
    """``controller.law()`` (a twist-output controller's through
    :func:`agvtrack.control.twist.twist_law`); a ConfigError for a controller whose law needs a
    reset first (the LQR builds its gain tables at ``reset``)."""
    from agvtrack.control.twist import twist_law

    try:
        return twist_law(controller) if is_twist(controller) else controller.law()
    except RuntimeError:
        raise ConfigError(
            "controller",
            f"{type(controller).__name__} before reset",
            "a controller after reset(batch_size) (its law is built there)",
        ) from None


def steady_twist_parts(controller: Any) -> tuple[Any, Any] | None:
    """``(law, map)`` of a :class:`~agvtrack.control.twist.SteadyStateTwist`: the voltage law
    inside it and the :class:`~agvtrack.control.twist.SteadyTwistMap` its voltages go through
    (the artefact writes both); ``None`` for any other controller."""
    from agvtrack.control.twist import SteadyStateTwist

    if not isinstance(controller, SteadyStateTwist):
        return None
    return controller.law, controller.steady_map
