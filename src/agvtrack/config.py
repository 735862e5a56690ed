"""Run configuration: TOML files and command-line options, validated at the boundary.

One TOML loader (:func:`read_toml`) and one schema per command, all here: the run of
``agvtrack simulate`` (:class:`RunConfig`, below), the experiment of ``agvtrack reproduce``
(:class:`ExperimentConfig`) and the study of ``agvtrack robustness`` (:func:`load_study_config`).

This module builds controllers and scenarios from settings, so it sits above
:mod:`agvtrack.sim` and :mod:`agvtrack.control` and below :mod:`agvtrack.experiments`: it imports
the first two, never the third (``docs/architecture.md``).

A run configuration has four tables, each optional::

    [vehicle]      # any VehicleParams field, e.g. mass = 25.0
    [reference]    # name = "circle" | "line" | ... plus that reference's options
    [controller]   # name = "pid" | "fopid" | "kanayama" | "nn" plus its options
    [sim]          # duration, dt, voltage_limit, pose_offset, measurement_noise, ...

Every error names the offending field (``sim.dt: got -1.0; expected ...``).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal, TypeVar

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
)

from agvtrack._validate import array as check_array
from agvtrack._validate import check_memory, simulation_bytes
from agvtrack._validate import integer as check_integer
from agvtrack.defaults import SENSOR_NOISE
from agvtrack.errors import ConfigError
from agvtrack.vehicle import Vehicle, VehicleParams

if TYPE_CHECKING:
    from agvtrack.control.base import Controller
    from agvtrack.sim import Scenario, SimResult
    from agvtrack.trajectory import Reference

_ModelT = TypeVar("_ModelT", bound=BaseModel)

#: Vector fields of ``[sim]``: name -> (length, what the entries are).
_VECTOR_FIELDS = {"pose_offset": (3, "[dx, dy, dtheta]"), "load_torque": (2, "[T_R, T_L]")}


class SimSettings(BaseModel):
    """Simulation settings (the ``[sim]`` table)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    duration: float | None = Field(default=None, gt=0, description="simulated time [s]")
    dt: float = Field(default=0.01, gt=0, description="RK4 step [s]")
    batch_size: int | None = Field(default=None, ge=1)
    voltage_limit: float | None = Field(default=None, gt=0, description="actuator limit [V]")
    pose_offset: list[float] | None = Field(default=None, description="[dx, dy, dθ] [m, m, rad]")
    measurement_noise: list[float] | None = Field(default=None, description="std per state")
    load_torque: list[float] | None = Field(default=None, description="[T_R, T_L] [N·m]")
    seed: int = Field(default=0, ge=0, description="seed of the measurement noise")
    on_divergence: Literal["raise", "flag"] = "raise"

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans(cls, value: Any) -> Any:
        # pydantic reads true as 1 in its lax mode; a boolean is never a duration or a seed
        items = value if isinstance(value, list | tuple) else [value]
        if any(isinstance(item, bool) for item in items):
            raise ValueError("expected a number, not true or false")
        return value

    @field_validator("pose_offset", "load_torque")
    @classmethod
    def _length(cls, value: list[float] | None, info: ValidationInfo) -> list[float] | None:
        count, names = _VECTOR_FIELDS[info.field_name]
        if value is not None and len(value) != count:
            raise ValueError(f"expected {count} numbers {names}")
        return value

    def simulate_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`agvtrack.sim.simulate`."""
        kwargs = self.model_dump()
        for key in ("pose_offset", "measurement_noise", "load_torque"):
            if kwargs[key] is not None:
                kwargs[key] = np.asarray(kwargs[key], dtype=float)
        return kwargs


class RunConfig(BaseModel):
    """A whole run: vehicle, reference, controller and simulation settings."""

    model_config = ConfigDict(extra="forbid")

    vehicle: dict[str, Any] = Field(default_factory=dict)
    reference: dict[str, Any] = Field(default_factory=lambda: {"name": "circle"})
    controller: dict[str, Any] = Field(default_factory=lambda: {"name": "pid"})
    sim: SimSettings = Field(default_factory=SimSettings)

    def vehicle_params(self) -> VehicleParams:
        """Build and validate the vehicle parameters."""
        return vehicle_params_from_dict(self.vehicle)

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration as plain data (for run records)."""
        return self.model_dump()

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> RunConfig:
        """Validate a mapping of tables (the reference and controller named ``circle`` and
        ``pid`` where a table leaves the name out).

        Raises
        ------
        ConfigError
            Naming the first unknown or invalid field.
        """
        data = {k: dict(v) if isinstance(v, Mapping) else v for k, v in data.items()}
        for table, default_name in (("reference", "circle"), ("controller", "pid")):
            if isinstance(data.get(table), dict):
                data[table].setdefault("name", default_name)
        return _validated(cls, data)

    def build(self) -> tuple[Vehicle, Controller, Reference]:
        """Build (and so validate) the vehicle, controller and reference of this run."""
        from agvtrack.control import make_controller
        from agvtrack.trajectory import make_reference

        params = self.vehicle_params()
        options = dict(self.reference)
        reference = make_reference(options.pop("name"), **options)
        controller = make_controller(dict(self.controller), params)
        return Vehicle(params), controller, reference

    def scenario(self) -> tuple[Vehicle, Controller, Reference]:
        """:meth:`build`, refused up front if the run's time series would not fit in memory.

        Raises
        ------
        ConfigError
            For any invalid field, before anything is simulated; also when the run's time series
            would not fit in :func:`agvtrack._validate.memory_limit`.
        """
        vehicle, controller, reference = self.build()
        duration = reference.duration if self.sim.duration is None else self.sim.duration
        field = "sim.duration" if self.sim.duration is not None else "reference.duration"
        batch = self.sim.batch_size or 1
        steps = duration / self.sim.dt
        check_memory(
            field,
            duration,
            simulation_bytes(steps, batch, vehicle.n_states),
            f"a run of {batch} member(s) x {steps:.3g} steps of dt = {self.sim.dt:g} s",
        )
        return vehicle, controller, reference

    def to_scenario(self) -> Scenario:
        """This run as a :class:`~agvtrack.sim.Scenario`, checked as :meth:`scenario` checks."""
        from agvtrack.sim.scenario import Scenario

        vehicle, controller, reference = self.scenario()
        return Scenario(vehicle, reference, controller, self.sim.simulate_kwargs())

    def simulate(self, progress: bool = False) -> SimResult:
        """Simulate this run (:meth:`to_scenario`, then :meth:`~agvtrack.sim.Scenario.run`)."""
        return self.to_scenario().run(progress=progress)


