"""What the model-based baselines (LQR, pure pursuit, NMPC) share: model, inputs, checks, torque.

Each of :class:`~agvtrack.control.lqr.LQRController`,
:class:`~agvtrack.control.pure_pursuit.PurePursuitController` and
:class:`~agvtrack.control.mpc.NMPCController` holds one scalar plant model, takes parameters
that may be one number or one value per batch member, checks them against the batch at
:meth:`reset`, and describes itself by the same ``config`` fields. That construction lives in
:class:`ModelBasedController`; the inverse dynamics through the motors (computed torque) lives
in :func:`computed_torques`.
"""

from __future__ import annotations

import inspect
from collections.abc import Collection, Mapping
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control.base import (
    Controller,
    Observation,
    check_batch,
    check_sample_time,
    check_voltage_limit,
    plain,
)
from agvtrack.errors import ConfigError
from agvtrack.trajectory import ReferenceSample
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "ModelBasedController",
    "as_model",
    "computed_torques",
    "per_member_parameter",
    "reference_fields",
]


def as_model(
    vehicle_params: VehicleParams | Vehicle | None, where: str, *, per_member: bool = False
) -> Vehicle:
    """The controller's plant model as a :class:`Vehicle` (with scalar parameters).

    Parameters
    ----------
    vehicle_params : VehicleParams or Vehicle, optional
        The model (``None``: the defaults, Tables 1 and 2).
    where : str
        Field name for the error message.
    per_member : bool
        Accept array-valued parameters (one model per batch member).

    Raises
    ------
    ConfigError
        For anything but ``None``, a :class:`VehicleParams` or a :class:`Vehicle`, or, unless
        ``per_member``, for array-valued parameters.
    """
    if isinstance(vehicle_params, Vehicle):
        vehicle = vehicle_params
    elif vehicle_params is None or isinstance(vehicle_params, VehicleParams):
        vehicle = Vehicle(vehicle_params)
    else:
        raise ConfigError(where, type(vehicle_params).__name__, "VehicleParams or Vehicle")
    if vehicle.params.is_batched and not per_member:
        raise ConfigError(
            where, "parameters with array values", "scalar parameters (one model per controller)"
        )
    return vehicle


def reference_fields(ref: ReferenceSample, batch: int) -> tuple[np.ndarray, ...]:
    """``x, y, θ, v, ω, v̇, ω̇`` of a reference sample broadcast to shape ``(batch,)``.

    The fields may be scalars (one reference for the batch) or arrays of shape ``(batch,)``
    (one reference per member).
    """
    names = ("x", "y", "theta", "v", "omega", "dv", "domega")
    return tuple(np.broadcast_to(np.asarray(getattr(ref, f), float), (batch,)) for f in names)


def per_member_parameter(
    name: str, value: ArrayLike, *, positive: bool = False
) -> float | np.ndarray:
    """A gain or weight: one finite number, or a 1-D array of them (one per batch member).

    Parameters
    ----------
    name : str
        Field name for the error message (``"controller.q_along"``).
    value : array_like
        The value (its unit is the parameter's).
    positive : bool
        Require ``> 0`` (else ``>= 0``).

    Returns
    -------
    float or ndarray of shape (B,)
        A float for a scalar, else a copy of the array.

    Raises
    ------
    ConfigError
        For an empty or more than 1-D array, a non-finite value or one below the bound.
    """
    rule = "> 0" if positive else ">= 0"
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):  # a string where a number belongs
        raise ConfigError(
            name, value, f"a finite number {rule} (or a 1-D array of them, one per member)"
        ) from None
    bad = not np.all(np.isfinite(arr)) or np.any(arr <= 0 if positive else arr < 0)
    if arr.ndim > 1 or arr.size == 0 or bad:
        raise ConfigError(
            name, value, f"a finite number {rule} (or a 1-D array of them, one per member)"
        )
    return float(arr) if arr.ndim == 0 else arr.copy()


