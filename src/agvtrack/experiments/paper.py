"""The paper's experiment end to end (``agvtrack reproduce``), and what goes beyond it.

Stages (each timed):

1. **teacher data** (Figure 5): the tuned FOPID (``FOPIDController.default(topology)``) in one
   batched simulation over several references, offsets and noise realisations
   (:func:`agvtrack.experiments.dataset.record_teacher`), held-out members as the test set;
2. **training**: orientation net 3-7-1 (tansig/purelin) and velocity net 3-10-1
   (purelin/tansig) by LM (``agvtrack.nn.train``, ``trainlm`` defaults, goal 1e-5);
3. **closed loop** on the paper's circle (Figure 6): FOPID, NN, NN with online LM, NN optimised
   by LM on closed-loop residuals, Kanayama, and the paper's printed weights;
4. **metrics** of every run (:func:`experiment_metrics`); the figures and the report are the
   application's (:mod:`agvtrack.app.reproduce`, ``agvtrack reproduce``).

Each stage is a function with typed inputs and outputs (:class:`ExperimentSetup`,
:class:`ControllerRun`, :class:`TrainingOutcome`, :class:`UndertrainedOutcome`,
:class:`ClosedLoopOutcome`); :func:`run_experiment` schedules them. Everything is seeded by
``config.seed``; the same seed gives bit-identical metrics.

With a second core, independent stages run in worker processes beside this one
(:mod:`agvtrack.workers`: the online-LM runs while this one trains the networks and runs the
closed-loop LM); the results are the same bits as in one process (see :func:`run_experiment`,
``parallel``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from agvtrack import workers
from agvtrack._validate import release_free_memory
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
from agvtrack.progress import TRAINING_FIELDS, progress_bar, stage, training_callback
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
EXTRA_FIELDS = OnlineSettings.EXTRA_FIELDS
NETWORKS = {
    "heading": ("orientation", (3, 7, 1), ("tansig", "purelin")),
    "speed": ("velocity", (3, 10, 1), ("purelin", "tansig")),
}

#: Members of the closed-loop LM's Jacobian (1 + n_params = 88) simulated at once: six runs of
#: 14-15 members instead of one hold a sixth of the time series (the same residuals, bit for bit).
CLOSED_LOOP_MEMBERS_PER_RUN = 16

T = TypeVar("T")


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


def train_network(
    data: TeacherData,
    loop: str,
    config: ExperimentConfig,
    seed: int,
    epochs: int | None = None,
    progress: Callable[[dict[str, Any]], None] | None = None,
    stride: int | None = None,
) -> TrainedNetwork:
    """Train one of the paper's networks on the teacher data of ``loop`` by LM.

    ``epochs`` overrides ``config.training.epochs`` (for the under-trained online start);
    ``progress`` is called with every epoch's record row (see :func:`agvtrack.nn.train`);
    ``stride`` overrides ``config.data.stride`` (1 for data already subsampled by
    :func:`training_samples`).
    """
    name, sizes, transfer = NETWORKS[loop]
    every = config.data.stride if stride is None else stride
    x, y, indices = data.split_indices(loop, every, config.data.val_ratio, config.seed)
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
    out = trained(x)[:, 0]
    stats: dict[str, Any] = {}
    for split, idx in zip(("train", "val", "test"), indices, strict=True):
        err = y[idx] - out[idx]
        stats[f"mse_{split}"] = float(np.mean(err * err))
        stats[f"mse_{split}_normalized"] = float(trained.performance(x[idx], y[idx], "standard"))
        stats[f"r_{split}"] = _correlation(y[idx], out[idx])
    stats["epochs"] = int(record.num_epochs)
    stats["best_epoch"] = int(record.best_epoch)
    stats["stop"] = record.stop
    stats["samples"] = {
        s: int(len(i)) for s, i in zip(("train", "val", "test"), indices, strict=True)
    }
    return TrainedNetwork(loop, name, trained, record, x, y, stats)


def training_samples(data: TeacherData, stride: int) -> TeacherData:
    """The part of ``data`` the networks are trained on: every ``stride``-th sample of the
    features, targets and times, as compact copies, and no loop errors.

    :func:`train_network` with ``stride=1`` on it trains on the same numbers as with ``stride``
    on ``data`` (the same bits), from ``1/stride`` of the memory: this is what is sent to the
    worker process that trains the under-trained networks (see :func:`run_experiment`).
    """
    return dataclasses.replace(
        data,
        features={k: np.ascontiguousarray(v[:, ::stride]) for k, v in data.features.items()},
        targets={k: np.ascontiguousarray(v[:, ::stride]) for k, v in data.targets.items()},
        errors={},
        t=np.ascontiguousarray(data.t[::stride]),
    )


def _correlation(targets: np.ndarray, outputs: np.ndarray) -> float:
    """Pearson's R of outputs and targets (dimensionless), NaN when either side is constant.

    The R of :func:`agvtrack.report.training_plots.regression_stats` (the figures' "R" label),
    computed here so that the experiment does not depend on the report.
    """
    t, y = np.ravel(targets).astype(float), np.ravel(outputs).astype(float)
    if t.size == 0:
        raise ValueError("targets: got no values; expected at least one")
    if t.size < 2 or np.ptp(t) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(np.corrcoef(t, y)[0, 1])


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


# --------------------------------------------------------------------------- the stages' types
@dataclass(frozen=True)
class ExperimentSetup:
    """What every stage shares: the configuration, the plant and the paper's circle."""

    config: ExperimentConfig
    vehicle: Vehicle
    reference: Circle

    @classmethod
    def of(cls, config: ExperimentConfig) -> ExperimentSetup:
        """The setup of ``config``: the default vehicle and a circle of ``config.duration``."""
        return cls(config, Vehicle(), Circle(duration=config.duration))

    @property
    def common(self) -> dict[str, Any]:
        """The keywords every neural controller of the experiment takes."""
        c = self.config
        return {"features": c.features, "topology": c.topology, "voltage_limit": c.voltage_limit}

    def teacher(self) -> FOPIDController:
        """The tuned FOPID with the experiment's voltage limit."""
        return FOPIDController.default(
            self.config.topology, voltage_limit=self.config.voltage_limit
        )

    def neural(self, heading: MLP, speed: MLP, **changes: Any) -> NeuralController:
        """The two networks as a controller (``changes``: ``name=...``)."""
        return NeuralController(heading, speed, **self.common, **changes)

    def online(self, heading: MLP, speed: MLP, **changes: Any) -> OnlineNeuralController:
        """The two networks adapted online by LM (``changes`` override ``config.online``)."""
        settings = self.config.online.model_dump(exclude=EXTRA_FIELDS) | changes
        return OnlineNeuralController(
            heading, speed, self.teacher(), OnlineLMSettings(**settings), **self.common
        )

    def run(self, controller: Any, progress: bool = False) -> SimResult:
        """``controller`` on the circle (divergence flagged, not raised)."""
        return simulate(
            self.vehicle,
            controller,
            self.reference,
            dt=self.config.dt,
            voltage_limit=self.config.voltage_limit,
            on_divergence="flag",
            progress=progress,
        )


@dataclass
class ControllerRun:
    """One controller's run on the circle: the controller as it ended (an online one has
    adapted), its result and the run's wall time [s]."""

    controller: Any
    result: SimResult
    seconds: float


@dataclass
class TrainingOutcome:
    """Both trained networks, by loop (``"heading"``, ``"speed"``), and their training's wall
    times [s] by timing key (``train_orientation``, ``train_velocity``)."""

    networks: dict[str, TrainedNetwork]
    timings: dict[str, float]


@dataclass
class UndertrainedOutcome:
    """The networks trained for ``config.online.undertrained_epochs`` only, their training's
    wall time [s] and the online run that starts from them (``nn_online_undertrained``)."""

    nets: dict[str, MLP]
    seconds: float
    runs: dict[str, ControllerRun]


@dataclass
class ClosedLoopOutcome:
    """The closed-loop LM's parameters, its summary for metrics.json and its wall time [s]
    (None when it is disabled and ``theta`` are the trained networks' own)."""

    theta: np.ndarray
    summary: dict[str, Any]
    seconds: float | None


# --------------------------------------------------------------------------- stages
def run_controllers(
    setup: ExperimentSetup, controllers: dict[str, Any], progress: bool = False
) -> dict[str, ControllerRun]:
    """Run each of ``controllers`` on the circle, one after the other."""
    out = {}
    for name, controller in controllers.items():
        start = _time.perf_counter()
        result = setup.run(controller, progress)
        out[name] = ControllerRun(controller, result, _time.perf_counter() - start)
    return out


def teacher_controllers(setup: ExperimentSetup) -> dict[str, Any]:
    """The controllers that need no teacher data: FOPID, Kanayama and ``config.baselines``."""
    limit = setup.config.voltage_limit
    controllers: dict[str, Any] = {
        "fopid": setup.teacher(),
        "kanayama": KanayamaController(setup.vehicle.params, voltage_limit=limit),
    }
    for name in setup.config.baselines:
        spec = {"name": name, "voltage_limit": limit}
        controllers[name] = make_controller(spec, setup.vehicle.params)
    return controllers


def teacher_data(setup: ExperimentSetup, progress: bool = False) -> TeacherData:
    """Stage 1: the tuned FOPID's batched run over references, offsets and noise (with a
    progress bar if ``progress``)."""
    config = setup.config
    return record_teacher(
        FOPIDController.default(config.topology),
        setup.vehicle,
        features=config.features,
        duration=config.data.duration,
        members_per_reference=config.data.members_per_reference,
        test_per_reference=config.data.test_per_reference,
        offset_scale=config.data.offset_scale,
        measurement_noise=config.data.measurement_noise,
        seed=config.seed,
        dt=config.dt,
        progress=progress,
    )


def train_networks(
    data: TeacherData,
    config: ExperimentConfig,
    *,
    progress: bool = False,
    log: Callable[[str], None] = _noop,
) -> TrainingOutcome:
    """Stage 2: both networks trained by LM on ``data`` (a progress bar each)."""
    networks: dict[str, TrainedNetwork] = {}
    timings: dict[str, float] = {}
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
                data, loop, config, seed=config.seed * 2 + i, progress=training_callback(bar, task)
            )
        timings[f"train_{name}"] = _time.perf_counter() - start
        s = networks[loop].stats
        log(
            f"{name} net: {s['stop']} after {s['epochs']} epochs, "
            f"MSE train {s['mse_train']:.3g}, test {s['mse_test']:.3g} V²"
        )
    return TrainingOutcome(networks, timings)


