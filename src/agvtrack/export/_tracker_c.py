"""C99 of the position-aware laws: Kanayama, LQR, pure pursuit and the neural trackers, read
from their public ``law()`` descriptors and the model's public matrices.

Each law is written as one function ``NAME_update(measurement, reference, state_in, voltages,
state_out)`` (see :mod:`agvtrack.export.c` for the interface shared by every exported
controller). Kanayama, LQR and the tracker have no memory: their ``NAME_state`` holds one
unused member (C99 has no empty structs) so the calling code is the same as for a stateful law.
Pure pursuit keeps its speed integrator, the last integrator step and command (anti-windup) and
the sample count (the time, which indexes the table of the path it follows). The preview
tracker keeps its two integrals, whether each (along-track, cross-track) holds on the next
sample (its saturation stage decides, per channel, as the Python law's), and its last output,
and takes the reference ahead as one more input, ``preview`` (``NAME_N_PREVIEW`` points of
``x, y, v, ω`` at the times ``NAME_preview_times`` after the sample; ``NULL``: the arc the
reference sample extrapolates)::

    int NAME_update(const double *measurement, const double *reference, const double *preview,
                    const NAME_state *state_in, double *voltages, NAME_state *state_out);

The arithmetic follows the Python laws step by step (the computed torque of
:func:`agvtrack.control._model_based.computed_torques` and
:meth:`agvtrack.vehicle.Vehicle.voltages_for_torques`), so the voltages agree with Python to
round-off.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.export._adapters import controller_law, is_twist, scalar, single_lqr_tables

__all__ = [
    "PREVIEW_LAWS",
    "STEADY_TWIST_LAWS",
    "TRACKER_LAWS",
    "TWIST_LAWS",
    "model_constants",
    "steady_twist_code",
    "tracker_parts",
]

#: ``compiled_law`` of the controllers this module writes.
TRACKER_LAWS = ("kanayama", "lqr", "nn_tracker", "pure_pursuit", "nn_preview")
#: ``compiled_law`` of the laws that export with ``output="twist"`` (their twist, not voltages).
TWIST_LAWS = ("kanayama", "lqr", "pure_pursuit")
#: ``compiled_law`` of the voltage laws that export inside a ``SteadyStateTwist``: their voltages,
#: then the twist those hold at steady state (``agvtrack.control.twist.steady_twist``).
STEADY_TWIST_LAWS = ("nn_tracker", "nn_preview")
#: ``compiled_law`` of the laws that take the reference ahead as an input (``preview``).
PREVIEW_LAWS = ("nn_preview",)
#: Features of the preview tracker ahead of its groups of four per point.
PREVIEW_CURRENT = 9


def model_constants(model: Any, field_name: str) -> dict[str, float]:
    """The computed-torque constants of a scalar :class:`~agvtrack.vehicle.Vehicle`, from its
    public matrices and :meth:`~agvtrack.vehicle.Vehicle.constants`."""
    if model.params.is_batched:
        raise ConfigError(
            f"{field_name}.vehicle_params", "per-member parameters", "one scalar model"
        )
    mass = np.asarray(model.mass_matrix(), float)
    friction = np.asarray(model.friction_matrix(), float)
    input_inverse = np.linalg.inv(np.asarray(model.input_matrix(), float))
    c = model.constants()
    return {
        "M11": mass[0, 0],
        "M22": mass[1, 1],
        "MA": scalar(f"{field_name}.coriolis_mass", c.coriolis_mass),
        "D11": friction[0, 0],
        "D22": friction[1, 1],
        "BI00": input_inverse[0, 0],
        "BI01": input_inverse[0, 1],
        "BI10": input_inverse[1, 0],
        "BI11": input_inverse[1, 1],
        "HALF_TRACK": scalar(f"{field_name}.half_track", c.half_track),
        "INV_R": scalar(f"{field_name}.inv_wheel_radius", c.inv_wheel_radius),
        "NKM": scalar(f"{field_name}.torque_per_ampere", c.torque_per_ampere),
        "NKB": scalar(f"{field_name}.backemf_per_wheel_speed", c.backemf_per_wheel_speed),
        "N2BM": scalar(f"{field_name}.reflected_motor_friction", c.reflected_motor_friction),
        "RA": scalar(f"{field_name}.armature_resistance", c.armature_resistance),
    }


_TORQUE_VOLTAGES = """
/* Computed torque through the motors at the velocities q = (v, w) for the accelerations a:
   tau = Binv [M a + C(q) q + F q], then the motor inverse at the wheel speeds of q
   (agvtrack.control._model_based.computed_torques, Vehicle.voltages_for_torques). */
static void {n}_torque_voltages(const double *q, const double *a, double *voltages)
{{
    double g0, g1, tau_r, tau_l, lw, phi_r, phi_l;
    g0 = {N}_M11 * a[0] + (-({N}_MA * q[1])) * q[1] + {N}_D11 * q[0];
    g1 = {N}_M22 * a[1] + ({N}_MA * q[1]) * q[0] + {N}_D22 * q[1];
    tau_r = {N}_BI00 * g0 + {N}_BI01 * g1;
    tau_l = {N}_BI10 * g0 + {N}_BI11 * g1;
    lw = q[1] * {N}_HALF_TRACK;
    phi_r = (q[0] + lw) * {N}_INV_R;
    phi_l = (q[0] - lw) * {N}_INV_R;
    voltages[0] = {N}_RA * ((tau_r + {N}_N2BM * phi_r) / {N}_NKM) + {N}_NKB * phi_r;
    voltages[1] = {N}_RA * ((tau_l + {N}_N2BM * phi_l) / {N}_NKM) + {N}_NKB * phi_l;
}}
"""

_FRAME_ERRORS = """
/* Robot-frame errors (agvtrack.metrics.robot_frame_errors): along-track, cross-track [m],
   wrapped heading [rad]. */
