"""Pure pursuit on the reference path with a PI speed loop, driven through the motors.

Steering (Coulter, 1992): the look-ahead point ``P`` is the first point of the reference path,
ahead of the path point nearest to the vehicle, at distance ``L`` (``lookahead``) from P0. In
the robot frame ``P = (d cos α, d sin α)``; the arc through P0, tangent to the heading, through
``P`` has the curvature::

    κ = 2 sin α / d = 2 y_P / d²            (d = L unless the path ends first)

Speed and yaw-rate commands, with an optional along-track term that keeps the vehicle on the
reference's timing (``k_along = 0`` is classical pure pursuit at the reference speed)::

    v_c = v_r + k_along e1,    ω_c = κ v_c

Velocity loops by computed torque (as :mod:`agvtrack.control.kanayama`), a PI on the speed and
a P on the yaw rate, with the reference's accelerations as feed-forward::

    a_v = v̇_r + k_p (v_c − v) + I,    I_k = I_{k−1} + k_i h (v_c − v)_k
    a_ω = ω̇_r + k_ω (ω_c − ω)
    τ = B̄⁻¹ [M̄ a + C̄(q) q + F̄ q],    E = motor inverse of τ at the measured wheel speeds

Anti-windup (conditional integration): when a voltage is clipped, by the controller's own
``voltage_limit`` or by the actuator (reported through :meth:`PurePursuitController.applied`),
the last integrator step is undone if it pushed that voltage further into the limit (the
integrator raises both voltages).

The path comes from ``reference`` (a :class:`~agvtrack.trajectory.Reference`, sampled on a time
window around the current time) or, without one, from the observation's reference sample
extrapolated as an arc of constant ``v_r, ω_r`` (:func:`arc_window`), which is exact on
circles and lines.

With ``output="twist"`` the controller stops before the velocity loops: ``step`` returns
``[v_c, ω_c]`` [m/s, rad/s] (the speed PI, the yaw-rate gain and the computed torque are then
unused; :class:`agvtrack.control.twist.TwistDrive` closes the wheel-speed loops below it).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control._model_based import (
    ModelBasedController,
    computed_torques,
    reference_fields,
)
from agvtrack.control.base import Observation, PurePursuitLaw
from agvtrack.control.twist import Output, check_output, refuse_law_export
from agvtrack.errors import ConfigError
from agvtrack.metrics import robot_frame_errors
from agvtrack.trajectory import Reference, make_reference
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "PurePursuitController",
    "arc_window",
    "as_reference",
    "reference_window",
    "lookahead_point",
]


def arc_window(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    v: np.ndarray,
    omega: np.ndarray,
    tau: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses at times ``t + τ`` of a reference moving with constant ``v, ω`` from ``(x, y, θ)``.

    ``θ(τ) = θ + ω τ``; ``x(τ) = x + v τ [cos θ sinc(ωτ) − sin θ cosc(ωτ)]``,
    ``y(τ) = y + v τ [sin θ sinc(ωτ) + cos θ cosc(ωτ)]`` with ``sinc u = sin u / u`` and
    ``cosc u = (1 − cos u)/u`` (both continuous at ``u = 0``).

    Parameters
    ----------
    x, y, theta, v, omega : ndarray, shape (B,)
        Reference pose [m, m, rad], speed [m/s] and yaw rate [rad/s] at the current time.
    tau : ndarray, shape (N,)
        Time offsets [s].

    Returns
    -------
    x, y, theta : ndarray, shape (B, N)
    """
    u = omega[:, None] * tau[None, :]
    half = 0.5 * u
    sinc = np.sinc(u / np.pi)
    cosc = half * np.sinc(half / np.pi) ** 2
    dist = v[:, None] * tau[None, :]
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    return (
        x[:, None] + dist * (c * sinc - s * cosc),
        y[:, None] + dist * (s * sinc + c * cosc),
        theta[:, None] + u,
    )


