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
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.nn.algorithms import EPOCHS, Run, State
from agvtrack.nn.division import divideblock, divideind, dividerand, dividetrain
from agvtrack.nn.network import MLP
from agvtrack.nn.objective import Objective
from agvtrack.nn.record import COLUMNS, STOP_REASONS, TrainingRecord
from agvtrack.optim.lm import DAMPING_RULES, DampingRule
from agvtrack.optim.threads import blas_threads, check_threads

__all__ = ["ALGORITHMS", "STOP_REASONS", "TrainingRecord", "train"]

ALGORITHMS = ("lm", "br", "gauss-newton", "newton", "gd", "gdm", "gda", "gdx", "adam")
# ---------------------------------------------------------------------- objective


# ---------------------------------------------------------------------- training


def _check_positive(
    name: str, value: Any, allow_zero: bool = False, allow_inf: bool = False
) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    ok = (v >= 0 if allow_zero else v > 0) and (allow_inf or math.isfinite(v))
    if not ok or math.isnan(v):
        allowed = (
            "a number " + (">= 0" if allow_zero else "> 0") + ("" if allow_inf else ", finite")
        )
        raise ConfigError(name, value, allowed)
    return v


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


def _divide(
    q: int, division: str, ratios: Sequence[float], indices: Any, seed: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if division in ("random", "block") and np.shape(ratios) != (3,):
        # two numbers would otherwise leave the test ratio at its 0.15 default, unnoticed
        raise ConfigError(
            "ratios", ratios, "three numbers (train, val, test), e.g. (0.7, 0.15, 0.15)"
        )
    if division == "random":
        return dividerand(q, *ratios, seed=seed)
    if division == "block":
        return divideblock(q, *ratios)
    if division == "index":
        if indices is None or len(indices) not in (1, 2, 3):
            raise ConfigError(
                "indices", indices, "(train_ind, val_ind, test_ind) for division='index'"
            )
        return divideind(q, *indices)
    if division == "none":
        return dividetrain(q)
    raise ConfigError("division", division, "'random', 'block', 'index' or 'none'")


def train(
    net: MLP,
    X: np.ndarray,
    Y: np.ndarray,
    algorithm: str = "lm",
    *,
    epochs: int = 1000,
    goal: float = 0.0,
    max_fail: float | None = None,
    min_grad: float = 1e-7,
    mu: float | None = None,
    mu_dec: float | None = None,
    mu_inc: float | None = None,
    mu_max: float = 1e10,
    damping: str = "matlab",
    geodesic: bool = False,
    geodesic_step: float = 0.1,
    geodesic_alpha: float = 0.75,
    time: float = math.inf,
    division: str = "random",
    ratios: Sequence[float] = (0.7, 0.15, 0.15),
    indices: Sequence[Sequence[int]] | None = None,
    seed: int | np.random.Generator | None = None,
    lr: float | None = None,
    momentum: float | None = None,
    adaptive_lr: bool | None = None,
    lr_inc: float = 1.05,
    lr_dec: float = 0.7,
    max_perf_inc: float = 1.04,
    adam_betas: tuple[float, float] = (0.9, 0.999),
    adam_eps: float = 1e-8,
    normalization: str = "none",
    memory: str = "full",
    block_size: int = 8192,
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
    epochs, goal, max_fail, min_grad, time
        Stop criteria (MATLAB defaults 1000, 0, 6, 1e-7, inf [s]). ``max_fail`` defaults to 6,
        and to ``inf`` for ``"br"`` (validation stops disabled, as ``trainbr``).
    mu, mu_dec, mu_inc, mu_max
        LM damping: initial μ (1e-3; 5e-3 for BR, as ``trainbr``), factors applied on accepted
        and rejected steps (0.1 and 10; 1/3 and 2 for ``damping="delayed"``; not allowed with
        ``"nielsen"``), maximum μ. μ multiplies the identity added to ``JᵀJ/N`` for every
        damping rule, and training stops when it reaches ``mu_max``.
    damping : {"matlab", "delayed", "nielsen"}
        μ update of ``"lm"`` (:class:`agvtrack.optim.lm.DampingRule`): MATLAB ``trainlm``
        (÷10 on accept, ×10 on reject, default), delayed gratification (÷3 / ×2) or Nielsen's
        gain-ratio rule. A trial is accepted only if the training MSE drops, for every rule.
    geodesic : bool
        ``"lm"`` only: Transtrum's geodesic acceleration. Each trial evaluates the training
        errors at ``θ + h·v`` (``h = geodesic_step``), forms the acceleration ``a`` with the same
        factorisation as the velocity ``v`` and tries ``v + a/2`` if
        ``2‖a‖/‖v‖ <= geodesic_alpha``; otherwise the trial counts as rejected. The
        recommended configuration for hard fits is ``damping="delayed", geodesic=True``.
    geodesic_step, geodesic_alpha : float
        ``h`` (0.1) and ``α`` (0.75) of the geodesic acceleration.
    division : {"random", "block", "index", "none"}
        Sample division (``dividerand``, ``divideblock``, ``divideind``, ``dividetrain``) with
        ``ratios`` (train, val, test) or ``indices`` (train, val, test index arrays); ``seed``
        seeds ``dividerand``.
    lr, momentum, adaptive_lr, lr_inc, lr_dec, max_perf_inc
        Gradient-descent options: learning rate (0.01; 0.001 for Adam), momentum constant
        (0.9 for ``"gdm"``/``"gdx"``), adaptive learning rate and its factors (MATLAB defaults).
    adam_betas, adam_eps
        Adam moment decay rates and denominator offset.
    normalization : {"none", "standard"}
        Units of the performance: original target units (MATLAB default) or normalised outputs.
    memory : {"full", "lean"}
        ``"full"`` forms the whole Jacobian (P·M × N); ``"lean"`` accumulates JᵀJ and Jᵀe over
        row blocks of ``block_size`` samples (memory O(N² + block·M·N)), same steps to round-off.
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
    """
    if algorithm not in ALGORITHMS:
        raise ConfigError("algorithm", algorithm, f"one of {', '.join(ALGORITHMS)}")
    if not isinstance(net, MLP):
        raise TypeError(f"net: got {type(net).__name__}; expected an agvtrack.nn.MLP")
    if normalization not in ("none", "standard"):
        raise ConfigError("normalization", normalization, "'none' or 'standard'")
    if memory not in ("full", "lean"):
        raise ConfigError("memory", memory, "'full' or 'lean'")
    if isinstance(epochs, bool) or not isinstance(epochs, int | np.integer) or epochs < 0:
        raise ConfigError("epochs", epochs, "an integer >= 0")
    goal = _check_positive("goal", goal, allow_zero=True)
    min_grad = _check_positive("min_grad", min_grad, allow_zero=True)
    time_limit = _check_positive("time", time, allow_zero=True, allow_inf=True)
    if max_fail is None:
        max_fail = math.inf if algorithm == "br" else 6
    max_fail = _check_positive("max_fail", max_fail, allow_zero=False, allow_inf=True)
    if mu is None:
        mu = 5e-3 if algorithm == "br" else 1e-3
    mu = _check_positive("mu", mu)
    mu_max = _check_positive("mu_max", mu_max, allow_inf=True)
    if damping not in DAMPING_RULES:
        raise ConfigError("damping", damping, f"one of {', '.join(DAMPING_RULES)}")
    if not isinstance(geodesic, bool | np.bool_):
        raise ConfigError("geodesic", geodesic, "True or False")
    if algorithm != "lm" and (damping != "matlab" or geodesic):
        field_name = "damping" if damping != "matlab" else "geodesic"
        raise ConfigError(
            field_name,
            damping if damping != "matlab" else geodesic,
            "the default with "
            f"algorithm={algorithm!r} (damping rules and geodesic acceleration are for 'lm')",
        )
    geodesic_step = _check_positive("geodesic_step", geodesic_step)
    geodesic_alpha = _check_positive("geodesic_alpha", geodesic_alpha, allow_inf=True)
    for name, value in (("mu_inc", mu_inc), ("mu_dec", mu_dec)):
        if value is not None:
            _check_positive(name, value)
    # validates mu_dec/mu_inc for the rule and resolves their defaults
    rule = DampingRule(damping, mu, mu_dec=mu_dec, mu_inc=mu_inc, mu_floor=1e-20, mu_ceiling=mu_max)
    if damping != "nielsen":
        mu_dec, mu_inc = rule.dec, rule.inc
    if momentum is None:
        momentum = 0.9 if algorithm in ("gdm", "gdx") else 0.0
    if adaptive_lr is None:
        adaptive_lr = algorithm in ("gda", "gdx")
    if lr is None:
        lr = 1e-3 if algorithm == "adam" else 0.01
    lr = _check_positive("lr", lr)
    if not 0.0 <= float(momentum) < 1.0:
        raise ConfigError("momentum", momentum, "a number in [0, 1)")
    block_size = int(_check_positive("block_size", block_size))
    threads = check_threads(threads)

    X, Y = _check_data(net, X, Y)
    net = net.copy()
    if configure or (configure is None and not net.configured):
        net.configure(X, Y)
    parts = _divide(X.shape[0], division, ratios, indices, seed)
    if parts[0].size == 0:
        raise ConfigError("ratios", ratios, "a division leaving at least one training sample")
    xp = net.process_inputs(X)
    tp = net.process_targets(Y)
    scale = net.output_scale(normalization)
    obj = Objective(net, xp, tp, parts, scale, memory, block_size)

    parameters = {
        "epochs": int(epochs),
        "goal": goal,
        "max_fail": max_fail,
        "min_grad": min_grad,
        "mu": mu,
        "mu_dec": mu_dec,
        "mu_inc": mu_inc,
        "mu_max": mu_max,
        "damping": damping,
        "geodesic": bool(geodesic),
        "geodesic_step": geodesic_step,
        "geodesic_alpha": geodesic_alpha,
        "time": time_limit,
        "division": division,
        "normalization": normalization,
        "memory": memory,
        "lr": lr,
        "momentum": float(momentum),
        "adaptive_lr": bool(adaptive_lr),
    }

    options = {
        "algorithm": algorithm,
        "mu": mu,
        "mu_max": mu_max,
        "geodesic": bool(geodesic),
        "geodesic_step": geodesic_step,
        "geodesic_alpha": geodesic_alpha,
        "lr": lr,
        "momentum": float(momentum),
        "adaptive_lr": bool(adaptive_lr),
        "lr_inc": lr_inc,
        "lr_dec": lr_dec,
        "max_perf_inc": max_perf_inc,
        "adam_betas": adam_betas,
        "adam_eps": adam_eps,
    }
    stops = {
        "epochs": int(epochs),
        "goal": goal,
        "time": time_limit,
        "min_grad": min_grad,
        "mu_max": mu_max,
        "max_fail": max_fail,
    }
    with blas_threads(threads):
        run = Run(net, obj, options, rule)
        best, rows, extra, stop, detail = _fit(run, stops, progress, show)
    net.set_params(best["theta"])
    record = TrainingRecord(
        algorithm=algorithm,
        performance_units="original" if normalization == "none" else "normalized",
        goal=goal,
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
        stop=stop,
        stop_detail=detail,
        train_ind=parts[0],
        val_ind=parts[1],
        test_ind=parts[2],
        extra={k: np.asarray(v) for k, v in extra.items()},
        parameters=parameters,
    )
    net.training_record = record
    return net, record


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
    stops: dict[str, Any],
    progress: Callable[[dict[str, Any]], bool | None] | None,
    show: int | None,
) -> tuple[dict[str, Any], dict[str, list[float]], dict[str, list[float]], str, str]:
    """The loop shared by every algorithm: stop tests, record rows, best network.

    Returns ``(best, rows, extra, stop, detail)``: the best epoch's weights and measures, the
    record columns, the algorithm's extra columns and the stop reason.
    """
    obj = run.obj
    n_err = run.n_err
    gain2 = run.net.output_scale("none") ** 2
    has_val = obj.sets[1][1].size > 0
    algorithm = run.algorithm
    epoch_of = EPOCHS[algorithm]
    epochs, goal, max_fail = stops["epochs"], stops["goal"], stops["max_fail"]
    min_grad, mu_max = stops["min_grad"], stops["mu_max"]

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
        elif elapsed >= stops["time"]:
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
