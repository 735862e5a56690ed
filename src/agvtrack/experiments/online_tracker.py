"""Online LM where it should help: a learned tracker on a plant that changes during the run.

The experiment (this project's, not the paper's numbers): at ``change_time`` (default 20 s of
a 60 s run) the plant changes, and the controllers are not told. Two changes
(``plant_changes``), each against the nominal plant run on the same noise (the control):

* ``payload``: the vehicle picks up a 20 kg box of 0.8 m × 0.6 m centred on its centre of mass,
  so the mass goes from 20 to 40 kg, the inertia about the centre of mass from 4 to
  4 + 20·(0.8² + 0.6²)/12 = 5.67 kg·m², and the centre of mass stays where it was
  (:func:`payload_params`);
* ``resistance``: the motors' armature resistance × ``resistance_factor`` (default 1.3, a
  warm winding: :func:`resistance_params`).

The plant change is :func:`agvtrack.sim.simulate`'s ``plant_changes``. Two controllers run on
the same noise realisations (paired):

* ``fixed``: the learned tracker ``settings.tracker`` (``nn_preview``,
  :class:`~agvtrack.control.preview_tracker.PreviewTrackerController`, by default; or
  ``nn_tracker``, :class:`~agvtrack.control.nn_tracker.NNTrackerController`), shipped weights,
  feed-forward on the nominal model, 24 V limit, unchanged;
* ``adaptive``: the same tracker plus the online-LM correction of
  :class:`~agvtrack.control.adaptive_tracker.AdaptiveTrackerController`, with the error gain
  of :data:`DEFAULT_ERROR_GAINS` for that tracker unless ``settings.online`` says otherwise.

Per reference (default: the training circle and the evaluation suite's Bernoulli lemniscate,
out of sample) and plant, one batched simulation per controller runs ``seeds`` members, each
with its own sensor-noise realisation (the default sensor of
:data:`agvtrack.defaults.SENSOR_NOISE`, generator seed ``seed``). Per member the position RMSE
is taken over three windows: before the change ``[0, t_c)``, after it ``[t_c, T]``, and the
last 10 s; the summary gives the mean and 95 % Student-t interval per controller
(:func:`agvtrack.stats.mean_ci`), the paired differences adaptive − fixed, the share of
members where the adaptive tracker is better and a Wilcoxon signed-rank test
(:func:`agvtrack.stats.wilcoxon_signed_rank`). For each plant change it also gives the
**difference in differences** per member,
``(adaptive − fixed | change) − (adaptive − fixed | nominal)``: adaptation to the change, as
opposed to a correction of the tracker's own lag, shows as a negative value.
"""

from __future__ import annotations

import time as _time
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from agvtrack._validate import integer, number, one_of
from agvtrack.control.adaptive_tracker import (
    DEFAULT_ONLINE,
    AdaptiveTrackerController,
    Tracker,
)
from agvtrack.control.neural import OnlineLMSettings
from agvtrack.control.nn_tracker import NNTrackerController
from agvtrack.control.preview_tracker import PreviewTrackerController
from agvtrack.defaults import SENSOR_NOISE
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.stats import mean_ci, paired_win_rate, wilcoxon_signed_rank
from agvtrack.trajectory import Circle, Lemniscate, Reference
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "DEFAULT_ERROR_GAINS",
    "PLANT_CHANGES",
    "REFERENCES",
    "TRACKERS",
    "OnlineTrackerResult",
    "OnlineTrackerSettings",
    "online_settings",
    "payload_params",
    "resistance_params",
    "run_online_tracker",
]

CONTROLLERS = ("fixed", "adaptive")
#: The plant changes the experiment can apply at ``change_time``; the nominal plant always runs.
PLANT_CHANGES = ("payload", "resistance")
NOMINAL = "nominal"
WINDOWS = ("before", "after", "last_10s")
#: The learned trackers the correction runs on.
TRACKERS = ("nn_preview", "nn_tracker")
#: Error gain ``g`` [V] of the correction's targets per tracker: ``nn_tracker``'s chosen for it
#: in docs/online_tracker.md; ``nn_preview``'s chosen on a separate noise stream (seed 100,
#: 4 realisations), never on the reported runs (docs/online_tracker.md, "How g was chosen").
DEFAULT_ERROR_GAINS = {"nn_tracker": 0.05, "nn_preview": 0.02}


