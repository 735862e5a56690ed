"""The controller interface and the two-loop structure shared by PID, FOPID and neural control.

A controller sees an :class:`Observation` (time, measured state, reference at that time) every
``sample_time`` seconds and returns the two motor voltages, which the simulator holds until the
next sample (zero-order hold). Everything is batch-first: ``state`` has shape ``(B, n)`` and the
returned voltages ``(B, 2)``, so one controller object drives a whole batch of vehicles.

The paper's controllers are two single-input loops: the heading error drives one loop, the speed
error the other. :class:`TwoLoopController` holds that structure once, and a *channel*
(:class:`Channel`) is the single-input law inside a loop: an integer PID, a fractional PID, or a
neural network.

The simulator's compiled loop (:mod:`agvtrack.sim.kernels`) knows no concrete controller: a
class declares the compiled law it implements in its ``compiled_law`` class attribute (a family
name of :mod:`agvtrack.sim._families` for a controller, a channel law for a channel), and the
packers read only the public descriptors defined here (``law()`` of the controller or channel,
:meth:`agvtrack.vehicle.Vehicle.constants`). Only the class that sets the attribute qualifies
(:func:`compiled_law_of`): a subclass, which may override ``step``, runs the NumPy loop unless
it declares the law again.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, get_args

import numpy as np

from agvtrack._validate import positive
from agvtrack.errors import ConfigError
from agvtrack.metrics import heading_error, speed_error
from agvtrack.trajectory import ReferenceSample

Topology = Literal["paper", "mixer"]
TOPOLOGIES: tuple[str, ...] = get_args(Topology)

#: ``Channel.compiled_law`` of a channel whose ``law(dt)`` is a :class:`PIDLaw`.
CHANNEL_PID = "pid"
#: ``Channel.compiled_law`` of a channel ``net(features(error))`` (a neural channel).
CHANNEL_MLP = "mlp"
#: ``compiled_law`` of a feature extractor whose ``law(dt)`` is a unit-gain :class:`PIDLaw`
#: (``"fopid"`` features) or ``None`` (tapped delays).
FEATURE_EXTRACTOR = "features"


def compiled_law_of(obj: object) -> str | None:
    """The compiled law ``obj``'s own class declares (``None``: it runs on the NumPy path).

    Only the ``compiled_law`` set on ``type(obj)`` itself counts, not one it inherits: a
    subclass may change the law (override ``step``) without the compiled code following.
    """
    law = vars(type(obj)).get("compiled_law")
    return law if isinstance(law, str) else None


@dataclass(frozen=True)
class Observation:
    """What a controller sees at one sampling instant.

    Attributes
    ----------
    t : float
        Sampling instant [s].
    state : ndarray, shape (B, n)
        Measured state ``[x, y, θ, v, ω, ...]`` (measurement noise already added) [SI units].
    reference : ReferenceSample
        The reference at time ``t`` (scalar-shaped fields).
    """

    t: float
    state: np.ndarray
    reference: ReferenceSample


class Controller(ABC):
    """A sampled, batch-first controller with ``reset`` and ``step``.

    Attributes
    ----------
    sample_time : float
        Sampling period [s]; the simulator calls :meth:`step` every ``sample_time`` seconds.
    compiled_law : str or None
        Class attribute: the family of the compiled loop this exact class implements (a name
        of :mod:`agvtrack.sim._families`), ``None`` for none (see :func:`compiled_law_of`).
    """

    sample_time: float = 0.01
    name: str = "controller"
    compiled_law: ClassVar[str | None] = None

    @abstractmethod
    def reset(self, batch_size: int) -> None:
        """Clear the internal state for a new run of ``batch_size`` vehicles."""

    @abstractmethod
    def step(self, obs: Observation) -> np.ndarray:
        """Return the motor voltages ``[E_R, E_L]`` [V], shape ``(B, 2)``, for this sample."""

    def applied(self, voltages: np.ndarray) -> None:  # noqa: B027 - optional hook
        """Learn which voltages the actuator actually applied after the last :meth:`step`.

        The simulator calls this when its actuator limit clipped the output, so that
        controllers with integral action can protect their integrators (anti-windup) against
        saturation they did not cause themselves. The default ignores it.

        Parameters
        ----------
        voltages : ndarray, shape (B, 2)
            Applied ``[E_R, E_L]`` [V].
        """

    def config(self) -> dict:
        """Return a JSON-able description of the controller (for run records)."""
        return {"name": self.name, "sample_time": self.sample_time}


class Channel(ABC):
    """A single-input, single-output sampled control law acting on a batch of error signals.

    Attributes
    ----------
    compiled_law : str or None
        Class attribute: the channel law the compiled loops implement for this exact class
        (:data:`CHANNEL_PID`: its ``law(dt)`` is a :class:`PIDLaw`; :data:`CHANNEL_MLP`: a
        network of its ``net`` on the features of its ``features``, whose own class declares
        :data:`FEATURE_EXTRACTOR`), ``None`` for none.
    """

    compiled_law: ClassVar[str | None] = None

    @abstractmethod
    def reset(self, batch_size: int) -> None:
        """Clear the channel's memory for ``batch_size`` independent signals."""

    @abstractmethod
    def step(self, error: np.ndarray, dt: float) -> np.ndarray:
        """Return the control output for the error samples ``error`` (shape ``(B,)``).

        Parameters
        ----------
        error : ndarray, shape (B,)
            Error signal at this sample.
        dt : float
            Sampling period [s].
        """

    def feedback(self, applied: np.ndarray) -> None:  # noqa: B027 - optional hook
        """Tell the channel which output was actually applied (after saturation).

        Channels with integral action use this for anti-windup; the default ignores it.
        """

    def config(self) -> dict:
        """Return a JSON-able description of the channel."""
        return {"type": type(self).__name__}


