"""``agvtrack robustness``: a Monte-Carlo robustness study, in-process or on a dask cluster."""

from __future__ import annotations

import math
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Any

from agvtrack.cli.app import app, console, friendly_errors, stdout
from agvtrack.cli.options import (
    Duration,
    Force,
    OutFolder,
    Scheduler,
    Trajectory,
    config_option,
    count_option,
    option,
    seed_option,
)
from agvtrack.defaults import VOLTAGE_LIMIT
from agvtrack.errors import ConfigError

__all__ = ["robustness_command", "parse_controllers", "open_client"]

DEFAULT_CONTROLLERS = "fopid,pid,kanayama"
#: Largest --samples and --chunk-size (perturbed plants of one study).
MAX_SAMPLES = 10_000_000


def parse_controllers(
    text: str | None, tables: dict[str, dict[str, Any]] | None
) -> dict[str, dict[str, Any]]:
    """Controller tables from ``--controllers a,b,c`` and the ``[controllers.*]`` of a config.

    A name without a table in the configuration gets ``{"name": name}``; with neither option
    nor tables the default is ``fopid,pid,kanayama``.

    Raises
    ------
    ConfigError
        For an empty or repeated label, or ``nn`` without its networks in the configuration.
    """
    from agvtrack.control import CONTROLLER_NAMES

    tables = tables or {}
    if text is None:
        if tables:
            return {label: {"name": label, **table} for label, table in tables.items()}
        text = DEFAULT_CONTROLLERS
    labels = [part.strip() for part in text.split(",")]
    if any(not label for label in labels) or len(set(labels)) != len(labels):
        raise ConfigError("--controllers", text, "comma-separated distinct controller names")
    out: dict[str, dict[str, Any]] = {}
    for label in labels:
        table = {"name": label, **tables.get(label, {})}
        if table["name"] not in CONTROLLER_NAMES:
            raise ConfigError(
                "--controllers",
                label,
                f"names among {list(CONTROLLER_NAMES)} "
                f"(or a controllers.{label} table in --config)",
            )
        if table["name"] == "nn" and not ("orientation" in table and "velocity" in table):
            raise ConfigError(
                "--controllers",
                label,
                f"{label} with its networks: orientation and velocity (network JSON files) in "
                f"the controllers.{label} table of --config",
            )
        out[label] = table
    return out


