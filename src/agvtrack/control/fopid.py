"""Fractional-order PID (FOPID): ``C(s) = Kp + Ki s^(-λ) + Kd s^μ`` (paper eq. 30).

Realisation (sampling period ``h``, sample ``k``), parallel form::

    g_I = F_{1-λ}(e)                          fractional operator of order 1 − λ
    g_D = F_{μ-1}(e)                          fractional operator of order μ − 1
    P_k = kp e_k
    I_k = I_{k-1} + ki h g_I,k                (+ anti-windup correction)
    D_k = (τ_f D_{k-1} + kd (g_D,k − g_D,k-1)) / (τ_f + h)
    u_k = clip(P_k + I_k + D_k, lo, hi)

so the integral term is ``Ki (1/s) s^(1-λ)``: an exact integer integrator (with anti-windup) times a
fractional derivative of order ``1 − λ``, and the derivative term is
``Kd s/(1 + τ_f s) · s^(μ-1)``. The integer parts are *exactly* those of
:class:`agvtrack.control.pid.PIDChannel` (backward Euler, same anti-windup), so with ``λ = μ = 1``
the operators are the identity and the channel equals the integer PID to round-off (in fact
bit for bit), and ``λ = 1, Kd = 0`` is the integer PI.

The fractional operators ``F_r`` (``-1 < r < 1``) are realised as

``"oustaloup"``
    The Oustaloup filter of ``s^|r|`` over ``[wb, wh]`` with ``2n + 1`` zero/pole pairs (its
    reciprocal for ``r < 0``), discretised (Tustin by default) into second-order sections.
``"refined"``
    The refined (Xue–Zhao–Chen) filter with two changes: (1) without the zero at the origin of
    its correction factor and the pole at ``≈ -d r/(b wh)`` next to it (that zero would cancel
    the integrator, and the integral of a constant error would level off after ``~ b wh/(d r)``
    seconds); (2) its gain multiplied by ``(b/d)^r``, which removes the constant in-band
    magnitude offset of the published filter (−0.46 dB for r = 0.5). Change (1) also gives up
    the refinement at the *lower* band edge (the factor ``s/(s + p1)`` is what corrects the phase
    there: in-band phase error 2.74° again instead of 0.18° for r = 0.5); the correction at the
    upper edge stays. For the complete refined filter use
    :func:`agvtrack.fractional.oustaloup` with ``refined=True``.
``"gl"``
    The Grünwald–Letnikov operator with full memory (``gl_memory=None``), exact in the z-domain:
    ``((1 − z⁻¹)/h)^r``, or with a short memory of ``gl_memory`` seconds. Because the short memory
    acts on ``s^(1-λ)`` *before* the exact integrator, integral action survives it.

With a constant error the integral term therefore ramps without bound in every realisation
(like ``t^λ`` for the GL operator; for the filters like ``t^λ`` inside the band and at the slope
``Ki wb^(1-λ)`` for ``t ≫ 1/wb``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, ClassVar, get_args

import numpy as np
from numpy.typing import ArrayLike

from agvtrack.control.base import CHANNEL_PID, PIDLaw
from agvtrack.control.pid import (
    AntiWindup,
    OperatorOptions,
    PIDChannel,
    PIDGains,
    Realization,
    TunedTwoLoopController,
    _gain,
    gain_tables,
)
from agvtrack.errors import ConfigError
from agvtrack.fractional import (
    LUBICH_GENERATORS,
    ZPK,
    GLStream,
    SOSFilter,
    discretize,
    lubich_weights,
)
from agvtrack.fractional._checks import band as check_band
from agvtrack.fractional.oustaloup import _fractional_zpk

REALIZATIONS: tuple[str, ...] = get_args(Realization)
#: Largest Oustaloup order n (2n + 1 poles): far beyond practical use (FOMCON's default is 5),
#: and below the order at which the filter's gain, a product of 2n + 1 frequency ratios,
#: overflows in double precision (about 70 for the default band [1e-3, 1e3] rad/s).
MAX_ORDER = 50

__all__ = [
    "DEFAULT_FOPID_GAINS",
    "REALIZATIONS",
    "FOPIDChannel",
    "FOPIDController",
    "FOPIDGains",
    "OperatorOptions",
    "operator_zpk",
]


# --------------------------------------------------------------------------- the operators
def operator_zpk(
    r: float, wb: float = 1e-3, wh: float = 1e3, n: int = 5, refined: bool = False
) -> ZPK | None:
    """Continuous filter used for the operator ``s^r``, ``-1 < r < 1``, inside the FOPID.

    ``r > 0``: the (refined) Oustaloup filter of ``s^r`` (refined: without the origin zero and
    its neighbouring pole and with the in-band gain corrected, see the module notes);
    ``r < 0``: the reciprocal of the filter of ``s^|r|`` (for the plain filter identical to
    Oustaloup's formula with a negative order). For ``r = 0`` returns ``None`` (the identity).

    Returns
    -------
    (zeros, poles, gain) or None
    """
    if not -1.0 < r < 1.0:
        raise ConfigError("r", r, "an operator order -1 < r < 1")
    if r == 0.0:
        return None
    lo, hi = check_band(wb, wh)
    zeros, poles, gain = _fractional_zpk(abs(r), lo, hi, int(n), bool(refined))
    if refined:
        # Replace s/(s + p1) by 1, p1 ≈ d r/(b wh) the correction pole next to the origin zero:
        # the same gain above p1 (< wb), and no zero left to cancel an integrator.
        zeros = zeros[zeros != 0]
        tail = np.abs(poles[-2:])
        keep = np.ones(len(poles), bool)
        keep[len(poles) - 2 + int(np.argmin(tail))] = False
        poles = poles[keep]
        # The published gain (d wh/b)^r leaves an in-band offset of (d/b)^r (-0.46 dB at
        # r = 0.5); rescale so the in-band gain matches s^r.
        gain = gain * (10.0 / 9.0) ** abs(r)
    if r < 0:
        return poles, zeros, 1.0 / gain
    return zeros, poles, gain


class _Identity:
    def reset(self, batch_size: int) -> None:
        pass

    def step(self, x: np.ndarray) -> np.ndarray:
        return x


def _per_member(orders: np.ndarray | float, build) -> object:
    """Build one SOS set per distinct order; stack them per batch member if orders vary."""
    if np.ndim(orders) == 0:
        return build(float(orders))
    values, inverse = np.unique(orders, return_inverse=True)
    sets = [build(float(v)) for v in values]
    width = max(s.shape[0] for s in sets)
    identity = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    padded = np.stack([np.vstack([s, np.tile(identity, (width - s.shape[0], 1))]) for s in sets])
    return padded[inverse]


def _identity_sos() -> np.ndarray:
    return np.array([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]])


def _build_operator(
    orders: np.ndarray | float,
    dt: float,
    realization: str,
    wb: float,
    wh: float,
    n: int,
    gl_memory: float | None,
    gl_order: int,
    discretization: str,
    prewarp: float | None,
):
    """A streaming realisation of ``s^r`` (one order, or one order per batch member)."""
    if np.all(np.asarray(orders) == 0.0):
        return _Identity()
    batch = 1 if np.ndim(orders) == 0 else len(orders)
    if realization == "gl":
        return GLStream(orders, dt, memory_time=gl_memory, order=gl_order, batch_size=batch)

    def build(r: float) -> np.ndarray:
        zpk = operator_zpk(r, wb, wh, n, refined=realization == "refined")
        if zpk is None:
            return _identity_sos()
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            sos = discretize(zpk, dt, method=discretization, prewarp=prewarp).sos
        if not np.all(np.isfinite(sos)):
            # 2n + 1 poles spread over a wide band: the bilinear gain overflows in double.
            raise ConfigError(
                "fopid.n",
                n,
                f"a lower order for the band [{wb:g}, {wh:g}] rad/s (its discrete filter's "
                "gain overflows), or a narrower band",
            )
        return sos

    return SOSFilter(_per_member(orders, build), batch_size=batch)


# --------------------------------------------------------------------------- validation
def _order(name: str, value: ArrayLike) -> float | np.ndarray:
    allowed = "an order 0 < order < 2 (or a 1-D array of them)"
    try:
        out = _gain(name, value)
    except ConfigError:
        raise ConfigError(name, value, allowed) from None
    if isinstance(out, np.ndarray) and out.shape == (1,):
        out = float(out[0])
    if np.any(np.asarray(out) <= 0.0) or np.any(np.asarray(out) >= 2.0):
        raise ConfigError(name, value, allowed)
    return out


def _positive_or_none(name: str, value: float | None, unit: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not (
        isinstance(value, int | float | np.floating) and math.isfinite(value) and value > 0
    ):
        raise ConfigError(name, value, f"a number > 0 [{unit}] or None")
    return float(value)


# --------------------------------------------------------------------------- the gains
@dataclass(frozen=True)
class FOPIDGains(PIDGains):
    """Gains and orders of one FOPID loop: a PID loop's gains with the orders λ, μ added.

    ``lam = mu = 1`` is the PID of the same gains (:class:`PIDGains`); ``kp, ki, kd`` are in
    V per error unit · s^-λ (integral) and · s^μ (derivative).

    Attributes
    ----------
    lam, mu : float
        Integral and derivative orders, each in (0, 2).
    """

    lam: float = 1.0
    mu: float = 1.0


# --------------------------------------------------------------------------- the channel
class FOPIDChannel(PIDChannel):
    """Discrete fractional-order PID law on one batched error signal.

    Parameters
    ----------
    kp, ki, kd : float or array_like (B,)
        Proportional [out/err], integral [out/(err s^λ)] and derivative [out s^μ/err] gains.
    lam : float or array_like (B,)
        Integral order λ, ``0 < λ < 2`` (1: integer integral).
    mu : float or array_like (B,)
        Derivative order μ, ``0 < μ < 2`` (1: integer derivative).
    realization : {"oustaloup", "refined", "gl"}
        How the fractional operators are realised (see the module notes).
    wb, wh : float
        Band of the Oustaloup filters [rad/s] (ignored for ``"gl"``).
    n : int
        The filters have ``2n + 1`` zero/pole pairs.
    gl_memory : float, optional
        Short memory of the GL operators [s]; ``None`` for full memory (cost grows with time).
    gl_order : {1, 2, 3}
        Accuracy order of the GL weights.
    derivative_filter : float or array_like (B,)
        Time constant ``τ_f`` [s] of the first-order derivative filter (0: none).
    output_limits : (float, float), optional
        Output clipping ``(lo, hi)``.
    anti_windup : {"clamp", "back_calculation", "none"}
        As in :class:`agvtrack.control.pid.PIDChannel`.
    tracking_time : float, optional
        Back-calculation tracking time [s].
    sample_time : float, optional
        Sampling period [s] the filters are designed for; ``None``: taken from the first
        :meth:`step`. Every step must use this period.
    discretization : {"tustin", "matched"}
        Discretisation of the Oustaloup filters (Tustin follows ``(jω)^r`` far better up to
        Nyquist, see :func:`agvtrack.fractional.discretize`).
    prewarp : float, optional
        Tustin pre-warping frequency [rad/s].

    Notes
    -----
    All gains and both orders may be arrays of shape ``(B,)``, one value per batch member (a
    tuner's population in one vectorised simulation); members with distinct orders get their
    own filter coefficients.
    """

    compiled_law: ClassVar[str | None] = CHANNEL_PID

    field_prefix = "fopid"
    batch_parameters = ("kp", "ki", "kd", "lam", "mu", "derivative_filter")

    def __init__(
        self,
        kp: ArrayLike = FOPIDGains.kp,
        ki: ArrayLike = FOPIDGains.ki,
        kd: ArrayLike = FOPIDGains.kd,
        lam: ArrayLike = FOPIDGains.lam,
        mu: ArrayLike = FOPIDGains.mu,
        realization: Realization = "oustaloup",
        wb: float = 1e-3,
        wh: float = 1e3,
        n: int = 5,
        gl_memory: float | None = None,
        gl_order: int = 1,
        derivative_filter: ArrayLike = FOPIDGains.derivative_filter,
        output_limits: tuple[float, float] | None = None,
        anti_windup: AntiWindup = "clamp",
        tracking_time: float | None = None,
        sample_time: float | None = 0.01,
        discretization: str = "tustin",
        prewarp: float | None = None,
    ) -> None:
        super().__init__(
            kp=kp,
            ki=ki,
            kd=kd,
            derivative_filter=derivative_filter,
            output_limits=output_limits,
            anti_windup=anti_windup,
            tracking_time=tracking_time,
        )
        self.lam = _order("fopid.lam", lam)
        self.mu = _order("fopid.mu", mu)
        if realization not in REALIZATIONS:
            raise ConfigError("fopid.realization", realization, f"one of {list(REALIZATIONS)}")
        self.realization = realization
        try:
            self.wb, self.wh = check_band(wb, wh)
        except ConfigError as exc:
            raise ConfigError(f"fopid.{exc.field}", exc.value, exc.allowed) from None
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 1 <= n <= MAX_ORDER:
            raise ConfigError("fopid.n", n, f"an integer in [1, {MAX_ORDER}]")
        self.n = int(n)
        self.gl_memory = _positive_or_none("fopid.gl_memory", gl_memory, "s")
        if gl_order not in (1, 2, 3) or isinstance(gl_order, bool):
            raise ConfigError("fopid.gl_order", gl_order, "1, 2 or 3")
        self.gl_order = int(gl_order)
        self.sample_time = _positive_or_none("fopid.sample_time", sample_time, "s")
        if discretization not in ("tustin", "matched"):
            raise ConfigError("fopid.discretization", discretization, "'tustin' or 'matched'")
        self.discretization = discretization
        self.prewarp = _positive_or_none("fopid.prewarp", prewarp, "rad/s")
        if self.prewarp is not None and self.sample_time is not None:
            if self.prewarp >= math.pi / self.sample_time:
                raise ConfigError("fopid.prewarp", prewarp, "a frequency below Nyquist π/h")
        self._batch: int | None = None
        self._ops: tuple[Any, Any] | None = None
        if self.sample_time is not None:
            self._ops = self._make_operators(self.sample_time)

    # ------------------------------------------------------------------ operators
    @property
    def integral_order(self) -> float | np.ndarray:
        """Order ``1 − λ`` of the operator in front of the integrator."""
        return 1.0 - self.lam if np.ndim(self.lam) == 0 else 1.0 - np.asarray(self.lam)

    @property
    def derivative_order(self) -> float | np.ndarray:
        """Order ``μ − 1`` of the operator in front of the differentiator."""
        return self.mu - 1.0 if np.ndim(self.mu) == 0 else np.asarray(self.mu) - 1.0

    def _make_operators(self, dt: float) -> tuple[Any, Any]:
        args = (
            dt,
            self.realization,
            self.wb,
            self.wh,
            self.n,
            self.gl_memory,
            self.gl_order,
            self.discretization,
            self.prewarp,
        )
        return (
            _build_operator(self.integral_order, *args),
            _build_operator(self.derivative_order, *args),
        )

    #: Constructor parameters realised in the two operators of :meth:`law` (the others are
    #: :class:`~agvtrack.control.base.PIDLaw` fields).
    operator_parameters: tuple[str, ...] = (
        "lam", "mu", "realization", "wb", "wh", "n", "gl_memory", "gl_order", "sample_time",
        "discretization", "prewarp",
    )  # fmt: skip

    def law(self, dt: float) -> PIDLaw:
        """The channel's law at the sampling period ``dt`` [s]: the integer PID law with the
        channel's two operators (designed for ``sample_time``, which must equal ``dt``)."""
        if self.sample_time is None or self._ops is None:
            raise ConfigError("fopid.sample_time", None, "a sampling period [s] (or a first step)")
        if abs(self.sample_time - dt) > 1e-9 * dt:
            raise ConfigError("fopid.sample_time", self.sample_time, f"the period dt = {dt} s")
        op_i, op_d = (None if isinstance(op, _Identity) else op for op in self._ops)
        return replace(super().law(dt), integral_operator=op_i, derivative_operator=op_d)

    # ------------------------------------------------------------------ state
    def reset(self, batch_size: int) -> None:
        """Clear integrator, derivative filter, operator memories for ``batch_size`` signals."""
        super().reset(batch_size)
        if self._ops is not None:
            for op in self._ops:
                op.reset(self._batch)

    def _check_dt(self, dt: float) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: got {dt!r}; expected a finite sampling period > 0 [s]")
        if self.sample_time is None:
            self.sample_time = float(dt)
            self._ops = self._make_operators(self.sample_time)
            for op in self._ops:
                op.reset(self._batch)
        elif abs(dt - self.sample_time) > 1e-9 * self.sample_time:
            raise ValueError(
                f"dt: got {dt!r}; this FOPID's filters are designed for sample_time = "
                f"{self.sample_time!r} s (build the channel with sample_time=None or the new dt)"
            )

    def step(self, error: np.ndarray, dt: float) -> np.ndarray:
        """Advance one sample and return the output ``u_k``, shape ``(B,)``.

        The integer PID law of :class:`~agvtrack.control.pid.PIDChannel` (same anti-windup,
        same derivative filter) with its integrator fed ``s^(1−λ) e`` and its differentiator
        fed ``s^(μ−1) e``.

        Parameters
        ----------
        error : ndarray, shape (B,)
            Error sample ``e_k``.
        dt : float
            Sampling period ``h`` [s]; must equal ``sample_time``.
        """
        e = self._check_error(error, dt)
        self._check_dt(dt)
        op_i, op_d = self._ops
        return self._advance(e, op_i.step(e), op_d.step(e), dt)

    # ------------------------------------------------------------------ analysis
    def _operator_response(self, r: float, w: np.ndarray, dt: float) -> np.ndarray:
        if r == 0.0:
            return np.ones_like(w, dtype=complex)
        zinv = np.exp(-1j * w * dt)
        if self.realization == "gl":
            if self.gl_memory is None:
                g = np.polyval(LUBICH_GENERATORS[self.gl_order][::-1], zinv)
                return (g / dt) ** r
            length = max(1, int(round(self.gl_memory / dt)))
            weights = lubich_weights(r, length, self.gl_order) * dt ** (-r)
            return np.polyval(weights[::-1], zinv)
        zpk = operator_zpk(r, self.wb, self.wh, self.n, refined=self.realization == "refined")
        sos = discretize(zpk, dt, method=self.discretization, prewarp=self.prewarp).sos
        from scipy import signal  # imports all of scipy.signal: only for the analysis

        _, h = signal.sosfreqz(sos, worN=w * dt)
        return h

    def frequency_response(self, w: ArrayLike) -> np.ndarray:
        """Response ``C(exp(jωh))`` of the realised discrete law at ``w`` [rad/s] (< π/h).

        Linear part only (no saturation). Needs scalar gains and orders and a known
        ``sample_time``.
        """
        params = (self.kp, self.ki, self.kd, self.lam, self.mu, self.derivative_filter)
        if any(np.ndim(v) for v in params) or self.sample_time is None:
            raise ValueError("frequency_response needs scalar gains/orders and a sample_time")
        w = np.asarray(w, dtype=float)
        dt = self.sample_time
        if not (np.all(w > 0) and np.all(w < math.pi / dt)):
            raise ValueError(f"w: expected frequencies in (0, {math.pi / dt:.6g}) rad/s")
        zinv = np.exp(-1j * w * dt)
        tau = self.derivative_filter
        g_i = self._operator_response(float(self.integral_order), w, dt)
        g_d = self._operator_response(float(self.derivative_order), w, dt)
        return (
            self.kp
            + self.ki * dt * g_i / (1.0 - zinv)
            + self.kd * (1.0 - zinv) * g_d / (tau + dt - tau * zinv)
        )

    def terms(self, error: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one sample and return the pre-gain signals ``(e, I^λ e, D^μ e)``, each ``(B,)``.

        ``I^λ e`` is the integrator input accumulated without gain (``Σ h g_I``, no anti-windup)
        and ``D^μ e`` the filtered derivative with unit gain, so that without saturation
        ``step`` would return ``kp e + ki I^λ e + kd D^μ e``. Used as the input features of
        neural channels; do not mix with :meth:`step` on the same instance (they share the
        integrator and derivative states).
        """
        e = self._check_error(error, dt)
        self._check_dt(dt)
        op_i, op_d = self._ops
        g_i = op_i.step(e)
        self._filter_derivative(op_d.step(e), 1.0, dt)
        self.integral = self.integral + dt * g_i
        shape = e.shape
        return (
            e.copy(),
            np.broadcast_to(self.integral, shape).copy(),
            np.broadcast_to(self.derivative, shape).copy(),
        )

    def config(self) -> dict[str, Any]:
        """JSON-able description: the PID channel's, and the operators' realisation."""
        return super().config() | {
            "realization": self.realization,
            "wb": self.wb,
            "wh": self.wh,
            "n": self.n,
            "gl_memory": self.gl_memory,
            "gl_order": self.gl_order,
            "sample_time": self.sample_time,
            "discretization": self.discretization,
            "prewarp": self.prewarp,
        }


# --------------------------------------------------------------------------- the controller
# Default gains and orders: THIS PROJECT's tuning, not the paper's (the paper does not publish
# its FOPID gains). Found by
#     agvtrack tune --controller fopid --topology <paper|mixer>
# with that command's defaults (run 2026-12-12, after the PID defaults): the paper's circle from
# rest at the origin (40 s, dt = sample time = 0.01 s, default plant, no saturation,
# "oustaloup" realisation: band 1e-3..1e3 rad/s, n = 5, Tustin) under the default sensor model
# (white noise sigma 2 mrad on theta and 2 mm/s on v, one realisation, noise seed 0, shared by
# all candidates); cost = ITAE(heading error) + ITAE(speed error) + 10 * max(0, peak|E| - 24 V),
# diverged runs +inf; differential evolution (40 members x 60 generations, seed 0, each
# generation one batched simulation) seeded with the default PID of the topology as
# lambda = mu = 1 (exactly that PID), then a batched compass polish; bounds kp, ki, kd in
# [0, 1000], lambda, mu in [0.01, 1.99]; derivative filter fixed at 0.02 s. Cost reached:
# paper 0.649792 (default PID 0.682303), mixer 0.415300 (default PID 0.419853); noise-free the
# PID is the better one (paper 0.278005 against 0.254478, mixer 0.113528 against 0.0800487).
# Full precision so that the command reproduces them exactly; they are tuned for the
# "oustaloup" realisation and this sample time.
# Columns: paper heading, paper speed, mixer heading, mixer speed.
DEFAULT_FOPID_GAINS: dict[str, dict[str, FOPIDGains]] = gain_tables(
    FOPIDGains,
    {
        "kp": (62.51347665240324, 95.40145625530474, 104.31623590174068, 53.30135867489582),
        "ki": (42.08322057432413, 57.81639766980045, 78.8825489638381, 34.3736533721337),
        "kd": (21.500204066131026, 7.577141744303823, 19.56547162734633, 0.0),
        "lam": (0.9628749999999999, 1.0092812500000001, 1.010828125, 1.0030937500000001),
        "mu": (0.7339374999999998, 0.99071875, 1.1438593750000001, 1.0),
    },
    derivative_filter=0.02,
)


class FOPIDController(TunedTwoLoopController):
    """Two FOPID loops on the heading and speed errors (paper Section 3, Figure 6).

    :meth:`default` gives the tuned :data:`DEFAULT_FOPID_GAINS` of a topology.

    Parameters
    ----------
    heading, speed : FOPIDGains or dict
        Gains and orders of the heading loop (error [rad]) and speed loop (error [m/s]).
    topology : {"paper", "mixer"}
        Motor pairing (see :func:`agvtrack.control.base.mix`).
    sample_time : float
        Sampling period [s]; the filters are designed for it.
    voltage_limit : float, optional
        Symmetric motor voltage limit [V] (fed back for anti-windup).
    anti_windup : {"clamp", "back_calculation", "none"}
        Integrator protection of both loops.
    name : str, optional
        Label in results (default ``"fopid"``).
    **operators
        The realisation of the fractional operators of both loops (:class:`OperatorOptions`:
        ``realization``, ``wb``, ``wh``, ``n``, ``gl_memory``, ``gl_order``,
        ``discretization``, ``prewarp``), passed to :class:`FOPIDChannel` with its defaults.
    """

    compiled_law: ClassVar[str | None] = "two_loop"

    gains_type = FOPIDGains
    channel_type = FOPIDChannel
    default_gains = DEFAULT_FOPID_GAINS
    channel_options = ("anti_windup", "sample_time")
    recorded_options = ("realization", "anti_windup")
    takes_operators = True
    default_name = "fopid"