@dataclass(frozen=True)
class PIDLaw:
    """The discrete (fractional-order) PID law of one channel at a sampling period, as the
    compiled loop and the exporters read it (:meth:`PIDChannel.law`).

    Every constructor parameter of :class:`~agvtrack.control.pid.PIDChannel` is here (resolved
    for the sampling period); a :class:`~agvtrack.control.fopid.FOPIDChannel`'s own
    parameters are realised in its two operators.

    Attributes
    ----------
    kp, ki, kd : float or ndarray (B,)
        Proportional, integral [1/s] and derivative [s] gains.
    derivative_filter : float or ndarray (B,)
        Time constant ``τ_f`` [s] of the derivative filter (0: none).
    output_limits : (float, float) or None
        Output clipping ``(lo, hi)``.
    anti_windup : {"clamp", "back_calculation", "none"}
    tracking_time : float or ndarray (B,)
        Back-calculation tracking time [s] used at this period (at least the period).
    sample_time : float
        The sampling period [s] the law is for.
    integral_operator, derivative_operator : object or None
        The fractional operators in front of the integrator (``s^(1−λ)``) and the
        differentiator (``s^(μ−1)``): ``None`` where the operator is the identity (an
        integer PID, an order of 0), else the channel's streaming operator object
        (:class:`~agvtrack.fractional.SOSFilter` or :class:`~agvtrack.fractional.GLStream`).
    """

    kp: Any
    ki: Any
    kd: Any
    derivative_filter: Any
    output_limits: tuple[float, float] | None
    anti_windup: str
    tracking_time: Any
    sample_time: float
    integral_operator: Any = None
    derivative_operator: Any = None


@dataclass(frozen=True)
class LQRLaw:
    """A reset :class:`~agvtrack.control.lqr.LQRController`'s scheduled law
    (:meth:`~agvtrack.control.lqr.LQRController.law`).

    Attributes
    ----------
    speeds, yaw_rates : ndarray
        The scheduling grid in ``v_r`` [m/s] and ``ω_r`` [rad/s] (evenly spaced).
    gain_table : ndarray, shape (D, n_v, n_ω, 2, n_errors)
        The gains at the grid nodes of each of ``D`` distinct designs [V per error unit], for a
        reference driven forwards (``v_r >= 0``).
    reverse_gain_table : ndarray, shape (D, n_v, n_ω, 2, n_errors)
        The same for a reference driven in reverse (``v_r < 0``): the designs at the nodes
        ``(−speeds, yaw_rates)``, read at ``|v_r|``.
    member_index : ndarray of int, shape (B,)
        The design of each batch member.
    n_errors : int
        5, or 7 with armature inductance (the current errors).
    voltage_limit : float or None
        The controller's own limit [V].
    model : Vehicle
        The model of the feed-forward (computed torque through the motor inverse).
    """

    speeds: np.ndarray
    yaw_rates: np.ndarray
    gain_table: np.ndarray
    reverse_gain_table: np.ndarray
    member_index: np.ndarray
    n_errors: int
    voltage_limit: float | None
    model: Any


