"""The compiled floor of bench_sim.py: the same closed loops as plain, hand-written numba loops.

One function per controller, scalar arithmetic, no packing, no bookkeeping beyond what the run
needs (states and voltages of every step are stored, as agvtrack does): the fastest this machine
runs the same work with the same compiler. agvtrack's kernels are measured against these.

The plant is the default vehicle (``L_a = 0``, constants passed in), RK4 with ZOH of the
controller output, a reference table ``ref`` of shape (T, 7): x, y, θ, v, ω, v̇, ω̇ per step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True)
def _deriv(th, v, w, e_r, e_l, c, out):
    out[0] = math.cos(th) * v
    out[1] = math.sin(th) * v
    out[2] = w
    # c: cv, cw, tv, tw, gv, gw, dv, dw (agvtrack.sim.kernels.plant_constants)
    out[3] = c[0] * w * w - c[6] * v + c[4] * (e_r + e_l)
    out[4] = -c[1] * w * v - c[7] * w + c[5] * (e_r - e_l)


@njit(cache=True)
def _rk4(s, e_r, e_l, c, dt, k):
    # k: (5, 5) scratch: k1..k4 and the stage state
    _deriv(s[2], s[3], s[4], e_r, e_l, c, k[0])
    for i in range(5):
        k[4, i] = s[i] + 0.5 * dt * k[0, i]
    _deriv(k[4, 2], k[4, 3], k[4, 4], e_r, e_l, c, k[1])
    for i in range(5):
        k[4, i] = s[i] + 0.5 * dt * k[1, i]
    _deriv(k[4, 2], k[4, 3], k[4, 4], e_r, e_l, c, k[2])
    for i in range(5):
        k[4, i] = s[i] + dt * k[2, i]
    _deriv(k[4, 2], k[4, 3], k[4, 4], e_r, e_l, c, k[3])
    for i in range(5):
        s[i] = s[i] + dt / 6.0 * (k[0, i] + 2.0 * (k[1, i] + k[2, i]) + k[3, i])


@njit(cache=True)
def pid_member(s0, gains, c, ref, dt, n_steps, states, volts):
    """One PID (paper topology) run; gains = kp, ki, kd, tau for heading then speed."""
    s = s0.copy()
    k = np.empty((5, 5))
    integ = np.zeros(2)
    deriv = np.zeros(2)
    prev = np.zeros(2)
    u = np.empty(2)
    for step in range(n_steps):
        states[step] = s
        th_r, v_r = ref[step, 2], ref[step, 3]
        d = th_r - s[2]
        e = (math.atan2(math.sin(d), math.cos(d)), v_r - s[3])
        for ch in range(2):
            kp, ki, kd, tau = gains[4 * ch], gains[4 * ch + 1], gains[4 * ch + 2], gains[4 * ch + 3]
            if step == 0:
                prev[ch] = e[ch]
            deriv[ch] = (tau * deriv[ch] + kd * (e[ch] - prev[ch])) / (tau + dt)
            prev[ch] = e[ch]
            integ[ch] += ki * dt * e[ch]
            u[ch] = kp * e[ch] + integ[ch] + deriv[ch]
        volts[step, 0] = u[0]
        volts[step, 1] = u[1]
        _rk4(s, u[0], u[1], c, dt, k)
    states[n_steps] = s


@njit(cache=True, parallel=True)
def pid_batch(s0, gains, c, ref, dt, n_steps, states, volts):
    for j in prange(s0.shape[0]):
        pid_member(s0[j], gains, c, ref, dt, n_steps, states[j], volts[j])


@njit(cache=True)
def _cascade(sec, x, u):
    """One operator's step: the sections ``sec`` (n, 5) in cascade on their registers ``x``."""
    for i in range(sec.shape[0]):
        z1 = x[2 * i]
        y = sec[i, 0] * u + z1
        x[2 * i] = sec[i, 1] * u - sec[i, 3] * z1 + x[2 * i + 1]
        x[2 * i + 1] = sec[i, 2] * u - sec[i, 4] * z1
        u = y
    return u