static void {n}_frame_errors(const double *measurement, const double *reference, double *e)
{{
    double dx = reference[0] - measurement[0], dy = reference[1] - measurement[1];
    double c = cos(measurement[2]), s = sin(measurement[2]);
    double d = reference[2] - measurement[2];
    e[0] = c * dx + s * dy;
    e[1] = -s * dx + c * dy;
    e[2] = atan2(sin(d), cos(d));
}}
"""
#: The helpers of a voltage law: the computed torque, then the frame errors.
_TORQUE = _TORQUE_VOLTAGES + _FRAME_ERRORS

_CLIP = """
static double {n}_clip(double x, double lo, double hi)
{{
    return x < lo ? lo : (x > hi ? hi : x);
}}
"""


_STEADY_TWIST = """
/* The twist [v, omega] whose steady-state voltages are the law's (agvtrack.control.twist.
   steady_twist): S = E_R + E_L, D = E_R - E_L, omega the root of C w^3 + q w = D with
   q = BETA + MU_A S (the middle one, nearest zero, where three exist),
   v = (S + KAPPA w^2) / ALPHA. */
static void {n}_steady_twist(const double *voltages, double *twist)
{{
    double total = voltages[0] + voltages[1], difference = voltages[0] - voltages[1];
    double w;
{yaw_rate}
    twist[0] = (total + {N}_ST_KAPPA * (w * w)) / {N}_ST_ALPHA;
    twist[1] = w;
}}
"""
_STEADY_YAW_RATE = """    double stiffness = {N}_ST_BETA + {N}_ST_MU_A * total;
    double root = sqrt(fabs(stiffness) / (3.0 * {N}_ST_CUBIC));
    double ratio = difference / ((2.0 * {N}_ST_CUBIC) * (root * root * root));
    if (stiffness > 0.0) {{
        w = (2.0 * root) * sinh(asinh(ratio) / 3.0);
    }} else if (stiffness < 0.0 && fabs(ratio) <= 1.0) {{
        w = (-2.0 * root) * sin(asin(ratio) / 3.0);
    }} else if (stiffness < 0.0) {{
        w = copysign((2.0 * root) * cosh(acosh(fabs(ratio)) / 3.0), ratio);
    }} else {{
        w = cbrt(difference / {N}_ST_CUBIC);
    }}"""


def steady_twist_code(steady_map: Any, n: str, literal: Any) -> str:
    """The constants and ``static void NAME_steady_twist(voltages, twist)`` of a
    :class:`~agvtrack.control.twist.SteadyTwistMap`, the arithmetic of
    :meth:`~agvtrack.control.twist.SteadyTwistMap.twist` in the same order."""
    N = n.upper()
    values = {
        "ALPHA": steady_map.alpha,
        "KAPPA": steady_map.kappa,
        "BETA": steady_map.beta,
        "MU_A": steady_map.mu_over_alpha,
        "CUBIC": steady_map.cubic,
    }
    yaw_rate = (
        f"    w = difference / {N}_ST_BETA;  /* no centre-of-mass offset: linear */"
        if steady_map.cubic == 0.0
        else _STEADY_YAW_RATE.format(N=N)
    )
    return _define_block(f"{N}_ST", values, literal) + _STEADY_TWIST.format(
        n=n, N=N, yaw_rate=yaw_rate
    )


def _define_block(prefix: str, values: dict[str, float], literal: Any) -> str:
    return "".join(f"#define {prefix}_{key} {literal(v)}\n" for key, v in values.items())


def _kanayama(controller: Any, n: str, N: str, literal: Any) -> tuple[str, list[str]]:
    law = controller_law(controller)
    gains = {
        key.upper(): scalar(f"controller.{key}", getattr(law, key))
        for key in ("kx", "ky", "ktheta", "k4")
    }
    consts = _define_block(N, gains, literal)
    body = [
        "double e[3], c3, s3, kth, vr, wr, dvr, dwr, v, w, v_c, w_c, de1, de2, de3, dv_c, dw_c;",
        "double q[2], a[2];",
        f"{n}_frame_errors(measurement, reference, e);",
        "vr = reference[3]; wr = reference[4]; dvr = reference[5]; dwr = reference[6];",
        "v = measurement[3]; w = measurement[4];",
        *_kanayama_commands(N),
        "de1 = w * e[1] - v + vr * c3;",
        "de2 = -w * e[0] + vr * s3;",
        "de3 = wr - w;",
        f"dv_c = dvr * c3 - vr * s3 * de3 + {N}_KX * de1;",
        "dw_c = dwr + dvr * (" + N + "_KY * e[1] + kth * s3)"
        " + vr * (" + N + "_KY * de2 + kth * c3 * de3);",
        "q[0] = v; q[1] = w;",
        f"a[0] = dv_c + {N}_K4 * (v_c - v);",
        f"a[1] = dw_c + {N}_K4 * (w_c - w);",
        f"{n}_torque_voltages(q, a, voltages);",
    ]
    return consts, body


def _kanayama_commands(N: str) -> list[str]:
    """Statements of KanayamaController.commands' ``v_c``, ``w_c`` (from ``e``, ``vr``, ``wr``):
    ``σ k_θ`` keeps the heading term damping when the reference reverses."""
    return [
        "c3 = cos(e[2]);",
        "s3 = sin(e[2]);",
        f"kth = vr < 0.0 ? -{N}_KTHETA : {N}_KTHETA;",
        f"v_c = vr * c3 + {N}_KX * e[0];",
        f"w_c = wr + vr * ({N}_KY * e[1] + kth * s3);",
    ]


def _kanayama_twist(controller: Any, n: str, N: str, literal: Any) -> tuple[str, list[str]]:
    """Kanayama's kinematic command ``[v_c, ω_c]`` (KanayamaController.twist)."""
    law = controller_law(controller)
    keys = ("kx", "ky", "ktheta")
    gains = {key.upper(): scalar(f"controller.{key}", getattr(law, key)) for key in keys}
    body = [
        "double e[3], c3, s3, kth, vr, wr, v_c, w_c;",
        f"{n}_frame_errors(measurement, reference, e);",
        "vr = reference[3]; wr = reference[4];",
        *_kanayama_commands(N),
        "twist[0] = v_c;",
        "twist[1] = w_c;",
    ]
    return _define_block(N, gains, literal), body


