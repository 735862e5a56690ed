"""Body-twist output: a position-aware law commands ``(v, ω)``, a wheel-speed loop the motors.

Most robot bases take a body twist (ROS's ``cmd_vel``: forward speed ``v`` [m/s], yaw rate
``ω`` [rad/s]) and close their own wheel-speed loops. :class:`~agvtrack.control.kanayama.
KanayamaController`, :class:`~agvtrack.control.lqr.LQRController` and :class:`~agvtrack.control.
pure_pursuit.PurePursuitController` built with ``output="twist"`` return that twist from
``step`` (shape ``(B, 2)``, columns ``[v, ω]``) instead of voltages. :class:`TwistDrive` is the
stage below it that such a base would run, and that the simulator runs here: it turns the twist
into wheel-speed set-points and closes one PI loop per wheel on the motors, so the pair is again
a :class:`~agvtrack.control.base.Controller` whose ``step`` returns ``[E_R, E_L]`` [V].

Inverse kinematics (of P0, half-track ``L``, wheel radius ``r``; ``docs/physics.md``)::

    φ̇_R* = (v + L ω)/r,    φ̇_L* = (v − L ω)/r

Wheel-speed plant. At rest the Coriolis terms of the centre-of-mass offset (``m a ω²``,
``m a ω v``) vanish to first order, and the motors, viscous friction and inertias give the
linear model (``L_a`` neglected; the current lag ``L_a/R_a`` is fast beside the mechanics)::

    d/dt φ̇ = M φ̇ + N E,    M = T J_q T⁻¹,  N = T J_E,   T = (1/r) [[1, L], [1, −L]]

with ``J_q``, ``J_E`` the Jacobians of ``(v̇, ω̇)`` in ``(v, ω)`` and in ``E`` from
:meth:`agvtrack.vehicle.Vehicle.derivative` (central differences, exact for its quadratic form).
Sampled with a zero-order hold at the controller's period ``h``: ``φ̇_{k+1} = Φ φ̇_k + Γ E_k``,
``Φ = e^{M h}``, ``Γ = ∫₀ʰ e^{M s} ds N``.

Design (pole placement with the plant's poles cancelled). The PI law, per wheel, with the two
wheels' gains coupled through the model::

    e_k = φ̇*_k − φ̇_k,    E_k = E_ff,k + K_p e_k + K_i I_k,    I_{k+1} = I_k + h e_k

with ``K_p = (1 − β) Γ⁻¹`` and ``K_i = (1 − β) Γ⁻¹ (I − Φ)/h``, ``β = e^{−ω_b h}``, makes the
open loop ``(1 − β)/(z − 1)`` for each wheel and the closed loop, without feed-forward,
``(1 − β)/(z − β)``: on the nominal plant each wheel's speed follows a step of its set-point as
``1 − e^{−ω_b t}`` at the sampling instants, exactly, without overshoot and without moving the
other wheel. It is the discrete form of ``K_p = ω_b N⁻¹``, ``K_i = −ω_b N⁻¹ M``. The integrator
holds the wheel speeds on their set-points at steady state whatever the motor parameters
(integral action).

The bandwidth ``ω_b`` (:data:`WHEEL_BANDWIDTH` = 5 rad/s, time constant 0.2 s) is the rule, not
a tuned value: it equals the velocity-loop rate ``k4 = 5 /s`` of the voltage-mode Kanayama's
computed torque, so both modes correct velocity errors at the same rate and the comparison in
``docs/twist.md`` isolates the interface. The resulting gains of the default vehicle at
``h = 0.01 s`` are listed there, with the command that prints them (:func:`wheel_loop_gains`).

Feed-forward (``feedforward=True``, the default): the voltages that hold the commanded twist in
steady state on the model (:meth:`~agvtrack.vehicle.Vehicle.steady_voltages`: friction, back-EMF
and the Coriolis terms), so the integrator only carries the model's error.

Anti-windup (conditional integration): when a voltage is clipped, by this stage's
``voltage_limit`` or by the actuator (reported through :meth:`TwistDrive.applied`), the last
integrator step of that member is undone if it pushed a clipped voltage further into its limit.

A law without a twist mode (the neural trackers, trained on voltages) drives a twist base
through :class:`SteadyStateTwist`: the twist at which its voltages hold the vehicle at steady
state on the nominal model (:func:`steady_twist`). The exporters read a twist law's descriptor
through :func:`twist_law`.
"""

