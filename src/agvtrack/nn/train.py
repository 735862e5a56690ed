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
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.nn.division import divideblock, divideind, dividerand, dividetrain
from agvtrack.nn.network import MLP, _fd_hessian
from agvtrack.optim.linalg import factor_damped, solve_damped
from agvtrack.optim.lm import DAMPING_RULES, DampingRule, geodesic_acceleration

__all__ = ["ALGORITHMS", "STOP_REASONS", "TrainingRecord", "train"]

ALGORITHMS = ("lm", "br", "gauss-newton", "newton", "gd", "gdm", "gda", "gdx", "adam")
STOP_REASONS = {
    "goal": "Performance goal met.",
    "epochs": "Maximum epoch reached.",
    "time": "Maximum time elapsed.",
    "min_grad": "Minimum gradient reached.",
    "mu_max": "Maximum MU reached.",
    "validation": "Validation stop.",
    "diverged": "Diverged.",
    "user": "User stop.",
}
_COLUMNS = (
    "epoch",
    "time",
    "perf",
    "vperf",
    "tperf",
    "mu",
    "gradient",
    "val_fail",
    "perf_normalized",
    "perf_original",
)


def _floats(values: Any) -> np.ndarray:
    """List from JSON (None → NaN, "inf"/"-inf" strings) → float array."""
    out = []
    for v in values:
        if v is None:
            out.append(math.nan)
        else:
            out.append(float(v))
    return np.asarray(out, dtype=float)


def _scalar(v: Any) -> float:
    return math.nan if v is None else float(v)


@dataclass
class TrainingRecord:
    """Per-epoch training history and outcome (MATLAB's ``tr``).

    Per-epoch arrays (length ``num_epochs + 1``, epoch 0 is the initial network):
    ``epoch``, ``time`` [s since start], ``perf``, ``vperf``, ``tperf`` (training, validation
    and test MSE in :attr:`performance_units`; NaN for an empty set), ``mu`` (NaN for algorithms
    without μ), ``gradient`` (Euclidean norm of the gradient of the training objective, MATLAB's
    ``2·‖Jᵀe‖/N`` for MSE), ``val_fail``, ``perf_normalized`` and ``perf_original`` (training MSE on
    normalised outputs and in original units). :attr:`extra` holds algorithm-specific columns
    (``lr``; ``alpha``, ``beta``, ``gamma``, ``ssw``, ``objective`` for BR; ``nfev`` for LM: the
    cumulative number of training-set error evaluations besides the Jacobian passes, i.e. trial
    steps plus geodesic probes).
    """

    algorithm: str
    performance_units: str
    goal: float
    epoch: np.ndarray
    time: np.ndarray
    perf: np.ndarray
    vperf: np.ndarray
    tperf: np.ndarray
    mu: np.ndarray
    gradient: np.ndarray
    val_fail: np.ndarray
    perf_normalized: np.ndarray
    perf_original: np.ndarray
    best_epoch: int
    best_perf: float
    best_vperf: float
    best_tperf: float
    stop: str
    stop_detail: str = ""
    train_ind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    val_ind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    test_ind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def num_epochs(self) -> int:
        """Number of completed epochs (the last recorded epoch index)."""
        return int(self.epoch[-1]) if self.epoch.size else 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        d: dict[str, Any] = {
            "algorithm": self.algorithm,
            "performance_units": self.performance_units,
            "goal": self.goal,
            "best_epoch": self.best_epoch,
            "best_perf": self.best_perf,
            "best_vperf": self.best_vperf,
            "best_tperf": self.best_tperf,
            "stop": self.stop,
            "stop_detail": self.stop_detail,
            "num_epochs": self.num_epochs,
            "train_ind": self.train_ind.tolist(),
            "val_ind": self.val_ind.tolist(),
            "test_ind": self.test_ind.tolist(),
            "extra": {k: v.tolist() for k, v in self.extra.items()},
            "parameters": dict(self.parameters),
        }
        for col in _COLUMNS:
            d[col] = getattr(self, col).tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingRecord:
        """Inverse of :meth:`to_dict`."""
        cols = {col: _floats(d[col]) for col in _COLUMNS}
        cols["epoch"] = cols["epoch"].astype(int)
        cols["val_fail"] = cols["val_fail"].astype(int)
        return cls(
            algorithm=str(d["algorithm"]),
            performance_units=str(d["performance_units"]),
            goal=_scalar(d["goal"]),
            best_epoch=int(d["best_epoch"]),
            best_perf=_scalar(d["best_perf"]),
            best_vperf=_scalar(d["best_vperf"]),
            best_tperf=_scalar(d["best_tperf"]),
            stop=str(d["stop"]),
            stop_detail=str(d.get("stop_detail", "")),
            train_ind=np.asarray(d.get("train_ind", []), dtype=int),
            val_ind=np.asarray(d.get("val_ind", []), dtype=int),
            test_ind=np.asarray(d.get("test_ind", []), dtype=int),
            extra={k: _floats(v) for k, v in d.get("extra", {}).items()},
            # JSON stores an infinite option (time, max_fail) as the string "inf"
            parameters={
                k: float(v) if v in ("inf", "-inf") else v
                for k, v in d.get("parameters", {}).items()
            },
            **cols,
        )