def _feedforward(n: str) -> list[str]:
    """Statements of the feed-forward at the reference velocities into ``voltages``."""
    return [
        "q_r[0] = reference[3]; q_r[1] = reference[4];",
        "a_r[0] = reference[5]; a_r[1] = reference[6];",
        f"{n}_torque_voltages(q_r, a_r, voltages);",
    ]


def _lqr(
    controller: Any, n: str, N: str, literal: Any, array: Any, twist: bool = False
) -> tuple[str, list[str]]:
    """The scheduled LQR: ``E_ff − K z`` (5 errors), or with ``twist`` the kinematic design's
    ``[v_r, ω_r] − K_k z`` (the 3 pose errors; LQRController.twist)."""
    # (direction, n_v, n_w, 2, n_z): direction 0 for v_r >= 0, 1 (read at |v_r|) for v_r < 0
    law, table = single_lqr_tables(controller, "C")
    n_z = table.shape[-1]
    speeds = np.asarray(law.speeds, float)
    yaw_rates = np.asarray(law.yaw_rates, float)
    n_v, n_w = table.shape[1:3]
    consts = (
        f"#define {N}_N_SPEEDS {n_v}\n#define {N}_N_YAW_RATES {n_w}\n"
        + _define_block(
            N,
            {
                "SPEED_FIRST": speeds[0],
                "SPEED_LAST": speeds[-1],
                "SPEED_STEP": speeds[1] - speeds[0],
                "YAW_RATE_FIRST": yaw_rates[0],
                "YAW_RATE_LAST": yaw_rates[-1],
                "YAW_RATE_STEP": yaw_rates[1] - yaw_rates[0],
            },
            literal,
        )
        + (
            "/* gains [direction][speed][yaw rate][twist][error], (m/s, rad/s) per error unit;\n"
            if twist
            else "/* gains [direction][speed][yaw rate][voltage][error], V per error unit;\n"
        )
        + "   direction 0 for v_r >= 0, 1 for v_r < 0 (read at |v_r|) */\n"
        + array(f"{n}_gains", table)
    )
    out = "twist" if twist else "voltages"
    errors = [
        f"double e[3], z[{n_z}], q_r[2], a_r[2], sv, sw, fv, fw, tv, tw, k;",
        "long iv, iw, d;",
        "int i, j;",
        f"{n}_frame_errors(measurement, reference, e);",
        "z[0] = e[0]; z[1] = e[1]; z[2] = e[2];",
    ]
    if twist:
        errors[0] = f"double e[3], z[{n_z}], sv, sw, fv, fw, tv, tw, k;"
        body = [*errors, "twist[0] = reference[3]; twist[1] = reference[4];"]
    else:
        body = [
            *errors,
            "z[3] = reference[3] - measurement[3];",
            "z[4] = reference[4] - measurement[4];",
            *_feedforward(n),
        ]
    body += [
        "/* bilinear interpolation in the table of the reference's direction at |v_r|,",
        "   scheduling variables clamped */",
        "d = reference[3] < 0.0 ? 1 : 0;",
        f"sv = {n}_clip(fabs(reference[3]), {N}_SPEED_FIRST, {N}_SPEED_LAST);",
        f"sw = {n}_clip(reference[4], {N}_YAW_RATE_FIRST, {N}_YAW_RATE_LAST);",
        f"fv = (sv - {N}_SPEED_FIRST) / {N}_SPEED_STEP;",
        f"fw = (sw - {N}_YAW_RATE_FIRST) / {N}_YAW_RATE_STEP;",
        "iv = (long)fv;",
        "iw = (long)fw;",
        f"if (iv > {N}_N_SPEEDS - 2) iv = {N}_N_SPEEDS - 2;",
        f"if (iw > {N}_N_YAW_RATES - 2) iw = {N}_N_YAW_RATES - 2;",
        "tv = fv - (double)iv;",
        "tw = fw - (double)iw;",
        "for (i = 0; i < 2; ++i) {",
        "    double u = 0.0;",
        f"    for (j = 0; j < {n_z}; ++j) {{",
        f"        k = (1 - tv) * (1 - tw) * {n}_gain(d, iv, iw, i, j)"
        f" + tv * (1 - tw) * {n}_gain(d, iv + 1, iw, i, j)",
        f"            + (1 - tv) * tw * {n}_gain(d, iv, iw + 1, i, j)"
        f" + tv * tw * {n}_gain(d, iv + 1, iw + 1, i, j);",
        "        u += k * z[j];",
        "    }",
        f"    {out}[i] = {out}[i] - u;",
        "}",
    ]
    index = f"(((d * {N}_N_SPEEDS + iv) * {N}_N_YAW_RATES + iw) * 2 + i) * {n_z} + j"
    gain_fn = (
        f"\nstatic double {n}_gain(long d, long iv, long iw, int i, int j)\n{{\n"
        f"    return {n}_gains[{index}];"
        "\n}\n"
    )
    return consts + gain_fn, body