@njit(cache=True)
def fopid_member(s0, gains, sec, c, ref, dt, n_steps, states, volts):
    """FOPID: PID law with the integrator and differentiator fed through cascades of
    transposed-direct-form-II sections (sec: (4, n_sections, 5) of b0, b1 - a1 b0, b2 - a2 b0,
    a1, a2: heading-I, heading-D, speed-I, speed-D)."""
    s = s0.copy()
    k = np.empty((5, 5))
    n_sec = sec.shape[1]
    x = np.zeros((4, 2 * n_sec))
    integ = np.zeros(2)
    deriv = np.zeros(2)
    prev = np.zeros(2)
    u = np.empty(2)
    g = np.empty(2)
    for step in range(n_steps):
        states[step] = s
        th_r, v_r = ref[step, 2], ref[step, 3]
        dd = th_r - s[2]
        e = (math.atan2(math.sin(dd), math.cos(dd)), v_r - s[3])
        for ch in range(2):
            for o in range(2):
                g[o] = _cascade(sec[2 * ch + o], x[2 * ch + o], e[ch])
            kp, ki, kd, tau = gains[4 * ch], gains[4 * ch + 1], gains[4 * ch + 2], gains[4 * ch + 3]
            if step == 0:
                prev[ch] = g[1]
            deriv[ch] = (tau * deriv[ch] + kd * (g[1] - prev[ch])) / (tau + dt)
            prev[ch] = g[1]
            integ[ch] += ki * dt * g[0]
            u[ch] = kp * e[ch] + integ[ch] + deriv[ch]
        volts[step, 0] = u[0]
        volts[step, 1] = u[1]
        _rk4(s, u[0], u[1], c, dt, k)
    states[n_steps] = s


@njit(cache=True, parallel=True)
def fopid_batch(s0, gains, sec, c, ref, dt, n_steps, states, volts):
    for j in prange(s0.shape[0]):
        fopid_member(s0[j], gains, sec, c, ref, dt, n_steps, states[j], volts[j])


@njit(cache=True)
def kanayama_member(s0, p, c, ref, dt, n_steps, states, volts):
    """Kanayama + computed torque; p as in agvtrack.sim.kernels._kanayama."""
    s = s0.copy()
    k = np.empty((5, 5))
    kx, ky, kth, k4 = p[0], p[1], p[2], p[3]
    m11, m22, d11, d22, ma = p[5], p[6], p[7], p[8], p[9]
    i00, i01, i10, i11 = p[10], p[11], p[12], p[13]
    half, inv_r, nkm, nkb, n2bm, ra = p[14], p[15], p[16], p[17], p[18], p[19]
    for step in range(n_steps):
        states[step] = s
        xr, yr, tr, vr, wr, dvr, dwr = (
            ref[step, 0],
            ref[step, 1],
            ref[step, 2],
            ref[step, 3],
            ref[step, 4],
            ref[step, 5],
            ref[step, 6],
        )
        x, y, th, v, w = s[0], s[1], s[2], s[3], s[4]
        cth, sth = math.cos(th), math.sin(th)
        e1 = cth * (xr - x) + sth * (yr - y)
        e2 = -sth * (xr - x) + cth * (yr - y)
        dd = tr - th
        e3 = math.atan2(math.sin(dd), math.cos(dd))
        c3, s3 = math.cos(e3), math.sin(e3)
        v_c = vr * c3 + kx * e1
        w_c = wr + vr * (ky * e2 + kth * s3)
        de1 = w * e2 - v + vr * c3
        de2 = -w * e1 + vr * s3
        de3 = wr - w
        dv_c = dvr * c3 - vr * s3 * de3 + kx * de1
        dw_c = dwr + dvr * (ky * e2 + kth * s3) + vr * (ky * de2 + kth * c3 * de3)
        g0 = m11 * (dv_c + k4 * (v_c - v)) - ma * w * w + d11 * v
        g1 = m22 * (dw_c + k4 * (w_c - w)) + ma * w * v + d22 * w
        tr_, tl_ = i00 * g0 + i01 * g1, i10 * g0 + i11 * g1
        pr, pl = (v + w * half) * inv_r, (v - w * half) * inv_r
        e_r = ra * (tr_ + n2bm * pr) / nkm + nkb * pr
        e_l = ra * (tl_ + n2bm * pl) / nkm + nkb * pl
        volts[step, 0] = e_r
        volts[step, 1] = e_l
        _rk4(s, e_r, e_l, c, dt, k)
    states[n_steps] = s


