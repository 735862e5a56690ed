"""The compiled closed loop (numba): plant, controller laws and bookkeeping, one member at a time.

Everything here is plain scalar arithmetic in the equation form of the NumPy path it mirrors
(:mod:`agvtrack.vehicle`, :mod:`agvtrack.control.pid`, :mod:`agvtrack.control.fopid`,
:mod:`agvtrack.control.kanayama`, :mod:`agvtrack.control.lqr`,
:mod:`agvtrack.control.pure_pursuit`, the loop of :func:`agvtrack.sim.simulate`). The layouts of
the packed arrays are written by :mod:`agvtrack.sim.kernels`; importing this module compiles
nothing (numba compiles on the first call and caches the machine code on disk).

Every controller family's law (two-loop PID/FOPID, Kanayama, LQR, pure pursuit, the neural
controllers) is selected at compile time by a literal integer code (``numba.literally``, the
``_LAW_*`` codes, resolved by the overloads of :func:`_law_step` and :func:`_law_applied`): the
generic member loop is compiled once per family with that family's law only, so a first PID
run does not pay for compiling the Kanayama or neural laws. Each family's closed loops
(:data:`LOOPS`, members in parallel or one after the other) are module-level ``cache=True``
functions whose arguments are arrays and numbers, so numba's on-disk cache keys each by its
name, this file's stamp and its array signature. (Passing the laws as function arguments
instead embeds the address of their dispatchers in the compiled code, which numba refuses to
cache; a closure over them is keyed by a per-process identity.)

Everything compiled lives in this one file on purpose: numba invalidates a cached function when
the file that defines it changes, not when a file it calls into does, so a law or a layout
constant defined elsewhere would leave a stale loop in the cache after an edit. A new family
adds its law here with a ``_LAW_*`` code and a branch of the overloads, two loops and a
:data:`LOOPS` entry, a name in :mod:`agvtrack.sim._families` and a packer.

Only the plant's derivative is IR-inlined (numba's ``inline="always"``, into :func:`_rk4`: a
small function called four times a step). Inlining the laws into the loop made the first compile
50-110 s, against 6-10 s as separate calls (docs/benchmarks.md). Every function is compiled
with numba's reference counting (its default): an array argument of a call that LLVM does not
inline costs an atomic increment and decrement of its reference count.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from agvtrack.sim._families import (
    FAMILY_KANAYAMA,
    FAMILY_LQR,
    FAMILY_NEURAL,
    FAMILY_NN_PREVIEW,
    FAMILY_NN_TRACKER,
    FAMILY_ONLINE_NEURAL,
    FAMILY_PURE_PURSUIT,
    FAMILY_REPLAY,
    FAMILY_TEACHER_RECORD,
    FAMILY_TWO_LOOP,
)

# two-loop integer settings (ints): [topology, anti-windup h, anti-windup s, has limits h,
# has limits s, then per operator (4: h-I, h-D, s-I, s-D): type, size, table offset, state
# offset]
OP_IDENTITY = 0
OP_SOS = 1
OP_GL_FULL = 2
OP_GL_SHORT = 3
AW_CLAMP = 0
AW_BACK = 1
AW_NONE = 2
#: The packers' codes of the channels' anti-windup schemes and of the loop topologies.
ANTI_WINDUP_CODES = {"clamp": AW_CLAMP, "back_calculation": AW_BACK, "none": AW_NONE}
TOPOLOGY_CODES = {"paper": 0, "mixer": 1}
# per-channel parameter block: kp, ki, kd, tau, lo, hi, tracking time
CH_PARAMS = 7
# per-channel state block: integral, derivative, prev derivative input, first, last unsat,
# last output, last di
CH_STATE = 7
# the first-sample flag's place in a channel's state block (two-loop and neural channels)
CH_FIRST = 3


@njit
def _row(j: int, rows: int) -> int:
    """Row of member ``j`` in a table with one shared row or one row per member."""
    if rows > 1:
        return j
    return j - j  # zero of j's type (a prange index may be unsigned; 0 would unify to float)


@njit
def _wrap(d: float) -> float:
    return math.atan2(math.sin(d), math.cos(d))


@njit(inline="always")
def _derivative(s, e_r, e_l, t_r, t_l, has_load, pc, out):
    """Vehicle.derivative for one member (constants pc: cv cw tv tw gv gw dv dw + inductance)."""
    th = s[2]
    v = s[3]
    w = s[4]
    cv, cw, tv, tw, gv, gw, dv, dw = pc[0], pc[1], pc[2], pc[3], pc[4], pc[5], pc[6], pc[7]
    out[2] = w
    if pc[16] != 0.0:
        # one vehicle with scalar parameters: the association of Vehicle._derivative_single
        out[0] = v * math.cos(th)
        out[1] = v * math.sin(th)
        if s.shape[0] == 7:
            vd = cv * w * w - dv * v + gv * (s[5] + s[6])
            wd = -cw * w * v - dw * w + gw * (s[5] - s[6])
        else:
            vd = cv * w * w - dv * v + gv * (e_r + e_l)
            wd = -cw * w * v - dw * w + gw * (e_r - e_l)
        if has_load:
            vd -= tv * (t_r + t_l)
            wd -= tw * (t_r - t_l)
    else:
        # the association of Vehicle._derivative_batch
        out[0] = math.cos(th) * v
        out[1] = math.sin(th) * v
        if s.shape[0] == 7:
            vd = (s[5] + s[6]) * gv
            wd = (s[5] - s[6]) * gw
        else:
            vd = (e_r + e_l) * gv
            wd = (e_r - e_l) * gw
        vd += (w * w) * cv
        vd -= v * dv
        wd -= (w * v) * cw
        wd -= w * dw
        if has_load:
            vd -= (t_r + t_l) * tv
            wd -= (t_r - t_l) * tw
    out[3] = vd
    out[4] = wd
    if s.shape[0] == 7:
        inv_la, ra_la, kv_la, kw_la = pc[8], pc[9], pc[10], pc[11]
        ev = v * kv_la
        ew = w * kw_la
        out[5] = e_r * inv_la - s[5] * ra_la - ev - ew
        out[6] = e_l * inv_la - s[6] * ra_la - ev + ew


@njit
def _rk4(s, e_r, e_l, t_r, t_l, has_load, pc, dt, k1, k2, k3, k4, tmp, new):
    n = s.shape[0]
    _derivative(s, e_r, e_l, t_r, t_l, has_load, pc, k1)
    for i in range(n):
        tmp[i] = s[i] + (0.5 * dt) * k1[i]
    _derivative(tmp, e_r, e_l, t_r, t_l, has_load, pc, k2)
    for i in range(n):
        tmp[i] = s[i] + (0.5 * dt) * k2[i]
    _derivative(tmp, e_r, e_l, t_r, t_l, has_load, pc, k3)
    for i in range(n):
        tmp[i] = s[i] + dt * k3[i]
    _derivative(tmp, e_r, e_l, t_r, t_l, has_load, pc, k4)
    for i in range(n):
        new[i] = s[i] + (dt / 6.0) * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])


# ------------------------------------------------------------------------------- two-loop
@njit
def _operator(op_type, size, table, t_off, state, s_off, sample, x, scratch):
    """One fractional operator's step (identity, SOS cascade, GL full or short memory)."""
    if op_type == OP_IDENTITY:
        return x
    if op_type == OP_SOS:
        # table: per section (b0, c1, c2, a1, a2) with c1 = b1 - a1 b0, c2 = b2 - a2 b0;
        # state: the two delay registers of every section (transposed direct form II)
        u = x
        for i in range(size // 2):
            t = t_off + 5 * i
            z1 = state[s_off + 2 * i]
            y = table[t] * u + z1
            state[s_off + 2 * i] = table[t + 1] * u - table[t + 3] * z1 + state[s_off + 2 * i + 1]
            state[s_off + 2 * i + 1] = table[t + 2] * u - table[t + 4] * z1
            u = y
        return u
    if op_type == OP_GL_FULL:
        # table: weights w_0..w_{size-1}; state: the whole history
        state[s_off + sample] = x
        out = 0.0
        for i in range(sample + 1):
            out += state[s_off + i] * table[t_off + sample - i]
        return out
    # short memory: ring buffer of `size` samples, weights w_0..w_{size-1}
    state[s_off + sample % size] = x
    out = 0.0
    top = min(sample, size - 1)
    for j in range(top, -1, -1):
        out += state[s_off + (sample - j) % size] * table[t_off + j]
    return out


@njit
def _pid_advance(e, integrand, din, dt, p, po, st, so, aw, has_limits):
    """PIDChannel._advance for one member (params p[po:], state st[so:])."""
    kp, ki, kd, tau, lo, hi, tt = (
        p[po],
        p[po + 1],
        p[po + 2],
        p[po + 3],
        p[po + 4],
        p[po + 5],
        p[po + 6],
    )
    if st[so + 3] != 0.0:  # first sample after reset
        st[so + 2] = din
        st[so + 3] = 0.0
    prop = kp * e
    st[so + 1] = (tau * st[so + 1] + kd * (din - st[so + 2])) / (tau + dt)
    st[so + 2] = din
    di = ki * dt * integrand
    u_unsat = prop + st[so] + di + st[so + 1]
    u = u_unsat
    if has_limits:
        u = min(max(u_unsat, lo), hi)
        if aw == AW_CLAMP:
            if (u_unsat > hi and di > 0) or (u_unsat < lo and di < 0):
                di = 0.0
            u = min(max(prop + st[so] + di + st[so + 1], lo), hi)
    st[so] = st[so] + di
    if aw == AW_BACK:
        st[so] = st[so] + (dt / tt) * (u - u_unsat)
    st[so + 4] = u_unsat
    st[so + 5] = u
    st[so + 6] = di
    return u


@njit
def _pid_feedback(a, dt, p, po, st, so, aw):
    """PIDChannel.feedback for one member."""
    if st[so + 3] != 0.0:
        return
    last = st[so + 5]
    gap = a - last
    tol = 1e-12 * (1.0 + abs(last))
    if aw == AW_CLAMP:
        last_di = st[so + 6]
        if (gap < -tol and last_di > 0) or (gap > tol and last_di < 0):
            st[so] = st[so] - last_di
            st[so + 6] = 0.0
    elif aw == AW_BACK:
        st[so] = st[so] + (dt / p[po + 6]) * gap
    st[so + 5] = a


@njit
def _two_loop_applied(ints, p, st, dt, e_r, e_l):
    if ints[0] == 0:
        a_h = e_r
        a_s = e_l
    else:
        a_h = 0.5 * (e_r - e_l)
        a_s = 0.5 * (e_r + e_l)
    _pid_feedback(a_h, dt, p, 1, st, 0, ints[1])
    _pid_feedback(a_s, dt, p, 1 + CH_PARAMS, st, CH_STATE, ints[2])


@njit
def _channel_step(c, e, ints, p, table, st, sample, dt, scratch):
    """One channel: its two operators, then the discrete PID law."""
    base = 5 + 8 * c
    # a PID channel's operators are identities: skip the (not inlined) operator calls
    g_i = e
    if ints[base] != OP_IDENTITY:
        g_i = _operator(
            ints[base],
            ints[base + 1],
            table,
            ints[base + 2],
            st,
            ints[base + 3],
            sample,
            e,
            scratch,
        )
    g_d = e
    if ints[base + 4] != OP_IDENTITY:
        g_d = _operator(
            ints[base + 4],
            ints[base + 5],
            table,
            ints[base + 6],
            st,
            ints[base + 7],
            sample,
            e,
            scratch,
        )
    return _pid_advance(
        e, g_i, g_d, dt, p, 1 + CH_PARAMS * c, st, CH_STATE * c, ints[1 + c], ints[3 + c]
    )


@njit
def _two_loop_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    u_h = _channel_step(0, _wrap(ref[2] - meas[2]), ints, p, table, st, sample, dt, scratch)
    u_s = _channel_step(1, ref[3] - meas[3], ints, p, table, st, sample, dt, scratch)
    if ints[0] == 0:
        out[0] = u_h
        out[1] = u_s
    else:
        out[0] = u_s + u_h
        out[1] = u_s - u_h
    limit = p[0]
    if limit > 0.0:
        _clip_pair(out, limit)
        _two_loop_applied(ints, p, st, dt, out[0], out[1])


# ------------------------------------------------------------------ model-based laws
# The model block of Kanayama, LQR and pure pursuit (15 numbers from p[o]): the diagonals of
# M̄ and F̄, m a (Coriolis), B̄⁻¹ row-major, L, 1/r, N k_m, N k_b, N² b_m, R_a.
MODEL_BLOCK = 15


@njit
def _frame_errors(xr, yr, tr, x, y, th):
    """agvtrack.metrics.robot_frame_errors for one member: along, cross [m], heading [rad]."""
    dx, dy = xr - x, yr - y
    c, s = math.cos(th), math.sin(th)
    return c * dx + s * dy, -s * dx + c * dy, _wrap(tr - th)


@njit
def _torque_voltages(p, o, v, w, a0, a1):
    """Computed torque for accelerations (a0, a1) at speeds (v, ω), through the motor inverse
    at the same speeds (control._model_based.computed_torques, Vehicle.voltages_for_torques):
    the voltages [V] of the right and left motor."""
    m11, m22, d11, d22, ma = p[o], p[o + 1], p[o + 2], p[o + 3], p[o + 4]
    i00, i01, i10, i11 = p[o + 5], p[o + 6], p[o + 7], p[o + 8]
    half, inv_r, nkm, nkb, n2bm, ra = (
        p[o + 9],
        p[o + 10],
        p[o + 11],
        p[o + 12],
        p[o + 13],
        p[o + 14],
    )
    cor = ma * w
    g0 = m11 * a0 + (-cor) * w + d11 * v
    g1 = m22 * a1 + cor * v + d22 * w
    tau_r = i00 * g0 + i01 * g1
    tau_l = i10 * g0 + i11 * g1
    lw = w * half
    phi_r = (v + lw) * inv_r
    phi_l = (v - lw) * inv_r
    return (
        ra * ((tau_r + n2bm * phi_r) / nkm) + nkb * phi_r,
        ra * ((tau_l + n2bm * phi_l) / nkm) + nkb * phi_l,
    )


@njit
def _clip_pair(out, limit):
    """Clip both voltages to ±limit [V] in place (no limit if limit <= 0)."""
    if limit > 0.0:
        out[0] = min(max(out[0], -limit), limit)
        out[1] = min(max(out[1], -limit), limit)


@njit
def _kanayama_step(p, meas, ref, out):
    """Kanayama's kinematic law + computed torque; p: kx, ky, kθ, k4, limit, model block."""
    kx, ky, kth, k4 = p[0], p[1], p[2], p[3]
    v, w = meas[3], meas[4]
    vr, wr, dvr, dwr = ref[3], ref[4], ref[5], ref[6]
    e1, e2, e3 = _frame_errors(ref[0], ref[1], ref[2], meas[0], meas[1], meas[2])
    if vr < 0.0:
        kth = -kth  # σ k_θ of KanayamaController.commands: heading damping when reversing
    c3 = math.cos(e3)
    s3 = math.sin(e3)
    v_c = vr * c3 + kx * e1
    w_c = wr + vr * (ky * e2 + kth * s3)
    de1 = w * e2 - v + vr * c3
    de2 = -w * e1 + vr * s3
    de3 = wr - w
    dv_c = dvr * c3 - vr * s3 * de3 + kx * de1
    dw_c = dwr + dvr * (ky * e2 + kth * s3) + vr * (ky * de2 + kth * c3 * de3)
    out[0], out[1] = _torque_voltages(p, 5, v, w, dv_c + k4 * (v_c - v), dw_c + k4 * (w_c - w))
    _clip_pair(out, p[4])


@njit
def _lqr_step(ints, p, table, meas, ref, out):
    """LQRController.step for one member (5 error states).

    ints: grid points in v_r and ω_r; p: limit, model block, then v_r's first and last grid
    value and step, the same for ω_r; table: the forward gain table (n_v, n_ω, 2, 5), then
    the reversing one (gains at −v_r nodes), C order. A reference with v_r < 0 reads the
    reversing table at |v_r|.
    """
    n_w = ints[1]
    vr, wr = ref[3], ref[4]
    e1, e2, e3 = _frame_errors(ref[0], ref[1], ref[2], meas[0], meas[1], meas[2])
    ff_r, ff_l = _torque_voltages(p, 1, vr, wr, ref[5], ref[6])
    g = 1 + MODEL_BLOCK
    speed = vr
    table_start = 0
    if vr < 0.0:
        speed = -vr
        table_start = ints[0] * n_w * 10
    fv = (min(max(speed, p[g]), p[g + 1]) - p[g]) / p[g + 2]
    fw = (min(max(wr, p[g + 3]), p[g + 4]) - p[g + 3]) / p[g + 5]
    iv = min(int(fv), ints[0] - 2)
    iw = min(int(fw), n_w - 2)
    tv = fv - iv
    tw = fw - iw
    c00 = (1 - tv) * (1 - tw)
    c10 = tv * (1 - tw)
    c01 = (1 - tv) * tw
    c11 = tv * tw
    o00 = table_start + (iv * n_w + iw) * 10
    o10 = o00 + n_w * 10
    o01 = o00 + 10
    o11 = o10 + 10
    z = (e1, e2, e3, vr - meas[3], wr - meas[4])
    ff = (ff_r, ff_l)
    for i in range(2):
        acc = 0.0
        for j in range(5):
            r = 5 * i + j
            k = (
                c00 * table[o00 + r]
                + c10 * table[o10 + r]
                + c01 * table[o01 + r]
                + c11 * table[o11 + r]
            )
            acc += k * z[j]
        out[i] = ff[i] - acc
    _clip_pair(out, p[0])


@njit
def _sinc(u):
    """numpy.sinc(u / π) as NumPy evaluates it (sin(π x)/(π x), x = 0 taken as 1e-20)."""
    x = u / math.pi
    if x == 0.0:
        x = 1.0e-20
    y = math.pi * x
    return math.sin(y) / y


@njit
def _arc_point(x, y, th, v, w, tau):
    """control.pure_pursuit.arc_window at one time offset ``tau`` [s]: (x, y) [m]."""
    u = w * tau
    half = 0.5 * u
    sinc = _sinc(u)
    cosc = half * _sinc(half) ** 2
    dist = v * tau
    c, s = math.cos(th), math.sin(th)
    return x + dist * (c * sinc - s * cosc), y + dist * (s * sinc + c * cosc)


@njit(inline="always")
def _arc_vertex(path, j, arc, tau, px, py):
    """Vertex ``j`` of the arc window (control.pure_pursuit.arc_window at the time offset
    ``tau`` [s]) and its distance to the vehicle at ``(px, py)`` [m], computed once: ``path``
    rows x, y, distance (-1: not yet computed); ``arc``: x, y, cos θ, sin θ, v, ω of the
    reference sample. Returns the distance."""
    if path[2, j] < 0.0:
        u = arc[5] * tau
        half = 0.5 * u
        sinc = _sinc(u)
        cosc = half * _sinc(half) ** 2
        dist = arc[4] * tau
        c, s = arc[2], arc[3]
        path[0, j] = arc[0] + dist * (c * sinc - s * cosc)
        path[1, j] = arc[1] + dist * (s * sinc + c * cosc)
        path[2, j] = math.hypot(path[0, j] - px, path[1, j] - py)
    return path[2, j]


@njit
def _chord_bounds(v, w, tau, d0, margin):
    """Bounds on the distance from the vehicle to the arc's vertex at ``tau`` [s] without
    computing it [m]: the vertex is a chord ``|v τ| |sinc(ω τ / 2)|`` away from the reference
    point (speed ``v``, yaw rate ``w``), which is ``d0`` from the vehicle (triangle
    inequality), and ``1 − x²/6 <= sinc x <= 1 − x²/6 + x⁴/120`` (the latter used for
    ``|x| <= 1``, else 1). ``margin`` covers the round-off of the computed vertices."""
    a = abs(v * tau)
    x2 = (w * tau) ** 2 / 4.0
    low = a * (1.0 - x2 / 6.0) - d0 - margin
    high = (a * (1.0 - x2 / 6.0 + x2 * x2 / 120.0) if x2 <= 1.0 else a) + d0 + margin
    return low, high


@njit
def _index_reaching(taus, n, j, level, direction):
    """From index ``j`` on, in ``direction`` (1: up, -1: down), the first index whose time
    offset reaches ``level`` (``taus[k] >= level`` up, ``taus[k] <= -level`` down), or ``n``
    (up) or -1 (down) if none; ``taus`` increasing and evenly spaced (a first guess from the
    spacing, then corrected against ``taus``)."""
    if not level < math.inf:
        return n if direction > 0 else -1
    span = taus[n - 1] - taus[0]
    guess = (direction * level - taus[0]) / span * (n - 1) if span > 0.0 else float(j)
    guess = min(max(guess, -1.0), float(n))
    if direction > 0:
        k = max(j, min(int(math.floor(guess)), n))
        while k > j and taus[k - 1] >= level:
            k -= 1
        while k < n and taus[k] < level:
            k += 1
        return k
    k = min(j, max(int(math.ceil(guess)), -1))
    while k < j and taus[k + 1] <= -level:
        k += 1
    while k >= 0 and taus[k] > -level:
        k -= 1
    return k


@njit
def _arc_lookahead(path, n, taus, arc, px, py, big_l):
    """_lookahead_point on the arc window, computing only the vertices the answer depends on.

    The same answer, bit for bit, as building all ``n`` vertices (``taus``: their time offsets,
    increasing) and searching them: a vertex is skipped only where the chord bounds of
    :func:`_chord_bounds` prove it cannot be the nearest one (farther than a vertex already
    computed) nor either end of the first crossing of the circle of radius ``big_l``; the
    fallback without a crossing computes every vertex.
    """
    for j in range(n):
        path[2, j] = -1.0
    v, w = arc[4], arc[5]
    d0 = math.hypot(arc[0] - px, arc[1] - py)
    margin = 1e-9 * (
        1.0 + abs(arc[0]) + abs(arc[1]) + abs(px) + abs(py)
        + abs(arc[4]) * max(abs(taus[0]), abs(taus[n - 1]))
    )  # fmt: skip
    # the nearest vertex: from the one closest in time outwards; the chord's lower bound
    # |v| τ (1 − ω²τ²/24) grows with |τ| while ω²τ² < 8, so past the first vertex it rules out
    # every vertex up to there is ruled out too
    seed = min(max(_index_reaching(taus, n, 0, 0.0, 1), 0), n - 1)  # the first τ >= 0
    while seed > 0 and abs(taus[seed - 1]) < abs(taus[seed]):
        seed -= 1
    best = _arc_vertex(path, seed, arc, taus[seed], px, py)
    nearest = seed
    w2 = w * w
    monotone_until = math.sqrt(8.0 / w2) if w2 > 0.0 else math.inf
    for direction in (1, -1):
        j = seed + direction
        while 0 <= j < n:
            low, _ = _chord_bounds(v, w, taus[j], d0, margin)
            if low > best + margin:
                if w2 * taus[j] * taus[j] < 8.0:
                    reached = _index_reaching(taus, n, j, monotone_until, direction)
                    j = max(j + 1, reached) if direction > 0 else min(j - 1, reached)
                    continue
            else:
                d = _arc_vertex(path, j, arc, taus[j], px, py)
                if d < best or (d == best and j < nearest):
                    best, nearest = d, j
            j += direction
    # the first crossing after the nearest vertex: vertex j at or beyond L, j - 1 within it;
    # the chord's upper bound grows with τ > 0, so the vertices up to |v| τ + d0 < L are within
    within_until = (big_l - d0 - margin) / abs(v) if v != 0.0 else math.inf
    j = nearest + 1
    while j < n:
        if taus[j] >= 0.0 and taus[j] < within_until:
            j = max(j + 1, _index_reaching(taus, n, j, within_until, 1))
            continue
        _, high = _chord_bounds(v, w, taus[j], d0, margin)
        low, _ = _chord_bounds(v, w, taus[j - 1], d0, margin)
        # skipped: vertex j within L, or vertex j - 1 beyond it
        if (
            high >= big_l
            and low < big_l
            and _arc_vertex(path, j, arc, taus[j], px, py) >= big_l
            and _arc_vertex(path, j - 1, arc, taus[j - 1], px, py) < big_l
        ):
            return _crossing_point(path, j, px, py, big_l)
        j += 1
    for j in range(n):
        _arc_vertex(path, j, arc, taus[j], px, py)
    return _beyond_nearest(path, n, nearest, big_l)


@njit
def _lookahead_point(path, n, x, y, big_l):
    """control.pure_pursuit.lookahead_point on ``path`` (rows: x, y, distance to (x, y))."""
    nearest = 0
    for j in range(n):
        path[2, j] = math.hypot(path[0, j] - x, path[1, j] - y)
        if path[2, j] < path[2, nearest]:
            nearest = j
    for j in range(nearest + 1, n):
        if path[2, j] >= big_l and path[2, j - 1] < big_l:
            return _crossing_point(path, j, x, y, big_l)
    return _beyond_nearest(path, n, nearest, big_l)


@njit
def _crossing_point(path, j, x, y, big_l):
    """Where segment p_{j-1} + s (p_j − p_{j-1}) meets the circle |p − (x, y)| = L, at the
    larger root."""
    ax = path[0, j] - path[0, j - 1]
    ay = path[1, j] - path[1, j - 1]
    bx, by = path[0, j - 1] - x, path[1, j - 1] - y
    aa = ax * ax + ay * ay
    ab = ax * bx + ay * by
    bb_l = bx * bx + by * by - big_l**2
    s = (-ab + math.sqrt(max(ab * ab - aa * bb_l, 0.0))) / (aa if aa > 0 else 1.0)
    s = min(max(s, 0.0), 1.0)
    return path[0, j - 1] + s * ax, path[1, j - 1] + s * ay


@njit
def _beyond_nearest(path, n, nearest, big_l):
    """No crossing: the vertex an arc length L beyond the nearest vertex (or the window's
    end); ``path`` row 3 receives the arc lengths."""
    path[3, 0] = 0.0
    arc = 0.0
    for j in range(1, n):
        arc += math.hypot(path[0, j] - path[0, j - 1], path[1, j] - path[1, j - 1])
        if j > nearest and arc - path[3, nearest] >= big_l:
            return path[0, j], path[1, j]
        path[3, j] = arc
    return path[0, n - 1], path[1, n - 1]


@njit
def _pure_pursuit_step(ints, p, table, st, sample, meas, ref, scratch, out):
    """PurePursuitController.step for one member.

    ints: window points N, 1 if the path windows are tabled (else the path is extrapolated as
    an arc); p: L, k_along, k_p, k_i, k_ω, limit, sample time, model block; table: the window's
    time offsets (N,), then with tabled windows the window of each sample (x (N,), y (N,));
    st: integral, last increment, unclipped command (2); scratch: room for a (4, N) path table
    and 6 numbers.
    """
    n = ints[0]
    x, y, th, v, w = meas[0], meas[1], meas[2], meas[3], meas[4]
    vr, wr = ref[3], ref[4]
    path = scratch[: 4 * n].reshape((4, n))
    if ints[1]:
        window = n + 2 * n * sample
        for j in range(n):
            path[0, j] = table[window + j]
            path[1, j] = table[window + n + j]
        tx, ty = _lookahead_point(path, n, x, y, p[0])
    else:
        arc = scratch[4 * n : 4 * n + 6]
        arc[0], arc[1], arc[2], arc[3], arc[4], arc[5] = (
            ref[0], ref[1], math.cos(ref[2]), math.sin(ref[2]), vr, wr
        )  # fmt: skip
        tx, ty = _arc_lookahead(path, n, table, arc, x, y, p[0])
    e1, _, _ = _frame_errors(ref[0], ref[1], ref[2], x, y, th)
    dx, dy = tx - x, ty - y
    lateral = -math.sin(th) * dx + math.cos(th) * dy
    d2 = dx * dx + dy * dy
    kappa = 2.0 * lateral / d2 if d2 > 0 else 0.0
    v_c = vr + p[1] * e1
    w_c = kappa * v_c
    e_v = v_c - v
    st[1] = p[3] * p[6] * e_v
    st[0] = st[0] + st[1]
    a0 = ref[5] + p[2] * e_v + st[0]
    a1 = ref[6] + p[4] * (w_c - w)
    out[0], out[1] = _torque_voltages(p, 7, v, w, a0, a1)
    st[2], st[3] = out[0], out[1]
    _clip_pair(out, p[5])
    if out[0] != st[2] or out[1] != st[3]:
        _pure_pursuit_applied(st, out[0], out[1])


@njit
def _pure_pursuit_applied(st, e_r, e_l):
    """PurePursuitController.applied: undo the last integrator step where it pushed a clipped
    voltage further into the limit."""
    high = e_r < st[2] or e_l < st[3]
    low = e_r > st[2] or e_l > st[3]
    if (high and st[1] > 0) or (low and st[1] < 0):
        st[0] = st[0] - st[1]
        st[1] = 0.0


@njit
def _member_steps(
    family, j, controller, span, settings, inputs, carry, outputs, work, out, scratch
):
    """Member ``j`` from step k0 to k1 under the law of ``family`` (see :func:`closed_loop`),
    in the buffers of :func:`_run_member`: ``work`` rows are the state, the next state, the
    measurement, the four RK4 slopes and the stage state."""
    numba.literally(family)
    ints, cparams, ctable, cstate = controller
    k0, k1, hold = span
    dt, sample_time, voltage_limit, state_bound, load_mode, flag = settings
    plant, ref, noise_std, noise, loads = inputs
    state, held, diverged, div_step, frozen = carry
    states_out, volts_out, currents_out = outputs
    n = state.shape[1]
    has_noise = noise.shape[0] > 0
    s, new, meas = work[0], work[1], work[2]
    k1v, k2v, k3v, k4v, tmp = work[3], work[4], work[5], work[6], work[7]
    for i in range(n):
        s[i] = state[j, i]
    pc = plant[_row(j, plant.shape[0])]
    cp = cparams[_row(j, cparams.shape[0])]
    ct = ctable[_row(j, ctable.shape[0])]
    rj = ref[_row(j, ref.shape[0])]
    cs = cstate[j]
    e_r = held[j, 0]
    e_l = held[j, 1]
    is_div = diverged[j]
    if div_step[j] >= 0 and not flag:
        return
    for k in range(k0, k1):
        for i in range(n):
            states_out[j, k, i] = s[i]
        if k % hold == 0:
            sample = k // hold
            if has_noise:
                row = noise[sample - k0 // hold, _row(j, noise.shape[1])]
                for i in range(n):
                    meas[i] = s[i] + noise_std[i] * row[i]
            else:
                for i in range(n):
                    meas[i] = s[i]
            _law_step(family, ints, cp, ct, cs, sample, sample_time, meas, rj[k], scratch, out)
            e_r = out[0]
            e_l = out[1]
            if voltage_limit > 0.0:
                c_r = min(max(e_r, -voltage_limit), voltage_limit)
                c_l = min(max(e_l, -voltage_limit), voltage_limit)
                if c_r != e_r or c_l != e_l:
                    _law_applied(family, ints, cp, cs, sample_time, c_r, c_l)
                e_r = c_r
                e_l = c_l
            if is_div:
                e_r = 0.0
                e_l = 0.0
        volts_out[j, k, 0] = e_r
        volts_out[j, k, 1] = e_l
        # armature currents as Vehicle.currents computes them (the state's own with inductance)
        if n == 7:
            currents_out[j, k, 0] = s[5]
            currents_out[j, k, 1] = s[6]
        else:
            lw = s[4] * pc[13]
            currents_out[j, k, 0] = (e_r - pc[12] * ((s[3] + lw) * pc[14])) / pc[15]
            currents_out[j, k, 1] = (e_l - pc[12] * ((s[3] - lw) * pc[14])) / pc[15]
        t_r = 0.0
        t_l = 0.0
        if load_mode > 0:
            lrow = loads[_row(k - k0, loads.shape[0])]
            lj = lrow[_row(j, lrow.shape[0])]
            t_r = lj[0]
            t_l = lj[1]
        _rk4(s, e_r, e_l, t_r, t_l, load_mode > 0, pc, dt, k1v, k2v, k3v, k4v, tmp, new)
        if not is_div:
            bad = False
            for i in range(n):
                if not abs(new[i]) <= state_bound:
                    bad = True
            if bad:
                div_step[j] = k + 1
                if not flag:
                    for i in range(n):
                        frozen[j, i] = new[i]
                    break
                is_div = True
                for i in range(n):
                    frozen[j, i] = s[i]
        if is_div:
            for i in range(n):
                new[i] = frozen[j, i]
        for i in range(n):
            s[i] = new[i]
    for i in range(n):
        state[j, i] = s[i]
    held[j, 0] = e_r
    held[j, 1] = e_l
    diverged[j] = is_div


@njit
def _run_member(family, j, controller, span, settings, inputs, carry, outputs):
    """One member's run under the law of ``family`` (a compile-time constant, one of the
    ``_LAW_*`` codes): its buffers, then its steps."""
    numba.literally(family)
    n = carry[0].shape[1]
    work = np.empty((8, n))
    out = np.empty(2)
    # a law's working memory: the two-loop filters need the state's width, the neural laws
    # room by their table's width, pure pursuit a (4, N) table of its N-point path window and
    # 6 numbers (N = ints[0]; its table also holds the tabled windows of every sample)
    if family == _LAW_PURE_PURSUIT:
        width = 4 * controller[0][0] + 6
    else:
        width = max(controller[3].shape[1], 4 * controller[2].shape[1])
    scratch = np.empty(max(1, width))
    _member_steps(family, j, controller, span, settings, inputs, carry, outputs, work, out, scratch)


# ------------------------------------------------------------------------------- neural laws
# The laws of NeuralController, NNTrackerController, OnlineNeuralController (per sample, its
# updates run in Python between segments), TeacherRecorder and PreviewTrackerController;
# packed by agvtrack.sim.neural_kernels.
FEATURES_FOPID = 0
FEATURES_DELAYS = 1
TF_TANSIG = 0
TF_LOGSIG = 1
TF_PURELIN = 2
TF_POSLIN = 3
#: The packers' codes of the networks' transfer functions.
TRANSFER_CODES = {
    "tansig": TF_TANSIG,
    "logsig": TF_LOGSIG,
    "purelin": TF_PURELIN,
    "poslin": TF_POSLIN,
}

# neural ints: [topology, largest layer width W, block offset of channel 0, of channel 1], then
# per channel a block of CHANNEL_INTS (offsets below) followed by its selection indices and
# its layer triples (n_out, n_in, transfer).
CH_FEATURES = 0
CH_OP_I = 1  # type, size, table offset, state offset
CH_OP_D = 5
CH_STATE_OFFSET = 9
CH_N_SELECTED = 10
CH_SELECTED_OFFSET = 11
CH_N_IN_STAGES = 12
CH_IN_STAGES_OFFSET = 13  # table: stage-major (xoffset, gain, ymin) per selected input
CH_LAYERS_OFFSET = 14  # ints: number of layers, then one triple per layer
CH_WEIGHTS_OFFSET = 15  # table: the parameter vector (MATLAB getwb order)
CH_N_OUT_STAGES = 16
CH_OUT_STAGES_OFFSET = 17  # table: (xoffset, gain, ymin) per stage, applied in reverse
CHANNEL_INTS = 18
# neural channel state: integral, derivative, previous derivative input, first-sample flag,
# e(k-1), e(k-2), then the sample's three features (NeuralChannel.last_features); the
# operators' memories follow both blocks
NEURAL_CH_STATE = 9
CH_LAST_FEATURES = 6

# online ints: a header of ONLINE_HEADER numbers, then the neural ints (from ONLINE_HEADER) and
# the teacher's two-loop ints; params, table and state are the neural law's, then the
# teacher's (state: then the record of the segment's samples, ONLINE_RECORD numbers each:
# heading features, speed features, teacher E_R, E_L, network E_R, E_L)
ONLINE_TEACHER_INTS = 0  # offset of the teacher's ints
ONLINE_TEACHER_PARAMS = 1
ONLINE_TEACHER_TABLE = 2
ONLINE_TEACHER_STATE = 3
ONLINE_RECORD_STATE = 4
ONLINE_PERIOD = 5  # samples per segment (the record's slots)
ONLINE_RUN_TEACHER = 6  # 0: the targets need no teacher ("error" targets)
ONLINE_HEADER = 7
ONLINE_RECORD = 10
# teacher recording (FAMILY_TEACHER_RECORD): the online layout with the feature extractors'
# channel blocks in place of the neural law's (no network); the teacher's voltages are applied.
# Record per sample: heading features, speed features, the two loop errors, teacher E_R, E_L.

# tracker ints: [W, layers offset (= 2), number of layers, triples...]; params: voltage limit,
# a Kanayama parameter block with zero gains and no limit (the model's computed torque), the 8
# feature scales, the output scale [V]; table: the weights
KANAYAMA_PARAMS = 20


@njit
def _transfer(code, n):
    """The MATLAB transfer functions of :mod:`agvtrack.nn.transfer` for one net input."""
    if code == TF_TANSIG:
        return math.tanh(n)
    if code == TF_LOGSIG:
        return 0.5 * (1.0 + math.tanh(0.5 * n))
    if code == TF_POSLIN:
        return max(n, 0.0)
    return n


@njit
def _network(ints, layers, weights, w_off, buf_a, buf_b):
    """An MLP's forward pass (inputs in ``buf_a``); returns the buffer holding the outputs.

    ``ints[layers]`` is the number of layers, then per layer ``(n_out, n_in, transfer)``; the
    parameters start at ``weights[w_off]`` in the layout of
    :func:`agvtrack.nn.network.parameter_layout` (per layer the bias, then the weights
    column-major).
    """
    src = buf_a
    dst = buf_b
    off = w_off
    for layer in range(ints[layers]):
        q = layers + 1 + 3 * layer
        n_out = ints[q]
        n_in = ints[q + 1]
        code = ints[q + 2]
        w = off + n_out
        # every output's net input summed over the inputs in their order, as one running sum
        # per output from 0.0; the outputs' sums advance together (input by input, along a
        # column of the weights) rather than one after the other, which lets the processor
        # overlap them: the same additions, in the same order, so the same bits
        for o in range(n_out):
            dst[o] = 0.0
        for i in range(n_in):
            x = src[i]
            column = w + i * n_out
            for o in range(n_out):
                dst[o] += x * weights[column + o]
        for o in range(n_out):
            dst[o] = _transfer(code, dst[o] + weights[off + o])
        off += n_out * (n_in + 1)
        src, dst = dst, src
    return src


@njit
def _channel_features(c, e, ints, p, table, st, sample, dt, scratch):
    """FeatureExtractor.step of channel ``c``: its three features of the error ``e``, kept in
    the channel's state at ``CH_LAST_FEATURES`` (and returned)."""
    cb = ints[2 + c]
    so = ints[cb + CH_STATE_OFFSET]
    if ints[cb + CH_FEATURES] == FEATURES_FOPID:
        # FOPIDChannel.terms: the operators, then the unit-gain filtered derivative and sum
        g_i = e
        q = cb + CH_OP_I
        if ints[q] != OP_IDENTITY:
            g_i = _operator(
                ints[q], ints[q + 1], table, ints[q + 2], st, ints[q + 3], sample, e, scratch
            )
        g_d = e
        q = cb + CH_OP_D
        if ints[q] != OP_IDENTITY:
            g_d = _operator(
                ints[q], ints[q + 1], table, ints[q + 2], st, ints[q + 3], sample, e, scratch
            )
        if st[so + 3] != 0.0:
            st[so + 2] = g_d
            st[so + 3] = 0.0
        tau = p[1 + c]
        st[so + 1] = (tau * st[so + 1] + (g_d - st[so + 2])) / (tau + dt)
        st[so + 2] = g_d
        st[so] = st[so] + dt * g_i
        f0 = e
        f1 = st[so]
        f2 = st[so + 1]
    else:
        f0 = e
        f1 = st[so + 4]
        f2 = st[so + 5]
        st[so + 5] = f1
        st[so + 4] = e
    st[so + CH_LAST_FEATURES] = f0
    st[so + CH_LAST_FEATURES + 1] = f1
    st[so + CH_LAST_FEATURES + 2] = f2
    return f0, f1, f2


@njit
def _neural_channel(c, e, ints, p, table, st, sample, dt, scratch):
    """One neural channel: features of the error, processing, network, reverse processing."""
    cb = ints[2 + c]
    width = ints[1]
    f0, f1, f2 = _channel_features(c, e, ints, p, table, st, sample, dt, scratch)
    buf_a = scratch[:width]
    buf_b = scratch[width : 2 * width]
    n_sel = ints[cb + CH_N_SELECTED]
    stages = ints[cb + CH_N_IN_STAGES]
    t_in = ints[cb + CH_IN_STAGES_OFFSET]
    for k in range(n_sel):
        raw = ints[ints[cb + CH_SELECTED_OFFSET] + k]
        x = f0 if raw == 0 else (f1 if raw == 1 else f2)
        for s in range(stages):
            t = t_in + 3 * (s * n_sel + k)
            x = (x - table[t]) * table[t + 1] + table[t + 2]
        buf_a[k] = x
    out = _network(
        ints, ints[cb + CH_LAYERS_OFFSET], table, ints[cb + CH_WEIGHTS_OFFSET], buf_a, buf_b
    )
    y = out[0]
    t_out = ints[cb + CH_OUT_STAGES_OFFSET]
    for s in range(ints[cb + CH_N_OUT_STAGES] - 1, -1, -1):
        t = t_out + 3 * s
        y = (y - table[t + 2]) / table[t + 1] + table[t]
    return y


@njit
def _clip(u, limit):
    """``u`` clipped to ±``limit`` (``limit`` 0: no limit)."""
    return min(max(u, -limit), limit) if limit > 0.0 else u


@njit
def _neural_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    u_h = _neural_channel(0, _wrap(ref[2] - meas[2]), ints, p, table, st, sample, dt, scratch)
    u_s = _neural_channel(1, ref[3] - meas[3], ints, p, table, st, sample, dt, scratch)
    # the mixer of agvtrack.control.base.mix, then the controller's own limit
    paper = ints[0] == 0
    out[0] = _clip(u_h if paper else u_s + u_h, p[0])
    out[1] = _clip(u_s if paper else u_s - u_h, p[0])


@njit
def _reference_feedforward(p, o, ref, out):
    """Kanayama's law with zero gains and no limit measured at the reference itself
    (``_kanayama_step(p[o : o + KANAYAMA_PARAMS], ref, ref, out)``), bit for bit, without its
    trigonometry: the inverse dynamics at the reference velocities and accelerations [V].

    With every gain +0.0 and a finite reference the errors are zeros (``e3 = +0``, so
    ``cos e3 = 1``, ``sin e3 = +0``) and every gain term a signed zero: the law's accelerations
    reduce to ``v̇_r + 0.0`` and ``ω̇_r + 0.0`` exactly (the ``+ 0.0`` makes a ``-0.0`` what the
    law's last sum makes it, ``+0.0``). A non-finite reference field takes the law's own path
    (its zeros are then NaNs). ``tests/sim/test_reference_feedforward.py`` holds the two equal.
    """
    for i in range(7):
        if not math.isfinite(ref[i]):
            _kanayama_step(p[o : o + KANAYAMA_PARAMS], ref, ref, out)
            return
    out[0], out[1] = _torque_voltages(p, o + 5, ref[3], ref[4], ref[5] + 0.0, ref[6] + 0.0)
    _clip_pair(out, p[o + 4])


@njit
def _nn_tracker_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """NNTrackerController.step: feed-forward at the reference velocities + mix(MLP) [V]."""
    limit = p[0]
    # feedforward_voltages: Kanayama's computed torque with zero gains, measured at the
    # reference itself, is the inverse dynamics at the reference velocities and accelerations
    _reference_feedforward(p, 1, ref, out)
    ff_r = out[0]
    ff_l = out[1]
    x, y, th, v, w = meas[0], meas[1], meas[2], meas[3], meas[4]
    xr, yr, tr, vr, wr = ref[0], ref[1], ref[2], ref[3], ref[4]
    # feedback_features: robot-frame errors, scaled
    width = ints[0]
    buf_a = scratch[:width]
    buf_b = scratch[width : 2 * width]
    # robot_frame_errors (along-track, cross-track, heading), then the inputs' scales
    c, s = math.cos(th), math.sin(th)
    buf_a[0] = (c * (xr - x) + s * (yr - y)) / p[21]
    buf_a[1] = (-s * (xr - x) + c * (yr - y)) / p[22]
    e3 = _wrap(tr - th)
    buf_a[2] = math.sin(e3) / p[23]
    buf_a[3] = (1.0 - math.cos(e3)) / p[24]
    buf_a[4] = vr / p[25]
    buf_a[5] = wr / p[26]
    buf_a[6] = (v - vr) / p[27]
    buf_a[7] = (w - wr) / p[28]
    net = _network(ints, ints[1], table, 0, buf_a, buf_b)
    du_s = p[29] * net[0]
    du_d = p[29] * net[1]
    out[0] = _clip(ff_r + (du_s + du_d), limit)
    out[1] = _clip(ff_l + (du_s - du_d), limit)


@njit
def _first_law(ints, p, table, st):
    """The blocks of the law ahead of the teacher in a with-teacher layout (views)."""
    return (
        ints[ONLINE_HEADER : ints[ONLINE_TEACHER_INTS]],
        p[: ints[ONLINE_TEACHER_PARAMS]],
        table[: ints[ONLINE_TEACHER_TABLE]],
        st[: ints[ONLINE_TEACHER_STATE]],
    )


@njit
def _teacher_views(ints, p, st):
    """The teacher's ints, parameters and state in a with-teacher layout (views)."""
    return (
        ints[ints[ONLINE_TEACHER_INTS] :],
        p[ints[ONLINE_TEACHER_PARAMS] :],
        st[ints[ONLINE_TEACHER_STATE] : ints[ONLINE_RECORD_STATE]],
    )


@njit
def _teacher_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """The teacher's two-loop law of a with-teacher layout, its voltages in ``out``."""
    t_ints, t_p, t_st = _teacher_views(ints, p, st)
    t_table = table[ints[ONLINE_TEACHER_TABLE] :]
    _two_loop_step(t_ints, t_p, t_table, t_st, sample, dt, meas, ref, scratch, out)


@njit
def _record_at(ints, sample):
    """Where this sample's record starts in the member's state."""
    return ints[ONLINE_RECORD_STATE] + (sample % ints[ONLINE_PERIOD]) * ONLINE_RECORD


@njit
def _online_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """OnlineNeuralController.step without its updates: the neural law, the teacher, the record."""
    neural, n_p, n_table, n_st = _first_law(ints, p, table, st)
    _neural_step(neural, n_p, n_table, n_st, sample, dt, meas, ref, scratch, out)
    r = _record_at(ints, sample)
    net_r = out[0]
    net_l = out[1]
    for c in range(2):
        so = neural[neural[2 + c] + CH_STATE_OFFSET] + CH_LAST_FEATURES
        for i in range(3):
            st[r + 3 * c + i] = st[so + i]
    if ints[ONLINE_RUN_TEACHER] != 0:
        _teacher_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)
        st[r + 6] = out[0]
        st[r + 7] = out[1]
    st[r + 8] = net_r
    st[r + 9] = net_l
    out[0] = net_r
    out[1] = net_l


@njit
def _teacher_record_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """TeacherRecorder.step: the teacher's law (applied), the features of its loop errors."""
    _teacher_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)
    features, f_p, f_table, f_st = _first_law(ints, p, table, st)
    r = _record_at(ints, sample)
    errors = (_wrap(ref[2] - meas[2]), ref[3] - meas[3])
    for c in range(2):
        f = _channel_features(c, errors[c], features, f_p, f_table, f_st, sample, dt, scratch)
        for i in range(3):
            st[r + 3 * c + i] = f[i]
    st[r + 6] = errors[0]
    st[r + 7] = errors[1]
    st[r + 8] = out[0]
    st[r + 9] = out[1]