def _nn_tracker(controller: Any, n: str, N: str, literal: Any, array: Any) -> tuple[str, list[str]]:
    law = controller_law(controller)
    weights = np.asarray(law.weights, float)
    if weights.shape[0] != 1:
        raise ConfigError("controller.theta", "per-member weights", "one weight vector")
    if len(law.layer_sizes) != 3:
        raise ConfigError("controller.net", law.layer_sizes, "(n_inputs, hidden, 2)")
    n_in, hidden, n_out = law.layer_sizes
    if n_in != 8 or n_out != 2:
        raise ConfigError("controller.net", law.layer_sizes, "(8, hidden, 2)")
    (w1, w2), (b1, b2) = controller.net.unpack(weights[0])
    scales = np.asarray(law.feature_scales, float)
    consts = (
        f"#define {N}_N_FEATURES {n_in}\n#define {N}_N_HIDDEN {hidden}\n"
        f"#define {N}_OUTPUT_SCALE {literal(law.output_scale)}  /* V per network output */\n"
        + array(f"{n}_feature_scales", scales)
        + array(f"{n}_w1", w1)  # (hidden, n_in) row-major
        + array(f"{n}_b1", b1)
        + array(f"{n}_w2", w2)  # (2, hidden)
        + array(f"{n}_b2", b2)
    )
    body = [
        "double e[3], raw[" + str(n_in) + "], f[" + str(n_in) + "], h[" + str(hidden) + "];",
        "double q_r[2], a_r[2], c[2];",
        "int k, j;",
        f"{n}_frame_errors(measurement, reference, e);",
        *_feedforward(n),
        "/* features: e1, e2, sin e3, 1 - cos e3, v_d, w_d, v - v_d, w - w_d, each scaled */",
        "raw[0] = e[0]; raw[1] = e[1]; raw[2] = sin(e[2]); raw[3] = 1.0 - cos(e[2]);",
        "raw[4] = reference[3]; raw[5] = reference[4];",
        "raw[6] = measurement[3] - reference[3]; raw[7] = measurement[4] - reference[4];",
        f"for (k = 0; k < {N}_N_FEATURES; ++k) f[k] = raw[k] / {n}_feature_scales[k];",
        f"for (k = 0; k < {N}_N_HIDDEN; ++k) {{",
        "    double s = 0.0;",
        f"    for (j = 0; j < {N}_N_FEATURES; ++j) s += {n}_w1[k * {N}_N_FEATURES + j] * f[j];",
        f"    h[k] = tanh(s + {n}_b1[k]);",
        "}",
        f"for (k = 0; k < {n_out}; ++k) {{",
        "    double s = 0.0;",
        f"    for (j = 0; j < {N}_N_HIDDEN; ++j) s += {n}_w2[k * {N}_N_HIDDEN + j] * h[j];",
        f"    c[k] = {N}_OUTPUT_SCALE * (s + {n}_b2[k]);",
        "}",
        "/* mix: (speed, difference) corrections onto (E_R, E_L) */",
        "voltages[0] = voltages[0] + (c[0] + c[1]);",
        "voltages[1] = voltages[1] + (c[0] - c[1]);",
    ]
    return consts, body


