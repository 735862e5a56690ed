"""The compiled closed loop (numba): plant, controller laws and bookkeeping, one member at a time.

Everything here is plain scalar arithmetic in the equation form of the NumPy path it mirrors
(:mod:`agvtrack.vehicle`, :mod:`agvtrack.control.pid`, :mod:`agvtrack.control.fopid`,
:mod:`agvtrack.control.kanayama`, the loop of :func:`agvtrack.sim.simulate`). The layouts of the
packed arrays are written by :mod:`agvtrack.sim.kernels`, which is the only importer of this
module; importing it compiles nothing (numba compiles on the first call and caches the machine
code on disk).

Controller families (``kind``) select the law in :func:`_controller_step` at compile time,
through the dtype of a zero-length tag array (:func:`family_tag`): the closed loop is compiled
once per family actually used, so a first PID run does not pay for compiling the Kanayama or
neural laws. A new controller adds its step function, a tag dtype and one branch in the
overloads, and a packer in :mod:`agvtrack.sim.kernels`.

No function here is IR-inlined (numba's ``inline="always"``): inlining the laws into the loop
made the first compile 50-110 s, against 6-10 s as separate calls, for about half the batch
throughput (docs/benchmarks.md).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

KIND_TWO_LOOP = 1
KIND_KANAYAMA = 2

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


@njit(cache=True)
def _row(j: int, rows: int) -> int:
    """Row of member ``j`` in a table with one shared row or one row per member."""
    if rows > 1:
        return j
    return j - j  # zero of j's type (a prange index may be unsigned; 0 would unify to float)


@njit(cache=True)
def _wrap(d: float) -> float:
    return math.atan2(math.sin(d), math.cos(d))


@njit(cache=True)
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


@njit(cache=True)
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
@njit(cache=True)
def _operator(op_type, size, table, t_off, state, s_off, sample, x, scratch):
    """One fractional operator's step (identity, SOS state space, GL full or short memory)."""
    if op_type == OP_IDENTITY:
        return x
    if op_type == OP_SOS:
        # table: A (size x size, row-major), B (size), C (size), D (1)
        a_off = t_off
        b_off = t_off + size * size
        c_off = b_off + size
        d = table[c_off + size]
        out = 0.0
        for i in range(size):
            out += state[s_off + i] * table[c_off + i]
        out += d * x
        for p in range(size):
            acc = 0.0
            for q in range(size):
                acc += table[a_off + p * size + q] * state[s_off + q]
            scratch[p] = acc + x * table[b_off + p]
        for p in range(size):
            state[s_off + p] = scratch[p]
        return out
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _two_loop_applied(ints, p, st, dt, e_r, e_l):
    if ints[0] == 0:
        a_h = e_r
        a_s = e_l
    else:
        a_h = 0.5 * (e_r - e_l)
        a_s = 0.5 * (e_r + e_l)
    _pid_feedback(a_h, dt, p, 1, st, 0, ints[1])
    _pid_feedback(a_s, dt, p, 1 + CH_PARAMS, st, CH_STATE, ints[2])


@njit(cache=True)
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


@njit(cache=True)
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
        out[0] = min(max(out[0], -limit), limit)
        out[1] = min(max(out[1], -limit), limit)
        _two_loop_applied(ints, p, st, dt, out[0], out[1])


# ------------------------------------------------------------------------------- Kanayama
@njit(cache=True)
def _kanayama_step(p, meas, ref, out):
    kx, ky, kth, k4, limit = p[0], p[1], p[2], p[3], p[4]
    m11, m22, d11, d22, ma = p[5], p[6], p[7], p[8], p[9]
    i00, i01, i10, i11 = p[10], p[11], p[12], p[13]
    half, inv_r, nkm, nkb, n2bm, ra = p[14], p[15], p[16], p[17], p[18], p[19]
    x, y, th, v, w = meas[0], meas[1], meas[2], meas[3], meas[4]
    xr, yr, tr, vr, wr, dvr, dwr = ref[0], ref[1], ref[2], ref[3], ref[4], ref[5], ref[6]
    dx = xr - x
    dy = yr - y
    c = math.cos(th)
    s = math.sin(th)
    e1 = c * dx + s * dy
    e2 = -s * dx + c * dy
    e3 = _wrap(tr - th)
    c3 = math.cos(e3)
    s3 = math.sin(e3)
    v_c = vr * c3 + kx * e1
    w_c = wr + vr * (ky * e2 + kth * s3)
    de1 = w * e2 - v + vr * c3
    de2 = -w * e1 + vr * s3
    de3 = wr - w
    dv_c = dvr * c3 - vr * s3 * de3 + kx * de1
    dw_c = dwr + dvr * (ky * e2 + kth * s3) + vr * (ky * de2 + kth * c3 * de3)
    a0 = dv_c + k4 * (v_c - v)
    a1 = dw_c + k4 * (w_c - w)
    cor = ma * w
    g0 = m11 * a0 + (-cor) * w + d11 * v
    g1 = m22 * a1 + cor * v + d22 * w
    tau_r = i00 * g0 + i01 * g1
    tau_l = i10 * g0 + i11 * g1
    lw = w * half
    phi_r = (v + lw) * inv_r
    phi_l = (v - lw) * inv_r
    out[0] = ra * ((tau_r + n2bm * phi_r) / nkm) + nkb * phi_r
    out[1] = ra * ((tau_l + n2bm * phi_l) / nkm) + nkb * phi_l
    if limit > 0.0:
        out[0] = min(max(out[0], -limit), limit)
        out[1] = min(max(out[1], -limit), limit)