@njit
def _teacher_record_applied(ints, p, st, dt, e_r, e_l):
    """TeacherRecorder.applied: the teacher is told of the actuator's saturation."""
    t_ints, t_p, t_st = _teacher_views(ints, p, st)
    _two_loop_applied(t_ints, t_p, t_st, dt, e_r, e_l)


# preview tracker (FAMILY_NN_PREVIEW, PreviewTrackerController): ints: [W, P, preview from the
# table (1) or the arc of the current sample (0), then the offsets in params of the output
# scale, the preview times, the integral gains and the network's weights, the saturation stage
# (PV_STEER_MODE: 1 keeps the steering near the limit, 0 clips each wheel), then from
# PV_LAYERS the number of layers and one triple per layer]; params: voltage limit, a Kanayama
# parameter block with zero gains and no limit (the model's computed torque), the feature
# scales (from PV_SCALES), the output scale [V], the integral bound [V], the steering margin
# [V], the P preview times [s], k_along, k_cross [V/(m s)], the weights; table: per controller
# sample the P points ahead (x, y, v, ω), sample-major (one unused number without a
# reference); state: the two integrals, whether each (along-track, cross-track) holds on the
# next sample, then room for the network's buffers
PV_WIDTH = 0
PV_POINTS = 1
PV_FROM_TABLE = 2
PV_OUTPUT_SCALE = 3
PV_TIMES = 4
PV_GAINS = 5
PV_WEIGHTS = 6
PV_STEER_MODE = 7
PV_LAYERS = 8
PV_SCALES = 1 + KANAYAMA_PARAMS
PV_STATE = 4
#: Saturation stages of the preview tracker (its ``saturation``), as PV_STEER_MODE codes.
PV_SATURATION_CODES = {"clip": 0, "steer": 1}
#: Current-sample inputs of the preview tracker ahead of its P groups of four.
PV_CURRENT = 9