def undertrained_online(
    setup: ExperimentSetup, data: TeacherData, progress: bool = False, stride: int | None = None
) -> UndertrainedOutcome:
    """The online LM from networks trained for ``config.online.undertrained_epochs`` only
    (``stride`` as for :func:`train_network`)."""
    config = setup.config
    start = _time.perf_counter()
    nets = {
        loop: train_network(
            data,
            loop,
            config,
            seed=config.seed * 2 + i,
            epochs=config.online.undertrained_epochs,
            stride=stride,
        ).net
        for i, loop in enumerate(("heading", "speed"))
    }
    seconds = _time.perf_counter() - start
    adapting = {"nn_online_undertrained": setup.online(nets["heading"], nets["speed"])}
    return UndertrainedOutcome(nets, seconds, run_controllers(setup, adapting, progress))


def closed_loop_lm(
    setup: ExperimentSetup,
    heading: MLP,
    speed: MLP,
    teacher_result: SimResult,
    log: Callable[[str], None] = _noop,
) -> ClosedLoopOutcome:
    """Stage 3b: the trained networks optimised by LM on closed-loop residuals (if enabled).

    With ``closed_loop.normalize`` each residual is weighted by one over the teacher's RMSE of
    it (``teacher_result``), so that the three are of one size.
    """
    cl = setup.config.closed_loop
    summary: dict[str, Any] = {"enabled": cl.enabled}
    nn = setup.neural(heading, speed)
    theta = nn.get_params()
    if not cl.enabled:
        return ClosedLoopOutcome(theta, summary, None)
    scale = {"heading": 1.0, "speed": 1.0, "position": 1.0}
    if cl.normalize:
        teacher_metrics = teacher_result.metrics()
        scale = {k: 1.0 / float(teacher_metrics[f"{k}_rmse"][0]) for k in scale}
    summary["weights"] = {k: getattr(cl, f"{k}_weight") * v for k, v in scale.items()}
    problem = ClosedLoopProblem(
        nn,
        setup.vehicle,
        setup.reference,
        duration=cl.duration or setup.config.duration,
        subsample=cl.subsample,
        heading_weight=summary["weights"]["heading"],
        speed_weight=summary["weights"]["speed"],
        position_weight=summary["weights"]["position"],
        voltage_limit=setup.config.voltage_limit,
        fd_step=cl.fd_step,
        dt=setup.config.dt,
        members_per_run=CLOSED_LOOP_MEMBERS_PER_RUN,
    )
    start = _time.perf_counter()

    def report(it: Any) -> None:
        release_free_memory()  # the iteration's simulations' temporaries
        log(f"closed-loop LM iteration {it.nit}: cost {it.cost:.6g}")

    outcome = optimize_closed_loop(
        problem, theta, iterations=cl.iterations, max_nfev=cl.max_nfev, callback=report
    )
    seconds = _time.perf_counter() - start
    summary.update(
        cost=outcome.cost.tolist(),
        iterations=outcome.nit,
        nfev=outcome.nfev,
        message=outcome.message,
        simulations=outcome.n_sims,
        simulated_members=outcome.n_members,
        diverged_members=outcome.n_diverged,
        n_params=int(outcome.theta.size),
    )
    return ClosedLoopOutcome(outcome.theta, summary, seconds)


