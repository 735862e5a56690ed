"""The tracking environment for ``N`` vehicles at once, a :class:`gymnasium.vector.VectorEnv`.

All members advance in one batched RK4 call on :meth:`agvtrack.vehicle.Vehicle.derivative`
(batch-first, per-member plant parameters as arrays of shape ``(N,)``). Each member has its
own random streams, seeded like the members of :class:`gymnasium.vector.SyncVectorEnv`
(``seed + i``), so member ``i`` is the single :class:`~agvtrack.env.TrackingEnv` reset with
that seed.

Autoreset follows Gymnasium 1.x's default, ``AutoresetMode.NEXT_STEP``: the step on which a
member terminates or truncates returns its last observation; on the next ``step`` that member
ignores its action, starts a new episode and returns the new episode's first observation with
reward 0 and ``terminated = truncated = False``.
"""

from __future__ import annotations

from collections.abc import Sequence
from numbers import Integral
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from agvtrack._validate import Interval, check_value
from agvtrack.env.core import (
    REFERENCE_FIELDS,
    ConfiguredEnv,
    TrackingConfig,
    episode_rng,
    observation,
    plant_step,
    position_error,
    tracking_reward,
    varied_fields,
)
from agvtrack.env.tracking import action_space, observation_space
from agvtrack.errors import ConfigError
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = ["TrackingVectorEnv"]


def _masked(value: np.ndarray, into: dict[str, Any], key: str) -> None:
    """Store ``value`` under ``key`` with an all-true ``_key`` mask, as Gymnasium's infos."""
    into[key] = value
    into[f"_{key}"] = np.ones(value.shape[0], dtype=np.bool_)


#: Constraint of ``num_envs`` (the other settings: :data:`~agvtrack.env.core.TRACKING_CONSTRAINTS`).
NUM_ENVS_CONSTRAINT = Interval(Integral, 1, None)


