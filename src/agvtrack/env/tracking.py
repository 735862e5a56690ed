"""``agvtrack/Tracking-v0``: one AGV, two motor voltages, a reference to follow.

One :meth:`TrackingEnv.step` is one controller sample: the action (clipped to the voltage
limit) is held over ``sample_time`` while the plant advances by RK4 steps of ``dt``, on the
simulator's own compiled step (:func:`agvtrack.sim.plant.plant_sample`), so exactly as
:func:`agvtrack.sim.simulate` does; observation and reward are computed in the same compiled
call. See :class:`agvtrack.env.core.TrackingConfig` for the
settings and ``docs/env.md`` for the conventions.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from agvtrack.env.core import (
    OBSERVATION_LABELS,
    ConfiguredEnv,
    SampleBuffers,
    TrackingConfig,
    episode_rng,
)

__all__ = ["TrackingEnv", "observation_space", "action_space"]


def observation_space() -> spaces.Box:
    """The observation Box: ``[e1, e2, sin e3, cos e3, v_d, ω_d, v, ω]``, float64.

    The two sines/cosines lie in [-1, 1]; the other components are unbounded (a vehicle may be
    anywhere up to the divergence bound, and measurement noise is Gaussian).
    """
    high = np.full(len(OBSERVATION_LABELS), np.inf)
    high[2:4] = 1.0
    return spaces.Box(-high, high, dtype=np.float64)


def action_space(voltage_limit: float) -> spaces.Box:
    """The action Box ``[E_R, E_L] ∈ [-voltage_limit, voltage_limit]²`` [V], float64."""
    return spaces.Box(-voltage_limit, voltage_limit, shape=(2,), dtype=np.float64)


class TrackingEnv(ConfiguredEnv, gymnasium.Env):
    """The AGV plant tracking a reference, as a Gymnasium environment.

    Parameters
    ----------
    **settings
        Keyword arguments of :class:`~agvtrack.env.core.TrackingConfig` (``reference``,
        ``duration``, ``vehicle``, ``parameter_variations``, ``measurement_noise``,
        ``initial_pose_std``, ``voltage_limit``, ``sample_time``, ``dt``, ``corridor_width``,
        ``weights``, ``termination_penalty``, ``state_bound``), or ``config=`` a ready
        :class:`~agvtrack.env.core.TrackingConfig`.
    render_mode : None
        No rendering (for Gymnasium's API).

    Notes
    -----
    *Observation* (float64, shape (8,)): along-track error ``e1`` [m], cross-track error
    ``e2`` [m], ``sin e3``, ``cos e3`` of the heading error ``e3 = wrap(θ_d − θ)``, the
    reference's ``v_d`` [m/s] and ``ω_d`` [rad/s], and the measured ``v`` [m/s], ``ω`` [rad/s].
    The errors use the *measured* state (with sensor noise when configured).

    *Action* (float64, shape (2,)): ``[E_R, E_L]`` [V] in ``±voltage_limit``; values outside
    are clipped.

    *Reward*: :func:`~agvtrack.env.core.tracking_reward` of the true state at the end of the
    step and the applied voltages, minus ``termination_penalty`` on termination.

    *Termination*: divergence (a state component non-finite or beyond ``state_bound``; the
    state is frozen at its last good value) or a distance from the reference point larger
    than ``corridor_width``. *Truncation*: the end of the episode's ``duration``.

    *Seeding*: ``reset(seed=s)`` makes the episode a function of ``s``. Measurement noise is
    drawn from ``np_random`` (the generator ``numpy.random.default_rng(s)``, as the simulator
    with ``seed=s``); the episode's reference, plant and initial offset from an independent
    child stream of the same seed.

    *info*: ``t`` [s], ``state`` (true state), ``measured_state``, ``reference`` (the reference
    sample at ``t``: ``t, x, y, theta, v, omega, dv, domega``), ``voltages`` (applied over the
    last step), ``position_error`` [m], ``diverged``, and ``parameters`` (the episode's plant
    values) when parameters are perturbed.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        *,
        config: TrackingConfig | None = None,
        render_mode: str | None = None,
        **settings: Any,
    ) -> None:
        self._configure(config, render_mode, settings)
        self.observation_space = observation_space()
        self.action_space = action_space(self.config.voltage_limit)
        self._episode_rng: np.random.Generator | None = None
        self._buffers: SampleBuffers | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode.

        Parameters
        ----------
        seed : int, optional
            Seeds the episode and all that follow it.
        options : dict, optional
            ``{"initial_state": array of shape (n_states,)}`` starts there instead of at rest on
            the reference (no random pose offset is drawn).
        """
        super().reset(seed=seed)
        if seed is not None or self._episode_rng is None:
            self._episode_rng = episode_rng(self.np_random)
        self._check_reset_options(options)
        initial_state = options.get("initial_state") if options else None
        cfg = self.config
        self.reference, self.params, state = cfg.draw_episode(self._episode_rng, initial_state)
        if self._buffers is None:
            self._buffers = SampleBuffers(cfg, 1, single=True)
        buffers = self._buffers
        buffers.start_member(0, self.reference, self.params, state)
        buffers.compute_outputs(self._noise())
        return buffers.obs[0].copy(), buffers.member_info(0)

    def _noise(self) -> np.ndarray:
        """This sample's measurement-noise draw from ``np_random``, shape (1, n) (or (0, n))."""
        cfg = self.config
        if cfg.measurement_noise is None:
            return cfg.no_noise
        return self.np_random.standard_normal((1, cfg.n_states))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``[E_R, E_L]`` [V] (clipped to the limit) for one controller sample."""
        buffers = self._buffers
        if buffers is None:
            raise RuntimeError("TrackingEnv.step called before reset()")
        cfg = self.config
        sample = buffers.sample
        if sample[0] >= cfg.n_samples:
            raise RuntimeError("TrackingEnv.step called after the episode's end; call reset()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (2,):
            raise ValueError(f"action must have shape (2,) [E_R, E_L], got {action.shape}")
        e_r, e_l = action.tolist()
        if not (math.isfinite(e_r) and math.isfinite(e_l)):
            raise ValueError(f"action must be finite, got {action}")
        voltages = buffers.voltages
        voltages[0, 0] = e_r
        voltages[0, 1] = e_l
        buffers.step(buffers.everyone, self._noise())
        reward, distance = buffers.outcome[0].tolist()
        diverged = bool(buffers.diverged[0])
        terminated = diverged or distance > cfg.corridor_width
        if terminated:
            reward -= cfg.termination_penalty
        truncated = bool(sample[0] >= cfg.n_samples)
        return buffers.obs[0].copy(), reward, terminated, truncated, buffers.member_info(0)