def reference_window(
    obs: Observation, tau: np.ndarray, reference: Reference | None = None
) -> tuple[np.ndarray, ...]:
    """The reference at times ``obs.t + τ`` for every member: ``x, y, θ, v`` of shape (B, N).

    From ``reference`` if given (one reference for the batch), else :func:`arc_window` of the
    observation's sample (constant ``v`` over the window).
    """
    b = obs.state.shape[0]
    if reference is not None:
        s = reference.sample(obs.t + tau)
        shape = (b, tau.size)
        return tuple(np.broadcast_to(getattr(s, f), shape) for f in ("x", "y", "theta", "v"))
    x, y, th, v, w, _, _ = reference_fields(obs.reference, b)
    px, py, pth = arc_window(x, y, th, v, w, tau)
    return px, py, pth, np.broadcast_to(v[:, None], px.shape)


def lookahead_point(
    path_x: np.ndarray, path_y: np.ndarray, x: np.ndarray, y: np.ndarray, lookahead: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """The pure-pursuit target on a sampled path (polyline), one per member.

    The first crossing of the circle of radius ``L`` around ``(x, y)`` by the polyline after
    its vertex nearest to ``(x, y)``. If the vehicle is farther than ``L`` from the path, the
    vertex an arc length ``L`` beyond the nearest one; if the window ends first, its last vertex.

    Parameters
    ----------
    path_x, path_y : ndarray, shape (B, N)
        Path vertices in travel order [m].
    x, y : ndarray, shape (B,)
        Vehicle position P0 [m].
    lookahead : float or ndarray of shape (B,)
        ``L`` [m].

    Returns
    -------
    px, py : ndarray, shape (B,)
        Target point [m].
    """
    big_l = np.broadcast_to(np.asarray(lookahead, float), x.shape)[:, None]
    dx = path_x - x[:, None]
    dy = path_y - y[:, None]
    dist = np.hypot(dx, dy)
    rows = np.arange(x.size)
    n = path_x.shape[1]
    nearest = np.argmin(dist, axis=1)
    ahead = np.arange(n)[None, :] > nearest[:, None]
    previous = np.concatenate((dist[:, :1], dist[:, :-1]), axis=1)
    cross = ahead & (dist >= big_l) & (previous < big_l)
    has_cross = cross.any(axis=1)
    j = np.where(has_cross, np.argmax(cross, axis=1), 1)
    # segment p_{j-1} + s (p_j − p_{j-1}) meets the circle |p − P0| = L at the larger root
    ax = path_x[rows, j] - path_x[rows, j - 1]
    ay = path_y[rows, j] - path_y[rows, j - 1]
    bx, by = dx[rows, j - 1], dy[rows, j - 1]
    aa = ax * ax + ay * ay
    ab = ax * bx + ay * by
    bb_l = bx * bx + by * by - big_l[:, 0] ** 2
    s = (-ab + np.sqrt(np.maximum(ab * ab - aa * bb_l, 0.0))) / np.where(aa > 0, aa, 1.0)
    s = np.clip(s, 0.0, 1.0)
    cx = path_x[rows, j - 1] + s * ax
    cy = path_y[rows, j - 1] + s * ay
    # fallback: arc length L beyond the nearest vertex (or the window's end)
    seg = np.hypot(np.diff(path_x, axis=1), np.diff(path_y, axis=1))
    arc = np.concatenate((np.zeros((x.size, 1)), np.cumsum(seg, axis=1)), axis=1)
    beyond = ahead & (arc - arc[rows, nearest][:, None] >= big_l)
    k = np.where(beyond.any(axis=1), np.argmax(beyond, axis=1), n - 1)
    return np.where(has_cross, cx, path_x[rows, k]), np.where(has_cross, cy, path_y[rows, k])


def as_reference(value: Reference | dict | None, where: str = "controller.reference") -> Any:
    """A :class:`Reference`, built from a table ``{"name": ..., **options}`` if need be.

    Raises
    ------
    ConfigError
        For anything else, or for a table that :func:`~agvtrack.trajectory.make_reference`
        rejects.
    """
    if value is None or isinstance(value, Reference):
        return value
    if isinstance(value, dict):
        spec = dict(value)
        if "name" not in spec:
            raise ConfigError(f"{where}.name", None, "a reference name")
        return make_reference(spec.pop("name"), **spec)
    raise ConfigError(where, type(value).__name__, "a Reference or a table {name = ..., ...}")


class PurePursuitController(ModelBasedController):
    """Pure pursuit with along-track speed correction, PI speed loop and computed torque.

    Parameters
    ----------
    vehicle_params : VehicleParams or Vehicle, optional
        The controller's model (scalar parameters; Tables 1 and 2 by default).
    reference : Reference or dict, optional
        The path to pursue (a table ``{"name": "circle", ...}`` is built by
        :func:`~agvtrack.trajectory.make_reference`); without it the observation's sample
        is extrapolated as an arc (exact on circles and lines).
    lookahead : float
        Look-ahead distance ``L`` [m], > 0.
    k_along : float
        Along-track gain [1/s], >= 0 (0: classical pure pursuit at the reference speed).
    kp_speed : float
        Speed-loop proportional rate ``k_p`` [1/s], >= 0.
    ki_speed : float
        Speed-loop integral gain ``k_i`` [1/s²], >= 0.
    k_yaw_rate : float
        Yaw-rate loop rate ``k_ω`` [1/s], >= 0.
    sample_time : float
        Sampling period [s].
    voltage_limit : float, optional
        Symmetric motor voltage limit [V] (``None``: unlimited).
    window : (float, float)
        Time window ``[t + start, t + end]`` [s] of the sampled path, ``start <= 0 < end``.
    window_points : int
        Samples in the window (>= 3).
    name : str
        Label in results.
    output : {"voltage", "twist"}
        What :meth:`step` returns: voltages ``[E_R, E_L]`` [V], or the pursuit command
        ``[v_c, ω_c]`` [m/s, rad/s] (see the module docstring).

    Notes
    -----
    Every gain and ``lookahead`` may be an array of shape ``(B,)`` (one per member). The
    defaults (:data:`DEFAULTS`) are not tuned yet: ``L = 0.5 m`` (two seconds of travel at the
    paper's 0.25 m/s), a critically damped speed loop (double pole at −2.5 /s, ``k_i = k_p²/4``),
    a yaw-rate loop at 10 /s and ``k_along = 1 /s``. :data:`TUNABLE` gives the search bounds.
    """

    compiled_law: ClassVar[str | None] = "pure_pursuit"

    DEFAULTS: ClassVar[dict[str, float]] = {
        "lookahead": 0.5,
        "k_along": 1.0,
        "kp_speed": 5.0,
        "ki_speed": 6.25,
        "k_yaw_rate": 10.0,
    }
    #: Tunable parameters: name -> (lower bound, upper bound, unit).
    TUNABLE: ClassVar[dict[str, tuple[float, float, str]]] = {
        "lookahead": (0.1, 3.0, "m"),
        "k_along": (0.0, 10.0, "1/s"),
        "kp_speed": (0.0, 50.0, "1/s"),
        "ki_speed": (0.0, 200.0, "1/s^2"),
        "k_yaw_rate": (0.0, 50.0, "1/s"),
    }

    def __init__(
        self,
        vehicle_params: VehicleParams | Vehicle | None = None,
        reference: Reference | dict | None = None,
        lookahead: ArrayLike = DEFAULTS["lookahead"],
        k_along: ArrayLike = DEFAULTS["k_along"],
        kp_speed: ArrayLike = DEFAULTS["kp_speed"],
        ki_speed: ArrayLike = DEFAULTS["ki_speed"],
        k_yaw_rate: ArrayLike = DEFAULTS["k_yaw_rate"],
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        window: tuple[float, float] = (-2.0, 8.0),
        window_points: int = 201,
        name: str = "pure_pursuit",
        output: Output = "voltage",
    ) -> None:
        self.output = check_output(output)
        self._configure(vehicle_params, locals(), positive=("lookahead",))
        self.reference: Reference | None = as_reference(reference)
        w = np.asarray(window, dtype=float)
        if w.shape != (2,) or not np.all(np.isfinite(w)) or not w[0] <= 0 < w[1]:
            raise ConfigError("controller.window", window, "[start, end] [s], start <= 0 < end")
        self.window = (float(w[0]), float(w[1]))
        if int(window_points) != window_points or window_points < 3:
            raise ConfigError("controller.window_points", window_points, "an integer >= 3")
        self.window_points = int(window_points)
        self._tau = np.linspace(*self.window, self.window_points)
        self.integral: np.ndarray | None = None
        self.curvature: np.ndarray | None = None

    def law(self) -> PurePursuitLaw:
        """The controller's voltage law (for the compiled loop).

        Raises
        ------
        ConfigError
            Naming ``controller.output`` for a twist-output controller.
        """
        refuse_law_export(self)
        return PurePursuitLaw(
            lookahead=self.lookahead,
            k_along=self.k_along,
            kp_speed=self.kp_speed,
            ki_speed=self.ki_speed,
            k_yaw_rate=self.k_yaw_rate,
            voltage_limit=self.voltage_limit,
            sample_time=self.sample_time,
            window_offsets=self._tau,
            reference=self.reference,
            model=self.vehicle,
        )

    def reset(self, batch_size: int) -> None:
        """Clear the speed integrator; checks array gains against the batch size."""
        b = self._start_batch(batch_size)
        self.integral = np.zeros(b)
        self.curvature = np.zeros(b)
        self._increment = np.zeros(b)
        self._command = np.zeros((b, 2))

    def steering(self, obs: Observation) -> np.ndarray:
        """Pure-pursuit curvature ``κ = 2 y_P / d²`` [1/m], shape ``(B,)``."""
        s = obs.state
        px, py, _, _ = reference_window(obs, self._tau, self.reference)
        tx, ty = lookahead_point(px, py, s[:, 0], s[:, 1], self.lookahead)
        dx, dy = tx - s[:, 0], ty - s[:, 1]
        c, sn = np.cos(s[:, 2]), np.sin(s[:, 2])
        lateral = -sn * dx + c * dy
        d2 = dx * dx + dy * dy
        return np.where(d2 > 0, 2.0 * lateral / np.where(d2 > 0, d2, 1.0), 0.0)

    def twist(self, obs: Observation) -> np.ndarray:
        """The pursuit command ``[v_r + k_along e1, κ v_c]`` [m/s, rad/s], shape ``(B, 2)``."""
        s = obs.state
        xr, yr, thr, vr, _, _, _ = reference_fields(obs.reference, s.shape[0])
        e1, _, _ = robot_frame_errors(xr, yr, thr, s[:, 0], s[:, 1], s[:, 2])
        kappa = self.steering(obs)
        self.curvature = kappa
        v_c = vr + self.k_along * e1
        return np.stack((v_c, kappa * v_c), axis=-1)

    def step(self, obs: Observation) -> np.ndarray:
        """Voltages ``[E_R, E_L]`` [V], or with ``output="twist"`` the command ``[v_c, ω_c]``
        [m/s, rad/s] of :meth:`twist`; shape ``(B, 2)``."""
        self._check_observation(obs)
        if self.output == "twist":
            return self.twist(obs)
        s = obs.state
        xr, yr, thr, vr, wr, dvr, dwr = reference_fields(obs.reference, self._batch)
        e1, _, _ = robot_frame_errors(xr, yr, thr, s[:, 0], s[:, 1], s[:, 2])
        kappa = self.steering(obs)
        v_c = vr + self.k_along * e1
        w_c = kappa * v_c
        e_v = v_c - s[:, 3]
        self._increment = self.ki_speed * self.sample_time * e_v
        self.integral = self.integral + self._increment
        accel = np.stack(
            (
                dvr + self.kp_speed * e_v + self.integral,
                dwr + self.k_yaw_rate * (w_c - s[:, 4]),
            ),
            axis=-1,
        )
        torques = computed_torques(self.vehicle, s, accel)
        voltages = np.asarray(self.vehicle.voltages_for_torques(s, torques), dtype=float)
        self.curvature = kappa
        self._command = voltages
        if self.voltage_limit is not None:
            clipped = np.clip(voltages, -self.voltage_limit, self.voltage_limit)
            if not np.array_equal(clipped, voltages):
                self.applied(clipped)
            voltages = clipped
        return voltages

    def applied(self, voltages: np.ndarray) -> None:
        """Anti-windup: undo the last integrator step where it pushed a clipped voltage on."""
        if self.integral is None:
            return
        high = np.any(voltages < self._command, axis=1)
        low = np.any(voltages > self._command, axis=1)
        undo = (high & (self._increment > 0)) | (low & (self._increment < 0))
        self.integral = np.where(undo, self.integral - self._increment, self.integral)
        self._increment = np.where(undo, 0.0, self._increment)

    def config(self) -> dict[str, Any]:
        out = super().config() | {
            "reference": None if self.reference is None else self.reference.to_dict(),
            "window": list(self.window),
            "window_points": self.window_points,
        }
        return out | {"output": self.output} if self.output == "twist" else out
