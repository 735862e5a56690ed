"""python-control objects of agvtrack's filters, PID/FOPID laws and the linearised plant.

:func:`to_control` converts

* a continuous ``(zeros, poles, gain)`` filter (:func:`agvtrack.fractional.oustaloup`, plain or
  refined, or :func:`agvtrack.control.fopid.operator_zpk`) into a continuous
  ``control.TransferFunction``;
* a :class:`agvtrack.fractional.DigitalFilter` (:func:`agvtrack.fractional.discretize`) into a
  discrete ``control.StateSpace`` with ``dt`` of the filter: the cascade of its second-order
  sections in the state-space form :class:`agvtrack.fractional.SOSFilter` runs. A polynomial
  transfer function would be useless here: the poles of an Oustaloup filter with
  ``wb = 1e-3`` rad/s sit within 1e-5 of ``z = 1`` and the expanded polynomials lose every
  digit of the response;
* a :class:`~agvtrack.control.pid.PIDChannel` or :class:`~agvtrack.control.fopid.FOPIDChannel`
  into the discrete ``StateSpace`` of its linear law (no saturation)
  ``C(z) = kp + ki h G_I(z) z/(z − 1) + kd G_D(z) (z − 1)/((τ + h) z − τ)`` with ``G_I``,
  ``G_D`` the realised operators ``s^(1−λ)``, ``s^(μ−1)`` (1 for the PID; a GL operator with a
  short memory of ``L`` samples is the FIR filter of its ``L`` weights; full memory has no
  finite realisation and is refused);
* a :class:`LinearizedPlant` (from :func:`linearize`) or a :class:`~agvtrack.vehicle.Vehicle`
  (linearised with the keyword arguments) into a continuous ``StateSpace``.

python-control is optional (``pip install agvtrack[control]``) and imported on first use.

Linearisation
-------------
About a constant-speed operating point ``(v0, ω0)`` with the steady voltages
``u0 = Vehicle.steady_voltages(v0, ω0)`` (and, with inductance, the steady currents), the
Jacobians of the plant ``x' = f(x, u)`` (see :mod:`agvtrack.vehicle`)::

    x' = v cos θ,  y' = v sin θ,  θ' = ω
    v' = c_v ω² − d_v v + g_v (E_R + E_L)          (g_v per volt; per ampere of i_R + i_L
    ω' = −c_w ω v − d_w ω + g_w (E_R − E_L)          and i_R − i_L when L_a > 0)
    L_a i_R' = E_R − R_a i_R − N k_b (v + L ω)/r,  L_a i_L' = E_L − R_a i_L − N k_b (v − L ω)/r

with ``m11 = m + 2 N² J_m / r²``, ``m22 = I_c + m a² + 2 N² J_m L² / r²``, ``c_v = m a / m11``,
``c_w = m a / m22``, the wheel-side damping ``β = N² k_m k_b / R_a + N² b_m`` (``N² b_m`` when
``L_a > 0``, where the back-EMF acts through the current), ``d_v = (d11 + 2β/r²)/m11``,
``d_w = (d22 + 2β L²/r²)/m22``, ``g_v = N k_m / (R_a r m11)``, ``g_w = N k_m L / (R_a r m22)``
(without the ``R_a`` for ``L_a > 0``), give::

    ∂x'/∂θ = −v0 sin θ0,  ∂x'/∂v = cos θ0,  ∂y'/∂θ = v0 cos θ0,  ∂y'/∂v = sin θ0,  ∂θ'/∂ω = 1
    ∂v'/∂v = −d_v,  ∂v'/∂ω = 2 c_v ω0,  ∂ω'/∂v = −c_w ω0,  ∂ω'/∂ω = −c_w v0 − d_w
    ∂v'/∂E = g_v [1, 1],  ∂ω'/∂E = g_w [1, −1]   (or the same on the currents, and
    ∂i'/∂E = I / L_a,  ∂i'/∂i = −R_a / L_a · I,  ∂i_R'/∂(v, ω) = −N k_b [1, L]/(r L_a), ...)

The velocity block ``(v, ω[, i])`` and ``θ`` are time-invariant along the steady motion. The
rows of ``x, y`` hold at the heading ``θ0``; for ``ω0 ≠ 0`` the heading turns, so those rows
describe the plant at that instant only (exactly LTI for ``ω0 = 0``, straight-line motion).
A load torque only shifts the operating voltages (the model is affine in it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.export._adapters import channel_law, scalar, sos_state_space
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = ["LinearizedPlant", "linearize", "to_control"]

_STATE_NAMES = ("x", "y", "theta", "v", "omega", "i_R", "i_L")


def _control():
    try:
        import control
    except ImportError:
        raise ConfigError(
            "export.control",
            "python-control",
            "the control package installed (pip install agvtrack[control])",
        ) from None
    return control


def _finite(field: str, value: Any, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ConfigError(field, value, f"a finite number [{unit}]")
    if not math.isfinite(float(value)):
        raise ConfigError(field, value, f"a finite number [{unit}]")
    return float(value)


@dataclass(frozen=True)
class LinearizedPlant:
    """``δx' = A δx + B δu``, ``δy = C δx + D δu`` about ``(x0, u0)``.

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, 2)
        Inputs ``[E_R, E_L]`` [V].
    C : ndarray, shape (p, n)
    D : ndarray, shape (p, 2)
    x0 : ndarray, shape (n,)
        Operating state ``[0, 0, θ0, v0, ω0 (, i_R0, i_L0)]``.
    u0 : ndarray, shape (2,)
        Operating voltages [V].
    states, outputs : tuple of str
        Names (``x, y, theta, v, omega[, i_R, i_L]``).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    states: tuple[str, ...]
    outputs: tuple[str, ...]

    def to_control(self):
        """Continuous ``control.StateSpace`` with named states, inputs and outputs."""
        control = _control()
        return control.ss(
            self.A,
            self.B,
            self.C,
            self.D,
            states=list(self.states),
            inputs=["E_R", "E_L"],
            outputs=list(self.outputs),
        )