def online_extras(
    setup: ExperimentSetup, under: UndertrainedOutcome, runs: dict[str, ControllerRun]
) -> tuple[dict[str, Any], float]:
    """The metrics of the online LM's variants and the wall time [s] they took: ``runs`` has
    ``nn_undertrained`` (the under-trained networks, fixed), ``nn_online_undertrained`` (the
    online LM from them) and ``nn_online_error`` (the online LM on error targets)."""
    extras: dict[str, Any] = {"nn_undertrained": _metrics_of(runs["nn_undertrained"].result)}
    seconds = under.seconds + runs["nn_undertrained"].seconds
    for name in ("nn_online_undertrained", "nn_online_error"):
        run = runs[name]
        extras[name] = _metrics_of(run.result)
        extras[name]["online"] = _online_summary(run.controller.log_arrays())
        seconds += run.seconds
    extras["undertrained_epochs"] = setup.config.online.undertrained_epochs
    return extras, seconds


def experiment_metrics(
    setup: ExperimentSetup,
    results: dict[str, SimResult],
    networks: dict[str, TrainedNetwork],
    online_log: dict[str, np.ndarray],
    extras: dict[str, Any],
    closed: dict[str, Any],
) -> dict[str, Any]:
    """Stage 4a: what metrics.json holds."""
    return {
        "controllers": {name: _metrics_of(result) for name, result in results.items()},
        "training": {NETWORKS[loop][0]: networks[loop].stats for loop in ("heading", "speed")},
        "training_units": "MSE in original target units (V^2), as MATLAB mse with "
        "normalization 'none'; *_normalized: on the mapminmax-processed targets",
        "online": _online_summary(online_log),
        "extras": extras,
        "closed_loop": closed,
        "reference": {"name": "circle", "duration": setup.config.duration},
        "seed": setup.config.seed,
    }


