"""The compiled closed loop (numba): plant, controller laws and bookkeeping, one member at a time.

Everything here is plain scalar arithmetic in the equation form of the NumPy path it mirrors
(:mod:`agvtrack.vehicle`, :mod:`agvtrack.control.pid`, :mod:`agvtrack.control.fopid`,
:mod:`agvtrack.control.kanayama`, :mod:`agvtrack.control.lqr`,
:mod:`agvtrack.control.pure_pursuit`, the loop of :func:`agvtrack.sim.simulate`). The layouts of
the packed arrays are written by :mod:`agvtrack.sim.kernels`; importing this module compiles
nothing (numba compiles on the first call and caches the machine code on disk).

Controller families (``kind``) select the law in :func:`_controller_step` at compile time,
through the dtype of a zero-length tag array (:func:`family_tag`): the closed loop is compiled
once per family actually used, so a first PID run does not pay for compiling the Kanayama or
neural laws. A new controller adds its step function, a tag dtype and one branch in the
overloads, and a packer in :mod:`agvtrack.sim.kernels`.

Only the plant's derivative is IR-inlined (numba's ``inline="always"``, into :func:`_rk4`: a
small function called four times a step). Inlining the laws into the loop made the first compile
50-110 s, against 6-10 s as separate calls (docs/benchmarks.md); the batch throughput they cost
as calls was mostly reference counting, which the helpers do without (``_NO_REFCOUNT``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

KIND_TWO_LOOP = 1
KIND_KANAYAMA = 2
KIND_LQR = 3
KIND_PURE_PURSUIT = 4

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
# per-channel parameter block: kp, ki, kd, tau, lo, hi, tracking time
CH_PARAMS = 7
# per-channel state block: integral, derivative, prev derivative input, first, last unsat,
# last output, last di
CH_STATE = 7

# The per-step helpers allocate nothing, so they are compiled without numba's reference counting
# (``_nrt=False``): with it, every array argument of a call that LLVM does not inline costs an
# atomic increment and decrement of the array's reference count, and under perf those two
# instructions (NRT_incref/NRT_decref) took about a third of a batch run's time
# (docs/benchmarks.md). Without it the arguments are plain borrowed pointers, as they are anyway.
_NO_REFCOUNT_OPTIONS = {"_nrt": False}
_NO_REFCOUNT = {"cache": True, **_NO_REFCOUNT_OPTIONS}


@njit(**_NO_REFCOUNT)
def _row(j: int, rows: int) -> int:
    """Row of member ``j`` in a table with one shared row or one row per member."""
    if rows > 1:
        return j
    return j - j  # zero of j's type (a prange index may be unsigned; 0 would unify to float)


@njit(**_NO_REFCOUNT)
def _wrap(d: float) -> float:
    return math.atan2(math.sin(d), math.cos(d))


@njit(inline="always", **_NO_REFCOUNT)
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


@njit(**_NO_REFCOUNT)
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
@njit(**_NO_REFCOUNT)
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


@njit(**_NO_REFCOUNT)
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


@njit(**_NO_REFCOUNT)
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


@njit(**_NO_REFCOUNT)
def _two_loop_applied(ints, p, st, dt, e_r, e_l):
    if ints[0] == 0:
        a_h = e_r
        a_s = e_l
    else:
        a_h = 0.5 * (e_r - e_l)
        a_s = 0.5 * (e_r + e_l)
    _pid_feedback(a_h, dt, p, 1, st, 0, ints[1])
    _pid_feedback(a_s, dt, p, 1 + CH_PARAMS, st, CH_STATE, ints[2])


@njit(**_NO_REFCOUNT)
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


@njit(**_NO_REFCOUNT)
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


@njit(**_NO_REFCOUNT)
def _frame_errors(xr, yr, tr, x, y, th):
    """agvtrack.metrics.robot_frame_errors for one member: along, cross [m], heading [rad]."""
    dx, dy = xr - x, yr - y
    c, s = math.cos(th), math.sin(th)
    return c * dx + s * dy, -s * dx + c * dy, _wrap(tr - th)


@njit(**_NO_REFCOUNT)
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


@njit(**_NO_REFCOUNT)
def _clip_pair(out, limit):
    """Clip both voltages to ±limit [V] in place (no limit if limit <= 0)."""
    if limit > 0.0:
        out[0] = min(max(out[0], -limit), limit)
        out[1] = min(max(out[1], -limit), limit)


@njit(**_NO_REFCOUNT)
def _kanayama_step(p, meas, ref, out):
    """Kanayama's kinematic law + computed torque; p: kx, ky, kθ, k4, limit, model block."""
    kx, ky, kth, k4 = p[0], p[1], p[2], p[3]
    v, w = meas[3], meas[4]
    vr, wr, dvr, dwr = ref[3], ref[4], ref[5], ref[6]
    e1, e2, e3 = _frame_errors(ref[0], ref[1], ref[2], meas[0], meas[1], meas[2])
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