def online_settings(tracker: str) -> OnlineLMSettings:
    """The online LM of the adaptive tracker on ``tracker``: :data:`DEFAULT_ONLINE` with the
    error gain of :data:`DEFAULT_ERROR_GAINS`."""
    one_of("online_tracker.tracker", tracker, TRACKERS)
    return replace(DEFAULT_ONLINE, error_gain=DEFAULT_ERROR_GAINS[tracker])


def _circle(duration: float) -> Reference:
    return Circle(duration=duration)


def _lemniscate(duration: float) -> Reference:
    return Lemniscate("bernoulli", 2.5, 40.0, duration=duration)


#: References by name: the training suite's circle, the evaluation suite's Bernoulli lemniscate.
REFERENCES = {"circle": _circle, "lemniscate_bernoulli": _lemniscate}


def payload_params(
    base: VehicleParams | None = None,
    mass: float = 20.0,
    length: float = 0.8,
    width: float = 0.6,
) -> VehicleParams:
    """The plant with a box payload centred on the centre of mass.

    Parameters
    ----------
    base : VehicleParams, optional
        Plant without the payload (default: Tables 1 and 2).
    mass : float
        Payload mass [kg].
    length, width : float
        Footprint of the uniform box [m]; its own inertia ``m (l² + w²)/12`` [kg·m²] adds to
        the inertia about the (unchanged) centre of mass.
    """
    base = VehicleParams() if base is None else base
    for name, value, unit in (("mass", mass, "kg"), ("length", length, "m"), ("width", width, "m")):
        number(f"payload.{name}", value, "nonneg", unit)
    return base.replace(
        mass=base.mass + mass,
        inertia=base.inertia + mass * (length**2 + width**2) / 12.0,
    )


def resistance_params(base: VehicleParams | None = None, factor: float = 1.3) -> VehicleParams:
    """The plant with the motors' armature resistance scaled by ``factor`` (a warm winding).

    Parameters
    ----------
    base : VehicleParams, optional
        Plant before the change (default: Tables 1 and 2).
    factor : float
        Multiplier of the armature resistance ``R_a`` [-], > 0.
    """
    base = VehicleParams() if base is None else base
    number("resistance.factor", factor, "pos")
    return base.replace(armature_resistance=base.armature_resistance * factor)