def linearize(
    vehicle: Vehicle | VehicleParams | None = None,
    v: float = 0.5,
    omega: float = 0.0,
    theta: float = 0.0,
    load_torque: tuple[float, float] | None = None,
    outputs: tuple[str, ...] | None = None,
) -> LinearizedPlant:
    """Linearise the plant about steady motion at ``(v, omega)`` (see the module notes).

    Parameters
    ----------
    vehicle : Vehicle or VehicleParams, optional
        The plant (scalar parameters); default the paper's.
    v : float
        Operating forward speed [m/s].
    omega : float
        Operating yaw rate [rad/s].
    theta : float
        Heading of the operating point [rad] (enters the ``x, y`` rows only).
    load_torque : (float, float), optional
        Constant wheel load torques [N m] (shift the operating voltages).
    outputs : tuple of str, optional
        Measured states (names as ``LinearizedPlant.states``); default all.

    Returns
    -------
    LinearizedPlant
    """
    if vehicle is None:
        vehicle = Vehicle()
    elif isinstance(vehicle, VehicleParams):
        vehicle = Vehicle(vehicle)
    if not isinstance(vehicle, Vehicle):
        raise ConfigError("vehicle", type(vehicle).__name__, "a Vehicle or VehicleParams")
    p = vehicle.params
    if p.is_batched:
        raise ConfigError("vehicle", "array-valued parameters", "scalar parameters (one plant)")
    v0 = _finite("v", v, "m/s")
    w0 = _finite("omega", omega, "rad/s")
    th0 = _finite("theta", theta, "rad")
    u0 = vehicle.steady_voltages(v0, w0, load_torque)
    n = vehicle.n_states
    states = _STATE_NAMES[:n]
    x0 = np.zeros(n)
    x0[2:5] = th0, v0, w0
    if n == 7:
        # steady currents (i' = 0): i = (E − N k_b φ')/R_a
        x0[5:7] = (u0 - p.gear_ratio * p.backemf_constant * vehicle.wheel_speeds(x0)) / (
            p.armature_resistance
        )

    r, L, N = p.wheel_radius, p.effective_half_track, p.gear_ratio
    m, a = p.mass, p.com_offset
    m11 = m + 2.0 * N * N * p.rotor_inertia / (r * r)
    m22 = p.inertia + m * a * a + 2.0 * N * N * p.rotor_inertia * L * L / (r * r)
    cv, cw = m * a / m11, m * a / m22
    nkm, nkb = N * p.torque_constant, N * p.backemf_constant
    if n == 7:
        beta = N * N * p.motor_friction
        gv, gw = nkm / (r * m11), nkm * L / (r * m22)
    else:
        beta = nkm * nkb / p.armature_resistance + N * N * p.motor_friction
        gv = nkm / (p.armature_resistance * r * m11)
        gw = nkm * L / (p.armature_resistance * r * m22)
    dv = (p.friction_linear + 2.0 * beta / (r * r)) / m11
    dw = (p.friction_angular + 2.0 * beta * L * L / (r * r)) / m22

    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    A[0, 2], A[0, 3] = -v0 * math.sin(th0), math.cos(th0)
    A[1, 2], A[1, 3] = v0 * math.cos(th0), math.sin(th0)
    A[2, 4] = 1.0
    A[3, 3], A[3, 4] = -dv, 2.0 * cv * w0
    A[4, 3], A[4, 4] = -cw * w0, -cw * v0 - dw
    if n == 7:
        la = p.armature_inductance
        A[3, 5:7] = gv, gv
        A[4, 5:7] = gw, -gw
        A[5, 3], A[5, 4], A[5, 5] = (
            -nkb / (r * la),
            -nkb * L / (r * la),
            -p.armature_resistance / la,
        )
        A[6, 3], A[6, 4], A[6, 6] = -nkb / (r * la), nkb * L / (r * la), -p.armature_resistance / la
        B[5, 0] = B[6, 1] = 1.0 / la
    else:
        B[3] = gv, gv
        B[4] = gw, -gw

    names = states if outputs is None else tuple(outputs)
    for name in names:
        if name not in states:
            raise ConfigError("outputs", name, f"state names among {list(states)}")
    C = np.zeros((len(names), n))
    for row, name in enumerate(names):
        C[row, states.index(name)] = 1.0
    D = np.zeros((len(names), 2))
    return LinearizedPlant(A, B, C, D, x0, np.asarray(u0, dtype=float), states, names)