@njit(**_NO_REFCOUNT)
def _lqr_step(ints, p, table, meas, ref, out):
    """LQRController.step for one member (5 error states).

    ints: grid points in v_r and ω_r; p: limit, model block, then v_r's first and last grid
    value and step, the same for ω_r; table: the gain table (n_v, n_ω, 2, 5), C order.
    """
    n_w = ints[1]
    vr, wr = ref[3], ref[4]
    e1, e2, e3 = _frame_errors(ref[0], ref[1], ref[2], meas[0], meas[1], meas[2])
    ff_r, ff_l = _torque_voltages(p, 1, vr, wr, ref[5], ref[6])
    g = 1 + MODEL_BLOCK
    fv = (min(max(vr, p[g]), p[g + 1]) - p[g]) / p[g + 2]
    fw = (min(max(wr, p[g + 3]), p[g + 4]) - p[g + 3]) / p[g + 5]
    iv = min(int(fv), ints[0] - 2)
    iw = min(int(fw), n_w - 2)
    tv = fv - iv
    tw = fw - iw
    c00 = (1 - tv) * (1 - tw)
    c10 = tv * (1 - tw)
    c01 = (1 - tv) * tw
    c11 = tv * tw
    o00 = (iv * n_w + iw) * 10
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


@njit(**_NO_REFCOUNT)
def _sinc(u):
    """numpy.sinc(u / π) as NumPy evaluates it (sin(π x)/(π x), x = 0 taken as 1e-20)."""
    x = u / math.pi
    if x == 0.0:
        x = 1.0e-20
    y = math.pi * x
    return math.sin(y) / y


@njit(**_NO_REFCOUNT)
def _arc_point(x, y, th, v, w, tau):
    """control.pure_pursuit.arc_window at one time offset ``tau`` [s]: (x, y) [m]."""
    u = w * tau
    half = 0.5 * u
    sinc = _sinc(u)
    cosc = half * _sinc(half) ** 2
    dist = v * tau
    c, s = math.cos(th), math.sin(th)
    return x + dist * (c * sinc - s * cosc), y + dist * (s * sinc + c * cosc)


@njit(**_NO_REFCOUNT)
def _lookahead_point(path, n, x, y, big_l):
    """control.pure_pursuit.lookahead_point on ``path`` (rows: x, y, distance to (x, y))."""
    nearest = 0
    for j in range(n):
        path[2, j] = math.hypot(path[0, j] - x, path[1, j] - y)
        if path[2, j] < path[2, nearest]:
            nearest = j
    for j in range(nearest + 1, n):
        if path[2, j] >= big_l and path[2, j - 1] < big_l:
            # segment p_{j-1} + s (p_j − p_{j-1}) meets the circle |p − P0| = L at the larger root
            ax = path[0, j] - path[0, j - 1]
            ay = path[1, j] - path[1, j - 1]
            bx, by = path[0, j - 1] - x, path[1, j - 1] - y
            aa = ax * ax + ay * ay
            ab = ax * bx + ay * by
            bb_l = bx * bx + by * by - big_l**2
            s = (-ab + math.sqrt(max(ab * ab - aa * bb_l, 0.0))) / (aa if aa > 0 else 1.0)
            s = min(max(s, 0.0), 1.0)
            return path[0, j - 1] + s * ax, path[1, j - 1] + s * ay
    # no crossing: arc length L beyond the nearest vertex (or the window's end)
    arc = 0.0
    for j in range(1, n):
        arc += math.hypot(path[0, j] - path[0, j - 1], path[1, j] - path[1, j - 1])
        if j > nearest and arc - path[3, nearest] >= big_l:
            return path[0, j], path[1, j]
        path[3, j] = arc
    return path[0, n - 1], path[1, n - 1]


