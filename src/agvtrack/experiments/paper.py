"""The paper's experiment end to end (``agvtrack reproduce``), and what goes beyond it.

Stages (each timed):

1. **teacher data** (Figure 5): the tuned FOPID (``FOPIDController.default(topology)``) in one
   batched simulation over several references, offsets and noise realisations
   (:func:`agvtrack.experiments.dataset.record_teacher`), held-out members as the test set;
2. **training**: orientation net 3-7-1 (tansig/purelin) and velocity net 3-10-1
   (purelin/tansig) by LM (``agvtrack.nn.train``, ``trainlm`` defaults, goal 1e-5);
3. **closed loop** on the paper's circle (Figure 6): FOPID, NN, NN with online LM, NN optimised
   by LM on closed-loop residuals, Kanayama, and the paper's printed weights;
4. **figures and report**: the paper's Figures 7–13 for our system, metrics, configuration,
   versions and wall times.

Everything is seeded by ``config.seed``; the same seed gives bit-identical metrics.

On Linux with a second core, independent stages run in forked child processes beside this one
(the online-LM runs while it trains the networks and runs the closed-loop LM); the results are
the same bits as in one process (see :func:`run_experiment`, ``parallel``).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import sys
import time as _time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack.config import (  # noqa: F401 - the reproduce schema, importable from here too
    QUICK_PRESET,
    ClosedLoopSettings,
    DataSettings,
    ExperimentConfig,
    OnlineSettings,
    TrainingSettings,
)
from agvtrack.control import make_controller
from agvtrack.control.fopid import FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.neural import NeuralController, OnlineLMSettings, OnlineNeuralController
from agvtrack.errors import ConfigError
from agvtrack.experiments.closed_loop import ClosedLoopProblem, optimize_closed_loop
from agvtrack.experiments.dataset import TeacherData, record_teacher
from agvtrack.nn import MLP, Division, MapMinMax, ProcessChain, Stop, TrainingRecord, train
from agvtrack.nn.paper_weights import orientation_net, velocity_net
from agvtrack.progress import TRAINING_FIELDS, progress_bar, training_callback
from agvtrack.sim import SimResult, simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

#: Metrics written per controller to metrics.json.
METRIC_KEYS = (
    "heading_rmse",
    "heading_iae",
    "speed_rmse",
    "speed_iae",
    "position_rmse",
    "position_final",
    "control_energy",
    "peak_voltage",
)
#: The paper's controllers and ours built from it, in table order.
CONTROLLERS = ("fopid", "nn", "nn_online", "nn_closed_loop", "kanayama", "paper_weights")
#: Position-aware trackers that can join the comparison (registry names, shipped gains/weights).
BASELINES = ("nn_tracker", "lqr", "pure_pursuit", "nmpc")
#: The networks: loop → (name, layer sizes, transfer functions) as in the paper.
EXTRA_FIELDS = {"extras", "undertrained_epochs"}
NETWORKS = {
    "heading": ("orientation", (3, 7, 1), ("tansig", "purelin")),
    "speed": ("velocity", (3, 10, 1), ("purelin", "tansig")),
}


@dataclass
class TrainedNetwork:
    """A trained network with its data and per-split statistics."""

    loop: str
    name: str
    net: MLP
    record: TrainingRecord
    X: np.ndarray
    Y: np.ndarray
    stats: dict[str, Any]


@dataclass
class ExperimentResult:
    """Everything :func:`run_experiment` produced."""

    config: ExperimentConfig
    data: TeacherData
    networks: dict[str, TrainedNetwork]
    results: dict[str, SimResult]
    controllers: dict[str, Any]
    metrics: dict[str, Any]
    timings: dict[str, float]
    online_log: dict[str, np.ndarray]
    closed_loop: dict[str, Any]
    paper_weights: dict[str, MLP]
    extra: dict[str, Any] = field(default_factory=dict)


def _noop(message: str) -> None:
    pass


# --------------------------------------------------------------------------- child processes
def _second_core() -> bool:
    """Whether a forked child can run beside this process on another core (Linux only)."""
    if not sys.platform.startswith("linux"):
        return False
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (cores or 1) > 1


def _kernels_fork_safe() -> bool:
    """Whether a child forked now may call numba's parallel kernels.

    numba's OpenMP layer ends a child forked from a process that has already started it, so
    only a process that has not yet run a parallel kernel (nor asked numba for its thread
    count) may hand kernel runs to a child.
    """
    from numba.np.ufunc import parallel

    return not getattr(parallel, "_is_initialized", True)


class _Forked:
    """``task()`` run in a forked child process while this one goes on; :meth:`result` waits.

    The child inherits this process's memory (nothing is sent to it) and sends back the
    pickled return value, or the exception it raised, through a pipe (never written to disk).
    The task may call numba's parallel kernels only if this process has not started their
    OpenMP layer (:func:`_kernels_fork_safe`): it ends a child forked from a process that did.
    With ``fork=False`` the task runs here, at once.

    Parameters
    ----------
    task : callable
        Takes no arguments; its return value must pickle.
    what : str
        What the task does, for error messages.
    fork : bool
    """

    def __init__(self, task: Callable[[], Any], what: str, fork: bool) -> None:
        self.what = what
        self._pid: int | None = None
        self._value: Any = None
        if not fork:
            self._value = task()
            return
        # numba loaded before the fork, so that the child takes compiled names of its own
        # (agvtrack.sim.simulate.numba_names_of_its_own, run in every forked child)
        import numba.core.bytecode  # noqa: F401

        read, write = os.pipe()
        with warnings.catch_warnings():
            # Python >= 3.12 warns about forking a process with threads (numba's and BLAS's
            # idle pools); the child calls no OpenMP kernel and takes no lock they could hold.
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
        if pid == 0:  # the child: never returns into the caller's frames
            code = 1
            try:
                os.close(read)
                try:
                    payload = pickle.dumps(("value", task()))
                except BaseException as exc:  # sent to the parent, which raises it again
                    text = traceback.format_exc()
                    # class, args and attributes: an exception whose __init__ takes other
                    # arguments than its args (ConfigError) does not survive pickle itself
                    try:
                        payload = pickle.dumps(("error", type(exc), exc.args, vars(exc), text))
                    except Exception:
                        payload = pickle.dumps(("error", None, (), {}, text))
                with os.fdopen(write, "wb") as pipe:
                    pipe.write(payload)
                code = 0
            finally:
                os._exit(code)
        os.close(write)
        self._pid, self._read = pid, read

    def result(self) -> Any:
        """The task's return value; its exception, raised here, if it raised one.

        Raises
        ------
        RuntimeError
            If the child ended without sending a result (killed, say).
        """
        if self._pid is None:
            return self._value
        try:
            with os.fdopen(self._read, "rb") as pipe:
                data = pipe.read()
            status = os.waitpid(self._pid, 0)[1]
        except BaseException:  # Ctrl-C while waiting: stop the child, leave no zombie
            self.cancel()
            raise
        self._pid = None
        try:
            payload = pickle.loads(data) if data else None
        except Exception:
            payload = None
        if payload is None:
            code = os.waitstatus_to_exitcode(status)
            how = f"killed by signal {-code}" if code < 0 else f"exit status {code}"
            raise RuntimeError(f"the process running {self.what} ended without a result ({how})")
        if payload[0] == "value":
            return payload[1]
        _, kind, args, state, text = payload
        try:
            exc = kind.__new__(kind, *args)
            exc.args = args
            exc.__dict__.update(state)
        except Exception:
            raise RuntimeError(f"{self.what} failed in its process:\n{text}") from None
        exc.add_note(f"(raised by {self.what}, in a child process:)\n{text}")
        raise exc

    def cancel(self) -> None:
        """Stop the child if it still runs (no-op otherwise)."""
        if self._pid is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(self._pid, signal.SIGTERM)
        os.waitpid(self._pid, 0)
        os.close(self._read)
        self._pid = None


# --------------------------------------------------------------------------- stages
def train_network(
    data: TeacherData,
    loop: str,
    config: ExperimentConfig,
    seed: int,
    epochs: int | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> TrainedNetwork:
    """Train one of the paper's networks on the teacher data of ``loop`` by LM.

    ``epochs`` overrides ``config.training.epochs`` (for the under-trained online start);
    ``progress`` is called with every epoch's record row (see :func:`agvtrack.nn.train`).
    """
    name, sizes, transfer = NETWORKS[loop]
    x, y, indices = data.split_indices(loop, config.data.stride, config.data.val_ratio, config.seed)
    net = MLP(sizes, transfer, seed=seed)
    net.configure(x, y)
    span = getattr(config.training, f"{name}_output_range")
    if span != 1.0:
        # Output mapminmax onto [-span, span] instead of [-1, 1] (see docs/experiment.md).
        steps = list(net.output_chain.steps)
        before = ProcessChain(steps[:-1], 1).apply(y[:, None]) if len(steps) > 1 else y[:, None]
        steps[-1] = MapMinMax.fit(before, -span, span)
        net.output_chain = ProcessChain(steps, 1)
        net.init_weights()
    trained, record = train(
        net,
        x,
        y,
        "lm",
        stop=Stop(
            epochs=config.training.epochs if epochs is None else epochs,
            goal=config.training.goal,
            max_fail=config.training.max_fail,
        ),
        division=Division(method="index", indices=indices),
        configure=False,
        progress=progress,
    )
    from agvtrack.report.training_plots import regression_stats

    out = trained(x)[:, 0]
    stats: dict[str, Any] = {}
    for split, idx in zip(("train", "val", "test"), indices, strict=True):
        err = y[idx] - out[idx]
        stats[f"mse_{split}"] = float(np.mean(err * err))
        stats[f"mse_{split}_normalized"] = float(trained.performance(x[idx], y[idx], "standard"))
        stats[f"r_{split}"] = regression_stats(y[idx], out[idx])[0]
    stats["epochs"] = int(record.num_epochs)
    stats["best_epoch"] = int(record.best_epoch)
    stats["stop"] = record.stop
    stats["samples"] = {
        s: int(len(i)) for s, i in zip(("train", "val", "test"), indices, strict=True)
    }
    return TrainedNetwork(loop, name, trained, record, x, y, stats)


def _mapminmax_of(x: np.ndarray) -> MapMinMax:
    return MapMinMax.fit(np.atleast_2d(x.T).T)


def paper_networks(networks: dict[str, TrainedNetwork]) -> dict[str, MLP]:
    """The paper's printed networks with ``mapminmax`` settings fitted to OUR teacher data.

    The paper gives no settings; these are the ones MATLAB's ``fitnet`` would have used had it
    been trained on our data (inputs and targets mapped onto [-1, 1]).
    """
    out = {}
    for loop, build in (("heading", orientation_net), ("speed", velocity_net)):
        tn = networks[loop]
        out[loop] = build(
            input_settings=_mapminmax_of(tn.X), output_settings=_mapminmax_of(tn.Y[:, None])
        )
    return out


def _metrics_of(result: SimResult) -> dict[str, Any]:
    m = result.metrics()
    out = {k: float(m[k][0]) for k in METRIC_KEYS}
    out["diverged"] = bool(result.diverged[0])
    return out


def run_experiment(
    config: ExperimentConfig,
    *,
    progress: bool = False,
    log: Callable[[str], None] = _noop,
    parallel: bool | None = None,
    after_training: Callable[[dict[str, TrainedNetwork]], None] | None = None,
) -> ExperimentResult:
    """Run every stage of the experiment (no files written here; see :func:`write_outputs`).

    Parameters
    ----------
    config : ExperimentConfig
    progress : bool
        Show progress bars (training, and the runs made in this process).
    log : callable
        Called with a line at the end of each stage.
    parallel : bool, optional
        Run stages in forked child processes beside this one: the controllers that need no
        teacher data (FOPID, Kanayama, the baselines) beside the teacher's run, if this process
        has not yet started numba's OpenMP layer (:func:`_kernels_fork_safe`); the
        under-trained networks' training and ``nn_online_undertrained`` beside the training;
        ``nn_online`` and (with ``config.online.extras``) ``nn_online_error`` beside the other
        runs and the closed-loop LM. ``None`` (default): when a second core is free, on Linux;
        ``False``: every stage here, one after the other. Same bits either way. Each stage's
        wall time in ``timings`` is measured in the process that ran it (they overlap);
        ``wait_online`` is how long this process waited for the children.
    after_training : callable, optional
        Called here as ``after_training(networks)`` once both networks are trained, before the
        other stages go on (it should return at once: :func:`reproduce` starts drawing their
        figures in a child process with it).

    Raises
    ------
    ConfigError
        If ``parallel`` is not a bool or None, or True where processes cannot be forked.
    """
    if parallel is not None and not isinstance(parallel, bool):
        raise ConfigError("parallel", parallel, "True, False or None (on a free second core)")
    if parallel and not hasattr(os, "fork"):
        raise ConfigError("parallel", parallel, "False or None: this system cannot fork")
    fork = _second_core() if parallel is None else parallel
    timings: dict[str, float] = {}
    vehicle = Vehicle()
    limit = config.voltage_limit
    topology = config.topology
    reference = Circle(duration=config.duration)
    common = dict(features=config.features, topology=topology, voltage_limit=limit)

    def teacher() -> FOPIDController:
        return FOPIDController.default(topology, voltage_limit=limit)

    def online(heading: MLP, speed: MLP, **changes: Any) -> OnlineNeuralController:
        settings = config.online.model_dump(exclude=EXTRA_FIELDS) | changes
        return OnlineNeuralController(
            heading, speed, teacher(), OnlineLMSettings(**settings), **common
        )

    def run(controller: Any, bar: bool = progress) -> SimResult:
        return simulate(
            vehicle,
            controller,
            reference,
            dt=config.dt,
            voltage_limit=limit,
            on_divergence="flag",
            progress=bar,
        )

    def run_all(controllers: dict[str, Any], bar: bool) -> dict[str, tuple[Any, ...]]:
        # name -> (controller, result, wall time [s])
        out = {}
        for name, controller in controllers.items():
            start = _time.perf_counter()
            result = run(controller, bar)
            out[name] = (controller, result, _time.perf_counter() - start)
        return out

    def adapt(controllers: dict[str, OnlineNeuralController]) -> dict[str, tuple[Any, ...]]:
        # no progress bar in a child process: it would draw over this one's
        return run_all(controllers, progress and not fork)

    def beside(task: Callable[[], Any], what: str, forked: bool = True) -> _Forked:
        child = _Forked(task, what, fork and forked)
        children.callback(child.cancel)
        return child

    def undertrained() -> tuple[dict[str, MLP], float, dict[str, tuple[Any, ...]]]:
        start = _time.perf_counter()
        ep = config.online.undertrained_epochs
        nets = {
            loop: train_network(data, loop, config, seed=config.seed * 2 + i, epochs=ep).net
            for i, loop in enumerate(("heading", "speed"))
        }
        seconds = _time.perf_counter() - start
        return (
            nets,
            seconds,
            adapt({"nn_online_undertrained": online(nets["heading"], nets["speed"])}),
        )

    # The controllers that need no teacher data run first, beside the teacher's run, in a
    # child if this process has not started numba's OpenMP layer (the teacher's run and the
    # training use no parallel kernel).
    controllers: dict[str, Any] = {
        "fopid": teacher(),
        "kanayama": KanayamaController(vehicle.params, voltage_limit=limit),
    }
    for name in config.baselines:
        controllers[name] = make_controller({"name": name, "voltage_limit": limit}, vehicle.params)
    with contextlib.ExitStack() as children:
        kernels = fork and _kernels_fork_safe()
        first_child = beside(
            lambda: run_all(controllers, progress and not kernels),
            "the runs " + ", ".join(controllers),
            forked=kernels,
        )
        start = _time.perf_counter()
        data = record_teacher(
            FOPIDController.default(topology),
            vehicle,
            features=config.features,
            duration=config.data.duration,
            members_per_reference=config.data.members_per_reference,
            test_per_reference=config.data.test_per_reference,
            offset_scale=config.data.offset_scale,
            measurement_noise=config.data.measurement_noise,
            seed=config.seed,
            dt=config.dt,
        )
        timings["teacher_data"] = _time.perf_counter() - start
        log(f"teacher data: {data.info['members']} members × {config.data.duration:g} s")

        if config.online.extras:
            under_child = beside(undertrained, "the under-trained networks' training and run")

        networks = {}
        for i, loop in enumerate(("heading", "speed")):
            start = _time.perf_counter()
            name = NETWORKS[loop][0]
            with progress_bar(*TRAINING_FIELDS, transient=True, disable=not progress) as bar:
                task = bar.add_task(
                    f"training the {name} net",
                    total=config.training.epochs,
                    **dict.fromkeys(TRAINING_FIELDS, "-"),
                )
                networks[loop] = train_network(
                    data,
                    loop,
                    config,
                    seed=config.seed * 2 + i,
                    progress=training_callback(bar, task),
                )
            timings[f"train_{NETWORKS[loop][0]}"] = _time.perf_counter() - start
            s = networks[loop].stats
            log(
                f"{NETWORKS[loop][0]} net: {s['stop']} after {s['epochs']} epochs, "
                f"MSE train {s['mse_train']:.3g}, test {s['mse_test']:.3g} V²"
            )

        if after_training is not None:
            after_training(networks)
        heading, speed = networks["heading"].net, networks["speed"].net
        adapting = {"nn_online": online(heading, speed)}
        if config.online.extras:
            adapting["nn_online_error"] = online(heading, speed, target="error")
        online_child = beside(lambda: adapt(adapting), "the online runs " + ", ".join(adapting))

        nn = NeuralController(heading, speed, **common)
        controllers["nn"] = nn
        controllers["nn_online"] = adapting["nn_online"]
        paper = paper_networks(networks)
        controllers["paper_weights"] = NeuralController(
            paper["heading"], paper["speed"], name="paper_weights", **common
        )

        results: dict[str, SimResult] = {}
        for name in ("nn", "paper_weights"):
            start = _time.perf_counter()
            results[name] = run(controllers[name])
            timings[f"run_{name}"] = _time.perf_counter() - start
        start = _time.perf_counter()
        for name, (controller, result, seconds) in first_child.result().items():
            controllers[name], results[name], timings[f"run_{name}"] = controller, result, seconds
        waited = _time.perf_counter() - start

        extras: dict[str, Any] = {}
        if config.online.extras:
            start = _time.perf_counter()
            under, extras_time, adapted = under_child.result()
            waited += _time.perf_counter() - start
            start = _time.perf_counter()
            extras["nn_undertrained"] = _metrics_of(
                run(NeuralController(under["heading"], under["speed"], **common))
            )
            extras_time += _time.perf_counter() - start

        closed: dict[str, Any] = {"enabled": config.closed_loop.enabled}
        theta = nn.get_params()
        if config.closed_loop.enabled:
            cl = config.closed_loop
            scale = {"heading": 1.0, "speed": 1.0, "position": 1.0}
            if cl.normalize:
                teacher_metrics = results["fopid"].metrics()
                scale = {k: 1.0 / float(teacher_metrics[f"{k}_rmse"][0]) for k in scale}
            closed["weights"] = {k: getattr(cl, f"{k}_weight") * v for k, v in scale.items()}
            problem = ClosedLoopProblem(
                NeuralController(heading, speed, **common),
                vehicle,
                reference,
                duration=cl.duration or config.duration,
                subsample=cl.subsample,
                heading_weight=closed["weights"]["heading"],
                speed_weight=closed["weights"]["speed"],
                position_weight=closed["weights"]["position"],
                voltage_limit=limit,
                fd_step=cl.fd_step,
                dt=config.dt,
            )
            start = _time.perf_counter()

            def report(it: Any) -> None:
                log(f"closed-loop LM iteration {it.nit}: cost {it.cost:.6g}")

            outcome = optimize_closed_loop(
                problem, theta, iterations=cl.iterations, max_nfev=cl.max_nfev, callback=report
            )
            timings["closed_loop_lm"] = _time.perf_counter() - start
            theta = outcome.theta
            closed.update(
                cost=outcome.cost.tolist(),
                iterations=outcome.nit,
                nfev=outcome.nfev,
                message=outcome.message,
                simulations=outcome.n_sims,
                simulated_members=outcome.n_members,
                diverged_members=outcome.n_diverged,
                n_params=int(theta.size),
            )
        controllers["nn_closed_loop"] = nn.with_params(theta, name="nn_closed_loop")
        start = _time.perf_counter()
        results["nn_closed_loop"] = run(controllers["nn_closed_loop"])
        timings["run_nn_closed_loop"] = _time.perf_counter() - start

        start = _time.perf_counter()
        adapted = online_child.result() | (adapted if config.online.extras else {})
        timings["wait_online"] = waited + _time.perf_counter() - start

    controllers["nn_online"], results["nn_online"], timings["run_nn_online"] = adapted.pop(
        "nn_online"
    )
    online_log = controllers["nn_online"].log_arrays()
    if config.online.extras:
        for name in ("nn_online_undertrained", "nn_online_error"):
            controller, result, seconds = adapted[name]
            extras[name] = _metrics_of(result)
            extras[name]["online"] = _online_summary(controller.log_arrays())
            extras_time += seconds
        extras["undertrained_epochs"] = config.online.undertrained_epochs
        timings["online_extras"] = extras_time
    results = {name: results[name] for name in (*CONTROLLERS, *config.baselines)}

    metrics: dict[str, Any] = {
        "controllers": {name: _metrics_of(result) for name, result in results.items()},
        "training": {NETWORKS[loop][0]: networks[loop].stats for loop in ("heading", "speed")},
        "training_units": "MSE in original target units (V^2), as MATLAB mse with "
        "normalization 'none'; *_normalized: on the mapminmax-processed targets",
        "online": _online_summary(online_log),
        "extras": extras,
        "closed_loop": closed,
        "reference": {"name": "circle", "duration": config.duration},
        "seed": config.seed,
    }
    return ExperimentResult(
        config=config,
        data=data,
        networks=networks,
        results=results,
        controllers=controllers,
        metrics=metrics,
        timings=timings,
        online_log=online_log,
        closed_loop=closed,
        paper_weights=paper,
    )


def _online_summary(log: dict[str, np.ndarray]) -> dict[str, Any]:
    out: dict[str, Any] = {"updates": int(len(log.get("t", [])))}
    for loop in ("heading", "speed"):
        if out["updates"] == 0:
            continue
        acc = log[f"{loop}_accepted"][:, 0]
        out[loop] = {
            "accepted_fraction": float(acc.mean()),
            "window_mse_first": float(log[f"{loop}_mse_before"][0, 0]),
            "window_mse_last": float(log[f"{loop}_mse_after"][-1, 0]),
            "window_mse_median": float(np.median(log[f"{loop}_mse_after"][:, 0])),
        }
    return out


# --------------------------------------------------------------------------- outputs
def write_outputs(
    result: ExperimentResult, folder: Path, *, network_figures: Any = None
) -> dict[str, float]:
    """Write the run folder (see :func:`agvtrack.report.reproduce.write_outputs`)."""
    from agvtrack.report.reproduce import write_outputs as write_run_folder

    return write_run_folder(result, folder, network_figures=network_figures)


def reproduce(
    out: str | Path,
    config: ExperimentConfig,
    *,
    progress: bool = False,
    log: Callable[[str], None] = _noop,
    force: bool = False,
) -> ExperimentResult:
    """Run the experiment and write ``out`` (complete, or marked failed) via RunFolder.

    ``force`` replaces an earlier agvtrack run folder at ``out`` (see :class:`RunFolder`).
    """
    from agvtrack.io import RunFolder, write_json

    start = _time.perf_counter()
    from agvtrack.report.reproduce import start_network_figures

    with RunFolder(out, force=force, command="reproduce") as folder, contextlib.ExitStack() as job:
        # the training figures are drawn in a child process from the end of the training on
        figures = []

        def draw(networks: dict[str, TrainedNetwork]) -> None:
            figures.append(start_network_figures(networks, folder))
            job.callback(figures[0].stop)  # an error or Ctrl-C before the wait: stop it

        result = run_experiment(config, progress=progress, log=log, after_training=draw)
        result.timings.update(write_outputs(result, folder, network_figures=figures[0]))
        result.timings["total"] = _time.perf_counter() - start
        ms = result.online_log.get("wall_ms")
        payload = {"seconds": result.timings}
        if ms is not None and len(ms):
            payload["online_update_ms"] = {
                "median": float(np.median(ms)),
                "mean": float(np.mean(ms)),
                "max": float(np.max(ms)),
            }
        write_json(folder / "timings.json", payload, kind="timings")
    return result
