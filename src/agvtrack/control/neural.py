"""Neural-network control: the paper's two networks in the loop of its Figure 6.

Each loop of the two-loop structure (:class:`agvtrack.control.base.TwoLoopController`) gets a
:class:`NeuralChannel`: a feature extractor turns the error signal into the network's three
inputs, and an :class:`agvtrack.nn.MLP` maps them to the loop's motor voltage. The paper does not
state the inputs; two feature sets are offered:

``"fopid"`` (default)
    The FOPID's own pre-gain signals ``[e, I^λ e, D^μ e]`` (computed by
    :meth:`agvtrack.control.fopid.FOPIDChannel.terms` with the teacher's orders and filter), so
    the FOPID output is a function of the inputs (``kp e + ki I^λ e + kd D^μ e`` unsaturated)
    and a network can reproduce it exactly.
``"delays"``
    Tapped delays ``[e(k), e(k−1), e(k−2)]`` (zeros before the first sample). These carry no
    memory of the error history, so they cannot represent integral action: the FOPID output is
    *not* a function of them, and a network trained on them cannot reproduce the teacher.

Networks run with shared weights (``net(X)``) or with **per-member weights**: a parameter array
``(B, n_params)`` in MATLAB ``getwb`` order, one network per batch member, evaluated by one
batched forward pass (:func:`agvtrack.nn.batched.forward_members`; importing it from this module
is deprecated). That is what lets ``1 + n_params`` perturbed
controllers run in one simulation for a finite-difference Jacobian of the closed loop.

:class:`OnlineNeuralController` adds online Levenberg–Marquardt adaptation over a sliding
window (feedback-error learning against a FOPID running alongside on the same errors).
"""

from __future__ import annotations

import time as _time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from agvtrack.control.base import (
    CHANNEL_MLP,
    FEATURE_EXTRACTOR,
    Channel,
    Observation,
    PIDLaw,
    Topology,
    TwoLoopController,
    check_topology,
    unmix,
)
from agvtrack.control.wrappers import Recorder
from agvtrack.errors import ConfigError
from agvtrack.nn import MLP

# Deprecated import path: the per-member networks live in agvtrack.nn.batched; importing them
# from here keeps working.
from agvtrack.nn.batched import forward_members, jacobian_members, unpack_members
from agvtrack.optim.linalg import solve_damped_batch
from agvtrack.optim.lm import DampingRule
from agvtrack.optim.threads import blas_threads, check_threads

FeatureKind = Literal["fopid", "delays"]
FEATURES: tuple[str, ...] = ("fopid", "delays")
#: The two loops of a two-loop controller, in the order of their channels.
LOOPS = ("heading", "speed")

__all__ = [
    "FEATURES",
    "LOOPS",
    "FeatureExtractor",
    "NeuralChannel",
    "NeuralController",
    "OnlineLMSettings",
    "OnlineNeuralController",
    "SlidingWindowLM",
    "TeacherRecorder",
    "default_feature_options",
    "forward_members",
    "jacobian_members",
    "unpack_members",
]


# --------------------------------------------------------------------------- features
def default_feature_options(topology: Topology = "paper") -> dict[str, dict[str, float]]:
    """Orders and derivative filter of the default FOPID of ``topology``, per loop.

    Read at run time from :meth:`agvtrack.control.fopid.FOPIDController.default`, so the
    features always match the current teacher.
    """
    from agvtrack.control.fopid import FOPIDController

    teacher = FOPIDController.default(topology)
    out = {}
    for loop in ("heading", "speed"):
        channel = getattr(teacher, loop)
        out[loop] = {
            "lam": float(channel.lam),
            "mu": float(channel.mu),
            "derivative_filter": float(channel.derivative_filter),
            "realization": channel.realization,
        }
    return out