@njit(**_NO_REFCOUNT)
def _pure_pursuit_step(ints, p, table, st, meas, ref, scratch, out):
    """PurePursuitController.step for one member, the path extrapolated as an arc.

    ints: window points N; p: L, k_along, k_p, k_i, k_ω, limit, sample time, model block;
    table: the window's time offsets (N,); st: integral, last increment, unclipped command (2);
    scratch: room for a (4, N) path table.
    """
    n = ints[0]
    x, y, th, v, w = meas[0], meas[1], meas[2], meas[3], meas[4]
    vr, wr = ref[3], ref[4]
    path = scratch[: 4 * n].reshape((4, n))
    path[3, 0] = 0.0
    for j in range(n):
        path[0, j], path[1, j] = _arc_point(ref[0], ref[1], ref[2], vr, wr, table[j])
    e1, _, _ = _frame_errors(ref[0], ref[1], ref[2], x, y, th)
    tx, ty = _lookahead_point(path, n, x, y, p[0])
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


@njit(**_NO_REFCOUNT)
def _pure_pursuit_applied(st, e_r, e_l):
    """PurePursuitController.applied: undo the last integrator step where it pushed a clipped
    voltage further into the limit."""
    high = e_r < st[2] or e_l < st[3]
    low = e_r > st[2] or e_l > st[3]
    if (high and st[1] > 0) or (low and st[1] < 0):
        st[0] = st[0] - st[1]
        st[1] = 0.0


# ------------------------------------------------------------------------------- dispatch
# numba specializes on argument types, not values: the family is selected by the dtype of a
# zero-length ``tag`` array, so a call compiles only the law of the controller in use (one
# compiled closed loop per family, cached on disk), not every law the package has.
_FAMILY_DTYPES = {
    KIND_TWO_LOOP: np.int8,
    KIND_KANAYAMA: np.int16,
    KIND_LQR: np.int32,
    KIND_PURE_PURSUIT: np.int64,
}


def family_tag(kind: int) -> np.ndarray:
    """The zero-length array that selects controller family ``kind`` at compile time."""
    return np.zeros(0, dtype=_FAMILY_DTYPES[kind])


