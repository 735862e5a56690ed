"""The tracking vector environment in a policy's own form, for stable-baselines3.

A policy class such as the neural tracker's (:mod:`agvtrack.control.nn_tracker`) is a network
on *features* (robot-frame errors and velocities, scaled) whose *outputs* are turned into
voltages by a fixed part of the law (the tracker's model-based feed-forward and mixer).
:class:`PolicyFormVecEnv` gives a reinforcement learner exactly that interface on
:class:`~agvtrack.env.TrackingVectorEnv`:

- **observation**: ``form.features(measured_state, reference)``, what the network reads;
- **action**: the network's output, in its own units; the wrapper adds the fixed part,
  ``form.voltages(action, reference)`` [V], and the vector env clips to the voltage limit;
- **reward**: minus ``form.step_cost(...)``, the per-step cost of the training objective.

A law whose fixed part holds state (the preview tracker's integrators and anti-windup, its
reference ahead) gives each config's members a :class:`FormLaw` of their own
(``form.form_law(reference, members)``): it computes the observation from the sample's time,
measured state and reference, the voltages from the network's output at that sample, and is
told the voltages the env applied. A form without ``form_law`` is stateless:
``features(state, reference)`` and ``voltages(outputs, reference)`` suffice
(:class:`StatelessLaw`).

It is a ``stable_baselines3`` ``VecEnv`` (SB3's autoreset convention: the step that ends an
episode returns the next episode's first observation and keeps the last one in
``info["terminal_observation"]``). Several vector envs, one per training scenario, are stepped
as one batch. Every member must end its episode at the same step, by truncation (give the
configs a corridor wider than any run goes; the race uses 1e6 m, and at a 24 V limit no state
reaches the divergence bound in seconds): the wrapper then restarts them all with one extra
call of the inner env that simulates nothing it counts. A member that terminates sooner raises
``RuntimeError``.

Needs the ``rl`` extra (``stable-baselines3``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from agvtrack.env.core import TrackingConfig, reference_sample
from agvtrack.env.vector import TrackingVectorEnv
from agvtrack.errors import ConfigError

__all__ = ["FormLaw", "PolicyForm", "PolicyFormVecEnv", "StatelessLaw"]


class PolicyForm(Protocol):
    """What the wrapper needs of a policy class (see :class:`agvtrack.experiments.race`)."""

    n_features: int
    n_outputs: int
    output_bound: float

    def features(self, state: np.ndarray, reference: Any) -> np.ndarray:
        """Network inputs ``(B, n_features)`` from measured states ``(B, n)`` (a stateless
        form; one with state gives ``form_law(reference, members) -> FormLaw`` instead)."""

    def voltages(self, outputs: np.ndarray, reference: Any) -> np.ndarray:
        """Voltages ``[E_R, E_L]`` ``(B, 2)`` [V] (unclipped) from network outputs."""

    def step_cost(
        self, state: np.ndarray, reference: Any, voltages: np.ndarray, previous: np.ndarray
    ) -> np.ndarray:
        """The objective's cost of one step ``(B,)``: true state after it, applied voltages."""


class FormLaw(Protocol):
    """The fixed part of a law for one config's members over an episode (it may hold state).

    Called in this order at every sample: :meth:`observe`, :meth:`act`, then :meth:`applied`
    once the env has applied (clipped) the voltages; :meth:`reset` before each episode.
    """

    def reset(self) -> None:
        """Start an episode (clear integrators and any memory)."""

    def observe(self, t: float, state: np.ndarray, reference: Any) -> np.ndarray:
        """Network inputs ``(B, n_features)`` at time ``t`` [s] from measured states ``(B, n)``
        and the reference sample; the sample :meth:`act` answers."""

    def act(self, outputs: np.ndarray) -> np.ndarray:
        """Voltages ``[E_R, E_L]`` ``(B, 2)`` [V] from the network's outputs at the observed
        sample."""

    def applied(self, voltages: np.ndarray) -> None:
        """The voltages ``(B, 2)`` [V] the env applied after :meth:`act` (anti-windup)."""


class StatelessLaw:
    """A :class:`FormLaw` of a form whose fixed part holds no state: ``features(state,
    reference)`` and ``voltages(outputs, reference)`` of the observed sample."""

    def __init__(self, form: Any) -> None:
        self.form = form
        self._reference: Any = None

    def reset(self) -> None:
        self._reference = None

    def observe(self, t: float, state: np.ndarray, reference: Any) -> np.ndarray:
        self._reference = reference
        return self.form.features(state, reference)

    def act(self, outputs: np.ndarray) -> np.ndarray:
        return self.form.voltages(outputs, self._reference)

    def applied(self, voltages: np.ndarray) -> None:
        pass


