"""The tracking environment for ``N`` vehicles at once, a :class:`gymnasium.vector.VectorEnv`.

All members advance in one compiled call per sample (the simulator's plant step
:func:`agvtrack.sim.plant.plant_sample`, per-member plant constants, then observation and
reward), members one after the other on the calling thread. Each member has its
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
    SampleBuffers,
    TrackingConfig,
    episode_rng,
)
from agvtrack.env.tracking import action_space, observation_space
from agvtrack.errors import ConfigError

__all__ = ["TrackingVectorEnv"]


class NoiseBlocks:
    """Each member's measurement noise, drawn ``size`` samples ahead from its own generator.

    Every member takes exactly one draw of ``n`` standard normals per call of the vector's
    ``reset`` or ``step`` (a running member for its measurement, a restarted one for its new
    episode's first), so one cursor serves all. A generator's draws of ``(size, n)`` at once
    are its ``size`` successive draws of ``n``, so each member sees the numbers its single
    environment would, in the same order; a member given a new generator has the rest of its
    block redrawn from it.
    """

    def __init__(self, count: int, n: int, size: int = 256) -> None:
        self.rngs: list[np.random.Generator | None] = [None] * count
        self.block = np.empty((size, count, n))
        self.cursor = size

    def set_generator(self, i: int, rng: np.random.Generator) -> None:
        """Member ``i`` draws from ``rng`` from now on."""
        self.rngs[i] = rng
        size = self.block.shape[0]
        if self.cursor < size:
            self.block[self.cursor :, i] = rng.standard_normal(
                (size - self.cursor, self.block.shape[2])
            )

    def next(self) -> np.ndarray:
        """Every member's next draw, shape (count, n)."""
        size, _, n = self.block.shape
        if self.cursor == size:
            for i, rng in enumerate(self.rngs):
                self.block[:, i] = rng.standard_normal((size, n))
            self.cursor = 0
        draw = self.block[self.cursor]
        self.cursor += 1
        return draw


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

        cfg, count = self.config, self.num_envs
        self._noise_rngs: list[np.random.Generator | None] = [None] * count
        self._episode_rngs: list[np.random.Generator | None] = [None] * count
        self._references: list[Any] = [None] * count
        self._noise = (
            NoiseBlocks(count, cfg.n_states) if cfg.measurement_noise is not None else None
        )
        # the batch association of the derivative, as Vehicle.derivative takes it for a batch
        # (the single-vehicle one for one member with the nominal, scalar, parameters)
        single = count == 1 and not cfg.parameter_variations
        self._buffers = SampleBuffers(cfg, count, single)
        self._autoreset = np.zeros(count, dtype=bool)
        self._started = False

    # ------------------------------------------------------------------------------ members
    def _reset_members(
        self,
        members: Sequence[int],
        seeds: Sequence[int | None] | None,
        initial: np.ndarray | None,
    ) -> None:
        """Start the next episode of every member in ``members``, each exactly as
        ``TrackingEnv.reset`` does (its measurement comes with the outputs of the call that
        restarts it): each draws from its own streams in turn, then all start at once
        (:meth:`SampleBuffers.start_members`: one batch of perturbed plants).

        ``seeds``: one per member (``None`` entries: no reseed), or ``None`` for no reseed;
        ``initial``: start states ``(len(members), n_states)``, or ``None``.
        """
        cfg = self.config
        references, tables = [], []
        factors = np.empty((len(members), len(cfg.parameter_variations)))
        states = np.empty((len(members), cfg.n_states))
        for k, i in enumerate(members):
            seed = None if seeds is None else seeds[k]
            if seed is not None or self._noise_rngs[i] is None:
                self._noise_rngs[i], _ = seeding.np_random(seed)
                self._episode_rngs[i] = episode_rng(self._noise_rngs[i])
                if self._noise is not None:
                    self._noise.set_generator(i, self._noise_rngs[i])
            reference, factors[k], states[k] = cfg.draw_start(
                self._episode_rngs[i], None if initial is None else initial[k]
            )
            self._references[i] = reference
            references.append(reference)
            if cfg.random_reference:
                # the table draw_start has just sampled (the configuration keeps the last one):
                # each member's reference sampled once, not again when the members start
                tables.append(cfg.reference_table(reference))
        self._buffers.start_members(
            members, references, factors, states, tables if cfg.random_reference else None
        )

    def _noise_draw(self) -> np.ndarray:
        """Every member's measurement-noise draw of this call, shape (N, n) (or (0, n))."""
        return self.config.no_noise if self._noise is None else self._noise.next()

    def _infos(self) -> dict[str, Any]:
        b = self._buffers
        count = self.num_envs
        # one allocation for the masks and one for the reference columns (rows of a fresh
        # transposed copy): fewer, larger copies than one per key
        keys = 7 + len(REFERENCE_FIELDS) + (len(b.varied) + 1 if b.varied else 0)
        masks = iter(np.ones((keys, count), dtype=np.bool_))
        columns = b.rows.T.copy()

        def masked(value: np.ndarray, into: dict[str, Any], key: str) -> None:
            into[key] = value
            into[f"_{key}"] = next(masks)

        infos: dict[str, Any] = {}
        masked(columns[0].copy(), infos, "t")
        masked(b.state.copy(), infos, "state")
        masked(b.measured.copy(), infos, "measured_state")
        reference: dict[str, Any] = {}
        for j, name in enumerate(REFERENCE_FIELDS):
            masked(columns[j], reference, name)
        infos["reference"] = reference
        infos["_reference"] = next(masks)
        masked(b.voltages.copy(), infos, "voltages")
        masked(b.outcome[:, 1].copy(), infos, "position_error")
        masked(b.diverged.copy(), infos, "diverged")
        if b.varied:
            parameters: dict[str, Any] = {}
            values = b.parameter_values.T.copy()
            for j, name in enumerate(b.varied):
                masked(values[j], parameters, name)
            infos["parameters"] = parameters
            infos["_parameters"] = next(masks)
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
        self._check_reset_options(options)
        initial = None
        if options:
            initial = np.asarray(options["initial_state"], dtype=np.float64)
            if initial.shape != (self.num_envs, self.config.n_states):
                raise ConfigError(
                    "reset options initial_state",
                    f"array of shape {initial.shape}",
                    f"shape ({self.num_envs}, {self.config.n_states})",
                )
        self._reset_members(range(self.num_envs), seeds, initial)
        self._autoreset[:] = False
        self._started = True
        self._buffers.compute_outputs(self._noise_draw())
        return self._buffers.obs.copy(), self._infos()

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
        if not np.isfinite(actions).all():
            raise ValueError("actions must be finite")
        b = self._buffers
        restart = self._autoreset
        running = ~restart
        b.voltages[...] = actions
        # the members that ended last step start their next episode (and are not advanced)
        if restart.any():
            self._reset_members(np.flatnonzero(restart).tolist(), None, None)
        b.step(running, self._noise_draw())

        rewards = b.outcome[:, 0].copy()
        terminated = b.diverged | (b.outcome[:, 1] > cfg.corridor_width)
        terminated &= running
        if cfg.termination_penalty:
            np.subtract(rewards, cfg.termination_penalty, out=rewards, where=terminated)
        rewards[restart] = 0.0
        truncated = (b.sample >= cfg.n_samples) & running
        self._autoreset = terminated | truncated
        return b.obs.copy(), rewards, terminated, truncated, self._infos()