def _nn_preview(
    controller: Any, n: str, N: str, literal: Any, array: Any
) -> tuple[str, list[str], dict[str, list[str]]]:
    """The preview tracker (PreviewTrackerController.step): features of the virtual forward
    robot and of the P points ahead the caller passes (``preview``: x, y [m], v [m/s],
    ω [rad/s] at t + τ_k; NULL: the arc the reference sample extrapolates), feed-forward,
    network, bounded integral action with conditional integration per channel, the
    controller's saturation stage (``law.saturation``: the steering kept near the limit, or
    each wheel clipped)."""
    law = controller_law(controller)
    weights = np.asarray(law.weights, float)
    gains = np.asarray(law.integral_gains, float)
    if weights.shape[0] != 1 or gains.shape[0] != 1:
        raise ConfigError("controller.theta", "per-member parameters", "one parameter vector")
    n_in, hidden, n_out = law.layer_sizes
    taus = np.asarray(law.preview_times, float)
    n_points = taus.size
    (w1, w2), (b1, b2) = controller.net.unpack(weights[0])
    # the feed-forward is kept for the near-limit test of the steering stage
    steers = law.voltage_limit is not None and law.saturation == "steer"
    consts = (
        f"#define {N}_N_FEATURES {n_in}\n#define {N}_N_HIDDEN {hidden}\n"
        f"#define {N}_OUTPUT_SCALE {literal(law.output_scale)}  /* V per network output */\n"
        f"#define {N}_INTEGRAL_LIMIT {literal(law.integral_limit)}  /* bound of each term [V] */\n"
        f"#define {N}_SAMPLE_PERIOD {literal(law.sample_time)}  /* the integrators' step [s] */\n"
        + array(f"{n}_preview_times", taus)
        + array(f"{n}_integral_gains", gains[0])
        + array(f"{n}_feature_scales", np.asarray(law.feature_scales, float))
        + array(f"{n}_w1", w1)  # (hidden, n_in) row-major
        + array(f"{n}_b1", b1)
        + array(f"{n}_w2", w2)  # (2, hidden)
        + array(f"{n}_b2", b2)
    )
    body = [
        f"double e[3], f[{N}_N_FEATURES], h[{N}_N_HIDDEN], q_r[2], a_r[2], c[2], ahead[4];",
        "double d, cd, sd, dx, dy, term;",
        "int k, j;",
        f"{n}_state *s = state_out;",
        "if (state_out != state_in) *state_out = *state_in;",
        f"{n}_frame_errors(measurement, reference, e);",
        *_feedforward(n),
        *(["double ff[2];", "ff[0] = voltages[0]; ff[1] = voltages[1];"] if steers else []),
        "/* the virtual robot facing the direction of travel d = sign v_d (+1 at rest) */",
        "d = reference[3] < 0.0 ? -1.0 : 1.0;",
        "f[0] = d * e[0]; f[1] = d * e[1]; f[2] = sin(e[2]); f[3] = 1.0 - cos(e[2]);",
        "f[4] = d; f[5] = d * reference[3]; f[6] = reference[4];",
        "f[7] = d * (measurement[3] - reference[3]); f[8] = measurement[4] - reference[4];",
        "cd = d * cos(measurement[2]); sd = d * sin(measurement[2]);",
        f"for (k = 0; k < {N}_N_PREVIEW; ++k) {{",
        "    if (preview != 0) {",
        "        for (j = 0; j < 4; ++j) ahead[j] = preview[4 * k + j];",
        "    } else {",
        "        /* the reference sample extrapolated as an arc (pure_pursuit.arc_window) */",
        f"        double u = reference[4] * {n}_preview_times[k], half = 0.5 * u;",
        f"        double dist = reference[3] * {n}_preview_times[k];",
        "        double sinc = u != 0.0 ? sin(u) / u : 1.0;",
        "        double sinc_half = half != 0.0 ? sin(half) / half : 1.0;",
        "        double cosc = half * (sinc_half * sinc_half);",
        "        double cr = cos(reference[2]), sr = sin(reference[2]);",
        "        ahead[0] = reference[0] + dist * (cr * sinc - sr * cosc);",
        "        ahead[1] = reference[1] + dist * (sr * sinc + cr * cosc);",
        "        ahead[2] = reference[3];",
        "        ahead[3] = reference[4];",
        "    }",
        "    dx = ahead[0] - measurement[0];",
        "    dy = ahead[1] - measurement[1];",
        f"    f[{PREVIEW_CURRENT} + 4 * k] = cd * dx + sd * dy;",
        f"    f[{PREVIEW_CURRENT + 1} + 4 * k] = -sd * dx + cd * dy;",
        f"    f[{PREVIEW_CURRENT + 2} + 4 * k] = d * ahead[2];",
        f"    f[{PREVIEW_CURRENT + 3} + 4 * k] = ahead[3];",
        "}",
        f"for (k = 0; k < {N}_N_FEATURES; ++k) f[k] = f[k] / {n}_feature_scales[k];",
        "/* integral action: each advanced unless its channel holds, each held at its bound */",
        "for (k = 0; k < 2; ++k) {",
        "    if (!s->held[k])",
        f"        s->integral[k] = s->integral[k] + {N}_SAMPLE_PERIOD"
        f" * (f[k] * {n}_feature_scales[k]);",
        f"    term = {n}_integral_gains[k] * s->integral[k];",
        f"    if (fabs(term) > {N}_INTEGRAL_LIMIT)",
        f"        s->integral[k] = (term > 0.0 ? {N}_INTEGRAL_LIMIT : -{N}_INTEGRAL_LIMIT)"
        f" / ({n}_integral_gains[k] != 0.0 ? {n}_integral_gains[k] : 1.0);",
        f"    c[k] = term < -{N}_INTEGRAL_LIMIT ? -{N}_INTEGRAL_LIMIT"
        f" : (term > {N}_INTEGRAL_LIMIT ? {N}_INTEGRAL_LIMIT : term);",
        "}",
        f"for (k = 0; k < {N}_N_HIDDEN; ++k) {{",
        "    double sum = 0.0;",
        f"    for (j = 0; j < {N}_N_FEATURES; ++j) sum += {n}_w1[k * {N}_N_FEATURES + j] * f[j];",
        f"    h[k] = tanh(sum + {n}_b1[k]);",
        "}",
        f"for (k = 0; k < {n_out}; ++k) {{",
        "    double sum = 0.0;",
        f"    for (j = 0; j < {N}_N_HIDDEN; ++j) sum += {n}_w2[k * {N}_N_HIDDEN + j] * h[j];",
        f"    c[k] = {N}_OUTPUT_SCALE * (sum + {n}_b2[k]) + c[k];",
        "}",
        "c[0] = c[0] * d;",
        "/* mix: (common, differential) corrections onto (E_R, E_L) */",
        "voltages[0] = voltages[0] + (c[0] + c[1]);",
        "voltages[1] = voltages[1] + (c[0] - c[1]);",
    ]
    if law.voltage_limit is not None:
        body += _preview_limit(law, n, literal)
    else:
        body.append(f"s->held[0] = 0; s->held[1] = 0;  /* only {n}_applied holds them */")
    body += ["s->output[0] = voltages[0];", "s->output[1] = voltages[1];"]
    state = {
        "members": [
            "double integral[2];  /* integrals of d e1, d e2 [m s] */",
            "int held[2];  /* the along-, cross-track integrator holds on the next sample */",
            "double output[2];  /* the last voltages [V] */",
        ],
        "reset": [
            "s->integral[0] = 0.0;",
            "s->integral[1] = 0.0;",
            "s->held[0] = 0;",
            "s->held[1] = 0;",
            "s->output[0] = 0.0;",
            "s->output[1] = 0.0;",
        ],
        "applied": [
            "/* the actuator clipped the output: both integrators hold on the next sample */",
            "if (voltages[0] != s->output[0] || voltages[1] != s->output[1]) {",
            "    s->held[0] = 1;",
            "    s->held[1] = 1;",
            "}",
        ],
    }
    if n_points < 1:
        raise ConfigError("controller.preview_times", [], "at least one time ahead [s]")
    return consts, body, state