@dataclass(frozen=True)
class OnlineTrackerSettings:
    """Settings of :func:`run_online_tracker`.

    Attributes
    ----------
    tracker : str
        The learned tracker, one of :data:`TRACKERS`.
    references : tuple of str
        Names in :data:`REFERENCES`.
    plant_changes : tuple of str
        Changes from :data:`PLANT_CHANGES`; each runs beside the nominal plant.
    seeds : int
        Noise realisations (batch members) per run, >= 2 for an interval.
    seed : int
        Seed of the noise generator.
    duration : float
        Run length [s].
    change_time : float
        Time of the plant change [s], in ``(10, duration − 10)``.
    payload_mass : float
        Payload [kg] (box 0.8 m × 0.6 m, see :func:`payload_params`).
    resistance_factor : float
        Multiplier of the armature resistance of the ``resistance`` change [-].
    voltage_limit : float
        Motor voltage limit [V].
    online : OnlineLMSettings, optional
        Online LM of the adaptive tracker (default :func:`online_settings` of ``tracker``).
    """

    tracker: str = "nn_preview"
    references: tuple[str, ...] = ("circle", "lemniscate_bernoulli")
    plant_changes: tuple[str, ...] = PLANT_CHANGES
    seeds: int = 10
    seed: int = 0
    duration: float = 60.0
    change_time: float = 20.0
    payload_mass: float = 20.0
    resistance_factor: float = 1.3
    voltage_limit: float = 24.0
    online: OnlineLMSettings | None = None

    def __post_init__(self) -> None:
        one_of("online_tracker.tracker", self.tracker, TRACKERS)
        for field_name, allowed in (("references", REFERENCES), ("plant_changes", PLANT_CHANGES)):
            names = getattr(self, field_name)
            if not isinstance(names, tuple | list) or not names:
                raise ConfigError(
                    f"online_tracker.{field_name}", names, f"names from {list(allowed)}"
                )
            for name in names:
                one_of(f"online_tracker.{field_name}", name, allowed)
            if len(set(names)) != len(names):
                raise ConfigError(f"online_tracker.{field_name}", names, "names without repeats")
        integer("online_tracker.seeds", self.seeds, minimum=2)
        integer("online_tracker.seed", self.seed, minimum=0)
        if number("online_tracker.duration", self.duration, "pos", "s") < 30.0:
            raise ConfigError("online_tracker.duration", self.duration, "a number >= 30 [s]")
        if not (10.0 < number("online_tracker.change_time", self.change_time) < self.duration - 10):
            raise ConfigError(
                "online_tracker.change_time",
                self.change_time,
                f"a time in (10, {self.duration - 10:g}) [s]",
            )
        number("online_tracker.payload_mass", self.payload_mass, "nonneg", "kg")
        number("online_tracker.resistance_factor", self.resistance_factor, "pos")
        number("online_tracker.voltage_limit", self.voltage_limit, "pos", "V")
        if self.online is not None and not isinstance(self.online, OnlineLMSettings):
            raise ConfigError(
                "online_tracker.online", type(self.online).__name__, "OnlineLMSettings or None"
            )

    @property
    def plants(self) -> tuple[str, ...]:
        """The plants run: each change, then the nominal plant."""
        return (*self.plant_changes, NOMINAL)

    @property
    def online_lm(self) -> OnlineLMSettings:
        """The online LM the adaptive tracker runs (``online``, else the tracker's default)."""
        return online_settings(self.tracker) if self.online is None else self.online

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain data (``online`` as run)."""
        out = asdict(self)
        out["references"] = list(self.references)
        out["plant_changes"] = list(self.plant_changes)
        out["online"] = self.online_lm.to_dict()
        return out


@dataclass
class OnlineTrackerResult:
    """What :func:`run_online_tracker` measured.

    Attributes
    ----------
    settings : OnlineTrackerSettings
    t : ndarray, shape (T,)
        Sample times [s].
    position_error : dict
        ``[reference][plant][controller]`` → ``(seeds, T)`` position error [m].
    rmse : dict
        ``[reference][plant][controller][window]`` → ``(seeds,)`` position RMSE [m].
    summary : dict
        ``[reference][plant][window]``: per controller :func:`mean_ci`, the paired difference
        adaptive − fixed (``mean_ci``), ``adaptive_better`` (share of members), ``wilcoxon``;
        for a plant change also ``difference_in_differences`` (``mean_ci`` of
        ``(adaptive − fixed | change) − (adaptive − fixed | nominal)`` per member [m]),
        ``did_negative`` (share of members where it is negative, ties 1/2) and
        ``did_wilcoxon`` (of the two paired differences).
    update_ms : dict
        ``[reference]`` → mean wall time of one online update (all members) [ms].
    wall_time : float
        Seconds for the whole experiment.
    """

    settings: OnlineTrackerSettings
    t: np.ndarray
    position_error: dict[str, dict[str, dict[str, np.ndarray]]]
    rmse: dict[str, dict[str, dict[str, dict[str, np.ndarray]]]]
    summary: dict[str, Any]
    update_ms: dict[str, float]
    wall_time: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no time series)."""
        return {
            "settings": self.settings.to_dict(),
            "rmse": {
                r: {
                    p: {c: {w: v.tolist() for w, v in cs.items()} for c, cs in ps.items()}
                    for p, ps in rs.items()
                }
                for r, rs in self.rmse.items()
            },
            "summary": self.summary,
            "update_ms": self.update_ms,
            "wall_time": self.wall_time,
        }


def _windows(t: np.ndarray, change_time: float, duration: float) -> dict[str, np.ndarray]:
    eps = 1e-9
    return {
        "before": t < change_time - eps,
        "after": t >= change_time - eps,
        "last_10s": t >= duration - 10.0 - eps,
    }


def _compare(fixed: np.ndarray, adaptive: np.ndarray) -> dict[str, Any]:
    return {
        "fixed": mean_ci(fixed),
        "adaptive": mean_ci(adaptive),
        "difference": mean_ci(adaptive - fixed),
        "adaptive_better": paired_win_rate(adaptive, fixed),
        "wilcoxon": wilcoxon_signed_rank(adaptive, fixed),
    }


def _difference_in_differences(
    changed: dict[str, np.ndarray], nominal: dict[str, np.ndarray]
) -> dict[str, Any]:
    """``(adaptive − fixed | change) − (adaptive − fixed | nominal)`` per member (paired: the
    same noise realisation on both plants)."""
    under_change = changed["adaptive"] - changed["fixed"]
    without = nominal["adaptive"] - nominal["fixed"]
    return {
        "difference_in_differences": mean_ci(under_change - without),
        "did_negative": paired_win_rate(under_change, without),
        "did_wilcoxon": wilcoxon_signed_rank(under_change, without),
    }