def scenario_from_config(config: Mapping[str, Any]) -> Scenario:
    """Build a :class:`~agvtrack.sim.Scenario` from a configuration mapping.

    The mapping holds the tables ``vehicle``, ``reference``, ``controller`` and ``sim`` of
    :class:`RunConfig`, every one optional, defaults as in ``agvtrack simulate``::

        >>> from agvtrack.config import scenario_from_config
        >>> tables = {"controller": {"name": "pid"}, "sim": {"duration": 1.0}}
        >>> scenario_from_config(tables).run().state.shape
        (1, 101, 5)

    Parameters
    ----------
    config : Mapping
        Table name -> table (a mapping of options).

    Returns
    -------
    Scenario

    Raises
    ------
    ConfigError
        Naming the field, for unknown tables or options and invalid values.
    """
    from agvtrack.sim.scenario import Scenario

    if not isinstance(config, Mapping):
        raise ConfigError("config", type(config).__name__, "a mapping of tables")
    run = RunConfig.from_mapping(config)
    vehicle, controller, reference = run.build()
    return Scenario(vehicle, reference, controller, run.sim.simulate_kwargs())


def vehicle_params_from_dict(values: dict[str, Any]) -> VehicleParams:
    """Build :class:`VehicleParams` from a mapping, rejecting unknown names.

    Raises
    ------
    ConfigError
        For an unknown field or an invalid value.
    """
    known = [f.name for f in dataclasses.fields(VehicleParams)]
    for key in values:
        if key not in known:
            raise ConfigError(f"vehicle.{key}", values[key], f"a field among {known}")
    return VehicleParams(**values)