class FeatureExtractor:
    """Turns an error signal ``(B,)`` into the three network inputs ``(B, 3)`` sample by sample.

    Parameters
    ----------
    kind : {"fopid", "delays"}
        Feature set (see the module notes).
    lam, mu : float
        Integral and derivative orders of the ``"fopid"`` features (the teacher's).
    derivative_filter : float
        Derivative filter time constant [s] of the ``"fopid"`` features.
    realization : str
        Realisation of the fractional operators (as :class:`FOPIDChannel`).
    sample_time : float
        Sampling period [s].
    """

    compiled_law: ClassVar[str | None] = FEATURE_EXTRACTOR

    def __init__(
        self,
        kind: FeatureKind = "fopid",
        lam: float = 1.0,
        mu: float = 1.0,
        derivative_filter: float = 0.0,
        realization: str = "oustaloup",
        sample_time: float = 0.01,
    ) -> None:
        if kind not in FEATURES:
            raise ConfigError("controller.features", kind, f"one of {list(FEATURES)}")
        self.kind = kind
        self.options = {
            "lam": float(lam),
            "mu": float(mu),
            "derivative_filter": float(derivative_filter),
            "realization": realization,
        }
        self.sample_time = float(sample_time)
        self._fopid = None
        if kind == "fopid":
            from agvtrack.control.fopid import FOPIDChannel

            self._fopid = FOPIDChannel(
                kp=1.0,
                lam=lam,
                mu=mu,
                derivative_filter=derivative_filter,
                realization=realization,  # type: ignore[arg-type]
                sample_time=sample_time,
            )
        self._batch: int | None = None

    def law(self, dt: float) -> PIDLaw | None:
        """The ``"fopid"`` features' unit-gain FOPID law at the sampling period ``dt`` [s]
        (its operators and derivative filter, for the compiled loop and the exporters; a
        ``ConfigError`` unless ``dt`` is ``sample_time``); ``None`` for tapped delays."""
        return None if self._fopid is None else self._fopid.law(dt)

    def reset(self, batch_size: int) -> None:
        """Clear the memories for ``batch_size`` signals."""
        self._batch = int(batch_size)
        if self._fopid is not None:
            self._fopid.reset(batch_size)
        self._delays = np.zeros((self._batch, 3))

    def step(self, error: np.ndarray, dt: float) -> np.ndarray:
        """Advance one sample; return the features ``(B, 3)`` of this sample."""
        if self._batch is None:
            raise RuntimeError("FeatureExtractor.step called before reset(batch_size)")
        e = np.asarray(error, dtype=float)
        if self._fopid is not None:
            return np.stack(self._fopid.terms(e, dt), axis=-1)
        self._delays = np.concatenate([e[:, None], self._delays[:, :2]], axis=1)
        return self._delays.copy()

    def config(self) -> dict[str, Any]:
        """JSON-able description."""
        out: dict[str, Any] = {"kind": self.kind, "sample_time": self.sample_time}
        if self.kind == "fopid":
            out.update(self.options)
        return out