class TrackingVectorEnv(ConfiguredEnv, VectorEnv):
    """``num_envs`` AGVs tracking references, stepped in one batched call.

    Parameters
    ----------
    num_envs : int
        Number of vehicles ``N``.
    **settings
        As :class:`~agvtrack.env.TrackingEnv` (or ``config=`` a
        :class:`~agvtrack.env.core.TrackingConfig`).

    Notes
    -----
    Observations ``(N, 8)``, actions ``(N, 2)`` [V], rewards, terminations and truncations
    ``(N,)``. ``infos`` holds the single environment's keys as arrays with leading axis ``N``
    (``reference`` a dict of such arrays), each with Gymnasium's ``_key`` mask.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        config: TrackingConfig | None = None,
        render_mode: str | None = None,
        **settings: Any,
    ) -> None:
        num_envs = check_value("env.num_envs", num_envs, NUM_ENVS_CONSTRAINT)
        self._configure(config, render_mode, settings)
        self.num_envs = num_envs
        self.single_observation_space = observation_space()
        self.single_action_space = action_space(self.config.voltage_limit)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        n, count = self.config.n_states, self.num_envs
        self._noise_rngs: list[np.random.Generator | None] = [None] * count
        self._episode_rngs: list[np.random.Generator | None] = [None] * count
        self._references: list[Any] = [None] * count
        self._tables: list[np.ndarray | None] = [None] * count
        self._params: list[VehicleParams] = [self.config.vehicle] * count
        self._state = np.zeros((count, n))
        self._measured = np.zeros((count, n))
        self._voltages = np.zeros((count, 2))
        self._sample = np.zeros(count, dtype=np.int64)
        self._diverged = np.zeros(count, dtype=bool)
        self._autoreset = np.zeros(count, dtype=bool)
        self._vehicle = Vehicle(self.config.vehicle)
        self._started = False

    # ------------------------------------------------------------------------------ members
    def _reset_member(
        self, i: int, seed: int | None, reseed: bool, initial_state: np.ndarray | None
    ) -> None:
        """Start member ``i``'s next episode, exactly as ``TrackingEnv.reset`` does."""
        cfg = self.config
        if reseed or self._noise_rngs[i] is None:
            self._noise_rngs[i], _ = seeding.np_random(seed)
            self._episode_rngs[i] = episode_rng(self._noise_rngs[i])
        reference, params, state = cfg.draw_episode(self._episode_rngs[i], initial_state)
        self._references[i] = reference
        self._tables[i] = cfg.reference_table(reference)
        self._params[i] = params
        self._state[i] = state
        self._measured[i] = cfg.measure(state, self._noise_rngs[i])
        self._voltages[i] = 0.0
        self._sample[i] = 0
        self._diverged[i] = False

    def _rebuild_vehicle(self) -> None:
        """One Vehicle whose varied parameters are arrays of shape (N,)."""
        if not self.config.parameter_variations:
            return
        changes = {
            name: np.array([float(getattr(p, name)) for p in self._params])
            for name in varied_fields(self.config)
        }
        self._vehicle = Vehicle(self.config.vehicle.replace(**changes))

    def _rows(self) -> np.ndarray:
        """Each member's reference sample at its current sample index, shape (N, 8)."""
        if not self.config.random_reference:
            return self._tables[0][self._sample]
        return np.stack([table[k] for table, k in zip(self._tables, self._sample, strict=True)])

    def _infos(self, rows: np.ndarray) -> dict[str, Any]:
        infos: dict[str, Any] = {}
        _masked(rows[:, 0].copy(), infos, "t")
        _masked(self._state.copy(), infos, "state")
        _masked(self._measured.copy(), infos, "measured_state")
        reference: dict[str, Any] = {}
        for j, name in enumerate(REFERENCE_FIELDS):
            _masked(rows[:, j].copy(), reference, name)
        infos["reference"] = reference
        infos["_reference"] = np.ones(self.num_envs, dtype=np.bool_)
        _masked(self._voltages.copy(), infos, "voltages")
        _masked(position_error(rows, self._state), infos, "position_error")
        _masked(self._diverged.copy(), infos, "diverged")
        if self.config.parameter_variations:
            parameters: dict[str, Any] = {}
            for name in varied_fields(self.config):
                _masked(np.array([float(getattr(p, name)) for p in self._params]), parameters, name)
            infos["parameters"] = parameters
            infos["_parameters"] = np.ones(self.num_envs, dtype=np.bool_)
        return infos

    # ------------------------------------------------------------------------------ API
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode in every member.

        Parameters
        ----------
        seed : int or sequence of int, optional
            ``seed`` seeds member ``i`` with ``seed + i`` (as ``SyncVectorEnv``); a sequence
            gives one seed per member.
        options : dict, optional
            ``{"initial_state": array of shape (N, n_states)}``.
        """
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ConfigError("reset seed", seed, f"an int or {self.num_envs} seeds")
        if isinstance(seed, int | np.integer):
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        initial = None
        if options:
            unknown = set(options) - {"initial_state"}
            if unknown:
                raise ConfigError("reset options", sorted(unknown), "only 'initial_state'")
            initial = np.asarray(options["initial_state"], dtype=np.float64)
            if initial.shape != (self.num_envs, self.config.n_states):
                raise ConfigError(
                    "reset options initial_state",
                    f"array of shape {initial.shape}",
                    f"shape ({self.num_envs}, {self.config.n_states})",
                )
        for i in range(self.num_envs):
            self._reset_member(
                i, seeds[i], seeds[i] is not None, None if initial is None else initial[i]
            )
        self._rebuild_vehicle()
        self._autoreset[:] = False
        self._started = True
        rows = self._rows()
        return observation(rows, self._measured), self._infos(rows)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply ``actions`` (shape (N, 2), [V], clipped) to every member for one sample."""
        if not self._started:
            raise RuntimeError("TrackingVectorEnv.step called before reset()")
        cfg = self.config
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("actions must be finite")
        restart = self._autoreset.copy()
        running = ~restart
        voltages = np.clip(actions, -cfg.voltage_limit, cfg.voltage_limit)
        voltages[self._diverged | restart] = 0.0
        new_state, diverged = plant_step(
            self._vehicle.derivative, self._state, voltages, cfg.dt, cfg.hold_steps, cfg.state_bound
        )
        self._state[running] = new_state[running]
        self._voltages[running] = voltages[running]
        self._diverged[running] |= diverged[running]
        self._sample[running] += 1
        if cfg.measurement_noise is not None:
            for i in np.flatnonzero(running):
                self._measured[i] = cfg.measure(self._state[i], self._noise_rngs[i])
        else:
            self._measured[running] = self._state[running]

        for i in np.flatnonzero(restart):
            self._reset_member(int(i), None, False, None)
        if restart.any():
            self._rebuild_vehicle()

        rows = self._rows()
        rewards = tracking_reward(rows, self._state, self._voltages, cfg.weights)
        terminated = self._diverged | (position_error(rows, self._state) > cfg.corridor_width)
        terminated &= running
        rewards = np.where(terminated, rewards - cfg.termination_penalty, rewards)
        rewards[restart] = 0.0
        truncated = (self._sample >= cfg.n_samples) & running
        self._autoreset = terminated | truncated
        return observation(rows, self._measured), rewards, terminated, truncated, self._infos(rows)
