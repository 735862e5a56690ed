"""``agvtrack simulate``: one closed-loop run, written to a folder with data and figures."""

from __future__ import annotations

import math
from importlib import import_module
from pathlib import Path
from typing import Annotated, Any

from agvtrack.cli._choices import CONTROLLER_NEEDS, CONTROLLERS
from agvtrack.cli.app import app, friendly_errors, stdout
from agvtrack.cli.options import (
    Duration,
    Force,
    OutFolder,
    Trajectory,
    config_option,
    option,
    seed_option,
)
from agvtrack.defaults import VOLTAGE_LIMIT
from agvtrack.errors import ConfigError

__all__ = ["simulate_command"]


def _parse_voltages(text: str) -> list[float]:
    allowed = "two voltages E_R,E_L [V], e.g. --voltages 6,5"
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        raise ConfigError("--voltages", text, allowed) from None
    if len(values) != 2 or not all(map(math.isfinite, values)):
        raise ConfigError("--voltages", text, allowed)
    return values


def _require_controller_inputs(table: dict[str, Any]) -> None:
    """Say which option a controller that cannot run from defaults needs."""
    name = table.get("name")
    if name == "nn":
        for key in ("orientation", "velocity"):
            if table.get(key) is None:
                raise ConfigError(
                    f"--{key}",
                    None,
                    f"a network JSON file (agvtrack train writes one) for --controller nn, "
                    f'or {key} = "FILE" in the [controller] table of --config',
                )
    if name == "open_loop" and table.get("voltages") is None:
        raise ConfigError(
            "--voltages",
            None,
            "E_R,E_L [V] for --controller open_loop, or voltages = [E_R, E_L] in the "
            "[controller] table of --config",
        )


@app.command("simulate")
@friendly_errors
def simulate_command(
    controller: Annotated[
        str | None,
        option(
            "Controller, one of the registry: "
            + ", ".join(
                name
                + (" (default)" if name == "pid" else "")
                + (f" ({CONTROLLER_NEEDS[name]})" if name in CONTROLLER_NEEDS else "")
                for name in CONTROLLERS
            )
            + "."
        ),
    ] = None,
    trajectory: Trajectory = None,
    waypoints: Annotated[
        Path | None, option("CSV of waypoints (columns x,y[,t]); implies waypoints.")
    ] = None,
    topology: Annotated[
        str | None, option("Loop topology of pid/fopid/nn: paper or mixer.")
    ] = None,
    orientation: Annotated[Path | None, option("Heading network JSON of --controller nn.")] = None,
    velocity: Annotated[Path | None, option("Speed network JSON of --controller nn.")] = None,
    voltages: Annotated[
        str | None, option("Constant E_R,E_L \\[V] of --controller open_loop.")
    ] = None,
    duration: Duration = None,
    dt: Annotated[float | None, option("RK4 step \\[s] (default 0.01).")] = None,
    voltage_limit: Annotated[
        float | None,
        option(
            f"Actuator limit \\[V] (default: none; the paper's experiment uses {VOLTAGE_LIMIT:g})."
        ),
    ] = None,
    seed: Annotated[int | None, seed_option("the measurement noise")] = None,
    config: Annotated[Path | None, config_option("run configuration")] = None,
    out: OutFolder = Path("runs/simulate"),
    force: Force = False,
) -> None:
    """Simulate one controller tracking a reference; write CSV, metrics, config and figures."""
    from agvtrack.config import load_config  # pydantic: only when the command runs
    from agvtrack.io import RunFolder

    reference: dict[str, Any] = {"name": trajectory}
    if waypoints is not None and trajectory is not None:
        raise ConfigError(
            "--trajectory", trajectory, "no --trajectory with --waypoints (they name the path)"
        )
    if waypoints is not None:
        reference = {"name": "waypoints", "path": str(waypoints)}
    controller_table: dict[str, Any] = {"name": controller}
    if topology is not None:
        controller_table["topology"] = topology
    if orientation is not None:
        controller_table["orientation"] = str(orientation)
    if velocity is not None:
        controller_table["velocity"] = str(velocity)
    if voltages is not None:
        controller_table["voltages"] = _parse_voltages(voltages)
    resolved = load_config(
        config,
        {
            "reference": reference,
            "controller": controller_table,
            "sim": {"duration": duration, "dt": dt, "voltage_limit": voltage_limit, "seed": seed},
        },
    )
    _require_controller_inputs(resolved.controller)
    # built once, so every field is checked before the output folder or the run begins
    scenario = resolved.to_scenario()
    from agvtrack.report.run_folders import write_simulation_run  # matplotlib: only now

    label = str(resolved.controller["name"])
    # Load the compiled loops (numba) before the run folder exists: a Ctrl-C during that import
    # surfaces from inside it as an ImportError, not as the interruption it is.
    import_module("agvtrack.sim._loops")
    with RunFolder(out, force=force, command="simulate") as folder:
        result = scenario.run(progress=True)
        write_simulation_run(folder, result, resolved.to_dict(), label)
    metrics = result.metrics()
    stdout.print(
        f"[bold]{label}[/] on {resolved.reference['name']}: "
        f"heading RMSE {metrics['heading_rmse'][0]:.4g} rad, "
        f"speed RMSE {metrics['speed_rmse'][0]:.4g} m/s, "
        f"position RMSE {100 * metrics['position_rmse'][0]:.3g} cm, "
        f"peak |E| {metrics['peak_voltage'][0]:.3g} V  →  {out}/"
    )