# ------------------------------------------------------------------------------- dispatch
# numba specializes on argument types, not values: the family is selected by the dtype of a
# zero-length ``tag`` array, so a call compiles only the law of the controller in use (one
# compiled closed loop per family, cached on disk), not every law the package has.
_FAMILY_DTYPES = {KIND_TWO_LOOP: np.int8, KIND_KANAYAMA: np.int16}


def family_tag(kind: int) -> np.ndarray:
    """The zero-length array that selects controller family ``kind`` at compile time."""
    return np.zeros(0, dtype=_FAMILY_DTYPES[kind])


def _controller_step(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    """The law of the family ``tag`` selects (compiled through the overload below)."""
    raise NotImplementedError  # only called from compiled code


def _controller_applied(tag, ints, p, st, dt, e_r, e_l):
    """The saturation notification of the family ``tag`` selects."""
    raise NotImplementedError


@overload(_controller_step)
def _controller_step_law(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
    if tag.dtype == types.int8:

        def two_loop(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _two_loop_step(ints, p, table, st, sample, dt, meas, ref, scratch, out)

        return two_loop
    if tag.dtype == types.int16:

        def kanayama(tag, ints, p, table, st, sample, dt, meas, ref, scratch, out):
            _kanayama_step(p, meas, ref, out)

        return kanayama
    return None


@overload(_controller_applied)
def _controller_applied_law(tag, ints, p, st, dt, e_r, e_l):
    if tag.dtype == types.int8:

        def two_loop(tag, ints, p, st, dt, e_r, e_l):
            _two_loop_applied(ints, p, st, dt, e_r, e_l)

        return two_loop

    def unaffected(tag, ints, p, st, dt, e_r, e_l):
        pass

    return unaffected


@njit(cache=True)
def _run_member(
    j,
    tag,
    ints,
    cparams,
    ctable,
    cstate,
    k0,
    k1,
    hold,
    dt,
    sample_time,
    plant,
    ref,
    noise_std,
    noise,
    loads,
    load_mode,
    voltage_limit,
    state_bound,
    flag,
    state,
    held,
    states_out,
    volts_out,
    currents_out,
    diverged,
    div_step,
    frozen,
):
    """One member's run from step k0 to k1 (the body of :func:`closed_loop`)."""
    n = state.shape[1]
    has_noise = noise.shape[0] > 0
    s = state[j].copy()
    new = np.empty(n)
    meas = np.empty(n)
    k1v = np.empty(n)
    k2v = np.empty(n)
    k3v = np.empty(n)
    k4v = np.empty(n)
    tmp = np.empty(n)
    out = np.empty(2)
    scratch = np.empty(max(1, cstate.shape[1]))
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
            _controller_step(tag, ints, cp, ct, cs, sample, sample_time, meas, rj[k], scratch, out)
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


@njit(cache=True, parallel=True)
def closed_loop(
    tag,
    ints,
    cparams,
    ctable,
    cstate,
    k0,
    k1,
    hold,
    dt,
    sample_time,
    plant,
    ref,
    noise_std,
    noise,
    loads,
    load_mode,
    voltage_limit,
    state_bound,
    flag,
    state,
    held,
    states_out,
    volts_out,
    currents_out,
    diverged,
    div_step,
    frozen,
):
    """Advance every member from step ``k0`` to ``k1`` (exclusive); see kernels.py for layouts.

    ``noise`` has shape (samples in the chunk, 1 or B, n) (empty: no noise), ``loads`` (steps in
    the chunk or 1, 1 or B, 2) with ``load_mode`` 0 none, 1 constant, 2 per step. ``div_step``
    receives the step index ``k + 1`` of a member's first divergence (-1: none); with
    ``flag=False`` a member stops at its first divergence (the caller raises).
    """
    for j in prange(state.shape[0]):
        _run_member(
            j,
            tag,
            ints,
            cparams,
            ctable,
            cstate,
            k0,
            k1,
            hold,
            dt,
            sample_time,
            plant,
            ref,
            noise_std,
            noise,
            loads,
            load_mode,
            voltage_limit,
            state_bound,
            flag,
            state,
            held,
            states_out,
            volts_out,
            currents_out,
            diverged,
            div_step,
            frozen,
        )
