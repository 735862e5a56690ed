"""A neural tracker that sees the reference ahead and holds no steady error: ``nn_preview``.

The voltages are the sum of three terms, in the mixer coordinates ``u_s = (E_R + E_L)/2`` and
``u_d = (E_R − E_L)/2``::

    E = E_ff(v_d, ω_d, v̇_d, ω̇_d) + mix( 10 V · MLP(φ) + I )

**Feed-forward** ``E_ff``: the voltages that hold the reference's velocities on the nominal
plant (inverse dynamics and motors, :func:`agvtrack.control.nn_tracker.feedforward_voltages`);
it holds for negative speeds too, so the same law drives forwards and in reverse.

**Network** ``MLP(φ)``: a tansig/purelin network on inputs that mean the same thing on every
reference, at every speed and in either direction (no absolute position, no time). They are
expressed for a *virtual robot that faces the direction of travel* ``d = sign v_d`` (``+1`` at
rest): driving in reverse is driving forwards with the body turned by π, so the errors and
positions in the robot frame, the speeds and the common-mode output change sign with ``d``
while the heading error, the yaw rates and the differential output keep theirs::

    φ = [d e1/0.1 m, d e2/0.1 m, sin e3/0.2, (1 − cos e3)/0.02, d,
         d v_d/0.5 m/s, ω_d/1 rad/s, d (v − v_d)/0.1 m/s, (ω − ω_d)/0.5 rad/s,
         for each preview time τ_k:
             d x_k/0.5 m, d y_k/0.5 m, d v_d(t + τ_k)/0.5 m/s, ω_d(t + τ_k)/1 rad/s]

    E = E_ff + mix(10 V · [d N_s(φ), N_d(φ)] + I)

with the robot-frame errors ``e1`` (along-track), ``e2`` (cross-track), ``e3 = wrap(θ_d − θ)``
of :func:`agvtrack.metrics.robot_frame_errors` and the reference ahead: its position at
``t + τ_k`` in the robot's frame ``(x_k, y_k)`` and its speeds there, for
:data:`PREVIEW_TIMES` (0.2 … 1.0 s). The law is therefore the same function forwards and in
reverse up to the vehicle's own asymmetry (the centre of mass ahead of the axle), which the
feed-forward models and the input ``d`` lets the network learn. The preview is what
lets the law act before a corner or a change of speed; it comes from the reference itself when
the controller is given one (as pure pursuit and NMPC are), else from the arc the current sample
extrapolates (exact on circles and lines).

**Integral action** ``I = clip(k ⊙ z, ±I_max)``: the integrals ``z = ∫[d·e1, d·e2] dt`` of the
virtual robot's along- and cross-track errors (so that the same gains act the right way in
reverse; its common-mode term is turned by ``d`` with the network's), with gains
``k = [k_along, k_cross]``
[V/(m·s)]. Anti-windup by conditional integration: the integrals do not move on a sample whose
voltages reached the limit (the controller's own clip or the actuator's, reported through
:meth:`Controller.applied`), and each is held where its term is ``±I_max``. Under a plant that
differs from the model (motor resistance, wheel radius, payload) this removes the steady error
that a memoryless feedback keeps.

**At the voltage limit** (``saturation="steer"``, the default): where the reference itself
needs nearly all the voltage (its feed-forward within :data:`STEERING_MARGIN` of the limit), a
demand beyond the limit keeps its steering voltage and gives up speed, so the robot slows along
the path instead of leaving it, and only the along-track integrator, whose channel was cut,
holds. ``saturation="clip"`` clips each wheel everywhere (the law as first shipped).

The parameter vector ``θ = [network weights (MATLAB getwb order), k_along, k_cross]`` may differ
per batch member (shape ``(B, n_params)``): one batched simulation evaluates many candidates,
which is how the closed-loop training computes its finite-difference Jacobian.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control._model_based import as_model, reference_fields
from agvtrack.control.base import (
    Controller,
    Observation,
    PreviewTrackerLaw,
    check_sample_time,
    check_voltage_limit,
    mix,
    unmix,
)
from agvtrack.control.nn_tracker import (
    OUTPUT_SCALE,
    check_member_count,
    check_tracker_network,
    feedback_network,
    feedforward_matrices,
    feedforward_voltages,
    member_layers,
    member_parameters,
    network_feedback,
    read_network_file,
    weights_file_errors,
)
from agvtrack.control.pure_pursuit import arc_window, as_reference
from agvtrack.errors import ConfigError
from agvtrack.metrics import robot_frame_errors
from agvtrack.nn.network import MLP
from agvtrack.trajectory import Reference, ReferenceSample
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "FEATURE_SCALES",
    "INTEGRAL_LIMIT",
    "N_FEATURES",
    "PREVIEW_TIMES",
    "WEIGHTS_KIND",
    "PreviewTrackerController",
    "load_weights",
    "make_network",
    "preview_features",
    "preview_window",
    "travel_direction",
]

#: Times ahead of the current sample at which the network sees the reference [s].
PREVIEW_TIMES = np.array([0.2, 0.4, 0.6, 0.8, 1.0])
#: Divisors of the current-sample inputs (see the module docstring), in their order.
CURRENT_SCALES = np.array([0.1, 0.1, 0.2, 0.02, 1.0, 0.5, 1.0, 0.1, 0.5])
#: Divisors of one preview point's inputs ``x_k, y_k, v_k, ω_k``.
PREVIEW_SCALES = np.array([0.5, 0.5, 0.5, 1.0])
#: Every input's divisor, in the order of :func:`preview_features`.
FEATURE_SCALES = np.concatenate((CURRENT_SCALES, np.tile(PREVIEW_SCALES, PREVIEW_TIMES.size)))
N_FEATURES = FEATURE_SCALES.size
#: Bound of each integral term [V] (common and differential voltage).
INTEGRAL_LIMIT = 3.0
#: Number of integral gains after the network's weights in the parameter vector.
N_GAINS = 2
#: Ways of meeting the voltage limit (``saturation``): ``"steer"`` keeps the steering near the
#: limit (see :meth:`PreviewTrackerController.limit_voltages`), ``"clip"`` clips each wheel.
SATURATION_MODES = ("steer", "clip")
#: Margin [V] of the feed-forward below the voltage limit under which the integrators hold and
#: a saturated output keeps its steering (differential) voltage and gives up speed (common
#: mode). The integral bound; 3 V did better than 6 V on the coverage held-out suite.
STEERING_MARGIN = 3.0
SHIPPED_WEIGHTS = "nn_preview.json"
#: The stage-1 parameters (imitation of the NMPC teacher only), shipped beside the default
#: (stage 2 run from them) and loadable by path.
STAGE1_WEIGHTS = "nn_preview_stage1.json"
WEIGHTS_KIND = "preview_tracker_weights"


def make_network(hidden: int = 12, seed: int | None = 0) -> MLP:
    """The network ``N_FEATURES → hidden (tansig) → 2 (purelin)``, no processing.

    Inputs and outputs are scaled by the fixed :data:`FEATURE_SCALES` and ``OUTPUT_SCALE`` (10 V)
    instead of fitted ``mapminmax`` settings, so the same weights mean the same law on any data.
    """
    return feedback_network(N_FEATURES, hidden, seed)


def preview_window(
    reference: Reference | None,
    t: float,
    sample: ReferenceSample,
    batch: int,
    times: np.ndarray = PREVIEW_TIMES,
) -> tuple[np.ndarray, ...]:
    """``x, y, v, ω`` of the reference at ``t + times``, each of shape ``(B, P)``.

    From ``reference`` when given, else the arc extrapolated from ``sample`` with its constant
    ``v, ω`` (:func:`agvtrack.control.pure_pursuit.arc_window`). ``times`` [s] are the
    :data:`PREVIEW_TIMES` unless given (an exported law's, read from its files).
    """
    shape = (batch, times.size)
    if reference is not None:
        ahead = reference.sample(t + times)
        return tuple(np.broadcast_to(getattr(ahead, k), shape) for k in ("x", "y", "v", "omega"))
    x, y, th, v, w, _, _ = reference_fields(sample, batch)
    px, py, _ = arc_window(x, y, th, v, w, times)
    return px, py, np.broadcast_to(v[:, None], shape), np.broadcast_to(w[:, None], shape)


def travel_direction(v_ref: np.ndarray) -> np.ndarray:
    """``d = sign v_d`` with ``+1`` at rest: the direction of travel, shape of ``v_ref``."""
    return np.where(np.asarray(v_ref) < 0.0, -1.0, 1.0)


def preview_features(
    state: np.ndarray, sample: ReferenceSample, window: tuple[np.ndarray, ...]
) -> np.ndarray:
    """Scaled network inputs φ, shape ``(B, N_FEATURES)``.

    Parameters
    ----------
    state : ndarray, shape (B, n)
        Measured ``[x, y, θ, v, ω, ...]`` [m, m, rad, m/s, rad/s].
    sample : ReferenceSample
        Reference at this time (fields broadcast against ``(B,)``).
    window : tuple of ndarray
        ``x, y, v, ω`` ahead, each ``(B, P)`` (:func:`preview_window`).
    """
    b = state.shape[0]
    x, y, th, v, w = (state[:, i] for i in range(5))
    xr, yr, thr, vd, wd, _, _ = reference_fields(sample, b)
    e1, e2, e3 = robot_frame_errors(xr, yr, thr, x, y, th)
    d = travel_direction(vd)
    current = np.stack(
        (d * e1, d * e2, np.sin(e3), 1.0 - np.cos(e3), d, d * vd, wd, d * (v - vd), w - wd),
        axis=-1,
    )
    px, py, pv, pw = window
    dx, dy = px - x[:, None], py - y[:, None]
    c, s = (d * np.cos(th))[:, None], (d * np.sin(th))[:, None]
    ahead = np.stack((c * dx + s * dy, -s * dx + c * dy, d[:, None] * pv, pw), axis=-1)
    ahead = ahead.reshape(b, -1)
    return np.concatenate((current, ahead), axis=1) / FEATURE_SCALES


class PreviewTrackerController(Controller):
    """Feed-forward, a network on errors and the reference ahead, and integral action.

    Parameters
    ----------
    net : MLP
        Network ``N_FEATURES → H → 2`` (see :func:`make_network`).
    gains : array_like of 2 float
        Integral gains ``[k_along, k_cross]`` [V/(m·s)] (used when ``theta`` is not given).
    vehicle_params : VehicleParams or Vehicle, optional
        Model of the feed-forward (defaults: Tables 1 and 2); the simulated plant may differ.
    reference : Reference or dict, optional
        The reference whose samples ahead the network sees; without it they are extrapolated
        from the current sample as an arc.
    theta : array_like, shape (n_params,) or (B, n_params), optional
        Parameter vector(s) ``[network weights, k_along, k_cross]`` overriding ``net`` and
        ``gains``; one row per batch member for per-member parameters.
    sample_time : float
        Sampling period [s] (the integrators' step).
    voltage_limit : float, optional
        Symmetric output limit [V].
    saturation : {"steer", "clip"}
        How a demand beyond ``voltage_limit`` is met (:meth:`limit_voltages`): ``"steer"``
        (default) keeps the steering where the reference itself needs nearly all the voltage,
        ``"clip"`` clips each wheel (the law as first shipped).
    name : str
        Label in results.
    """

    compiled_law: ClassVar[str | None] = "nn_preview"

    #: The law :mod:`agvtrack.sim.neural_kernels` compiles and the exporters write; change it
    #: with :meth:`step`.
    KERNEL_LAW: ClassVar[str | None] = "ff-preview-mlp-integral-v2"

    def __init__(
        self,
        net: MLP,
        gains: ArrayLike = (0.0, 0.0),
        vehicle_params: VehicleParams | Vehicle | None = None,
        reference: Reference | dict | None = None,
        theta: ArrayLike | None = None,
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        saturation: str = "steer",
        name: str = "nn_preview",
    ) -> None:
        if saturation not in SATURATION_MODES:
            raise ConfigError("controller.saturation", saturation, f"one of {SATURATION_MODES}")
        self.saturation = saturation
        check_tracker_network(net, N_FEATURES)
        self.vehicle = as_model(vehicle_params, "controller.vehicle_params")
        self.net = net.copy()
        self.reference = as_reference(reference)
        self.sample_time = check_sample_time(sample_time)
        self.voltage_limit = check_voltage_limit(voltage_limit)
        self.name = name
        if theta is None:
            k = np.asarray(gains, dtype=float)
            if k.shape != (N_GAINS,) or not np.all(np.isfinite(k)):
                raise ConfigError("controller.gains", gains, "two finite gains [V/(m s)]")
            theta = np.concatenate((net.get_params(), k))
        self.theta = member_parameters(theta, self.n_params, "parameters")
        self._batch: int | None = None

    def law(self) -> PreviewTrackerLaw:
        """The controller's law (for the compiled loop and the exporters): its version
        (``KERNEL_LAW``), the network's sizes and weights, the integral gains and bound, the
        fixed scales, the preview times and reference, the limit, the step and the model of
        the feed-forward. Per-member parameters give ``B`` rows of weights and gains."""
        n_weights = self.net.n_params
        return PreviewTrackerLaw(
            version=getattr(type(self), "KERNEL_LAW", None),
            layer_sizes=tuple(int(n) for n in self.net.sizes),
            weights=self.theta[:, :n_weights].copy(),
            integral_gains=self.theta[:, n_weights:].copy(),
            integral_limit=INTEGRAL_LIMIT,
            feature_scales=FEATURE_SCALES.copy(),
            output_scale=OUTPUT_SCALE,
            preview_times=PREVIEW_TIMES.copy(),
            reference=self.reference,
            voltage_limit=self.voltage_limit,
            sample_time=self.sample_time,
            model=self.vehicle,
            saturation=self.saturation,
            steering_margin=STEERING_MARGIN,
        )

    @property
    def n_params(self) -> int:
        """Length of the parameter vector: the network's weights and the two integral gains."""
        return self.net.n_params + N_GAINS

    @classmethod
    def from_file(
        cls,
        path: str | Path | None = None,
        vehicle_params: VehicleParams | Vehicle | None = None,
        reference: Reference | dict | None = None,
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        saturation: str = "steer",
        name: str = "nn_preview",
    ) -> PreviewTrackerController:
        """Load parameters written by :func:`agvtrack.experiments.preview_tracker.save_weights`.

        ``path=None`` loads the parameters shipped with agvtrack
        (``agvtrack/data/nn_preview.json``).
        """
        net, gains, _ = load_weights(path)
        return cls(
            net,
            gains,
            vehicle_params,
            reference,
            sample_time=sample_time,
            voltage_limit=voltage_limit,
            saturation=saturation,
            name=name,
        )

    def reset(self, batch_size: int) -> None:
        b = check_member_count(batch_size, self.theta.shape[0], "parameter vectors")
        # one copy per member even for shared parameters: the same arithmetic (and bits) for a
        # member whether its parameters are shared or its own
        theta = np.ascontiguousarray(np.broadcast_to(self.theta, (b, self.n_params)))
        self._layers = member_layers(self.net, theta[:, : self.net.n_params])
        self._gains = theta[:, self.net.n_params :].copy()
        self._matrices = feedforward_matrices(self.vehicle)
        self.integrals = np.zeros((b, N_GAINS))
        self._held = np.zeros((b, N_GAINS), dtype=bool)
        self._output = np.zeros((b, 2))
        self._batch = b

    def feedback(self, features: np.ndarray) -> np.ndarray:
        """Network correction ``[Δu_s, Δu_d]`` [V], shape ``(B, 2)``, for scaled inputs."""
        return network_feedback(self._layers, features)

    def _integral_terms(self, errors: np.ndarray) -> np.ndarray:
        """Advance the integrators by one sample (each unless its channel is held) and return
        ``I`` [V]."""
        self.integrals += np.where(self._held, 0.0, self.sample_time * errors)
        k = self._gains
        terms = k * self.integrals
        held = np.abs(terms) > INTEGRAL_LIMIT
        # hold each integral where its term reaches the bound (no store beyond it to unwind)
        self.integrals = np.where(
            held, np.sign(terms) * INTEGRAL_LIMIT / np.where(k == 0.0, 1.0, k), self.integrals
        )
        return np.clip(terms, -INTEGRAL_LIMIT, INTEGRAL_LIMIT)

    def step(self, obs: Observation) -> np.ndarray:
        if self._batch is None:
            raise RuntimeError("PreviewTrackerController.step called before reset(batch_size)")
        b = self._batch
        if obs.state.shape[0] != b:
            raise ValueError(f"obs.state: expected {b} batch members, got shape {obs.state.shape}")
        window = preview_window(self.reference, obs.t, obs.reference, b)
        features = preview_features(obs.state, obs.reference, window)
        # the integrals of the virtual robot's errors d·e1, d·e2 (the features, unscaled)
        errors = features[:, :2] * FEATURE_SCALES[:2]
        feedforward = feedforward_voltages(self.vehicle, obs.reference, b, self._matrices)
        integral = self._integral_terms(errors)
        direction = features[:, 4]
        correction = self.feedback(features) + integral
        correction[:, 0] *= direction
        voltages = feedforward + mix(correction[:, 1], correction[:, 0], "mixer")
        if self.voltage_limit is None:
            self._held = np.zeros((b, N_GAINS), dtype=bool)
        else:
            voltages, self._held = self.limit_voltages(voltages, self.near_limit(feedforward))
        self._output = voltages
        return voltages

    def near_limit(self, feedforward: np.ndarray) -> np.ndarray:
        """Members whose feed-forward leaves less than :data:`STEERING_MARGIN` below the limit.

        Always ``False`` with ``saturation="clip"`` or without a voltage limit. There the
        reference itself needs nearly all the voltage, and a saturated demand keeps its
        steering (:meth:`limit_voltages`).

        Parameters
        ----------
        feedforward : ndarray, shape (B, 2)
            Feed-forward voltages [V].

        Returns
        -------
        ndarray of bool, shape (B,)
        """
        if self.saturation == "clip" or self.voltage_limit is None:
            return np.zeros(feedforward.shape[0], dtype=bool)
        return self.voltage_limit - np.max(np.abs(feedforward), axis=1) < STEERING_MARGIN

    def limit_voltages(
        self, voltages: np.ndarray, near_limit: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Meet the voltage limit ``V``: clip each wheel, or keep the steering near the limit.

        A member :meth:`near_limit` whose demand exceeds ``V`` keeps its differential voltage
        ``u_d`` (clipped to ``±V``) and gets the common mode ``u_s`` clipped to
        ``±(V − |u_d|)``: it slows along the path instead of losing the steering that holds
        it there. Clipping each wheel at such a sample gives both wheels ``V`` and no
        steering; a robot behind a reference that needs nearly all the voltage then leaves
        the curve. Elsewhere (a start transient with voltage to spare) each wheel is clipped,
        which trades steering for speed, as the teacher's own constrained solutions do.
        Unsaturated members keep their voltages bit for bit.

        Anti-windup follows the channel that was limited: after a clipped wheel both
        integrators hold on the next sample (conditional integration); after a kept steering
        only the along-track one, whose common mode was cut, and the cross-track one keeps
        integrating the error the steering still acts on (unless ``|u_d|`` itself reached
        ``V``).

        Parameters
        ----------
        voltages : ndarray, shape (B, 2)
            The law's demand ``[E_R, E_L]`` [V].
        near_limit : ndarray of bool, shape (B,)
            :meth:`near_limit` of the sample's feed-forward.

        Returns
        -------
        voltages : ndarray, shape (B, 2)
            Voltages within ``±V`` [V].
        held : ndarray of bool, shape (B, 2)
            Whether the along- and cross-track integrators hold on the next sample.
        """
        limit = self.voltage_limit
        clipped = np.clip(voltages, -limit, limit)
        at_limit = np.any(np.abs(voltages) >= limit, axis=1)
        held = np.repeat(at_limit[:, None], N_GAINS, axis=1)
        if not np.any(near_limit):
            return clipped, held
        differential, common = unmix(voltages, "mixer")
        kept = np.clip(differential, -limit, limit)
        room = limit - np.abs(kept)
        steered = mix(kept, np.clip(common, -room, room), "mixer")
        keep_steering = near_limit & np.any(np.abs(voltages) > limit, axis=1)
        steered_held = np.stack((np.abs(common) >= room, np.abs(differential) >= limit), axis=1)
        return (
            np.where(keep_steering[:, None], steered, clipped),
            np.where(keep_steering[:, None], steered_held, held),
        )

    def applied(self, voltages: np.ndarray) -> None:
        """Freeze the integrators on samples where the actuator clipped the output."""
        clipped = np.any(np.asarray(voltages) != self._output, axis=1)
        self._held |= clipped[:, None]

    def config(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": type(self).__name__,
            "layer_sizes": list(self.net.layer_sizes),
            "integral_gains": self.theta[0, self.net.n_params :].tolist(),
            "per_member_parameters": int(self.theta.shape[0]),
            "preview_times": PREVIEW_TIMES.tolist(),
            "reference": None if self.reference is None else self.reference.to_dict(),
            "sample_time": self.sample_time,
            "voltage_limit": self.voltage_limit,
            "saturation": self.saturation,
        }


def load_weights(path: str | Path | None = None) -> tuple[MLP, np.ndarray, dict[str, Any]]:
    """Read a preview-tracker parameter file: the network, the integral gains and provenance.

    Parameters
    ----------
    path : str or Path, optional
        A JSON file of kind :data:`WEIGHTS_KIND`; the shipped file when omitted.

    Raises
    ------
    ConfigError
        If ``path`` does not exist; :class:`~agvtrack.errors.ModelFileError` for a bad file.
    """
    what = "preview-tracker file"
    net, payload = read_network_file(path, SHIPPED_WEIGHTS, WEIGHTS_KIND, what, make_network)
    with weights_file_errors(path, SHIPPED_WEIGHTS, what):
        gains = np.asarray(payload["integral_gains"], dtype=float)
        if gains.shape != (N_GAINS,) or not np.all(np.isfinite(gains)):
            raise ValueError("integral_gains: two finite numbers expected")
    return net, gains, dict(payload.get("provenance", {}))