@njit
def _pairwise_net_input(src, weights, w, n_in, n_out, o):
    """``Σ_i src[i] · W[o, i]`` summed in the order of NumPy's pairwise ``sum`` along a
    contiguous row (from 0.0: for fewer than 8 terms one after the other, else eight running
    sums over the multiples of eight, joined as a tree, then the rest one by one)."""
    if n_in < 8:
        total = -0.0
        for i in range(n_in):
            total += src[i] * weights[w + i * n_out + o]
        return 0.0 + total
    r0 = src[0] * weights[w + o]
    r1 = src[1] * weights[w + n_out + o]
    r2 = src[2] * weights[w + 2 * n_out + o]
    r3 = src[3] * weights[w + 3 * n_out + o]
    r4 = src[4] * weights[w + 4 * n_out + o]
    r5 = src[5] * weights[w + 5 * n_out + o]
    r6 = src[6] * weights[w + 6 * n_out + o]
    r7 = src[7] * weights[w + 7 * n_out + o]
    blocks = n_in - n_in % 8
    for i in range(8, blocks, 8):
        r0 += src[i] * weights[w + i * n_out + o]
        r1 += src[i + 1] * weights[w + (i + 1) * n_out + o]
        r2 += src[i + 2] * weights[w + (i + 2) * n_out + o]
        r3 += src[i + 3] * weights[w + (i + 3) * n_out + o]
        r4 += src[i + 4] * weights[w + (i + 4) * n_out + o]
        r5 += src[i + 5] * weights[w + (i + 5) * n_out + o]
        r6 += src[i + 6] * weights[w + (i + 6) * n_out + o]
        r7 += src[i + 7] * weights[w + (i + 7) * n_out + o]
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(blocks, n_in):
        total += src[i] * weights[w + i * n_out + o]
    return 0.0 + total