from __future__ import annotations

from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, get_args

import numpy as np

from agvtrack._validate import one_of, positive
from agvtrack.control._model_based import as_model
from agvtrack.control.base import Controller, Observation, check_voltage_limit
from agvtrack.errors import ConfigError
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "OUTPUTS",
    "STEADY_TWIST_CONTROLLERS",
    "SteadyStateTwist",
    "SteadyTwistMap",
    "TWIST_CONTROLLERS",
    "WHEEL_BANDWIDTH",
    "Output",
    "TwistDrive",
    "WheelLoopGains",
    "check_output",
    "with_steady_twist",
    "with_wheel_loop",
    "refuse_law_export",
    "steady_twist",
    "twist_law",
    "wheel_loop_gains",
    "wheel_speed_model",
    "wheel_speed_setpoints",
]

Output = Literal["voltage", "twist"]
#: What a position-aware controller's ``step`` returns: motor voltages or a body twist.
OUTPUTS: tuple[str, ...] = get_args(Output)
#: Registry names of the voltage laws that take ``output = "twist"`` through
#: :class:`SteadyStateTwist` (their networks were trained on voltages).
STEADY_TWIST_CONTROLLERS: tuple[str, ...] = ("nn_tracker", "nn_preview")
#: Registry names of the controllers that take ``output = "twist"``: the laws with a twist
#: mode of their own, then :data:`STEADY_TWIST_CONTROLLERS`.
TWIST_CONTROLLERS: tuple[str, ...] = ("kanayama", "lqr", "pure_pursuit", *STEADY_TWIST_CONTROLLERS)
#: Closed-loop bandwidth of the wheel-speed loop [rad/s]: the voltage-mode Kanayama's ``k4``.
WHEEL_BANDWIDTH = 5.0


def check_output(output: object) -> Output:
    """Validate an ``output`` option (``"voltage"`` or ``"twist"``).

    Raises
    ------
    ConfigError
        Naming ``controller.output``, for anything else.
    """
    return one_of("controller.output", output, OUTPUTS)


#: Set while :func:`twist_law` reads a twist-output controller's descriptor.
_READING_TWIST_LAW: ContextVar[bool] = ContextVar("reading_twist_law", default=False)


def refuse_law_export(controller: object) -> None:
    """Refuse the voltage-law descriptor of a twist-output controller.

    The compiled loop and the voltage exporters read ``law()`` as a voltage law; a controller
    built with ``output="twist"`` drives the motors only through :class:`TwistDrive`. Only
    :func:`twist_law` (the exporters of the twist itself) reads its descriptor.

    Raises
    ------
    ConfigError
        Naming ``controller.output``, when the controller's output is ``"twist"``.
    """
    if getattr(controller, "output", "voltage") == "twist" and not _READING_TWIST_LAW.get():
        raise ConfigError(
            "controller.output",
            "twist",
            "'voltage' for a voltage law (a twist-output controller drives the motors through "
            "agvtrack.control.twist.TwistDrive)",
        )


