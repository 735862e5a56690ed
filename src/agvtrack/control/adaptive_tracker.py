"""A neural tracker with an online-LM correction: adaptation to a plant that changes.

:class:`AdaptiveTrackerController` runs a learned tracker unchanged, either
:class:`~agvtrack.control.nn_tracker.NNTrackerController` (``nn_tracker``) or
:class:`~agvtrack.control.preview_tracker.PreviewTrackerController` (``nn_preview``), and adds
a small correction network to its voltages *before* the voltage limit, adapted while tracking
by online Levenberg–Marquardt (:class:`~agvtrack.control.neural.SlidingWindowLM`, the machinery
of the paper's online LM, one network per batch member)::

    E = limit(E_tracker + mix(C(ψ))),
    ψ = [v_d/0.5 m/s, ω_d/0.5 rad/s, v̇_d/0.05 m/s², ω̇_d/0.05 rad/s²]

``E_tracker`` is the tracker's demand without its limit and ``limit`` is the tracker's own
(a clip of each wheel for ``nn_tracker``; :meth:`PreviewTrackerController.limit_voltages
<agvtrack.control.preview_tracker.PreviewTrackerController.limit_voltages>` for
``nn_preview``). Where the limit cut the corrected demand, ``nn_preview``'s anti-windup is told
through its :meth:`~agvtrack.control.base.Controller.applied` hook, with the tracker's share of
the final voltages ``E_tracker + (E − E_demand)``, so its integrators hold on that sample (both
of them, the hook's rule; at the steering margin the tracker alone would hold only the
along-track one, which the hook cannot express).

``C`` (``4 → hidden (tansig) → 2 (purelin)``, volts ``[Δu_s, Δu_d]`` in the mixer coordinates
``u_s = (E_R + E_L)/2``, ``u_d = (E_R − E_L)/2``) sees only the reference's velocities and
accelerations, so it can learn what the tracker's nominal feed-forward misses when the plant
changes (a payload's mass and inertia act through ``M q̇`` and ``C(q) q``). Its output weights
start at zero: until it adapts the controller is the tracker, bit for bit in its voltages.

**Target: the closed-loop error.** Every sample adds the pair (ψ, ``C_k + g·e``) to the window,
with ``C_k`` the correction applied and ``e = [e_s, e_d]`` the tracking error in the same
coordinates, built from the tracker's scaled inputs φ
(:func:`~agvtrack.control.nn_tracker.feedback_features`)::

    e_s = e1/0.1 m + (v_d − v)/0.1 m/s                  (behind, or too slow: more u_s)
    e_d = e2/0.1 m + sin(e3)/0.2 + (ω_d − ω)/0.5 rad/s   (reference to the left: more u_d)

and ``g = settings.error_gain`` [V]. Fitting the window moves ``C`` by about ``g·e`` where the
error persists, an integral action learned as a function of the reference's motion: the
error-target rule (``target="error"``) of
:class:`~agvtrack.control.neural.OnlineNeuralController`, here in the tracker's coordinates.
The error is formed the same way whichever tracker runs (it is a function of the state and
the reference only), and for forward travel (``v_d ≥ 0``; the experiment's references).
"""

from __future__ import annotations

import time as _time
from typing import Any

import numpy as np

from agvtrack.control.base import Controller, Observation, mix
from agvtrack.control.neural import OnlineLMSettings, SlidingWindowLM
from agvtrack.control.nn_tracker import (
    NNTrackerController,
    feedback_features,
    feedback_network,
    feedforward_voltages,
)
from agvtrack.control.preview_tracker import PreviewTrackerController
from agvtrack.errors import ConfigError
from agvtrack.nn.batched import forward_members
from agvtrack.nn.network import MLP

__all__ = [
    "CORRECTION_SCALES",
    "DEFAULT_ONLINE",
    "AdaptiveTrackerController",
    "Tracker",
    "correction_features",
    "make_correction_network",
    "tracking_error",
]

#: Divisors of the correction network's inputs ``[v_d, ω_d, v̇_d, ω̇_d]``.
CORRECTION_SCALES = np.array([0.5, 0.5, 0.05, 0.05])