class PolicyFormVecEnv(VecEnv):
    """Tracking vector envs (one per config) seen through a policy form, as an SB3 ``VecEnv``.

    Parameters
    ----------
    form : PolicyForm
        The policy class: features, voltages from outputs, per-step cost.
    configs : sequence of TrackingConfig
        One per scenario (reference, spread, duration); all with the same ``n_samples``.
    members : int
        Vehicles per config: ``num_envs = len(configs) · members``.
    seed : int
        Member ``j`` of config ``c`` is reset with seed ``seed + 1000 c + j``.
    """

    render_mode: str | None = None

    def __init__(
        self, form: PolicyForm, configs: Sequence[TrackingConfig], members: int, seed: int = 0
    ) -> None:
        if not configs:
            raise ConfigError("race.env_configs", configs, "at least one TrackingConfig")
        lengths = {c.n_samples for c in configs}
        if len(lengths) != 1:
            raise ConfigError("race.env_configs", sorted(lengths), "configs of one run length")
        self.form = form
        self.envs = [TrackingVectorEnv(members, config=c) for c in configs]
        self.members = int(members)
        make_law = getattr(form, "form_law", None)
        #: one law per config, for its members (its reference: what a preview looks ahead on)
        self.laws: list[Any] = [
            StatelessLaw(form) if make_law is None else make_law(c.reference, self.members)
            for c in configs
        ]
        self.n_samples = lengths.pop()
        self.voltage_limit = float(configs[0].voltage_limit)
        self._seed = int(seed)
        bound = float(form.output_bound)
        observation_space = spaces.Box(-np.inf, np.inf, (form.n_features,), dtype=np.float32)
        action_space = spaces.Box(-bound, bound, (form.n_outputs,), dtype=np.float32)
        super().__init__(len(configs) * self.members, observation_space, action_space)
        self._actions: np.ndarray | None = None
        self._previous = np.zeros((self.num_envs, 2))
        self._infos: list[dict[str, Any]] = []
        self._steps = 0
        self.vehicle_steps = 0  # simulated vehicle-steps (members × samples) so far

    # ------------------------------------------------------------------ helpers
    def _observe(self, infos: Sequence[dict[str, Any]]) -> np.ndarray:
        rows = []
        for law, info in zip(self.laws, infos, strict=True):
            reference = reference_sample(info["reference"])
            t = float(np.asarray(info["t"]).flat[0])  # every member is at the same sample
            rows.append(law.observe(t, np.asarray(info["measured_state"]), reference))
        #: the observations in float64, before SB3's float32 (what a NumPy policy reads)
        self.last_features = np.concatenate(rows)
        return self.last_features.astype(np.float32)

    def _restart(self, infos: list[dict[str, Any]] | None = None) -> np.ndarray:
        self._infos = [] if infos is None else infos
        self._previous[:] = 0.0
        self._steps = 0
        for law in self.laws:
            law.reset()
        return self._observe(self._infos)

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        infos = []
        for c, env in enumerate(self.envs):
            _, info = env.reset(seed=self._seed + 1000 * c)
            infos.append(info)
        return self._restart(infos)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None or not self._infos:
            raise RuntimeError("PolicyFormVecEnv.step_wait before reset() and step_async()")
        m = self.members
        costs, infos = [], []
        for c, (env, law) in enumerate(zip(self.envs, self.laws, strict=True)):
            outputs = self._actions[c * m : (c + 1) * m]
            volts = np.clip(law.act(outputs), -self.voltage_limit, self.voltage_limit)
            _, _, terminated, _, info = env.step(volts)
            if np.any(terminated):
                # the inner env would restart that member alone on its next step, out of step
                # with the others: refused rather than learned from
                raise RuntimeError(
                    "PolicyFormVecEnv: a member terminated before the episode's end (diverged "
                    "or left the corridor); give the configs a wider corridor_width"
                )
            applied = np.asarray(info["voltages"])
            law.applied(applied)
            after = reference_sample(info["reference"])
            # the first sample has no increment (as the residuals' np.diff over the run)
            previous = applied if self._steps == 0 else self._previous[c * m : (c + 1) * m]
            costs.append(self.form.step_cost(np.asarray(info["state"]), after, applied, previous))
            self._previous[c * m : (c + 1) * m] = applied
            infos.append(info)
        self.vehicle_steps += self.num_envs
        self._steps += 1
        rewards = -np.concatenate(costs).astype(np.float32)
        observations = self._observe(infos)
        done = self._steps >= self.n_samples
        dones = np.full(self.num_envs, done)
        step_infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done:
            for k in range(self.num_envs):
                step_infos[k] = {
                    "terminal_observation": observations[k],
                    "TimeLimit.truncated": True,
                }
            # every member ends here (truncation): one call restarts them all (NEXT_STEP
            # autoreset ignores the actions and advances no member)
            restarted = [env.step(np.zeros((m, 2)))[4] for env in self.envs]
            observations = self._restart(restarted)
        else:
            self._infos = infos
        return observations, rewards, dones, step_infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise AttributeError(f"PolicyFormVecEnv does not set {attr_name!r} per member")

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list:
        raise AttributeError(f"PolicyFormVecEnv has no per-member method {method_name!r}")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)