def open_client(scheduler: str, stack: ExitStack) -> tuple[Any, int]:
    """A dask client for ``--scheduler`` (``local-cluster:N`` or an address) and its threads.

    The client (and a local cluster) is closed when ``stack`` closes.

    Raises
    ------
    ConfigError
        If dask is not installed, ``N`` is not an integer >= 1, or the scheduler cannot be
        reached.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(
            "--scheduler",
            scheduler,
            "dask installed for distributed runs: pip install 'agvtrack[distributed]'",
        ) from None
    import logging

    # dask logs a lost connection as tracebacks on standard error; the study reports it in
    # one line (agvtrack.errors.DistributedError) instead
    for name in ["distributed", "tornado", *logging.root.manager.loggerDict]:
        if name.split(".")[0] in ("distributed", "tornado"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
    if scheduler.startswith("local-cluster"):
        _, _, count = scheduler.partition(":")
        try:
            workers = int(count) if count else 2
        except ValueError:
            workers = 0
        if workers < 1:
            raise ConfigError("--scheduler", scheduler, "local-cluster:N with an integer N >= 1")
        cluster = stack.enter_context(
            LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
        )
        client = stack.enter_context(Client(cluster, timeout="10s"))
    else:
        try:
            client = stack.enter_context(Client(scheduler, timeout="10s"))
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(
                "--scheduler",
                scheduler,
                f"a reachable dask scheduler (tcp://host:8786) or local-cluster:N ({exc})",
            ) from None
    threads = sum(client.nthreads().values()) or 1
    return client, threads


def _scaled(value: float | None, scale: float = 1.0) -> str:
    return "–" if value is None else f"{scale * value:.3g}"


@app.command("robustness")
@friendly_errors
def robustness_command(
    controllers: Annotated[
        str | None,
        option("Comma-separated controllers (fopid,pid,kanayama,nn); nn needs --config."),
    ] = None,
    samples: Annotated[
        int | None, count_option("Number of perturbed plants (default 200).", 1, MAX_SAMPLES)
    ] = None,
    seed: Annotated[int | None, seed_option("plants, offsets and noise")] = None,
    scheduler: Scheduler = None,
    chunk_size: Annotated[
        int | None,
        count_option("Members per simulation (default: spread over workers).", 1, MAX_SAMPLES),
    ] = None,
    trajectory: Trajectory = None,
    duration: Duration = None,
    voltage_limit: Annotated[
        float | None, option(f"Actuator limit \\[V] (default {VOLTAGE_LIMIT:g}).")
    ] = None,
    worker_timeout: Annotated[
        float,
        option(
            "With --scheduler: stop after this long without workers or scheduler \\[s]; "
            "finished chunks are kept and a rerun resumes."
        ),
    ] = 60.0,
    config: Annotated[
        Path | None, config_option("study configuration (see docs/robustness.md)")
    ] = None,
    out: OutFolder = Path("runs/robustness"),
    force: Force = False,
) -> None:
    """Run controllers on the same Monte-Carlo population of perturbed plants; write a report."""
    from agvtrack import _validate as check
    from agvtrack.experiments.robustness import check_study, load_study_config, run_study
    from agvtrack.progress import progress_bar, stage
    from agvtrack.trajectory import make_reference

    options = load_study_config(config) if config is not None else {}
    tables = parse_controllers(controllers, options.pop("controllers", None))
    overrides = {
        "samples": samples,
        "seed": seed,
        "chunk_size": chunk_size,
        "duration": duration,
        "voltage_limit": voltage_limit,
    }
    options |= {k: v for k, v in overrides.items() if v is not None}
    if trajectory is not None:
        options["reference"] = make_reference(trajectory)
    check.positive("--worker-timeout", worker_timeout, "s")
    from agvtrack.io import RunFolder

    run_folder = RunFolder(out, force=force, command="robustness")
    run_folder.check()  # an --out that may not be written is refused before a cluster starts

    cache_dir = out.parent / f".{out.name}.chunks"
    with ExitStack() as cluster:
        client = None
        if scheduler is not None:
            client, threads = open_client(scheduler, cluster)
            if options.get("chunk_size") is None:
                n = options.get("samples", 200)
                if isinstance(n, int) and n >= 1:
                    options["chunk_size"] = max(1, math.ceil(n / threads))
        # every option and configuration value is checked before the folder exists
        settings = check_study(tables, worker_timeout=worker_timeout, **options)
        from agvtrack.report.run_folders import write_robustness_run

        with run_folder as folder:
            with progress_bar(console=console, transient=True) as bar:
                task = bar.add_task("robustness chunks", total=0)

                def advance(done: int, total: int) -> None:
                    bar.update(task, completed=done, total=total)

                start = time.perf_counter()
                result = run_study(settings, client=client, progress=advance, cache_dir=cache_dir)
                wall_time = time.perf_counter() - start
            cluster.close()
            with stage("writing the report", console=console):
                write_robustness_run(folder, result, wall_time, scheduler)
    from agvtrack.experiments.robustness import ChunkCache

    ChunkCache(cache_dir).clear()
    for label in result.controllers:
        s = result.summary[label]
        position = {k: _scaled(v, 100.0) for k, v in s["position_rmse"].items()}
        stdout.print(
            f"[bold]{label:>10}[/]: position RMSE median {position['median']} cm "
            f"(p95 {position['p95']}, worst {position['worst']}), "
            f"heading RMSE median {_scaled(s['heading_rmse']['median'])} rad, "
            f"speed RMSE median {_scaled(s['speed_rmse']['median'])} m/s, "
            f"diverged {100 * s['share_diverged']:.1f} %"
        )
    stdout.print(f"report: {out}/report.html ({wall_time:.1f} s)")