#: Online LM settings of the adaptive tracker (a 2 s window, an update every 0.1 s).
DEFAULT_ONLINE = OnlineLMSettings(
    window=200, update_period=10, min_samples=50, target="error", error_gain=0.05
)


def make_correction_network(hidden: int = 4, seed: int | None = 0) -> MLP:
    """The correction network ``4 → hidden (tansig) → 2 (purelin)``, zero output, no processing.

    The hidden layer has MATLAB's Nguyen–Widrow initialisation for inputs in ``[−1, 1]``; the
    output weights and biases are zero, so the initial correction is exactly zero.
    """
    net = feedback_network(CORRECTION_SCALES.size, hidden, seed, field="adaptive.hidden")
    net.weights[1][...] = 0.0
    net.biases[1][...] = 0.0
    return net


def correction_features(reference: Any, batch_size: int) -> np.ndarray:
    """Scaled correction inputs ψ, shape ``(B, 4)``, from a reference sample."""
    raw = np.stack(
        [
            np.broadcast_to(np.asarray(getattr(reference, name), dtype=float), (batch_size,))
            for name in ("v", "omega", "dv", "domega")
        ],
        axis=-1,
    )
    return raw / CORRECTION_SCALES


def tracking_error(phi: np.ndarray) -> np.ndarray:
    """Closed-loop error ``[e_s, e_d]`` (dimensionless), shape ``(B, 2)``, from scaled φ.

    ``φ = [e1/0.1, e2/0.1, sin e3/0.2, (1 − cos e3)/0.02, v_d/0.5, ω_d, (v − v_d)/0.1,
    (ω − ω_d)/0.5]`` as :func:`~agvtrack.control.nn_tracker.feedback_features`.
    """
    e_s = phi[:, 0] - phi[:, 6]
    e_d = phi[:, 1] + phi[:, 2] - phi[:, 7]
    return np.stack([e_s, e_d], axis=-1)


#: The trackers the correction can run on.
Tracker = NNTrackerController | PreviewTrackerController


def _unlimited(tracker: Tracker) -> Tracker:
    """A copy of ``tracker`` without its voltage limit (the limit applies to the corrected
    demand, once)."""
    if isinstance(tracker, PreviewTrackerController):
        return PreviewTrackerController(
            tracker.net,
            vehicle_params=tracker.vehicle,
            reference=tracker.reference,
            theta=tracker.theta,
            sample_time=tracker.sample_time,
            voltage_limit=None,
            saturation=tracker.saturation,
            name=tracker.name,
        )
    return NNTrackerController(
        tracker.net,
        tracker.vehicle,
        theta=tracker.theta,
        sample_time=tracker.sample_time,
        voltage_limit=None,
        name=tracker.name,
    )


