"""Gain-scheduled discrete LQR on the tracking-error dynamics, with model-based feed-forward.

The error state (``Δ = reference − actual``, robot-frame pose errors of
:func:`agvtrack.metrics.robot_frame_errors`)::

    z = [e1, e2, e3, e_v, e_ω (, e_iR, e_iL)]
    e1, e2 = along-track, cross-track [m],  e3 = wrap(θ_r − θ) [rad]
    e_v = v_r − v [m/s],  e_ω = ω_r − ω [rad/s],  e_i = i_ff − i [A] (only with L_a > 0)

The voltages are the feed-forward that holds ``(v_r, ω_r)`` on the nominal plant plus a state
feedback on ``z``::

    E = E_ff(v_r, ω_r, v̇_r, ω̇_r) − K(v_r, ω_r) z

``E_ff`` (:func:`feedforward_voltages`) is the inverse dynamics through the motors:
``τ_ff = B̄⁻¹ [M̄ q̇_r + C̄(q_r) q_r + F̄ q_r]`` with ``q_r = [v_r, ω_r]``, turned into voltages
by :meth:`~agvtrack.vehicle.Vehicle.voltages_for_torques` at the reference wheel speeds.

Linearising about ``z = 0``, ``E = E_ff`` gives ``ż = A(v_r, ω_r) z + B δE`` with
``δE = E − E_ff``::

    ė1 = ω_r e2 + e_v
    ė2 = −ω_r e1 + v_r e3
    ė3 = e_ω
    [ė_v, ė_ω, ė_i] = J_q [e_v, e_ω, e_i] − J_E δE

where ``J_q`` and ``J_E`` are the Jacobians of the vehicle's velocity (and current) equations
with respect to ``[v, ω, i]`` and to the voltages ``[E_R, E_L]``: the motors (back-EMF damping,
input gain, armature inductance if any) are part of the model. They are taken from
:meth:`agvtrack.vehicle.Vehicle.derivative` by central differences, which are exact up to
round-off because those equations are quadratic in ``(v, ω)`` and linear in ``i`` and ``E``.

``(A, B)`` is discretised by zero-order hold at the controller's sample time ``h`` and the gain
is ``K = (R + B_dᵀ P B_d)⁻¹ B_dᵀ P A_d`` with ``P`` from
:func:`scipy.linalg.solve_discrete_are`, ``Q = diag(q_along, q_cross, q_heading, q_speed,
q_yaw_rate (, q_current, q_current))`` and ``R = r_voltage I``. The gain depends on the
reference's ``(v_r, ω_r)`` only; it is scheduled by bilinear interpolation in a table computed
at :meth:`LQRController.reset` on a grid over ``speed_range × [−yaw_rate_limit,
yaw_rate_limit]``, the scheduling variables clamped to the grid. The lateral error is not
controllable at ``v_r = 0``, hence the lower end of ``speed_range`` (> 0).

A reference driven in reverse (``v_r < 0``) has a table of its own, designed at the grid's
speeds negated and read at ``|v_r|``; ``v_r ≥ 0`` reads the forward one. The sign of ``v_r``
is that of the lateral coupling ``ė2 = … + v_r e3``: a gain designed at ``+|v_r|`` turns the
heading error the wrong way at ``−|v_r|`` (``A_d − B_d K`` has a spectral radius above 1, on a
straight line at −0.31 m/s 1.005 with the defaults). Nor is the reversing design the forward
one mirrored: ``J_q`` holds the Coriolis terms of the centre-of-mass offset ``a``
(``m a ω²`` on ``v̇`` keeps its sign when ``v`` changes its own), so each is solved for.

Twist output (``output="twist"``): a kinematic LQR on the unicycle error model, for a base
that takes a body twist and closes its own wheel-speed loops
(:class:`agvtrack.control.twist.TwistDrive` in simulation). The pose errors are the state and
the commanded velocities' deviation from the reference's, ``δq = q_c − q_r``, the input::

    z = [e1, e2, e3],   ż = A_k(v_r, ω_r) z + B_k δq
    A_k = [[0, ω_r, 0], [−ω_r, 0, v_r], [0, 0, 0]],   B_k = [[−1, 0], [0, 0], [0, −1]]

(the first three rows of the model above, with ``e_v = −δv`` and ``e_ω = −δω`` as inputs), and
``q_c = [v_r, ω_r] − K_k(v_r, ω_r) z``. The weights keep their meaning: ``Q = diag(q_along,
q_cross, q_heading)`` on the pose errors, and ``R = diag(q_speed, q_yaw_rate)`` on the speed and
yaw-rate errors, which are now what the law commands rather than states it observes (Bryson's
0.1 m/s and 0.2 rad/s). ``r_voltage`` and ``q_current`` have no voltages or currents to weigh
and are unused. Discretisation, scheduling grid, interpolation and reversing table are those of
the voltage design.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections import OrderedDict
from collections.abc import Hashable
from typing import Any, ClassVar

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike
from threadpoolctl import threadpool_limits

from agvtrack.control._model_based import (
    ModelBasedController,
    as_model,
    computed_torques,
    reference_fields,
)
from agvtrack.control.base import LQRLaw, Observation
from agvtrack.control.twist import Output, check_output, refuse_law_export
from agvtrack.errors import ConfigError
from agvtrack.metrics import robot_frame_errors
from agvtrack.vehicle import Vehicle, VehicleParams

__all__ = ["LQRController", "feedforward_voltages", "as_model", "reference_fields"]

#: Gain tables designed in this process, by design key (:meth:`LQRController._design_key`):
#: a table depends on its design only, so a controller built again for the same design (every
#: run of a benchmark or a study builds its own) reuses it, bit for bit, instead of solving its
#: 204 Riccati equations again. Read-only arrays; the least recently used is dropped past
#: :data:`_DESIGN_CACHE_SIZE` tables (16 kB each with the default grid).
_DESIGNED_TABLES: OrderedDict[Hashable, np.ndarray] = OrderedDict()
_DESIGN_CACHE_SIZE = 256
_DESIGN_LOCK = threading.Lock()  # controllers may be reset in several threads (dask workers)


def _designed_table(design: Hashable | None) -> np.ndarray | None:
    """The table of ``design`` if this process has designed it (``None``: not known)."""
    if design is None:
        return None
    with _DESIGN_LOCK:
        table = _DESIGNED_TABLES.get(design)
        if table is not None:
            _DESIGNED_TABLES.move_to_end(design)
        return table


def _keep_table(design: Hashable | None, table: np.ndarray) -> None:
    """Keep a designed (read-only) table for the controllers built for ``design`` later."""
    if design is None:
        return
    with _DESIGN_LOCK:
        _DESIGNED_TABLES[design] = table
        while len(_DESIGNED_TABLES) > _DESIGN_CACHE_SIZE:
            _DESIGNED_TABLES.popitem(last=False)


def _exact(value: Any) -> Any:
    """A hashable that tells two parameter values apart whenever their bits differ (floats by
    their hexadecimal form, which keeps ``-0.0`` apart from ``0.0``)."""
    if isinstance(value, float | int | np.floating | np.integer) and not isinstance(value, bool):
        return float(value).hex()
    return value


def feedforward_voltages(
    vehicle: Vehicle, v: ArrayLike, omega: ArrayLike, dv: ArrayLike, domega: ArrayLike
) -> np.ndarray:
    """Voltages that make the nominal plant move with ``(v, ω)`` and accelerations ``(v̇, ω̇)``.

    Inverse dynamics ``τ = B̄⁻¹ [M̄ q̇ + C̄(q) q + F̄ q]`` (``q = [v, ω]``) and the inverse motor
    model at the wheel speeds of ``q``. Exact for ``L_a = 0``; for ``L_a > 0`` it neglects
    ``L_a di/dt`` (the steady motor inverse).

    Parameters
    ----------
    vehicle : Vehicle
        Model with scalar parameters.
    v, omega : array_like
        Forward speed [m/s] and yaw rate [rad/s].
    dv, domega : array_like
        Their time derivatives [m/s², rad/s²]. All four broadcast together.

    Returns
    -------
    ndarray, shape (..., 2)
        ``[E_R, E_L]`` [V].
    """
    v, omega, dv, domega = np.broadcast_arrays(
        *(np.asarray(a, float) for a in (v, omega, dv, domega))
    )
    state = np.zeros(v.shape + (vehicle.n_states,))
    state[..., 3] = v
    state[..., 4] = omega
    torques = computed_torques(vehicle, state, np.stack((dv, domega), axis=-1))
    return vehicle.voltages_for_torques(state, torques)


def _feedforward_currents(vehicle: Vehicle, voltages: np.ndarray, v, omega) -> np.ndarray:
    """Steady armature currents ``(E − N k_b φ̇)/R_a`` [A] for voltages at speeds ``(v, ω)``."""
    p = vehicle.params
    state = np.zeros(np.shape(v) + (vehicle.n_states,))
    state[..., 3] = v
    state[..., 4] = omega
    phi = vehicle.wheel_speeds(state)
    return (voltages - p.gear_ratio * p.backemf_constant * phi) / p.armature_resistance


class LQRController(ModelBasedController):
    """Gain-scheduled discrete LQR on the robot-frame tracking errors, motors included.

    Parameters
    ----------
    vehicle_params : VehicleParams or Vehicle, optional
        The controller's model (scalar parameters; Tables 1 and 2 by default). It may differ
        from the simulated plant.
    q_along, q_cross : float
        Weights on the along-track and cross-track errors [1/m²].
    q_heading : float
        Weight on the heading error [1/rad²].
    q_speed : float
        Weight on the speed error [s²/m²].
    q_yaw_rate : float
        Weight on the yaw-rate error [s²/rad²].
    r_voltage : float
        Weight on each voltage deviation from the feed-forward [1/V²].
    q_current : float
        Weight on each armature-current error [1/A²] (only used when ``L_a > 0``).
    sample_time : float
        Sampling period [s]; also the discretisation step of the LQR design.
    voltage_limit : float, optional
        Symmetric motor voltage limit [V] (``None``: unlimited). No integrator, so no
        anti-windup is needed.
    speed_range : (float, float)
        Scheduling grid in ``|v_r|`` [m/s], ``0 < low < high``: the forward table's speeds,
        and negated, the reversing table's.
    yaw_rate_limit : float
        Scheduling grid in ``ω_r`` is ``[−yaw_rate_limit, yaw_rate_limit]`` [rad/s].
    grid : (int, int)
        Number of grid points in ``v_r`` and ``ω_r`` (each >= 2).
    name : str
        Label in results.
    output : {"voltage", "twist"}
        What :meth:`step` returns: voltages ``E_ff − K z`` [V], or the kinematic LQR's twist
        ``[v_c, ω_c]`` [m/s, rad/s] (module docstring, "Twist output").

    Notes
    -----
    Every weight may be an array of shape ``(B,)`` (one design per member); a table is then
    computed per distinct weight set. The defaults (:data:`DEFAULTS`) follow Bryson's rule
    (``q = 1/(largest acceptable value)²``) with 5 cm along-track, 2 cm cross-track, 0.05 rad
    heading, 0.1 m/s speed, 0.2 rad/s yaw-rate errors, 12 V voltage deviation and 2 A current:
    defaults, not tuned yet. :data:`TUNABLE` gives the search bounds.
    """

    compiled_law: ClassVar[str | None] = "lqr"

    DEFAULTS: ClassVar[dict[str, float]] = {
        "q_along": 400.0,  # 1 / (0.05 m)²
        "q_cross": 2500.0,  # 1 / (0.02 m)²
        "q_heading": 400.0,  # 1 / (0.05 rad)²
        "q_speed": 100.0,  # 1 / (0.1 m/s)²
        "q_yaw_rate": 25.0,  # 1 / (0.2 rad/s)²
        "r_voltage": 1.0 / 144.0,  # 1 / (12 V)²
    }
    #: Tunable parameters: name -> (lower bound, upper bound, unit); search them on a log scale.
    TUNABLE: ClassVar[dict[str, tuple[float, float, str]]] = {
        "q_along": (1.0, 1e6, "1/m^2"),
        "q_cross": (1.0, 1e6, "1/m^2"),
        "q_heading": (1.0, 1e6, "1/rad^2"),
        "q_speed": (1e-2, 1e5, "s^2/m^2"),
        "q_yaw_rate": (1e-2, 1e5, "s^2/rad^2"),
        "r_voltage": (1e-5, 1.0, "1/V^2"),
    }
    PER_MEMBER = (
        "q_along",
        "q_cross",
        "q_heading",
        "q_speed",
        "q_yaw_rate",
        "r_voltage",
        "q_current",
    )

    def __init__(
        self,
        vehicle_params: VehicleParams | Vehicle | None = None,
        q_along: ArrayLike = DEFAULTS["q_along"],
        q_cross: ArrayLike = DEFAULTS["q_cross"],
        q_heading: ArrayLike = DEFAULTS["q_heading"],
        q_speed: ArrayLike = DEFAULTS["q_speed"],
        q_yaw_rate: ArrayLike = DEFAULTS["q_yaw_rate"],
        r_voltage: ArrayLike = DEFAULTS["r_voltage"],
        q_current: ArrayLike = 0.25,
        sample_time: float = 0.01,
        voltage_limit: float | None = None,
        speed_range: tuple[float, float] = (0.05, 1.5),
        yaw_rate_limit: float = 2.0,
        grid: tuple[int, int] = (12, 17),
        name: str = "lqr",
        output: Output = "voltage",
    ) -> None:
        self.output = check_output(output)
        self._configure(vehicle_params, locals(), positive=self.PER_MEMBER)
        lo_hi = np.asarray(speed_range, dtype=float)
        if lo_hi.shape != (2,) or not np.all(np.isfinite(lo_hi)) or not 0 < lo_hi[0] < lo_hi[1]:
            raise ConfigError(
                "controller.speed_range", speed_range, "[low, high] with 0 < low < high [m/s]"
            )
        self.speed_range = (float(lo_hi[0]), float(lo_hi[1]))
        if not (np.isfinite(yaw_rate_limit) and yaw_rate_limit > 0):
            raise ConfigError(
                "controller.yaw_rate_limit", yaw_rate_limit, "a finite number > 0 [rad/s]"
            )
        self.yaw_rate_limit = float(yaw_rate_limit)
        g = np.asarray(grid)
        if g.shape != (2,) or not np.all(g == np.round(g)) or np.any(g < 2):
            raise ConfigError("controller.grid", grid, "[n_speed, n_yaw_rate], integers >= 2")
        self.grid = (int(g[0]), int(g[1]))
        # the error state: pose, velocities (and currents) for voltages; the pose for a twist
        self.n_errors = 3 if self.output == "twist" else self.vehicle.n_states
        self._speeds = np.linspace(*self.speed_range, self.grid[0])
        self._yaw_rates = np.linspace(-self.yaw_rate_limit, self.yaw_rate_limit, self.grid[1])
        self._tables: dict[tuple[float, ...], np.ndarray] = {}

    # ------------------------------------------------------------------ design
    def _weights_of(self, member: int) -> tuple[float, ...]:
        out = []
        for wname in self.PER_MEMBER:
            value = getattr(self, wname)
            out.append(
                float(
                    value[member]
                    if isinstance(value, np.ndarray) and value.size > 1
                    else np.ravel(value)[0]
                )
            )
        return tuple(out)

    def linearisation(self, v_r: float, omega_r: float) -> tuple[np.ndarray, np.ndarray]:
        """Continuous tracking-error model ``ż = A z + B δE`` about ``(v_r, ω_r)``.

        With ``output="twist"``, the kinematic model ``ż = A_k z + B_k δq`` of the pose errors.

        Returns
        -------
        A : ndarray, shape (n, n)
        B : ndarray, shape (n, 2)
            ``n = 5`` (``7`` with armature inductance, ``3`` for a twist), error order of the
            module docstring.
        """
        if self.output == "twist":
            a = np.array([[0.0, omega_r, 0.0], [-omega_r, 0.0, v_r], [0.0, 0.0, 0.0]])
            return a, np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, -1.0]])
        vehicle = self.vehicle
        n = vehicle.n_states
        nq = n - 3  # v, ω (, i_R, i_L)
        base = np.zeros(n)
        base[3], base[4] = v_r, omega_r
        # central differences of the velocity/current equations: exact for their polynomial form
        step_q = 1e-3 * np.maximum(1.0, np.abs(base[3:]))
        states = np.tile(base, (2 * nq + 4, 1))
        volts = np.zeros((2 * nq + 4, 2))
        for j in range(nq):
            states[2 * j, 3 + j] += step_q[j]
            states[2 * j + 1, 3 + j] -= step_q[j]
        for j in range(2):
            volts[2 * nq + 2 * j, j] = 1.0
            volts[2 * nq + 2 * j + 1, j] = -1.0
        d = vehicle.derivative(states, volts)[:, 3:]
        jq = np.stack([(d[2 * j] - d[2 * j + 1]) / (2 * step_q[j]) for j in range(nq)], axis=1)
        je = np.stack([(d[2 * nq + 2 * j] - d[2 * nq + 2 * j + 1]) / 2.0 for j in range(2)], axis=1)
        a = np.zeros((n, n))
        b = np.zeros((n, 2))
        a[0, 1], a[0, 3] = omega_r, 1.0
        a[1, 0], a[1, 2] = -omega_r, v_r
        a[2, 4] = 1.0
        a[3:, 3:] = jq
        b[3:] = -je
        return a, b

    def discrete_model(self, v_r: float, omega_r: float) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold discretisation ``(A_d, B_d)`` of :meth:`linearisation` at ``h``."""
        a, b = self.linearisation(v_r, omega_r)
        n = a.shape[0]
        block = np.zeros((n + 2, n + 2))
        block[:n, :n] = a
        block[:n, n:] = b
        phi = scipy.linalg.expm(block * self.sample_time)
        return phi[:n, :n], phi[:n, n:]

    def weight_matrices(self, member: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``Q`` (n × n) and ``R`` (2 × 2) of batch member ``member``."""
        qa, qc, qh, qv, qw, rv, qi = self._weights_of(member)
        if self.output == "twist":
            return np.diag([qa, qc, qh]), np.diag([qv, qw])
        diag = [qa, qc, qh, qv, qw] + [qi, qi] * (self.n_errors == 7)
        return np.diag(diag), rv * np.eye(2)

    def gain(self, v_r: float, omega_r: float, member: int = 0) -> np.ndarray:
        """The exact (not interpolated) LQR gain ``K`` at ``(v_r, ω_r)``, shape ``(2, n)``."""
        ad, bd = self.discrete_model(v_r, omega_r)
        q, r = self.weight_matrices(member)
        p = scipy.linalg.solve_discrete_are(ad, bd, q, r)
        return np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)

    def _design_key(self, member: int, direction: float) -> Hashable | None:
        """Everything the gain table of ``member`` in ``direction`` depends on, or ``None``
        where that is not known (a model of a :class:`Vehicle` subclass, whose dynamics may
        hold more than its parameters): then the table is not shared between controllers."""
        if type(self.vehicle) is not Vehicle:
            return None
        params = self.vehicle.params
        model = tuple(_exact(getattr(params, f.name)) for f in dataclasses.fields(params))
        return (
            type(self),  # a subclass may design differently
            self.output,
            self.n_errors,
            _exact(self.sample_time),
            tuple(_exact(s) for s in self._speeds),
            tuple(_exact(w) for w in self._yaw_rates),
            tuple(_exact(w) for w in self._weights_of(member)),
            _exact(direction),
            model,
        )

    def _designed(self, member: int, direction: float) -> bool:
        """Whether the table of ``member`` in ``direction`` is known (no Riccati to solve)."""
        if (*self._weights_of(member), direction) in self._tables:
            return True
        return _designed_table(self._design_key(member, direction)) is not None

    def _table(self, member: int, direction: float = 1.0) -> np.ndarray:
        """Gains at the grid nodes ``(direction · speeds, yaw_rates)``: 1 forward, −1 reversing."""
        key = (*self._weights_of(member), direction)
        if key not in self._tables:
            design = self._design_key(member, direction)
            table = _designed_table(design)
            if table is None:
                table = np.empty((self.grid[0], self.grid[1], 2, self.n_errors))
                for i, speed in enumerate(self._speeds):
                    for j, w_r in enumerate(self._yaw_rates):
                        table[i, j] = self.gain(direction * speed, w_r, member)
                table.flags.writeable = False
                _keep_table(design, table)
            self._tables[key] = table
        return self._tables[key]

    # ------------------------------------------------------------------ control
    def reset(self, batch_size: int) -> None:
        """Check array weights against the batch size and build the gain tables."""
        b = self._start_batch(batch_size)
        per_member = any(
            isinstance(value, np.ndarray) and value.shape == (b,) and b > 1
            for value in (getattr(self, wname) for wname in self.PER_MEMBER)
        )
        members = range(b) if per_member else range(1)
        designed = all(self._designed(m, d) for m in members for d in (1.0, -1.0))
        # one BLAS thread: the same gains, bit for bit, whatever the environment's thread count
        # (not entered when every table is known: it costs tens of milliseconds a call)
        blas = contextlib.nullcontext() if designed else threadpool_limits(1, user_api="blas")
        with blas:
            self._gain_table = np.stack([self._table(m) for m in members])
            self._reverse_gain_table = np.stack([self._table(m, -1.0) for m in members])
        # (D, direction, n_v, n_ω, 2, n): direction 0 for v_r >= 0, 1 for v_r < 0
        self._direction_tables = np.stack((self._gain_table, self._reverse_gain_table), axis=1)
        self._member_index = np.arange(b) if per_member else np.zeros(b, dtype=np.intp)

    def law(self) -> LQRLaw:
        """The scheduled voltage law of the reset controller (for the compiled loop).

        Raises
        ------
        ConfigError
            Naming ``controller.output`` for a twist-output controller.
        """
        refuse_law_export(self)
        if self._batch is None:
            raise RuntimeError("LQRController.law called before reset(batch_size)")
        return LQRLaw(
            speeds=self._speeds,
            yaw_rates=self._yaw_rates,
            gain_table=self._gain_table,
            reverse_gain_table=self._reverse_gain_table,
            member_index=self._member_index,
            n_errors=self.n_errors,
            voltage_limit=self.voltage_limit,
            model=self.vehicle,
        )

    def scheduled_gain(self, v_r: np.ndarray, omega_r: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of the gain table at ``(v_r, ω_r)`` (clamped), ``(B, 2, n)``.

        The table of the reference's direction: the forward one at ``v_r`` for ``v_r >= 0``,
        the reversing one at ``|v_r|`` for ``v_r < 0``.
        """
        if self._batch is None:
            raise RuntimeError("LQRController.scheduled_gain called before reset(batch_size)")
        v_r = np.asarray(v_r)
        direction = (v_r < 0.0).astype(np.intp)
        sv = np.clip(np.abs(v_r), self._speeds[0], self._speeds[-1])
        sw = np.clip(omega_r, self._yaw_rates[0], self._yaw_rates[-1])
        fv = (sv - self._speeds[0]) / (self._speeds[1] - self._speeds[0])
        fw = (sw - self._yaw_rates[0]) / (self._yaw_rates[1] - self._yaw_rates[0])
        iv = np.minimum(fv.astype(np.intp), self.grid[0] - 2)
        iw = np.minimum(fw.astype(np.intp), self.grid[1] - 2)
        tv = (fv - iv)[:, None, None]
        tw = (fw - iw)[:, None, None]
        t = self._direction_tables
        m = self._member_index
        d = direction
        return (
            (1 - tv) * (1 - tw) * t[m, d, iv, iw]
            + tv * (1 - tw) * t[m, d, iv + 1, iw]
            + (1 - tv) * tw * t[m, d, iv, iw + 1]
            + tv * tw * t[m, d, iv + 1, iw + 1]
        )

    def errors(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Error state ``z`` (``(B, n)``) and feed-forward voltages ``E_ff`` (``(B, 2)``)."""
        s = obs.state
        b = s.shape[0]
        xr, yr, thr, vr, wr, dvr, dwr = reference_fields(obs.reference, b)
        e1, e2, e3 = robot_frame_errors(xr, yr, thr, s[:, 0], s[:, 1], s[:, 2])
        e_ff = feedforward_voltages(self.vehicle, vr, wr, dvr, dwr)
        columns = [e1, e2, e3, vr - s[:, 3], wr - s[:, 4]]
        if self.n_errors == 7:
            i_ff = _feedforward_currents(self.vehicle, e_ff, vr, wr)
            columns += [i_ff[:, 0] - s[:, 5], i_ff[:, 1] - s[:, 6]]
        return np.stack(columns, axis=-1), e_ff

    def twist(self, obs: Observation) -> np.ndarray:
        """The kinematic LQR's command ``[v_r, ω_r] − K_k z`` [m/s, rad/s], shape ``(B, 2)``.

        Only for ``output="twist"`` (the gain tables are those of the kinematic design).
        """
        if self.output != "twist":
            raise ConfigError("controller.output", self.output, "'twist' for a twist command")
        s = obs.state
        xr, yr, thr, vr, wr, _, _ = reference_fields(obs.reference, s.shape[0])
        z = np.stack(robot_frame_errors(xr, yr, thr, s[:, 0], s[:, 1], s[:, 2]), axis=-1)
        k = self.scheduled_gain(vr, wr)
        return np.stack((vr, wr), axis=-1) - np.einsum("bij,bj->bi", k, z)

    def step(self, obs: Observation) -> np.ndarray:
        """Voltages ``E_ff − K z`` [V] clipped to the voltage limit, or with ``output="twist"``
        the command ``[v_c, ω_c]`` [m/s, rad/s] of :meth:`twist`; shape ``(B, 2)``."""
        self._check_observation(obs)
        if self.output == "twist":
            return self.twist(obs)
        z, e_ff = self.errors(obs)
        b = obs.state.shape[0]
        _, _, _, vr, wr, _, _ = reference_fields(obs.reference, b)
        k = self.scheduled_gain(vr, wr)
        voltages = e_ff - np.einsum("bij,bj->bi", k, z)
        if self.voltage_limit is not None:
            voltages = np.clip(voltages, -self.voltage_limit, self.voltage_limit)
        return voltages

    def config(self) -> dict[str, Any]:
        out = super().config() | {
            "speed_range": list(self.speed_range),
            "yaw_rate_limit": self.yaw_rate_limit,
            "grid": list(self.grid),
        }
        return out | {"output": self.output} if self.output == "twist" else out
