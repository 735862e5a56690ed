"""Kanayama's kinematic tracking law driven through the dynamics by computed torque.

A position-aware tracker for comparison with the paper's heading/speed loops.

Kinematic law (Kanayama, Kimura, Miyazaki and Noguchi, 1990) on the robot-frame errors of
:func:`agvtrack.metrics.robot_frame_errors` (``e1`` along-track, ``e2`` cross-track,
``e3 = wrap(θ_r − θ)``)::

    v_c = v_r cos e3 + k_x e1
    ω_c = ω_r + v_r (k_y e2 + σ k_θ sin e3),   σ = sign(v_r) (σ = 1 for v_r ≥ 0)

that is ``ω_c = ω_r + v_r k_y e2 + |v_r| k_θ sin e3``. For ``v_r ≥ 0`` this is Kanayama's law;
``σ`` keeps it stable for a reference driven in reverse (``v_r < 0``). With Kanayama's
``V = (e1² + e2²)/2 + (1 − cos e3)/k_y`` and ``v = v_c, ω = ω_c`` the error dynamics below give::

    V̇ = −k_x e1² + v_r e2 sin e3 − sin e3 (v_r k_y e2 + σ v_r k_θ sin e3)/k_y
      = −k_x e1² − |v_r| k_θ sin² e3 / k_y  ≤ 0

The cross-track term must keep the sign of ``v_r`` (it cancels ``v_r e2 sin e3``, which comes
from ``ė2``), the heading term must not: with ``σ = 1`` a reversing reference gives
``+|v_r| k_θ sin² e3 / k_y``. Linearised on a straight line, ``(e2, e3)`` has the characteristic
polynomial ``s² + σ v_r k_θ s + v_r² k_y``: the heading term is the damping, negative (an
oscillation that grows) with ``σ = 1`` and ``v_r < 0``, ``|v_r| k_θ > 0`` with ``σ = sign(v_r)``.
The along-track part is sign-free (``ė1 = ω e2 − k_x e1`` on the law), and so is the computed
torque. ``ω_c`` is continuous where ``v_r`` changes sign; at ``v_r = 0`` the lateral error is
not controllable, whatever the law.

Computed torque (Fierro and Lewis, 1997) makes the measured velocities ``q = [v, ω]`` follow
``q_c = [v_c, ω_c]`` with rate ``k4``::

    τ = B̄⁻¹ [ M̄ (q̇_c + k4 (q_c − q)) + C̄(q) q + F̄ q ]

with the reduced matrices of :class:`agvtrack.vehicle.Vehicle`: ``M̄`` (``mass_matrix``), ``C̄``
(``coriolis_matrix``), ``F̄ = diag(d11, d22)`` (``friction_matrix``) and
``B̄ = (1/r)[[1, 1], [L, −L]]`` (``input_matrix``). The wheel torques become voltages through
:meth:`~agvtrack.vehicle.Vehicle.voltages_for_torques`.

The feed-forward ``q̇_c`` is computed analytically from the error dynamics (no finite
differences)::

    ė1 = ω e2 − v + v_r cos e3,   ė2 = −ω e1 + v_r sin e3,   ė3 = ω_r − ω
    v̇_c = v̇_r cos e3 − v_r sin e3 ė3 + k_x ė1
    ω̇_c = ω̇_r + v̇_r (k_y e2 + σ k_θ sin e3) + v_r (k_y ė2 + σ k_θ cos e3 ė3)

using the measured ``v, ω`` and the reference's ``dv, domega`` (``σ`` is piecewise constant).

With ``output="twist"`` the controller stops before the computed torque: ``step`` returns the
kinematic command ``[v_c, ω_c]`` [m/s, rad/s] for a base that closes its own wheel-speed loops
(:class:`agvtrack.control.twist.TwistDrive` is that loop in simulation; ``docs/twist.md``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control._model_based import ModelBasedController, computed_torques
from agvtrack.control.base import KanayamaLaw, Observation
from agvtrack.control.twist import Output, check_output, refuse_law_export
from agvtrack.metrics import robot_frame_errors
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = ["KanayamaController"]


class KanayamaController(ModelBasedController):
    """Kanayama kinematic tracking + Fierro–Lewis computed-torque velocity loop.

    Parameters
    ----------
    vehicle_params : VehicleParams or Vehicle, optional
        Model used for the computed torque (defaults: Tables 1 and 2). It may differ from the
        simulated plant to study model mismatch, and may have one value per batch member.
    kx : float
        Along-track gain ``k_x`` [1/s].
    ky : float
        Cross-track gain ``k_y`` [1/m²].
    ktheta : float
        Heading gain ``k_θ`` [1/m].
    k4 : float
        Velocity-loop rate ``k4`` [1/s].
    sample_time : float
        Sampling period [s].
    voltage_limit : float, optional
        Symmetric motor voltage limit [V] (``None``: unlimited).
    name : str
        Label in results.
    output : {"voltage", "twist"}
        What :meth:`step` returns: the computed-torque voltages ``[E_R, E_L]`` [V], or the
        kinematic command ``[v_c, ω_c]`` [m/s, rad/s] (``k4`` and ``voltage_limit`` then unused
        here; :class:`~agvtrack.control.twist.TwistDrive` drives the motors).

    Notes
    -----
    Gains may be arrays of shape ``(B,)`` (one per batch member). With ``k_x, k_y, k_θ > 0``
    the law is asymptotically stable for a reference speed bounded away from zero, forwards
    (``v_r > 0``, Kanayama's law) or reversing (``v_r < 0``, through ``σ = sign(v_r)``; see
    the module docstring).
    """

    compiled_law: ClassVar[str | None] = "kanayama"

    # DEFAULTS (for default() and tuners) are the constructor's defaults of these
    PER_MEMBER = ("kx", "ky", "ktheta", "k4")
    MODEL_PER_MEMBER = True
    #: The last commanded speed [m/s] and yaw rate [rad/s], shape ``(B,)``, for inspection.
    v_command: np.ndarray | None = None
    omega_command: np.ndarray | None = None

    def __init__(
        self,
        vehicle_params: VehicleParams | Vehicle | None = None,
        kx: ArrayLike = 1.0,
        ky: ArrayLike = 16.0,
        ktheta: ArrayLike = 8.0,
        k4: ArrayLike = 5.0,
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        name: str = "kanayama",
        output: Output = "voltage",
    ) -> None:
        self.output = check_output(output)
        self._configure(vehicle_params, locals())

    def law(self) -> KanayamaLaw:
        """The controller's voltage law (for the compiled loop and the exporters).

        Raises
        ------
        ConfigError
            Naming ``controller.output`` for a twist-output controller.
        """
        refuse_law_export(self)
        return KanayamaLaw(
            kx=self.kx,
            ky=self.ky,
            ktheta=self.ktheta,
            k4=self.k4,
            voltage_limit=self.voltage_limit,
            model=self.vehicle,
        )

    def reset(self, batch_size: int) -> None:
        """No memory besides the last command; checks the batch size against array gains."""
        b = self._start_batch(batch_size)
        self.v_command = np.zeros(b)
        self.omega_command = np.zeros(b)

    def commands(self, obs: Observation) -> tuple[np.ndarray, ...]:
        """Kinematic commands and their time derivatives.

        Returns
        -------
        v_c, omega_c, dv_c, domega_c : ndarray, shape (B,)
            Commanded speed [m/s], yaw rate [rad/s] and their derivatives [m/s², rad/s²].
        """
        s = obs.state
        ref = obs.reference
        x, y, th, v, w = s[:, 0], s[:, 1], s[:, 2], s[:, 3], s[:, 4]
        e1, e2, e3 = robot_frame_errors(ref.x, ref.y, ref.theta, x, y, th)
        vr, wr, dvr, dwr = ref.v, ref.omega, ref.dv, ref.domega
        c3 = np.cos(e3)
        s3 = np.sin(e3)
        # σ k_θ: the heading term stays damping when reversing (σ = 1 exactly for v_r >= 0)
        heading_gain = np.where(vr < 0.0, -self.ktheta, self.ktheta)
        v_c = vr * c3 + self.kx * e1
        w_c = wr + vr * (self.ky * e2 + heading_gain * s3)
        de1 = w * e2 - v + vr * c3
        de2 = -w * e1 + vr * s3
        de3 = wr - w
        dv_c = dvr * c3 - vr * s3 * de3 + self.kx * de1
        dw_c = (
            dwr
            + dvr * (self.ky * e2 + heading_gain * s3)
            + vr * (self.ky * de2 + heading_gain * c3 * de3)
        )
        return v_c, w_c, dv_c, dw_c

    def wheel_torques(self, obs: Observation) -> np.ndarray:
        """Computed-torque wheel torques ``[τ_R, τ_L]`` [N·m], shape ``(B, 2)``."""
        s = obs.state
        v_c, w_c, dv_c, dw_c = self.commands(obs)
        q_c = np.stack((v_c, w_c), axis=-1)
        dq_c = np.stack((dv_c, dw_c), axis=-1)
        k4 = np.asarray(self.k4, dtype=float)[..., None]
        torques = computed_torques(self.vehicle, s, dq_c + k4 * (q_c - s[:, 3:5]))
        self.v_command, self.omega_command = v_c, w_c
        return torques

    def twist(self, obs: Observation) -> np.ndarray:
        """The kinematic command ``[v_c, ω_c]`` [m/s, rad/s], shape ``(B, 2)``."""
        v_c, w_c, _, _ = self.commands(obs)
        self.v_command, self.omega_command = v_c, w_c
        return np.stack((v_c, w_c), axis=-1)

    def step(self, obs: Observation) -> np.ndarray:
        """Voltages ``[E_R, E_L]`` [V] that realise the computed torques, or with
        ``output="twist"`` the kinematic command ``[v_c, ω_c]`` [m/s, rad/s]; shape ``(B, 2)``."""
        self._check_observation(obs)
        if self.output == "twist":
            return self.twist(obs)
        torques = self.wheel_torques(obs)
        voltages = np.asarray(self.vehicle.voltages_for_torques(obs.state, torques), dtype=float)
        if self.voltage_limit is not None:
            voltages = np.clip(voltages, -self.voltage_limit, self.voltage_limit)
        return voltages

    def config(self) -> dict[str, Any]:
        """As :meth:`ModelBasedController.config`, with ``output`` when it is ``"twist"``."""
        out = super().config()
        return out | {"output": self.output} if self.output == "twist" else out