def twist_law(controller: Any) -> Any:
    """The law descriptor of a twist-output controller, read as a twist law (for the exporters).

    ``controller.law()`` holds the parameters of both outputs (Kanayama's gains, the LQR's
    tables of the design of its ``output``, pure pursuit's window and reference); it refuses
    itself to every reader of a voltage law, and this is the one way past that refusal: the
    caller writes the twist ``[v, ω]`` of :meth:`step`, not voltages.

    Raises
    ------
    ConfigError
        Naming ``controller.output``, for a voltage-output controller.
    """
    if getattr(controller, "output", "voltage") != "twist":
        raise ConfigError("controller.output", getattr(controller, "output", "voltage"), "'twist'")
    token = _READING_TWIST_LAW.set(True)
    try:
        return controller.law()
    finally:
        _READING_TWIST_LAW.reset(token)


def wheel_speed_setpoints(vehicle: Vehicle, twist: np.ndarray) -> np.ndarray:
    """Wheel speeds ``[φ̇_R, φ̇_L]`` [rad/s] of a body twist, shape ``(..., 2)``.

    Parameters
    ----------
    vehicle : Vehicle
        Geometry: wheel radius ``r`` and (effective) half-track ``L``.
    twist : ndarray, shape (..., 2)
        ``[v, ω]`` [m/s, rad/s] of P0.
    """
    state = np.zeros(twist.shape[:-1] + (vehicle.n_states,))
    state[..., 3:5] = twist
    return vehicle.wheel_speeds(state)


@dataclass(frozen=True)
class WheelLoopGains:
    """The wheel-speed PI loop designed by :func:`wheel_loop_gains`.

    Attributes
    ----------
    kp : ndarray, shape (2, 2)
        Proportional gain ``K_p`` [V per rad/s], rows ``[E_R, E_L]``, columns the wheels'
        speed errors ``[e_R, e_L]``.
    ki : ndarray, shape (2, 2)
        Integral gain ``K_i`` [V per rad] on the integrated speed errors.
    bandwidth : float
        ``ω_b`` [rad/s]: each wheel's closed-loop pole, ``β = e^{−ω_b h}`` in discrete time.
    sample_time : float
        ``h`` [s].
    plant_matrix, input_matrix : ndarray, shape (2, 2)
        ``M`` [1/s] and ``N`` [rad/s² per V] of the continuous wheel-speed model.
    """

    kp: np.ndarray
    ki: np.ndarray
    bandwidth: float
    sample_time: float
    plant_matrix: np.ndarray
    input_matrix: np.ndarray


