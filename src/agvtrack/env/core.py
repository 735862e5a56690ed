"""What the single and the vectorised tracking environments share.

The settings (:class:`TrackingConfig`, validated once), the observation and reward as batch-first
functions, the per-episode draws (random reference, perturbed plant, initial pose) and the plant
step over one controller sample. Both environments call exactly these functions, so a vector of
``N`` members and ``N`` single environments compute the same thing.

The environments step on the simulator's own compiled plant step
(:func:`agvtrack.sim.plant.plant_sample`: classical RK4 with step ``dt`` on the compiled
derivative the simulator's loops call, the voltages held over the controller sample), and
compute observation and reward compiled as well, all members in one call per sample
(:class:`SampleBuffers`). An agvtrack controller run as a policy therefore reproduces
``simulate`` bit for bit. The NumPy functions here (:func:`plant_step` on
:meth:`agvtrack.vehicle.Vehicle.derivative`, :func:`observation`, :func:`tracking_reward`,
:func:`position_error`) are the readable reference the compiled step is tested against
(``tests/env/test_env_plant.py``), and what a batch-first caller uses on its own arrays.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from numbers import Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agvtrack._validate import (
    NONE,
    InstanceOf,
    Interval,
    Pair,
    Rule,
    StrOptions,
    array,
    check_constraints,
    check_value,
)
from agvtrack._validate import ArrayLike as ArrayData
from agvtrack.defaults import VOLTAGE_LIMIT
from agvtrack.errors import ConfigError
from agvtrack.metrics import robot_frame_errors
from agvtrack.trajectory import REFERENCES, Circle, Reference, ReferenceSample, make_reference
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "DEFAULT_REFERENCE_RANGES",
    "DEFAULT_WEIGHTS",
    "OBSERVATION_LABELS",
    "OBSERVATION_UNITS",
    "REFERENCE_FIELDS",
    "TRACKING_CONSTRAINTS",
    "TrackingConfig",
    "observation",
    "random_reference",
    "tracking_reward",
]

Array = NDArray[np.float64]

#: Observation components, in order.
OBSERVATION_LABELS: tuple[str, ...] = (
    "along_track",
    "cross_track",
    "sin_heading_error",
    "cos_heading_error",
    "v_ref",
    "omega_ref",
    "v",
    "omega",
)
#: Unit of each observation component.
OBSERVATION_UNITS: tuple[str, ...] = ("m", "m", "-", "-", "m/s", "rad/s", "m/s", "rad/s")

#: Reward weights of the default environment (this project's choice, not the paper's):
#: ``along_track``, ``cross_track`` [1/m²], ``heading`` [1/rad²], ``speed`` [s²/m²] and
#: ``effort`` [1/V²]. With these, 1 cm of position error costs 1e-4 per sample and the paper
#: circle's steady voltages (|u|² ≈ 53 V²) about 5e-5.
DEFAULT_WEIGHTS: dict[str, float] = {
    "along_track": 1.0,
    "cross_track": 1.0,
    "heading": 1.0,
    "speed": 0.0,
    "effort": 1e-6,
}

#: Uniform ranges ``(low, high)`` of the random reference family (this project's choice),
#: per kind and option. Besides these, a circle's direction (``clockwise``) and a lemniscate's
#: ``kind`` (Gerono or Bernoulli) are drawn with probability 1/2 each.
DEFAULT_REFERENCE_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "circle": {"speed": (0.15, 0.35), "period": (30.0, 60.0)},
    "lemniscate": {"size": (1.0, 3.0), "period": (40.0, 80.0)},
    "sinusoid": {"speed": (0.15, 0.35), "amplitude": (0.1, 0.5), "wavelength": (3.0, 6.0)},
    "line": {"speed": (0.15, 0.35), "heading": (-math.pi, math.pi)},
}
RANDOM_KINDS: tuple[str, ...] = tuple(DEFAULT_REFERENCE_RANGES)
#: Duration of a random reference when ``duration`` is not given [s] (the paper's lap).
RANDOM_DURATION = 40.0

#: Order of the reward weights in the compiled step's weight vector.
WEIGHT_ORDER: tuple[str, ...] = tuple(DEFAULT_WEIGHTS)

#: Fields of :class:`~agvtrack.trajectory.ReferenceSample`, the columns of a reference table.
REFERENCE_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(ReferenceSample))

#: Plant parameters that may be perturbed per episode (``backemf_constant`` follows
#: ``torque_constant``, so that k_m = k_b keeps the motor's energy balance).
VARIABLE_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(VehicleParams) if f.name not in ("track_reading", "backemf_constant")
)


# ------------------------------------------------------------------------------ validation
_POSITIVE_SECONDS = Interval(Real, 0, None, closed="neither", unit="s")
_NONNEGATIVE = Interval(Real, 0, None, closed="left")

#: Constraints of :class:`TrackingConfig`'s fields, the settings both environments take (their
#: errors name the field ``env.<name>``). Mappings and arrays are checked entry by entry after.
TRACKING_CONSTRAINTS: dict[str, Rule] = {
    "reference": (
        InstanceOf(Reference, "a Reference"),
        InstanceOf(Mapping, "a mapping with a 'name'"),
        StrOptions(("random",)),
    ),
    "reference_kinds": (
        StrOptions(RANDOM_KINDS),
        InstanceOf(Sequence, f"a non-empty subset of {RANDOM_KINDS}"),
    ),
    "reference_ranges": (InstanceOf(Mapping, "a mapping kind -> option -> (low, high)"), NONE),
    "duration": (_POSITIVE_SECONDS, NONE),
    "vehicle": (InstanceOf(VehicleParams, "a VehicleParams"), NONE),
    "parameter_variations": (InstanceOf(Mapping, "a mapping field -> relative half-width"), NONE),
    "measurement_noise": (ArrayData(), NONE),
    "initial_pose_std": (ArrayData(), NONE),
    "voltage_limit": Interval(Real, 0, None, closed="neither", unit="V"),
    "sample_time": _POSITIVE_SECONDS,
    "dt": _POSITIVE_SECONDS,
    "corridor_width": Interval(Real, 0, None, closed="neither", unit="m"),
    "weights": (InstanceOf(Mapping, "a mapping name -> weight"), NONE),
    "termination_penalty": _NONNEGATIVE,
    "state_bound": Interval(Real, 0, None, closed="neither"),
}
#: Constraint of one entry of ``parameter_variations`` (a relative half-width).
VARIATION_CONSTRAINT = Interval(Real, 0, 1, closed="left")
#: Constraint of one entry of ``weights``.
WEIGHT_CONSTRAINT = _NONNEGATIVE
#: Constraint of one entry of ``reference_ranges`` (low <= high is checked after).
RANGE_CONSTRAINT = Pair(Interval(Real, None, None))


def _whole_multiple(ratio: float) -> int | None:
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-9 * max(1.0, ratio):
        return None
    return steps


def _check_ranges(
    ranges: Mapping[str, Mapping[str, Sequence[float]]] | None,
) -> dict[str, dict[str, tuple[float, float]]]:
    """:data:`DEFAULT_REFERENCE_RANGES` with the ranges of ``ranges`` put in, each checked."""
    merged = {kind: dict(options) for kind, options in DEFAULT_REFERENCE_RANGES.items()}
    if ranges is None:
        return merged
    for kind, options in ranges.items():
        if kind not in merged:
            raise ConfigError("env.reference_ranges", kind, f"one of {', '.join(RANDOM_KINDS)}")
        if not isinstance(options, Mapping):
            raise ConfigError(f"env.reference_ranges.{kind}", options, "a mapping option -> range")
        for option, bounds in options.items():
            where = f"env.reference_ranges.{kind}.{option}"
            if option not in merged[kind]:
                raise ConfigError(where, option, f"one of {', '.join(merged[kind])}")
            low, high = check_value(where, bounds, RANGE_CONSTRAINT)
            if not low <= high:
                raise ConfigError(where, bounds, "a pair (low, high) with low <= high, finite")
            merged[kind][option] = (low, high)
    return merged


# ------------------------------------------------------------------------------ settings
@dataclass
class TrackingConfig:
    """Settings of a tracking environment, validated at construction.

    Parameters
    ----------
    reference : Reference, mapping or "random"
        The reference tracked in every episode; a mapping is passed to
        :func:`~agvtrack.trajectory.make_reference` (``{"name": "lemniscate", "size": 2.0}``);
        ``"random"`` draws a new reference per episode from ``reference_kinds`` with options
        uniform in ``reference_ranges``. The paper's circle by default.
    reference_kinds : sequence of str
        Kinds of the random family, a subset of ``circle``, ``lemniscate``, ``sinusoid``,
        ``line``, drawn with equal probability.
    reference_ranges : mapping, optional
        ``kind -> option -> (low, high)`` overriding :data:`DEFAULT_REFERENCE_RANGES`.
    duration : float, optional
        Episode length [s], a whole number of controller samples; the episode is truncated
        there. The reference's ``duration`` by default (40 s for random references).
    vehicle : VehicleParams, optional
        Nominal plant (the paper's Tables 1 and 2 by default), scalar parameters.
    parameter_variations : mapping of str to float, optional
        ``field -> w`` with ``0 <= w < 1``: each episode's plant has ``field = nominal ×
        U(1 − w, 1 + w)`` (``torque_constant`` also scales ``backemf_constant``).
    measurement_noise : sequence of float, optional
        Standard deviation of white Gaussian noise on each state component the policy sees,
        ``[x, y, θ, v, ω(, i_R, i_L)]`` in SI units, drawn at every controller sample.
    initial_pose_std : sequence of 3 floats, optional
        Standard deviations of a random initial offset ``[dx, dy, dθ]`` [m, m, rad] from the
        reference's initial pose (the vehicle starts at rest on it otherwise).
    voltage_limit : float
        Motor voltage limit [V]: the action space is ``[-voltage_limit, voltage_limit]²`` and
        actions outside it are clipped (saturation). 24 V by default.
    sample_time : float
        Controller sampling period [s]: one ``step`` holds the action for this long.
    dt : float
        RK4 plant step [s]; ``sample_time`` must be a whole multiple of it.
    corridor_width : float
        An episode terminates when the distance from the reference point exceeds this [m].
    weights : mapping of str to float, optional
        Reward weights overriding :data:`DEFAULT_WEIGHTS` (all >= 0).
    termination_penalty : float
        Subtracted from the reward of the step that terminates the episode (>= 0). With
        rewards that are costs, ending an episode early can look attractive to a learner; a
        penalty larger than the remaining episode's cost removes that incentive.
    state_bound : float
        A state component beyond ``±state_bound`` (or a non-finite one) is divergence, as in
        :func:`~agvtrack.sim.simulate`.
    """

    reference: Reference | Mapping[str, Any] | str = field(default_factory=Circle)
    reference_kinds: Sequence[str] = RANDOM_KINDS
    reference_ranges: Mapping[str, Mapping[str, Sequence[float]]] | None = None
    duration: float | None = None
    vehicle: VehicleParams | None = None
    parameter_variations: Mapping[str, float] | None = None
    measurement_noise: Sequence[float] | None = None
    initial_pose_std: Sequence[float] | None = None
    voltage_limit: float = VOLTAGE_LIMIT
    sample_time: float = 0.01
    dt: float = 0.01
    corridor_width: float = 0.5
    weights: Mapping[str, float] | None = None
    termination_penalty: float = 0.0
    state_bound: float = 1e4

    def __post_init__(self) -> None:
        checked = check_constraints(
            TRACKING_CONSTRAINTS, {f.name: getattr(self, f.name) for f in fields(self)}, "env."
        )
        for name, value in checked.items():
            setattr(self, name, value)

        # reference
        self.random_reference = isinstance(self.reference, str)
        if isinstance(self.reference, Mapping):
            spec = dict(self.reference)
            if "name" not in spec:
                raise ConfigError("env.reference", self.reference, "a mapping with a 'name'")
            self.reference = make_reference(spec.pop("name"), **spec)
        kinds = (
            (self.reference_kinds,)
            if isinstance(self.reference_kinds, str)
            else tuple(self.reference_kinds)
        )
        if not kinds or any(k not in RANDOM_KINDS for k in kinds):
            raise ConfigError(
                "env.reference_kinds", self.reference_kinds, f"a non-empty subset of {RANDOM_KINDS}"
            )
        self.reference_kinds = kinds
        self.reference_ranges = _check_ranges(self.reference_ranges)

        # timing
        hold = _whole_multiple(self.sample_time / self.dt)
        if hold is None:
            raise ConfigError(
                "env.sample_time",
                self.sample_time,
                f"a whole multiple of the plant step dt = {self.dt} s",
            )
        self.hold_steps = hold
        if self.duration is None:
            duration = RANDOM_DURATION if self.random_reference else self.reference.duration
        else:
            duration = self.duration
        samples = _whole_multiple(duration / self.sample_time)
        if samples is None:
            raise ConfigError(
                "env.duration",
                duration,
                f"a whole number (>= 1) of controller samples of {self.sample_time} s",
            )
        self.duration = duration
        self.n_samples = samples
        self.n_plant_steps = samples * hold
        # controller sample k is plant step k * hold_steps at time (k * hold_steps) * dt: the
        # simulator's grid, so every time equals simulate's bit for bit
        self.sample_times = (np.arange(self.n_samples + 1) * hold) * self.dt

        # plant
        if self.vehicle is None:
            self.vehicle = VehicleParams()
        if self.vehicle.is_batched:
            raise ConfigError(
                "env.vehicle", "array-valued parameters", "scalar parameters (one nominal plant)"
            )
        self.n_states = Vehicle(self.vehicle).n_states
        variations: dict[str, float] = {}
        for name, width in (self.parameter_variations or {}).items():
            if name not in VARIABLE_FIELDS:
                raise ConfigError(
                    "env.parameter_variations", name, f"one of {', '.join(VARIABLE_FIELDS)}"
                )
            variations[name] = check_value(
                f"env.parameter_variations.{name}", width, VARIATION_CONSTRAINT
            )
        # a fixed drawing order, whatever the mapping's order
        self.parameter_variations = {k: variations[k] for k in VARIABLE_FIELDS if k in variations}
        if self.parameter_variations.get("armature_inductance", 0.0) > 0 and self.n_states == 5:
            raise ConfigError(
                "env.parameter_variations.armature_inductance",
                self.parameter_variations["armature_inductance"],
                "no variation while the nominal inductance is 0 (the state size is fixed)",
            )
        if self.measurement_noise is not None:
            self.measurement_noise = array(
                "env.measurement_noise", self.measurement_noise, (self.n_states,), "nonneg"
            )
        if self.initial_pose_std is not None:
            self.initial_pose_std = array(
                "env.initial_pose_std", self.initial_pose_std, (3,), "nonneg", "m, m, rad"
            )

        # reward
        weights = dict(DEFAULT_WEIGHTS)
        for name, value in (self.weights or {}).items():
            if name not in DEFAULT_WEIGHTS:
                raise ConfigError("env.weights", name, f"one of {', '.join(DEFAULT_WEIGHTS)}")
            weights[name] = check_value(f"env.weights.{name}", value, WEIGHT_CONSTRAINT)
        self.weights = weights

        # the compiled step's arguments, built once (numbers as floats: one compiled signature)
        self.weight_vector = np.array([weights[name] for name in WEIGHT_ORDER])
        self.noise_std = (
            np.zeros(self.n_states) if self.measurement_noise is None else self.measurement_noise
        )
        self.no_noise = np.zeros((0, self.n_states))
        self._fixed_table: Array | None = None
        self._last_table: tuple[Reference | None, Array | None] = (None, None)

    # -------------------------------------------------------------------------- episodes
    def reference_table(self, reference: Reference) -> Array:
        """The reference at the controller samples, shape ``(n_samples + 1, 8)``.

        Row ``k`` is time ``sample_times[k]``; columns are :data:`REFERENCE_FIELDS`. Sampled in
        one vectorised call, as the simulator samples its grid.
        """
        if reference is self.reference and self._fixed_table is not None:
            return self._fixed_table
        last_reference, last_table = self._last_table
        if reference is last_reference:
            return last_table  # the episode's start and its environment ask for the same table
        sample = reference.sample(self.sample_times)
        table = np.stack([getattr(sample, name) for name in REFERENCE_FIELDS], axis=-1)
        table.setflags(write=False)
        if reference is self.reference:
            self._fixed_table = table
        else:
            self._last_table = (reference, table)
        return table

    def draw_episode(
        self, rng: np.random.Generator, initial_state: ArrayLike | None = None
    ) -> tuple[Reference, VehicleParams, Array]:
        """Draw one episode's reference, plant and initial state from ``rng``.

        The draws come in a fixed order: the reference (kind, then its options), the plant
        factors (in :class:`~agvtrack.vehicle.VehicleParams` field order), then the initial
        pose offset; a setting that is off draws nothing (:meth:`draw_start`, then
        :meth:`perturbed_plant` of its factors).

        Parameters
        ----------
        rng : numpy.random.Generator
            The episode stream (not the measurement-noise stream).
        initial_state : array_like of shape (n_states,), optional
            Start here instead of at rest on the reference's initial pose (no pose offset).

        Returns
        -------
        reference : Reference
        params : VehicleParams
        state : ndarray, shape (n_states,)
        """
        reference, factors, state = self.draw_start(rng, initial_state)
        params = self.perturbed_plant(factors) if self.parameter_variations else self.vehicle
        return reference, params, state

    def perturbed_plant(self, factors: Array) -> VehicleParams:
        """The nominal plant with each varied field times its factor.

        Parameters
        ----------
        factors : ndarray, shape (V,) or (B, V)
            Factors of the fields of :attr:`parameter_variations`, in its order (from
            :meth:`draw_start`); ``torque_constant``'s also scales ``backemf_constant``.

        Returns
        -------
        VehicleParams
            Scalar parameters for ``(V,)``; for ``(B, V)`` one plant whose varied fields are
            ``(B,)`` arrays, member ``b`` row ``b`` (validated once for the batch; the same
            numbers, bit for bit, as ``B`` scalar plants).
        """
        factors = np.asarray(factors, dtype=np.float64)
        nominal = self.vehicle
        changes: dict[str, Any] = {}
        for j, name in enumerate(self.parameter_variations):
            factor = float(factors[j]) if factors.ndim == 1 else factors[:, j]
            changes[name] = float(getattr(nominal, name)) * factor
            if name == "torque_constant":
                changes["backemf_constant"] = float(nominal.backemf_constant) * factor
        return nominal.replace(**changes)

    def draw_start(
        self, rng: np.random.Generator, initial_state: ArrayLike | None = None
    ) -> tuple[Reference, Array, Array]:
        """The draws of :meth:`draw_episode`, the plant as its factors.

        Returns
        -------
        reference : Reference
        factors : ndarray, shape (V,)
            ``1 + w · U(−1, 1)`` of every field of :attr:`parameter_variations` (in its order;
            empty without variations): :meth:`perturbed_plant` makes the plant of them.
        state : ndarray, shape (n_states,)
        """
        if self.random_reference:
            reference = random_reference(
                rng, self.reference_kinds, self.duration, self.reference_ranges
            )
        else:
            reference = self.reference
        factors = np.empty(len(self.parameter_variations))
        for j, width in enumerate(self.parameter_variations.values()):
            factors[j] = 1.0 + width * rng.uniform(-1.0, 1.0)
        if initial_state is not None:
            state = np.array(initial_state, dtype=np.float64)
            if state.shape != (self.n_states,) or not np.all(np.isfinite(state)):
                raise ConfigError(
                    "reset options initial_state",
                    initial_state,
                    f"{self.n_states} finite numbers [x, y, θ, v, ω(, i_R, i_L)]",
                )
            return reference, factors, state
        table = self.reference_table(reference)
        state = np.zeros(self.n_states)
        state[:3] = table[0, 1:4]  # x, y, theta at t = 0
        if self.initial_pose_std is not None:
            state[:3] += self.initial_pose_std * rng.standard_normal(3)
        return reference, factors, state

    def measure(self, state: Array, rng: np.random.Generator) -> Array:
        """The state the policy sees: ``state`` plus one noise draw (a copy without noise)."""
        if self.measurement_noise is None:
            return state.copy()
        return state + self.measurement_noise * rng.standard_normal(state.shape[-1])


def _config_field(name: str, doc: str) -> property:
    """A read-only attribute that reads ``config.<name>`` (a shortcut, never a copy)."""
    return property(lambda env: getattr(env.config, name), doc=doc)


class ConfiguredEnv:
    """What both environments share: their :class:`TrackingConfig` and its shortcuts."""

    config: TrackingConfig
    render_mode: str | None

    def _configure(
        self, config: TrackingConfig | None, render_mode: str | None, settings: Mapping[str, Any]
    ) -> None:
        """Set :attr:`config` from ``config=`` or from keyword settings (not both), no rendering.

        Raises
        ------
        ConfigError
            For settings next to ``config=``, a ``config`` that is not a :class:`TrackingConfig`,
            a rejected setting, or a ``render_mode`` other than ``None``.
        """
        if config is None:
            config = TrackingConfig(**settings)
        elif settings:
            raise ConfigError("env", sorted(settings), "either config= or settings, not both")
        if not isinstance(config, TrackingConfig):
            raise ConfigError("env.config", type(config).__name__, "a TrackingConfig")
        if render_mode is not None:
            raise ConfigError("env.render_mode", render_mode, "None (no rendering)")
        self.config = config
        self.render_mode = render_mode

    @staticmethod
    def _check_reset_options(options: Mapping[str, Any] | None) -> None:
        """Refuse every key of a reset's ``options`` but ``initial_state``."""
        unknown = set(options or ()) - {"initial_state"}
        if unknown:
            raise ConfigError("reset options", sorted(unknown), "only 'initial_state'")

    voltage_limit = _config_field("voltage_limit", "Motor voltage limit [V].")
    sample_time = _config_field(
        "sample_time", "Controller sampling period [s] (the duration of one step)."
    )


def episode_rng(np_random: np.random.Generator) -> np.random.Generator:
    """The episode stream belonging to a measurement-noise generator seeded by Gymnasium.

    It is the first child of the noise generator's seed sequence (built without drawing from
    it or changing it), so the noise stream is exactly ``numpy.random.default_rng(seed)``, the
    simulator's, and the two streams are independent.
    """
    sequence = getattr(np_random.bit_generator, "seed_seq", None)
    if not isinstance(sequence, np.random.SeedSequence):
        # a generator set by hand without a seed sequence: derive one deterministically
        return np.random.default_rng(np_random.integers(0, 2**63))
    child = np.random.SeedSequence(
        entropy=sequence.entropy,
        spawn_key=(*sequence.spawn_key, 0),
        pool_size=sequence.pool_size,
    )
    return np.random.Generator(np.random.PCG64(child))


def random_reference(
    rng: np.random.Generator,
    kinds: Sequence[str] = RANDOM_KINDS,
    duration: float = RANDOM_DURATION,
    ranges: Mapping[str, Mapping[str, tuple[float, float]]] | None = None,
) -> Reference:
    """Draw a reference from the seeded family.

    Parameters
    ----------
    rng : numpy.random.Generator
    kinds : sequence of str
        Kinds to choose from with equal probability (``circle``, ``lemniscate``, ``sinusoid``,
        ``line``).
    duration : float
        Duration of the reference [s].
    ranges : mapping, optional
        ``kind -> option -> (low, high)``; :data:`DEFAULT_REFERENCE_RANGES` by default.

    Returns
    -------
    Reference
        One kind index is drawn, then each option uniformly in its range (in the order of
        ``ranges[kind]``), then the circle's direction or the lemniscate's kind.
    """
    ranges = DEFAULT_REFERENCE_RANGES if ranges is None else ranges
    kind = kinds[int(rng.integers(len(kinds)))]
    options: dict[str, Any] = {
        name: float(rng.uniform(low, high)) for name, (low, high) in ranges[kind].items()
    }
    if kind == "circle":
        options["clockwise"] = bool(rng.integers(2))
    elif kind == "lemniscate":
        options["kind"] = ("gerono", "bernoulli")[int(rng.integers(2))]
    if kind in DEFAULT_REFERENCE_RANGES and options.keys() <= _KNOWN_OPTIONS[kind]:
        # options of the family's own (checked once, here): the class without make_reference's
        # per-call look-up of its signature, which cost about as much as building it
        return REFERENCES[kind](duration=float(duration), **options)
    return make_reference(kind, duration=float(duration), **options)


#: Options :func:`random_reference` may give each kind's class (its ranges and drawn flags).
_KNOWN_OPTIONS: dict[str, set[str]] = {
    kind: {*ranges, *{"circle": ("clockwise",), "lemniscate": ("kind",)}.get(kind, ())}
    for kind, ranges in DEFAULT_REFERENCE_RANGES.items()
}


# ------------------------------------------------------------------------------ the step
def plant_step(
    derivative: Callable[..., Array],
    state: Array,
    voltages: Array,
    dt: float,
    steps: int,
    state_bound: float,
) -> tuple[Array, NDArray[np.bool_]]:
    """Advance the plant over one controller sample: ``steps`` RK4 steps, voltages held.

    The NumPy reference of the compiled :func:`agvtrack.sim.plant.plant_sample` that the
    environments step on (the same bits for ``Vehicle.derivative``): the arithmetic is
    :func:`agvtrack.sim.simulate`'s, operation for operation. A member whose state leaves
    ``±state_bound`` or becomes non-finite within the sample is frozen at its last good state.

    Parameters
    ----------
    derivative : callable
        ``Vehicle.derivative``.
    state : ndarray, shape (n,) or (N, n)
    voltages : ndarray, shape (2,) or (N, 2)
        ``[E_R, E_L]`` [V], already saturated.
    dt : float
        Plant step [s].
    steps : int
        Plant steps per controller sample.
    state_bound : float

    Returns
    -------
    state : ndarray, shape of ``state``
    diverged : ndarray of bool, shape ``state.shape[:-1]``
    """
    diverged = np.zeros(state.shape[:-1], dtype=bool)
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(steps):
            k1 = derivative(state, voltages, None)
            k2 = derivative(state + (0.5 * dt) * k1, voltages, None)
            k3 = derivative(state + (0.5 * dt) * k2, voltages, None)
            k4 = derivative(state + dt * k3, voltages, None)
            new_state = state + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
            if not np.abs(new_state).max() <= state_bound or diverged.any():
                bad = ~np.all(np.abs(new_state) <= state_bound, axis=-1) | diverged
                new_state = np.where(bad[..., None], state, new_state)
                diverged = bad
            state = new_state
    return state, diverged


def row_errors(reference_row: Array, state: Array) -> tuple[Array, Array, Array]:
    """Robot-frame errors of a state against a reference row, batch-first.

    Parameters
    ----------
    reference_row : ndarray, shape (..., 8)
        Reference sample (columns :data:`REFERENCE_FIELDS`: ``x, y, θ`` in columns 1 to 3).
    state : ndarray, shape (..., n)
        Plant state ``[x, y, θ, ...]``.

    Returns
    -------
    e1, e2, e3 : ndarray, shape (...)
        Along-track [m], cross-track [m] and wrapped heading [rad] errors of
        :func:`agvtrack.metrics.robot_frame_errors`.
    """
    return robot_frame_errors(
        reference_row[..., 1],
        reference_row[..., 2],
        reference_row[..., 3],
        state[..., 0],
        state[..., 1],
        state[..., 2],
    )


def observation(reference_row: Array, measured: Array) -> Array:
    """Observation from the reference sample and the measured state, batch-first.

    Parameters
    ----------
    reference_row : ndarray, shape (..., 8)
        Reference sample, columns :data:`REFERENCE_FIELDS` (``t, x, y, θ, v, ω, v̇, ω̇``).
    measured : ndarray, shape (..., n)
        Measured state ``[x, y, θ, v, ω, ...]``.

    Returns
    -------
    ndarray, shape (..., 8)
        ``[e1, e2, sin e3, cos e3, v_d, ω_d, v, ω]`` (:data:`OBSERVATION_LABELS`, units
        :data:`OBSERVATION_UNITS`) with the robot-frame errors of
        :func:`agvtrack.metrics.robot_frame_errors`: ``e1`` along-track (positive: reference
        ahead), ``e2`` cross-track (positive: reference to the left), ``e3 = wrap(θ_d − θ)``.
    """
    e1, e2, e3 = row_errors(reference_row, measured)
    return np.stack(
        (
            e1,
            e2,
            np.sin(e3),
            np.cos(e3),
            reference_row[..., 4],
            reference_row[..., 5],
            measured[..., 3],
            measured[..., 4],
        ),
        axis=-1,
    )


def tracking_reward(
    reference_row: Array, state: Array, voltages: Array, weights: Mapping[str, float]
) -> Array:
    """Reward of one controller sample, batch-first.

    ``r = −(w_a e1² + w_c e2² + w_h e3² + w_v (v_d − v)² + w_u (E_R² + E_L²))`` with the
    robot-frame errors of the *true* state at the end of the sample and the voltages applied
    over it.

    Parameters
    ----------
    reference_row : ndarray, shape (..., 8)
        Reference sample at the end of the sample (columns :data:`REFERENCE_FIELDS`).
    state : ndarray, shape (..., n)
        True plant state at the end of the sample.
    voltages : ndarray, shape (..., 2)
        Applied ``[E_R, E_L]`` [V].
    weights : mapping
        ``along_track``, ``cross_track`` [1/m²], ``heading`` [1/rad²], ``speed`` [s²/m²],
        ``effort`` [1/V²].

    Returns
    -------
    ndarray, shape (...)
        Reward [-], <= 0; exactly 0 for a state on the reference with zero voltages.
    """
    e1, e2, e3 = row_errors(reference_row, state)
    speed = reference_row[..., 4] - state[..., 3]
    cost = (
        weights["along_track"] * e1 * e1
        + weights["cross_track"] * e2 * e2
        + weights["heading"] * e3 * e3
        + weights["speed"] * speed * speed
        + weights["effort"] * np.sum(voltages * voltages, axis=-1)
    )
    return -cost


def position_error(reference_row: Array, state: Array) -> Array:
    """Distance of P0 from the reference point [m], shape (...)."""
    return np.hypot(reference_row[..., 1] - state[..., 0], reference_row[..., 2] - state[..., 1])


def varied_fields(config: TrackingConfig) -> list[str]:
    """Plant fields that change per episode (``backemf_constant`` with ``torque_constant``)."""
    names = list(config.parameter_variations)
    if "torque_constant" in names:
        names.append("backemf_constant")
    return names


def reference_sample(reference: Mapping[str, float]) -> ReferenceSample:
    """A :class:`~agvtrack.trajectory.ReferenceSample` from ``info["reference"]``.

    Scalars (a single environment) become NumPy scalars, arrays (a vector's ``(N,)`` fields)
    stay arrays, so a batch-first controller reads either.
    """
    values = {name: np.asarray(reference[name], dtype=np.float64) for name in REFERENCE_FIELDS}
    return ReferenceSample(**{k: v[()] if v.ndim == 0 else v for k, v in values.items()})


# ------------------------------------------------------------------------------ compiled step
def compiled_step() -> tuple[Callable[..., None], Callable[..., None]]:
    """``(tracking_sample, tracking_outputs)`` of :mod:`agvtrack.sim._loops`, ready to call.

    Their first call in a process compiles them or loads them from numba's on-disk cache, and
    compiling rewrites the cache's index: that first call is made here, on small arrays of the
    environments' argument types, under the compile lock of these functions in the kernel cache
    (:func:`agvtrack.sim.kernels.first_run_lock`, keyed ``"env.tracking_sample"``: it covers
    the cached ``plant_sample`` and ``tracking_outputs`` that ``tracking_sample`` calls), as the
    simulator makes its loops' first call, so that environments started at once in several
    processes (subprocess vector environments on a fresh cache) compile one after the other.
    """
    from agvtrack.sim import _loops
    from agvtrack.sim.kernels import first_run_lock

    with first_run_lock("env.tracking_sample"):
        n = 5
        plant, state, voltages = np.zeros((1, 17)), np.zeros((1, n)), np.zeros((1, 2))
        active, diverged = np.zeros(1, dtype=bool), np.zeros(1, dtype=bool)
        sample, tables = np.zeros(1, dtype=np.int64), np.zeros((1, 1, len(REFERENCE_FIELDS)))
        noise_std, noise, weights = np.zeros(n), np.zeros((0, n)), np.zeros(len(WEIGHT_ORDER))
        measured, obs, rows = np.zeros((1, n)), np.zeros((1, 8)), np.zeros((1, 8))
        outcome = np.zeros((1, 2))
        outputs = (measured, obs, rows, outcome)
        _loops.tracking_outputs(
            tables, sample, state, voltages, noise_std, noise, weights, *outputs
        )
        _loops.tracking_sample(
            plant, state, voltages, 0.0, active, 0.01, 1, 1.0, diverged, sample, tables,
            noise_std, noise, weights, *outputs,
        )  # fmt: skip
    return _loops.tracking_sample, _loops.tracking_outputs


class SampleBuffers:
    """The arrays of ``count`` members that the compiled step reads and writes, and its calls.

    One controller sample is one compiled call over every member
    (:func:`agvtrack.sim._loops.tracking_sample`): the simulator's plant step
    :func:`agvtrack.sim.plant.plant_sample` (RK4 on the simulator's compiled derivative, voltages
    held and clipped, divergence frozen), then :func:`agvtrack.sim._loops.tracking_outputs` (the
    measured state, :func:`observation`, :func:`tracking_reward` and :func:`position_error`, the
    same arithmetic compiled). Both environments hold one of these; the single environment is a
    batch of one.

    Parameters
    ----------
    config : TrackingConfig
    count : int
        Number of members ``B``.
    single : bool
        Take the single-vehicle association of the plant's derivative (one vehicle with scalar
        parameters, as :meth:`~agvtrack.vehicle.Vehicle.derivative` does for one state); the
        batch association otherwise.

    Attributes
    ----------
    state, measured : ndarray, shape (B, n)
        True and measured states.
    voltages : ndarray, shape (B, 2)
        Before :meth:`step` the actions, after it the applied voltages [V].
    obs, rows : ndarray, shape (B, 8)
        Observations and each member's reference row at its sample.
    outcome : ndarray, shape (B, 2)
        Reward (before any termination penalty) and distance from the reference point [m].
    sample : ndarray of int64, shape (B,)
        Controller sample index of each member in its episode.
    diverged : ndarray of bool, shape (B,)
    """

    def __init__(self, config: TrackingConfig, count: int, single: bool) -> None:
        # numba loads here, on the first environment, not on import
        from agvtrack.sim import plant

        self._sample_step, self._outputs = compiled_step()
        self._member_row = plant.member_row
        self._plant_rows = plant.plant_rows
        self._single_column = plant.SINGLE_VEHICLE_COLUMN
        self.config = config
        self.count = count
        self.single = single
        n = config.n_states
        self.state = np.zeros((count, n))
        self.measured = np.zeros((count, n))
        self.voltages = np.zeros((count, 2))
        self.obs = np.zeros((count, len(OBSERVATION_LABELS)))
        self.rows = np.zeros((count, len(REFERENCE_FIELDS)))
        self.outcome = np.zeros((count, 2))
        self.sample = np.zeros(count, dtype=np.int64)
        self.diverged = np.zeros(count, dtype=bool)
        self.everyone = np.ones(count, dtype=bool)
        # member 0's rows, kept: a single environment reads them at every step
        self._first = (self.state[0], self.measured[0], self.voltages[0], self.rows[0])
        self.varied = varied_fields(config)
        #: The varied plant values of each member's episode, columns :attr:`varied`.
        self.parameter_values = np.zeros((count, len(self.varied)))
        nominal = self._member_row(Vehicle(config.vehicle), single)
        # C order, as every array handed to the compiled step (one compiled signature)
        self.plant = np.tile(nominal, (count if config.parameter_variations else 1, 1))
        # the fixed reference's table is shared (a writable copy: one compiled signature)
        self.tables = (
            np.empty((count, config.n_samples + 1, len(REFERENCE_FIELDS)))
            if config.random_reference
            else np.array(config.reference_table(config.reference))[None]
        )
        # plain floats: the compiled functions see one signature whatever the settings' types
        self._limit = float(config.voltage_limit)
        self._dt = float(config.dt)
        self._steps = int(config.hold_steps)
        self._bound = float(config.state_bound)

    def start_member(
        self, i: int, reference: Reference, params: VehicleParams, state: Array
    ) -> None:
        """Put member ``i`` at the start of an episode (its outputs: :meth:`compute_outputs`)."""
        config = self.config
        if config.random_reference:
            self.tables[i] = config.reference_table(reference)
        if config.parameter_variations:
            self.plant[i] = self._member_row(Vehicle(params), self.single)
            self.parameter_values[i] = [float(getattr(params, name)) for name in self.varied]
        self.state[i] = state
        self.voltages[i] = 0.0
        self.sample[i] = 0
        self.diverged[i] = False

    def start_members(
        self,
        members: Sequence[int],
        references: Sequence[Reference],
        factors: Array,
        states: Array,
        tables: Sequence[Array] | None = None,
    ) -> None:
        """Put several members at the start of an episode at once (:meth:`start_member` of
        each, the same bits): their perturbed plants are one batch of parameters, validated
        and turned into plant rows in one go instead of one plant per member.

        Parameters
        ----------
        members : sequence of int
            Member indices.
        references : sequence of Reference
            Each member's reference.
        factors : ndarray, shape (len(members), V)
            Each member's plant factors (:meth:`TrackingConfig.draw_start`).
        states : ndarray, shape (len(members), n_states)
        tables : sequence of ndarray, optional
            Each member's :meth:`TrackingConfig.reference_table` of its reference, when the
            caller has them already (a random reference's table is sampled here otherwise).
        """
        config = self.config
        index = np.asarray(members, dtype=np.intp)
        if config.random_reference:
            if tables is None:
                tables = [config.reference_table(reference) for reference in references]
            for i, table in zip(index.tolist(), tables, strict=True):
                self.tables[i] = table
        if config.parameter_variations:
            if self.single:  # one member with the single-vehicle association: its own row
                self.start_member(
                    int(index[0]), references[0], config.perturbed_plant(factors[0]), states[0]
                )
                return
            params = config.perturbed_plant(np.asarray(factors).reshape(index.size, -1))
            rows = self._plant_rows(Vehicle(params), index.size)
            rows[:, self._single_column] = 0.0  # members of a batch: the batch association
            self.plant[index] = rows
            self.parameter_values[index] = np.stack(
                [np.broadcast_to(getattr(params, name), index.shape) for name in self.varied],
                axis=1,
            )
        self.state[index] = states
        self.voltages[index] = 0.0
        self.sample[index] = 0
        self.diverged[index] = False

    def step(self, active: NDArray[np.bool_], noise: Array) -> None:
        """One controller sample: the plant of the ``active`` members advanced with the actions
        in :attr:`voltages` (replaced by the applied voltages) and their :attr:`sample` by one,
        then every member's outputs (:meth:`compute_outputs`), in one compiled call."""
        self._sample_step(
            self.plant,
            self.state,
            self.voltages,
            self._limit,
            active,
            self._dt,
            self._steps,
            self._bound,
            self.diverged,
            self.sample,
            self.tables,
            *self._output_arguments(noise),
        )

    def compute_outputs(self, noise: Array) -> None:
        """Measured states, observations, rows, rewards and distances of every member.

        ``noise``: standard normal draws of shape (B, n), or :attr:`TrackingConfig.no_noise`.
        """
        self._outputs(
            self.tables, self.sample, self.state, self.voltages, *self._output_arguments(noise)
        )

    def _output_arguments(self, noise: Array) -> tuple[Array, ...]:
        """The last arguments of both compiled calls: the noise, the reward's weights and the
        arrays the outputs are written to."""
        config = self.config
        return (
            config.noise_std,
            noise,
            config.weight_vector,
            self.measured,
            self.obs,
            self.rows,
            self.outcome,
        )

    def member_info(self, i: int) -> dict[str, Any]:
        """The ``info`` dictionary of member ``i`` (fresh objects, nothing shared)."""
        state, measured, voltages, rows = (
            self._first
            if i == 0
            else (self.state[i], self.measured[i], self.voltages[i], self.rows[i])
        )
        values = rows.tolist()
        info: dict[str, Any] = {
            "t": values[0],
            "state": state.copy(),
            "measured_state": measured.copy(),
            "reference": dict(zip(REFERENCE_FIELDS, values, strict=True)),
            "voltages": voltages.copy(),
            "position_error": float(self.outcome[i, 1]),
            "diverged": bool(self.diverged[i]),
        }
        if self.varied:
            info["parameters"] = dict(
                zip(self.varied, self.parameter_values[i].tolist(), strict=True)
            )
        return info
