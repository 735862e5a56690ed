"""A walk through agvtrack: simulate, tune briefly, train a small network, compare.

1. simulate the shipped PID and FOPID on the paper's circle (24 V actuator limit);
2. tune the PID for a few generations of differential evolution, starting from its defaults;
3. record the FOPID as a teacher and train the paper's two small networks by LM (at most 40
   epochs with ``--quick``);
4. run the tuned PID and the network controller, compare them in a table, figures, an HTML page
   and an animation.

Everything goes into one run folder (default ``runs/walkthrough``)::

    python examples/walkthrough.py [--out runs/walkthrough] [--quick]

``--quick`` shortens every stage (a 10 s circle, a tiny search, short teacher runs): it runs in
well under a minute and is what the test suite runs.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from agvtrack.control.fopid import FOPIDController
from agvtrack.control.neural import NeuralController
from agvtrack.control.pid import PIDController
from agvtrack.experiments.dataset import record_teacher
from agvtrack.experiments.paper import ExperimentConfig, train_network
from agvtrack.io import RunFolder, write_json
from agvtrack.report.animation import write_animation
from agvtrack.report.figures import plot_errors, plot_path, plot_position_error, save_figure
from agvtrack.report.html import Section, Table, write_report
from agvtrack.report.reproduce import METRIC_COLUMNS, metric_table
from agvtrack.sim import SimResult, simulate
from agvtrack.trajectory import Circle
from agvtrack.tuning import SearchOptions, TuningProblem, tune_controller
from agvtrack.vehicle import Vehicle

VOLTAGE_LIMIT = 24.0  # [V], the paper's actuator


def _metrics(result: SimResult) -> dict[str, float | bool]:
    m = result.metrics()
    out: dict[str, float | bool] = {key: float(m[key][0]) for key in METRIC_COLUMNS}
    out["diverged"] = bool(result.diverged[0])
    return out


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/walkthrough"))
    parser.add_argument("--quick", action="store_true", help="short stages (CI)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    start = time.perf_counter()

    def log(message: str) -> None:
        print(f"{time.perf_counter() - start:6.1f} s  {message}", flush=True)

    duration = 10.0 if args.quick else 40.0
    vehicle = Vehicle()
    circle = Circle(duration=duration)

    def run(controller) -> SimResult:  # noqa: ANN001
        return simulate(vehicle, controller, circle, voltage_limit=VOLTAGE_LIMIT)

    # 1. simulate the shipped controllers
    results = {
        "pid": run(PIDController.default("paper", voltage_limit=VOLTAGE_LIMIT)),
        "fopid": run(FOPIDController.default("paper", voltage_limit=VOLTAGE_LIMIT)),
    }
    log(f"simulated pid and fopid on a {duration:g} s circle")

    # 2. tune the PID briefly (the search starts from the shipped gains)
    tuned = tune_controller(
        TuningProblem(kind="pid", topology="paper", reference=circle),
        SearchOptions(
            popsize=8 if args.quick else 20,
            generations=3 if args.quick else 20,
            refine=not args.quick,
            seed=args.seed,
            initial="default",
        ),
        compare=False,
    )
    results["pid_tuned"] = run(tuned.controller())
    log(f"tuned pid: cost {tuned.start_cost:.4g} -> {tuned.cost:.4g} ({tuned.nfev} runs)")

    # 3. the FOPID as teacher, the paper's two networks trained on its recorded behaviour
    config = ExperimentConfig.load(quick=args.quick, seed=args.seed)
    teacher_data = record_teacher(
        FOPIDController.default("paper"),
        vehicle,
        duration=config.data.duration,
        members_per_reference=2 if args.quick else config.data.members_per_reference,
        seed=args.seed,
    )
    networks = {
        loop: train_network(
            teacher_data, loop, config, seed=2 * args.seed + i, epochs=40 if args.quick else None
        )
        for i, loop in enumerate(("heading", "speed"))
    }
    for trained in networks.values():
        s = trained.stats
        log(
            f"{trained.name} net: {s['stop']} after {s['epochs']} epochs, test MSE "
            f"{s['mse_test']:.3g} V²"
        )
    results["nn"] = run(
        NeuralController(
            networks["heading"].net,
            networks["speed"].net,
            topology="paper",
            voltage_limit=VOLTAGE_LIMIT,
        )
    )

    # 4. compare: metrics, figures, an HTML page and an animation, in one run folder
    metrics = {name: _metrics(result) for name, result in results.items()}
    with RunFolder(args.out) as folder:
        write_json(
            folder / "metrics.json",
            {
                "controllers": metrics,
                "tuning": {
                    "start_cost": tuned.start_cost,
                    "cost": tuned.cost,
                    "history": tuned.history,
                },
                "training": {
                    t.name: {
                        **t.stats,
                        "perf_first": float(t.record.perf[0]),
                        "perf_last": float(t.record.perf[-1]),
                    }
                    for t in networks.values()
                },
                "duration": duration,
            },
            kind="walkthrough",
        )
        figures = []
        for name, make, caption in (
            ("path.png", plot_path, "Paths on the circle"),
            ("errors.png", plot_errors, "Speed and heading errors"),
            ("position_error.png", plot_position_error, "Position and cross-track errors"),
        ):
            save_figure(make(results), folder / name)
            figures.append((name, caption))
        for name in results:
            results[name].save(folder / f"{name}.npz")
        shown = {name: results[name] for name in ("pid_tuned", "nn")}
        animation = write_animation(shown, folder / "walkthrough.gif", fps=10, every=50)
        figures.append((animation.path.name, "The tuned PID and the network controller"))
        history = Table(
            ["generation", "best cost"],
            [[i, c] for i, c in enumerate(tuned.history)],
            "PID tuning: best ITAE cost per generation",
        )
        write_report(
            folder / "report.html",
            "agvtrack walk-through",
            [
                Section(
                    "Comparison",
                    [f"The paper's circle, {duration:g} s, ±{VOLTAGE_LIMIT:g} V, one seed."],
                    [metric_table(metrics, "controller", "Tracking metrics, member 0")],
                    figures,
                ),
                Section("Tuning", [], [history]),
            ],
        )
    log(f"wrote {args.out}/ (report.html, metrics.json, figures, walkthrough.gif)")
    print(f"{'controller':12s} {'heading RMSE [rad]':>19s} {'position RMSE [cm]':>19s}")
    for name, m in metrics.items():
        print(f"{name:12s} {m['heading_rmse']:19.4g} {100 * m['position_rmse']:19.3g}")
    return args.out


if __name__ == "__main__":
    main()