def _controller_step(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """The law of the family ``tag`` selects (compiled through the overload below)."""
    raise NotImplementedError  # only called from compiled code


def _controller_applied(tag, ints, p, st, dt, e_r, e_l):
    """The saturation notification of the family ``tag`` selects."""
    raise NotImplementedError


@overload(_controller_step, jit_options=_NO_REFCOUNT_OPTIONS)
def _controller_step_law(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    if tag.dtype == types.int8:

        def two_loop(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _two_loop_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return two_loop
    if tag.dtype == types.int16:

        def kanayama(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _kanayama_step(p, meas, ref, out)

        return kanayama
    if tag.dtype == types.int32:

        def lqr(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _lqr_step(ints, p, table, meas, ref, out)

        return lqr
    if tag.dtype == types.int64:

        def pure_pursuit(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _pure_pursuit_step(ints, p, table, st, meas, ref, scratch, out)

        return pure_pursuit
    return None


def _family_step(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """:func:`_controller_step`, called from the loop (compiled through the overload below)."""
    raise NotImplementedError


@njit(cache=True, _nrt=True)
def _registered_step(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """The law of a family registered from another module (``_FAMILY_DTYPES`` and an overload
    of :func:`_controller_step`), with reference counting: such a law may allocate or return
    views, which compiled without it numba refuses."""
    _controller_step(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out)


@overload(_family_step, jit_options=_NO_REFCOUNT_OPTIONS)
def _family_step_law(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    # the loop runs without reference counting, and a callee inherits that unless it says
    # otherwise: this module's laws run so, the others through _registered_step
    if tag.dtype in (types.int8, types.int16, types.int32, types.int64):

        def own(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _controller_step(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return own

    def registered(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
        _registered_step(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out)

    return registered


@overload(_controller_applied, jit_options=_NO_REFCOUNT_OPTIONS)
def _controller_applied_law(tag, ints, p, st, dt, e_r, e_l):
    if tag.dtype == types.int8:

        def two_loop(tag, ints, p, st, dt, e_r, e_l):
            _two_loop_applied(ints, p, st, dt, e_r, e_l)

        return two_loop
    if tag.dtype == types.int64:

        def pure_pursuit(tag, ints, p, st, dt, e_r, e_l):
            _pure_pursuit_applied(st, e_r, e_l)

        return pure_pursuit
    if isinstance(tag.dtype, types.Record) and tuple(tag.dtype.fields) in _REACTING_FAMILIES:

        def registered(tag, ints, p, st, dt, e_r, e_l):
            _registered_applied(tag, ints, p, st, dt, e_r, e_l)

        return registered

    def unaffected(tag, ints, p, st, dt, e_r, e_l):
        pass

    return unaffected


#: Field names of the tags of families registered from other modules whose state reacts to the
#: actuator's saturation: their notification is an overload of :func:`_family_applied`.
_REACTING_FAMILIES: set[tuple[str, ...]] = set()


def _family_applied(tag, ints, p, st, dt, e_r, e_l):
    """The saturation notification of a registered family (compiled through its overload)."""
    raise NotImplementedError


@njit(cache=True, _nrt=True)
def _registered_applied(tag, ints, p, st, dt, e_r, e_l):
    """A registered family's saturation notification, with reference counting (as
    :func:`_registered_step`)."""
    _family_applied(tag, ints, p, st, dt, e_r, e_l)


@njit(**_NO_REFCOUNT)
def _member_steps(j, tag, controller, span, settings, inputs, carry, outputs, work, out, scratch):
    """Member ``j`` from step k0 to k1 (see :func:`closed_loop`), in the buffers of
    :func:`_run_member`: ``work`` rows are the state, the next state, the measurement, the four
    RK4 slopes and the stage state."""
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
            _family_step(tag, ints, cp, ct, cs, sample, sample_time, meas, rj[k], scratch, out)
            e_r = out[0]
            e_l = out[1]
            if voltage_limit > 0.0:
                c_r = min(max(e_r, -voltage_limit), voltage_limit)
                c_l = min(max(e_l, -voltage_limit), voltage_limit)
                if c_r != e_r or c_l != e_l:
                    _controller_applied(tag, ints, cp, cs, sample_time, c_r, c_l)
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


@njit(cache=True)
def _run_member(j, tag, controller, span, settings, inputs, carry, outputs):
    """One member's run (the body of :func:`closed_loop`): its buffers, then its steps."""
    n = carry[0].shape[1]
    work = np.empty((8, n))
    out = np.empty(2)
    # a law's working memory: the two-loop filters need the state's width, pure pursuit a
    # (4, N) table of its N-point path window (N = the table's width)
    scratch = np.empty(max(1, controller[3].shape[1], 4 * controller[2].shape[1]))
    _member_steps(j, tag, controller, span, settings, inputs, carry, outputs, work, out, scratch)


@njit(cache=True, parallel=True)
def closed_loop(tag, controller, span, settings, inputs, carry, outputs):
    """Advance every member from step ``k0`` to ``k1`` (exclusive); see kernels.py for layouts.

    Parameters (tuples, so that the loop's functions share one short argument list)
    ----------
    tag : ndarray, shape (0,)
        Selects the controller family (:func:`family_tag`).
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
    for j in prange(carry[0].shape[0]):
        _run_member(j, tag, controller, span, settings, inputs, carry, outputs)


@njit(cache=True)
def closed_loop_serial(tag, controller, span, settings, inputs, carry, outputs):
    """:func:`closed_loop` member after member on this thread: it starts no threading layer
    (OpenMP ends a process forked from one that has started it, if that child starts it too)."""
    for j in range(carry[0].shape[0]):
        _run_member(j, tag, controller, span, settings, inputs, carry, outputs)