@dataclass(frozen=True)
class PurePursuitLaw:
    """A :class:`~agvtrack.control.pure_pursuit.PurePursuitController`'s law
    (:meth:`~agvtrack.control.pure_pursuit.PurePursuitController.law`).

    Attributes
    ----------
    lookahead : float or ndarray (B,)
        Look-ahead distance [m].
    k_along, kp_speed, ki_speed, k_yaw_rate : float or ndarray (B,)
        Along-track gain [1/s], speed-loop gains [1/s, 1/s²] and yaw-rate gain [1/s].
    voltage_limit : float or None
        The controller's own limit [V].
    sample_time : float
        [s].
    window_offsets : ndarray
        Time offsets [s] of the path window's points around the reference sample.
    reference : Reference or None
        The path the window is sampled from (``None``: extrapolated as an arc).
    model : Vehicle
        The model of the computed torque.
    """

    lookahead: Any
    k_along: Any
    kp_speed: Any
    ki_speed: Any
    k_yaw_rate: Any
    voltage_limit: float | None
    sample_time: float
    window_offsets: np.ndarray
    reference: Any
    model: Any


@dataclass(frozen=True)
class KanayamaLaw:
    """A :class:`~agvtrack.control.kanayama.KanayamaController`'s law
    (:meth:`~agvtrack.control.kanayama.KanayamaController.law`).

    Attributes
    ----------
    kx : float or ndarray (B,)
        Along-track gain [1/s].
    ky : float or ndarray (B,)
        Cross-track gain [1/m²].
    ktheta : float or ndarray (B,)
        Heading gain [1/m].
    k4 : float or ndarray (B,)
        Velocity-loop rate [1/s].
    voltage_limit : float or None
        The controller's own limit [V].
    model : Vehicle
        The model of the computed torque.
    """

    kx: Any
    ky: Any
    ktheta: Any
    k4: Any
    voltage_limit: float | None
    model: Any


@dataclass(frozen=True)
class NNTrackerLaw:
    """An :class:`~agvtrack.control.nn_tracker.NNTrackerController`'s law
    (:meth:`~agvtrack.control.nn_tracker.NNTrackerController.law`): the model's computed torque
    plus a ``tanh``-then-linear network on scaled features, its output scaled.

    Attributes
    ----------
    version : str or None
        The version of the law (the class's ``KERNEL_LAW``): the compiled loop runs only the
        version it implements.
    layer_sizes : tuple of int
        ``(n_inputs, hidden, n_outputs)`` of the network.
    weights : ndarray, shape (1 or B, n_params)
        The network's weight vector, shared or one per member.
    feature_scales : ndarray, shape (n_inputs,)
        Each feature's scale (the feature is divided by it) [feature units].
    output_scale : float
        The network output's scale [V].
    voltage_limit : float or None
        The controller's own limit [V].
    model : Vehicle
        The model of the feed-forward.
    """

    version: str | None
    layer_sizes: tuple[int, ...]
    weights: np.ndarray
    feature_scales: np.ndarray
    output_scale: float
    voltage_limit: float | None
    model: Any