# ---------------------------------------------------------------------- objective


class _Objective:
    """Processed data subsets and the SSE, gradient and JᵀJ/Jᵀe of the training set.

    The subsets are processed and copied once per :func:`train` call. Forward passes write into
    buffers allocated here (one set per data subset, and one for geodesic probes in lean
    memory), the whole training set's inputs are bound to its buffers
    (:meth:`~agvtrack.nn.network._ForwardBuffers.bind`), and with one block the last
    training-set pass is kept with the point it was made at (``_fwd_at``), so that the Jacobian
    at an accepted trial point reuses the trial's forward pass instead of repeating it. All of
    this only avoids allocation and repeated work: the values are bit-identical to evaluating
    every pass afresh.
    """

    def __init__(
        self,
        net: MLP,
        xp: np.ndarray,
        tp: np.ndarray,
        parts: tuple[np.ndarray, np.ndarray, np.ndarray],
        scale: np.ndarray,
        memory: str,
        block_size: int,
    ) -> None:
        self.net = net
        self.sets = [
            (np.ascontiguousarray(xp[idx]), np.ascontiguousarray(tp[idx])) for idx in parts
        ]
        self.scale = scale
        self.scale2 = scale * scale
        self.m = tp.shape[1]
        self.n_err = self.sets[0][1].size
        n_train = self.sets[0][0].shape[0]
        self.block = n_train if memory == "full" else max(1, int(block_size))
        rows = min(self.block, n_train)
        self._jac = np.empty((rows * self.m, net.n_params))
        # full memory: the Jacobian and residuals of the last ``jejj`` point stay in
        # ``_jac``/``_res`` (``_at`` is that point), for the geodesic acceleration
        self._res = np.empty(rows * self.m)
        self._at: np.ndarray | None = None
        # per subset: forward buffers and an error buffer of one block
        self._fwd = []
        self._err = []
        for x_set, _ in self.sets:
            set_rows = min(self.block, x_set.shape[0])
            self._fwd.append(net._forward_buffers(set_rows))
            self._err.append(np.empty((set_rows, self.m)))
        # passes over the whole training set (one block) add the first bias in the product
        if rows == n_train:
            self._fwd[0].bind(net, self.sets[0][0])
        self._probe_fwd = net._forward_buffers(rows)
        self._probe_err = np.empty((rows, self.m))
        # the training-set forward pass held in ``_fwd[0]`` (one block only), the array it was
        # made for and a copy of it (the pass is reused only for that array, unchanged)
        self._fwd_at: np.ndarray | None = None
        self._fwd_ref: np.ndarray | None = None
        self._fwd_ns: list[np.ndarray] = []
        self._fwd_acts: list[np.ndarray] = []

    def _slices(self, n: int) -> list[slice]:
        return [slice(i, min(i + self.block, n)) for i in range(0, n, self.block)]

    def _train_forward(self, theta: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Forward pass of the whole training set (one block) into ``_fwd[0]``, reused."""
        # a trial point is a new array: the identity test spares the comparison for the others
        if theta is self._fwd_ref and np.array_equal(self._fwd_at, theta):
            return self._fwd_ns, self._fwd_acts
        self._fwd_ns, self._fwd_acts = self.net._forward(self.sets[0][0], theta, self._fwd[0])
        self._fwd_ref, self._fwd_at = theta, theta.copy()
        return self._fwd_ns, self._fwd_acts

    def sse_out(self, theta: np.ndarray, which: int) -> np.ndarray:
        """Per-output SSE of the normalised errors of set ``which`` (0 train, 1 val, 2 test)."""
        xp, tp = self.sets[which]
        if xp.shape[0] <= self.block:
            if which == 0:
                y = self._train_forward(theta)[1][-1]
            else:
                y = self.net._forward(xp, theta, self._fwd[which])[1][-1]
            e = np.subtract(tp, y, out=self._err[which][: xp.shape[0]])
            return np.einsum("pm,pm->m", e, e)
        if which == 0:
            self._fwd_ref = self._fwd_at = None  # the buffers are about to hold blocks
        s = np.zeros(self.m)
        for sl in self._slices(xp.shape[0]):
            y = self.net._forward(xp[sl], theta, self._fwd[which])[1][-1]
            e = np.subtract(tp[sl], y, out=self._err[which][: sl.stop - sl.start])
            s += np.einsum("pm,pm->m", e, e)
        return s

    def mse(self, theta: np.ndarray, which: int) -> float:
        """MSE in performance units of a set (NaN when empty)."""
        n = self.sets[which][1].size
        if n == 0:
            return math.nan
        return float(self.sse_out(theta, which) @ self.scale2) / n

    def jejj(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(per-output normalised SSE, Jᵀe, JᵀJ)`` of the training set, e = scaled errors."""
        xp, tp = self.sets[0]
        n = self.net.n_params
        je = np.zeros(n)
        jj = np.zeros((n, n))
        s = np.zeros(self.m)
        single = self.block >= xp.shape[0]
        if not single:
            self._fwd_ref = self._fwd_at = None
        for sl in self._slices(xp.shape[0]):
            rows = (sl.stop - sl.start) * self.m
            if single:
                fwd = self._train_forward(theta)
            else:
                fwd = self.net._forward(xp[sl], theta, self._fwd[0])
            jac, y = self.net._jacobian_processed(
                xp[sl], theta, self.scale, self._jac[:rows], forward=fwd
            )
            e = np.subtract(tp[sl], y, out=self._err[0][: sl.stop - sl.start])
            s += np.einsum("pm,pm->m", e, e)
            r = np.multiply(e, self.scale, out=self._res[:rows].reshape(e.shape)).reshape(-1)
            # J here is d(scale·y)/dθ = −d e/dθ, so Jᵀe (MATLAB's je) = −Jᵀr
            je -= jac.T @ r
            jj += jac.T @ jac
        self._at = theta.copy() if single else None
        return s, je, jj

    def geodesic_rhs(
        self, theta: np.ndarray, velocity: np.ndarray, h: float, jj: np.ndarray
    ) -> np.ndarray:
        """``Jₑᵀ r_vv`` of the training set (e = scaled errors, Jₑ = ∂e/∂θ), unnormalised.

        ``r_vv = (2/h)[(e(θ + hv) − e(θ))/h − Jₑv]`` is the second directional derivative of the
        errors along ``v``, and ``Jₑᵀ r_vv = (2/h)[Jₑᵀ(e(θ + hv) − e(θ))/h − JₑᵀJₑ v]`` needs one
        error evaluation and one product with ``Jₑᵀ`` (``jj`` = JₑᵀJₑ at θ). Full memory reuses the
        Jacobian and errors of the last :meth:`jejj` call at ``theta``; lean memory recomputes
        them block by block (one Jacobian pass per call).
        """
        xp, tp = self.sets[0]
        probe = theta + h * velocity
        jt_diff = np.zeros(self.net.n_params)
        stored = self._at is not None and np.array_equal(self._at, theta)
        if not stored:
            self._at = None  # the buffers are about to hold another point's Jacobian
            self._fwd_ref = self._fwd_at = None
        for sl in self._slices(xp.shape[0]):
            p = sl.stop - sl.start
            rows = p * self.m
            if stored:
                jac, r = self._jac[:rows], self._res[:rows]
            else:
                fwd = self.net._forward(xp[sl], theta, self._fwd[0])
                jac, y = self.net._jacobian_processed(
                    xp[sl], theta, self.scale, self._jac[:rows], forward=fwd
                )
                r = ((tp[sl] - y) * self.scale).reshape(-1)
            if stored and self.block >= xp.shape[0]:
                y_h = self._train_forward(probe)[1][-1]
            else:
                y_h = self.net._forward(xp[sl], probe, self._probe_fwd)[1][-1]
            e_h = np.subtract(tp[sl], y_h, out=self._probe_err[:p])
            e_h *= self.scale
            diff = e_h.reshape(-1)
            diff -= r
            # Jₑ = −jac
            jt_diff -= jac.T @ diff
        return (2.0 / h) * (jt_diff / h - jj @ velocity)

    def grad(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(per-output normalised SSE, ∂SSE/∂θ)`` of the training set."""
        xp, tp = self.sets[0]
        g = np.zeros(self.net.n_params)
        s = np.zeros(self.m)
        for sl in self._slices(xp.shape[0]):
            sb, gb = self.net._gradient_processed(xp[sl], tp[sl], self.scale, theta)
            g += gb
            s += sb
        return s, g


# ---------------------------------------------------------------------- training


@dataclass
class _State:
    theta: np.ndarray
    sse_out: np.ndarray = field(default_factory=lambda: np.zeros(0))
    perf: float = math.nan
    vperf: float = math.nan
    tperf: float = math.nan
    gradient: float = math.nan
    mu: float = math.nan
    je: np.ndarray | None = None
    jj: np.ndarray | None = None
    g: np.ndarray | None = None
    detail: str = ""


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
    gd_family = algorithm in ("gd", "gdm", "gda", "gdx")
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
    obj = _Objective(net, xp, tp, parts, scale, memory, block_size)
    has_val = parts[1].size > 0
    n_err = obj.n_err
    gain2 = net.output_scale("none") ** 2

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

    uses_jacobian = algorithm in ("lm", "br", "gauss-newton")
    uses_mu = algorithm in ("lm", "br")

    def evaluate(theta: np.ndarray) -> _State:
        st = _State(theta=theta)
        if not np.isfinite(theta).all():
            st.sse_out = np.full(obj.m, math.nan)
            st.perf = st.vperf = st.tperf = st.gradient = math.nan
            return st
        with np.errstate(over="ignore", invalid="ignore"):
            if uses_jacobian:
                st.sse_out, st.je, st.jj = obj.jejj(theta)
                st.gradient = 2.0 * float(np.linalg.norm(st.je)) / n_err
            else:
                st.sse_out, g = obj.grad(theta)
                st.g = g / n_err
                st.gradient = float(np.linalg.norm(st.g))
            st.perf = float(st.sse_out @ obj.scale2) / n_err
            st.vperf = obj.mse(theta, 1)
            st.tperf = obj.mse(theta, 2)
        return st

    rows: dict[str, list[float]] = {c: [] for c in _COLUMNS}
    extra: dict[str, list[float]] = {}
    start = _time.perf_counter()
    st = evaluate(net.params.copy())
    st.mu = mu if uses_mu else math.nan
    best = {
        "theta": st.theta.copy(),
        "perf": st.perf,
        "vperf": st.vperf,
        "tperf": st.tperf,
        "epoch": 0,
    }
    val_fail = 0
    stop = ""
    detail = ""
    n_fev = 0  # LM: training-set error evaluations outside the Jacobian passes

    # algorithm state
    n_par = net.n_params
    velocity = np.zeros(n_par)
    adam_m = np.zeros(n_par)
    adam_v = np.zeros(n_par)
    br: dict[str, float] = {}
    if algorithm == "br":
        ssw = float(st.theta @ st.theta)
        sse = float(st.sse_out @ obj.scale2)
        gam = float(n_par)
        beta = 1.0 if sse == 0 else (n_err - gam) / (2.0 * sse)
        if beta <= 0:
            beta = 1.0
        alpha = 1.0 if ssw == 0 else gam / (2.0 * ssw)
        br = {"alpha": alpha, "beta": beta, "gamma": gam, "ssw": ssw}
        br["objective"] = beta * sse + alpha * ssw
        st.gradient = 2.0 * float(np.linalg.norm(beta * st.je + alpha * st.theta))

    for epoch in range(int(epochs) + 1):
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
        elif elapsed >= time_limit:
            stop = STOP_REASONS["time"]
        elif st.gradient <= min_grad:
            stop = STOP_REASONS["min_grad"]
        elif uses_mu and st.mu >= mu_max:
            stop = STOP_REASONS["mu_max"]
        elif val_fail >= max_fail:
            stop = STOP_REASONS["validation"]
        perf_norm = float(st.sse_out.sum()) / n_err
        perf_orig = float(st.sse_out @ gain2) / n_err
        row = {
            "epoch": epoch,
            "time": elapsed,
            "perf": st.perf,
            "vperf": st.vperf,
            "tperf": st.tperf,
            "mu": st.mu,
            "gradient": st.gradient,
            "val_fail": val_fail,
            "perf_normalized": perf_norm,
            "perf_original": perf_orig,
        }
        for k, v in row.items():
            rows[k].append(v)
        if gd_family:
            extra.setdefault("lr", []).append(lr)
        for k, v in br.items():
            extra.setdefault(k, []).append(v)
        if algorithm == "lm":
            extra.setdefault("nfev", []).append(n_fev)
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

        # ------------------------------------------------------------ one epoch
        theta = st.theta
        cur_mu = st.mu
        new: _State | None = None
        if algorithm == "lm":
            # cost c = MSE/2: gradient je/N, Gauss–Newton matrix jj/N (MATLAB's scaling)
            jj_n = st.jj / n_err
            je_n = st.je / n_err
            neg_je_n = -je_n
            rule.mu = cur_mu
            accepted = None
            while not rule.exhausted:
                # one factorisation per μ: the velocity and the acceleration share it
                factor = factor_damped(jj_n, rule.mu)
                step = factor.solve(neg_je_n)
                usable = True
                if geodesic:
                    with np.errstate(over="ignore", invalid="ignore"):
                        jt_rvv = obj.geodesic_rhs(theta, step, geodesic_step, st.jj)
                    n_fev += 1
                    geo = geodesic_acceleration(factor, step, jt_rvv / n_err, geodesic_alpha)
                    usable, step = geo.usable, geo.step
                rho = -math.inf
                ok = False
                if usable:
                    trial = theta + step
                    with np.errstate(over="ignore", invalid="ignore"):
                        perf2 = float(obj.sse_out(trial, 0) @ obj.scale2) / n_err
                    n_fev += 1
                    ok = perf2 < st.perf
                    if rule.needs_ratio:
                        pred = -float(je_n @ step + 0.5 * step @ (jj_n @ step))
                        actred = 0.5 * (st.perf - perf2) if math.isfinite(perf2) else -math.inf
                        rho = actred / pred if pred > 0 else (math.inf if ok else -math.inf)
                rule.update(ok, rho)
                if ok:
                    accepted = trial
                    break
            cur_mu = rule.mu
            new = evaluate(accepted) if accepted is not None else _reuse(st)
            new.mu = cur_mu
        elif algorithm == "br":
            alpha, beta = br["alpha"], br["beta"]
            lhs = beta * st.jj
            lhs[np.diag_indices(n_par)] += alpha
            rhs = beta * st.je + alpha * theta
            accepted = None
            rule.mu = cur_mu
            while not rule.exhausted:
                step = solve_damped(lhs, rhs, rule.mu)
                trial = theta + step
                with np.errstate(over="ignore", invalid="ignore"):
                    sse2 = float(obj.sse_out(trial, 0) @ obj.scale2)
                    ssw2 = float(trial @ trial)
                    f2 = beta * sse2 + alpha * ssw2
                ok = f2 < br["objective"]
                rule.update(ok)
                if ok:
                    accepted = trial
                    break
            cur_mu = rule.mu
            new = evaluate(accepted) if accepted is not None else _reuse(st)
            new.mu = cur_mu
            if accepted is not None and cur_mu <= mu_max:
                sse = float(new.sse_out @ obj.scale2)
                ssw = float(accepted @ accepted)
                hess = beta * new.jj
                hess[np.diag_indices(n_par)] += alpha
                try:
                    trace_inv = float(np.trace(np.linalg.inv(hess)))
                    gam = n_par - alpha * trace_inv
                except np.linalg.LinAlgError:
                    gam = br["gamma"]
                alpha = 1.0 if ssw == 0 else gam / (2.0 * ssw)
                beta_new = 1.0 if sse == 0 else (n_err - gam) / (2.0 * sse)
                beta = beta_new if beta_new > 0 else beta
                br.update(alpha=alpha, beta=beta, gamma=gam, ssw=ssw)
                br["objective"] = beta * sse + alpha * ssw
            new.gradient = 2.0 * float(
                np.linalg.norm(br["beta"] * new.je + br["alpha"] * new.theta)
            )
        elif algorithm == "gauss-newton":
            step = solve_damped(st.jj / n_err, st.je / n_err, 0.0)
            new = evaluate(theta + step)
        elif algorithm == "newton":
            with np.errstate(over="ignore", invalid="ignore"):
                hess = _fd_hessian(net, obj.sets[0][0], obj.sets[0][1], obj.scale, theta) / n_err
            try:
                if not np.all(np.isfinite(hess)):
                    raise np.linalg.LinAlgError("non-finite Hessian")
                step = np.linalg.solve(hess, -st.g)
            except np.linalg.LinAlgError as exc:
                new = _reuse(st)
                new.detail = f"Newton step failed: {exc}"
            else:
                new = evaluate(theta + step)
        elif gd_family:
            direction = -st.g
            if momentum > 0:
                dx = momentum * velocity + (1.0 - momentum) * lr * direction
            else:
                dx = lr * direction
            trial = theta + dx
            if adaptive_lr:
                with np.errstate(over="ignore", invalid="ignore"):
                    perf2 = float(obj.sse_out(trial, 0) @ obj.scale2) / n_err
                if not perf2 / st.perf <= max_perf_inc:
                    lr *= lr_dec
                    velocity[:] = 0.0
                    new = _reuse(st)
                else:
                    if perf2 < st.perf:
                        lr *= lr_inc
                    velocity = dx
                    new = evaluate(trial)
            else:
                velocity = dx
                new = evaluate(trial)
        elif algorithm == "adam":
            b1, b2 = adam_betas
            t_step = epoch + 1
            adam_m = b1 * adam_m + (1.0 - b1) * st.g
            adam_v = b2 * adam_v + (1.0 - b2) * st.g * st.g
            m_hat = adam_m / (1.0 - b1**t_step)
            v_hat = adam_v / (1.0 - b2**t_step)
            new = evaluate(theta - lr * m_hat / (np.sqrt(v_hat) + adam_eps))
        assert new is not None
        if not uses_mu:
            new.mu = math.nan
        st = new

        # ------------------------------------------------------------ best network
        if has_val:
            if st.vperf < best["vperf"] or (math.isnan(best["vperf"]) and math.isfinite(st.vperf)):
                best = {
                    "theta": st.theta.copy(),
                    "perf": st.perf,
                    "vperf": st.vperf,
                    "tperf": st.tperf,
                    "epoch": epoch + 1,
                }
                val_fail = 0
            elif not st.vperf <= best["vperf"]:
                val_fail += 1
        elif (
            algorithm == "br"
            or (math.isfinite(st.perf) and st.perf <= best["perf"])
            or (math.isnan(best["perf"]))
        ):
            if math.isfinite(st.perf):
                best = {
                    "theta": st.theta.copy(),
                    "perf": st.perf,
                    "vperf": st.vperf,
                    "tperf": st.tperf,
                    "epoch": epoch + 1,
                }

    if algorithm == "br" and has_val and not math.isfinite(max_fail):
        # trainbr with validation stops disabled returns the final network
        best = {
            "theta": st.theta.copy(),
            "perf": st.perf,
            "vperf": st.vperf,
            "tperf": st.tperf,
            "epoch": int(rows["epoch"][-1]),
        }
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


def _reuse(st: _State) -> _State:
    """The state after an epoch that changed nothing (no accepted step)."""
    return _State(
        theta=st.theta,
        sse_out=st.sse_out,
        perf=st.perf,
        vperf=st.vperf,
        tperf=st.tperf,
        gradient=st.gradient,
        mu=st.mu,
        je=st.je,
        jj=st.jj,
        g=st.g,
    )