def read_toml(path: str | Path, field: str = "--config") -> dict[str, Any]:
    """Read a TOML file into a dict: the one loader of every command's configuration.

    The file is refused before it is read whole if it is not a regular file, larger than
    ``agvtrack.io.MAX_FILE_BYTES["toml"]`` or if parsing it would not fit in
    :func:`agvtrack._validate.memory_limit`, and after parsing if its tables and arrays nest
    deeper than ``agvtrack.io.MAX_NESTING``.

    Raises
    ------
    ConfigError
        Naming ``field`` if the path is missing, is a folder or a device, is too large, is not
        UTF-8, not valid TOML or nested too deep.
    """
    from agvtrack.io import (
        MAX_FILE_BYTES,
        MAX_NESTING,
        check_path_length,
        nesting_depth,
        plan_text_memory,
        read_limited,
    )

    path = check_path_length(field, path)
    reasons = {
        "an existing file": "an existing TOML file",
        "a file (this is a folder)": "a TOML file (this is a folder)",
    }
    data = read_limited(
        path,
        MAX_FILE_BYTES["toml"],
        lambda reason: ConfigError(field, str(path), reasons.get(reason, reason)),
        planned=plan_text_memory(field, str(path), "toml"),
    )
    try:
        document = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(field, str(path), f"a UTF-8 text file ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(field, str(path), f"valid TOML ({exc})") from None
    except RecursionError:
        document = None  # nested deeper than Python's stack: refused just below
    if document is None or nesting_depth(document) > MAX_NESTING:
        raise ConfigError(field, str(path), f"TOML nested at most {MAX_NESTING} levels deep")
    return document


def _validated(model: type[_ModelT], data: Mapping[str, Any]) -> _ModelT:
    """``model`` validated from ``data``; a failure raised as :func:`_format_validation_error`.

    Raises
    ------
    ConfigError
        Naming the first unknown or invalid field.
    """
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise _format_validation_error(exc) from None


def _format_validation_error(error: ValidationError, prefix: str = "") -> ConfigError:
    first = error.errors()[0]
    location = ".".join(str(part) for part in first["loc"])
    field = f"{prefix}{location}" if location else prefix.rstrip(".") or "config"
    return ConfigError(field, first.get("input"), first["msg"].lower())


def load_config(
    path: str | Path | None = None, overrides: dict[str, dict[str, Any]] | None = None
) -> RunConfig:
    """Read a TOML run configuration and apply command-line overrides.

    Parameters
    ----------
    path : path-like, optional
        TOML file; defaults only when omitted.
    overrides : dict, optional
        ``{"controller": {"name": "pid"}, "sim": {"dt": 0.005}, ...}``; merged table by table
        over the file's values (``None`` values are ignored).

    Raises
    ------
    ConfigError
        If the file is missing, is not valid TOML, or any field is invalid.
    """
    data: dict[str, Any] = {} if path is None else read_toml(path)
    for table in ("vehicle", "reference", "controller", "sim"):
        if table in data and not isinstance(data[table], dict):
            raise ConfigError(table, data[table], f"a [{table}] table")
    for table, values in (overrides or {}).items():
        clean = {k: v for k, v in values.items() if v is not None}
        if not clean:
            continue
        current = data.get(table, {})
        if (
            table in ("reference", "controller")
            and "name" in clean
            and clean["name"] != current.get("name")
        ):
            current = {}
        data[table] = {**current, **clean}
    config = RunConfig.from_mapping(data)
    config.vehicle_params()
    return config


def _walk(value: Any, where: str):  # noqa: ANN202 - yields (field, value) pairs
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _walk(item, f"{where}.{key}" if where else str(key))
    elif isinstance(value, list | tuple):
        for k, item in enumerate(value):
            yield from _walk(item, f"{where}[{k}]")
    else:
        yield where, value


def check_experiment(config: ExperimentConfig) -> None:
    """Validate the whole ``reproduce`` configuration before any work starts.

    Every number finite, the vector options of the right length, the online settings as
    :class:`~agvtrack.control.neural.OnlineLMSettings` takes them (``online.window = 0`` fails
    here, not after the teacher runs and the training), the circle run within the memory limit.

    Parameters
    ----------
    config : ExperimentConfig

    Raises
    ------
    ConfigError
        Naming the first bad field.
    """
    from agvtrack.control.neural import OnlineLMSettings

    check_integer("seed", config.seed, minimum=0)
    for field, value in _walk(config.model_dump(), ""):
        if isinstance(value, float) and not np.isfinite(value):
            raise ConfigError(field, value, "a finite number")
    check_array("data.offset_scale", config.data.offset_scale, (3,), "nonneg", "m, m, rad")
    if config.data.measurement_noise is not None:
        check_array("data.measurement_noise", config.data.measurement_noise, (5,), "nonneg")
    OnlineLMSettings(**config.online.model_dump(exclude=OnlineSettings.EXTRA_FIELDS))
    steps = config.duration / config.dt
    check_memory(
        "duration",
        config.duration,
        simulation_bytes(steps, 1, 5),
        f"a circle run of {steps:.3g} steps of dt = {config.dt:g} s",
    )


# ------------------------------------------------------------------- reproduce (the paper)
class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DataSettings(_Model):
    """Teacher runs (``[data]``)."""

    duration: float = Field(40.0, gt=0, description="simulated time per member [s]")
    members_per_reference: int = Field(5, ge=1)
    test_per_reference: int = Field(1, ge=1)
    offset_scale: list[float] = Field(default_factory=lambda: [0.1, 0.1, 0.3])
    measurement_noise: list[float] | None = Field(default_factory=lambda: list(SENSOR_NOISE))
    stride: int = Field(4, ge=1, description="keep every stride-th sample")
    val_ratio: float = Field(0.15, ge=0, lt=1)


class TrainingSettings(_Model):
    """Offline training (``[training]``), ``trainlm`` defaults otherwise."""

    goal: float = Field(1e-5, ge=0)
    epochs: int = Field(1000, ge=1)
    max_fail: int = Field(6, ge=1)
    orientation_output_range: float = Field(1.0, gt=0, le=1)
    velocity_output_range: float = Field(0.05, gt=0, le=1)


class OnlineSettings(_Model):
    """Online LM (``[online]``): :class:`agvtrack.control.neural.OnlineLMSettings` as TOML.

    The defaults are that class's (a test holds them equal); :func:`check_experiment` validates
    the values by building one.
    """

    window: int = Field(200, description="samples in the sliding window")
    update_period: int = Field(10, description="samples between updates")
    min_samples: int = Field(50, description="no update before the window holds this many")
    mu: float = Field(1e-3, description="initial damping")
    max_trials: int = Field(4, description="trial steps per update")
    max_step_norm: float = Field(0.5, description="largest norm of a weight step")
    target: Literal["fopid", "error"] = Field("fopid", description="what the outputs learn")
    error_gain: float = Field(5.0, description='gain of the "error" targets [V per unit]')
    extras: bool = Field(True, description="also run the extra online variants")
    undertrained_epochs: int = Field(2, ge=1, description="epochs of the under-trained start")

    #: The fields of this table that OnlineLMSettings does not take (the experiment's own).
    EXTRA_FIELDS: ClassVar[frozenset[str]] = frozenset({"extras", "undertrained_epochs"})


class ClosedLoopSettings(_Model):
    """LM on closed-loop residuals (``[closed_loop]``)."""

    enabled: bool = True
    duration: float | None = Field(None, gt=0, description="horizon [s]; default the run's")
    subsample: int = Field(10, ge=1)
    iterations: int = Field(12, ge=1)
    max_nfev: int | None = Field(25, ge=1)
    heading_weight: float = Field(1.0, ge=0)
    speed_weight: float = Field(1.0, ge=0)
    position_weight: float = Field(0.0, ge=0)
    normalize: bool = Field(
        True, description="divide each weight by the FOPID's RMS error of that signal"
    )
    fd_step: float = Field(1e-6, gt=0)


class ExperimentConfig(_Model):
    """Configuration of ``agvtrack reproduce`` (TOML: top-level keys plus the tables)."""

    seed: int = 0
    duration: float = Field(40.0, gt=0, description="circle run [s] (paper: 40)")
    dt: float = Field(0.01, gt=0)
    voltage_limit: float | None = Field(24.0, gt=0, description="actuator limit [V]")
    features: Literal["fopid", "delays"] = "fopid"
    topology: Literal["paper", "mixer"] = "paper"
    data: DataSettings = Field(default_factory=DataSettings)
    training: TrainingSettings = Field(default_factory=TrainingSettings)
    online: OnlineSettings = Field(default_factory=OnlineSettings)
    closed_loop: ClosedLoopSettings = Field(default_factory=ClosedLoopSettings)
    baselines: list[Literal["nn_tracker", "lqr", "pure_pursuit", "nmpc"]] = Field(
        default_factory=lambda: ["nn_tracker", "lqr", "pure_pursuit"],
        description="position-aware trackers run beside the paper's controllers; nmpc "
        "(CasADi + IPOPT, about 10 ms per control step) is left out by default",
    )

    def teacher_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`agvtrack.experiments.dataset.record_teacher` for the
        experiment's teacher data (the ``[data]`` table, features, seed and step)."""
        data = self.data
        return {
            "features": self.features,
            "duration": data.duration,
            "members_per_reference": data.members_per_reference,
            "test_per_reference": data.test_per_reference,
            "offset_scale": data.offset_scale,
            "measurement_noise": data.measurement_noise,
            "seed": self.seed,
            "dt": self.dt,
        }

    @classmethod
    def load(
        cls, path: str | Path | None = None, *, quick: bool = False, seed: int | None = None
    ) -> ExperimentConfig:
        """Defaults (or the ``--quick`` preset), then the TOML file, then ``seed``.

        Raises
        ------
        ConfigError
            Missing or invalid file, unknown or invalid field (named).
        """
        data: dict[str, Any] = QUICK_PRESET if quick else {}
        data = _deep_merge({}, data)
        if path is not None:
            data = _deep_merge(data, read_toml(path))
        if seed is not None:
            data["seed"] = seed
        return _validated(cls, data)


#: ``--quick``: a 10 s circle, shorter teacher runs (every sample kept), two closed-loop LM
#: iterations.
QUICK_PRESET: dict[str, Any] = {
    "duration": 10.0,
    "data": {"duration": 10.0, "members_per_reference": 3, "stride": 1},
    "closed_loop": {"iterations": 2, "max_nfev": 5},
}


def _deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


# --------------------------------------------------------------------------- results


# ------------------------------------------------------------------- robustness (the study)
_CONFIG_KEYS = (
    "samples",
    "seed",
    "chunk_size",
    "duration",
    "dt",
    "voltage_limit",
    "pose_offset_std",
    "measurement_noise",
)
_CONFIG_TABLES = ("variations", "controllers", "reference", "vehicle")


def load_study_config(path: str | Path) -> dict[str, Any]:
    """Read a TOML study configuration into keyword arguments of
    :func:`agvtrack.experiments.robustness.robustness_study`.

    The file may hold the top-level keys ``samples``, ``seed``, ``chunk_size``, ``duration``,
    ``dt``, ``voltage_limit``, ``pose_offset_std``, ``measurement_noise`` and the tables
    ``[variations]`` (field = relative half-width), ``[controllers.<label>]`` (a
    ``make_controller`` table; ``name`` defaults to the label), ``[reference]`` (``name`` plus
    options) and ``[vehicle]`` (the nominal plant). Values are validated by the study; here
    unknown keys are refused.

    Returns
    -------
    dict
        With ``reference`` as a :class:`~agvtrack.trajectory.Reference` and ``nominal`` as
        :class:`VehicleParams`
        when the file gives them; ``controllers`` as a dict of tables.

    Raises
    ------
    ConfigError
        For a missing or malformed file or an unknown key.
    """
    from agvtrack.trajectory import make_reference

    document = read_toml(path)
    out: dict[str, Any] = {}
    for key, value in document.items():
        if key in _CONFIG_KEYS:
            out[key] = value
        elif key in _CONFIG_TABLES:
            if not isinstance(value, dict):
                raise ConfigError(key, value, "a table")
            if key == "controllers":
                for label, table in value.items():
                    if not isinstance(table, dict):
                        raise ConfigError(f"controllers.{label}", table, "a controller table")
                out["controllers"] = {label: dict(table) for label, table in value.items()}
            elif key == "reference":
                options = dict(value)
                out["reference"] = make_reference(options.pop("name", "circle"), **options)
            elif key == "vehicle":
                out["nominal"] = VehicleParams.from_dict(value)
            else:
                out["variations"] = dict(value)
        else:
            raise ConfigError(key, value, f"a key among {[*_CONFIG_KEYS, *_CONFIG_TABLES]}")
    return out