@dataclass(frozen=True)
class PreviewTrackerLaw:
    """A :class:`~agvtrack.control.preview_tracker.PreviewTrackerController`'s law
    (:meth:`~agvtrack.control.preview_tracker.PreviewTrackerController.law`): the model's
    computed torque at the reference velocities, a ``tanh``-then-linear network on scaled
    features of the errors and of the reference ahead, and integral action on the along- and
    cross-track errors of the virtual forward robot, bounded and integrated conditionally.

    Attributes
    ----------
    version : str or None
        The version of the law (the class's ``KERNEL_LAW``): the compiled loop and the
        exporters run only the version they implement.
    layer_sizes : tuple of int
        ``(n_inputs, hidden, n_outputs)`` of the network.
    weights : ndarray, shape (1 or B, n_weights)
        The network's weight vector (MATLAB ``getwb`` order), shared or one per member.
    integral_gains : ndarray, shape (1 or B, 2)
        ``[k_along, k_cross]`` [V/(m·s)], shared or one per member (the rows of ``weights``).
    integral_limit : float
        Bound of each integral term [V].
    feature_scales : ndarray, shape (n_inputs,)
        Each feature's scale (the feature is divided by it) [feature units].
    output_scale : float
        The network output's scale [V].
    preview_times : ndarray, shape (P,)
        Times ahead of the current sample at which the network sees the reference [s].
    reference : Reference or None
        The reference the preview is sampled from (``None``: the arc the current sample
        extrapolates).
    voltage_limit : float or None
        The controller's own limit [V].
    sample_time : float
        The integrators' step [s].
    model : Vehicle
        The model of the feed-forward (its constants through :meth:`Vehicle.constants`).
    saturation : {"steer", "clip"}
        How a demand beyond ``voltage_limit`` is met: ``"steer"`` keeps the differential
        (steering) voltage of a member whose feed-forward is within ``steering_margin`` of the
        limit and cuts its common mode, ``"clip"`` clips each wheel; the anti-windup holds the
        along- and cross-track integrators per channel accordingly.
    steering_margin : float
        Margin of the feed-forward below the limit under which ``"steer"`` keeps the
        steering [V].
    """

    version: str | None
    layer_sizes: tuple[int, ...]
    weights: np.ndarray
    integral_gains: np.ndarray
    integral_limit: float
    feature_scales: np.ndarray
    output_scale: float
    preview_times: np.ndarray
    reference: Any
    voltage_limit: float | None
    sample_time: float
    model: Any
    saturation: str
    steering_margin: float


def check_sample_time(sample_time: float) -> float:
    """Validate a controller sampling period [s] (finite, > 0) and return it as a float."""
    return positive("controller.sample_time", sample_time, "s")


def check_voltage_limit(voltage_limit: float | None) -> float | None:
    """Validate a controller output limit [V] (> 0, or ``None`` for none)."""
    if voltage_limit is None:
        return None
    try:
        return positive("controller.voltage_limit", voltage_limit, "V")
    except ConfigError:
        raise ConfigError(
            "controller.voltage_limit", voltage_limit, "a number > 0 [V] or none"
        ) from None


def check_batch(batch_size: int, per_member: Mapping[str, object]) -> int:
    """Validate a batch size against the parameters that may hold one value per member.

    Parameters
    ----------
    batch_size : int
        Number of batch members ``B``, an integer >= 1.
    per_member : mapping
        Field name in messages (``"pid.kp"``) -> value; an array value must have shape
        ``(B,)`` or ``(1,)``.

    Returns
    -------
    int
        ``B``.

    Raises
    ------
    ConfigError
        For a bad batch size, or naming the first parameter whose shape does not fit it.
    """
    if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
        raise ConfigError("batch_size", batch_size, "an integer >= 1")
    b = int(batch_size)
    for field, value in per_member.items():
        if isinstance(value, np.ndarray) and value.shape not in ((b,), (1,)):
            raise ConfigError(field, f"array of shape {value.shape}", f"a number or shape ({b},)")
    return b


def plain(value: float | np.ndarray) -> float | list[float]:
    """A parameter that may be set per member as JSON: a float, or a list of floats."""
    return value.tolist() if isinstance(value, np.ndarray) else float(value)


def check_topology(topology: str) -> Topology:
    """Validate a loop topology name.

    Raises
    ------
    ConfigError
        If ``topology`` is not ``"paper"`` or ``"mixer"``.
    """
    if topology not in TOPOLOGIES:
        raise ConfigError("controller.topology", topology, f"one of {list(TOPOLOGIES)}")
    return topology  # type: ignore[return-value]