class AdaptiveTrackerController(Controller):
    """A learned tracker plus a correction network adapted by online LM.

    Parameters
    ----------
    tracker : NNTrackerController or PreviewTrackerController
        The tracker (``nn_tracker`` or ``nn_preview``; its parameters, feed-forward model,
        sample time, voltage limit and way of meeting it are used; it is not modified).
    settings : OnlineLMSettings, optional
        Window, update period and damping of the online LM; ``error_gain`` is ``g`` [V] of
        the targets (``target`` is ignored: the targets are always the closed-loop error).
        Default :data:`DEFAULT_ONLINE`.
    correction : MLP, optional
        Initial correction network (``4 → H → 2``); default :func:`make_correction_network`.
    name : str, optional
        Label in results (default: the tracker's name with ``_adaptive``).

    Attributes
    ----------
    log : dict of str to list
        Per update: ``t`` [s], ``mse_before``, ``mse_after``, ``accepted``, ``step_norm``,
        ``mu`` (arrays of shape (B,)), ``wall_ms`` (milliseconds of the update, all members).
    """

    def __init__(
        self,
        tracker: Tracker,
        settings: OnlineLMSettings | None = None,
        correction: MLP | None = None,
        name: str | None = None,
    ) -> None:
        if not isinstance(tracker, NNTrackerController | PreviewTrackerController):
            raise ConfigError(
                "controller.tracker",
                type(tracker).__name__,
                "an NNTrackerController or a PreviewTrackerController",
            )
        self.settings = DEFAULT_ONLINE if settings is None else settings
        if not isinstance(self.settings, OnlineLMSettings):
            raise ConfigError("controller.settings", type(settings).__name__, "OnlineLMSettings")
        correction = make_correction_network() if correction is None else correction
        if (
            not isinstance(correction, MLP)
            or correction.layer_sizes[0] != CORRECTION_SCALES.size
            or correction.layer_sizes[-1] != 2
        ):
            raise ConfigError(
                "controller.correction",
                repr(correction),
                f"an MLP ({CORRECTION_SCALES.size}, H, 2) from make_correction_network()",
            )
        self.correction = correction.copy()
        self.tracker = _unlimited(tracker)
        # the given tracker only meets the limit (limit_voltages and near_limit read nothing
        # but its limit and saturation mode); it is never stepped
        self._limiter = tracker if isinstance(tracker, PreviewTrackerController) else None
        self.sample_time = tracker.sample_time
        self.voltage_limit = tracker.voltage_limit
        self.name = f"{tracker.name}_adaptive" if name is None else name
        self.log: dict[str, list[Any]] = {}
        self._batch: int | None = None

    def reset(self, batch_size: int) -> None:
        self.tracker.reset(batch_size)
        b = int(batch_size)
        self._batch = b
        self.theta = np.tile(self.correction.params, (b, 1))
        self._lm = SlidingWindowLM(self.correction, self.settings, b)
        self._k = 0
        self._raw = np.zeros((b, 2))
        self._demand = np.zeros((b, 2))
        self.log = {
            key: [] for key in ("t", "mse_before", "mse_after", "accepted", "step_norm", "mu")
        }
        self.log["wall_ms"] = []

    def _limit(self, demand: np.ndarray, obs: Observation) -> np.ndarray:
        """The corrected demand within the tracker's voltage limit, its own way."""
        if self.voltage_limit is None:
            return demand
        if self._limiter is None:
            return np.clip(demand, -self.voltage_limit, self.voltage_limit)
        feedforward = feedforward_voltages(self._limiter.vehicle, obs.reference, self._batch)
        limited, _ = self._limiter.limit_voltages(demand, self._limiter.near_limit(feedforward))
        return limited

    def _tell_tracker(self, applied: np.ndarray) -> None:
        """Tell the tracker's anti-windup its share of the voltages that were applied.

        Where nothing was cut the share is the tracker's own output, bit for bit, so its
        integrators run on; where the limit cut the corrected demand it differs, and they hold.
        """
        self.tracker.applied(self._raw + (applied - self._demand))

    def step(self, obs: Observation) -> np.ndarray:
        if self._batch is None:
            raise RuntimeError("AdaptiveTrackerController.step called before reset(batch_size)")
        raw = self.tracker.step(obs)
        psi = correction_features(obs.reference, self._batch)
        c = forward_members(self.correction, self.theta, psi[:, None, :])[:, 0, :]
        demand = raw + mix(c[:, 1], c[:, 0], "mixer")
        self._raw, self._demand = raw, demand
        out = self._limit(demand, obs)
        if not np.array_equal(out, demand):
            self._tell_tracker(out)
        error = tracking_error(feedback_features(obs.state, obs.reference))
        self._lm.push(psi, c + self.settings.error_gain * error)
        self._k += 1
        s = self.settings
        if self._k % s.update_period == 0 and self._lm.count >= s.min_samples:
            start = _time.perf_counter()
            self.theta, row = self._lm.update(self.theta)
            self.log["wall_ms"].append(1e3 * (_time.perf_counter() - start))
            self.log["t"].append(float(obs.t))
            for key, value in row.items():
                self.log[key].append(value)
        return out

    def applied(self, voltages: np.ndarray) -> None:
        """Pass an actuator's clip of the output on to the tracker's anti-windup."""
        self._tell_tracker(np.asarray(voltages, dtype=float))

    def log_arrays(self) -> dict[str, np.ndarray]:
        """The update log as arrays (per-member entries of shape ``(n_updates, B)``)."""
        return {k: np.asarray(v) for k, v in self.log.items()}

    def config(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": type(self).__name__,
            "tracker": self.tracker.config(),
            "correction_layer_sizes": list(self.correction.layer_sizes),
            "online": self.settings.to_dict(),
            "sample_time": self.sample_time,
            "voltage_limit": self.voltage_limit,
        }