class TeacherRecorder(Recorder):
    """Run a two-loop teacher and record, at every sample, the features of its loop errors.

    What the neural controllers are trained on: per sample, ``features`` ``(B, K, 8)`` holds
    each loop's three features of its error (``extractors``, heading then speed), then the two
    loop errors ``(e_θ [rad], e_v [m/s])``; ``targets`` ``(B, K, 2)`` the teacher's two loop
    outputs [V] (its voltages, limit applied, through the inverse of its mixer). The compiled
    loop runs it when the teacher and both extractors have kernels
    (:func:`agvtrack.sim.neural_kernels.pack_teacher_recorder`); the objects' own states are
    then those of ``reset`` after the run, as for any compiled controller.

    Parameters
    ----------
    teacher : TwoLoopController
        Applied (it is the controller of the run).
    extractors : mapping of str to FeatureExtractor
        ``{"heading": ..., "speed": ...}``, at the teacher's sample time.
    """

    compiled_law: ClassVar[str | None] = "teacher_record"

    def __init__(
        self, teacher: TwoLoopController, extractors: Mapping[str, FeatureExtractor]
    ) -> None:
        if not isinstance(teacher, TwoLoopController):
            raise ConfigError("teacher", type(teacher).__name__, "a TwoLoopController")
        if set(extractors) != set(LOOPS):
            raise ConfigError("extractors", sorted(extractors), f"one per loop, {list(LOOPS)}")
        self.teacher = teacher
        self.extractors = {loop: extractors[loop] for loop in LOOPS}
        super().__init__(teacher, self._features_of, self._targets_of)

    def reset(self, batch_size: int) -> None:
        super().reset(batch_size)
        for extractor in self.extractors.values():
            extractor.reset(batch_size)

    def _features_of(self, obs: Observation) -> np.ndarray:
        errors = self.teacher.errors(obs)
        signals = [
            self.extractors[loop].step(error, self.teacher.sample_time)
            for loop, error in zip(LOOPS, errors, strict=True)
        ]
        return np.concatenate([*signals, np.stack(errors, axis=-1)], axis=-1)

    def _targets_of(self, obs: Observation, voltages: np.ndarray) -> np.ndarray:
        return np.stack(unmix(voltages, self.teacher.topology), axis=-1)

    def record_samples(self, times: np.ndarray, rows: np.ndarray) -> None:
        """Keep samples the compiled loop ran: ``rows`` ``(B, n, 10)``, per sample the 8
        features of :attr:`features` and the teacher's voltages ``E_R, E_L`` [V]."""
        for i, t in enumerate(times):
            self._times.append(float(t))
            self._features.append(rows[:, i, :8].copy())
            self._targets.append(np.stack(unmix(rows[:, i, 8:10], self.teacher.topology), axis=-1))


# --------------------------------------------------------------------------- the channel
class NeuralChannel(Channel):
    """One loop's network: features of the error → MLP → voltage.

    Parameters
    ----------
    net : MLP
        Trained network with 3 raw inputs and 1 output (its processing is applied).
    features : {"fopid", "delays"} or FeatureExtractor
        Input features; a string builds a :class:`FeatureExtractor` with ``feature_options``.
    feature_options : dict, optional
        ``lam, mu, derivative_filter, realization`` of the ``"fopid"`` features.
    params : ndarray, shape (B, n_params), optional
        Per-member weights (see :meth:`set_member_params`); ``None``: the network's own.
    sample_time : float
        Sampling period [s].
    """

    compiled_law: ClassVar[str | None] = CHANNEL_MLP

    def __init__(
        self,
        net: MLP,
        features: FeatureKind | FeatureExtractor = "fopid",
        feature_options: Mapping[str, Any] | None = None,
        params: np.ndarray | None = None,
        sample_time: float = 0.01,
    ) -> None:
        if not isinstance(net, MLP):
            raise ConfigError("controller.net", type(net).__name__, "an agvtrack.nn.MLP")
        if net.n_inputs != 3 or net.n_outputs != 1:
            raise ConfigError(
                "controller.net", f"{list(net.layer_sizes)} network", "3 inputs and 1 output"
            )
        self.net = net
        if isinstance(features, FeatureExtractor):
            self.features = features
        else:
            self.features = FeatureExtractor(
                features, sample_time=sample_time, **dict(feature_options or {})
            )
        self.params: np.ndarray | None = None
        if params is not None:
            self.set_member_params(params)
        self._batch: int | None = None
        self.last_features: np.ndarray | None = None
        self.last_output: np.ndarray | None = None

    def set_member_params(self, params: np.ndarray | None) -> None:
        """Use one parameter vector per batch member, shape ``(B, n_params)`` (None: shared)."""
        if params is None:
            self.params = None
            return
        params = np.asarray(params, dtype=float)
        if params.ndim != 2 or params.shape[1] != self.net.n_params:
            raise ValueError(f"params: got shape {params.shape}; expected (B, {self.net.n_params})")
        if not np.all(np.isfinite(params)):
            raise ValueError("params: contain NaN or inf")
        self.params = params.copy()

    def reset(self, batch_size: int) -> None:
        if self.params is not None and self.params.shape[0] != batch_size:
            raise ConfigError(
                "batch_size",
                batch_size,
                f"{self.params.shape[0]} (the number of per-member parameter vectors)",
            )
        self._batch = int(batch_size)
        self.features.reset(batch_size)

    def evaluate(self, features: np.ndarray, params: np.ndarray | None = None) -> np.ndarray:
        """Network output [V] for raw features ``(B, 3)`` (per-member when ``params`` is given)."""
        params = self.params if params is None else params
        if params is None:
            return self.net(features)[:, 0]
        xp = self.net.process_inputs(features)[:, None, :]
        y = forward_members(self.net, params, xp)[:, 0, :]
        return self.net.output_chain.reverse(y)[:, 0]

    def step(self, error: np.ndarray, dt: float) -> np.ndarray:
        if self._batch is None:
            raise RuntimeError("NeuralChannel.step called before reset(batch_size)")
        f = self.features.step(error, dt)
        u = self.evaluate(f)
        self.last_features = f
        self.last_output = u
        return u

    def config(self) -> dict[str, Any]:
        return {
            "type": "NeuralChannel",
            "layer_sizes": list(self.net.layer_sizes),
            "transfer": self.net.transfer,
            "features": self.features.config(),
            "per_member": self.params is not None,
        }