def _default_tracker(kind: str, reference: Reference, voltage_limit: float) -> Tracker:
    """The shipped tracker ``kind`` with the nominal feed-forward (``nn_preview`` sees
    ``reference`` ahead, as in the benchmark)."""
    if kind == "nn_preview":
        return PreviewTrackerController.from_file(reference=reference, voltage_limit=voltage_limit)
    return NNTrackerController.from_file(voltage_limit=voltage_limit)


def run_online_tracker(
    settings: OnlineTrackerSettings | None = None,
    tracker: Tracker | None = None,
    progress: bool = False,
) -> OnlineTrackerResult:
    """Run the plant-change experiment (see the module notes).

    Parameters
    ----------
    settings : OnlineTrackerSettings, optional
    tracker : NNTrackerController or PreviewTrackerController, optional
        The tracker to compare, of the kind ``settings.tracker`` names, used on every
        reference (default: the shipped weights, nominal feed-forward model,
        ``settings.voltage_limit``, and for ``nn_preview`` each reference to preview).
    progress : bool
        Print one line per simulation to stderr.

    Returns
    -------
    OnlineTrackerResult
    """
    import sys

    settings = OnlineTrackerSettings() if settings is None else settings
    kind_of_tracker = {"nn_tracker": NNTrackerController, "nn_preview": PreviewTrackerController}
    expected = kind_of_tracker[settings.tracker]
    if tracker is not None and type(tracker) is not expected:
        raise ConfigError("tracker", type(tracker).__name__, f"a {expected.__name__}")
    start = _time.perf_counter()
    changed_plants = {
        "payload": Vehicle(payload_params(mass=settings.payload_mass)),
        "resistance": Vehicle(resistance_params(factor=settings.resistance_factor)),
    }
    masks: dict[str, np.ndarray] = {}
    errors: dict[str, Any] = {}
    rmse: dict[str, Any] = {}
    summary: dict[str, Any] = {}
    update_ms: dict[str, float] = {}
    t = np.empty(0)
    for name in settings.references:
        reference = REFERENCES[name](settings.duration)
        base = (
            _default_tracker(settings.tracker, reference, settings.voltage_limit)
            if tracker is None
            else tracker
        )
        errors[name], rmse[name], summary[name] = {}, {}, {}
        for plant in settings.plants:
            changes = None if plant == NOMINAL else [(settings.change_time, changed_plants[plant])]
            errors[name][plant], rmse[name][plant] = {}, {}
            for kind in CONTROLLERS:
                controller = (
                    base if kind == "fixed" else AdaptiveTrackerController(base, settings.online_lm)
                )
                result = simulate(
                    Vehicle(),
                    controller,
                    reference,
                    duration=settings.duration,
                    batch_size=settings.seeds,
                    measurement_noise=np.asarray(SENSOR_NOISE),
                    seed=settings.seed,
                    plant_changes=changes,
                    kernel="numpy",
                )
                t = result.t
                e = result.position_error
                errors[name][plant][kind] = e
                masks = _windows(t, settings.change_time, settings.duration)
                rmse[name][plant][kind] = {
                    w: np.sqrt(np.mean(e[:, m] ** 2, axis=1)) for w, m in masks.items()
                }
                if kind == "adaptive" and plant == settings.plants[0]:
                    update_ms[name] = float(np.mean(controller.log["wall_ms"]))
                if progress:
                    print(
                        f"{_time.perf_counter() - start:6.1f} s {settings.tracker} {name} "
                        f"{plant} {kind}",
                        file=sys.stderr,
                    )
            summary[name][plant] = {
                w: _compare(rmse[name][plant]["fixed"][w], rmse[name][plant]["adaptive"][w])
                for w in WINDOWS
            }
        nominal = rmse[name][NOMINAL]
        for plant in settings.plant_changes:
            for w in WINDOWS:
                summary[name][plant][w].update(
                    _difference_in_differences(
                        {c: rmse[name][plant][c][w] for c in CONTROLLERS},
                        {c: nominal[c][w] for c in CONTROLLERS},
                    )
                )
    return OnlineTrackerResult(
        settings, t, errors, rmse, summary, update_ms, _time.perf_counter() - start
    )