def _record(
    runs: dict[str, ControllerRun], controllers: dict[str, Any], timings: dict[str, float]
) -> dict[str, SimResult]:
    """Each run's controller into ``controllers``, its wall time into ``timings``."""
    for name, run in runs.items():
        controllers[name] = run.controller
        timings[f"run_{name}"] = run.seconds
    return {name: run.result for name, run in runs.items()}


def _waited(job: workers.Job[T], progress: bool = False) -> tuple[T, float]:
    """``job.result()`` and how long this process waited for it [s] (shown as a progress
    stage if ``progress``)."""
    start = _time.perf_counter()
    with stage(f"waiting for {job.what}", disable=not progress):
        value = job.result()
    return value, _time.perf_counter() - start


def run_experiment(
    config: ExperimentConfig,
    *,
    progress: bool = False,
    log: Callable[[str], None] = _noop,
    parallel: bool | None = None,
    after_training: Callable[[dict[str, TrainedNetwork]], None] | None = None,
) -> ExperimentResult:
    """Run every stage of the experiment (no files written here; see
    :func:`agvtrack.app.reproduce.reproduce`).

    Parameters
    ----------
    config : ExperimentConfig
    progress : bool
        Show progress bars (training, and the runs made in this process).
    log : callable
        Called with a line at the end of each stage.
    parallel : bool, optional
        Run stages in worker processes beside this one (:func:`agvtrack.workers.start`): the
        controllers that need no teacher data (FOPID, Kanayama, the baselines) beside the
        teacher's run; the under-trained networks' training and ``nn_online_undertrained``
        beside the training; ``nn_online`` and (with ``config.online.extras``)
        ``nn_online_error`` beside the other runs and the closed-loop LM. ``None`` (default):
        when a second core is free; ``False``: every stage here, one after the other. Same
        bits either way. Each stage's wall time in ``timings`` is measured in the process that
        ran it (they overlap); ``wait_online`` is how long this process waited for the workers.
    after_training : callable, optional
        Called here as ``after_training(networks)`` once both networks are trained, before the
        other stages go on (it should return at once: ``reproduce`` starts drawing their
        figures in a worker with it).

    Raises
    ------
    ConfigError
        If ``parallel`` is not a bool or None.
    """
    if parallel is not None and not isinstance(parallel, bool):
        raise ConfigError("parallel", parallel, "True, False or None (on a free second core)")
    beside = workers.second_core_free() if parallel is None else parallel
    bars = progress and not beside  # a worker's progress bar would draw over this one's
    extras_on = config.online.extras
    setup = ExperimentSetup.of(config)
    timings: dict[str, float] = {}
    controllers = teacher_controllers(setup)
    with contextlib.ExitStack() as jobs:

        def start(task: Callable[..., T], *args: Any, what: str) -> workers.Job[T]:
            job = workers.start(task, *args, what=what, beside=beside)
            jobs.callback(job.cancel)  # an error or Ctrl-C before its result: stop it
            return job

        first = start(
            run_controllers, setup, controllers, bars, what="the runs " + ", ".join(controllers)
        )
        begin = _time.perf_counter()
        data = teacher_data(setup, progress)
        release_free_memory()  # the run's per-step records, stacked into data
        timings["teacher_data"] = _time.perf_counter() - begin
        log(f"teacher data: {data.info['members']} members × {config.data.duration:g} s")
        if extras_on:
            what = "the under-trained networks' training and run"
            # only the samples it trains on: the whole data would be pickled and held twice
            # in this process while the worker starts (1/stride of it is, same bits)
            samples = training_samples(data, config.data.stride)
            under_job = start(undertrained_online, setup, samples, bars, 1, what=what)
        trained = train_networks(data, config, progress=progress, log=log)
        release_free_memory()  # the LM's Jacobians and temporaries
        networks = trained.networks
        timings |= trained.timings
        if after_training is not None:
            after_training(networks)
        heading, speed = networks["heading"].net, networks["speed"].net
        adapting = {"nn_online": setup.online(heading, speed)}
        if extras_on:
            adapting["nn_online_error"] = setup.online(heading, speed, target="error")
        online_job = start(
            run_controllers, setup, adapting, bars, what="the online runs " + ", ".join(adapting)
        )
        paper = paper_networks(networks)
        here = {
            "nn": setup.neural(heading, speed),
            "paper_weights": setup.neural(paper["heading"], paper["speed"], name="paper_weights"),
        }
        controllers |= {"nn": here["nn"], "nn_online": adapting["nn_online"]}
        results = _record(run_controllers(setup, here, progress), controllers, timings)
        first_runs, waited = _waited(first, progress)
        results |= _record(first_runs, controllers, timings)
        if extras_on:
            under, seconds = _waited(under_job, progress)
            waited += seconds
            fixed = setup.neural(under.nets["heading"], under.nets["speed"])
            under.runs |= run_controllers(setup, {"nn_undertrained": fixed}, progress)
        with stage("closed-loop LM tuning of the nn controller", disable=not progress):
            closed = closed_loop_lm(setup, heading, speed, results["fopid"], log)
        if closed.seconds is not None:
            timings["closed_loop_lm"] = closed.seconds
        tuned = {"nn_closed_loop": here["nn"].with_params(closed.theta, name="nn_closed_loop")}
        results |= _record(run_controllers(setup, tuned, progress), controllers, timings)
        adapted, seconds = _waited(online_job, progress)
        timings["wait_online"] = waited + seconds
    results |= _record({"nn_online": adapted["nn_online"]}, controllers, timings)
    extras: dict[str, Any] = {}
    if extras_on:
        with stage("the online extras", disable=not progress):
            extras, timings["online_extras"] = online_extras(setup, under, under.runs | adapted)
    online_log = controllers["nn_online"].log_arrays()
    results = {name: results[name] for name in (*CONTROLLERS, *config.baselines)}
    return ExperimentResult(
        config=config,
        data=data,
        networks=networks,
        results=results,
        controllers=controllers,
        metrics=experiment_metrics(setup, results, networks, online_log, extras, closed.summary),
        timings=timings,
        online_log=online_log,
        closed_loop=closed.summary,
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
