"""Online LM where it should help: the neural tracker on a plant that changes during the run.

The experiment (this project's, not the paper's numbers): the vehicle picks up a payload at
``change_time`` (default 20 s): a 20 kg box of 0.8 m × 0.6 m centred on the vehicle's centre of
mass, so the mass goes from 20 to 40 kg, the inertia about the centre of mass from 4 to
4 + 20·(0.8² + 0.6²)/12 = 5.67 kg·m², and the centre of mass stays where it was. The plant
change is :func:`agvtrack.sim.simulate`'s ``plant_changes``. Two controllers run on the same
noise realisations (paired):

* ``fixed``: the shipped neural tracker (:class:`~agvtrack.control.nn_tracker.NNTrackerController`,
  feed-forward on the nominal model, 24 V limit), unchanged;
* ``adaptive``: the same tracker plus the online-LM correction of
  :class:`~agvtrack.control.adaptive_tracker.AdaptiveTrackerController`.

Per reference (default: the training circle and the evaluation suite's Bernoulli lemniscate)
and plant (payload step, and the nominal plant as a control: adaptation must not cost much
where there is nothing to adapt to), one batched simulation per controller runs ``seeds``
members, each with its own sensor-noise realisation (the default sensor of
:data:`agvtrack.defaults.SENSOR_NOISE`, generator seed ``seed``). Per member the position RMSE
is taken over three windows: before the change ``[0, t_c)``, after it ``[t_c, T]``, and the
last 10 s; the summary gives the mean and 95 % Student-t interval per controller
(:func:`agvtrack.stats.mean_ci`), the paired differences, the share of members where the
adaptive tracker is better and a Wilcoxon signed-rank test
(:func:`agvtrack.stats.wilcoxon_signed_rank`).
"""

from __future__ import annotations

import time as _time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from agvtrack._validate import integer, number, one_of
from agvtrack.control.adaptive_tracker import DEFAULT_ONLINE, AdaptiveTrackerController
from agvtrack.control.neural import OnlineLMSettings
from agvtrack.control.nn_tracker import NNTrackerController
from agvtrack.defaults import SENSOR_NOISE
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.stats import mean_ci, paired_win_rate, wilcoxon_signed_rank
from agvtrack.trajectory import Circle, Lemniscate, Reference
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = [
    "REFERENCES",
    "OnlineTrackerResult",
    "OnlineTrackerSettings",
    "payload_params",
    "run_online_tracker",
]

CONTROLLERS = ("fixed", "adaptive")
PLANTS = ("payload", "nominal")
WINDOWS = ("before", "after", "last_10s")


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


@dataclass(frozen=True)
class OnlineTrackerSettings:
    """Settings of :func:`run_online_tracker`.

    Attributes
    ----------
    references : tuple of str
        Names in :data:`REFERENCES`.
    seeds : int
        Noise realisations (batch members) per run, >= 2 for an interval.
    seed : int
        Seed of the noise generator.
    duration : float
        Run length [s].
    change_time : float
        Time of the payload step [s], in ``(10, duration − 10)``.
    payload_mass : float
        Payload [kg] (box 0.8 m × 0.6 m, see :func:`payload_params`).
    voltage_limit : float
        Motor voltage limit [V].
    online : OnlineLMSettings
        Online LM of the adaptive tracker (default
        :data:`~agvtrack.control.adaptive_tracker.DEFAULT_ONLINE`).
    """

    references: tuple[str, ...] = ("circle", "lemniscate_bernoulli")
    seeds: int = 10
    seed: int = 0
    duration: float = 60.0
    change_time: float = 20.0
    payload_mass: float = 20.0
    voltage_limit: float = 24.0
    online: OnlineLMSettings = field(default_factory=lambda: DEFAULT_ONLINE)

    def __post_init__(self) -> None:
        if not isinstance(self.references, tuple | list) or not self.references:
            raise ConfigError(
                "online_tracker.references", self.references, f"names from {list(REFERENCES)}"
            )
        for name in self.references:
            one_of("online_tracker.references", name, REFERENCES)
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
        number("online_tracker.voltage_limit", self.voltage_limit, "pos", "V")
        if not isinstance(self.online, OnlineLMSettings):
            raise ConfigError(
                "online_tracker.online", type(self.online).__name__, "OnlineLMSettings"
            )

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain data."""
        out = asdict(self)
        out["references"] = list(self.references)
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
        adaptive − fixed (``mean_ci``), ``adaptive_better`` (share of members), ``wilcoxon``.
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


def run_online_tracker(
    settings: OnlineTrackerSettings | None = None,
    tracker: NNTrackerController | None = None,
    progress: bool = False,
) -> OnlineTrackerResult:
    """Run the payload-step experiment (see the module notes).

    Parameters
    ----------
    settings : OnlineTrackerSettings, optional
    tracker : NNTrackerController, optional
        The tracker to compare (default: the shipped weights, nominal feed-forward model, with
        ``settings.voltage_limit``).
    progress : bool
        Print one line per simulation to stderr.

    Returns
    -------
    OnlineTrackerResult
    """
    import sys

    settings = OnlineTrackerSettings() if settings is None else settings
    if tracker is None:
        tracker = NNTrackerController.from_file(voltage_limit=settings.voltage_limit)
    if not isinstance(tracker, NNTrackerController):
        raise ConfigError("tracker", type(tracker).__name__, "an NNTrackerController")
    start = _time.perf_counter()
    heavy = Vehicle(payload_params(mass=settings.payload_mass))
    errors: dict[str, Any] = {}
    rmse: dict[str, Any] = {}
    summary: dict[str, Any] = {}
    update_ms: dict[str, float] = {}
    t = np.empty(0)
    for name in settings.references:
        reference = REFERENCES[name](settings.duration)
        errors[name], rmse[name], summary[name] = {}, {}, {}
        for plant in PLANTS:
            changes = [(settings.change_time, heavy)] if plant == "payload" else None
            errors[name][plant], rmse[name][plant] = {}, {}
            for kind in CONTROLLERS:
                controller = (
                    tracker
                    if kind == "fixed"
                    else AdaptiveTrackerController(tracker, settings.online)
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
                if kind == "adaptive" and plant == "payload":
                    update_ms[name] = float(np.mean(controller.log["wall_ms"]))
                if progress:
                    print(
                        f"{_time.perf_counter() - start:6.1f} s {name} {plant} {kind}",
                        file=sys.stderr,
                    )
            summary[name][plant] = {
                w: _compare(rmse[name][plant]["fixed"][w], rmse[name][plant]["adaptive"][w])
                for w in WINDOWS
            }
    return OnlineTrackerResult(
        settings, t, errors, rmse, summary, update_ms, _time.perf_counter() - start
    )
