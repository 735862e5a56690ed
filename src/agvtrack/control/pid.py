"""Discrete PID: a batch-first channel with a filtered derivative and anti-windup, and the
two-loop PID controller of the paper (or with the sum/difference mixer).

Discretisation (sampling period ``h``, sample index ``k``), all terms backward Euler::

    P_k = kp e_k
    I_k = I_{k-1} + ki h e_k                                  (+ anti-windup correction)
    D_k = (τ_f D_{k-1} + kd (e_k − e_{k-1})) / (τ_f + h)      (kd s / (1 + τ_f s))
    u_k = clip(P_k + I_k + D_k, lo, hi)

With ``τ_f = 0`` the derivative is the plain backward difference ``kd (e_k − e_{k-1}) / h``. On
the first sample after :meth:`PIDChannel.reset` the previous error is taken equal to the current
one, so a non-zero initial error gives no derivative kick.

Anti-windup
-----------
``"clamp"`` (conditional integration)
    The integrator step ``ki h e_k`` is skipped where the output is saturated (by the channel's
    own ``output_limits`` or, through :meth:`PIDChannel.feedback`, by the actuator) and the step
    would push it further into saturation.
``"back_calculation"``
    After each sample the integrator is corrected by ``(h / T_t)(u_applied − u_unsaturated)``
    with the tracking time ``T_t`` (default ``sqrt(T_i T_d)`` with ``T_i = kp/ki`` and
    ``T_d = kd/kp``, or ``T_i`` without derivative action; never below ``h``).
``"none"``
    The integrator always integrates.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, ClassVar, Literal, Self, TypedDict, Unpack, get_args

import numpy as np
from numpy.typing import ArrayLike

from agvtrack._validate import finite, number_or_array
from agvtrack.control.base import (
    CHANNEL_PID,
    TOPOLOGIES,
    Channel,
    PIDLaw,
    Topology,
    TwoLoopController,
    check_batch,
    check_topology,
    plain,
)
from agvtrack.errors import ConfigError

__all__ = [
    "ANTI_WINDUP",
    "DEFAULT_GAINS",
    "LoopGains",
    "OperatorOptions",
    "PIDChannel",
    "PIDController",
    "PIDGains",
    "TunedTwoLoopController",
]

AntiWindup = Literal["clamp", "back_calculation", "none"]
ANTI_WINDUP: tuple[str, ...] = get_args(AntiWindup)
Realization = Literal["oustaloup", "refined", "gl"]


class OperatorOptions(TypedDict, total=False):
    """The keyword arguments of :class:`~agvtrack.control.fopid.FOPIDChannel` that realise
    its fractional operators.

    :class:`~agvtrack.control.fopid.FOPIDController` passes them to both channels; their
    meaning and defaults are the channel's (one declaration of them). A PID has none.
    """

    realization: Realization
    wb: float
    wh: float
    n: int
    gl_memory: float | None
    gl_order: int
    discretization: str
    prewarp: float | None


def _gain(name: str, value: ArrayLike) -> float | np.ndarray:
    """A gain >= 0, or a 1-D array (B,) of them: one rule for every controller's gains.

    The loops' signs are fixed by the topology (as in Kanayama's law), so a negative gain only
    reverses the feedback.
    """
    out = number_or_array(name, value, "nonneg")
    if np.ndim(out) > 1:
        raise ConfigError(name, value, "a finite number >= 0 or a 1-D array (B,) of them")
    return out if isinstance(out, float) else np.array(out)


def _scalar_tracking_time(kp: object, ki: object, kd: object, dt: float) -> float | None:
    """The default back-calculation tracking time ``sqrt(T_i T_d)`` (or ``T_i``) [s] before
    the floor at ``dt``, in Python floats: the array expression of
    :meth:`PIDChannel._tracking_time` for scalar gains without NumPy's per-call overhead.

    The same IEEE operations (division, ``abs``, product, correctly rounded square root), so
    the same bits; ``None`` (the array expression decides) unless every gain and ``dt`` is a
    plain float and every intermediate finite, where NumPy would warn of an overflow.
    """
    if not (type(kp) is float and type(ki) is float and type(kd) is float and type(dt) is float):
        return None
    ti = abs(kp / ki) if ki != 0 else dt
    td = abs(kd / kp) if kp != 0 else 0.0
    product = ti * td
    if not (math.isfinite(ti) and math.isfinite(td) and math.isfinite(product)):
        return None
    return math.sqrt(product) if td > 0 else ti


class LoopGains:
    """What the gains of one loop of every two-loop law share: a plain-dict view."""

    def to_dict(self) -> dict[str, float]:
        """The gains as a plain dict."""
        return asdict(self)


@dataclass(frozen=True)
class PIDGains(LoopGains):
    """Gains of one PID loop.

    Attributes
    ----------
    kp : float
        Proportional gain [V per error unit].
    ki : float
        Integral gain [V per error unit per second].
    kd : float
        Derivative gain [V·s per error unit].
    derivative_filter : float
        Derivative filter time constant ``τ_f`` [s] (0: unfiltered).
    """

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    derivative_filter: float = 0.0


class PIDChannel(Channel):
    """Discrete PID law on one batched error signal.

    Parameters
    ----------
    kp : float or array_like (B,)
        Proportional gain [output units per error unit].
    ki : float or array_like (B,)
        Integral gain [output units per error unit per second].
    kd : float or array_like (B,)
        Derivative gain [output units · s per error unit].
    derivative_filter : float or array_like (B,)
        Time constant ``τ_f`` [s] of the first-order filter on the derivative,
        ``kd s / (1 + τ_f s)``; 0 for no filter (default).
    output_limits : (float, float), optional
        ``(lo, hi)`` clipping of the output (``None``: unlimited).
    anti_windup : {"clamp", "back_calculation", "none"}
        Integrator protection when the output saturates (see the module docstring).
    tracking_time : float, optional
        Back-calculation tracking time ``T_t`` [s]; default ``sqrt(T_i T_d)`` or ``T_i``.

    Notes
    -----
    Gains may be arrays of shape ``(B,)``: each batch member then has its own gains, which lets
    a tuner evaluate a whole population in one vectorised simulation.

    Subclasses whose integral and derivative paths act on filtered versions of the error (the
    fractional PID) reuse the whole discrete law through :meth:`_advance`.
    """

    compiled_law: ClassVar[str | None] = CHANNEL_PID

    #: Prefix of the field names in error messages (``pid.kp``).
    field_prefix = "pid"
    #: Parameters that may be arrays of shape (B,), checked against the batch at reset.
    batch_parameters: tuple[str, ...] = ("kp", "ki", "kd", "derivative_filter")

    def __init__(
        self,
        kp: ArrayLike = PIDGains.kp,
        ki: ArrayLike = PIDGains.ki,
        kd: ArrayLike = PIDGains.kd,
        derivative_filter: ArrayLike = PIDGains.derivative_filter,
        output_limits: tuple[float, float] | None = None,
        anti_windup: AntiWindup = "clamp",
        tracking_time: float | None = None,
    ) -> None:
        f = self.field_prefix
        self.kp = _gain(f"{f}.kp", kp)
        self.ki = _gain(f"{f}.ki", ki)
        self.kd = _gain(f"{f}.kd", kd)
        self.derivative_filter = _gain(f"{f}.derivative_filter", derivative_filter)
        if np.any(np.asarray(self.derivative_filter) < 0):
            raise ConfigError(
                f"{f}.derivative_filter", derivative_filter, "a time constant >= 0 [s]"
            )
        if output_limits is not None:
            try:
                lo, hi = (float(v) for v in output_limits)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{f}.output_limits", output_limits, "(lo, hi) or None") from exc
            if not (lo < hi) or np.isnan(lo) or np.isnan(hi):
                raise ConfigError(f"{f}.output_limits", output_limits, "(lo, hi) with lo < hi")
            output_limits = (lo, hi)
        self.output_limits = output_limits
        if anti_windup not in ANTI_WINDUP:
            raise ConfigError(f"{f}.anti_windup", anti_windup, f"one of {list(ANTI_WINDUP)}")
        self.anti_windup = anti_windup
        if tracking_time is not None and not (np.isfinite(tracking_time) and tracking_time > 0):
            raise ConfigError(f"{f}.tracking_time", tracking_time, "a number > 0 [s] or None")
        self.tracking_time = tracking_time
        self._batch: int | None = None

    # ------------------------------------------------------------------ state
    def reset(self, batch_size: int) -> None:
        """Clear the integrator, derivative filter and error memory for ``batch_size`` signals."""
        f = self.field_prefix
        b = check_batch(batch_size, {f"{f}.{n}": getattr(self, n) for n in self.batch_parameters})
        self._batch = b
        self.integral = np.zeros(b)
        self.derivative = np.zeros(b)
        self._prev_derivative_input = np.zeros(b)
        self._first = True
        self._last_unsat = np.zeros(b)
        self._last_output = np.zeros(b)
        self._last_di = np.zeros(b)

    def law(self, dt: float) -> PIDLaw:
        """The channel's law at the sampling period ``dt`` [s] (every parameter of the
        channel, for the compiled loop and the exporters)."""
        return PIDLaw(
            kp=self.kp,
            ki=self.ki,
            kd=self.kd,
            derivative_filter=self.derivative_filter,
            output_limits=self.output_limits,
            anti_windup=self.anti_windup,
            tracking_time=self._tracking_time(dt),
            sample_time=float(dt),
        )

    def _tracking_time(self, dt: float) -> np.ndarray:
        if self.tracking_time is not None:
            return np.maximum(self.tracking_time, dt)
        scalar = _scalar_tracking_time(self.kp, self.ki, self.kd, dt)
        if scalar is not None:
            return np.maximum(scalar, dt)
        kp = np.asarray(self.kp, dtype=float)
        ki = np.asarray(self.ki, dtype=float)
        kd = np.asarray(self.kd, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            ti = np.where(ki != 0, np.abs(kp / np.where(ki != 0, ki, 1.0)), dt)
            td = np.where(kp != 0, np.abs(kd / np.where(kp != 0, kp, 1.0)), 0.0)
            tt = np.where(td > 0, np.sqrt(ti * td), ti)
        return np.maximum(tt, dt)

    def _check_error(self, error: np.ndarray, dt: float) -> np.ndarray:
        if self._batch is None:
            raise RuntimeError(f"{type(self).__name__}.step called before reset(batch_size)")
        e = np.asarray(error, dtype=float)
        if e.shape != (self._batch,):
            raise ValueError(f"error: expected shape ({self._batch},), got shape {e.shape}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: got {dt!r}; expected a finite sampling period > 0 [s]")
        return e

    def step(self, error: np.ndarray, dt: float) -> np.ndarray:
        """Advance one sample and return the output ``u_k``, shape ``(B,)``.

        Parameters
        ----------
        error : ndarray, shape (B,)
            Error sample ``e_k``.
        dt : float
            Sampling period ``h`` [s], > 0.
        """
        e = self._check_error(error, dt)
        return self._advance(e, e, e, dt)

    def _filter_derivative(self, derivative_input: np.ndarray, gain: Any, dt: float) -> None:
        """Advance the filtered difference ``D`` of ``gain·derivative_input`` by one sample.

        ``D_k = (τ_f D_{k-1} + gain (x_k − x_{k-1})) / (τ_f + h)``, with ``x_{k-1} = x_k`` on the
        first sample after :meth:`reset` (no derivative kick).
        """
        if self._first:
            self._prev_derivative_input = np.array(derivative_input, dtype=float)
            self._first = False
        tau = self.derivative_filter
        self.derivative = (
            tau * self.derivative + gain * (derivative_input - self._prev_derivative_input)
        ) / (tau + dt)
        self._prev_derivative_input = np.array(derivative_input, dtype=float)

    def _advance(
        self, e: np.ndarray, integrand: np.ndarray, derivative_input: np.ndarray, dt: float
    ) -> np.ndarray:
        """The discrete law with separate inputs of the three paths.

        ``u = kp e + I + D`` with ``I`` integrating ``ki·integrand`` and ``D`` the filtered
        difference of ``kd·derivative_input``; the PID passes ``e`` to all three, the fractional
        PID the outputs of its fractional operators.
        """
        p = self.kp * e
        self._filter_derivative(derivative_input, self.kd, dt)
        di = self.ki * dt * integrand  # a new (B,) array: the inputs have shape (B,)
        u_unsat = p + self.integral + di + self.derivative
        u = u_unsat
        if self.output_limits is not None:
            lo, hi = self.output_limits
            u = np.clip(u_unsat, lo, hi)
            if self.anti_windup == "clamp":
                winding = ((u_unsat > hi) & (di > 0)) | ((u_unsat < lo) & (di < 0))
                di = np.where(winding, 0.0, di)
                u = np.clip(p + self.integral + di + self.derivative, lo, hi)
        self.integral = self.integral + di
        if self.anti_windup == "back_calculation":
            self.integral = self.integral + (dt / self._tracking_time(dt)) * (u - u_unsat)
        self._dt = dt
        self._last_unsat = u_unsat
        self._last_output = u
        self._last_di = di
        return self._last_output.copy()

    def feedback(self, applied: np.ndarray) -> None:
        """Anti-windup against saturation outside the channel (e.g. the motor drive).

        Parameters
        ----------
        applied : ndarray, shape (B,)
            The output that was actually applied after the last :meth:`step`.
        """
        if self._batch is None or self._first:
            return
        a = np.asarray(applied, dtype=float)
        if a.shape != (self._batch,):
            raise ValueError(f"applied: expected shape ({self._batch},), got shape {a.shape}")
        gap = a - self._last_output
        tol = 1e-12 * (1.0 + np.abs(self._last_output))
        if self.anti_windup == "clamp":
            winding = ((gap < -tol) & (self._last_di > 0)) | ((gap > tol) & (self._last_di < 0))
            self.integral = self.integral - np.where(winding, self._last_di, 0.0)
            self._last_di = np.where(winding, 0.0, self._last_di)
        elif self.anti_windup == "back_calculation":
            self.integral = self.integral + (self._dt / self._tracking_time(self._dt)) * gap
        self._last_output = a.copy()

    def config(self) -> dict[str, Any]:
        """JSON-able description (gains as numbers or lists)."""
        return {
            "type": type(self).__name__,
            **{name: plain(getattr(self, name)) for name in self.batch_parameters},
            "output_limits": list(self.output_limits) if self.output_limits else None,
            "anti_windup": self.anti_windup,
            "tracking_time": self.tracking_time,
        }


#: The loops of a two-loop controller, in the order of the default-gain tables' columns.
LOOPS: tuple[str, ...] = ("heading", "speed")


def gain_tables(
    gains_type: type, columns: Mapping[str, tuple[float, ...]], **shared: float
) -> dict[str, dict[str, Any]]:
    """``{topology: {loop: gains}}`` from one tuple per gain, one entry per topology and loop.

    Parameters
    ----------
    gains_type : type
        The gains dataclass (:class:`PIDGains`, ``FOPIDGains``).
    columns : mapping
        Gain name -> values for (paper heading, paper speed, mixer heading, mixer speed).
    **shared
        Gains with one value for all four loops (``derivative_filter=0.02``).
    """
    keys = [(topology, loop) for topology in TOPOLOGIES for loop in LOOPS]
    out: dict[str, dict[str, Any]] = {topology: {} for topology in TOPOLOGIES}
    for k, (topology, loop) in enumerate(keys):
        values = {name: column[k] for name, column in columns.items()}
        out[topology][loop] = gains_type(**values, **shared)
    return out


# Default gains, one set per topology: THIS PROJECT's tuning (the paper gives no PID gains), by
#     agvtrack tune --controller pid --topology <paper|mixer>
# with that command's defaults (run 2026-12-12): the paper's circle from rest at the origin (40 s,
# dt = sample time = 0.01 s, default plant, no saturation) under the default sensor model
# (white noise sigma 2 mrad on theta and 2 mm/s on v, one realisation, noise seed 0, shared by
# all candidates); cost = ITAE(heading error) + ITAE(speed error) + 10 * max(0, peak|E| - 24 V),
# diverged runs +inf; differential evolution (40 members x 60 generations, seed 0, each
# generation one batched simulation) and a batched compass polish (at most 40 batches); bounds
# kp, ki, kd in [0, 1000] (FOMCON's magnitude, sign fixed); derivative filter fixed at 0.02 s.
# Cost reached (rad s^2 + m/s s^2): paper 0.682303, mixer 0.419853 (noise-free: 0.254478,
# 0.0800487). The values are kept at full precision so the command reproduces them exactly.
# Tuned under noise, no gain sits on a bound (the noise-free tuning ran into kp = ki = 1000).
# Columns: paper heading, paper speed, mixer heading, mixer speed.
DEFAULT_GAINS: dict[str, dict[str, PIDGains]] = gain_tables(
    PIDGains,
    {
        "kp": (71.88847665240324, 95.40145625530474, 96.50373590174068, 52.52010867489582),
        "ki": (35.83322057432413, 57.81639766980045, 79.6637989638381, 34.3736533721337),
        "kd": (12.125204066131024, 7.577141744303823, 20.34672162734633, 0.0),
    },
    derivative_filter=0.02,
)


def coerce_gains(name: str, gains: Any, gains_type: type) -> Any:
    """Accept a gains dataclass (``PIDGains``, ``FOPIDGains``) or a dict of its fields.

    Raises
    ------
    ConfigError
        For unknown keys (named, with the allowed ones) or another type.
    """
    # the exact type: FOPIDGains are PIDGains with orders, which a PID must not drop silently
    if type(gains) is gains_type:
        return gains
    allowed = sorted(gains_type.__dataclass_fields__)
    if isinstance(gains, dict):
        unknown = set(gains) - set(allowed)
        if unknown:
            raise ConfigError(f"controller.{name}", sorted(unknown), f"keys among {allowed}")
        return gains_type(**{k: finite(f"controller.{name}.{k}", v) for k, v in gains.items()})
    raise ConfigError(
        f"controller.{name}", gains, f"{gains_type.__name__} or a dict of {', '.join(allowed)}"
    )


def with_default_gains(kwargs: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """Constructor arguments with each loop's gains defaulted from ``defaults``.

    A loop missing from ``kwargs`` gets its default gains; a dict overrides only the gains it
    names (``{"kp": 100.0}``); a gains dataclass replaces them.
    """
    out = dict(kwargs)
    for loop in LOOPS:
        base = defaults[loop]
        given = out.get(loop)
        if given is None:
            out[loop] = base
        elif isinstance(given, dict):
            out[loop] = coerce_gains(loop, {**base.to_dict(), **given}, type(base))
    return out


class TunedTwoLoopController(TwoLoopController):
    """Two channels of one law, each built from its loop's gains, with tuned defaults.

    The constructor, the tuned defaults (:meth:`default`) and the description shared by
    :class:`PIDController` and :class:`~agvtrack.control.fopid.FOPIDController`; a subclass
    names its gains type, channel type, default-gain table and default name (the subclass's
    docstring lists the constructor's parameters).
    """

    #: The gains dataclass of one loop.
    gains_type: ClassVar[type]
    #: The channel class; built as ``channel_type(**gains.to_dict(), **options)``.
    channel_type: ClassVar[type[Channel]]
    #: ``{topology: {loop: gains}}`` used by :meth:`default`.
    default_gains: ClassVar[dict[str, dict[str, Any]]]
    #: Constructor arguments passed to both channels.
    channel_options: ClassVar[tuple[str, ...]]
    #: Channel settings kept as attributes of the controller and added to :meth:`config`.
    recorded_options: ClassVar[tuple[str, ...]]
    #: Whether the channels take :class:`OperatorOptions`.
    takes_operators: ClassVar[bool] = False
    #: The label in results when ``name`` is not given.
    default_name: ClassVar[str]

    def __init__(
        self,
        heading: LoopGains | dict[str, float],
        speed: LoopGains | dict[str, float],
        topology: Topology = "paper",
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        anti_windup: AntiWindup = "clamp",
        name: str | None = None,
        **operators: Unpack[OperatorOptions],
    ) -> None:
        """Check the topology and gains, then build both loops.

        The operator options go to both channels as they are (the channel's defaults apply to
        the ones not given); a controller whose channels have no fractional operators refuses
        them.
        """
        if operators and not self.takes_operators:
            key = next(iter(operators))
            raise ConfigError(
                f"controller.{key}",
                operators[key],
                f"no option of {type(self).__name__}: only fopid realises fractional operators",
            )
        topology = check_topology(topology)
        self.heading_gains = coerce_gains("heading", heading, self.gains_type)
        self.speed_gains = coerce_gains("speed", speed, self.gains_type)
        arguments = {"anti_windup": anti_windup, "sample_time": sample_time}
        options = {k: arguments[k] for k in self.channel_options} | dict(operators)
        TwoLoopController.__init__(
            self,
            self.channel_type(**self.heading_gains.to_dict(), **options),
            self.channel_type(**self.speed_gains.to_dict(), **options),
            topology=topology,
            sample_time=sample_time,
            voltage_limit=voltage_limit,
            name=self.default_name if name is None else name,
        )
        for key in self.recorded_options:
            setattr(self, key, getattr(self.heading, key))

    @classmethod
    def default(cls, topology: Topology = "paper", **kwargs: Any) -> Self:
        """The tuned default controller of a topology (gains from :attr:`default_gains`).

        Parameters
        ----------
        topology : {"paper", "mixer"}
        **kwargs
            Passed to the constructor (``sample_time``, ``voltage_limit``, ``anti_windup``,
            ``name``, ...). ``heading``/``speed`` replace the default gains (a gains dataclass)
            or override some of them (a dict such as ``{"kp": 100.0}``).
        """
        topology = check_topology(topology)
        return cls(topology=topology, **with_default_gains(kwargs, cls.default_gains[topology]))

    def config(self) -> dict[str, Any]:
        return super().config() | {name: getattr(self, name) for name in self.recorded_options}


class PIDController(TunedTwoLoopController):
    """Two PID loops: heading error and speed error, paired as in the paper or mixed.

    Parameters
    ----------
    heading : PIDGains or dict
        Gains of the heading loop (error ``wrap(θ_d − θ)`` [rad], output [V]).
    speed : PIDGains or dict
        Gains of the speed loop (error ``v_d − v`` [m/s], output [V]).
    topology : {"paper", "mixer"}
        ``"paper"``: ``E_R = u_heading``, ``E_L = u_speed``; ``"mixer"``:
        ``E_R = u_speed + u_heading``, ``E_L = u_speed − u_heading``.
    sample_time : float
        Sampling period [s].
    voltage_limit : float, optional
        Symmetric motor voltage limit [V]; the saturated voltages are fed back to the loops
        for anti-windup.
    anti_windup : {"clamp", "back_calculation", "none"}
        Integrator protection of both loops.
    name : str, optional
        Label in results (default ``"pid"``).

    Notes
    -----
    The paper's pairing has no position feedback: a position lag built up in the transient is
    never removed, so the path ends centimetres off the reference even when heading and speed
    errors vanish (see docs/controllers.md). :meth:`default` gives the tuned
    :data:`DEFAULT_GAINS` of a topology.
    """

    compiled_law: ClassVar[str | None] = "two_loop"

    gains_type = PIDGains
    channel_type = PIDChannel
    default_gains = DEFAULT_GAINS
    channel_options = ("anti_windup",)
    recorded_options = ("anti_windup",)
    default_name = "pid"
