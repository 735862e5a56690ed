"""``agvtrack simulate``: one closed-loop run, written to a folder with data and figures."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from agvtrack.cli.app import app, console, friendly_errors
from agvtrack.config import RunConfig, load_config
from agvtrack.control import CONTROLLER_NAMES, make_controller
from agvtrack.io import RunFolder, write_json
from agvtrack.sim import SimResult, simulate
from agvtrack.trajectory import make_reference
from agvtrack.vehicle import Vehicle


def run_config(config: RunConfig, progress: bool = False) -> SimResult:
    """Build the vehicle, reference and controller of ``config`` and simulate them."""
    params = config.vehicle_params()
    reference_options = dict(config.reference)
    reference = make_reference(reference_options.pop("name"), **reference_options)
    controller = make_controller(config.controller, params)
    return simulate(
        Vehicle(params), controller, reference, progress=progress, **config.sim.simulate_kwargs()
    )


def metrics_to_json(metrics: dict[str, np.ndarray]) -> dict[str, Any]:
    """Per-member metric arrays as JSON values: a number for one member, else a list."""
    return {k: (v.item() if v.size == 1 else v.tolist()) for k, v in metrics.items()}


@app.command("simulate")
@friendly_errors
def simulate_command(
    controller: Annotated[
        str | None, typer.Option(help=f"Controller: one of {', '.join(CONTROLLER_NAMES)}.")
    ] = None,
    trajectory: Annotated[
        str | None,
        typer.Option(help="Reference: circle, line, lemniscate, sinusoid, rounded_square."),
    ] = None,
    waypoints: Annotated[
        Path | None, typer.Option(help="CSV of waypoints (columns x,y[,t]); implies waypoints.")
    ] = None,
    topology: Annotated[
        str | None, typer.Option(help="Loop topology of pid/fopid/nn: paper or mixer.")
    ] = None,
    duration: Annotated[float | None, typer.Option(help="Simulated time \\[s].")] = None,
    dt: Annotated[float | None, typer.Option(help="RK4 step \\[s].")] = None,
    voltage_limit: Annotated[float | None, typer.Option(help="Actuator limit [V].")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the measurement noise.")] = None,
    config: Annotated[Path | None, typer.Option(help="TOML run configuration.")] = None,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("runs/simulate"),
) -> None:
    """Simulate one controller tracking a reference; write CSV, metrics, config and figures."""
    reference: dict[str, Any] = {"name": trajectory}
    if waypoints is not None:
        reference = {"name": "waypoints", "path": str(waypoints)}
    controller_table: dict[str, Any] = {"name": controller}
    if topology is not None:
        controller_table["topology"] = topology
    resolved = load_config(
        config,
        {
            "reference": reference,
            "controller": controller_table,
            "sim": {"duration": duration, "dt": dt, "voltage_limit": voltage_limit, "seed": seed},
        },
    )
    from agvtrack.report.figures import save_run_figures  # matplotlib: only when needed

    result = run_config(resolved, progress=True)
    metrics = result.metrics()
    with RunFolder(out) as folder:
        result.to_csv(folder / "timeseries.csv")
        write_json(folder / "metrics.json", {"metrics": metrics_to_json(metrics)}, kind="metrics")
        write_json(folder / "config.json", {"config": resolved.to_dict()}, kind="run_config")
        label = str(resolved.controller["name"])
        save_run_figures({label: result}, folder)
    console.print(
        f"[bold]{label}[/] on {resolved.reference['name']}: "
        f"heading RMSE {metrics['heading_rmse'][0]:.4g} rad, "
        f"speed RMSE {metrics['speed_rmse'][0]:.4g} m/s, "
        f"position RMSE {100 * metrics['position_rmse'][0]:.3g} cm, "
        f"peak |E| {metrics['peak_voltage'][0]:.3g} V  →  {out}/",
        highlight=False,
    )