def _preview_limit(law: Any, n: str, literal: Any) -> list[str]:
    """Statements of PreviewTrackerController.limit_voltages on ``voltages`` (the demand) and
    ``ff`` (the feed-forward): the held flags of the next sample and the voltages within the
    limit. ``saturation="clip"`` clips each wheel; ``"steer"`` keeps the differential voltage
    of a demand beyond the limit where the feed-forward is within the steering margin of it."""
    lim = literal(law.voltage_limit)
    clip = [
        f"s->held[0] = fabs(voltages[0]) >= {lim} || fabs(voltages[1]) >= {lim};",
        "s->held[1] = s->held[0];",
        f"voltages[0] = {n}_clip(voltages[0], -{lim}, {lim});",
        f"voltages[1] = {n}_clip(voltages[1], -{lim}, {lim});",
    ]
    if law.saturation == "clip":
        return clip
    if law.saturation != "steer":
        raise ConfigError("controller.saturation", law.saturation, "one of ('steer', 'clip')")
    margin = literal(law.steering_margin)
    return [
        "/* near the limit (the feed-forward within the steering margin of it) a demand beyond",
        "   it keeps its steering u_d and gives up common mode u_s */",
        f"if ({lim} - (fabs(ff[0]) > fabs(ff[1]) ? fabs(ff[0]) : fabs(ff[1])) < {margin}",
        f"    && (fabs(voltages[0]) > {lim} || fabs(voltages[1]) > {lim})) {{",
        "    double common = 0.5 * (voltages[0] + voltages[1]);",
        "    double differential = 0.5 * (voltages[0] - voltages[1]);",
        f"    double kept = {n}_clip(differential, -{lim}, {lim});",
        f"    double room = {lim} - fabs(kept);",
        f"    double steered = {n}_clip(common, -room, room);",
        "    s->held[0] = fabs(common) >= room;",
        f"    s->held[1] = fabs(differential) >= {lim};",
        "    voltages[0] = steered + kept;",
        "    voltages[1] = steered - kept;",
        "} else {",
        *(f"    {line}" for line in clip),
        "}",
    ]


_LOOKAHEAD = """
/* agvtrack.control.pure_pursuit.lookahead_point on the window (px, py) of {N}_N_WINDOW points */
static void {n}_lookahead(const double *px, const double *py, double x, double y, double big_l,
                          double *tx, double *ty)
{{
    double dist[{N}_N_WINDOW], arc, arc_nearest = 0.0, ax, ay, bx, by, aa, ab, bb_l, disc, sv;
    int i, nearest = 0, j = -1, k = -1;
    for (i = 0; i < {N}_N_WINDOW; ++i) {{
        dist[i] = hypot(px[i] - x, py[i] - y);
        if (dist[i] < dist[nearest]) nearest = i;
    }}
    for (i = nearest + 1; i < {N}_N_WINDOW; ++i) {{
        if (dist[i] >= big_l && dist[i - 1] < big_l) {{
            j = i;
            break;
        }}
    }}
    if (j > 0) {{
        /* the segment p_(j-1) + s (p_j - p_(j-1)) meets the circle at its larger root */
        ax = px[j] - px[j - 1];
        ay = py[j] - py[j - 1];
        bx = px[j - 1] - x;
        by = py[j - 1] - y;
        aa = ax * ax + ay * ay;
        ab = ax * bx + ay * by;
        bb_l = bx * bx + by * by - big_l * big_l;
        disc = ab * ab - aa * bb_l;
        sv = (-ab + sqrt(disc > 0.0 ? disc : 0.0)) / (aa > 0.0 ? aa : 1.0);
        sv = sv < 0.0 ? 0.0 : (sv > 1.0 ? 1.0 : sv);
        *tx = px[j - 1] + sv * ax;
        *ty = py[j - 1] + sv * ay;
        return;
    }}
    /* no crossing: the vertex an arc length L beyond the nearest one, or the window's end */
    arc = 0.0;
    for (i = 1; i < {N}_N_WINDOW; ++i) {{
        arc += hypot(px[i] - px[i - 1], py[i] - py[i - 1]);
        if (i == nearest) arc_nearest = arc;
        if (i > nearest && arc - arc_nearest >= big_l) {{
            k = i;
            break;
        }}
    }}
    if (k < 0) k = {N}_N_WINDOW - 1;
    *tx = px[k];
    *ty = py[k];
}}
"""


