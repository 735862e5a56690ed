"""The differential-drive AGV plant: parameters, kinematics, reduced dynamics and DC motors.

The model is the reduced (Fierro & Lewis) form of the Lagrangian dynamics of a differential-drive
vehicle whose two rear wheels are driven by armature-controlled DC motors. Coordinates:

* ``(x, y)`` [m] is P0, the midpoint of the driven (rear) axle, ``theta`` [rad] the heading;
* ``v`` [m/s] is the forward speed of P0 and ``omega`` [rad/s] the yaw rate;
* the centre of mass lies ``com_offset`` = ``a`` [m] ahead of P0 on the body x-axis;
* the driven wheels sit at ``+-L`` from P0 (``L`` is the *half-track*, wheel separation ``2L``).

Equations (``L`` is :attr:`VehicleParams.effective_half_track`)::

    x' = v cos(theta),   y' = v sin(theta),   theta' = omega
    phi_R' = (v + L omega) / r,   phi_L' = (v - L omega) / r           (wheel speeds)
    Mbar [v', omega']^T + Cbar [v, omega]^T + D [v, omega]^T = Bbar [tau_R, tau_L]^T
    Mbar = diag(m + 2 N^2 J_m / r^2,  I_c + m a^2 + 2 N^2 J_m L^2 / r^2)
    Cbar = [[0, -m a omega], [m a omega, 0]],   D = diag(d11, d22),
    Bbar = (1/r) [[1, 1], [L, -L]]
    tau = N k_m i - N^2 b_m phi' - T_L                              (torque at each wheel)
    i = (E - k_b N phi') / R_a                      if L_a = 0 (algebraic)
    L_a i' = E - R_a i - k_b N phi'                  if L_a > 0 (currents join the state)

The paper's Table 2 (``L_a = J_m = b_m = 0``, ``N = 1``) is the default special case. See
``docs/vehicle.md`` for the derivation and for every place where this model departs from the
paper's text.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agvtrack._validate import number_or_array
from agvtrack.errors import ConfigError

__all__ = ["VehicleParams", "Vehicle", "VehicleConstants", "TRACK_READINGS"]

Array = NDArray[np.float64]

TRACK_READINGS = ("half", "full")

# field name -> (constraint, unit); constraint is "pos" (> 0), "nonneg" (>= 0) or "any" (finite)
_NUMERIC_FIELDS: dict[str, tuple[str, str]] = {
    "wheel_radius": ("pos", "m"),
    "half_track": ("pos", "m"),
    "com_offset": ("any", "m"),
    "mass": ("pos", "kg"),
    "inertia": ("pos", "kg m^2"),
    "friction_linear": ("nonneg", "N s/m"),
    "friction_angular": ("nonneg", "N m s"),
    "armature_resistance": ("pos", "ohm"),
    "armature_inductance": ("nonneg", "H"),
    "rotor_inertia": ("nonneg", "kg m^2"),
    "motor_friction": ("nonneg", "N m s"),
    "torque_constant": ("pos", "N m/A"),
    "backemf_constant": ("pos", "V s/rad"),
    "gear_ratio": ("pos", "motor speed / wheel speed"),
}


def _check_number(name: str, value: Any) -> float | NDArray[np.float64]:
    """Validate one numeric field by its rule and unit in :data:`_NUMERIC_FIELDS`."""
    rule, unit = _NUMERIC_FIELDS[name]
    return number_or_array(f"vehicle.{name}", value, rule, unit)


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the AGV and its two DC drive motors.

    Defaults are the paper's Tables 1 and 2. Every numeric field may also be a NumPy array
    broadcastable to the batch shape of the states it is used with (parameter studies); it is
    validated elementwise and stored read-only.

    Parameters
    ----------
    wheel_radius : float
        ``r`` [m], > 0.
    half_track : float
        ``L`` [m], > 0: distance from each driven wheel to P0 (wheel separation ``2L``). With
        ``track_reading="full"`` the value is read as the full wheel separation instead.
    com_offset : float
        ``a`` [m], any sign: centre of mass ahead of the axle midpoint P0.
    mass : float
        ``m`` [kg], > 0: total mass including wheels and motors.
    inertia : float
        ``I_c`` [kg m^2], > 0: yaw moment of inertia about the centre of mass.
    friction_linear : float
        ``d11`` [N s/m], >= 0: viscous friction on ``v`` (reduced coordinates).
    friction_angular : float
        ``d22`` [N m s], >= 0: viscous friction on ``omega`` (reduced coordinates).
    armature_resistance : float
        ``R_a`` [ohm], > 0.
    armature_inductance : float
        ``L_a`` [H], >= 0. ``> 0`` adds the two armature currents to the state.
    rotor_inertia : float
        ``J_m`` [kg m^2], >= 0: motor rotor inertia, reflected to the wheel as ``N^2 J_m``.
    motor_friction : float
        ``b_m`` [N m s], >= 0: motor viscous friction, reflected to the wheel as ``N^2 b_m``.
    torque_constant : float
        ``k_m`` [N m/A], > 0.
    backemf_constant : float
        ``k_b`` [V s/rad], > 0 (equal to ``k_m`` for a physical motor in SI units).
    gear_ratio : float
        ``N`` [-], > 0: motor speed / wheel speed.
    track_reading : {"half", "full"}
        ``"half"`` (consistent physics, the default) or ``"full"`` (the paper's eq. 3 read
        literally: ``half_track`` is the full wheel separation, the effective half-track is
        ``half_track / 2``).
    """

    wheel_radius: float = 0.1
    half_track: float = 0.6
    com_offset: float = 0.25
    mass: float = 20.0
    inertia: float = 4.0
    friction_linear: float = 10.0
    friction_angular: float = 10.0
    armature_resistance: float = 8.0
    armature_inductance: float = 0.0
    rotor_inertia: float = 0.0
    motor_friction: float = 0.0
    torque_constant: float = 0.35
    backemf_constant: float = 0.35
    gear_ratio: float = 1.0
    track_reading: str = "half"

    def __post_init__(self) -> None:
        for name in _NUMERIC_FIELDS:
            object.__setattr__(self, name, _check_number(name, getattr(self, name)))
        if not isinstance(self.track_reading, str) or self.track_reading not in TRACK_READINGS:
            raise ConfigError(
                "vehicle.track_reading",
                self.track_reading,
                "one of 'half' (L is the half-track) or 'full' (paper eq. 3: L is the full track)",
            )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, VehicleParams):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name))
            if f.name in _NUMERIC_FIELDS
            else getattr(self, f.name) == getattr(other, f.name)
            for f in dataclasses.fields(self)
        )

    @property
    def effective_half_track(self) -> float | NDArray[np.float64]:
        """Wheel-to-P0 distance used by the kinematics and ``Bbar`` [m].

        ``half_track`` for ``track_reading="half"``, ``half_track / 2`` for ``"full"``.
        """
        if self.track_reading == "full":
            return self.half_track / 2.0
        return self.half_track

    @property
    def is_batched(self) -> bool:
        """True if any numeric field is an array."""
        return any(isinstance(getattr(self, name), np.ndarray) for name in _NUMERIC_FIELDS)

    def replace(self, **changes: Any) -> VehicleParams:
        """Return a copy with some fields changed (validated again).

        Raises
        ------
        ConfigError
            For an unknown field name or an invalid value.
        """
        names = [f.name for f in dataclasses.fields(self)]
        for key, value in changes.items():
            if key not in names:
                raise ConfigError(f"vehicle.{key}", value, f"one of the fields {', '.join(names)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dictionary of the fields (arrays become nested lists), JSON-ready."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VehicleParams:
        """Build from a dictionary such as :meth:`to_dict` returns; missing fields take defaults.

        Raises
        ------
        ConfigError
            For an unknown key or an invalid value.
        """
        if not isinstance(d, dict):
            raise ConfigError("vehicle", d, "a mapping of VehicleParams fields")
        names = [f.name for f in dataclasses.fields(cls)]
        for key, value in d.items():
            if key not in names:
                raise ConfigError(f"vehicle.{key}", value, f"one of the fields {', '.join(names)}")
        return cls(**d)


def _as_float_array(a: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(a)
    if arr.dtype != np.float64:
        arr = arr.astype(np.float64)
    return arr


Coefficient = float | NDArray[np.float64]


@dataclass(frozen=True)
class VehicleConstants:
    """The coefficients of the plant's equations (:meth:`Vehicle.constants`), numbers or (B,)
    arrays, as :class:`Vehicle` evaluates them.

    With ``v`` [m/s], ``ω`` [rad/s], voltages or currents ``u_R, u_L`` and load torques
    ``T_R, T_L`` [N·m]::

        v' = coriolis_v ω² − damping_v v + input_v (u_R + u_L) − load_v (T_R + T_L)
        ω' = −coriolis_w ω v − damping_w ω + input_w (u_R − u_L) − load_w (T_R − T_L)

    ``u`` are the voltages [V] without armature inductance, the currents [A] with it; then
    ``i' = inv_inductance E − resistance_over_inductance i − backemf_v v ∓ backemf_w ω``
    (zero without inductance).

    Attributes
    ----------
    coriolis_v, coriolis_w : float or ndarray
        ``m a / m̄₁₁`` [m] and ``m a / m̄₂₂`` [1/m] (the centre-of-mass offset coupling).
    load_v, load_w : float or ndarray
        Acceleration per wheel load torque [1/(kg·m)] and [1/(kg·m²)].
    input_v, input_w : float or ndarray
        Acceleration per volt (or per ampere with inductance).
    damping_v, damping_w : float or ndarray
        Linear and angular damping [1/s].
    inv_inductance, resistance_over_inductance, backemf_v, backemf_w : float or ndarray
        ``1/L_a`` [1/H], ``R_a/L_a`` [1/s], ``N k_b/(r L_a)``, ``N k_b L/(r L_a)``; 0.0 without
        inductance.
    half_track : float or ndarray
        ``L`` [m], the effective half track.
    inv_wheel_radius : float or ndarray
        ``1/r`` [1/m].
    torque_per_ampere : float or ndarray
        ``N k_m`` [N·m/A] at the wheel.
    backemf_per_wheel_speed : float or ndarray
        ``N k_b`` [V·s/rad].
    reflected_motor_friction : float or ndarray
        ``N² b_m`` [N·m·s].
    armature_resistance : float or ndarray
        ``R_a`` [Ω].
    coriolis_mass : float or ndarray
        ``m a`` [kg·m].
    single_vehicle : bool
        Scalar parameters: :meth:`Vehicle.derivative` takes its single-vehicle path (another
        association of the same arithmetic) for one state.
    """

    coriolis_v: Coefficient
    coriolis_w: Coefficient
    load_v: Coefficient
    load_w: Coefficient
    input_v: Coefficient
    input_w: Coefficient
    damping_v: Coefficient
    damping_w: Coefficient
    inv_inductance: Coefficient
    resistance_over_inductance: Coefficient
    backemf_v: Coefficient
    backemf_w: Coefficient
    half_track: Coefficient
    inv_wheel_radius: Coefficient
    torque_per_ampere: Coefficient
    backemf_per_wheel_speed: Coefficient
    reflected_motor_friction: Coefficient
    armature_resistance: Coefficient
    coriolis_mass: Coefficient
    single_vehicle: bool


class Vehicle:
    """The AGV plant: state derivative, motor currents and torques, steady-state inverses.

    Parameters
    ----------
    params : VehicleParams, optional
        Physical parameters; the paper's Tables 1-2 by default.

    Attributes
    ----------
    params : VehicleParams
    n_states : int
        5 (``[x, y, theta, v, omega]``) when ``armature_inductance == 0`` everywhere, 7
        (``[..., i_R, i_L]``) otherwise. With array-valued inductance either all elements are
        zero or all are positive.

    Notes
    -----
    Arrays are batch-first: states ``(..., n_states)``, voltages ``(..., 2)`` ordered
    ``[E_R, E_L]`` [V], wheel quantities ``(..., 2)`` ordered right, left. Array-valued
    parameters broadcast against the batch shape ``...``.
    """

    def __init__(self, params: VehicleParams | None = None) -> None:
        if params is None:
            params = VehicleParams()
        if not isinstance(params, VehicleParams):
            raise TypeError(f"params must be a VehicleParams, got {type(params).__name__}")
        self.params = params
        p = params
        la = np.asarray(p.armature_inductance)
        if np.any(la > 0) and not np.all(la > 0):
            raise ConfigError(
                "vehicle.armature_inductance",
                p.armature_inductance,
                "all elements zero or all elements > 0 (the state size must be uniform)",
            )
        self.has_inductance = bool(np.all(la > 0))
        self.n_states = 7 if self.has_inductance else 5
        self._scalar = not p.is_batched
        self._param_shape = np.broadcast_shapes(
            *(np.shape(getattr(p, name)) for name in _NUMERIC_FIELDS)
        )

        try:
            with np.errstate(all="ignore"):
                r = p.wheel_radius
                L = p.effective_half_track
                n = p.gear_ratio
                m, a = p.mass, p.com_offset
                # reduced mass matrix entries including the reflected rotor inertia
                self._m11 = m + 2.0 * n * n * p.rotor_inertia / (r * r)
                self._m22 = p.inertia + m * a * a + 2.0 * n * n * p.rotor_inertia * L * L / (r * r)
                self._ma = m * a
                self._r = r
                self._L = L
                self._L_over_r = L / r
                self._inv_r = 1.0 / r
                self._n = n
                self._nkm = n * p.torque_constant  # wheel torque per ampere [N m/A]
                self._nkb = n * p.backemf_constant  # back-EMF per wheel speed [V s/rad]
                self._n2bm = n * n * p.motor_friction  # reflected motor friction [N m s]
                self._ra = p.armature_resistance

                # accelerations: v' = cv w^2 - dv v + gv (E_R + E_L) - tv (T_LR + T_LL)
                #                w' = -cw w v - dw w + gw (E_R - E_L) - tw (T_LR - T_LL)
                self._cv = self._ma / self._m11
                self._cw = self._ma / self._m22
                self._tv = 1.0 / (r * self._m11)
                self._tw = L / (r * self._m22)
                if self.has_inductance:
                    # torque from the current state: tau = nkm i - n2bm phi'
                    damp = self._n2bm
                    self._gv = self._nkm / (r * self._m11)  # per ampere (i_R + i_L)
                    self._gw = self._nkm * L / (r * self._m22)  # per ampere (i_R - i_L)
                    la = p.armature_inductance
                    self._inv_la = 1.0 / la
                    self._ra_la = p.armature_resistance / la
                    self._kv_la = self._nkb / (r * la)  # back-EMF per v, over L_a
                    self._kw_la = self._nkb * L / (r * la)  # back-EMF per omega, over L_a
                else:
                    # tau = (nkm/R_a) E - (nkm nkb / R_a + n2bm) phi'
                    damp = self._nkm * self._nkb / p.armature_resistance + self._n2bm
                    self._gv = self._nkm / (p.armature_resistance * r * self._m11)  # per volt
                    self._gw = self._nkm * L / (p.armature_resistance * r * self._m22)
                # wheel-side damping `damp` [N m s] acts on phi' = (v +- L w)/r
                self._dv = (p.friction_linear + 2.0 * damp / (r * r)) / self._m11
                self._dw = (p.friction_angular + 2.0 * damp * L * L / (r * r)) / self._m22
        except (ZeroDivisionError, OverflowError):
            finite = False
        else:
            names = ("_cv", "_cw", "_tv", "_tw", "_gv", "_gw", "_dv", "_dw")
            finite = all(np.all(np.isfinite(getattr(self, k))) for k in names)
        if not finite:
            raise ConfigError(
                "vehicle",
                "parameters whose model coefficients overflow or divide by zero",
                "physically scaled values (e.g. wheel_radius = 1e-300 m makes 1/r^2 overflow)",
            )
        if self._scalar:
            names = ("_cv", "_cw", "_tv", "_tw", "_gv", "_gw", "_dv", "_dw")
            if self.has_inductance:
                names += ("_inv_la", "_ra_la", "_kv_la", "_kw_la")
            self._consts = tuple(float(getattr(self, k)) for k in names)

    def constants(self) -> VehicleConstants:
        """The coefficients of the equations of motion, as this object evaluates them."""
        inductance = (
            (self._inv_la, self._ra_la, self._kv_la, self._kw_la)
            if self.has_inductance
            else (0.0, 0.0, 0.0, 0.0)
        )
        return VehicleConstants(
            self._cv, self._cw, self._tv, self._tw, self._gv, self._gw, self._dv, self._dw,
            *inductance,
            self._L, self._inv_r, self._nkm, self._nkb, self._n2bm, self._ra, self._ma,
            self._scalar,
        )  # fmt: skip

    def __repr__(self) -> str:
        return f"Vehicle(n_states={self.n_states}, params={self.params!r})"

    # ------------------------------------------------------------------ dynamics
    def derivative(
        self, state: ArrayLike, voltages: ArrayLike, load_torque: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Time derivative of the state.

        Parameters
        ----------
        state : array_like, shape (..., n_states)
            ``[x, y, theta, v, omega]`` (+ ``[i_R, i_L]`` [A] with inductance).
        voltages : array_like, shape (..., 2)
            Armature voltages ``[E_R, E_L]`` [V], broadcastable to the state's batch shape.
        load_torque : array_like, shape (..., 2), optional
            Wheel-side load torques ``[T_LR, T_LL]`` [N m] opposing each wheel's drive torque.

        Returns
        -------
        ndarray, shape of ``state``
            ``[x', y', theta', v', omega']`` in m/s, m/s, rad/s, m/s^2, rad/s^2
            (+ ``[i_R', i_L']`` [A/s]).
        """
        state = _as_float_array(state)
        voltages = _as_float_array(voltages)
        n = self.n_states
        if state.shape[-1:] != (n,):
            raise ValueError(f"state must have last axis {n}, got shape {state.shape}")
        if voltages.shape[-1:] != (2,):
            raise ValueError(f"voltages must have last axis 2, got shape {voltages.shape}")
        if load_torque is not None:
            load_torque = _as_float_array(load_torque)
            if load_torque.shape[-1:] != (2,):
                raise ValueError(
                    f"load_torque must have last axis 2, got shape {load_torque.shape}"
                )
        if (
            self._scalar
            and state.size == n
            and voltages.size == 2
            and (load_torque is None or load_torque.size == 2)
        ):
            return self._derivative_single(state, voltages, load_torque)
        return self._derivative_batch(state, voltages, load_torque)

    def _derivative_single(self, state: Array, voltages: Array, load_torque: Array | None) -> Array:
        """One vehicle with scalar parameters: plain float arithmetic (no array overhead)."""
        s = state.ravel().tolist()
        e_r, e_l = voltages.ravel().tolist()
        th, v, w = s[2], s[3], s[4]
        if self.has_inductance:
            cv, cw, tv, tw, gv, gw, dv, dw, inv_la, ra_la, kv_la, kw_la = self._consts
            i_r, i_l = s[5], s[6]
            vd = cv * w * w - dv * v + gv * (i_r + i_l)
            wd = -cw * w * v - dw * w + gw * (i_r - i_l)
        else:
            cv, cw, tv, tw, gv, gw, dv, dw = self._consts
            vd = cv * w * w - dv * v + gv * (e_r + e_l)
            wd = -cw * w * v - dw * w + gw * (e_r - e_l)
        if load_torque is not None:
            t_r, t_l = load_torque.ravel().tolist()
            vd -= tv * (t_r + t_l)
            wd -= tw * (t_r - t_l)
        try:
            out = [v * math.cos(th), v * math.sin(th), w, vd, wd]
        except ValueError:  # infinite heading: let NumPy produce NaN like the batch path
            return self._derivative_batch(state, voltages, load_torque)
        if self.has_inductance:
            ev = kv_la * v
            ew = kw_la * w
            out.append(inv_la * e_r - ra_la * i_r - ev - ew)
            out.append(inv_la * e_l - ra_la * i_l - ev + ew)
        return np.array(out).reshape(state.shape)

    def _derivative_batch(self, state: Array, voltages: Array, load_torque: Array | None) -> Array:
        """Vectorised derivative over any batch shape (in-place ufuncs, no stacking)."""
        bshape = state.shape[:-1]
        if (
            voltages.shape[:-1] != bshape
            or not self._scalar
            or (load_torque is not None and load_torque.shape[:-1] != bshape)
        ):
            full = np.broadcast_shapes(
                bshape,
                voltages.shape[:-1],
                self._param_shape,
                () if load_torque is None else load_torque.shape[:-1],
            )
            if full != bshape:
                state = np.broadcast_to(state, full + state.shape[-1:])
        out = np.empty(state.shape)
        th = state[..., 2]
        v = state[..., 3]
        w = state[..., 4]
        e_r = voltages[..., 0]
        e_l = voltages[..., 1]
        xd = out[..., 0]
        yd = out[..., 1]
        vd = out[..., 3]
        wd = out[..., 4]
        np.cos(th, out=xd)
        xd *= v
        np.sin(th, out=yd)
        yd *= v
        out[..., 2] = w
        if self.has_inductance:
            i_r = state[..., 5]
            i_l = state[..., 6]
            np.add(i_r, i_l, out=vd)
            np.subtract(i_r, i_l, out=wd)
        else:
            np.add(e_r, e_l, out=vd)
            np.subtract(e_r, e_l, out=wd)
        vd *= self._gv
        wd *= self._gw
        tmp = w * w
        tmp *= self._cv
        vd += tmp
        np.multiply(v, self._dv, out=tmp)
        vd -= tmp
        np.multiply(w, v, out=tmp)
        tmp *= self._cw
        wd -= tmp
        np.multiply(w, self._dw, out=tmp)
        wd -= tmp
        if load_torque is not None:
            t_r = load_torque[..., 0]
            t_l = load_torque[..., 1]
            vd -= (t_r + t_l) * self._tv
            wd -= (t_r - t_l) * self._tw
        if self.has_inductance:
            ird = out[..., 5]
            ild = out[..., 6]
            ev = v * self._kv_la
            ew = w * self._kw_la
            np.multiply(e_r, self._inv_la, out=ird)
            ird -= i_r * self._ra_la
            ird -= ev
            ird -= ew
            np.multiply(e_l, self._inv_la, out=ild)
            ild -= i_l * self._ra_la
            ild -= ev
            ild += ew
        return out

    # ------------------------------------------------------------------ algebraic outputs
    def _check_state(self, state: ArrayLike) -> NDArray[np.float64]:
        state = _as_float_array(state)
        if state.shape[-1:] != (self.n_states,):
            raise ValueError(f"state must have last axis {self.n_states}, got shape {state.shape}")
        return state

    @staticmethod
    def _check_pair(name: str, value: ArrayLike) -> NDArray[np.float64]:
        arr = _as_float_array(value)
        if arr.shape[-1:] != (2,):
            raise ValueError(f"{name} must have last axis 2, got shape {arr.shape}")
        return arr

    def wheel_speeds(self, state: ArrayLike) -> NDArray[np.float64]:
        """Wheel angular speeds ``[phi_R', phi_L']`` [rad/s], shape (..., 2).

        ``phi_R' = (v + L omega)/r`` and ``phi_L' = (v - L omega)/r`` with the effective
        half-track ``L``.
        """
        state = self._check_state(state)
        v = state[..., 3]
        lw = state[..., 4] * self._L
        return np.stack(np.broadcast_arrays((v + lw) * self._inv_r, (v - lw) * self._inv_r), -1)

    def currents(self, state: ArrayLike, voltages: ArrayLike) -> NDArray[np.float64]:
        """Armature currents ``[i_R, i_L]`` [A], shape (..., 2).

        Algebraic ``(E - k_b N phi')/R_a`` when ``L_a = 0``; the state's currents otherwise
        (``voltages`` is then only broadcast against).
        """
        state = self._check_state(state)
        voltages = self._check_pair("voltages", voltages)
        if self.has_inductance:
            cur = state[..., 5:7]
            return np.broadcast_to(cur, np.broadcast_shapes(cur.shape, voltages.shape)).copy()
        phi = self.wheel_speeds(state)
        nkb = np.asarray(self._nkb)[..., None]
        ra = np.asarray(self._ra)[..., None]
        return (voltages - nkb * phi) / ra

    def batch_currents(
        self, state: NDArray[np.float64], voltages: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """:meth:`currents` of one state per batch member, without its checks: ``state``
        (B, n_states) and ``voltages`` (B, 2) float arrays (the simulator's, already
        validated), parameters numbers or (B,) arrays. The same arithmetic, so the same bits;
        shape (B, 2) [A]."""
        if self.has_inductance:
            return state[:, 5:7].copy()
        v = state[:, 3]
        lw = state[:, 4] * self._L
        phi = np.empty((state.shape[0], 2))
        phi[:, 0] = (v + lw) * self._inv_r
        phi[:, 1] = (v - lw) * self._inv_r
        if self._scalar:
            return (voltages - self._nkb * phi) / self._ra
        return (voltages - np.asarray(self._nkb)[..., None] * phi) / np.asarray(self._ra)[..., None]

    def wheel_torques(self, state: ArrayLike, voltages: ArrayLike) -> NDArray[np.float64]:
        """Drive torques delivered to the wheels ``[tau_R, tau_L]`` [N m], shape (..., 2).

        ``tau = N k_m i - N^2 b_m phi'``: motor torque through the gearbox less reflected motor
        friction. The reflected rotor inertia is part of :meth:`mass_matrix`, and an external
        load torque is not included.
        """
        state = self._check_state(state)
        cur = self.currents(state, voltages)
        phi = self.wheel_speeds(state)
        nkm = np.asarray(self._nkm)[..., None]
        n2bm = np.asarray(self._n2bm)[..., None]
        return nkm * cur - n2bm * phi

    def electrical_power(self, state: ArrayLike, voltages: ArrayLike) -> NDArray[np.float64]:
        """Total electrical input power ``E_R i_R + E_L i_L`` [W], shape (...)."""
        voltages = self._check_pair("voltages", voltages)
        cur = self.currents(state, voltages)
        return np.sum(voltages * cur, axis=-1)

    def voltages_for_torques(self, state: ArrayLike, torques: ArrayLike) -> NDArray[np.float64]:
        """Voltages producing given wheel drive torques at the current wheel speeds.

        Inverse of :meth:`wheel_torques`: ``i = (tau + N^2 b_m phi')/(N k_m)``,
        ``E = R_a i + k_b N phi'``. Exact for ``L_a = 0``; for ``L_a > 0`` it is the steady
        (``di/dt = 0``) inverse.

        Parameters
        ----------
        state : array_like, shape (..., n_states)
        torques : array_like, shape (..., 2)
            Desired ``[tau_R, tau_L]`` [N m] at the wheels.

        Returns
        -------
        ndarray, shape (..., 2)
            ``[E_R, E_L]`` [V].
        """
        state = self._check_state(state)
        torques = self._check_pair("torques", torques)
        phi = self.wheel_speeds(state)
        nkm = np.asarray(self._nkm)[..., None]
        nkb = np.asarray(self._nkb)[..., None]
        n2bm = np.asarray(self._n2bm)[..., None]
        ra = np.asarray(self._ra)[..., None]
        cur = (torques + n2bm * phi) / nkm
        return ra * cur + nkb * phi

    def steady_voltages(
        self, v: ArrayLike, omega: ArrayLike, load_torque: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Constant voltages that hold a constant ``(v, omega)`` in steady state.

        Solves ``Cbar nu + D nu = Bbar tau`` (``nu' = 0``) for the wheel torques, then inverts
        the motor model.

        Parameters
        ----------
        v : array_like
            Forward speed [m/s].
        omega : array_like
            Yaw rate [rad/s], broadcast with ``v``.
        load_torque : array_like, shape (..., 2), optional
            Constant wheel-side load torques [N m] to be overcome as well.

        Returns
        -------
        ndarray, shape (..., 2)
            ``[E_R, E_L]`` [V].
        """
        p = self.params
        v = _as_float_array(v)
        omega = _as_float_array(omega)
        r, L = self._r, self._L
        tau_sum = r * (p.friction_linear * v - self._ma * omega * omega)
        tau_diff = r * (p.friction_angular * omega + self._ma * omega * v) / L
        torques = np.stack(
            np.broadcast_arrays(0.5 * (tau_sum + tau_diff), 0.5 * (tau_sum - tau_diff)), -1
        )
        if load_torque is not None:
            torques = torques + self._check_pair("load_torque", load_torque)
        state = np.zeros(torques.shape[:-1] + (self.n_states,))
        state[..., 3] = v
        state[..., 4] = omega
        return self.voltages_for_torques(state, torques)

    # ------------------------------------------------------------------ matrices
    def mass_matrix(self) -> NDArray[np.float64]:
        """Reduced inertia matrix ``Mbar`` in ``(v, omega)`` coordinates, shape (..., 2, 2).

        ``diag(m + 2 N^2 J_m/r^2, I_c + m a^2 + 2 N^2 J_m L^2/r^2)`` [kg, kg m^2]; the batch
        shape is that of the (array-valued) parameters, ``()`` for scalar parameters.
        """
        return _diagonal(self._m11, self._m22)

    def coriolis_matrix(self, state: ArrayLike) -> NDArray[np.float64]:
        """Skew-symmetric ``Cbar = [[0, -m a omega], [m a omega, 0]]``, shape (..., 2, 2)."""
        state = self._check_state(state)
        c = self._ma * state[..., 4]
        out = np.zeros(c.shape + (2, 2))
        out[..., 0, 1] = -c
        out[..., 1, 0] = c
        return out

    def input_matrix(self) -> NDArray[np.float64]:
        """``Bbar = (1/r) [[1, 1], [L, -L]]`` mapping wheel torques to ``(v, omega)`` forces."""
        inv_r, lr = np.broadcast_arrays(np.asarray(self._inv_r), np.asarray(self._L_over_r))
        out = np.empty(inv_r.shape + (2, 2))
        out[..., 0, 0] = inv_r
        out[..., 0, 1] = inv_r
        out[..., 1, 0] = lr
        out[..., 1, 1] = -lr
        return out

    def friction_matrix(self) -> NDArray[np.float64]:
        """``D = diag(d11, d22)`` [N s/m, N m s], shape (..., 2, 2)."""
        return _diagonal(self.params.friction_linear, self.params.friction_angular)

    # ------------------------------------------------------------------ helpers
    def com_position(self, state: ArrayLike) -> NDArray[np.float64]:
        """Position of the centre of mass ``(x + a cos theta, y + a sin theta)`` [m], (..., 2)."""
        state = self._check_state(state)
        a = self.params.com_offset
        th = state[..., 2]
        return np.stack(
            np.broadcast_arrays(state[..., 0] + a * np.cos(th), state[..., 1] + a * np.sin(th)),
            -1,
        )

    def initial_state(
        self,
        x: float = 0.0,
        y: float = 0.0,
        theta: float = 0.0,
        v: float = 0.0,
        omega: float = 0.0,
        batch_shape: int | tuple[int, ...] = (),
        currents: ArrayLike = (0.0, 0.0),
    ) -> NDArray[np.float64]:
        """A state array filled with the given pose and velocities.

        Parameters
        ----------
        x, y : float or array_like
            Position of P0 [m].
        theta : float or array_like
            Heading [rad].
        v, omega : float or array_like
            Forward speed [m/s] and yaw rate [rad/s].
        batch_shape : int or tuple of int
            Leading batch shape; every argument is broadcast to it.
        currents : array_like, shape (..., 2)
            Initial armature currents [A]; only used when ``n_states == 7``.

        Returns
        -------
        ndarray, shape batch_shape + (n_states,)
        """
        if isinstance(batch_shape, int | np.integer):
            batch_shape = (int(batch_shape),)
        batch_shape = tuple(int(b) for b in batch_shape)
        out = np.zeros(batch_shape + (self.n_states,))
        for k, val in enumerate((x, y, theta, v, omega)):
            out[..., k] = val
        if self.n_states == 7:
            out[..., 5:7] = currents
        if not np.all(np.isfinite(out)):
            raise ValueError("initial_state: all values must be finite")
        return out


def _diagonal(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``diag(a, b)`` for every batch element, shape ``broadcast(a, b).shape + (2, 2)``."""
    a, b = np.broadcast_arrays(np.asarray(a), np.asarray(b))
    out = np.zeros(a.shape + (2, 2))
    out[..., 0, 0] = a
    out[..., 1, 1] = b
    return out