def wheel_speed_model(vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """The linear wheel-speed model ``d/dt φ̇ = M φ̇ + N E`` at rest (module docstring).

    Parameters
    ----------
    vehicle : Vehicle
        A model with scalar parameters; armature inductance, if any, is neglected.

    Returns
    -------
    M : ndarray, shape (2, 2)
        [1/s].
    N : ndarray, shape (2, 2)
        [rad/s² per V].
    """
    p = vehicle.params
    if vehicle.has_inductance:
        vehicle = Vehicle(p.replace(armature_inductance=0.0))
    # rows: +v, -v, +ω, -ω, +E_R, -E_R, +E_L, -E_L (unit steps; central differences at rest
    # are exact: the velocity equations are quadratic in (v, ω) and linear in E)
    states = np.zeros((8, 5))
    volts = np.zeros((8, 2))
    states[0, 3], states[1, 3], states[2, 4], states[3, 4] = 1.0, -1.0, 1.0, -1.0
    volts[4, 0], volts[5, 0], volts[6, 1], volts[7, 1] = 1.0, -1.0, 1.0, -1.0
    d = vehicle.derivative(states, volts)[:, 3:5]
    jq = np.stack(((d[0] - d[1]) / 2.0, (d[2] - d[3]) / 2.0), axis=1)
    je = np.stack(((d[4] - d[5]) / 2.0, (d[6] - d[7]) / 2.0), axis=1)
    r = float(p.wheel_radius)
    half_track = float(p.effective_half_track)
    t = np.array([[1.0, half_track], [1.0, -half_track]]) / r
    return t @ jq @ np.linalg.inv(t), t @ je


def wheel_loop_gains(
    vehicle: Vehicle | VehicleParams | None = None,
    bandwidth: float = WHEEL_BANDWIDTH,
    sample_time: float = 0.01,
) -> WheelLoopGains:
    """Design the wheel-speed PI loop: each wheel's closed-loop pole at ``e^{−ω_b h}``.

    ``K_p = (1 − β) Γ⁻¹``, ``K_i = (1 − β) Γ⁻¹ (I − Φ)/h`` on the zero-order-hold model of
    :func:`wheel_speed_model` (module docstring).

    Parameters
    ----------
    vehicle : Vehicle or VehicleParams, optional
        The nominal model (scalar parameters; Tables 1 and 2 by default).
    bandwidth : float
        ``ω_b`` [rad/s], > 0.
    sample_time : float
        ``h`` [s], > 0.

    Returns
    -------
    WheelLoopGains

    Raises
    ------
    ConfigError
        For a bad bandwidth, sample time or model.
    """
    import scipy.linalg  # only where a loop is designed: the laws import this module

    model = as_model(vehicle, "controller.vehicle_params")
    omega_b = positive("controller.wheel_bandwidth", bandwidth, "rad/s")
    h = positive("controller.sample_time", sample_time, "s")
    m, n = wheel_speed_model(model)
    block = np.zeros((4, 4))
    block[:2, :2] = m
    block[:2, 2:] = n
    phi = scipy.linalg.expm(block * h)
    transition, hold_gain = phi[:2, :2], phi[:2, 2:]
    pole = np.exp(-omega_b * h)
    kp = (1.0 - pole) * np.linalg.inv(hold_gain)
    ki = kp @ (np.eye(2) - transition) / h
    return WheelLoopGains(kp, ki, omega_b, h, m, n)


def _times(gain: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """``gain @ pair`` for every row of ``pairs`` (shape ``(B, 2)``), written out so that a
    member's bits do not depend on the batch it is in (a BLAS product's may)."""
    return pairs[:, :1] * gain[:, 0] + pairs[:, 1:] * gain[:, 1]


class TwistDrive(Controller):
    """A twist-output law with a wheel-speed PI loop below it: voltages from a body twist.

    Parameters
    ----------
    planner : Controller
        A controller built with ``output="twist"``: its ``step`` returns ``[v, ω]``
        [m/s, rad/s], shape ``(B, 2)``.
    vehicle_params : VehicleParams or Vehicle, optional
        The model of the inverse kinematics, the design and the feed-forward (scalar
        parameters); by default the planner's ``vehicle`` (Tables 1 and 2 if it has none).
    bandwidth : float
        Closed-loop bandwidth ``ω_b`` of each wheel's loop [rad/s] (:data:`WHEEL_BANDWIDTH`).
    feedforward : bool
        Add the model's steady-state voltages of the commanded twist.
    voltage_limit : float, optional
        Symmetric motor voltage limit [V] of this stage (default: the planner's).
    name : str, optional
        Label in results (default: the planner's).

    Attributes
    ----------
    gains : WheelLoopGains
        The designed loop.
    integral : ndarray, shape (B, 2)
        Integrated wheel-speed errors ``I`` [rad] after the last step.
    twist : ndarray, shape (B, 2)
        The last commanded ``[v, ω]``.
    setpoints : ndarray, shape (B, 2)
        The last wheel-speed set-points ``[φ̇_R*, φ̇_L*]`` [rad/s].

    Notes
    -----
    The loop runs at the planner's sampling period. It has no compiled kernel: the simulator
    runs it on its NumPy path.
    """

    compiled_law: ClassVar[str | None] = None

    def __init__(
        self,
        planner: Controller,
        vehicle_params: VehicleParams | Vehicle | None = None,
        bandwidth: float = WHEEL_BANDWIDTH,
        feedforward: bool = True,
        voltage_limit: float | None = None,
        name: str | None = None,
    ) -> None:
        if not isinstance(planner, Controller):
            raise ConfigError("controller.planner", type(planner).__name__, "a Controller")
        if getattr(planner, "output", "voltage") != "twist":
            raise ConfigError(
                "controller.output",
                getattr(planner, "output", "voltage"),
                "'twist' (the law below a TwistDrive commands a body twist)",
            )
        if not isinstance(feedforward, bool):
            raise ConfigError("controller.wheel_feedforward", feedforward, "true or false")
        if vehicle_params is None:
            vehicle_params = getattr(planner, "vehicle", None)
        self.planner = planner
        self.vehicle = as_model(vehicle_params, "controller.vehicle_params")
        self.sample_time = planner.sample_time
        self.gains = wheel_loop_gains(self.vehicle, bandwidth, self.sample_time)
        self.feedforward = feedforward
        if voltage_limit is None:
            voltage_limit = getattr(planner, "voltage_limit", None)
        self.voltage_limit = check_voltage_limit(voltage_limit)
        self.name = planner.name if name is None else name
        self.output: Output = "voltage"
        self.integral: np.ndarray | None = None
        self.twist: np.ndarray | None = None
        self.setpoints: np.ndarray | None = None

    def reset(self, batch_size: int) -> None:
        """Reset the planner and clear the integrators."""
        self.planner.reset(batch_size)
        b = int(batch_size)
        self.integral = np.zeros((b, 2))
        self.twist = np.zeros((b, 2))
        self.setpoints = np.zeros((b, 2))
        self._increment = np.zeros((b, 2))
        self._command = np.zeros((b, 2))

    def step(self, obs: Observation) -> np.ndarray:
        """Voltages ``[E_R, E_L]`` [V], shape ``(B, 2)``, that drive the wheels to the twist."""
        if self.integral is None:
            raise RuntimeError("TwistDrive.step called before reset(batch_size)")
        twist = np.asarray(self.planner.step(obs), dtype=float)
        setpoints = wheel_speed_setpoints(self.vehicle, twist)
        error = setpoints - wheel_speed_setpoints(self.vehicle, obs.state[:, 3:5])
        voltages = _times(self.gains.kp, error) + _times(self.gains.ki, self.integral)
        if self.feedforward:
            voltages = voltages + self.vehicle.steady_voltages(twist[:, 0], twist[:, 1])
        self._increment = self.sample_time * error
        self.integral = self.integral + self._increment
        self.twist, self.setpoints, self._command = twist, setpoints, voltages
        if self.voltage_limit is not None:
            clipped = np.clip(voltages, -self.voltage_limit, self.voltage_limit)
            if not np.array_equal(clipped, voltages):
                self.applied(clipped)
            voltages = clipped
        return voltages

    def applied(self, voltages: np.ndarray) -> None:
        """Anti-windup: undo a member's last integrator step that pushed a clipped voltage on."""
        if self.integral is None:
            return
        push = _times(self.gains.ki, self._increment)  # what the step adds to the next voltages
        high = voltages < self._command
        low = voltages > self._command
        undo = np.any((high & (push > 0)) | (low & (push < 0)), axis=1)[:, None]
        self.integral = np.where(undo, self.integral - self._increment, self.integral)
        self._increment = np.where(undo, 0.0, self._increment)

    def config(self) -> dict[str, Any]:
        """Name, type, the planner's description and the wheel loop's design."""
        return {
            "name": self.name,
            "type": type(self).__name__,
            "planner": self.planner.config(),
            "wheel_bandwidth": self.gains.bandwidth,
            "wheel_feedforward": self.feedforward,
            "wheel_kp": self.gains.kp.tolist(),
            "wheel_ki": self.gains.ki.tolist(),
            "sample_time": self.sample_time,
            "voltage_limit": self.voltage_limit,
        }


@dataclass(frozen=True)
class SteadyTwistMap:
    """The coefficients of :meth:`~agvtrack.vehicle.Vehicle.steady_voltages` in the sum and
    difference of the wheels' voltages, and the constants of its closed-form inverse.

    At steady state ``S = E_R + E_L`` and ``D = E_R − E_L`` [V] are::

        S = α v − κ ω²,    D = β ω + μ ω v

    (friction and back-EMF linear in ``(v, ω)``; ``κ``, ``μ`` the centre-of-mass terms
    ``m a ω²``, ``m a ω v`` through the motors). Eliminating ``v = (S + κ ω²)/α`` leaves a
    cubic in ``ω`` (:func:`steady_twist`).

    Attributes
    ----------
    alpha : float
        ``α`` [V per m/s].
    kappa : float
        ``κ`` [V per (rad/s)²].
    beta : float
        ``β`` [V per rad/s].
    mu_over_alpha : float
        ``μ/α`` [s/rad]: how ``S`` stiffens the cubic (``q = β + (μ/α) S``).
    cubic : float
        ``μ κ/α`` [V per (rad/s)³], the cubic's leading coefficient (0 without a
        centre-of-mass offset: the map is then linear).
    """

    alpha: float
    kappa: float
    beta: float
    mu_over_alpha: float
    cubic: float

    @classmethod
    def of(cls, vehicle: Vehicle) -> SteadyTwistMap:
        """The map of a model with scalar parameters (its :meth:`~agvtrack.vehicle.Vehicle.
        constants`, the friction coefficients of its parameters)."""
        c = vehicle.constants()
        p = vehicle.params
        values = {
            "L": c.half_track, "inv_r": c.inv_wheel_radius, "nkm": c.torque_per_ampere,
            "nkb": c.backemf_per_wheel_speed, "n2bm": c.reflected_motor_friction,
            "ra": c.armature_resistance, "ma": c.coriolis_mass,
            "d_v": p.friction_linear, "d_w": p.friction_angular,
        }  # fmt: skip
        k = {}
        for key, value in values.items():
            array = np.asarray(value, dtype=float)
            if array.size != 1:
                raise ConfigError(
                    "controller.vehicle_params", "per-member parameters", "one scalar model"
                )
            k[key] = float(array.reshape(-1)[0])
        r = 1.0 / k["inv_r"]
        torque_volts = k["ra"] / k["nkm"]  # V per N m of wheel torque
        speed_volts = k["ra"] * k["n2bm"] / k["nkm"] + k["nkb"]  # V per rad/s of wheel speed
        alpha = torque_volts * r * k["d_v"] + 2.0 * speed_volts * k["inv_r"]
        kappa = torque_volts * r * k["ma"]
        beta = torque_volts * r * k["d_w"] / k["L"] + 2.0 * speed_volts * k["L"] * k["inv_r"]
        mu = torque_volts * r * k["ma"] / k["L"]
        return cls(alpha, kappa, beta, mu / alpha, mu * kappa / alpha)

    def twist(self, voltages: np.ndarray) -> np.ndarray:
        """``[v, ω]`` [m/s, rad/s], shape ``(B, 2)``, of the voltages ``[E_R, E_L]`` [V]
        ``(B, 2)`` (:func:`steady_twist`, whose formula it evaluates)."""
        volts = np.asarray(voltages, dtype=float)
        total = volts[..., 0] + volts[..., 1]
        difference = volts[..., 0] - volts[..., 1]
        if self.cubic == 0.0:
            omega = difference / self.beta
        else:
            omega = self._yaw_rate(self.beta + self.mu_over_alpha * total, difference)
        speed = (total + self.kappa * (omega * omega)) / self.alpha
        return np.stack((speed, omega), axis=-1)

    def _yaw_rate(self, stiffness: np.ndarray, difference: np.ndarray) -> np.ndarray:
        """The root ``ω`` of ``c ω³ + q ω = D`` (``c > 0``; ``q`` the ``stiffness``) of
        :func:`steady_twist`, per member, from the sign of ``q`` and ``x = D/(2 c s³)``."""
        root = np.sqrt(np.abs(stiffness) / (3.0 * self.cubic))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = difference / ((2.0 * self.cubic) * (root * root * root))
            monotone = (2.0 * root) * np.sinh(np.arcsinh(ratio) / 3.0)
            middle = (-2.0 * root) * np.sin(np.arcsin(ratio) / 3.0)
            single = np.copysign((2.0 * root) * np.cosh(np.arccosh(np.abs(ratio)) / 3.0), ratio)
            flat = np.cbrt(difference / self.cubic)
        return np.where(
            stiffness > 0.0,
            monotone,
            np.where(stiffness < 0.0, np.where(np.abs(ratio) <= 1.0, middle, single), flat),
        )


def steady_twist(vehicle: Vehicle, voltages: np.ndarray) -> np.ndarray:
    """The twist ``[v, ω]`` whose steady-state voltages are ``voltages``: the inverse of
    :meth:`~agvtrack.vehicle.Vehicle.steady_voltages`, in closed form.

    With ``S = E_R + E_L``, ``D = E_R − E_L`` and the coefficients of :class:`SteadyTwistMap`,
    ``v = (S + κ ω²)/α`` and ``ω`` solves the depressed cubic ``c ω³ + q ω − D = 0``,
    ``c = μκ/α``, ``q = β + (μ/α) S``. For ``q > 0`` the cubic is monotone and its one real
    root is, in the hyperbolic form of Cardano's formula (accurate for small ``D`` as well)::

        s = √(q / 3c),    ω = 2 s sinh(asinh(D / (2 c s³)) / 3)

    For ``q < 0`` (``S < −αβ/μ``: −66.3 V for the default vehicle, beyond twice a 24 V
    limit; −41.4 V with the centre of mass 0.4 m ahead), with ``s = √(−q / 3c)`` and
    ``x = D / (2 c s³)``: for ``|x| > 1`` the one real root
    ``ω = sign(x) 2 s cosh(acosh(|x|) / 3)``; for ``|x| <= 1`` three yaw rates hold the
    voltages, and the one returned is the middle one, nearest zero,
    ``ω = −2 s sin(asin(x) / 3)`` (``ω = 0`` for equal voltages: driving straight, as Newton's
    method from rest found it). For ``q = 0``, ``ω = ∛(D/c)``. Without a centre-of-mass
    offset (``c = 0``) the map is linear: ``ω = D/β``, ``v = S/α``. A fixed sequence of
    arithmetic, so a member's twist does not depend on the batch it is in, and the exporters
    write the same formula.

    Parameters
    ----------
    vehicle : Vehicle
        The model (scalar parameters).
    voltages : ndarray, shape (B, 2)
        ``[E_R, E_L]`` [V].

    Returns
    -------
    ndarray, shape (B, 2)
        ``[v, ω]`` [m/s, rad/s].
    """
    return SteadyTwistMap.of(vehicle).twist(voltages)


class SteadyStateTwist(Controller):
    """A voltage law's command as a body twist: the twist its voltages hold at steady state.

    For a law without a twist mode of its own (the neural trackers, trained on voltages): each
    sample, the law's voltages ``E`` become the ``[v, ω]`` with ``steady_voltages(v, ω) = E`` on
    the nominal model (:func:`steady_twist`), the speeds at which the motors would settle under
    that command. Inside a :class:`TwistDrive` with feed-forward the wheel loop then applies
    ``E`` itself plus a PI correction towards those speeds; a base applies its own loop.
    ``docs/twist.md`` measures it (the trackers' lemniscate RMS changes by about 1 %).

    Parameters
    ----------
    law : Controller
        A voltage-output controller.
    vehicle_params : VehicleParams or Vehicle, optional
        The model of the inverse (scalar parameters); by default the law's ``vehicle``.
    """

    compiled_law: ClassVar[str | None] = None

    def __init__(self, law: Controller, vehicle_params: VehicleParams | Vehicle | None = None):
        if not isinstance(law, Controller):
            raise ConfigError("controller.law", type(law).__name__, "a Controller")
        if getattr(law, "output", "voltage") != "voltage":
            raise ConfigError(
                "controller.output", law.output, "'voltage' (the law whose voltages become a twist)"
            )
        self.law = law
        self.vehicle = as_model(
            getattr(law, "vehicle", None) if vehicle_params is None else vehicle_params,
            "controller.vehicle_params",
        )
        #: The closed-form inverse of the model's steady voltages (:func:`steady_twist`).
        self.steady_map = SteadyTwistMap.of(self.vehicle)
        self.sample_time = law.sample_time
        self.name = f"{law.name}_twist"
        self.output: Output = "twist"
        self.voltage_limit = getattr(law, "voltage_limit", None)

    def reset(self, batch_size: int) -> None:
        """Reset the law."""
        self.law.reset(batch_size)

    def step(self, obs: Observation) -> np.ndarray:
        """``[v, ω]`` [m/s, rad/s], shape ``(B, 2)``: the steady twist of the law's voltages."""
        return self.steady_map.twist(np.asarray(self.law.step(obs), dtype=float))

    def config(self) -> dict[str, Any]:
        """Name, type and the law's description."""
        return {"name": self.name, "type": type(self).__name__, "law": self.law.config()}


def with_wheel_loop(
    controller: Controller,
    wheel_bandwidth: float | None = None,
    wheel_feedforward: bool | None = None,
) -> Controller:
    """The controller as the simulator runs it: a twist-output one inside a :class:`TwistDrive`.

    Parameters
    ----------
    controller : Controller
        A controller; with ``output == "twist"`` it is wrapped, otherwise returned as it is.
    wheel_bandwidth : float, optional
        ``bandwidth`` of the :class:`TwistDrive` [rad/s] (default :data:`WHEEL_BANDWIDTH`).
    wheel_feedforward : bool, optional
        ``feedforward`` of the :class:`TwistDrive` (default ``True``).

    Raises
    ------
    ConfigError
        Naming ``controller.wheel_bandwidth`` or ``controller.wheel_feedforward`` when given for
        a voltage-output controller, or for a bad value.
    """
    if getattr(controller, "output", "voltage") != "twist":
        for field, value in (
            ("wheel_bandwidth", wheel_bandwidth),
            ("wheel_feedforward", wheel_feedforward),
        ):
            if value is not None:
                raise ConfigError(f"controller.{field}", value, 'only with output = "twist"')
        return controller
    return TwistDrive(
        controller,
        bandwidth=WHEEL_BANDWIDTH if wheel_bandwidth is None else wheel_bandwidth,
        feedforward=True if wheel_feedforward is None else wheel_feedforward,
    )


def with_steady_twist(
    law: Controller,
    output: str = "voltage",
    wheel_bandwidth: float | None = None,
    wheel_feedforward: bool | None = None,
) -> Controller:
    """A voltage law as the simulator runs it for ``output``: itself, or for ``"twist"``
    ``TwistDrive(SteadyStateTwist(law))`` (what :func:`~agvtrack.control.make_controller`
    builds for ``nn_tracker`` and ``nn_preview`` with ``output = "twist"``).

    Parameters
    ----------
    law : Controller
        A voltage-output controller.
    output : {"voltage", "twist"}
        What the law commands: its voltages, or the twist they hold at steady state.
    wheel_bandwidth, wheel_feedforward : optional
        Of the :class:`TwistDrive` (:func:`with_wheel_loop`); only with ``output = "twist"``.

    Raises
    ------
    ConfigError
        Naming ``controller.output``, ``controller.wheel_bandwidth`` or
        ``controller.wheel_feedforward``, for a bad value or a wheel option without a twist.
    """
    if check_output(output) == "twist":
        law = SteadyStateTwist(law)
    return with_wheel_loop(law, wheel_bandwidth, wheel_feedforward)