def mix(u_heading: np.ndarray, u_speed: np.ndarray, topology: Topology) -> np.ndarray:
    """Map the two loop outputs to motor voltages ``[E_R, E_L]``.

    ``"paper"`` is the paper's pairing (Figure 6): the heading loop drives the right motor and the
    speed loop the left motor. ``"mixer"`` is the sum/difference mixer
    ``E_R = u_speed + u_heading``, ``E_L = u_speed − u_heading``, which decouples the loops
    exactly for a symmetric vehicle.

    Parameters
    ----------
    u_heading, u_speed : ndarray, shape (B,)
        Loop outputs [V].
    topology : {"paper", "mixer"}

    Returns
    -------
    ndarray, shape (B, 2)
    """
    if topology == "paper":
        return np.stack((u_heading, u_speed), axis=-1)
    return np.stack((u_speed + u_heading, u_speed - u_heading), axis=-1)


def unmix(voltages: np.ndarray, topology: Topology) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`mix`: the loop outputs that produce ``voltages`` (shape ``(B, 2)``)."""
    if topology == "paper":
        return voltages[..., 0], voltages[..., 1]
    return 0.5 * (voltages[..., 0] - voltages[..., 1]), 0.5 * (voltages[..., 0] + voltages[..., 1])


class TwoLoopController(Controller):
    """The paper's control structure: heading error and speed error, one channel each.

    The compiled loop runs it (family ``"two_loop"``) when both channels' classes declare
    :data:`CHANNEL_PID`.

    Parameters
    ----------
    heading : Channel
        Law acting on the wrapped heading error ``e_θ = wrap(θ_d − θ)`` [rad] (eq. 60).
    speed : Channel
        Law acting on the speed error ``e_v = v_d − v`` [m/s] (eq. 61).
    topology : {"paper", "mixer"}
        How the loop outputs map to the motors (see :func:`mix`).
    sample_time : float
        Sampling period [s].
    voltage_limit : float, optional
        Symmetric saturation of each motor voltage [V]; the applied (saturated) values are fed
        back to the channels for anti-windup.
    name : str
        Label used in results and reports.
    """

    compiled_law: ClassVar[str | None] = "two_loop"

    def __init__(
        self,
        heading: Channel,
        speed: Channel,
        topology: Topology = "paper",
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        name: str = "two-loop",
    ) -> None:
        self.heading = heading
        self.speed = speed
        self.topology = check_topology(topology)
        self.sample_time = check_sample_time(sample_time)
        self.voltage_limit = check_voltage_limit(voltage_limit)
        self.name = name

    def reset(self, batch_size: int) -> None:
        self.heading.reset(batch_size)
        self.speed.reset(batch_size)

    def errors(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Return the heading and speed errors ``(e_θ, e_v)`` of an observation, each ``(B,)``."""
        ref = obs.reference
        return (
            heading_error(ref.theta, obs.state[:, 2]),
            speed_error(ref.v, obs.state[:, 3]),
        )

    def step(self, obs: Observation) -> np.ndarray:
        e_heading, e_speed = self.errors(obs)
        u_heading = self.heading.step(e_heading, self.sample_time)
        u_speed = self.speed.step(e_speed, self.sample_time)
        voltages = mix(u_heading, u_speed, self.topology)
        if self.voltage_limit is not None:
            voltages = np.clip(voltages, -self.voltage_limit, self.voltage_limit)
            self.applied(voltages)
        return voltages

    def applied(self, voltages: np.ndarray) -> None:
        """Feed the applied voltages back to both channels, through the inverse of the mixer."""
        applied_heading, applied_speed = unmix(voltages, self.topology)
        self.heading.feedback(applied_heading)
        self.speed.feedback(applied_speed)

    def config(self) -> dict:
        return {
            "name": self.name,
            "type": type(self).__name__,
            "topology": self.topology,
            "sample_time": self.sample_time,
            "voltage_limit": self.voltage_limit,
            "heading": self.heading.config(),
            "speed": self.speed.config(),
        }