@njit
def _pairwise_network(ints, layers, weights, w_off, buf_a, buf_b):
    """:func:`_network` with each net input summed as :func:`network_feedback
    <agvtrack.control.nn_tracker.network_feedback>` sums it (NumPy's pairwise order)."""
    src = buf_a
    dst = buf_b
    off = w_off
    for layer in range(ints[layers]):
        q = layers + 1 + 3 * layer
        n_out = ints[q]
        n_in = ints[q + 1]
        code = ints[q + 2]
        for o in range(n_out):
            acc = _pairwise_net_input(src, weights, off + n_out, n_in, n_out, o)
            dst[o] = _transfer(code, acc + weights[off + o])
        off += n_out * (n_in + 1)
        src, dst = dst, src
    return src


@njit
def _integral_term(st, i, error, gain, bound, dt, moving):
    """One integrator of PreviewTrackerController._integral_terms: advanced unless its channel
    holds (the last sample limited it), held where its term passes ±bound [V]; returns the
    clipped term [V]."""
    if moving:
        st[i] = st[i] + dt * error
    term = gain * st[i]
    if abs(term) > bound:
        sign = 1.0 if term > 0.0 else -1.0
        st[i] = (sign * bound) / (gain if gain != 0.0 else 1.0)
    return min(max(term, -bound), bound)