def _load_net(value: MLP | str | Path, field: str) -> MLP:
    if isinstance(value, MLP):
        return value
    if isinstance(value, str | Path):
        return MLP.load(value, field=field)
    raise ConfigError(field, value, "a path to a network JSON file (MLP.save) or an MLP")


# --------------------------------------------------------------------------- the controller
class NeuralController(TwoLoopController):
    """The paper's neural controller (Figure 6): an orientation net and a velocity net.

    Parameters
    ----------
    orientation : MLP
        Heading-loop network (paper: 3-7-1, tansig/purelin) → right motor (paper topology).
    velocity : MLP
        Speed-loop network (paper: 3-10-1, purelin/tansig) → left motor (paper topology).
    features : {"fopid", "delays"}
        Input features of both networks.
    feature_options : dict, optional
        ``{"heading": {...}, "speed": {...}}`` with ``lam, mu, derivative_filter, realization``
        of the ``"fopid"`` features; default: those of ``FOPIDController.default(topology)``.
    topology : {"paper", "mixer"}
        Motor pairing.
    sample_time : float
        Sampling period [s].
    voltage_limit : float, optional
        Symmetric motor voltage limit [V].
    name : str
        Label in results.
    """

    compiled_law: ClassVar[str | None] = "neural"

    def __init__(
        self,
        orientation: MLP,
        velocity: MLP,
        features: FeatureKind = "fopid",
        feature_options: Mapping[str, Mapping[str, Any]] | None = None,
        topology: Topology = "paper",
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        name: str = "nn",
    ) -> None:
        topology = check_topology(topology)
        if features not in FEATURES:
            raise ConfigError("controller.features", features, f"one of {list(FEATURES)}")
        if feature_options is None:
            feature_options = default_feature_options(topology) if features == "fopid" else {}
        for key in feature_options:
            if key not in ("heading", "speed"):
                raise ConfigError(
                    f"controller.feature_options.{key}", feature_options[key], "heading or speed"
                )
        self.feature_kind = features
        self.feature_options = {k: dict(v) for k, v in feature_options.items()}
        super().__init__(
            NeuralChannel(
                orientation, features, self.feature_options.get("heading"), None, sample_time
            ),
            NeuralChannel(velocity, features, self.feature_options.get("speed"), None, sample_time),
            topology=topology,
            sample_time=sample_time,
            voltage_limit=voltage_limit,
            name=name,
        )

    @classmethod
    def from_config(
        cls,
        orientation: str | Path | MLP | None = None,
        velocity: str | Path | MLP | None = None,
        features: FeatureKind = "fopid",
        topology: Topology = "paper",
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        feature_options: Mapping[str, Mapping[str, Any]] | None = None,
        name: str = "nn",
    ) -> NeuralController:
        """Build from saved networks (``MLP.save`` JSON files), for configs and the CLI.

        Raises
        ------
        ConfigError
            If a path is missing; :class:`~agvtrack.errors.ModelFileError` for a bad file.
        """
        if orientation is None or velocity is None:
            missing = "orientation" if orientation is None else "velocity"
            raise ConfigError(
                f"controller.{missing}", None, "a path to a network JSON file (MLP.save)"
            )
        return cls(
            _load_net(orientation, "controller.orientation"),
            _load_net(velocity, "controller.velocity"),
            features=features,
            feature_options=feature_options,
            topology=topology,
            sample_time=sample_time,
            voltage_limit=voltage_limit,
            name=name,
        )

    @property
    def orientation(self) -> MLP:
        """The heading-loop network."""
        return self.heading.net

    @property
    def velocity(self) -> MLP:
        """The speed-loop network."""
        return self.speed.net

    @property
    def n_params(self) -> int:
        """Number of weights of both networks (orientation first)."""
        return self.orientation.n_params + self.velocity.n_params

    def get_params(self) -> np.ndarray:
        """The two networks' parameters concatenated, orientation first."""
        return np.concatenate([self.orientation.get_params(), self.velocity.get_params()])

    def set_member_params(self, theta: np.ndarray | None) -> None:
        """Per-member weights of both networks: ``theta (B, n_orient + n_vel)`` (None: shared)."""
        if theta is None:
            self.heading.set_member_params(None)
            self.speed.set_member_params(None)
            return
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        n1 = self.orientation.n_params
        if theta.shape[-1] != self.n_params:
            raise ValueError(f"theta: got shape {theta.shape}; expected (B, {self.n_params})")
        self.heading.set_member_params(theta[:, :n1])
        self.speed.set_member_params(theta[:, n1:])

    def with_params(self, theta: np.ndarray, name: str | None = None) -> NeuralController:
        """A copy whose networks carry the concatenated parameter vector ``theta``."""
        n1 = self.orientation.n_params
        o, v = self.orientation.copy(), self.velocity.copy()
        o.set_params(theta[:n1])
        v.set_params(theta[n1:])
        return NeuralController(
            o,
            v,
            self.feature_kind,
            self.feature_options,
            self.topology,
            self.sample_time,
            self.voltage_limit,
            self.name if name is None else name,
        )

    def config(self) -> dict[str, Any]:
        out = super().config()
        out["features"] = self.feature_kind
        out["feature_options"] = self.feature_options
        return out


