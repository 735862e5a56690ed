"""The baseline controllers on the paper's circle, from rest: path and position error.

Writes baselines_path.png and baselines_position_error.png into ``--out`` (default
``runs/examples``) and prints the metrics the docs quote. The figures in docs/ are made with::

    python examples/baselines.py --out docs/figures
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agvtrack.control.fopid import FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDController
from agvtrack.report.figures import plot_path, plot_position_error, save_figure
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("runs/examples"))
    args = parser.parse_args()
    vehicle = Vehicle()
    controllers = {
        "PID, paper topology": PIDController.default("paper"),
        "PID, mixer topology": PIDController.default("mixer"),
        "FOPID, paper topology": FOPIDController.default("paper"),
        "Kanayama + computed torque": KanayamaController(vehicle.params),
    }
    results = {
        name: simulate(vehicle, controller, Circle(), voltage_limit=24.0)
        for name, controller in controllers.items()
    }
    print(f"{'controller':28s} heading RMSE  speed RMSE  position RMSE  position final")
    for name, result in results.items():
        m = result.metrics()
        print(
            f"{name:28s} {m['heading_rmse'][0]:10.3g}  {m['speed_rmse'][0]:10.3g}"
            f"  {m['position_rmse'][0]:13.3g}  {m['position_final'][0]:14.3g}"
        )
    title = "Paper's circle from rest, ±24 V"
    print(save_figure(plot_path(results, title=title), args.out / "baselines_path.png"))
    print(save_figure(plot_position_error(results), args.out / "baselines_position_error.png"))


if __name__ == "__main__":
    main()
