"""Run configuration: TOML files and command-line options, validated at the boundary.

A configuration has four tables, each optional::

    [vehicle]      # any VehicleParams field, e.g. mass = 25.0
    [reference]    # name = "circle" | "line" | ... plus that reference's options
    [controller]   # name = "pid" | "fopid" | "kanayama" | "nn" plus its options
    [sim]          # duration, dt, voltage_limit, pose_offset, measurement_noise, ...

Every error names the offending field (``sim.dt: got -1.0; expected ...``).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from agvtrack._validate import array as check_array
from agvtrack._validate import check_memory, simulation_bytes
from agvtrack._validate import integer as check_integer
from agvtrack.errors import ConfigError
from agvtrack.vehicle import Vehicle, VehicleParams

if TYPE_CHECKING:
    from agvtrack.control.base import Controller
    from agvtrack.sim import SimResult
    from agvtrack.trajectory import Reference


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

    @field_validator("pose_offset")
    @classmethod
    def _three(cls, value: list[float] | None) -> list[float] | None:
        if value is not None and len(value) != 3:
            raise ValueError("expected 3 numbers [dx, dy, dtheta]")
        return value

    @field_validator("load_torque")
    @classmethod
    def _two(cls, value: list[float] | None) -> list[float] | None:
        if value is not None and len(value) != 2:
            raise ValueError("expected 2 numbers [T_R, T_L]")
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

    def scenario(self) -> tuple[Vehicle, Controller, Reference]:
        """Build (and so validate) the vehicle, controller and reference of this run.

        Raises
        ------
        ConfigError
            For any invalid field, before anything is simulated; also when the run's time series
            would not fit in :func:`agvtrack._validate.memory_limit`.
        """
        from agvtrack.control import make_controller
        from agvtrack.trajectory import make_reference

        params = self.vehicle_params()
        options = dict(self.reference)
        reference = make_reference(options.pop("name"), **options)
        controller = make_controller(self.controller, params)
        vehicle = Vehicle(params)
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

    def simulate(self, progress: bool = False) -> SimResult:
        """Simulate this run (:meth:`scenario`, then :func:`agvtrack.sim.simulate`)."""
        from agvtrack.sim import simulate

        vehicle, controller, reference = self.scenario()
        return simulate(
            vehicle, controller, reference, progress=progress, **self.sim.simulate_kwargs()
        )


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

    Raises
    ------
    ConfigError
        Naming ``field`` if the path is missing, is a folder, is not UTF-8 or not valid TOML.
    """
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(field, str(path), "an existing TOML file") from None
    except IsADirectoryError:
        raise ConfigError(field, str(path), "a TOML file (this is a folder)") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(field, str(path), f"a UTF-8 text file ({exc.reason})") from None
    except OSError as exc:
        raise ConfigError(field, str(path), f"a readable file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(field, str(path), f"valid TOML ({exc})") from None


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
    for table, default_name in (("reference", "circle"), ("controller", "pid")):
        if isinstance(data.get(table), dict):
            data[table].setdefault("name", default_name)
    try:
        config = RunConfig.model_validate(data)
    except ValidationError as exc:
        raise _format_validation_error(exc) from None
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


def check_experiment(config: Any) -> None:
    """Validate the whole ``reproduce`` configuration before any work starts.

    Every number finite, the vector options of the right length, the online settings as
    :class:`~agvtrack.control.neural.OnlineLMSettings` takes them (``online.window = 0`` fails
    here, not after the teacher runs and the training), the circle run within the memory limit.

    Parameters
    ----------
    config : agvtrack.experiments.paper.ExperimentConfig

    Raises
    ------
    ConfigError
        Naming the first bad field.
    """
    from agvtrack.control.neural import OnlineLMSettings
    from agvtrack.experiments.paper import EXTRA_FIELDS

    check_integer("seed", config.seed, minimum=0)
    for field, value in _walk(config.model_dump(), ""):
        if isinstance(value, float) and not np.isfinite(value):
            raise ConfigError(field, value, "a finite number")
    check_array("data.offset_scale", config.data.offset_scale, (3,), "nonneg", "m, m, rad")
    if config.data.measurement_noise is not None:
        check_array("data.measurement_noise", config.data.measurement_noise, (5,), "nonneg")
    OnlineLMSettings(**config.online.model_dump(exclude=EXTRA_FIELDS))
    steps = config.duration / config.dt
    check_memory(
        "duration",
        config.duration,
        simulation_bytes(steps, 1, 5),
        f"a circle run of {steps:.3g} steps of dt = {config.dt:g} s",
    )
