"""Controllers: the interface, the loop structure, and a registry by name for configs and the CLI.

``make_controller({"name": "pid", "topology": "mixer"}, vehicle_params)`` builds a controller
from a configuration table; each name maps to a factory whose keyword arguments are the table's
other fields.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, Unpack, get_args, get_origin, get_type_hints

from agvtrack.control.base import Channel, Controller, Observation, TwoLoopController
from agvtrack.errors import ConfigError
from agvtrack.vehicle import VehicleParams


def _pid(params: VehicleParams, topology: str = "paper", **options: Any) -> Controller:
    from agvtrack.control.pid import PIDController

    return PIDController.default(topology, **options)


def _fopid(params: VehicleParams, topology: str = "paper", **options: Any) -> Controller:
    from agvtrack.control.fopid import FOPIDController

    return FOPIDController.default(topology, **options)


def _with_twist_option(
    build: Callable[..., Controller],
) -> Callable[..., Controller]:
    """A factory for a controller with a twist mode: ``build(params, **options)``, inside a
    :class:`~agvtrack.control.twist.TwistDrive` when its ``output`` is ``"twist"``
    (:func:`~agvtrack.control.twist.with_wheel_loop`). ``wheel_bandwidth`` and
    ``wheel_feedforward`` are the factory's own parameters, so :func:`make_controller` accepts
    them."""

    # no functools.wraps: inspect.signature would then follow it to build's parameters, and
    # make_controller reads this factory's signature for the options it accepts
    def factory(
        params: VehicleParams,
        wheel_bandwidth: float | None = None,
        wheel_feedforward: bool | None = None,
        **options: Any,
    ) -> Controller:
        from agvtrack.control.twist import with_wheel_loop

        return with_wheel_loop(build(params, **options), wheel_bandwidth, wheel_feedforward)

    return factory


def _with_steady_twist_option(
    build: Callable[..., Controller],
) -> Callable[..., Controller]:
    """A factory for a voltage law that can command the twist its voltages hold at steady
    state: ``build(params, **options)``, for ``output = "twist"`` inside
    ``TwistDrive(SteadyStateTwist(...))`` (:func:`~agvtrack.control.twist.with_steady_twist`).
    ``output``, ``wheel_bandwidth`` and ``wheel_feedforward`` are the factory's own
    parameters, so :func:`make_controller` accepts them."""

    def factory(
        params: VehicleParams,
        output: str = "voltage",
        wheel_bandwidth: float | None = None,
        wheel_feedforward: bool | None = None,
        **options: Any,
    ) -> Controller:
        from agvtrack.control.twist import check_output, with_steady_twist

        output = check_output(output)
        law = build(params, **options)
        return with_steady_twist(law, output, wheel_bandwidth, wheel_feedforward)

    return factory


@_with_twist_option
def _kanayama(params: VehicleParams, **options: Any) -> Controller:
    from agvtrack.control.kanayama import KanayamaController

    return KanayamaController(params, **options)


def _neural(params: VehicleParams, **options: Any) -> Controller:
    from agvtrack.control.neural import NeuralController

    return NeuralController.from_config(**options)


@_with_twist_option
def _lqr(params: VehicleParams, **options: Any) -> Controller:
    from agvtrack.control.lqr import LQRController

    return LQRController.default(params, **options)


@_with_twist_option
def _pure_pursuit(params: VehicleParams, **options: Any) -> Controller:
    from agvtrack.control.pure_pursuit import PurePursuitController

    return PurePursuitController.default(params, **options)


def _nmpc(params: VehicleParams, **options: Any) -> Controller:
    from agvtrack.control.mpc import NMPCController

    return NMPCController.default(params, **options)


@_with_steady_twist_option
def _nn_tracker(params: VehicleParams, path: str | None = None, **options: Any) -> Controller:
    from agvtrack.control.nn_tracker import NNTrackerController

    return NNTrackerController.from_file(path, params, **options)


@_with_steady_twist_option
def _nn_preview(params: VehicleParams, path: str | None = None, **options: Any) -> Controller:
    from agvtrack.control.preview_tracker import PreviewTrackerController

    return PreviewTrackerController.from_file(path, params, **options)


def _open_loop(params: VehicleParams, voltages: list[float] | None = None, **options: Any):
    from agvtrack.control.open_loop import OpenLoopController

    if voltages is None:
        raise ConfigError("controller.voltages", None, "[E_R, E_L] in volts")
    return OpenLoopController(voltages, **options)


_FACTORIES: dict[str, tuple[Callable[..., Controller], str]] = {
    "pid": (_pid, "agvtrack.control.pid:PIDController"),
    "fopid": (_fopid, "agvtrack.control.fopid:FOPIDController"),
    "kanayama": (_kanayama, "agvtrack.control.kanayama:KanayamaController"),
    "nn": (_neural, "agvtrack.control.neural:NeuralController.from_config"),
    "nn_tracker": (_nn_tracker, "agvtrack.control.nn_tracker:NNTrackerController.from_file"),
    "open_loop": (_open_loop, "agvtrack.control.open_loop:OpenLoopController"),
    "lqr": (_lqr, "agvtrack.control.lqr:LQRController"),
    "pure_pursuit": (_pure_pursuit, "agvtrack.control.pure_pursuit:PurePursuitController"),
    "nmpc": (_nmpc, "agvtrack.control.mpc:NMPCController"),
    "nn_preview": (
        _nn_preview,
        "agvtrack.control.preview_tracker:PreviewTrackerController.from_file",
    ),
}
CONTROLLER_NAMES: tuple[str, ...] = tuple(_FACTORIES)


def _voltage_only(name: str) -> str:
    """What ``output`` a controller without a twist mode takes, and why."""
    from agvtrack.control.twist import TWIST_CONTROLLERS

    why = {
        "nn": "its networks were trained on voltages",
        "nmpc": "its optimisation is over voltages",
    }.get(name, "its loops output voltages")
    return f"'voltage' for {name} ({why}; output = 'twist' is for {', '.join(TWIST_CONTROLLERS)})"


def _target_keywords(target: str) -> set[str]:
    """The keyword arguments ``target`` takes: its named parameters and the keys of a
    ``**kwargs: Unpack[SomeTypedDict]`` (keyword arguments declared once, in the TypedDict)."""
    import importlib

    module_name, attribute = target.split(":")
    obj: Any = importlib.import_module(module_name)
    for part in attribute.split("."):
        obj = getattr(obj, part)
    names = set()
    for parameter in inspect.signature(obj).parameters.values():
        if parameter.kind is not inspect.Parameter.VAR_KEYWORD:
            names.add(parameter.name)
            continue
        declared = get_type_hints(obj.__init__ if inspect.isclass(obj) else obj)
        hint = declared.get(parameter.name)
        if get_origin(hint) is Unpack:
            (keywords,) = get_args(hint)
            names |= keywords.__required_keys__ | keywords.__optional_keys__
    return names


def make_controller(spec: dict[str, Any], vehicle_params: VehicleParams) -> Controller:
    """Build a controller from a configuration table.

    Parameters
    ----------
    spec : dict
        ``{"name": <one of CONTROLLER_NAMES>, ...options}``; the options are keyword arguments of
        the controller (``topology``, ``sample_time``, ``voltage_limit``, gains ...).
        ``output = "twist"`` (kanayama, lqr, pure_pursuit) returns the controller inside a
        :class:`~agvtrack.control.twist.TwistDrive` (options ``wheel_bandwidth`` [rad/s] and
        ``wheel_feedforward``), for nn_tracker and nn_preview the law's
        :class:`~agvtrack.control.twist.SteadyStateTwist` inside one; every controller takes
        ``output = "voltage"``, the default.
    vehicle_params : VehicleParams
        The vehicle model, for model-based controllers.

    Raises
    ------
    ConfigError
        For an unknown name or an option the controller does not take, naming
        ``controller.output`` for ``"twist"`` given to a controller without a twist mode.
    """
    options = dict(spec)
    name = options.pop("name", None)
    if name not in _FACTORIES:
        raise ConfigError("controller.name", name, f"one of {list(CONTROLLER_NAMES)}")
    factory, target = _FACTORIES[name]
    from agvtrack.control.twist import TWIST_CONTROLLERS

    if "output" in options and name not in TWIST_CONTROLLERS:
        if options["output"] != "voltage":
            raise ConfigError("controller.output", options["output"], _voltage_only(name))
        del options["output"]  # every controller outputs voltages
    allowed = set(inspect.signature(factory).parameters) - {"params", "options"}
    allowed |= _target_keywords(target) - {"self", "cls", "vehicle_params"}
    for key in options:
        if key not in allowed:
            raise ConfigError(
                f"controller.{key}", options[key], f"an option among {sorted(allowed)}"
            )
    return factory(vehicle_params, **options)


__all__ = [
    "CONTROLLER_NAMES",
    "Channel",
    "Controller",
    "Observation",
    "TwoLoopController",
    "make_controller",
]