def computed_torques(vehicle: Vehicle, state: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Wheel torques that give the model the accelerations ``accel`` at ``state``.

    Inverse dynamics ``τ = B̄⁻¹ [M̄ a + C̄(q) q + F̄ q]`` with ``q = [v, ω]`` of ``state`` and
    the reduced matrices of :class:`~agvtrack.vehicle.Vehicle` (``mass_matrix``,
    ``coriolis_matrix``, ``friction_matrix``, ``input_matrix``).

    Parameters
    ----------
    vehicle : Vehicle
        Model with scalar parameters, or with one value per batch member.
    state : ndarray, shape (..., n_states)
        State ``[x, y, θ, v, ω, ...]``; only ``v`` [m/s] and ``ω`` [rad/s] enter.
    accel : ndarray, shape (..., 2)
        Wanted ``[v̇, ω̇]`` [m/s², rad/s²].

    Returns
    -------
    ndarray, shape (..., 2)
        ``[τ_R, τ_L]`` [N·m] at the wheels.
    """
    q = state[..., 3:5]
    generalized = (
        np.einsum("...ij,...j->...i", vehicle.mass_matrix(), accel)
        + np.einsum("...ij,...j->...i", vehicle.coriolis_matrix(state), q)
        + np.einsum("...ij,...j->...i", vehicle.friction_matrix(), q)
    )
    return np.einsum("...ij,...j->...i", np.linalg.inv(vehicle.input_matrix()), generalized)


class ModelBasedController(Controller):
    """A controller with one plant model and parameters that may be set per batch member.

    Subclasses define the class tables :attr:`DEFAULTS` and :attr:`TUNABLE` (and
    :attr:`PER_MEMBER` where it is not the names of :attr:`DEFAULTS`), call :meth:`_configure`
    in ``__init__``, :meth:`_start_batch` in ``reset`` and :meth:`_check_observation` in
    ``step``.
    """

    #: Default values of the per-member parameters (:meth:`default`; where a subclass gives
    #: none, its constructor's defaults of :attr:`PER_MEMBER`).
    DEFAULTS: ClassVar[dict[str, float]] = {}
    #: Tunable parameters: name -> (lower bound, upper bound, unit).
    TUNABLE: ClassVar[dict[str, tuple[float, float, str]]] = {}
    #: Names of the parameters that may be arrays of shape ``(B,)`` (where a subclass gives
    #: none, the names of :attr:`DEFAULTS`).
    PER_MEMBER: ClassVar[tuple[str, ...]] = ()
    #: Whether the model itself may have one value per member (array-valued parameters).
    MODEL_PER_MEMBER: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if not cls.PER_MEMBER:
            cls.PER_MEMBER = tuple(cls.DEFAULTS)
        if not cls.DEFAULTS:
            signature = inspect.signature(cls.__init__).parameters
            cls.DEFAULTS = {
                name: signature[name].default
                for name in cls.PER_MEMBER
                if name in signature and signature[name].default is not inspect.Parameter.empty
            }

    vehicle: Vehicle
    voltage_limit: float | None
    _batch: int | None

    def _configure(
        self,
        vehicle_params: VehicleParams | Vehicle | None,
        parameters: Mapping[str, Any],
        *,
        positive: Collection[str] = (),
        **settings: Any,
    ) -> None:
        """Set and check the model, the :attr:`PER_MEMBER` parameters, sampling and limit.

        Parameters
        ----------
        vehicle_params : VehicleParams or Vehicle, optional
            The model (:func:`as_model`).
        parameters : mapping
            At least one value per name of :attr:`PER_MEMBER` (the ``__init__`` locals), and
            ``sample_time``, ``voltage_limit`` and ``name`` where ``settings`` does not give
            them.
        positive : collection of str
            The per-member parameters that must be ``> 0`` (the others ``>= 0``).
        **settings
            ``sample_time`` (sampling period [s], finite and > 0), ``voltage_limit`` (output
            limit [V], > 0, or ``None``) and ``name`` (label in results).
        """
        names = ("sample_time", "voltage_limit", "name")
        settings = {k: parameters[k] for k in names if k not in settings} | settings
        self.vehicle = as_model(
            vehicle_params, "controller.vehicle_params", per_member=self.MODEL_PER_MEMBER
        )
        for pname in self.PER_MEMBER:
            value = per_member_parameter(
                f"controller.{pname}", parameters[pname], positive=pname in positive
            )
            setattr(self, pname, value)
        self.sample_time = check_sample_time(settings["sample_time"])
        self.voltage_limit = check_voltage_limit(settings["voltage_limit"])
        self.name = settings["name"]
        self._batch = None

    def _start_batch(self, batch_size: int) -> int:
        """Check the batch size and the array parameters against it; remember and return it."""
        b = check_batch(batch_size, {f"controller.{p}": getattr(self, p) for p in self.PER_MEMBER})
        self._batch = b
        return b

    def _check_observation(self, obs: Observation) -> None:
        """Raise if :meth:`reset` has not run or the observation has another batch size."""
        if self._batch is None:
            raise RuntimeError(f"{type(self).__name__}.step called before reset(batch_size)")
        if obs.state.shape[0] != self._batch:
            raise ValueError(
                f"obs.state: expected {self._batch} batch members, got shape {obs.state.shape}"
            )

    @classmethod
    def default(cls, vehicle_params: VehicleParams | Vehicle | None = None, **kwargs: Any) -> Self:
        """The default design (:data:`DEFAULTS`, not tuned yet)."""
        return cls(vehicle_params, **{**cls.DEFAULTS, **kwargs})

    def config(self) -> dict[str, Any]:
        """Name, type, the per-member parameters (lists where set per member), sampling, limit."""
        out: dict[str, Any] = {"name": self.name, "type": type(self).__name__}
        out |= {pname: plain(getattr(self, pname)) for pname in self.PER_MEMBER}
        return out | {"sample_time": self.sample_time, "voltage_limit": self.voltage_limit}