# --------------------------------------------------------------------------- online LM
@dataclass(frozen=True)
class OnlineLMSettings:
    """Settings of online LM adaptation over a sliding window.

    Attributes
    ----------
    window : int
        Samples in the sliding window (per member and loop).
    update_period : int
        Samples between updates.
    min_samples : int
        No update before the window holds this many samples.
    mu, mu_dec, mu_inc, mu_max : float
        Initial damping and its factors on accepted/rejected trials, and its ceiling.
    max_trials : int
        Trial steps per update (μ grows after each rejected one).
    max_step_norm : float
        Largest Euclidean norm of a weight step (longer steps are scaled down).
    target : {"fopid", "error"}
        ``"fopid"``: targets are the outputs of the FOPID running alongside on the same errors
        (feedback-error learning against the teacher). ``"error"``: targets are the network's
        own output plus ``error_gain · e``, pushing the output in the direction that reduces the
        tracking error (both loops have positive sensitivity: more E_R turns left, more E_L
        speeds up).
    error_gain : float
        Gain of the ``"error"`` targets [V per error unit].
    threads : int or None
        BLAS threads during an update (:func:`agvtrack.optim.threads.blas_threads`; 1: the same
        bits whatever ``OPENBLAS_NUM_THREADS`` is; ``None``: the environment's setting).
    """

    window: int = 200
    update_period: int = 10
    min_samples: int = 50
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    max_trials: int = 4
    max_step_norm: float = 0.5
    target: Literal["fopid", "error"] = "fopid"
    error_gain: float = 5.0
    threads: int | None = 1

    def __post_init__(self) -> None:
        for name in ("window", "update_period", "min_samples", "max_trials"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ConfigError(f"online.{name}", value, "an integer >= 1")
        if self.min_samples > self.window:
            raise ConfigError("online.min_samples", self.min_samples, "at most online.window")
        for name in ("mu", "mu_max", "max_step_norm", "error_gain"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"online.{name}", value, "a finite number > 0")
        if not 0 < self.mu_dec < 1:
            raise ConfigError("online.mu_dec", self.mu_dec, "a factor in (0, 1)")
        if not self.mu_inc > 1:
            raise ConfigError("online.mu_inc", self.mu_inc, "a factor > 1")
        if self.target not in ("fopid", "error"):
            raise ConfigError("online.target", self.target, "'fopid' or 'error'")
        check_threads(self.threads, "online.threads")

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain dict."""
        return asdict(self)


class SlidingWindowLM:
    """Online Levenberg–Marquardt of B per-member networks on a sliding window of samples.

    The generic piece of online adaptation: a window of the last ``settings.window`` (input,
    target) pairs per member, and :meth:`update`, one damped LM step per member on that window
    (MATLAB ``trainlm``'s damping rule, one μ per member, the same rule object as offline
    training). :class:`OnlineNeuralController` runs one per loop; the adaptive tracker of
    :mod:`agvtrack.control.adaptive_tracker` runs one for its correction network.

    Parameters
    ----------
    net : MLP
        Structure and processing of the adapted networks (its own weights are not used).
    settings : OnlineLMSettings
        Window, update and damping settings (``target``/``error_gain`` are the caller's).
    batch : int
        Number of members B.
    """

    def __init__(self, net: MLP, settings: OnlineLMSettings, batch: int) -> None:
        self.net = net
        self.s = settings
        self.features = np.zeros((batch, settings.window, net.n_inputs))
        self.targets = np.zeros((batch, settings.window, net.n_outputs))
        self.count = 0
        self.rule = DampingRule.members(
            "matlab",
            np.full(batch, settings.mu),
            mu_dec=settings.mu_dec,
            mu_inc=settings.mu_inc,
            mu_ceiling=settings.mu_max,
            names=("online.mu_dec", "online.mu_inc"),
        )
        self.scale = self.net.output_scale("none")  # d(raw)/d(processed) per output

    def push(self, features: np.ndarray, targets: np.ndarray) -> None:
        """Add one sample per member: raw inputs ``(B, n_in)``, raw targets ``(B,)``/``(B, M)``."""
        k = self.count % self.s.window
        self.features[:, k] = features
        self.targets[:, k] = np.reshape(targets, self.targets[:, k].shape)
        self.count += 1

    def window_data(self) -> tuple[np.ndarray, np.ndarray]:
        """Processed inputs ``(B, N, n_in')`` and targets ``(B, N, M')`` of the window."""
        n = min(self.count, self.s.window)
        b = self.features.shape[0]
        f = self.features[:, :n].reshape(b * n, -1)
        xp = self.net.process_inputs(f).reshape(b, n, -1)
        y = self.targets[:, :n].reshape(b * n, -1)
        tp = self.net.process_targets(y).reshape(b, n, -1)
        return xp, tp

    def mse(self, theta: np.ndarray, xp: np.ndarray, tp: np.ndarray) -> np.ndarray:
        """Window MSE of each member (original units)."""
        e = (tp - forward_members(self.net, theta, xp)) * self.scale
        return np.mean(e * e, axis=(1, 2))

    @property
    def mu(self) -> np.ndarray:
        """Current damping factor of each member."""
        return self.rule.mu

    def update(self, theta: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """One LM update of every member; returns the new weights and a log row."""
        with blas_threads(self.s.threads):
            return self._update(theta)

    def _update(self, theta: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        xp, tp = self.window_data()
        jac, y = jacobian_members(self.net, theta, xp, self.scale)
        b, n_rows = jac.shape[:2]
        r = ((tp - y) * self.scale).reshape(b, n_rows)
        mse0 = np.mean(r * r, axis=1)
        jtj = np.einsum("bri,brj->bij", jac, jac) / n_rows
        jtr = np.einsum("bri,br->bi", jac, r) / n_rows
        accepted = np.zeros(b, dtype=bool)
        mse1 = mse0.copy()
        step_norm = np.zeros(b)
        new = theta.copy()
        for _ in range(self.s.max_trials):
            pending = ~accepted & self.rule.active()
            if not pending.any():
                break
            delta = solve_damped_batch(jtj[pending], jtr[pending], self.mu[pending])
            norm = np.linalg.norm(delta, axis=1)
            shrink = self.s.max_step_norm / np.maximum(norm, self.s.max_step_norm)
            delta *= shrink[:, None]
            trial = theta[pending] + delta
            mse_trial = self.mse(trial, xp[pending], tp[pending])
            ok = np.isfinite(mse_trial) & (mse_trial < mse0[pending])
            idx = np.flatnonzero(pending)
            good = idx[ok]
            new[good] = trial[ok]
            mse1[good] = mse_trial[ok]
            step_norm[good] = np.minimum(norm[ok], self.s.max_step_norm)
            accepted[good] = True
            self.rule.update_members(idx, ok)
        return new, {
            "mse_before": mse0,
            "mse_after": mse1,
            "accepted": accepted,
            "step_norm": step_norm,
            "mu": self.mu.copy(),
        }


class _OnlineLoop(SlidingWindowLM):
    """Sliding window and LM state of one loop of :class:`OnlineNeuralController`."""

    def __init__(self, channel: NeuralChannel, settings: OnlineLMSettings, batch: int) -> None:
        super().__init__(channel.net, settings, batch)
        self.channel = channel


class OnlineNeuralController(NeuralController):
    """A :class:`NeuralController` whose networks keep adapting by LM while tracking.

    Every ``settings.update_period`` samples, each loop's network (per batch member) takes one
    Levenberg–Marquardt update on the last ``settings.window`` samples of (features, target):
    the damped system ``(JᵀJ/N + μI)Δ = Jᵀr/N`` on the window residuals (original units), a
    step longer than ``max_step_norm`` scaled down, and the step kept only if the window MSE
    drops (otherwise μ grows and up to ``max_trials`` trials are made). The targets come from a
    FOPID (``teacher``) fed the same errors but not applied (its integrators see the applied
    voltage limit for anti-windup), or from the tracking error (``target="error"``).

    Parameters
    ----------
    orientation, velocity : MLP
        Initial networks (copied; per-member weights evolve from them).
    teacher : TwoLoopController
        The FOPID whose channels provide the targets (typically
        ``FOPIDController.default("paper")``); it is reset with the controller.
    settings : OnlineLMSettings, optional
    **kwargs
        As :class:`NeuralController`.

    Attributes
    ----------
    log : dict of str to list
        Per update: ``t``, and per loop (``heading_*``, ``speed_*``) ``mse_before``,
        ``mse_after``, ``accepted``, ``step_norm``, ``mu`` (arrays of shape (B,)), and
        ``wall_ms`` (milliseconds of the update of both loops, all members).
    """

    compiled_law: ClassVar[str | None] = "online_neural"

    def __init__(
        self,
        orientation: MLP,
        velocity: MLP,
        teacher: TwoLoopController,
        settings: OnlineLMSettings | None = None,
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("name", "nn_online")
        super().__init__(orientation.copy(), velocity.copy(), **kwargs)
        self.teacher = teacher
        self.settings = settings or OnlineLMSettings()
        self.log: dict[str, list[Any]] = {}

    def reset(self, batch_size: int) -> None:
        b = int(batch_size)
        self.heading.set_member_params(np.tile(self.orientation.params, (b, 1)))
        self.speed.set_member_params(np.tile(self.velocity.params, (b, 1)))
        super().reset(b)
        self.teacher.reset(b)
        self._loops = {
            "heading": _OnlineLoop(self.heading, self.settings, b),
            "speed": _OnlineLoop(self.speed, self.settings, b),
        }
        self._k = 0
        self.log = {"t": [], "wall_ms": []}
        for loop in self._loops:
            for key in ("mse_before", "mse_after", "accepted", "step_norm", "mu"):
                self.log[f"{loop}_{key}"] = []

    def step(self, obs: Observation) -> np.ndarray:
        voltages = super().step(obs)
        # The teacher runs alongside on the same observation (its own limit and anti-windup);
        # its voltages, seen through this controller's mixer, are the loops' targets.
        teacher = self.teacher.step(obs) if self.settings.target == "fopid" else None
        self._learn(
            float(obs.t), self.heading.last_features, self.speed.last_features, teacher, voltages
        )
        return voltages

    def learn_samples(
        self,
        times: np.ndarray,
        heading_features: np.ndarray,
        speed_features: np.ndarray,
        teacher_voltages: np.ndarray,
        voltages: np.ndarray,
    ) -> bool:
        """The learning of :meth:`step` for samples its law ran elsewhere (the compiled loop).

        Parameters
        ----------
        times : ndarray, shape (n,)
            Sample times [s].
        heading_features, speed_features : ndarray, shape (B, n, 3)
            Each loop's raw network inputs at those samples.
        teacher_voltages : ndarray, shape (B, n, 2)
            The teacher's voltages [V] (not read with ``target="error"``).
        voltages : ndarray, shape (B, n, 2)
            This controller's voltages [V] (its own limit applied).

        Returns
        -------
        bool
            Whether the networks' weights changed (an update was made).
        """
        changed = False
        use_teacher = self.settings.target == "fopid"
        for i, t in enumerate(times):
            changed |= self._learn(
                float(t),
                heading_features[:, i],
                speed_features[:, i],
                teacher_voltages[:, i] if use_teacher else None,
                voltages[:, i],
            )
        return changed

    def _learn(
        self,
        t: float,
        heading_features: np.ndarray,
        speed_features: np.ndarray,
        teacher_voltages: np.ndarray | None,
        voltages: np.ndarray,
    ) -> bool:
        """Push one sample's (features, target) pairs; update every ``update_period`` samples."""
        if teacher_voltages is not None:
            t_heading, t_speed = unmix(teacher_voltages, self.topology)
        else:
            # the errors are the features' first column (e_θ, e_v)
            applied_heading, applied_speed = unmix(voltages, self.topology)
            gain = self.settings.error_gain
            t_heading = applied_heading + gain * heading_features[:, 0]
            t_speed = applied_speed + gain * speed_features[:, 0]
        self._loops["heading"].push(heading_features, t_heading)
        self._loops["speed"].push(speed_features, t_speed)
        self._k += 1
        s = self.settings
        if self._k % s.update_period != 0 or self._loops["heading"].count < s.min_samples:
            return False
        start = _time.perf_counter()
        rows = {}
        for name, loop in self._loops.items():
            channel = loop.channel
            new, row = loop.update(channel.params)
            channel.params = new
            rows[name] = row
        self.log["wall_ms"].append(1e3 * (_time.perf_counter() - start))
        self.log["t"].append(t)
        for name, row in rows.items():
            for key, value in row.items():
                self.log[f"{name}_{key}"].append(value)
        return True

    def log_arrays(self) -> dict[str, np.ndarray]:
        """The update log as arrays (per-member entries of shape ``(n_updates, B)``)."""
        return {k: np.asarray(v) for k, v in self.log.items()}

    def member_params(self) -> np.ndarray:
        """Current per-member weights of both networks, shape ``(B, n_params)``."""
        return np.concatenate([self.heading.params, self.speed.params], axis=1)

    def config(self) -> dict[str, Any]:
        out = super().config()
        out["online"] = self.settings.to_dict()
        out["teacher"] = self.teacher.config()
        return out