# --------------------------------------------------------------------------- filters and laws
def _zpk_tf(zpk: tuple) -> Any:
    control = _control()
    try:
        zeros, poles, gain = zpk
        zeros = np.atleast_1d(np.asarray(zeros, dtype=complex))
        poles = np.atleast_1d(np.asarray(poles, dtype=complex))
        gain = float(gain)
    except (TypeError, ValueError):
        raise ConfigError("system", zpk, "a (zeros, poles, gain) triple") from None
    if not (np.all(np.isfinite(zeros)) and np.all(np.isfinite(poles)) and math.isfinite(gain)):
        raise ConfigError("system", zpk, "finite zeros, poles and gain")
    return control.zpk(zeros, poles, gain)


def _sos_ss(sos: np.ndarray, dt: float) -> Any:
    """The cascade of sections as the state-space form agvtrack's SOSFilter steps with."""
    from agvtrack.fractional import SOSFilter

    control = _control()
    a, b, c, d = sos_state_space(SOSFilter(np.asarray(sos, dtype=float)))
    return control.ss(a, b[:, None], c[None, :], np.array([[d]]), dt)


def _operator_ss(op: Any, dt: float, field: str) -> Any:
    from agvtrack.fractional import GLStream, SOSFilter

    control = _control()
    if op is None:  # the identity of an order-0 path
        return control.ss([], [], [], [[1.0]], dt)
    if isinstance(op, SOSFilter):
        if op.sos.ndim != 2:
            raise ConfigError(field, "per-member filters", "one filter shared by the batch")
        return _sos_ss(op.sos, dt)
    if isinstance(op, GLStream):
        if op.memory is None:
            raise ConfigError(
                f"{field}.gl_memory",
                None,
                "a short memory (full-memory Grünwald–Letnikov has no finite realisation)",
            )
        if np.ndim(op.alpha) != 0:
            raise ConfigError(field, "per-member GL orders", "one order shared by the batch")
        w = op.weights()  # newest-sample weight first
        size = w.size
        # FIR: y_k = Σ_j w_j u_{k−j}; the state holds u_{k−1}, ..., u_{k−L+1}
        if size == 1:
            return control.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[w[0]]], dt)
        A = np.eye(size - 1, k=-1)
        B = np.zeros((size - 1, 1))
        B[0, 0] = 1.0
        C = w[1:][None, :]
        return control.ss(A, B, C, [[w[0]]], dt)
    raise ConfigError(field, type(op).__name__, "an Oustaloup/refined filter or a GL operator")