@njit
def _nn_preview_limit(st, out, limit, near_limit):
    """PreviewTrackerController.limit_voltages for one member, in place: ``out`` within ±limit
    [V] and ``st[2], st[3]`` whether the along- and cross-track integrators hold next sample.

    A member near the limit whose demand exceeds it keeps ``u_d = clip((E_R − E_L)/2, ±V)``
    and gets ``u_s = clip((E_R + E_L)/2, ±(V − |u_d|))``; any other is clipped per wheel."""
    e_r = out[0]
    e_l = out[1]
    if near_limit and (abs(e_r) > limit or abs(e_l) > limit):
        common = 0.5 * (e_r + e_l)
        differential = 0.5 * (e_r - e_l)
        kept = min(max(differential, -limit), limit)
        room = limit - abs(kept)
        steered = min(max(common, -room), room)
        st[2] = 1.0 if abs(common) >= room else 0.0
        st[3] = 1.0 if abs(differential) >= limit else 0.0
        out[0] = steered + kept
        out[1] = steered - kept
    else:
        at_limit = 1.0 if abs(e_r) >= limit or abs(e_l) >= limit else 0.0
        st[2] = at_limit
        st[3] = at_limit
        _clip_pair(out, limit)


@njit
def _nn_preview_step(ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """PreviewTrackerController.step for one member: feed-forward + mix(d·N_s + I_s, N_d + I_d)
    on the features of the virtual forward robot and the reference ahead, conditional
    integration per channel, the ±I_max bound, the controller's own saturation stage (the
    steering kept near the limit, or each wheel clipped)."""
    limit = p[0]
    _kanayama_step(p[1 : 1 + KANAYAMA_PARAMS], ref, ref, out)
    ff_r = out[0]
    ff_l = out[1]
    x, y, th, v, w = meas[0], meas[1], meas[2], meas[3], meas[4]
    xr, yr, tr, vr, wr = ref[0], ref[1], ref[2], ref[3], ref[4]
    width = ints[PV_WIDTH]
    n_points = ints[PV_POINTS]
    buf_a = scratch[:width]
    buf_b = scratch[width : 2 * width]
    sc = PV_SCALES
    # preview_features: the virtual robot facing the direction of travel d
    d = -1.0 if vr < 0.0 else 1.0
    e1, e2, e3 = _frame_errors(xr, yr, tr, x, y, th)
    buf_a[0] = (d * e1) / p[sc]
    buf_a[1] = (d * e2) / p[sc + 1]
    buf_a[2] = math.sin(e3) / p[sc + 2]
    buf_a[3] = (1.0 - math.cos(e3)) / p[sc + 3]
    buf_a[4] = d / p[sc + 4]
    buf_a[5] = (d * vr) / p[sc + 5]
    buf_a[6] = wr / p[sc + 6]
    buf_a[7] = (d * (v - vr)) / p[sc + 7]
    buf_a[8] = (w - wr) / p[sc + 8]
    cd = d * math.cos(th)
    sd = d * math.sin(th)
    times = ints[PV_TIMES]
    for k in range(n_points):
        if ints[PV_FROM_TABLE] != 0:
            row = 4 * (sample * n_points + k)
            px, py, pv, pw = table[row], table[row + 1], table[row + 2], table[row + 3]
        else:
            px, py = _arc_point(xr, yr, tr, vr, wr, p[times + k])
            pv = vr
            pw = wr
        dx = px - x
        dy = py - y
        f = PV_CURRENT + 4 * k
        buf_a[f] = (cd * dx + sd * dy) / p[sc + f]
        buf_a[f + 1] = (-sd * dx + cd * dy) / p[sc + f + 1]
        buf_a[f + 2] = (d * pv) / p[sc + f + 2]
        buf_a[f + 3] = pw / p[sc + f + 3]
    # _integral_terms on the unscaled errors d·e1, d·e2, recovered as the NumPy law does
    bound = p[ints[PV_OUTPUT_SCALE] + 1]
    gains = ints[PV_GAINS]
    i_s = _integral_term(st, 0, buf_a[0] * p[sc], p[gains], bound, dt, st[2] == 0.0)
    i_d = _integral_term(st, 1, buf_a[1] * p[sc + 1], p[gains + 1], bound, dt, st[3] == 0.0)
    net = _pairwise_network(ints, PV_LAYERS, p, ints[PV_WEIGHTS], buf_a, buf_b)
    scale = p[ints[PV_OUTPUT_SCALE]]
    c_s = (scale * net[0] + i_s) * d
    c_d = scale * net[1] + i_d
    out[0] = ff_r + (c_s + c_d)
    out[1] = ff_l + (c_s - c_d)
    if limit > 0.0:
        # near_limit: the feed-forward leaves less than the steering margin below the limit
        margin = p[ints[PV_OUTPUT_SCALE] + 2]
        near_limit = ints[PV_STEER_MODE] != 0 and limit - max(abs(ff_r), abs(ff_l)) < margin
        _nn_preview_limit(st, out, limit, near_limit)
    else:
        # only the actuator's notification (_nn_preview_applied) holds them
        st[2] = 0.0
        st[3] = 0.0


@njit
def _nn_preview_applied(st):
    """PreviewTrackerController.applied: the actuator clipped this sample's output, so both
    integrators hold on the next one."""
    st[2] = 1.0
    st[3] = 1.0


# ------------------------------------------------------------------------------- families
# Each family's law is selected at compile time by a literal integer code (numba.literally):
# the member loop is compiled once per family, with that family's law only. Every law is seen
# through two signatures: ``step(ints, p, table, st, sample, dt, meas, ref, scratch, out)``
# writes the member's voltages [V] to ``out``; ``applied(ints, p, st, dt, e_r, e_l)`` tells it
# the voltages the actuator applied when they were clipped.
_LAW_TWO_LOOP = 1
_LAW_KANAYAMA = 2
_LAW_LQR = 3
_LAW_PURE_PURSUIT = 4
_LAW_NEURAL = 5
_LAW_NN_TRACKER = 6
_LAW_ONLINE_NEURAL = 7
_LAW_TEACHER_RECORD = 8
_LAW_NN_PREVIEW = 9
# the voltage replay is no controller: a code apart from the controllers' sequence
_LAW_REPLAY = 100


@njit
def _replay_step(table, sample, out):
    """VoltageReplay.step for one member: the voltages recorded for ``sample`` (table: E_R, E_L
    of every sample in turn) [V]."""
    out[0] = table[2 * sample]
    out[1] = table[2 * sample + 1]


def _law_step(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """The per-sample law of ``family`` (compiled through the overload below)."""
    raise NotImplementedError  # only called from compiled code


def _law_applied(family, ints, p, st, dt, e_r, e_l):
    """The saturation notification of ``family`` (compiled through the overload below)."""
    raise NotImplementedError  # only called from compiled code


@overload(_law_step)
def _law_step_of(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    if not isinstance(family, types.IntegerLiteral):
        return None
    code = family.literal_value
    if code == _LAW_TWO_LOOP:

        def two_loop(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _two_loop_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return two_loop
    if code == _LAW_KANAYAMA:

        def kanayama(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _kanayama_step(p, meas, ref, out)

        return kanayama
    if code == _LAW_LQR:

        def lqr(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _lqr_step(ints, p, table, meas, ref, out)

        return lqr
    if code == _LAW_PURE_PURSUIT:

        def pure_pursuit(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _pure_pursuit_step(ints, p, table, st, sample, meas, ref, scratch, out)

        return pure_pursuit
    if code == _LAW_NEURAL:

        def neural(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _neural_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return neural
    if code == _LAW_NN_TRACKER:

        def nn_tracker(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _nn_tracker_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return nn_tracker
    if code == _LAW_ONLINE_NEURAL:

        def online_neural(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _online_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return online_neural
    if code == _LAW_TEACHER_RECORD:

        def teacher_record(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _teacher_record_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return teacher_record
    if code == _LAW_NN_PREVIEW:

        def nn_preview(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _nn_preview_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return nn_preview
    if code == _LAW_REPLAY:

        def replay(family, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _replay_step(table, sample, out)

        return replay
    return None


@overload(_law_applied)
def _law_applied_of(family, ints, p, st, dt, e_r, e_l):
    # the neural, online and tracker laws' state does not react to clipped voltages, on the
    # NumPy path either (the online law's teacher sees its own limit, inside its step, as
    # TwoLoopController.step does); the teacher recording tells its teacher, as the Recorder
    # wrapper does
    if not isinstance(family, types.IntegerLiteral):
        return None
    code = family.literal_value
    if code == _LAW_TWO_LOOP:

        def two_loop(family, ints, p, st, dt, e_r, e_l):
            _two_loop_applied(ints, p, st, dt, e_r, e_l)

        return two_loop
    if code == _LAW_PURE_PURSUIT:

        def pure_pursuit(family, ints, p, st, dt, e_r, e_l):
            _pure_pursuit_applied(st, e_r, e_l)

        return pure_pursuit
    if code == _LAW_TEACHER_RECORD:

        def teacher_record(family, ints, p, st, dt, e_r, e_l):
            _teacher_record_applied(ints, p, st, dt, e_r, e_l)

        return teacher_record
    if code == _LAW_NN_PREVIEW:

        def nn_preview(family, ints, p, st, dt, e_r, e_l):
            _nn_preview_applied(st)

        return nn_preview

    def unaffected(family, ints, p, st, dt, e_r, e_l):
        pass

    return unaffected


# One cached closed loop per family and way of running (members in parallel over numba's
# threads, or one after the other on this thread, which starts no threading layer): plain
# module-level functions whose arguments are arrays and numbers only, so that numba's on-disk
# cache keys each by its own name, this file's stamp and its signature. Every function they
# reach is in this file, so an edit anywhere in it invalidates them all. Arguments: see
# closed_loop.
@njit(cache=True, parallel=True)
def two_loop_parallel(controller, span, settings, inputs, carry, outputs):
    for j in prange(carry[0].shape[0]):
        _run_member(_LAW_TWO_LOOP, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def two_loop_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_TWO_LOOP, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True, parallel=True)
def kanayama_parallel(controller, span, settings, inputs, carry, outputs):
    for j in prange(carry[0].shape[0]):
        _run_member(_LAW_KANAYAMA, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def kanayama_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_KANAYAMA, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True, parallel=True)
def lqr_parallel(controller, span, settings, inputs, carry, outputs):
    for j in prange(carry[0].shape[0]):
        _run_member(_LAW_LQR, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def lqr_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_LQR, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True, parallel=True)
def pure_pursuit_parallel(controller, span, settings, inputs, carry, outputs):
    for j in prange(carry[0].shape[0]):
        _run_member(_LAW_PURE_PURSUIT, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def pure_pursuit_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_PURE_PURSUIT, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True, parallel=True)
def neural_parallel(controller, span, settings, inputs, carry, outputs):
    for j in prange(carry[0].shape[0]):
        _run_member(_LAW_NEURAL, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def neural_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_NEURAL, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True, parallel=True)
def nn_tracker_parallel(controller, span, settings, inputs, carry, outputs):
    for j in prange(carry[0].shape[0]):
        _run_member(_LAW_NN_TRACKER, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def nn_tracker_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_NN_TRACKER, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True, parallel=True)
def nn_preview_parallel(controller, span, settings, inputs, carry, outputs):
    for j in prange(carry[0].shape[0]):
        _run_member(_LAW_NN_PREVIEW, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def nn_preview_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_NN_PREVIEW, j, controller, span, settings, inputs, carry, outputs)


# The online law and the teacher recording run in segments, always on this thread.
@njit(cache=True)
def online_neural_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_ONLINE_NEURAL, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def teacher_record_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_TEACHER_RECORD, j, controller, span, settings, inputs, carry, outputs)


# The replay of recorded voltages (the benchmark's plant-only reference for the compute time).
@njit(cache=True, parallel=True)
def replay_parallel(controller, span, settings, inputs, carry, outputs):
    for j in prange(carry[0].shape[0]):
        _run_member(_LAW_REPLAY, j, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def replay_serial(controller, span, settings, inputs, carry, outputs):
    for j in range(carry[0].shape[0]):
        _run_member(_LAW_REPLAY, j, controller, span, settings, inputs, carry, outputs)


#: Each family's closed loops: ``(members in parallel, members in series)``; a family that only
#: runs in segments (a learning or recording controller) has no parallel loop.
LOOPS = {
    FAMILY_TWO_LOOP: (two_loop_parallel, two_loop_serial),
    FAMILY_KANAYAMA: (kanayama_parallel, kanayama_serial),
    FAMILY_LQR: (lqr_parallel, lqr_serial),
    FAMILY_PURE_PURSUIT: (pure_pursuit_parallel, pure_pursuit_serial),
    FAMILY_NEURAL: (neural_parallel, neural_serial),
    FAMILY_NN_TRACKER: (nn_tracker_parallel, nn_tracker_serial),
    FAMILY_ONLINE_NEURAL: (None, online_neural_serial),
    FAMILY_TEACHER_RECORD: (None, teacher_record_serial),
    FAMILY_NN_PREVIEW: (nn_preview_parallel, nn_preview_serial),
    FAMILY_REPLAY: (replay_parallel, replay_serial),
}


def closed_loop(family, serial, controller, span, settings, inputs, carry, outputs):
    """Advance every member from step ``k0`` to ``k1`` (exclusive); see kernels.py for layouts.

    Parameters (tuples, so that the loop's functions share one short argument list)
    ----------
    family : str
        The controller family (a key of :data:`LOOPS`).
    serial : bool
        Run the members one after the other on this thread (no threading layer started).
    controller : tuple
        ``(ints, params, table, state)`` of a :class:`agvtrack.sim.kernels.KernelSpec`
        (``state`` is advanced in place).
    span : tuple of int
        ``(k0, k1, hold)``: first and end step, plant steps per controller sample.
    settings : tuple
        ``(dt [s], sample_time [s], voltage_limit [V] (0: none), state_bound, load_mode, flag)``;
        ``load_mode`` 0 none, 1 constant, 2 per step; with ``flag=False`` a member stops at its
        first divergence (the caller raises).
    inputs : tuple
        ``(plant, ref, noise_std, noise, loads)``: plant constants (1 or B, 17), reference table
        (1 or B, T, 7), noise standard deviations (n,), noise of shape (samples in the chunk,
        1 or B, n) (empty: no noise), loads (steps in the chunk or 1, 1 or B, 2).
    carry : tuple
        ``(state, held, diverged, div_step, frozen)``, updated in place: plant state (B, n), held
        voltages (B, 2), divergence flags, the step index ``k + 1`` of each member's first
        divergence (-1: none), frozen states (B, n).
    outputs : tuple
        ``(states, voltages, currents)`` of shapes (B, T + 1, n), (B, T + 1, 2), (B, T + 1, 2),
        written for steps k0 to k1 - 1.
    """
    parallel, in_series = LOOPS[family]
    loop = in_series if serial or parallel is None else parallel
    loop(controller, span, settings, inputs, carry, outputs)


# --------------------------------------------------------------- one controller sample at a time
# The plant over one controller sample for callers that step the loop themselves (the
# Gymnasium environments, agvtrack.sim.plant): the same RK4 (_rk4 on _derivative) as the
# closed loops above, without the law, members one after the other on the calling thread (no
# threading layer, so a process forked afterwards can still run compiled code).
@njit
def _hold_sample(s, e_r, e_l, pc, dt, steps, state_bound, work):
    """``steps`` RK4 steps of ``dt`` of one member's state ``s`` (in place), voltages held, no
    load. A step whose result leaves ``±state_bound`` (or is not finite) is not taken: the
    member stays at its last good state and the function returns True (else False)."""
    n = s.shape[0]
    new, k1v, k2v, k3v, k4v, tmp = work[0], work[1], work[2], work[3], work[4], work[5]
    for _ in range(steps):
        _rk4(s, e_r, e_l, 0.0, 0.0, False, pc, dt, k1v, k2v, k3v, k4v, tmp, new)
        for i in range(n):
            if not abs(new[i]) <= state_bound:
                return True
        for i in range(n):
            s[i] = new[i]
    return False


@njit(cache=True)
def plant_sample(plant, state, voltages, voltage_limit, active, dt, steps, state_bound, diverged):
    """Advance the active members of a batch over one controller sample (agvtrack.sim.plant).

    Parameters
    ----------
    plant : ndarray, shape (1 or B, 17)
        The plant's constants, one row shared by every member or one per member
        (:func:`agvtrack.sim.plant.plant_rows`).
    state : ndarray, shape (B, n)
        Plant states ``[x, y, θ, v, ω(, i_R, i_L)]``, C-contiguous float64, advanced in place.
    voltages : ndarray, shape (B, 2)
        ``[E_R, E_L]`` [V] held over the sample, C-contiguous float64; overwritten with the
        voltages applied: clipped to ``±voltage_limit`` (when it is > 0), zero for a member that
        had diverged.
    voltage_limit : float
        Actuator limit [V]; 0 for none.
    active : ndarray of bool, shape (B,)
        Members to advance; the others (state and voltages) are left as they are.
    dt : float
        RK4 step [s].
    steps : int
        RK4 steps per controller sample (>= 1).
    state_bound : float
        A step whose result has a component beyond ``±state_bound`` or non-finite is not taken:
        the member stays at its last good state, its ``diverged`` flag is set, and it is not
        advanced again while the flag is set.
    diverged : ndarray of bool, shape (B,)
        Divergence flags, updated in place.

    Notes
    -----
    Nothing is validated (it is the hot path of a loop): shapes, dtypes and contiguity are the
    caller's to get right, once, at its boundary. Members run one after the other on the calling
    thread (no threading layer is started).
    """
    n = state.shape[1]
    work = np.empty((6, n))
    for j in range(state.shape[0]):
        if not active[j]:
            continue
        if diverged[j]:
            voltages[j, 0] = 0.0
            voltages[j, 1] = 0.0
            continue
        e_r = voltages[j, 0]
        e_l = voltages[j, 1]
        if voltage_limit > 0.0:
            e_r = min(max(e_r, -voltage_limit), voltage_limit)
            e_l = min(max(e_l, -voltage_limit), voltage_limit)
            voltages[j, 0] = e_r
            voltages[j, 1] = e_l
        pc = plant[_row(j, plant.shape[0])]
        diverged[j] = _hold_sample(state[j], e_r, e_l, pc, dt, steps, state_bound, work)


@njit(cache=True)
def tracking_outputs(
    tables, sample, state, voltages, noise_std, noise, weights, measured, obs, rows, outcome
):
    """The tracking environment's observation and reward of every member (agvtrack.env.core).

    tables (1 or B, K + 1, 8): the reference at the controller samples (columns t, x, y, θ, v, ω,
    v̇, ω̇); sample (B,): each member's sample index; state (B, n) true state; voltages (B, 2)
    applied [V]; noise_std (n,) and noise (B, n) standard normal draws (noise of shape (0, n):
    none); weights (5,): along-track, cross-track, heading, speed, effort. Written: measured
    (B, n) = state + noise_std * noise, obs (B, 8) [e1, e2, sin e3, cos e3, v_d, ω_d, v, ω] of the
    measured state, rows (B, 8) the reference rows, outcome (B, 2): the reward (of the true
    state) and the distance from the reference point [m]. The arithmetic is that of
    agvtrack.env.core's observation, tracking_reward and position_error, operation for operation.
    """
    n = state.shape[1]
    has_noise = noise.shape[0] > 0
    w_a, w_c, w_h, w_v, w_u = weights[0], weights[1], weights[2], weights[3], weights[4]
    for j in range(state.shape[0]):
        table = tables[_row(j, tables.shape[0])]
        k = sample[j]
        for c in range(8):
            rows[j, c] = table[k, c]
        xr, yr, tr = table[k, 1], table[k, 2], table[k, 3]
        x, y, th = state[j, 0], state[j, 1], state[j, 2]
        # the errors of the true state (the reward's), then of the measured one (the
        # observation's: the same numbers without noise)
        e1, e2, e3 = _frame_errors(xr, yr, tr, x, y, th)
        speed = table[k, 4] - state[j, 3]
        effort = voltages[j, 0] * voltages[j, 0] + voltages[j, 1] * voltages[j, 1]
        cost = w_a * e1 * e1 + w_c * e2 * e2 + w_h * e3 * e3 + w_v * speed * speed + w_u * effort
        outcome[j, 0] = -cost
        outcome[j, 1] = math.hypot(xr - x, yr - y)
        if has_noise:
            for i in range(n):
                measured[j, i] = state[j, i] + noise_std[i] * noise[j, i]
            e1, e2, e3 = _frame_errors(xr, yr, tr, measured[j, 0], measured[j, 1], measured[j, 2])
        else:
            for i in range(n):
                measured[j, i] = state[j, i]
        obs[j, 0] = e1
        obs[j, 1] = e2
        obs[j, 2] = math.sin(e3)
        obs[j, 3] = math.cos(e3)
        obs[j, 4] = table[k, 4]
        obs[j, 5] = table[k, 5]
        obs[j, 6] = measured[j, 3]
        obs[j, 7] = measured[j, 4]


@njit(cache=True)
def tracking_sample(
    plant,
    state,
    voltages,
    voltage_limit,
    active,
    dt,
    steps,
    state_bound,
    diverged,
    sample,
    tables,
    noise_std,
    noise,
    weights,
    measured,
    obs,
    rows,
    outcome,
):
    """One sample of the tracking environment in one call: plant_sample for the active
    members (their sample index advanced by one), then tracking_outputs for every member."""
    plant_sample(plant, state, voltages, voltage_limit, active, dt, steps, state_bound, diverged)
    for j in range(state.shape[0]):
        if active[j]:
            sample[j] += 1
    tracking_outputs(
        tables, sample, state, voltages, noise_std, noise, weights, measured, obs, rows, outcome
    )
