"""The neural tracker with an online-LM correction: adaptation to a plant that changes.

:class:`AdaptiveTrackerController` runs an :class:`~agvtrack.control.nn_tracker.NNTrackerController`
unchanged and adds a small correction network on top of its voltages, adapted while tracking
by online Levenberg–Marquardt (:class:`~agvtrack.control.neural.SlidingWindowLM`, the machinery
of the paper's online LM, one network per batch member)::

    E = E_tracker + mix(C(ψ)),    ψ = [v_d/0.5 m/s, ω_d/0.5 rad/s, v̇_d/0.05 m/s², ω̇_d/0.05 rad/s²]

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
"""

from __future__ import annotations

import time as _time
from typing import Any

import numpy as np

from agvtrack.control.base import Controller, Observation
from agvtrack.control.neural import OnlineLMSettings, SlidingWindowLM
from agvtrack.control.nn_tracker import NNTrackerController, feedback_features
from agvtrack.errors import ConfigError
from agvtrack.nn.batched import forward_members
from agvtrack.nn.network import MLP

__all__ = [
    "CORRECTION_SCALES",
    "DEFAULT_ONLINE",
    "AdaptiveTrackerController",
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
    if isinstance(hidden, bool) or not isinstance(hidden, int | np.integer) or hidden < 1:
        raise ConfigError("adaptive.hidden", hidden, "an integer >= 1")
    net = MLP(
        (CORRECTION_SCALES.size, int(hidden), 2),
        ("tansig", "purelin"),
        seed=seed,
        input_processing=(),
        output_processing=(),
    )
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


class AdaptiveTrackerController(Controller):
    """:class:`NNTrackerController` plus a correction network adapted by online LM.

    Parameters
    ----------
    tracker : NNTrackerController
        The tracker (its network, feed-forward model, sample time and voltage limit are used;
        it is not modified).
    settings : OnlineLMSettings, optional
        Window, update period and damping of the online LM; ``error_gain`` is ``g`` [V] of
        the targets (``target`` is ignored: the targets are always the closed-loop error).
        Default :data:`DEFAULT_ONLINE`.
    correction : MLP, optional
        Initial correction network (``4 → H → 2``); default :func:`make_correction_network`.
    name : str
        Label in results.

    Attributes
    ----------
    log : dict of str to list
        Per update: ``t`` [s], ``mse_before``, ``mse_after``, ``accepted``, ``step_norm``,
        ``mu`` (arrays of shape (B,)), ``wall_ms`` (milliseconds of the update, all members).
    """

    def __init__(
        self,
        tracker: NNTrackerController,
        settings: OnlineLMSettings | None = None,
        correction: MLP | None = None,
        name: str = "nn_tracker_adaptive",
    ) -> None:
        if not isinstance(tracker, NNTrackerController):
            raise ConfigError(
                "controller.tracker", type(tracker).__name__, "an NNTrackerController"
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
        # the tracker without its limit: the limit applies once, to the corrected voltages
        self.tracker = NNTrackerController(
            tracker.net,
            tracker.vehicle,
            theta=tracker.theta,
            sample_time=tracker.sample_time,
            voltage_limit=None,
            name=tracker.name,
        )
        self.sample_time = tracker.sample_time
        self.voltage_limit = tracker.voltage_limit
        self.name = name
        self.log: dict[str, list[Any]] = {}
        self._batch: int | None = None

    def reset(self, batch_size: int) -> None:
        self.tracker.reset(batch_size)
        b = int(batch_size)
        self._batch = b
        self.theta = np.tile(self.correction.params, (b, 1))
        self._lm = SlidingWindowLM(self.correction, self.settings, b)
        self._k = 0
        self.log = {
            key: [] for key in ("t", "mse_before", "mse_after", "accepted", "step_norm", "mu")
        }
        self.log["wall_ms"] = []

    def step(self, obs: Observation) -> np.ndarray:
        if self._batch is None:
            raise RuntimeError("AdaptiveTrackerController.step called before reset(batch_size)")
        voltages = self.tracker.step(obs)
        psi = correction_features(obs.reference, self._batch)
        c = forward_members(self.correction, self.theta, psi[:, None, :])[:, 0, :]
        out = voltages.copy()
        out[:, 0] += c[:, 0] + c[:, 1]
        out[:, 1] += c[:, 0] - c[:, 1]
        if self.voltage_limit is not None:
            out = np.clip(out, -self.voltage_limit, self.voltage_limit)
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