def _channel_ss(channel: Any, dt: float | None) -> Any:
    from agvtrack.control.fopid import FOPIDChannel

    control = _control()
    if isinstance(channel, FOPIDChannel):
        h = float(channel.sample_time) if channel.sample_time is not None else None
        if h is None:
            raise ConfigError("channel.sample_time", None, "a sample time [s]")
        if dt is not None and abs(dt - h) > 1e-12 * h:
            raise ConfigError("dt", dt, f"the channel's sample time {h} s (or unset)")
        law = channel_law(channel, "channel", h)
        op_i, op_d = law.integral_operator, law.derivative_operator
        g_i = _operator_ss(op_i, h, "channel.integral_operator")
        g_d = _operator_ss(op_d, h, "channel.derivative_operator")
    else:
        if dt is None:
            raise ConfigError("dt", None, "the sample time of the PID channel [s]")
        h = _finite("dt", dt, "s")
        if h <= 0:
            raise ConfigError("dt", dt, "a sample time > 0 [s]")
        law = channel_law(channel, "channel", h)
        g_i = g_d = control.ss([], [], [], [[1.0]], h)
    kp = scalar("channel.kp", law.kp)
    ki = scalar("channel.ki", law.ki)
    kd = scalar("channel.kd", law.kd)
    tau = scalar("channel.derivative_filter", law.derivative_filter)
    integrator = control.ss(control.tf([ki * h, 0.0], [1.0, -1.0], h))
    differentiator = control.ss(control.tf([kd, -kd], [tau + h, -tau], h))
    proportional = control.ss([], [], [], [[kp]], h)
    return proportional + integrator * g_i + differentiator * g_d


def to_control(system: Any, **kwargs: Any) -> Any:
    """A python-control object of ``system`` (see the module notes for what each becomes).

    Parameters
    ----------
    system
        ``(zeros, poles, gain)``, :class:`~agvtrack.fractional.DigitalFilter`,
        :class:`~agvtrack.control.pid.PIDChannel` / :class:`~agvtrack.control.fopid.FOPIDChannel`,
        :class:`LinearizedPlant` or :class:`~agvtrack.vehicle.Vehicle`.
    **kwargs
        ``dt`` [s] for a :class:`PIDChannel` (its sample time); for a ``Vehicle`` the
        arguments of :func:`linearize`.

    Returns
    -------
    control.TransferFunction or control.StateSpace

    Raises
    ------
    ConfigError
        Without python-control, for an unsupported object, or for a full-memory GL operator.

    Examples
    --------
    >>> import numpy as np
    >>> from agvtrack.fractional import oustaloup
    >>> tf = to_control(oustaloup(0.5))            # s^0.5 over [1e-3, 1e3] rad/s
    >>> bool(abs(abs(tf(1j)) - 1.0) < 1e-3)        # |(j·1)^0.5| = 1
    True
    """
    from agvtrack.control.pid import PIDChannel
    from agvtrack.fractional import DigitalFilter

    if isinstance(system, LinearizedPlant):
        _no_kwargs(kwargs, "a LinearizedPlant")
        return system.to_control()
    if isinstance(system, Vehicle | VehicleParams):
        return linearize(system, **kwargs).to_control()
    if isinstance(system, DigitalFilter):
        _no_kwargs(kwargs, "a DigitalFilter")
        return _sos_ss(system.sos, system.dt)
    if isinstance(system, PIDChannel):
        unknown = set(kwargs) - {"dt"}
        if unknown:
            raise ConfigError(f"to_control.{sorted(unknown)[0]}", kwargs, "only dt")
        return _channel_ss(system, kwargs.get("dt"))
    if isinstance(system, tuple) and len(system) == 3:
        _no_kwargs(kwargs, "a (zeros, poles, gain) filter")
        return _zpk_tf(system)
    raise ConfigError(
        "system",
        type(system).__name__,
        "(zeros, poles, gain), DigitalFilter, PIDChannel, FOPIDChannel, LinearizedPlant or Vehicle",
    )


def _no_kwargs(kwargs: dict[str, Any], what: str) -> None:
    if kwargs:
        raise ConfigError(f"to_control.{sorted(kwargs)[0]}", kwargs, f"no options for {what}")