def _pure_pursuit(
    controller: Any, n: str, N: str, literal: Any, array: Any, twist: bool = False
) -> tuple[str, list[str], dict[str, list[str]]]:
    """Pure pursuit: the look-ahead on the window of the path, its curvature, then the velocity
    loops and the computed torque (PurePursuitController.step), or with ``twist`` the pursuit
    command ``[v_r + k_along e1, κ v_c]`` (PurePursuitController.twist)."""
    law = controller_law(controller)
    h = float(law.sample_time)
    keys = ("lookahead", "k_along") if twist else (
        "lookahead", "k_along", "kp_speed", "ki_speed", "k_yaw_rate"
    )  # fmt: skip
    gains = {key.upper(): scalar(f"controller.{key}", getattr(law, key)) for key in keys}
    tau = np.asarray(law.window_offsets, float)
    consts = (
        _define_block(N, gains, literal)
        + f"#define {N}_SAMPLE_PERIOD {literal(h)}\n#define {N}_N_WINDOW {tau.size}\n"
    )
    window: list[str]
    if law.reference is None:
        consts += array(f"{n}_tau", tau)
        window = [
            "/* the reference sample extrapolated as an arc (pure_pursuit.arc_window) */",
            "c = cos(reference[2]); sn = sin(reference[2]);",
            f"for (i = 0; i < {N}_N_WINDOW; ++i) {{",
            f"    double u = reference[4] * {n}_tau[i], half = 0.5 * u, dist = reference[3]"
            f" * {n}_tau[i];",
            "    double sinc = u != 0.0 ? sin(u) / u : 1.0;",
            "    double sinc_half = half != 0.0 ? sin(half) / half : 1.0;",
            "    double cosc = half * (sinc_half * sinc_half);",
            "    px[i] = reference[0] + dist * (c * sinc - sn * cosc);",
            "    py[i] = reference[1] + dist * (sn * sinc + c * cosc);",
            "}",
        ]
    else:
        steps = tau / h
        stride = (tau[1] - tau[0]) / h
        if not (
            np.allclose(steps, np.round(steps), atol=1e-9) and abs(stride - round(stride)) < 1e-9
        ):
            raise ConfigError(
                "controller.window",
                list(controller.window),
                "a window whose points fall on the controller's samples (for the path table)",
            )
        first, stride = int(round(steps[0])), int(round(stride))
        duration = float(law.reference.duration)
        n_table = int(round(duration / h)) + int(round(steps[-1])) - first + 1
        times = (first + np.arange(n_table)) * h
        sample = law.reference.sample(times)
        table = np.stack(
            (np.broadcast_to(sample.x, times.shape), np.broadcast_to(sample.y, times.shape)),
            axis=-1,
        )
        consts += (
            f"#define {N}_PATH_SAMPLES {n_table}  /* x, y [m] at t = ({first} + j) * "
            f"{N}_SAMPLE_PERIOD, j = 0 .. {n_table - 1} */\n"
            f"#define {N}_WINDOW_STRIDE {stride}\n"
            f"/* the path it follows: {type(law.reference).__name__}, sampled every "
            f"{h} s from {first * h} s to {(first + n_table - 1) * h} s */\n"
            + array(f"{n}_path", table)
        )
        window = [
            "/* the window of the path table around t = steps * SAMPLE_PERIOD */",
            f"if (s->steps + ({N}_N_WINDOW - 1) * {N}_WINDOW_STRIDE >= {N}_PATH_SAMPLES)"
            " return -1;",
            f"for (i = 0; i < {N}_N_WINDOW; ++i) {{",
            f"    long j = s->steps + i * {N}_WINDOW_STRIDE;",
            f"    px[i] = {n}_path[2 * j];",
            f"    py[i] = {n}_path[2 * j + 1];",
            "}",
        ]
    pursuit = [
        f"{n}_state *s = state_out;",
        "if (state_out != state_in) *state_out = *state_in;",
        f"{n}_frame_errors(measurement, reference, e);",
        *window,
        f"{n}_lookahead(px, py, measurement[0], measurement[1], {N}_LOOKAHEAD, &tx, &ty);",
        "dx = tx - measurement[0];",
        "dy = ty - measurement[1];",
        "c = cos(measurement[2]); sn = sin(measurement[2]);",
        "lateral = -sn * dx + c * dy;",
        "d2 = dx * dx + dy * dy;",
        "kappa = d2 > 0.0 ? 2.0 * lateral / d2 : 0.0;",
        f"v_c = reference[3] + {N}_K_ALONG * e[0];",
        "w_c = kappa * v_c;",
    ]
    if twist:
        body = [
            f"double e[3], px[{N}_N_WINDOW], py[{N}_N_WINDOW], tx, ty, dx, dy, c, sn;",
            "double lateral, d2, kappa, v_c, w_c;",
            "int i;",
            *pursuit,
            "twist[0] = v_c;",
            "twist[1] = w_c;",
            "s->steps += 1;",
        ]
        state = {
            "members": ["long steps;  /* samples since reset (the time, in periods) */"],
            "reset": ["s->steps = 0;"],
            "applied": ["(void)s;", "(void)voltages;  /* a twist law has no integrator */"],
        }
        return consts + _LOOKAHEAD.format(n=n, N=N), body, state
    body = [
        f"double e[3], q[2], a[2], px[{N}_N_WINDOW], py[{N}_N_WINDOW], tx, ty, dx, dy, c, sn;",
        "double lateral, d2, kappa, v_c, w_c, e_v;",
        "int i;",
        *pursuit,
        "e_v = v_c - measurement[3];",
        f"s->increment = {N}_KI_SPEED * {N}_SAMPLE_PERIOD * e_v;",
        "s->integral = s->integral + s->increment;",
        f"a[0] = reference[5] + {N}_KP_SPEED * e_v + s->integral;",
        f"a[1] = reference[6] + {N}_K_YAW_RATE * (w_c - measurement[4]);",
        "q[0] = measurement[3]; q[1] = measurement[4];",
        f"{n}_torque_voltages(q, a, voltages);",
        "s->command[0] = voltages[0];",
        "s->command[1] = voltages[1];",
        "s->steps += 1;",
    ]
    state = {
        "members": [
            "double integral;  /* speed integrator [m/s^2] */",
            "double increment;  /* its last step (undone by anti-windup) */",
            "double command[2];  /* the last voltages before any limit [V] */",
            "long steps;  /* samples since reset (the time, in periods) */",
        ],
        "reset": [
            "s->integral = 0.0;",
            "s->increment = 0.0;",
            "s->command[0] = 0.0;",
            "s->command[1] = 0.0;",
            "s->steps = 0;",
        ],
        "applied": [
            "/* undo the last integrator step where it pushed a clipped voltage further */",
            "int high = voltages[0] < s->command[0] || voltages[1] < s->command[1];",
            "int low = voltages[0] > s->command[0] || voltages[1] > s->command[1];",
            "if ((high && s->increment > 0.0) || (low && s->increment < 0.0)) {",
            "    s->integral = s->integral - s->increment;",
            "    s->increment = 0.0;",
            "}",
        ],
    }
    return consts + _LOOKAHEAD.format(n=n, N=N), body, state


