"""The optimiser race: one policy class, one closed-loop objective, equal budgets (issue 21).

The paper's Table 3 races back-propagation, Newton, Gauss–Newton and LM on an open-loop fit.
This race asks the closed-loop question: the same policy class (:class:`NNTrackerPolicy`, the
tracker's law: feed-forward outside an 8-8-2 tansig/purelin network on the tracker's features;
or :class:`PreviewTrackerPolicy`, the preview tracker's law: a 29-12-2 network on the errors and
the reference ahead, plus integral action, its gains in the parameter vector),
trained to the same objective (the residuals of the tracker's stage 2,
:func:`agvtrack.experiments.tracker.closed_loop_residuals`, no anchor) on the same training runs
by

- ``lm``: the tracker's stage-2 Levenberg–Marquardt (forward-difference Jacobian, one batched
  simulation of the base and every perturbed weight vector);
- ``adam``: Adam on the gradient ``Jᵀr`` of the same cost from the same Jacobian;
- ``cma``: CMA-ES (the ``cma`` package) on the weight vector, one batched simulation per
  population;
- ``ppo``, ``sac``: stable-baselines3 on the tracking vector env seen through the policy form
  (:class:`agvtrack.env.tracker_policy.PolicyFormVecEnv`: observation the features, action the
  network's output, reward minus the per-step cost), the actor the same network, evaluated
  deterministically. ``sac``'s actor squashes its output: its deterministic law is
  ``output_bound · tanh(W2 h + b2)``; it starts from the start weights with ``W2, b2`` divided
  by ``output_bound`` (the same law near zero output) and is scored as the linearised law
  ``output_bound · (W2 h + b2)``, a member of the same policy class.

**Budgets are simulated vehicle-steps**: every member of every simulation counts its controller
samples (the Jacobian's members, rejected LM trials, every CMA candidate, every RL env step). An
optimiser stops before the evaluation that would exceed its budget. Every optimiser starts from
the same weights per seed: the imitation stage's network (stage 1 of the tracker, trained with
that seed) or, as a second condition, the network's initialisation from that seed (scratch).

**Learning curves**: each optimiser logs its current weights (and its CPU seconds) after every
update; after training, the weights it held at each of the fixed budget checkpoints are scored
on the held-out suite (median position RMSE), so every run's lists have one entry per
checkpoint. **Final evaluation**: each run's final weights on the evaluation suite (or its
documented subset), pooled over seeds; median with a bootstrap 95 % interval and the paired
Wilcoxon test against ``lm`` (pairs: same seed, same run).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from agvtrack.control.nn_tracker import (
    N_FEATURES,
    OUTPUT_SCALE,
    NNTrackerController,
    feedback_features,
    feedforward_voltages,
    make_network,
)
from agvtrack.control.preview_tracker import PreviewTrackerController
from agvtrack.errors import ConfigError
from agvtrack.experiments.suites import (
    EVALUATION_SUITE,
    HOLDOUT_SUITE,
    TRAINING_SUITE,
    Scenario,
    draw_runs,
    simulate_runs,
)
from agvtrack.experiments.tracker import (
    RESIDUAL_SCALES,
    closed_loop_residuals,
    forward_difference_jacobian,
)
from agvtrack.metrics import robot_frame_errors, wrap_angle
from agvtrack.trajectory import Reference, ReferenceSample
from agvtrack.vehicle import Vehicle

__all__ = [
    "INITIALISATIONS",
    "OPTIMIZERS",
    "POLICIES",
    "QUICK_BUDGET",
    "QUICK_EVALUATIONS",
    "QUICK_JACOBIANS",
    "RACE_KIND",
    "RACE_SCHEMA",
    "BudgetExhausted",
    "ClosedLoopObjective",
    "NNTrackerPolicy",
    "PolicyClass",
    "PreviewFormLaw",
    "PreviewTrackerPolicy",
    "RaceSettings",
    "WeightLog",
    "final_evaluation",
    "imitation_weights",
    "jacobian_steps",
    "leaderboard_rows",
    "make_policy",
    "quick_budget",
    "race_markdown",
    "reach_levels",
    "run_race",
    "train_one",
]

#: The optimisers, in the order the race runs and reports them.
OPTIMIZERS = ("lm", "adam", "cma", "ppo", "sac")
#: The starting weights: stage 1's imitation network, or the network's initialisation.
INITIALISATIONS = ("imitation", "scratch")
#: The policy classes ``agvtrack race --policy`` races (:func:`make_policy`).
POLICIES = ("nn_tracker", "nn_preview")
RACE_KIND = "optimizer_race"
#: Version of race.json's layout (bumped when a key changes meaning).
RACE_SCHEMA = 1
#: Residual scales of the race's objective: the shipped stage 2's position-dominant ones
#: (examples/nn_tracker_stage2.toml), so the objective weighs what the held-out score measures.
RACE_RESIDUAL_SCALES = {**RESIDUAL_SCALES, "heading": 5.0, "speed": 5.0, "increment": 100.0}
RACE_RESIDUAL_SCALES["limit"] = 100.0
SAMPLE_TIME = 0.01
#: The quick race's training references: a circle, the lemniscate and the clockwise square.
QUICK_TRAINING_SCENARIOS = ("train_circle", "train_lemniscate", "train_rounded_square_cw")
#: The quick race's budget floor [vehicle-steps per training run] (``nn_tracker``'s budget).
QUICK_BUDGET = 250_000
#: Forward-difference Jacobians of the policy the quick budget holds at least: with the base
#: point and a trial, LM's first step and the Jacobian at its new point (LM logs a step after
#: that Jacobian), and two steps of Adam.
QUICK_JACOBIANS = 2
#: Single evaluations the quick budget holds beside its Jacobians: LM's base point and trials
#: (room for four rejected ones before its first step).
QUICK_EVALUATIONS = 6


# --------------------------------------------------------------------------------------------
# the policy class
# --------------------------------------------------------------------------------------------
class PolicyClass:
    """A family of controllers indexed by a weight vector, and the objective's residuals.

    What the race needs of a policy: its size, its controller for one or many weight vectors,
    its starts (imitation and scratch), the closed-loop residuals of a simulation, and its form
    for reinforcement learning (network inputs, voltages from network outputs, per-step cost;
    :mod:`agvtrack.env.tracker_policy`). A second tracker design plugs in by subclassing this
    and passing an instance to :func:`run_race` (or naming it in :data:`POLICIES`).
    """

    name: str = "policy"
    n_features: int
    n_outputs: int
    hidden: int
    output_bound: float
    voltage_limit: float

    @property
    def n_params(self) -> int:
        raise NotImplementedError

    def initial_weights(self, seed: int) -> np.ndarray:
        """The network's initialisation from ``seed`` (the race's *scratch* start)."""
        raise NotImplementedError

    def imitation_start(
        self, settings: RaceSettings, seeds: Sequence[int]
    ) -> dict[int, np.ndarray]:
        """The race's *imitation* start of every seed."""
        raise NotImplementedError

    def controller(self, thetas: np.ndarray, scenario: Scenario) -> Any:
        """A batch controller for runs of ``scenario``: member ``b`` uses ``thetas[b]`` (or all
        ``thetas[0]``)."""
        raise NotImplementedError

    def residuals(self, result: Any, members: int) -> np.ndarray:
        """``(B, m)`` residuals of a batched simulation, ``members`` runs per weight vector."""
        raise NotImplementedError

    def features(self, state: np.ndarray, reference: Any) -> np.ndarray:
        raise NotImplementedError

    def voltages(self, outputs: np.ndarray, reference: Any) -> np.ndarray:
        raise NotImplementedError

    def step_cost(
        self, state: np.ndarray, reference: Any, voltages: np.ndarray, previous: np.ndarray
    ) -> np.ndarray:
        raise NotImplementedError

    def rl_form(self, theta: np.ndarray) -> Any:
        """The policy's form for :class:`~agvtrack.env.tracker_policy.PolicyFormVecEnv` when the
        network starts from ``theta`` (a law with parameters outside the network keeps them
        from ``theta``); the class itself by default."""
        return self

    def layers(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(W1 (H, I), b1 (H,), W2 (O, H), b2 (O,))`` of a weight vector."""
        raise NotImplementedError

    def from_layers(self, w1: Any, b1: Any, w2: Any, b2: Any) -> np.ndarray:
        """The weight vector of the four arrays of :meth:`layers`."""
        raise NotImplementedError

    def with_layers(self, theta: np.ndarray, w1: Any, b1: Any, w2: Any, b2: Any) -> np.ndarray:
        """``theta`` with its network replaced by the four arrays of :meth:`layers` (any
        parameters outside the network kept); :meth:`from_layers` by default."""
        return self.from_layers(w1, b1, w2, b2)


class _TrackerObjective(PolicyClass):
    """The race's objective for a law ``E = E_ff + …`` with a voltage limit: stage 2's
    residuals and their per-step cost (shared by both tracker classes)."""

    scales: dict[str, float]

    def residuals(self, result: Any, members: int) -> np.ndarray:
        return closed_loop_residuals(result, self.voltage_limit, members, self.scales)

    def step_cost(
        self, state: np.ndarray, reference: Any, voltages: np.ndarray, previous: np.ndarray
    ) -> np.ndarray:
        """``½ Σ r²`` of one sample: the residual terms of :func:`closed_loop_residuals` for one
        step (before the ``√(runs · samples)`` normalisation), per member."""
        s, sc = np.atleast_2d(state), self.scales
        e1, e2, e3 = robot_frame_errors(
            reference.x, reference.y, reference.theta, s[:, 0], s[:, 1], s[:, 2]
        )
        beyond = np.maximum(np.abs(voltages) - 0.85 * self.voltage_limit, 0.0)
        terms = (
            (e1 / sc["along"]) ** 2
            + (e2 / sc["cross"]) ** 2
            + (wrap_angle(e3) / sc["heading"]) ** 2
            + ((reference.v - s[:, 3]) / sc["speed"]) ** 2
            + np.sum(((voltages - previous) / sc["increment"]) ** 2, axis=1)
            + np.sum((beyond / sc["limit"]) ** 2, axis=1)
        )
        return 0.5 * terms


class NNTrackerPolicy(_TrackerObjective):
    """The neural tracker's law (:mod:`agvtrack.control.nn_tracker`) as a policy class.

    ``E = E_ff + 10 V · mix(MLP(φ))``: the feed-forward on the nominal model outside the
    network, an ``8 → hidden (tansig) → 2 (purelin)`` network on the tracker's features φ.

    Parameters
    ----------
    hidden : int
        Hidden neurons (8: the shipped tracker's).
    voltage_limit : float
        Symmetric voltage limit [V].
    scales : dict, optional
        Residual scales of the objective (default :data:`RACE_RESIDUAL_SCALES`).
    """

    name = "nn_tracker"

    def __init__(
        self,
        hidden: int = 8,
        voltage_limit: float = 24.0,
        scales: dict[str, float] | None = None,
    ) -> None:
        self.hidden = int(hidden)
        self.net = make_network(self.hidden, seed=0)
        self.voltage_limit = float(voltage_limit)
        self.scales = dict(RACE_RESIDUAL_SCALES if scales is None else scales)
        self.n_features = N_FEATURES
        self.n_outputs = 2
        # an output of ±2·limit/10 V asks one wheel for twice the limit: the clip binds first
        self.output_bound = 2.0 * self.voltage_limit / OUTPUT_SCALE
        self._vehicle = Vehicle()
        self._matrices = (
            self._vehicle.mass_matrix(),
            self._vehicle.friction_matrix(),
            np.linalg.inv(self._vehicle.input_matrix()),
        )

    @property
    def n_params(self) -> int:
        return int(self.net.n_params)

    def initial_weights(self, seed: int) -> np.ndarray:
        return make_network(self.hidden, seed=int(seed)).get_params()

    def imitation_start(
        self, settings: RaceSettings, seeds: Sequence[int]
    ) -> dict[int, np.ndarray]:
        """Stage 1 of the tracker per seed (:func:`imitation_weights`)."""
        return imitation_weights(self, settings, seeds)

    def controller(
        self, thetas: np.ndarray, scenario: Scenario | None = None
    ) -> NNTrackerController:
        """The tracker with per-member weights (it needs no reference beyond each sample)."""
        return NNTrackerController(self.net, theta=thetas, voltage_limit=self.voltage_limit)

    def features(self, state: np.ndarray, reference: Any) -> np.ndarray:
        return feedback_features(np.atleast_2d(state), reference)

    def voltages(self, outputs: np.ndarray, reference: Any) -> np.ndarray:
        outputs = np.atleast_2d(outputs)
        b = outputs.shape[0]
        volts = feedforward_voltages(self._vehicle, reference, b, self._matrices)
        correction = OUTPUT_SCALE * outputs
        volts[:, 0] += correction[:, 0] + correction[:, 1]
        volts[:, 1] += correction[:, 0] - correction[:, 1]
        return volts

    def layers(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ws, bs = self.net.unpack(np.asarray(theta, dtype=float))
        return ws[0].copy(), bs[0].copy(), ws[1].copy(), bs[1].copy()

    def from_layers(self, w1: Any, b1: Any, w2: Any, b2: Any) -> np.ndarray:
        theta = np.zeros(self.n_params)
        ws, bs = self.net.unpack(theta)
        ws[0][...], bs[0][...] = np.asarray(w1), np.asarray(b1)
        ws[1][...], bs[1][...] = np.asarray(w2), np.asarray(b2)
        return theta


class _ActionFedPreviewController(PreviewTrackerController):
    """The preview tracker's law with the network's output given from outside.

    :meth:`step` is the law's own (features, feed-forward, integrators, direction, mixer,
    voltage limit and anti-windup); only :meth:`feedback`, the network, returns
    ``10 V · outputs`` set before the step, so that a learner's action takes the network's
    place and nothing else of the law is written twice. Never compiled (a subclass does not
    take its parent's compiled law).
    """

    outputs: np.ndarray

    def feedback(self, features: np.ndarray) -> np.ndarray:
        return OUTPUT_SCALE * self.outputs


class PreviewFormLaw:
    """The preview tracker's law around a learner's network, for one config's members.

    A :class:`~agvtrack.env.tracker_policy.FormLaw`: the observation is the law's own features
    (:func:`~agvtrack.control.preview_tracker.preview_features` on
    :func:`~agvtrack.control.preview_tracker.preview_window` of the reference ahead); the
    voltages are the law's step with the action as the network's output
    (:class:`_ActionFedPreviewController`), its integrators advanced with the fixed gains of
    the start, and told the applied voltages as the simulator tells it.

    Parameters
    ----------
    policy : PreviewTrackerPolicy
    theta : ndarray
        The start's parameter vector (its integral gains are used; its network is the
        learner's, replaced by the actions).
    reference : Reference
        The config's reference (what the law looks ahead on).
    members : int
    """

    def __init__(
        self, policy: PreviewTrackerPolicy, theta: np.ndarray, reference: Reference, members: int
    ) -> None:
        from agvtrack.control.preview_tracker import preview_features, preview_window

        self._features, self._window = preview_features, preview_window
        self.controller = _ActionFedPreviewController(
            policy.net,
            theta=np.asarray(theta, dtype=float),
            reference=reference,
            voltage_limit=policy.voltage_limit,
        )
        self.members = int(members)
        self._observed: Any = None

    def reset(self) -> None:
        self.controller.reset(self.members)
        self._observed = None

    def observe(self, t: float, state: np.ndarray, reference: ReferenceSample) -> np.ndarray:
        from agvtrack.control.base import Observation

        state = np.atleast_2d(state)
        self._observed = Observation(t, state, reference)
        window = self._window(self.controller.reference, t, reference, state.shape[0])
        return self._features(state, reference, window)

    def act(self, outputs: np.ndarray) -> np.ndarray:
        if self._observed is None:
            raise RuntimeError("PreviewFormLaw.act before observe()")
        self.controller.outputs = np.atleast_2d(np.asarray(outputs, dtype=float))
        return self.controller.step(self._observed)

    def applied(self, voltages: np.ndarray) -> None:
        self.controller.applied(voltages)


class _PreviewForm:
    """:class:`PreviewTrackerPolicy` seen by the RL env, its integral gains those of a start."""

    def __init__(self, policy: PreviewTrackerPolicy, theta: np.ndarray) -> None:
        self.policy = policy
        self.theta = np.array(theta, dtype=float)
        self.n_features = policy.n_features
        self.n_outputs = policy.n_outputs
        self.output_bound = policy.output_bound

    def form_law(self, reference: Reference, members: int) -> PreviewFormLaw:
        return PreviewFormLaw(self.policy, self.theta, reference, members)

    def step_cost(
        self, state: np.ndarray, reference: Any, voltages: np.ndarray, previous: np.ndarray
    ) -> np.ndarray:
        return self.policy.step_cost(state, reference, voltages, previous)


class PreviewTrackerPolicy(_TrackerObjective):
    """The preview tracker's law (:mod:`agvtrack.control.preview_tracker`) as a policy class.

    ``E = E_ff + mix(10 V · [d N_s(φ), N_d(φ)] + I)``: the feed-forward outside a
    ``29 → 12 (tansig) → 2 (purelin)`` network on the errors and the reference ahead, and the
    integral action ``I`` with gains ``[k_along, k_cross]`` [V/(m·s)]. The parameter vector is
    the law's own, ``[network weights, k_along, k_cross]`` (388 numbers); the *imitation*
    start is the shipped stage-1 parameters (``agvtrack/data/nn_preview_stage1.json``, trained by
    dataset aggregation on the NMPC teacher, the same for every seed), the *scratch* start the
    network's initialisation from the seed with zero integral gains.

    For reinforcement learning the network is the actor and the integral gains stay those of
    the start (:meth:`rl_form`): the learner's weights replace the network's, the gains are
    carried over (:meth:`with_layers`).

    Parameters
    ----------
    voltage_limit : float
        Symmetric voltage limit [V].
    scales : dict, optional
        Residual scales of the objective (default :data:`RACE_RESIDUAL_SCALES`).
    """

    name = "nn_preview"

    def __init__(self, voltage_limit: float = 24.0, scales: dict[str, float] | None = None) -> None:
        from importlib import resources

        from agvtrack.control.preview_tracker import N_FEATURES as PREVIEW_FEATURES
        from agvtrack.control.preview_tracker import STAGE1_WEIGHTS, load_weights

        with resources.as_file(resources.files("agvtrack") / "data" / STAGE1_WEIGHTS) as path:
            shipped, gains, _ = load_weights(path)
        self.net = shipped
        self.hidden = int(shipped.layer_sizes[1])
        self._shipped = np.concatenate((shipped.get_params(), gains))
        self.voltage_limit = float(voltage_limit)
        self.scales = dict(RACE_RESIDUAL_SCALES if scales is None else scales)
        self.n_features = PREVIEW_FEATURES
        self.n_outputs = 2
        # as the tracker's: an output of ±2·limit/10 V asks one wheel for twice the limit
        self.output_bound = 2.0 * self.voltage_limit / OUTPUT_SCALE

    @property
    def n_params(self) -> int:
        return int(self.net.n_params) + 2

    def initial_weights(self, seed: int) -> np.ndarray:
        from agvtrack.control.preview_tracker import make_network as make_preview_network

        net = make_preview_network(self.hidden, seed=int(seed))
        return np.concatenate((net.get_params(), np.zeros(2)))

    def imitation_start(
        self, settings: RaceSettings, seeds: Sequence[int]
    ) -> dict[int, np.ndarray]:
        """The shipped stage-1 parameters, for every seed (they were trained once)."""
        return {int(seed): self._shipped.copy() for seed in seeds}

    def controller(self, thetas: np.ndarray, scenario: Scenario | None) -> PreviewTrackerController:
        """The preview tracker with per-member parameters, looking ahead on the scenario's
        reference (on the arc of each sample without one)."""
        return PreviewTrackerController(
            self.net,
            theta=thetas,
            reference=None if scenario is None else scenario.build_reference(),
            voltage_limit=self.voltage_limit,
        )

    def rl_form(self, theta: np.ndarray) -> _PreviewForm:
        return _PreviewForm(self, theta)

    def layers(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        theta = np.asarray(theta, dtype=float)
        ws, bs = self.net.unpack(theta[: self.net.n_params])
        return ws[0].copy(), bs[0].copy(), ws[1].copy(), bs[1].copy()

    def from_layers(
        self, w1: Any, b1: Any, w2: Any, b2: Any, gains: Any = (0.0, 0.0)
    ) -> np.ndarray:
        """The parameter vector of the network's four arrays and the integral ``gains``."""
        theta = np.zeros(self.n_params)
        ws, bs = self.net.unpack(theta[: self.net.n_params])
        ws[0][...], bs[0][...] = np.asarray(w1), np.asarray(b1)
        ws[1][...], bs[1][...] = np.asarray(w2), np.asarray(b2)
        theta[self.net.n_params :] = np.asarray(gains, dtype=float)
        return theta

    def with_layers(self, theta: np.ndarray, w1: Any, b1: Any, w2: Any, b2: Any) -> np.ndarray:
        return self.from_layers(w1, b1, w2, b2, np.asarray(theta)[self.net.n_params :])


def make_policy(settings: RaceSettings) -> PolicyClass:
    """The policy class ``settings.policy`` names (:data:`POLICIES`).

    ``nn_tracker`` takes the settings' hidden size; ``nn_preview`` is the shipped network's
    size (12: its imitation start is the shipped parameters).
    """
    if settings.policy == "nn_tracker":
        return NNTrackerPolicy(settings.hidden, settings.voltage_limit)
    if settings.policy == "nn_preview":
        return PreviewTrackerPolicy(settings.voltage_limit)
    raise ConfigError("race.policy", settings.policy, f"one of {POLICIES}")


# --------------------------------------------------------------------------------------------
# the objective, counted in vehicle-steps
# --------------------------------------------------------------------------------------------
class BudgetExhausted(Exception):
    """An evaluation would take the optimiser beyond its vehicle-step budget."""


class ClosedLoopObjective:
    """The closed-loop residuals of weight vectors on fixed runs, counting vehicle-steps.

    Parameters
    ----------
    policy : PolicyClass
    scenarios : sequence of Scenario
        Every scenario contributes its runs ``0 … runs − 1`` (with ``extra_draws``, further
        draws of its stream when ``runs`` exceeds its ``seeds``; without, at most its seeds).
    runs : int
        Runs per scenario.
    budget : int, optional
        Vehicle-steps allowed; an evaluation that would exceed it raises
        :class:`BudgetExhausted` before simulating (``None``: no limit).
    extra_draws : bool
        Whether ``runs`` may exceed a scenario's ``seeds``.

    Attributes
    ----------
    steps : int
        Vehicle-steps simulated so far: per call, weight vectors × runs × controller samples.
    """

    def __init__(
        self,
        policy: PolicyClass,
        scenarios: Sequence[Scenario],
        runs: int,
        budget: int | None = None,
        extra_draws: bool = True,
    ) -> None:
        self.policy = policy
        self.groups = draw_runs(scenarios, runs, extra_draws)
        self.runs = sum(len(d) for _, d in self.groups)
        self.budget = budget
        self.steps = 0

    def steps_per_vector(self) -> int:
        """Vehicle-steps of one weight vector on every run (controller samples × runs)."""
        return sum(len(d) * round(sc.duration / SAMPLE_TIME) for sc, d in self.groups)

    def charge(self, vectors: int) -> None:
        """Count the simulation of ``vectors`` weight vectors on every run, or raise
        :class:`BudgetExhausted` (counting nothing) if it would exceed the budget."""
        cost = vectors * self.steps_per_vector()
        if self.budget is not None and self.steps + cost > self.budget:
            raise BudgetExhausted(f"{self.steps} + {cost} > {self.budget}")
        self.steps += cost

    def _simulate(self, thetas: np.ndarray) -> Any:
        k = thetas.shape[0]
        self.charge(k)
        for sc, draws in self.groups:
            controller = self.policy.controller(np.repeat(thetas, len(draws), axis=0), sc)
            yield simulate_runs(
                controller, sc, draws, voltage_limit=self.policy.voltage_limit, repeat=k
            )

    def residuals(self, thetas: np.ndarray) -> np.ndarray:
        """``(K, m)`` residuals of ``thetas (K, n)`` (non-finite entries set to 1e6)."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        k = thetas.shape[0]
        rows = [
            self.policy.residuals(result, self.runs).reshape(k, -1)
            for result in self._simulate(thetas)
        ]
        out = np.concatenate(rows, axis=1)
        return np.where(np.isfinite(out), out, 1e6)

    def costs(self, thetas: np.ndarray) -> np.ndarray:
        """``½‖r‖²`` of every row of ``thetas``."""
        r = self.residuals(thetas)
        return 0.5 * np.sum(r * r, axis=1)

    def position_rmse(self, thetas: np.ndarray) -> np.ndarray:
        """Position RMSE [m] of every run for every weight vector, ``(K, runs)``; ``inf``
        where a run diverged or ran away (as the benchmark counts it)."""
        from agvtrack.experiments.benchmark import RUNAWAY_DISTANCE

        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        k = thetas.shape[0]
        out = []
        for result in self._simulate(thetas):
            rmse = np.asarray(result.metrics()["position_rmse"], dtype=float)
            runaway = np.max(result.position_error, axis=1) > RUNAWAY_DISTANCE
            out.append(np.where(result.diverged | runaway, np.inf, rmse).reshape(k, -1))
        return np.concatenate(out, axis=1)


# --------------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RaceSettings:
    """One race: who, how many seeds, what budget, which runs (see :meth:`quick`).

    Attributes
    ----------
    optimizers : tuple of str
        Among :data:`OPTIMIZERS`.
    seeds : int
        Seeds per optimiser and initialisation (seeds ``0 … seeds − 1``).
    initialisations : tuple of str
        Among :data:`INITIALISATIONS`.
    budget : int
        Vehicle-steps per training run.
    checkpoints : int
        Budget checkpoints of the learning curves besides 0 (equally spaced up to ``budget``).
    training_scenarios : tuple of str or None
        Names of the training suite's scenarios the objective uses (``None``: all six).
    training_runs, training_duration : int, float
        Runs per training scenario and their length [s] (the objective's batch).
    holdout_runs, holdout_duration : int, float
        Runs per held-out scenario and length [s] of the learning curves' score.
    evaluation_runs, evaluation_duration : int, float
        Runs per evaluation scenario and length [s] of the final race.
    rl_members : int
        Vehicles per training scenario in the RL vector env.
    imitation_runs, imitation_stride, imitation_epochs : int
        Stage 1 (the *imitation* start): runs per training reference recorded from the teacher,
        every how many samples, epochs of ``trainlm`` at most.
    adam_learning_rate, cma_sigma : float
        Adam's step size (its usual default) and CMA-ES's initial σ.
    hidden : int
        Hidden neurons of ``nn_tracker`` (``nn_preview`` has the shipped network's 12).
    voltage_limit : float
        Symmetric voltage limit [V].
    policy : str
        The policy class, among :data:`POLICIES` (:func:`make_policy`).
    """

    optimizers: tuple[str, ...] = ("lm", "adam", "cma", "ppo")
    seeds: int = 5
    initialisations: tuple[str, ...] = INITIALISATIONS
    budget: int = 4_000_000
    checkpoints: int = 8
    training_scenarios: tuple[str, ...] | None = None
    training_runs: int = 1
    training_duration: float = 5.0
    holdout_runs: int = 4
    holdout_duration: float = 40.0
    evaluation_runs: int = 10
    evaluation_duration: float = 40.0
    rl_members: int = 16
    imitation_runs: int = 6
    imitation_stride: int = 5
    imitation_epochs: int = 200
    adam_learning_rate: float = 1e-3
    cma_sigma: float = 0.1
    hidden: int = 8
    voltage_limit: float = 24.0
    policy: str = "nn_tracker"

    @classmethod
    def quick(cls, policy: str = "nn_tracker") -> RaceSettings:
        """Minutes on two cores: lm, cma and ppo, 3 seeds, imitation starts, a small budget.

        The budget is :func:`quick_budget` of the policy class ``policy``: 250 000
        vehicle-steps for ``nn_tracker`` (3.7 of its Jacobians), 588 000 for ``nn_preview``
        (two of its 291 750-step Jacobians and six single evaluations), the same for every
        optimiser.

        Raises
        ------
        ConfigError
            ``race.policy`` for a name not in :data:`POLICIES`.
        """
        settings = cls(
            optimizers=("lm", "cma", "ppo"),
            seeds=3,
            initialisations=("imitation",),
            budget=QUICK_BUDGET,
            checkpoints=5,
            training_scenarios=QUICK_TRAINING_SCENARIOS,
            training_runs=1,
            training_duration=2.5,
            holdout_runs=1,
            holdout_duration=20.0,
            evaluation_runs=2,
            evaluation_duration=20.0,
            rl_members=16,
            imitation_runs=2,
            imitation_stride=10,
            imitation_epochs=40,
            policy=policy,
        )
        return replace(settings, budget=quick_budget(make_policy(settings), settings))

    def check(self) -> None:
        """Raise :class:`ConfigError` naming the first invalid field."""
        if self.policy not in POLICIES:
            raise ConfigError("race.policy", self.policy, f"one of {POLICIES}")
        if not self.optimizers or len(set(self.optimizers)) != len(self.optimizers):
            raise ConfigError("race.optimizers", self.optimizers, f"distinct among {OPTIMIZERS}")
        for name in self.optimizers:
            if name not in OPTIMIZERS:
                raise ConfigError("race.optimizers", name, f"one of {OPTIMIZERS}")
        if not self.initialisations or len(set(self.initialisations)) != len(self.initialisations):
            raise ConfigError(
                "race.initialisations", self.initialisations, f"distinct among {INITIALISATIONS}"
            )
        for name in self.initialisations:
            if name not in INITIALISATIONS:
                raise ConfigError("race.initialisations", name, f"one of {INITIALISATIONS}")
        for name in (
            "seeds",
            "budget",
            "checkpoints",
            "training_runs",
            "holdout_runs",
            "evaluation_runs",
            "rl_members",
            "imitation_runs",
            "imitation_stride",
            "imitation_epochs",
            "hidden",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"race.{name}", value, "an integer >= 1")
        for name in (
            "training_duration",
            "holdout_duration",
            "evaluation_duration",
            "adam_learning_rate",
            "cma_sigma",
            "voltage_limit",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"race.{name}", value, "a finite number > 0")
        known = [s.name for s in TRAINING_SUITE]
        if self.training_scenarios is not None:
            if not self.training_scenarios or any(n not in known for n in self.training_scenarios):
                raise ConfigError(
                    "race.training_scenarios", self.training_scenarios, f"names among {known}"
                )
        if self.budget < self.checkpoints:
            raise ConfigError("race.budget", self.budget, f">= checkpoints ({self.checkpoints})")

    def budget_checkpoints(self) -> list[int]:
        """``0, budget/K, …, budget`` [vehicle-steps], ``K = checkpoints``."""
        return [round(self.budget * k / self.checkpoints) for k in range(self.checkpoints + 1)]

    def training_suite(self) -> tuple[Scenario, ...]:
        names = self.training_scenarios
        return tuple(
            replace(s, duration=self.training_duration)
            for s in TRAINING_SUITE
            if names is None or s.name in names
        )

    def holdout_suite(self) -> tuple[Scenario, ...]:
        return tuple(
            replace(s, duration=min(s.duration, self.holdout_duration)) for s in HOLDOUT_SUITE
        )

    def evaluation_suite(self) -> tuple[Scenario, ...]:
        return tuple(
            replace(s, duration=min(s.duration, self.evaluation_duration)) for s in EVALUATION_SUITE
        )

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["optimizers"] = list(self.optimizers)
        out["initialisations"] = list(self.initialisations)
        if self.training_scenarios is not None:
            out["training_scenarios"] = list(self.training_scenarios)
        return out


def jacobian_steps(policy: PolicyClass, settings: RaceSettings) -> int:
    """Vehicle-steps of one forward-difference Jacobian on the settings' training batch: the
    base and one perturbed vector per parameter, ``(n_params + 1) × steps per vector``."""
    objective = ClosedLoopObjective(policy, settings.training_suite(), settings.training_runs)
    return (policy.n_params + 1) * objective.steps_per_vector()


def quick_budget(policy: PolicyClass, settings: RaceSettings) -> int:
    """The quick race's budget for ``policy`` on the settings' training batch [vehicle-steps].

    :data:`QUICK_BUDGET`, or, where that is less, :data:`QUICK_JACOBIANS` Jacobians of the
    policy and :data:`QUICK_EVALUATIONS` single evaluations: on the quick batch (3 runs of
    2.5 s, 750 vehicle-steps per vector) 250 000 for ``nn_tracker`` (a Jacobian: 68 250) and
    (2 · 389 + 6) · 750 = 588 000 for ``nn_preview`` (a Jacobian: 291 750). One number for
    every optimiser of the race.
    """
    objective = ClosedLoopObjective(policy, settings.training_suite(), settings.training_runs)
    vectors = QUICK_JACOBIANS * (policy.n_params + 1) + QUICK_EVALUATIONS
    return max(QUICK_BUDGET, vectors * objective.steps_per_vector())


# --------------------------------------------------------------------------------------------
# one training run
# --------------------------------------------------------------------------------------------
@dataclass
class WeightLog:
    """The weights an optimiser held after each update: ``(vehicle-steps, CPU s, theta)``."""

    start_cpu: float = field(default_factory=time.process_time)
    entries: list[tuple[int, float, np.ndarray]] = field(default_factory=list)

    def record(self, steps: int, theta: np.ndarray) -> None:
        cpu = time.process_time() - self.start_cpu
        self.entries.append((int(steps), cpu, np.array(theta, dtype=float)))

    def at(self, budget: int) -> tuple[int, float, np.ndarray]:
        """The last entry within ``budget`` vehicle-steps (the start if none)."""
        within = [e for e in self.entries if e[0] <= budget]
        return within[-1] if within else self.entries[0]


@dataclass(frozen=True)
class OptimizerRun:
    """What one optimiser's training run works with.

    Attributes
    ----------
    policy : PolicyClass
        The policy class the weights belong to.
    objective : ClosedLoopObjective
        The budgeted closed-loop objective (it raises :class:`BudgetExhausted` at the budget).
    theta0 : ndarray
        The starting weights (the run's own copy).
    seed : int
        The run's seed.
    settings : RaceSettings
        The race's settings (the optimisers' own options among them).
    log : WeightLog
        Where the run records its weights after each update.
    """

    policy: PolicyClass
    objective: ClosedLoopObjective
    theta0: np.ndarray
    seed: int
    settings: RaceSettings
    log: WeightLog


#: Trains within the objective's budget, recording its weights in the run's log.
Optimizer = Callable[[OptimizerRun], None]


def _run_lm(run: OptimizerRun) -> None:
    """The tracker's stage-2 LM: Nielsen damping, τ = 1, forward differences as in stage 2.

    Without stage 2's anchor the Gauss–Newton matrix is ill-conditioned, and the solver's
    defaults (Marquardt scaling, geodesic acceleration) fail at the first iteration (μ beyond
    its bound without a cost decrease, on a 2-reference check of the training cost); the race
    uses identity scaling without acceleration (Levenberg's form with Nielsen's damping).
    """
    from agvtrack.optim.lm import levenberg_marquardt

    objective, log = run.objective, run.log
    step = 1e-5  # the tracker's fd_step

    def fun(theta: np.ndarray) -> np.ndarray:
        return objective.residuals(theta[None, :])[0]

    def jac(theta: np.ndarray) -> np.ndarray:
        return forward_difference_jacobian(objective.residuals, theta, step)[1]

    def callback(it: Any) -> bool:
        log.record(objective.steps, it.x)
        return False

    try:
        levenberg_marquardt(
            fun,
            run.theta0,
            jac,
            damping="nielsen",
            scaling="identity",
            geodesic=False,
            tau=1.0,
            max_iter=100_000,
            callback=callback,
        )
    except BudgetExhausted:
        pass


def _run_adam(run: OptimizerRun) -> None:
    """Adam (β = 0.9, 0.999, ε = 1e-8) on ``g = Jᵀr`` from the stage-2 Jacobian."""
    objective, log = run.objective, run.log
    step, lr = 1e-5, run.settings.adam_learning_rate
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    theta = run.theta0.copy()
    m = np.zeros_like(theta)
    v = np.zeros_like(theta)
    t = 0
    try:
        while True:
            r, jacobian = forward_difference_jacobian(objective.residuals, theta, step)
            grad = jacobian.T @ r
            t += 1
            m = beta1 * m + (1 - beta1) * grad
            v = beta2 * v + (1 - beta2) * grad * grad
            theta = theta - lr * (m / (1 - beta1**t)) / (np.sqrt(v / (1 - beta2**t)) + eps)
            log.record(objective.steps, theta)
    except BudgetExhausted:
        pass


def _run_cma(run: OptimizerRun) -> None:
    """CMA-ES of the ``cma`` package (its default population), the best candidate logged."""
    import cma

    objective, log, theta0 = run.objective, run.log, run.theta0
    es = cma.CMAEvolutionStrategy(
        theta0, run.settings.cma_sigma, {"seed": run.seed + 1, "verbose": -9, "maxiter": 10**9}
    )
    best, best_cost = theta0.copy(), math.inf
    try:
        while True:
            candidates = np.asarray(es.ask())
            costs = objective.costs(candidates)
            es.tell(list(candidates), list(np.minimum(costs, 1e30)))
            k = int(np.argmin(costs))
            if costs[k] < best_cost:
                best, best_cost = candidates[k].copy(), float(costs[k])
            log.record(objective.steps, best)
    except BudgetExhausted:
        pass


def _rl_env(
    policy: PolicyClass,
    objective: ClosedLoopObjective,
    settings: RaceSettings,
    seed: int,
    theta0: np.ndarray,
) -> Any:
    """The RL vector env on the objective's training scenarios (their references and spread),
    the policy's form for the start ``theta0``."""
    from agvtrack.env.core import TrackingConfig
    from agvtrack.env.tracker_policy import PolicyFormVecEnv
    from agvtrack.experiments.suites import PERTURBED_FIELDS, SENSOR_NOISE

    configs = []
    for sc, _ in objective.groups:
        noise = None
        if sc.noise:
            noise = np.zeros(5)
            noise[: len(SENSOR_NOISE)] = SENSOR_NOISE[:5]
        configs.append(
            TrackingConfig(
                reference=sc.build_reference(),
                duration=sc.duration,
                parameter_variations={f: sc.perturbation for f in PERTURBED_FIELDS}
                if sc.perturbation > 0
                else None,
                measurement_noise=noise,
                initial_pose_std=sc.pose_offset_std,
                voltage_limit=policy.voltage_limit,
                corridor_width=1e6,
            )
        )
    return PolicyFormVecEnv(policy.rl_form(theta0), configs, settings.rl_members, seed=seed)


def _run_sb3(algorithm: str) -> Optimizer:
    def train(run: OptimizerRun) -> None:
        import torch
        from stable_baselines3 import PPO, SAC
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.logger import Logger

        policy, objective, log, seed = run.policy, run.objective, run.log, run.seed
        torch.set_num_threads(1)
        env = _rl_env(policy, objective, run.settings, seed, run.theta0)
        budget = objective.budget if objective.budget is not None else 10**12
        start = objective.steps
        kwargs = {"activation_fn": torch.nn.Tanh}
        if algorithm == "ppo":
            model = PPO(
                "MlpPolicy",
                env,
                seed=seed,
                device="cpu",
                policy_kwargs={**kwargs, "net_arch": {"pi": [policy.hidden], "vf": [64, 64]}},
            )
            first, action = model.policy.mlp_extractor.policy_net[0], model.policy.action_net
        else:
            model = SAC(
                "MlpPolicy",
                env,
                seed=seed,
                device="cpu",
                policy_kwargs={**kwargs, "net_arch": {"pi": [policy.hidden], "qf": [256, 256]}},
            )
            first, action = model.actor.latent_pi[0], model.actor.mu
        # a logger with no folder and no outputs: stable-baselines3's default creates an
        # SB3-<date> folder in the temporary directory on every learn(), outside the run folder
        model.set_logger(Logger(folder=None, output_formats=[]))
        squash = algorithm == "sac"

        def load(theta: np.ndarray) -> None:
            w1, b1, w2, b2 = policy.layers(theta)
            if squash:  # tanh(mu) · bound ≈ the network near 0: start from the same law
                w2, b2 = w2 / policy.output_bound, b2 / policy.output_bound
            with torch.no_grad():
                for param, value in zip(
                    (first.weight, first.bias, action.weight, action.bias),
                    (w1, b1, w2, b2),
                    strict=True,
                ):
                    param.copy_(torch.as_tensor(value, dtype=param.dtype))

        def current() -> np.ndarray:
            w1, b1, w2, b2 = (
                p.detach().cpu().numpy().astype(float)
                for p in (first.weight, first.bias, action.weight, action.bias)
            )
            if squash:  # back through the same scale: the linearised law, in the policy class
                w2, b2 = w2 * policy.output_bound, b2 * policy.output_bound
            return policy.with_layers(run.theta0, w1, b1, w2, b2)

        load(run.theta0)

        class Budget(BaseCallback):
            def _on_step(self) -> bool:
                objective.steps = start + env.vehicle_steps
                return objective.steps + env.num_envs <= budget

            def _on_rollout_start(self) -> None:
                # after the previous rollout's update: the policy those steps bought
                log.record(objective.steps, current())

        model.learn(total_timesteps=max(budget - start, 1), callback=Budget())
        objective.steps = start + env.vehicle_steps
        log.record(objective.steps, current())
        env.close()

    return train


_OPTIMIZER_RUNS: dict[str, Optimizer] = {
    "lm": _run_lm,
    "adam": _run_adam,
    "cma": _run_cma,
    "ppo": _run_sb3("ppo"),
    "sac": _run_sb3("sac"),
}


def train_one(
    name: str,
    policy: PolicyClass,
    theta0: np.ndarray,
    seed: int,
    settings: RaceSettings,
) -> tuple[WeightLog, int]:
    """Train ``policy`` from ``theta0`` by optimiser ``name`` within ``settings.budget``.

    Returns the log of its weights and the vehicle-steps it used (at most the budget).
    """
    import random

    from threadpoolctl import threadpool_limits

    if name not in _OPTIMIZER_RUNS:
        raise ConfigError("race.optimizers", name, f"one of {OPTIMIZERS}")
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 - libraries that draw from the global stream
    objective = ClosedLoopObjective(
        policy, settings.training_suite(), settings.training_runs, budget=settings.budget
    )
    log = WeightLog()
    log.record(0, theta0)
    with threadpool_limits(limits=1):
        _OPTIMIZER_RUNS[name](OptimizerRun(policy, objective, theta0.copy(), seed, settings, log))
    return log, objective.steps


# --------------------------------------------------------------------------------------------
# starting weights
# --------------------------------------------------------------------------------------------
def imitation_weights(
    policy: PolicyClass, settings: RaceSettings, seeds: Sequence[int]
) -> dict[int, np.ndarray]:
    """Stage 1 of the tracker per seed: ``trainlm`` on the shipped teacher's recorded voltages.

    The teacher is the shipped tracker's (the tuned LQR with its position weights × 30); its
    data are recorded once on ``imitation_runs`` runs of every training reference (20 s) and
    the network trained per seed (initialisation and data division from that seed).
    """
    from agvtrack.experiments.tracker import (
        imitation_data,
        imitation_network,
        scale_teacher_gains,
    )
    from agvtrack.experiments.tune_baselines import baseline_tables

    teacher = scale_teacher_gains(baseline_tables()["lqr"], {"q_along": 30.0, "q_cross": 30.0})
    suite = tuple(replace(s, seeds=settings.imitation_runs) for s in TRAINING_SUITE)
    X, Y = imitation_data(suite, policy.voltage_limit, settings.imitation_stride, teacher)
    out = {}
    for seed in seeds:
        trained, _ = imitation_network(
            X, Y, hidden=policy.hidden, seed=seed, epochs=settings.imitation_epochs
        )
        out[seed] = trained.get_params()
    return out


# --------------------------------------------------------------------------------------------
# the race
# --------------------------------------------------------------------------------------------
#: The optimisers whose runs cost the most CPU per vehicle-step (gradient steps of networks).
RL_OPTIMIZERS = ("ppo", "sac")

RunKey = tuple[str, str, int]


def _train_lane(
    tasks: list[tuple[str, np.ndarray, int]], policy: PolicyClass, settings: RaceSettings
) -> list[tuple[list[tuple[int, float, np.ndarray]], int]]:
    """:func:`train_one` of every ``(optimizer, start weights, seed)``: a worker's task."""
    out = []
    for name, theta0, seed in tasks:
        weights, used = train_one(name, policy, theta0, seed, settings)
        out.append((weights.entries, used))
    return out


def _train_all(
    keys: list[RunKey],
    starts: dict[str, dict[int, np.ndarray]],
    policy: PolicyClass,
    settings: RaceSettings,
    jobs: int,
    say: Callable[[str], None],
    on_run: Callable[[str, str, int], None] | None,
) -> dict[RunKey, tuple[list[tuple[int, float, np.ndarray]], int]]:
    """Every training run's weight log and vehicle-steps, by ``(init, optimizer, seed)``."""
    from agvtrack import workers

    if jobs not in (1, 2):
        raise ConfigError("race.jobs", jobs, "1 or 2")
    costly = [k for k in keys if k[1] in RL_OPTIMIZERS]
    beside = costly[0::2] if jobs == 2 else []
    here = [k for k in keys if k not in beside]
    job = None
    if beside:
        tasks = [(name, starts[init][seed], seed) for init, name, seed in beside]
        job = workers.start(
            _train_lane, tasks, policy, settings, what="the race's RL runs", beside=True
        )
    out = {}
    try:
        for key in here:
            init, name, seed = key
            t0 = time.perf_counter()
            (result,) = _train_lane([(name, starts[init][seed], seed)], policy, settings)
            out[key] = result
            say(
                f"{init} {name} seed {seed}: {result[1]} vehicle-steps, "
                f"{len(result[0]) - 1} updates ({time.perf_counter() - t0:.0f} s)"
            )
            if on_run is not None:
                on_run(name, init, seed)
        if job is not None:
            for key, result in zip(beside, job.result(), strict=True):
                out[key] = result
                init, name, seed = key
                say(f"{init} {name} seed {seed}: {result[1]} vehicle-steps (beside)")
                if on_run is not None:
                    on_run(name, init, seed)
    finally:
        if job is not None:
            job.cancel()
    return out


def _median_interval(values: np.ndarray, seed: int = 0, resamples: int = 2000) -> list[float]:
    """Bootstrap 95 % percentile interval of the median."""
    rng = np.random.default_rng(seed)
    finite = np.where(np.isfinite(values), values, 1e3)
    picks = rng.integers(0, finite.size, size=(resamples, finite.size))
    medians = np.median(finite[picks], axis=1)
    bounds = [float(np.quantile(medians, 0.025)), float(np.quantile(medians, 0.975))]
    return [math.inf if b >= 1e3 else b for b in bounds]  # a median of runs that ran away


def final_evaluation(
    finals: dict[str, list[tuple[int, np.ndarray]]],
    policy: PolicyClass,
    settings: RaceSettings,
) -> dict[str, Any]:
    """Race every final policy on the evaluation suite (subset of ``settings``).

    Parameters
    ----------
    finals : dict
        Per optimiser, ``(seed, final weights)`` per run.

    Returns
    -------
    dict
        Per optimiser: the pooled per-run position RMSE (seed-major, ``inf`` for a run that
        diverged or ran away), median, 95 % interval, mean over the finite runs, their count
        and the paired Wilcoxon test and win rate against ``lm``.
    """
    from agvtrack.stats import paired_win_rate, wilcoxon_signed_rank

    suite = settings.evaluation_suite()
    scorer = ClosedLoopObjective(policy, suite, settings.evaluation_runs, extra_draws=False)
    pooled = {}
    for name, runs in finals.items():
        thetas = np.stack([theta for _, theta in runs])
        pooled[name] = scorer.position_rmse(thetas).ravel()
    out: dict[str, Any] = {
        "suite": [s.to_dict() for s in suite],
        "runs_per_policy": scorer.runs,
        "optimizers": {},
    }
    for name, values in pooled.items():
        entry = {
            "position_rmse": values,
            "median_position_rmse": float(np.median(values)),
            "interval_95": _median_interval(values),
            "mean_position_rmse": float(np.mean(values[np.isfinite(values)]))
            if np.isfinite(values).any()
            else math.inf,
            "diverged": int(np.sum(~np.isfinite(values))),
        }
        if name != "lm" and "lm" in pooled and pooled["lm"].shape == values.shape:
            a = np.where(np.isfinite(values), values, 1e3)
            b = np.where(np.isfinite(pooled["lm"]), pooled["lm"], 1e3)
            entry["wilcoxon_against_lm"] = wilcoxon_signed_rank(a, b)
            entry["win_rate_against_lm"] = paired_win_rate(a, b)
        out["optimizers"][name] = entry
    return out


def run_race(
    settings: RaceSettings | None = None,
    policy: PolicyClass | None = None,
    *,
    log: Callable[[str], None] | None = None,
    on_run: Callable[[str, str, int], None] | None = None,
    jobs: int = 1,
) -> dict[str, Any]:
    """Run the race; the payload of ``race.json`` (no files written).

    Parameters
    ----------
    settings : RaceSettings, optional
        Default: :class:`RaceSettings` ``()``.
    policy : PolicyClass, optional
        Default: the settings' policy class (:func:`make_policy`).
    log : callable, optional
        Receives one line per stage and training run.
    on_run : callable, optional
        Called ``(optimizer, initialisation, seed)`` after every training run.
    jobs : int
        1: every training run here; 2: the reinforcement-learning runs (the costly ones),
        alternately, in one worker process beside this one (:func:`agvtrack.workers.start`).
        The bits do not depend on it: every run seeds itself.

    Returns
    -------
    dict
        ``schema``, ``settings``, ``budget_checkpoints``, ``optimizers`` (the imitation start's
        runs, or the first initialisation's), ``conditions`` (every initialisation's, same
        layout), ``final_evaluation`` (per initialisation) and ``timings``.
    """
    import torch

    settings = RaceSettings() if settings is None else settings
    settings.check()
    policy = make_policy(settings) if policy is None else policy
    say = log or (lambda line: None)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    seeds = list(range(settings.seeds))
    checkpoints = settings.budget_checkpoints()
    timings: dict[str, float] = {}

    starts: dict[str, dict[int, np.ndarray]] = {}
    if "imitation" in settings.initialisations:
        t0 = time.perf_counter()
        say(f"stage 1 (imitation) for seeds {seeds}")
        starts["imitation"] = policy.imitation_start(settings, seeds)
        timings["imitation"] = time.perf_counter() - t0
    if "scratch" in settings.initialisations:
        starts["scratch"] = {s: policy.initial_weights(s) for s in seeds}

    holdout = ClosedLoopObjective(
        policy, settings.holdout_suite(), settings.holdout_runs, extra_draws=False
    )

    keys = [(i, n, s) for i in settings.initialisations for n in settings.optimizers for s in seeds]
    t0 = time.perf_counter()
    trained = _train_all(keys, starts, policy, settings, jobs, say, on_run)
    timings["training"] = time.perf_counter() - t0

    conditions: dict[str, Any] = {}
    finals_by_init: dict[str, Any] = {}
    for init in settings.initialisations:
        optimizers: dict[str, Any] = {}
        finals: dict[str, list[tuple[int, np.ndarray]]] = {}
        for name in settings.optimizers:
            runs = []
            for seed in seeds:
                entries, used = trained[(init, name, seed)]
                weights = WeightLog(entries=entries)
                picked = [weights.at(c) for c in checkpoints]
                scores = np.median(holdout.position_rmse(np.stack([p[2] for p in picked])), axis=1)
                runs.append(
                    {
                        "seed": seed,
                        "sim_steps": list(checkpoints),
                        "steps_used": [p[0] for p in picked],
                        "cpu_s": [p[1] for p in picked],
                        "holdout_rmse": [float(s) for s in scores],
                        "total_steps": int(used),
                        "updates": len(entries) - 1,
                    }
                )
                finals.setdefault(name, []).append((seed, entries[-1][2]))
                say(
                    f"{init} {name} seed {seed}: held-out median "
                    f"{scores[0]:.5f} → {scores[-1]:.5f} m"
                )
            optimizers[name] = {"runs": runs}
        conditions[init] = {"optimizers": optimizers}
        t0 = time.perf_counter()
        finals_by_init[init] = final_evaluation(finals, policy, settings)
        timings[f"final_evaluation_{init}"] = time.perf_counter() - t0
    primary = "imitation" if "imitation" in conditions else settings.initialisations[0]
    return {
        "schema": RACE_SCHEMA,
        "policy": {"name": policy.name, "n_params": policy.n_params, "hidden": policy.hidden},
        "settings": settings.to_dict(),
        "residual_scales": getattr(policy, "scales", None),
        "budget_checkpoints": checkpoints,
        "holdout": {
            "suite": [s.to_dict() for s in settings.holdout_suite()],
            "runs": holdout.runs,
            "score": "median over the runs of the position RMSE [m]",
        },
        "primary_initialisation": primary,
        "optimizers": conditions[primary]["optimizers"],
        "conditions": conditions,
        "final_evaluation": finals_by_init,
        "timings": timings,
    }


# --------------------------------------------------------------------------------------------
# summaries (for race.md, the report and docs)
# --------------------------------------------------------------------------------------------
def reach_levels(payload: dict[str, Any], condition: str | None = None) -> dict[str, Any]:
    """Vehicle-steps and CPU seconds each optimiser takes to reach given held-out levels.

    The levels are every optimiser's final median held-out RMSE (median over seeds of the last
    checkpoint's score), so the table answers "how long does X take to reach Y's final score".
    Per optimiser and level: the median over seeds of the first checkpoint's budget and CPU
    seconds at which the run's score is at or below the level (``None`` where fewer than half
    the seeds reach it).
    """
    condition = condition or payload["primary_initialisation"]
    optimizers = payload["conditions"][condition]["optimizers"]
    levels = {
        name: float(np.median([float(run["holdout_rmse"][-1]) for run in entry["runs"]]))
        for name, entry in optimizers.items()
    }
    out: dict[str, Any] = {"levels": levels, "steps": {}, "cpu_s": {}}
    for name, entry in optimizers.items():
        out["steps"][name], out["cpu_s"][name] = {}, {}
        for level_name, level in levels.items():
            if not math.isfinite(level):  # most runs of that optimiser ran away: no level
                out["steps"][name][level_name] = out["cpu_s"][name][level_name] = None
                continue
            steps, cpu = [], []
            for run in entry["runs"]:
                hit = [k for k, score in enumerate(run["holdout_rmse"]) if float(score) <= level]
                steps.append(run["sim_steps"][hit[0]] if hit else math.inf)
                cpu.append(run["cpu_s"][hit[0]] if hit else math.inf)
            median_steps, median_cpu = float(np.median(steps)), float(np.median(cpu))
            out["steps"][name][level_name] = median_steps if math.isfinite(median_steps) else None
            out["cpu_s"][name][level_name] = median_cpu if math.isfinite(median_cpu) else None
    return out


def _metres(value: float) -> str:
    """A position RMSE [m] for a table: 5 decimals, ``inf`` for runs that ran away (the
    bootstrap counts them as 1000 m)."""
    return "inf" if not math.isfinite(value) or value >= 1e3 else f"{value:.5f}"


def leaderboard_rows(payload: dict[str, Any], condition: str | None = None) -> list[list[Any]]:
    """One row per optimiser: held-out start and final medians, final evaluation, test."""
    condition = condition or payload["primary_initialisation"]
    optimizers = payload["conditions"][condition]["optimizers"]
    final = payload["final_evaluation"][condition]["optimizers"]
    rows = []
    for name, entry in optimizers.items():
        start = float(np.median([float(run["holdout_rmse"][0]) for run in entry["runs"]]))
        end = float(np.median([float(run["holdout_rmse"][-1]) for run in entry["runs"]]))
        cpu = float(np.median([run["cpu_s"][-1] for run in entry["runs"]]))
        ev = final[name]
        values = np.array([float(v) for v in ev["position_rmse"]])
        finite = values[np.isfinite(values)]
        test = ev.get("wilcoxon_against_lm")
        low, high = (float(v) for v in ev["interval_95"])
        rows.append(
            [
                name,
                len(entry["runs"]),
                _metres(start),
                _metres(end),
                f"{cpu:.1f}",
                _metres(float(ev["median_position_rmse"])),
                f"[{_metres(low)}, {_metres(high)}]",
                f"{np.mean(finite):.5f}" if finite.size else "—",
                f"{values.size - finite.size} / {values.size}",
                "—" if test is None or test["p_value"] is None else f"{test['p_value']:.2g}",
                "—" if test is None else f"{ev['win_rate_against_lm']:.2f}",
            ]
        )
    return rows


LEADERBOARD_HEADER = (
    "optimiser",
    "seeds",
    "held-out start [m]",
    "held-out final [m]",
    "CPU [s]",
    "evaluation median [m]",
    "95 % interval [m]",
    "evaluation mean, finite runs [m]",
    "diverged or ran away",
    "Wilcoxon p vs lm",
    "win rate vs lm",
)


def race_markdown(payload: dict[str, Any]) -> str:
    """Markdown tables of every condition: the leaderboard and the steps to reach each level."""
    lines = []
    for condition in payload["conditions"]:
        lines += [
            f"### start: {condition}",
            "",
            "| " + " | ".join(LEADERBOARD_HEADER) + " |",
            "|" + "---|" * len(LEADERBOARD_HEADER),
        ]
        lines += [
            "| " + " | ".join(str(c) for c in row) + " |"
            for row in leaderboard_rows(payload, condition)
        ]
        reach = reach_levels(payload, condition)
        names = list(reach["levels"])
        lines += [
            "",
            "vehicle-steps (median over seeds) to reach each optimiser's final held-out median "
            "(— : not reached by half the seeds):",
            "",
            "| optimiser | "
            + " | ".join(f"{n}'s {reach['levels'][n]:.5f} m" for n in names)
            + " |",
            "|---|" + "---|" * len(names),
        ]
        for name in names:
            cells = [
                "—" if reach["steps"][name][n] is None else f"{reach['steps'][name][n]:.3g}"
                for n in names
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