@njit(cache=True, parallel=True)
def kanayama_batch(s0, p, c, ref, dt, n_steps, states, volts):
    for j in prange(s0.shape[0]):
        kanayama_member(s0[j], p, c, ref, dt, n_steps, states[j], volts[j])


@njit(cache=True)
def _mlp2(x, theta, hidden, codes, buf):
    """A 3-input, one-output, two-layer MLP in getwb layout; codes: 0 tansig, 2 purelin."""
    w1 = hidden
    for h in range(hidden):
        acc = 0.0
        for i in range(3):
            acc += x[i] * theta[w1 + i * hidden + h]
        n = acc + theta[h]
        buf[h] = math.tanh(n) if codes[0] == 0 else n
    off = hidden * 4
    acc = 0.0
    for h in range(hidden):
        acc += buf[h] * theta[off + 1 + h]
    n = acc + theta[off]
    return math.tanh(n) if codes[1] == 0 else n


@njit(cache=True)
def neural_member(
    s0,
    sec,
    taus,
    in_map,
    out_map,
    th_h,
    th_s,
    hid,
    codes,
    c,
    ref,
    dt,
    n_steps,
    states,
    volts,
):
    """The paper's neural controller (paper topology): FOPID features through the operators'
    section cascades (as ``fopid_member``), mapminmax, a two-layer network per loop, reverse
    mapminmax.

    in_map (2, 3, 3): xoffset, gain, ymin per input; out_map (2, 3): xoffset, gain, ymin;
    hid (2,): hidden sizes; codes (2, 2): transfer codes per loop and layer.
    """
    s = s0.copy()
    k = np.empty((5, 5))
    n_sec = sec.shape[1]
    x = np.zeros((4, 2 * n_sec))
    integ = np.zeros(2)
    deriv = np.zeros(2)
    prev = np.zeros(2)
    u = np.empty(2)
    g = np.empty(2)
    feat = np.empty(3)
    buf = np.empty(max(hid[0], hid[1]))
    for step in range(n_steps):
        states[step] = s
        dd = ref[step, 2] - s[2]
        e = (math.atan2(math.sin(dd), math.cos(dd)), ref[step, 3] - s[3])
        for ch in range(2):
            for o in range(2):
                g[o] = _cascade(sec[2 * ch + o], x[2 * ch + o], e[ch])
            if step == 0:
                prev[ch] = g[1]
            deriv[ch] = (taus[ch] * deriv[ch] + (g[1] - prev[ch])) / (taus[ch] + dt)
            prev[ch] = g[1]
            integ[ch] += dt * g[0]
            feat[0] = e[ch]
            feat[1] = integ[ch]
            feat[2] = deriv[ch]
            for i in range(3):
                feat[i] = (feat[i] - in_map[ch, i, 0]) * in_map[ch, i, 1] + in_map[ch, i, 2]
            theta = th_h if ch == 0 else th_s
            yp = _mlp2(feat, theta, hid[ch], codes[ch], buf)
            u[ch] = (yp - out_map[ch, 2]) / out_map[ch, 1] + out_map[ch, 0]
        volts[step, 0] = u[0]
        volts[step, 1] = u[1]
        _rk4(s, u[0], u[1], c, dt, k)
    states[n_steps] = s


@njit(cache=True, parallel=True)
def neural_batch(
    s0,
    sec,
    taus,
    in_map,
    out_map,
    th_h,
    th_s,
    hid,
    codes,
    c,
    ref,
    dt,
    n_steps,
    states,
    volts,
):
    """Per-member weights th_h (B, n_h), th_s (B, n_s), as the closed-loop LM's runs."""
    for j in prange(s0.shape[0]):
        neural_member(
            s0[j],
            sec,
            taus,
            in_map,
            out_map,
            th_h[j],
            th_s[j],
            hid,
            codes,
            c,
            ref,
            dt,
            n_steps,
            states[j],
            volts[j],
        )