def tracker_parts(
    controller: Any, kind: str, name: str, literal: Any, array: Any, steady_map: Any = None
) -> tuple[str, str, dict[str, list[str]]]:
    """``(constants and helpers, body of NAME_update, state)`` of a position-aware law.

    ``state`` holds the lines of the state struct's ``members``, of ``reset`` and of
    ``applied``. ``literal`` and ``array`` write a C number and a constant array (of
    :mod:`agvtrack.export.c`). With ``steady_map`` (a ``SteadyTwistMap``), the voltage law's
    command goes through it into ``twist`` (``SteadyStateTwist.step``); ``NAME_applied`` then
    does nothing, as the law inside a ``SteadyStateTwist`` does not learn the actuator's clip.
    """
    if steady_map is not None:
        if kind not in STEADY_TWIST_LAWS:
            raise ConfigError(
                "controller.law", kind, f"a law of {list(STEADY_TWIST_LAWS)} (SteadyStateTwist)"
            )
        helpers, body, state = tracker_parts(controller, kind, name, literal, array)
        lines = body.split("\n")  # the last one is "return 0;"
        body = "\n".join(
            [
                "    double voltages[2];  /* the law's command [V], before its steady twist */",
                *lines[:-1],
                f"    {name}_steady_twist(voltages, twist);",
                lines[-1],
            ]
        )
        state = state | {
            "applied": [
                "(void)s;",
                "(void)voltages;  /* the law inside its steady twist is not told the clip */",
            ]
        }
        return helpers + steady_twist_code(steady_map, name, literal), body, state
    N = name.upper()
    state: dict[str, list[str]] = {
        "members": ["int unused;  /* this law keeps no memory (C99 has no empty structs) */"],
        "reset": ["s->unused = 0;"],
        "applied": ["(void)s;", "(void)voltages;  /* no integrator to protect */"],
    }
    if is_twist(controller):
        return _twist_parts(controller, kind, name, literal, array, state)
    if kind == "pure_pursuit":
        consts, body, state = _pure_pursuit(controller, name, N, literal, array)
    elif kind == "nn_preview":
        consts, body, state = _nn_preview(controller, name, N, literal, array)
    elif kind == "kanayama":
        consts, body = _kanayama(controller, name, N, literal)
    elif kind == "lqr":
        consts, body = _lqr(controller, name, N, literal, array)
    else:
        consts, body = _nn_tracker(controller, name, N, literal, array)
    law = controller_law(controller)
    model = model_constants(law.model, "controller")
    limit = law.voltage_limit
    helpers = _define_block(N, model, literal) + consts
    helpers += _TORQUE.format(n=name, N=N)
    if limit is not None or kind == "lqr":
        helpers += _CLIP.format(n=name)
    if limit is not None and kind != "nn_preview":  # the preview law clips in its own body
        lim = literal(limit)
        body += [
            f"voltages[0] = {name}_clip(voltages[0], -{lim}, {lim});",
            f"voltages[1] = {name}_clip(voltages[1], -{lim}, {lim});",
        ]
        if kind == "pure_pursuit":
            body += [
                "if (voltages[0] != s->command[0] || voltages[1] != s->command[1])",
                f"    {name}_applied(s, voltages);",
            ]
    if kind not in ("pure_pursuit", "nn_preview"):
        body.append("if (state_out != state_in) *state_out = *state_in;")
    body.append("return 0;")
    return helpers, "\n".join(f"    {line}" for line in body), state


def _twist_parts(
    controller: Any, kind: str, name: str, literal: Any, array: Any, state: dict[str, list[str]]
) -> tuple[str, str, dict[str, list[str]]]:
    """:func:`tracker_parts` of a twist-output law: ``twist[2] = v [m/s], ω [rad/s]`` as its
    ``step`` returns them, unclipped (the base's wheel loop acts below it); no model constants,
    no computed torque."""
    N = name.upper()
    if kind not in TWIST_LAWS:
        raise ConfigError("controller.output", "twist", f"a law of {list(TWIST_LAWS)}")
    if kind == "pure_pursuit":
        consts, body, state = _pure_pursuit(controller, name, N, literal, array, twist=True)
    elif kind == "lqr":
        consts, body = _lqr(controller, name, N, literal, array, twist=True)
        consts = _CLIP.format(n=name) + consts
    else:
        consts, body = _kanayama_twist(controller, name, N, literal)
    if kind != "pure_pursuit":
        body.append("if (state_out != state_in) *state_out = *state_in;")
    body.append("return 0;")
    helpers = consts + _FRAME_ERRORS.format(n=name)
    return helpers, "\n".join(f"    {line}" for line in body), state
