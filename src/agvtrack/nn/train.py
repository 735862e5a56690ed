"""Training algorithms for :class:`~agvtrack.nn.network.MLP` with MATLAB ``trainlm`` semantics.

Algorithms (``algorithm=``):

``"lm"``            Levenberg–Marquardt exactly as MATLAB ``trainlm`` (default).
``"br"``            Bayesian regularisation as ``trainbr`` (MacKay α, β re-estimation, LM inner loop
                    on ``F = β·SSE + α·‖w‖²``).
``"gauss-newton"``  Pure Gauss–Newton, ``Δ = −(JᵀJ)⁻¹Jᵀe``, no damping and no step control.
``"newton"``        Pure Newton, ``Δ = −H⁻¹g`` with the Hessian of the MSE, no step control.
``"gd"``            Gradient descent ``traingd``; with ``momentum`` → ``traingdm``; with
                    ``adaptive_lr`` → ``traingda``; both → ``traingdx``. Aliases ``"gdm"``,
                    ``"gda"``, ``"gdx"`` switch those on.
``"adam"``          Full-batch Adam.

Every algorithm stops at the first of, in this order: non-finite performance or weights
(``"Diverged."``), performance ≤ goal, epochs, time, gradient ≤ min_grad, μ ≥ mu_max (LM and
BR), validation failures ≥ max_fail, or a ``progress`` callback returning ``True``. The returned
network is the one of the best validation epoch (best training performance when there is no
validation set), not the last.

Performance is the MSE over the training (sample, processed output) pairs, with errors in
ORIGINAL target units (``normalization="none"``, MATLAB's default ``mse``: the toolbox
reverse-maps the outputs before comparing them with the targets) or on the ``[−1, 1]``
normalised outputs (``normalization="standard"``, MATLAB's ``performParam.normalization``).
The record keeps both training MSEs every epoch.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable, Mapping
from dataclasses import replace
from numbers import Integral
from typing import Any

import numpy as np

from agvtrack._validate import (
    NONE,
    ArrayLike,
    Boolean,
    Callable_,
    InstanceOf,
    Interval,
    Rule,
    StrOptions,
    check_constraints,
)
from agvtrack.errors import ConfigError
from agvtrack.nn.algorithms import EPOCHS, AlgorithmOptions, Run, State
from agvtrack.nn.division import divideblock, divideind, dividerand, dividetrain
from agvtrack.nn.network import MLP
from agvtrack.nn.objective import Objective
from agvtrack.nn.options import (
    AdamOptions,
    Division,
    Evaluation,
    GDOptions,
    LMOptions,
    NewtonOptions,
    Stop,
    options_class,
)
from agvtrack.nn.record import COLUMNS, STOP_REASONS, TrainingRecord
from agvtrack.optim.lm import DampingRule
from agvtrack.optim.threads import blas_threads

__all__ = ["ALGORITHMS", "STOP_REASONS", "TRAIN_CONSTRAINTS", "TrainingRecord", "train"]

ALGORITHMS = ("lm", "br", "gauss-newton", "newton", "gd", "gdm", "gda", "gdx", "adam")


class _Text(str):
    """A description shown as is in a :class:`ConfigError` message (no quotes)."""

    def __repr__(self) -> str:
        return str(self)


def _check_data(net: MLP, X: Any, Y: Any) -> tuple[np.ndarray, np.ndarray]:
    """Training data as float arrays ``(P, n_in)``, ``(P, n_out)``: finite, matching ``net``, and
    varying (a constant input block or constant targets leave nothing to fit).

    Raises
    ------
    ConfigError
        Naming ``X`` or ``Y``, the first bad sample and what is expected.
    """
    arrays = {}
    for name, value in (("X", X), ("Y", Y)):
        try:
            arrays[name] = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(
                name, _Text(f"{type(value).__name__} of non-numbers"), "numbers"
            ) from None
    X, Y = arrays["X"], arrays["Y"]
    if Y.ndim == 1 and net.n_outputs == 1:
        Y = Y[:, None]
    if X.ndim != 2 or X.shape[1] != net.n_inputs or X.shape[0] == 0:
        raise ConfigError(
            "X", _Text(f"shape {X.shape}"), f"(P, {net.n_inputs}) with P >= 1 (samples as rows)"
        )
    if Y.shape != (X.shape[0], net.n_outputs):
        raise ConfigError(
            "Y", _Text(f"shape {Y.shape}"), f"({X.shape[0]}, {net.n_outputs}) to match X"
        )
    for name, data in (("X", X), ("Y", Y)):
        bad = np.argwhere(~np.isfinite(data))
        if bad.size:
            row, col = (int(i) for i in bad[0])
            raise ConfigError(
                name,
                _Text(f"{data[row, col]} at sample {row}, column {col}"),
                "finite training data",
            )
    if np.all(X == X[0]):
        raise ConfigError("X", _Text("every input constant"), "inputs that vary across samples")
    if np.all(Y == Y[0]):
        raise ConfigError(
            "Y", _Text(f"every target constant ({Y[0].tolist()})"), "targets that vary"
        )
    return X, Y


def _divide(q: int, division: Division) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    method, ratios, indices = division.method, division.ratios, division.indices
    if method in ("random", "block") and np.shape(ratios) != (3,):
        # two numbers would otherwise leave the test ratio at its 0.15 default, unnoticed
        raise ConfigError(
            "division.ratios", ratios, "three numbers (train, val, test), e.g. (0.7, 0.15, 0.15)"
        )
    if method == "random":
        return dividerand(q, *ratios, seed=division.seed)
    if method == "block":
        return divideblock(q, *ratios)
    if method == "index":
        if indices is None or len(indices) not in (1, 2, 3):
            raise ConfigError(
                "division.indices", indices, "(train_ind, val_ind, test_ind) for method='index'"
            )
        return divideind(q, *indices)
    return dividetrain(q)


#: What :func:`train`'s own parameters accept (the options objects check their fields).
TRAIN_CONSTRAINTS: dict[str, Rule] = {
    "net": InstanceOf(MLP, "an agvtrack.nn.MLP"),
    "X": ArrayLike("a (P, n_in) array of numbers"),
    "Y": ArrayLike("a (P, n_out) or (P,) array of numbers"),
    "algorithm": StrOptions(ALGORITHMS),
    "stop": (InstanceOf((Stop, Mapping), "a Stop or a mapping of its fields"), NONE),
    "options": (
        InstanceOf(
            (LMOptions, GDOptions, AdamOptions, NewtonOptions, Mapping),
            "the algorithm's options (LMOptions, GDOptions, AdamOptions, NewtonOptions) or a "
            "mapping of their fields",
        ),
        NONE,
    ),
    "division": (InstanceOf((Division, Mapping), "a Division or a mapping of its fields"), NONE),
    "evaluation": (
        InstanceOf((Evaluation, Mapping), "an Evaluation or a mapping of its fields"),
        NONE,
    ),
    "configure": (Boolean(), NONE),
    "progress": (Callable_(), NONE),
    "show": (Interval(Integral, 0, None, closed="left"), NONE),
    "threads": (Interval(Integral, 1, None, closed="left"), NONE),
}


def train(
    net: MLP,
    X: np.ndarray,
    Y: np.ndarray,
    algorithm: str = "lm",
    *,
    stop: Stop | Mapping[str, Any] | None = None,
    options: AlgorithmOptions | Mapping[str, Any] | None = None,
    division: Division | Mapping[str, Any] | None = None,
    evaluation: Evaluation | Mapping[str, Any] | None = None,
    configure: bool | None = None,
    progress: Callable[[dict[str, Any]], bool | None] | None = None,
    show: int | None = None,
    threads: int | None = 1,
) -> tuple[MLP, TrainingRecord]:
    """Train a copy of ``net`` on ``X → Y`` and return ``(trained_net, record)``.

    Parameters
    ----------
    net : MLP
        Network; not modified (a copy is trained). Configured on ``X, Y`` first when it is not
        yet (``configure=None``), as MATLAB ``train`` does.
    X : ndarray, shape (P, n_in)
        Inputs in original units.
    Y : ndarray, shape (P, n_out) or (P,)
        Targets in original units.
    algorithm : str
        One of :data:`ALGORITHMS`.
    stop : Stop or mapping, optional
        Stop criteria (:class:`~agvtrack.nn.options.Stop`: ``epochs``, ``goal``, ``max_fail``,
        ``min_grad``, ``time``; MATLAB defaults).
    options : LMOptions, GDOptions, AdamOptions, NewtonOptions or mapping, optional
        The algorithm family's settings (:mod:`agvtrack.nn.options`), defaults when omitted; a
        mapping is read as the family's class, unknown keys refused. With ``"lm"`` and
        :class:`~agvtrack.nn.options.LMOptions` ``geodesic=True``, each trial evaluates the
        training errors at ``θ + h·v`` (``h = geodesic_step``), forms the acceleration ``a``
        with the same factorisation as the velocity ``v`` and tries ``v + a/2`` if
        ``2‖a‖/‖v‖ <= geodesic_alpha``; otherwise the trial counts as rejected. The
        recommended configuration for hard fits is ``damping="delayed", geodesic=True``. A
        trial is accepted only if the training MSE drops, for every damping rule; μ multiplies
        the identity added to ``JᵀJ/N``, and training stops when it reaches ``mu_max``.
    division : Division or mapping, optional
        Sample division (:class:`~agvtrack.nn.options.Division`: ``method``, ``ratios``,
        ``indices``, ``seed``; default random 0.7/0.15/0.15).
    evaluation : Evaluation or mapping, optional
        Performance units and Jacobian memory (:class:`~agvtrack.nn.options.Evaluation`:
        ``normalization``, ``memory``, ``block_size``).
    configure : bool, optional
        Force (``True``) or skip (``False``) :meth:`MLP.configure` on ``X, Y``.
    progress : callable, optional
        Called each epoch with a dict of the record row; returning ``True`` stops training
        (``"User stop."``).
    show : int, optional
        Print a status line every ``show`` epochs (and at the end).
    threads : int or None
        BLAS threads during training (:func:`agvtrack.optim.threads.blas_threads`): 1 (default)
        gives the same bits whatever ``OPENBLAS_NUM_THREADS`` is, and is the fastest for
        networks of tens to hundreds of weights; more may help for thousands of weights;
        ``None`` leaves the environment's setting.

    Returns
    -------
    (MLP, TrainingRecord)
        The best network (see module docstring) with ``training_record`` attached, and the
        record.

    Raises
    ------
    ConfigError
        Naming the bad parameter or option field.
    """
    check_constraints(
        TRAIN_CONSTRAINTS,
        {
            "net": net,
            "X": X,
            "Y": Y,
            "algorithm": algorithm,
            "stop": stop,
            "options": options,
            "division": division,
            "evaluation": evaluation,
            "configure": configure,
            "progress": progress,
            "show": show,
            "threads": threads,
        },
    )
    stop = Stop.coerce("stop", stop)
    algo_options = _resolve_options(algorithm, options)
    division = Division.coerce("division", division)
    evaluation = Evaluation.coerce("evaluation", evaluation)
    max_fail = stop.max_fail
    if max_fail is None:
        max_fail = math.inf if algorithm == "br" else 6.0
    rule = (
        _damping_rule(algo_options)
        if isinstance(algo_options, LMOptions)
        else _damping_rule(LMOptions(mu=1e-3))
    )

    X, Y = _check_data(net, X, Y)
    net = net.copy()
    if configure or (configure is None and not net.configured):
        net.configure(X, Y)
    parts = _divide(X.shape[0], division)
    if parts[0].size == 0:
        raise ConfigError(
            "division.ratios", division.ratios, "a division leaving at least one training sample"
        )
    xp = net.process_inputs(X)
    tp = net.process_targets(Y)
    scale = net.output_scale(evaluation.normalization)
    obj = Objective(net, xp, tp, parts, scale, evaluation.memory, evaluation.block_size)

    with blas_threads(threads):
        run = Run(net, obj, algorithm, algo_options, rule)
        best, rows, extra, stop_reason, detail = _fit(run, stop, max_fail, progress, show)
    net.set_params(best["theta"])
    record = TrainingRecord(
        algorithm=algorithm,
        performance_units="original" if evaluation.normalization == "none" else "normalized",
        goal=stop.goal,
        epoch=np.asarray(rows["epoch"], dtype=int),
        time=np.asarray(rows["time"]),
        perf=np.asarray(rows["perf"]),
        vperf=np.asarray(rows["vperf"]),
        tperf=np.asarray(rows["tperf"]),
        mu=np.asarray(rows["mu"]),
        gradient=np.asarray(rows["gradient"]),
        val_fail=np.asarray(rows["val_fail"], dtype=int),
        perf_normalized=np.asarray(rows["perf_normalized"]),
        perf_original=np.asarray(rows["perf_original"]),
        best_epoch=int(best["epoch"]),
        best_perf=float(best["perf"]),
        best_vperf=float(best["vperf"]),
        best_tperf=float(best["tperf"]),
        stop=stop_reason,
        stop_detail=detail,
        train_ind=parts[0],
        val_ind=parts[1],
        test_ind=parts[2],
        extra={k: np.asarray(v) for k, v in extra.items()},
        parameters=_record_parameters(
            algorithm, stop, max_fail, algo_options, rule, division, evaluation
        ),
    )
    net.training_record = record
    return net, record


def _resolve_options(algorithm: str, options: Any) -> AlgorithmOptions:
    """The algorithm's options object with the defaults that depend on the algorithm filled in.

    Raises
    ------
    ConfigError
        For another family's options object, an unknown mapping key, or damping rules and
        geodesic acceleration asked of ``"br"``.
    """
    cls = options_class(algorithm)
    if options is not None and not isinstance(options, cls | Mapping):
        raise ConfigError(
            "options",
            options,
            f"a {cls.__name__} (or a mapping of its fields) for algorithm={algorithm!r}",
        )
    resolved: Any = cls.coerce("options", options)
    if isinstance(resolved, LMOptions):
        if algorithm == "br" and (resolved.damping != "matlab" or resolved.geodesic):
            field_name = "damping" if resolved.damping != "matlab" else "geodesic"
            raise ConfigError(
                field_name,
                getattr(resolved, field_name),
                "the default with "
                f"algorithm={algorithm!r} (damping rules and geodesic acceleration are for 'lm')",
            )
        if resolved.mu is None:
            resolved = replace(resolved, mu=5e-3 if algorithm == "br" else 1e-3)
    elif isinstance(resolved, GDOptions):
        if resolved.momentum is None:
            resolved = replace(resolved, momentum=0.9 if algorithm in ("gdm", "gdx") else 0.0)
        if resolved.adaptive_lr is None:
            resolved = replace(resolved, adaptive_lr=algorithm in ("gda", "gdx"))
    return resolved


def _damping_rule(options: LMOptions) -> DampingRule:
    """The μ rule of ``options`` (the factors resolved to the rule's defaults)."""
    return DampingRule(
        options.damping,
        options.mu,  # type: ignore[arg-type]
        mu_dec=options.mu_dec,
        mu_inc=options.mu_inc,
        mu_floor=1e-20,
        mu_ceiling=options.mu_max,
    )


def _record_parameters(
    algorithm: str,
    stop: Stop,
    max_fail: float,
    options: AlgorithmOptions,
    rule: DampingRule,
    division: Division,
    evaluation: Evaluation,
) -> dict[str, Any]:
    """The settings kept in :attr:`TrainingRecord.parameters` (every family's, as before the
    options objects: the LM and gradient-descent ones at their defaults for other algorithms)."""
    lm = options if isinstance(options, LMOptions) else LMOptions(mu=1e-3)
    if isinstance(options, GDOptions):
        lr, momentum, adaptive_lr = options.lr, options.momentum, options.adaptive_lr
    else:
        lr = options.lr if isinstance(options, AdamOptions) else GDOptions().lr
        momentum, adaptive_lr = 0.0, False
    nielsen = lm.damping == "nielsen"
    return {
        "epochs": stop.epochs,
        "goal": stop.goal,
        "max_fail": max_fail,
        "min_grad": stop.min_grad,
        "mu": lm.mu,
        "mu_dec": lm.mu_dec if nielsen else rule.dec,
        "mu_inc": lm.mu_inc if nielsen else rule.inc,
        "mu_max": lm.mu_max,
        "damping": lm.damping,
        "geodesic": lm.geodesic,
        "geodesic_step": lm.geodesic_step,
        "geodesic_alpha": lm.geodesic_alpha,
        "time": stop.time,
        "division": division.method,
        "normalization": evaluation.normalization,
        "memory": evaluation.memory,
        "lr": lr,
        "momentum": float(momentum),  # type: ignore[arg-type]
        "adaptive_lr": bool(adaptive_lr),
    }


def _best(st: State, epoch: int) -> dict[str, Any]:
    return {
        "theta": st.theta.copy(),
        "perf": st.perf,
        "vperf": st.vperf,
        "tperf": st.tperf,
        "epoch": epoch,
    }


def _fit(
    run: Run,
    stops: Stop,
    max_fail: float,
    progress: Callable[[dict[str, Any]], bool | None] | None,
    show: int | None,
) -> tuple[dict[str, Any], dict[str, list[float]], dict[str, list[float]], str, str]:
    """The loop shared by every algorithm: stop tests, record rows, best network.

    ``max_fail`` is ``stops.max_fail`` with the algorithm's default resolved. Returns
    ``(best, rows, extra, stop, detail)``: the best epoch's weights and measures, the record
    columns, the algorithm's extra columns and the stop reason.
    """
    obj = run.obj
    n_err = run.n_err
    gain2 = run.net.output_scale("none") ** 2
    has_val = obj.sets[1][1].size > 0
    algorithm = run.algorithm
    epoch_of = EPOCHS[algorithm]
    epochs, goal, min_grad = stops.epochs, stops.goal, stops.min_grad
    mu_max = run.options.mu_max if isinstance(run.options, LMOptions) else LMOptions().mu_max

    rows: dict[str, list[float]] = {c: [] for c in COLUMNS}
    extra: dict[str, list[float]] = {}
    start = _time.perf_counter()
    st = run.start(run.net.params.copy())
    best = _best(st, 0)
    val_fail = 0
    stop = ""
    detail = ""
    for epoch in range(epochs + 1):
        elapsed = _time.perf_counter() - start
        if not (math.isfinite(st.perf) and np.isfinite(st.theta).all()):
            stop = STOP_REASONS["diverged"]
            detail = st.detail or "the training performance or the weights became non-finite"
        elif st.detail:
            stop, detail = STOP_REASONS["diverged"], st.detail
        elif st.perf <= goal:
            stop = STOP_REASONS["goal"]
        elif epoch == epochs:
            stop = STOP_REASONS["epochs"]
        elif elapsed >= stops.time:
            stop = STOP_REASONS["time"]
        elif st.gradient <= min_grad:
            stop = STOP_REASONS["min_grad"]
        elif run.uses_mu and st.mu >= mu_max:
            stop = STOP_REASONS["mu_max"]
        elif val_fail >= max_fail:
            stop = STOP_REASONS["validation"]
        row = {
            "epoch": epoch,
            "time": elapsed,
            "perf": st.perf,
            "vperf": st.vperf,
            "tperf": st.tperf,
            "mu": st.mu,
            "gradient": st.gradient,
            "val_fail": val_fail,
            "perf_normalized": float(st.sse_out.sum()) / n_err,
            "perf_original": float(st.sse_out @ gain2) / n_err,
        }
        for k, v in row.items():
            rows[k].append(v)
        for k, v in run.extra_row().items():
            extra.setdefault(k, []).append(v)
        if show and (epoch % int(show) == 0 or stop):
            print(
                f"Epoch {epoch}/{epochs}, Time {elapsed:.3f} s, "
                f"Performance {st.perf:.4e}/{goal:g}, "
                f"Gradient {st.gradient:.4e}/{min_grad:g}, Mu {st.mu:.2e}/{mu_max:g}, "
                f"Validation Checks {val_fail}/{max_fail:g}"
            )
        # every record row reaches the callback, the last one too (its answer is then moot)
        if progress is not None and progress(dict(row)) is True and not stop:
            stop = STOP_REASONS["user"]
        if stop:
            break

        st = epoch_of(run, st, epoch)
        if not run.uses_mu:
            st.mu = math.nan

        # the best network: best validation MSE (training MSE without a validation set)
        if has_val:
            if st.vperf < best["vperf"] or (math.isnan(best["vperf"]) and math.isfinite(st.vperf)):
                best = _best(st, epoch + 1)
                val_fail = 0
            elif not st.vperf <= best["vperf"]:
                val_fail += 1
        elif (
            algorithm == "br"
            or (math.isfinite(st.perf) and st.perf <= best["perf"])
            or (math.isnan(best["perf"]))
        ):
            if math.isfinite(st.perf):
                best = _best(st, epoch + 1)

    if algorithm == "br" and has_val and not math.isfinite(max_fail):
        # trainbr with validation stops disabled returns the final network
        best = _best(st, int(rows["epoch"][-1]))
    return best, rows, extra, stop, detail
