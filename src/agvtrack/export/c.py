"""Dependency-free C99 export of networks and of every controller with a fixed law.

:func:`to_c` writes ``NAME.h`` and ``NAME.c`` (only ``<math.h>`` and ``<string.h>`` are used),
in ``double`` or, with ``precision="float32"``, in ``float`` throughout.

Every controller (two-loop PID, FOPID and neural; Kanayama, LQR, pure pursuit and the neural
trackers, written by :mod:`agvtrack.export._tracker_c`) shares one entry point, with its state
explicit (the preview tracker's takes ``const double *preview``, the reference ahead, after
``reference``), and a manifest ``NAME.agvtrack-c.json`` that :func:`agvtrack.export.load_c` reads::

    int NAME_update(const double *measurement,   /* x, y, theta, v, omega */
                    const double *reference,     /* x_r, y_r, theta_r, v_r, omega_r, dv_r, dw_r */
                    const NAME_state *state_in, double *voltages, NAME_state *state_out);

with ``NAME_reset``, ``NAME_applied`` (anti-windup after an actuator's clip) and
``NAME_state_size``. The two-loop controllers also keep the step function below.

Networks
    ``void NAME(const double *x, double *y)``: one sample, ``x`` of ``NAME_N_INPUTS`` values in
    original units, ``y`` of ``NAME_N_OUTPUTS`` values in original units, processing
    (``removeconstantrows``, ``mapminmax``) included, exactly as ``net(x)``.
Controllers (:class:`~agvtrack.control.pid.PIDController`,
:class:`~agvtrack.control.fopid.FOPIDController`,
:class:`~agvtrack.control.neural.NeuralController`, or any
:class:`~agvtrack.control.base.TwoLoopController` of PID, FOPID and neural channels)
    A step function with explicit state, called every ``NAME_SAMPLE_TIME`` seconds::

        NAME_state s;
        NAME_reset(&s);
        double in[4] = {theta_ref, theta, v_ref, v}, out[2];   /* rad, rad, m/s, m/s */
        if (NAME_step(&s, in, out) != 0) { /* GL history full (see below) */ }
        /* out = {E_R, E_L} [V] */
        NAME_applied(&s, applied);  /* optional: voltages after an actuator limit */

    ``NAME_step`` computes the wrapped heading error and the speed error, runs both channels,
    mixes them (``"paper"`` or ``"mixer"`` topology), clips to the controller's
    ``voltage_limit`` and feeds the clipped voltages back for anti-windup, as
    :meth:`agvtrack.control.base.TwoLoopController.step` does. ``NAME_applied`` is
    :meth:`~agvtrack.control.base.TwoLoopController.applied`: call it when an actuator clipped
    the voltages further.

The arithmetic follows the Python code operation by operation (same formulas, same order of
the scalar operations, the fractional operators in the same state-space form), so the outputs
agree with Python to round-off (the only differences are the summation order inside dot
products and the last bit of ``tanh``/``sin``/``cos``/``atan2``). Constants are written with
``%.17g``, which round-trips every double exactly.

Fractional operators of a FOPID channel (and of the ``"fopid"`` features of a neural channel)
are exported as the channel runs them: Oustaloup or refined filters in the state-space form of
:class:`agvtrack.fractional.SOSFilter` (state of ``2 × sections`` numbers), or the
Grünwald–Letnikov sum. A GL operator with a short memory of ``L`` samples keeps a ring buffer of
``2L`` numbers. With full memory the history grows without bound, so the C code keeps a fixed
``gl_samples`` history; ``NAME_step`` returns ``-1`` (and leaves the outputs unwritten) once it
is full.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agvtrack.errors import ConfigError
from agvtrack.export._adapters import (
    channel_law,
    deployed_law,
    is_twist,
    scalar,
    sos_state_space,
    steady_twist_parts,
)
from agvtrack.export._files import C_BANNER, check_destination, write_export
from agvtrack.export._network import NetworkDescription, ProcessStep, describe
from agvtrack.nn import MLP

__all__ = [
    "MANIFEST_KIND",
    "MANIFEST_SUFFIX",
    "PRECISIONS",
    "c_literal",
    "single_precision",
    "to_c",
]

#: Arithmetic of the generated code.
PRECISIONS = ("float64", "float32")
#: ``NAME.agvtrack-c.json`` beside a controller's C files describes its interface (read by
#: :func:`agvtrack.export.load_c`).
MANIFEST_SUFFIX = ".agvtrack-c.json"
MANIFEST_KIND = "c_controller_export"

_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary main".split()
    # names of the C library that the generated files (or a program using them) see
    + "abs atan atan2 ceil cos cosh exp fabs floor fmod log log10 memcpy memset pow printf "
    "scanf sin sinh sqrt tan tanh".split()
)
_LOOPS = ("heading", "speed")


def c_literal(value: float) -> str:
    """A C double literal of ``value`` with ``%.17g`` (round-trips exactly)."""
    v = float(value)
    if not np.isfinite(v):
        raise ConfigError("export.c", v, "finite coefficients")
    text = format(v, ".17g")
    if not any(ch in text for ch in ".e"):
        text += ".0"
    return text


def _array(name: str, values: Any, ctype: str = "double") -> str:
    arr = np.asarray(values).reshape(-1)
    if ctype == "int":
        body = ", ".join(str(int(v)) for v in arr)
    else:
        body = ", ".join(c_literal(v) for v in arr)
    lines, line = [], "    "
    for item in body.split(", "):
        if len(line) + len(item) > 96:
            lines.append(line.rstrip())
            line = "    "
        line += item + ", "
    lines.append(line.rstrip().rstrip(","))
    return f"static const {ctype} {name}[{arr.size}] = {{\n" + "\n".join(lines) + "\n};\n"


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _C_IDENTIFIER.fullmatch(name) or name in _C_KEYWORDS:
        raise ConfigError(
            "name", name, "a C identifier ([A-Za-z_][A-Za-z0-9_]*, not a keyword or C library name)"
        )
    return name


def _processing_code(
    step: ProcessStep, prefix: str, source: str, target: str, *, reverse: bool
) -> tuple[list[str], list[str]]:
    """C constants and statements of one processing step from ``source`` into ``target``.

    Inputs apply a step (``removeconstantrows`` keeps rows, ``mapminmax`` maps to
    ``[ymin, ymax]``); outputs apply it in ``reverse`` (rows put back with their constant
    values, the map inverted), as :mod:`agvtrack.nn.preprocessing` does.
    """
    if step.name == "removeconstantrows":
        consts = [_array(f"{prefix}_keep", step.keep, "int")]
        if not reverse:
            line = f"{target}[k] = {source}[{prefix}_keep[k]];"
            return consts, [f"    for (k = 0; k < {step.yrows}; ++k) {line}"]
        body = [f"    for (k = 0; k < {step.yrows}; ++k) {target}[{prefix}_keep[k]] = {source}[k];"]
        if step.remove.size:
            consts.append(_array(f"{prefix}_remove", step.remove, "int"))
            consts.append(_array(f"{prefix}_value", step.value))
            body.append(
                f"    for (k = 0; k < {step.remove.size}; ++k) "
                f"{target}[{prefix}_remove[k]] = {prefix}_value[k];"
            )
        return consts, body
    consts = [_array(f"{prefix}_xoffset", step.xoffset), _array(f"{prefix}_gain", step.gain)]
    ymin = c_literal(step.ymin)
    if not reverse:
        line = (
            f"    for (k = 0; k < {step.yrows}; ++k) "
            f"{target}[k] = ({source}[k] - {prefix}_xoffset[k]) * {prefix}_gain[k] + {ymin};"
        )
    else:
        line = (
            f"    for (k = 0; k < {step.xrows}; ++k) {target}[k] = ({source}[k] - {ymin})"
            f" / {prefix}_gain[k] + {prefix}_xoffset[k];"
        )
    return consts, [line]


# --------------------------------------------------------------------------- networks
def _network_code(desc: NetworkDescription, fname: str, static: bool) -> str:
    """Constants and the function ``fname(const double *x, double *y)`` of a network."""
    consts: list[str] = []
    body: list[str] = []
    buffers: list[tuple[str, int]] = []
    cur, width, count = "x", desc.n_inputs, 0

    def new_buffer(size: int) -> str:
        nonlocal count
        count += 1
        buffers.append((f"t{count}", size))
        return f"t{count}"

    for i, s in enumerate(desc.input_steps, start=1):
        out = new_buffer(s.yrows)
        step_consts, step_body = _processing_code(s, f"{fname}_in{i}", cur, out, reverse=False)
        consts += step_consts
        body += step_body
        cur, width = out, s.yrows
    transfer_expr = {
        "tansig": "tanh(n)",
        "logsig": "0.5 * (1.0 + tanh(0.5 * n))",
        "poslin": "(n < 0.0 ? 0.0 : n)",
        "purelin": "n",
    }
    for i, layer in enumerate(desc.layers, start=1):
        n_out, n_in = layer.weight.shape
        if n_in != width:
            raise ConfigError(f"net.layer[{i}]", f"{n_in} inputs", f"{width} (the previous size)")
        consts.append(_array(f"{fname}_w{i}", layer.weight))  # row-major (out, in)
        consts.append(_array(f"{fname}_b{i}", layer.bias))
        out = new_buffer(n_out)
        body += [
            f"    for (k = 0; k < {n_out}; ++k) {{  /* layer {i}: {layer.transfer} */",
            "        double n = 0.0;",
            f"        for (j = 0; j < {n_in}; ++j) n += {cur}[j] * {fname}_w{i}[k * {n_in} + j];",
            f"        n = n + {fname}_b{i}[k];",
            f"        {out}[k] = {transfer_expr[layer.transfer]};",
            "    }",
        ]
        cur, width = out, n_out
    for i, s in reversed(list(enumerate(desc.output_steps, start=1))):
        out = new_buffer(s.xrows)
        step_consts, step_body = _processing_code(s, f"{fname}_out{i}", cur, out, reverse=True)
        consts += step_consts
        body += step_body
        cur, width = out, s.xrows
    body.append(f"    for (k = 0; k < {desc.n_outputs}; ++k) y[k] = {cur}[k];")
    decl = "    " + "\n    ".join(f"double {b}[{n}];" for b, n in buffers)
    storage = "static " if static else ""
    return (
        "".join(consts)
        + f"\n{storage}void {fname}(const double *x, double *y)\n{{\n"
        + decl
        + "\n    int k, j;\n"
        + "\n".join(body)
        + "\n}\n"
    )


def _network_files(net: MLP, name: str) -> tuple[str, str]:
    desc = describe(net)
    guard = f"{name.upper()}_H"
    header = (
        f"{C_BANNER} from an agvtrack.nn.MLP {list(net.layer_sizes)}, transfer "
        f"{'/'.join(net.transfer)}; do not edit. */\n"
        f"#ifndef {guard}\n#define {guard}\n\n"
        f"#define {name.upper()}_N_INPUTS {desc.n_inputs}\n"
        f"#define {name.upper()}_N_OUTPUTS {desc.n_outputs}\n\n"
        f"/* y = net(x) for one sample, original units, processing included. */\n"
        f"void {name}(const double *x, double *y);\n\n#endif\n"
    )
    source = (
        f"{C_BANNER}; the network of {name}.h. */\n"
        f'#include <math.h>\n\n#include "{name}.h"\n\n' + _network_code(desc, name, static=False)
    )
    return header, source


# --------------------------------------------------------------------------- controller parts
@dataclass
class _Part:
    """C fragments of one piece of controller state (an operator, a channel)."""

    consts: list[str] = field(default_factory=list)
    state: list[str] = field(default_factory=list)
    reset: list[str] = field(default_factory=list)
    step: list[str] = field(default_factory=list)

    def add(self, other: _Part) -> None:
        self.consts += other.consts
        self.state += other.state
        self.reset += other.reset
        self.step += other.step

    def add_history(self, buffer: str, size: int, comment: str, counter: str) -> None:
        """State member ``double buffer[size]`` of past samples and its sample counter, both
        zeroed by reset."""
        self.state += [f"double {buffer}[{size}];  /* {comment} */", f"long {counter};"]
        self.reset += [f"memset(s->{buffer}, 0, sizeof s->{buffer});", f"s->{counter} = 0;"]


def _operator_part(
    op: Any, prefix: str, name: str, x: str, y: str, gl_samples: int | None
) -> _Part:
    """C code computing ``y = op(x)`` for one sample (state member names start ``prefix``)."""
    from agvtrack.fractional import GLStream, SOSFilter

    part = _Part()
    if op is None:  # the identity of an order-0 path
        part.step.append(f"{y} = {x};")
        return part
    if isinstance(op, SOSFilter):
        a, b, c, d = sos_state_space(op)
        m = a.shape[0]
        part.consts += [
            _array(f"{name}_{prefix}_A", a),
            _array(f"{name}_{prefix}_B", b),
            _array(f"{name}_{prefix}_C", c),
        ]
        part.state.append(f"double {prefix}_x[{m}];  /* filter state */")
        part.reset.append(f"memset(s->{prefix}_x, 0, sizeof s->{prefix}_x);")
        part.step.append(
            f"{y} = {name}_ss_step({m}, {name}_{prefix}_A, {name}_{prefix}_B, "
            f"{name}_{prefix}_C, {c_literal(d)}, s->{prefix}_x, {x});"
        )
        return part
    if isinstance(op, GLStream):
        if np.ndim(op.alpha) != 0:
            raise ConfigError("export.c", "per-member GL orders", "one order shared by the batch")
        if op.memory is not None:
            size = int(op.memory)
            w_rev = op.weights(size)[::-1]
            part.consts.append(_array(f"{name}_{prefix}_w_rev", w_rev))
            part.add_history(
                f"{prefix}_buffer", 2 * size, f"last {size} samples, twice", f"{prefix}_steps"
            )
            part.step.append(
                f"{y} = {name}_gl_short({size}, {name}_{prefix}_w_rev, s->{prefix}_buffer, "
                f"&s->{prefix}_steps, {x});"
            )
            return part
        if gl_samples is None:
            raise ConfigError(
                "gl_samples",
                None,
                "a history length in samples (>= 1) for a full-memory GL operator "
                "(or build the FOPID with gl_memory)",
            )
        w = op.weights(gl_samples)
        part.consts.append(_array(f"{name}_{prefix}_w", w))
        part.add_history(
            f"{prefix}_history", gl_samples, f"full memory, {gl_samples} samples", f"{prefix}_steps"
        )
        part.step += [
            f"if (s->{prefix}_steps >= {gl_samples}) return -1;",
            f"{y} = {name}_gl_full({name}_{prefix}_w, s->{prefix}_history, "
            f"&s->{prefix}_steps, {x});",
        ]
        return part
    raise ConfigError("export.c", type(op).__name__, "an Oustaloup/refined filter or a GL operator")


def _law_consts(name: str, loop: str, law: Any, field_name: str) -> str:
    """The constant ``NAME_law`` struct of one loop's :class:`PIDLaw` (scalar parameters)."""
    dt = float(law.sample_time)
    limits = law.output_limits
    lo, hi = limits if limits is not None else (0.0, 0.0)
    mode = {"none": 0, "clamp": 1, "back_calculation": 2}[law.anti_windup]
    # back-calculation factor dt / T_t (0 for the other modes)
    aw_gain = 0.0
    if law.anti_windup == "back_calculation":
        aw_gain = scalar(f"{field_name}.tracking_time", dt / np.asarray(law.tracking_time))
    values = [
        scalar(f"{field_name}.{key}", getattr(law, key))
        for key in ("kp", "ki", "kd", "derivative_filter")
    ]
    kp, ki, kd, tau = (c_literal(v) for v in values)
    return (
        f"static const {name}_law {name}_{loop}_law = {{\n"
        f"    {kp}, {ki}, {kd},\n"
        f"    {tau}, {c_literal(lo)}, {c_literal(hi)},\n"
        f"    {c_literal(aw_gain)}, {int(limits is not None)}, {mode}\n}};\n"
    )


def _channel_part(
    channel: Any, loop: str, name: str, dt: float, gl_samples: int | None
) -> tuple[_Part, bool]:
    """C fragments of one loop; returns the part and whether it takes anti-windup feedback."""
    from agvtrack.control.base import CHANNEL_MLP, CHANNEL_PID, compiled_law_of

    field_name = f"controller.{loop}"
    part = _Part()
    e, u = f"e_{loop}", f"u_{loop}"
    kind = compiled_law_of(channel)
    if kind == CHANNEL_PID:
        law = channel_law(channel, field_name, dt)
        part.consts.append(_law_consts(name, loop, law, field_name))
        part.state.append(f"{name}_law_state {loop};")
        part.reset.append(f"{name}_law_reset(&s->{loop});")
        op_i, op_d = law.integral_operator, law.derivative_operator
        if op_i is not None or op_d is not None:
            part.add(_operator_part(op_i, f"{loop}_op_i", name, e, f"g_i_{loop}", gl_samples))
            part.add(_operator_part(op_d, f"{loop}_op_d", name, e, f"g_d_{loop}", gl_samples))
            part.step.append(
                f"{u} = {name}_advance(&{name}_{loop}_law, &s->{loop}, {e}, "
                f"g_i_{loop}, g_d_{loop});"
            )
        else:
            part.step.append(
                f"{u} = {name}_advance(&{name}_{loop}_law, &s->{loop}, {e}, {e}, {e});"
            )
        return part, True
    if kind == CHANNEL_MLP:
        if channel.params is not None:
            raise ConfigError(
                f"{field_name}.params", "per-member weights", "the network's own weights"
            )
        part.consts.append(_network_code(describe(channel.net), f"{name}_{loop}_net", static=True))
        features_law = channel_law(channel.features, f"{field_name}.features", dt)
        if features_law is not None:
            tau = scalar(f"{field_name}.features.derivative_filter", features_law.derivative_filter)
            op_i, op_d = features_law.integral_operator, features_law.derivative_operator
            part.state.append(f"{name}_law_state {loop};  /* integral and derivative features */")
            part.reset.append(f"{name}_law_reset(&s->{loop});")
            part.add(_operator_part(op_i, f"{loop}_op_i", name, e, f"g_i_{loop}", gl_samples))
            part.add(_operator_part(op_d, f"{loop}_op_d", name, e, f"g_d_{loop}", gl_samples))
            part.step += [
                f"{name}_terms({c_literal(tau)}, &s->{loop}, g_i_{loop}, g_d_{loop});",
                f"f_{loop}[0] = {e};",
                f"f_{loop}[1] = s->{loop}.integral;",
                f"f_{loop}[2] = s->{loop}.derivative;",
            ]
        else:
            part.state.append(f"double {loop}_delays[3];  /* e(k), e(k-1), e(k-2) */")
            part.reset.append(f"memset(s->{loop}_delays, 0, sizeof s->{loop}_delays);")
            part.step += [
                f"s->{loop}_delays[2] = s->{loop}_delays[1];",
                f"s->{loop}_delays[1] = s->{loop}_delays[0];",
                f"s->{loop}_delays[0] = {e};",
                f"memcpy(f_{loop}, s->{loop}_delays, sizeof f_{loop});",
            ]
        part.step.append(f"{name}_{loop}_net(f_{loop}, &{u});")
        return part, False
    raise ConfigError(
        field_name, type(channel).__name__, "a PIDChannel, FOPIDChannel or NeuralChannel"
    )


_CLIP = """
/* numpy.clip for one number */
static double {n}_clip(double x, double lo, double hi)
{{
    return x < lo ? lo : (x > hi ? hi : x);
}}
"""

_LAW_RESET = """
static void {n}_law_reset({n}_law_state *s)
{{
    memset(s, 0, sizeof *s);
    s->first = 1;
}}
"""

_LAW = """
/* agvtrack.control.pid.PIDChannel._advance: backward-Euler PID, filtered derivative, anti-windup */
static double {n}_advance(const {n}_law *p, {n}_law_state *s, double e, double integrand,
                          double dinput)
{{
    double pterm, di, u_unsat, u;
    if (s->first) {{
        s->prev_input = dinput;
        s->first = 0;
    }}
    pterm = p->kp * e;
    s->derivative = (p->tau * s->derivative + p->kd * (dinput - s->prev_input)) /
                    (p->tau + {N}_SAMPLE_TIME);
    s->prev_input = dinput;
    di = p->ki * {N}_SAMPLE_TIME * integrand;
    u_unsat = pterm + s->integral + di + s->derivative;
    u = u_unsat;
    if (p->limited) {{
        u = {n}_clip(u_unsat, p->lo, p->hi);
        if (p->anti_windup == 1) {{
            if ((u_unsat > p->hi && di > 0.0) || (u_unsat < p->lo && di < 0.0)) di = 0.0;
            u = {n}_clip(pterm + s->integral + di + s->derivative, p->lo, p->hi);
        }}
    }}
    s->integral = s->integral + di;
    if (p->anti_windup == 2) s->integral = s->integral + p->aw_gain * (u - u_unsat);
    s->last_unsat = u_unsat;
    s->last_output = u;
    s->last_di = di;
    return u;
}}

/* PIDChannel.feedback: the output actually applied after the last step */
static void {n}_feedback(const {n}_law *p, {n}_law_state *s, double applied)
{{
    double gap, tol;
    if (s->first) return;
    gap = applied - s->last_output;
    tol = 1e-12 * (1.0 + fabs(s->last_output));
    if (p->anti_windup == 1) {{
        if ((gap < -tol && s->last_di > 0.0) || (gap > tol && s->last_di < 0.0)) {{
            s->integral = s->integral - s->last_di;
            s->last_di = 0.0;
        }}
    }} else if (p->anti_windup == 2) {{
        s->integral = s->integral + p->aw_gain * gap;
    }}
    s->last_output = applied;
}}
"""

_TERMS = """
/* agvtrack.control.fopid.FOPIDChannel.terms: integral and filtered derivative, unit gains */
static void {n}_terms(double tau, {n}_law_state *s, double g_i, double g_d)
{{
    if (s->first) {{
        s->prev_input = g_d;
        s->first = 0;
    }}
    s->derivative = (tau * s->derivative + (g_d - s->prev_input)) / (tau + {N}_SAMPLE_TIME);
    s->prev_input = g_d;
    s->integral = s->integral + {N}_SAMPLE_TIME * g_i;
}}
"""

_SS = """
/* agvtrack.fractional.SOSFilter.step: y = C.x + D u, x <- A x + B u (A row-major m x m) */
static double {n}_ss_step(int m, const double *a, const double *b, const double *c, double d,
                          double *x, double u)
{{
    double next[{N}_MAX_FILTER_STATES];
    double y = 0.0;
    int i, j;
    for (j = 0; j < m; ++j) y += x[j] * c[j];
    y = y + d * u;
    for (i = 0; i < m; ++i) {{
        double acc = 0.0;
        for (j = 0; j < m; ++j) acc += x[j] * a[i * m + j];
        next[i] = acc + u * b[i];
    }}
    memcpy(x, next, (size_t)m * sizeof *x);
    return y;
}}
"""

_GL_SHORT = """
/* agvtrack.fractional.GLStream.step, memory of size samples (ring buffer, each sample twice) */
static double {n}_gl_short(int size, const double *w_rev, double *buffer, long *steps, double u)
{{
    int p = (int)(*steps % size), j;
    double y = 0.0;
    buffer[p] = u;
    buffer[p + size] = u;
    for (j = 0; j < size; ++j) y += buffer[p + 1 + j] * w_rev[j];
    *steps += 1;
    return y;
}}
"""

_GL_FULL = """
/* agvtrack.fractional.GLStream.step with full memory: y_m = sum_i u_i w_(m-i) */
static double {n}_gl_full(const double *w, double *history, long *steps, double u)
{{
    long m = *steps, i;
    double y = 0.0;
    history[m] = u;
    for (i = 0; i <= m; ++i) y += history[i] * w[m - i];
    *steps = m + 1;
    return y;
}}
"""


def _controller_files(controller: Any, name: str, gl_samples: int | None) -> tuple[str, str]:
    from agvtrack.control.base import TwoLoopController
    from agvtrack.control.neural import OnlineNeuralController

    if isinstance(controller, OnlineNeuralController):
        raise ConfigError(
            "controller",
            "OnlineNeuralController",
            "a controller with fixed weights (export its networks, or a NeuralController "
            "built from them; online adaptation is not exported)",
        )
    if not isinstance(controller, TwoLoopController):
        raise ConfigError(
            "controller",
            type(controller).__name__,
            "an MLP or a TwoLoopController (PID, FOPID, neural), a Kanayama, LQR, pure pursuit, "
            "neural tracker or preview tracker controller",
        )
    dt = float(controller.sample_time)
    N = name.upper()
    parts: dict[str, _Part] = {}
    takes_feedback: dict[str, bool] = {}
    for loop in _LOOPS:
        parts[loop], takes_feedback[loop] = _channel_part(
            getattr(controller, loop), loop, name, dt, gl_samples
        )
    code = "\n".join(sum((p.step for p in parts.values()), []))
    uses_law = any("_advance(" in line for p in parts.values() for line in p.step)
    uses_terms = any("_terms(" in line for p in parts.values() for line in p.step)
    uses_ss = "_ss_step(" in code
    max_states = max(
        [
            int(re.search(r"\[(\d+)\]", s).group(1))
            for p in parts.values()
            for s in p.state
            if "_x[" in s
        ]
        or [1]
    )
    limit = controller.voltage_limit
    topology = controller.topology

    header = _controller_header(controller, name, parts, max_states)
    # ---------------- source
    fmt = {"n": name, "N": N}
    pieces = [
        f"{C_BANNER}; the controller of {name}.h. */\n#include <math.h>\n#include <string.h>\n\n"
        f'#include "{name}.h"\n',
        f"""
typedef struct {{
    double kp, ki, kd, tau, lo, hi, aw_gain;
    int limited, anti_windup; /* anti_windup: 0 none, 1 clamp, 2 back-calculation */
}} {name}_law;
""",
    ]
    if limit is not None or uses_law:
        pieces.append(_CLIP.format(**fmt))
    if uses_law or uses_terms:
        pieces.append(_LAW_RESET.format(**fmt))
    if uses_law:
        pieces.append(_LAW.format(**fmt))
    if uses_terms:
        pieces.append(_TERMS.format(**fmt))
    if uses_ss:
        pieces.append(_SS.format(**fmt))
    if "_gl_short(" in code:
        pieces.append(_GL_SHORT.format(**fmt))
    if "_gl_full(" in code:
        pieces.append(_GL_FULL.format(**fmt))
    pieces.append("\n" + "".join(c for p in parts.values() for c in p.consts))
    reset_lines = "\n".join(f"    {r}" for p in parts.values() for r in p.reset)
    pieces.append(f"\nvoid {name}_reset({name}_state *s)\n{{\n{reset_lines}\n}}\n")
    pieces.append(_applied_source(name, topology, takes_feedback))
    pieces.append(_step_source(name, parts, topology, limit))
    pieces.append(_TWO_LOOP_UPDATE.format(n=name, pad=" " * (len(name) + 12)))
    return header, "".join(p for p in pieces if p)


_UNIFORM = """
/* The interface every exported controller shares:
   measurement[{N}_N_MEASUREMENT] = x [m], y [m], theta [rad], v [m/s], omega [rad/s];
   reference[{N}_N_REFERENCE] = x_r [m], y_r [m], theta_r [rad], v_r [m/s], omega_r [rad/s],
   dv_r [m/s^2], domega_r [rad/s^2] at the same instant; voltages[2] = E_R, E_L [V].
   One sample from state_in to state_out (the two may be the same object); returns 0, or -1
   when the law cannot continue (outputs not written). */
#define {N}_N_MEASUREMENT 5
#define {N}_N_REFERENCE 7
int {n}_update(const double *measurement, const double *reference, const {n}_state *state_in,
{pad}double *voltages, {n}_state *state_out);

/* sizeof({n}_state) [bytes], for callers that hold the state as raw memory. */
unsigned long {n}_state_size(void);
"""

_TWO_LOOP_UPDATE = """
int {n}_update(const double *measurement, const double *reference, const {n}_state *state_in,
{pad}double *voltages, {n}_state *state_out)
{{
    double inputs[4];
    if (state_out != state_in) *state_out = *state_in;
    inputs[0] = reference[2];
    inputs[1] = measurement[2];
    inputs[2] = reference[3];
    inputs[3] = measurement[3];
    return {n}_step(state_out, inputs, voltages);
}}

unsigned long {n}_state_size(void)
{{
    return (unsigned long)sizeof({n}_state);
}}
"""


_PREVIEW_UPDATE = """
/* The interface of a law that sees the reference ahead: measurement[{N}_N_MEASUREMENT] and
   reference[{N}_N_REFERENCE] as every exported controller's (x, y, theta, v, omega; x_r, y_r,
   theta_r, v_r, omega_r, dv_r, domega_r), preview[4 * {N}_N_PREVIEW] = x [m], y [m], v [m/s],
   omega [rad/s] of the reference at {n}_preview_times[k] [s] after this sample, point after
   point (NULL: the arc the reference sample extrapolates); voltages[2] = E_R, E_L [V].
   One sample from state_in to state_out (the two may be the same object); returns 0. */
#define {N}_N_MEASUREMENT 5
#define {N}_N_REFERENCE 7
int {n}_update(const double *measurement, const double *reference, const double *preview,
{pad}const {n}_state *state_in, double *voltages, {n}_state *state_out);

/* sizeof({n}_state) [bytes], for callers that hold the state as raw memory. */
unsigned long {n}_state_size(void);
"""


def _uniform_prototypes(name: str, preview: bool = False, twist: bool = False) -> str:
    template = _PREVIEW_UPDATE if preview else _UNIFORM
    text = template.format(n=name, N=name.upper(), pad=" " * (len(name) + 12))
    if twist:
        text = text.replace("voltages[2] = E_R, E_L [V]", "twist[2] = v [m/s], omega [rad/s]")
        text = text.replace("double *voltages,", "double *twist,")
    return text


def _tracker_files(controller: Any, kind: str, name: str) -> tuple[str, str]:
    """Header and source of a position-aware law (Kanayama, LQR, pure pursuit, the tracker)."""
    from agvtrack.export._tracker_c import PREVIEW_LAWS, tracker_parts

    N = name.upper()
    steady = steady_twist_parts(controller)
    law, steady_map = (controller, None) if steady is None else steady
    helpers, body, state = tracker_parts(law, kind, name, c_literal, _array, steady_map)
    preview = kind in PREVIEW_LAWS
    twist = is_twist(controller)
    output = "twist" if twist else "voltages"
    outputs_text = "v [m/s], omega [rad/s]: a body twist" if twist else "E_R [V], E_L [V]"
    points = (
        f"#define {N}_N_PREVIEW {len(_preview_times(law, kind))}"
        "  /* points of the reference ahead, 4 numbers each */\n"
        if preview
        else ""
    )
    dt = float(controller.sample_time)
    members = "\n".join(f"    {line}" for line in state["members"])
    reset = "\n".join(f"    {line}" for line in state["reset"])
    applied = "\n".join(f"    {line}" for line in state["applied"])
    kind_name = type(controller).__name__
    header = f"""{C_BANNER} from agvtrack.control.{kind_name} "{controller.name}"; do not edit. */
#ifndef {N}_H
#define {N}_H

#define {N}_SAMPLE_TIME {c_literal(dt)}  /* [s]: call {name}_update at this period */
#define {N}_N_OUTPUTS 2  /* {outputs_text} */
{points}
typedef struct {{
{members}
}} {name}_state;

/* Set the state to its start value. */
void {name}_reset({name}_state *s);

/* The voltages an actuator actually applied after the last update (anti-windup). */
void {name}_applied({name}_state *s, const double *voltages);
{_uniform_prototypes(name, preview, twist)}
#endif
"""
    pad = " " * (len(name) + 12)
    prototype = (
        f"int {name}_update(const double *measurement, const double *reference, "
        f"const {name}_state *state_in,\n{pad}double *{output}, {name}_state *state_out)"
    )
    if preview:
        prototype = (
            f"int {name}_update(const double *measurement, const double *reference, "
            f"const double *preview,\n{pad}const {name}_state *state_in, double *{output}, "
            f"{name}_state *state_out)"
        )
    source = (
        f"{C_BANNER}; the controller of {name}.h. */\n#include <math.h>\n\n"
        f'#include "{name}.h"\n\n'
        + helpers
        + f"""
void {name}_reset({name}_state *s)
{{
{reset}
}}

void {name}_applied({name}_state *s, const double *voltages)
{{
{applied}
}}

{prototype}
{{
{body}
}}

unsigned long {name}_state_size(void)
{{
    return (unsigned long)sizeof({name}_state);
}}
"""
    )
    return header, source


_MATH_FUNCTIONS = (
    "acosh", "asin", "asinh", "atan2", "cbrt", "copysign", "cos", "cosh", "exp", "fabs",
    "hypot", "sin", "sinh", "sqrt", "tanh",
)  # fmt: skip
_DOUBLE_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:e[+-]?\d+)?|\d+e[+-]?\d+)(?![\w.])")


def single_precision(text: str) -> str:
    """The float32 variant of generated C: ``float`` for ``double``, ``f`` literals and the
    ``float`` functions of ``<math.h>`` (``sinf``, ``tanhf``, ...)."""
    text = re.sub(r"\bdouble\b", "float", text)
    text = re.sub(r"\b(" + "|".join(_MATH_FUNCTIONS) + r")\(", r"\1f(", text)
    return _DOUBLE_LITERAL.sub(r"\1f", text)


def _controller_header(controller: Any, name: str, parts: dict, max_states: int) -> str:
    """The header ``<name>.h`` of a two-loop controller: constants, state type, prototypes."""
    N = name.upper()
    dt = float(controller.sample_time)
    state_lines = "\n".join(f"    {s}" for p in parts.values() for s in p.state)
    kind = type(controller).__name__
    return f"""{C_BANNER} from agvtrack.control.{kind} "{controller.name}"; do not edit. */
#ifndef {N}_H
#define {N}_H

#define {N}_SAMPLE_TIME {c_literal(dt)}  /* [s]: call {name}_step at this period */
#define {N}_N_INPUTS 4   /* theta_ref [rad], theta [rad], v_ref [m/s], v [m/s] */
#define {N}_N_OUTPUTS 2  /* E_R [V], E_L [V] */
#define {N}_MAX_FILTER_STATES {max_states}

/* Integrator, derivative-filter and previous-input memory of one loop. */
typedef struct {{
    double integral, derivative, prev_input, last_unsat, last_output, last_di;
    int first;
}} {name}_law_state;

typedef struct {{
{state_lines}
}} {name}_state;

/* Clear all memories (TwoLoopController.reset). */
void {name}_reset({name}_state *s);

/* One sample: inputs[4] = theta_ref, theta, v_ref, v; outputs[2] = E_R, E_L.
   Returns 0, or -1 when a full-memory GL history is exhausted (outputs not written). */
int {name}_step({name}_state *s, const double *inputs, double *outputs);

/* The voltages an actuator actually applied after the last step (anti-windup). */
void {name}_applied({name}_state *s, const double *voltages);
{_uniform_prototypes(name)}
#endif
"""


def _applied_source(name: str, topology: str, takes_feedback: dict[str, bool]) -> str:
    """``<name>_applied``: the actuator's voltages back to the loops' anti-windup."""
    # unmix, then feed each loop that has integral action
    if topology == "paper":
        unmix = ["a_heading = voltages[0];", "a_speed = voltages[1];"]
    else:
        unmix = [
            "a_heading = 0.5 * (voltages[0] - voltages[1]);",
            "a_speed = 0.5 * (voltages[0] + voltages[1]);",
        ]
    feed = [
        f"{name}_feedback(&{name}_{loop}_law, &s->{loop}, a_{loop});"
        for loop in _LOOPS
        if takes_feedback[loop]
    ]
    if feed:
        applied_body = "    double a_heading, a_speed;\n" + "".join(
            f"    {line}\n" for line in unmix + feed
        )
    else:
        applied_body = (
            "    (void)s;\n    (void)voltages;  /* neural channels: nothing to protect */\n"
        )
    return f"\nvoid {name}_applied({name}_state *s, const double *voltages)\n{{\n{applied_body}}}\n"


def _step_source(name: str, parts: dict, topology: str, limit: float | None) -> str:
    """``<name>_step``: both loops' errors and laws, the mixer and the controller's limit."""
    decls = ["double e_heading, e_speed, u_heading, u_speed, d;"]
    for loop in _LOOPS:
        if any(f"g_i_{loop}" in line for line in parts[loop].step):
            decls.append(f"double g_i_{loop}, g_d_{loop};")
        if any(f"f_{loop}" in line for line in parts[loop].step):
            decls.append(f"double f_{loop}[3];")
    step_lines = [
        "d = inputs[0] - inputs[1];",
        "e_heading = atan2(sin(d), cos(d));  /* wrapped heading error [rad] */",
        "e_speed = inputs[2] - inputs[3];    /* speed error [m/s] */",
        *parts["heading"].step,
        *parts["speed"].step,
    ]
    if topology == "paper":
        step_lines += ["outputs[0] = u_heading;", "outputs[1] = u_speed;"]
    else:
        step_lines += ["outputs[0] = u_speed + u_heading;", "outputs[1] = u_speed - u_heading;"]
    if limit is not None:
        lim = c_literal(limit)
        step_lines += [
            f"outputs[0] = {name}_clip(outputs[0], -{lim}, {lim});",
            f"outputs[1] = {name}_clip(outputs[1], -{lim}, {lim});",
            f"{name}_applied(s, outputs);",
        ]
    step_lines.append("return 0;")
    return (
        f"\nint {name}_step({name}_state *s, const double *inputs, double *outputs)\n{{\n"
        + "".join(f"    {d}\n" for d in decls)
        + "".join(f"    {line}\n" for line in step_lines)
        + "}\n"
    )


def _preview_times(controller: Any, kind: str) -> list[float]:
    """The times ahead [s] at which a preview law takes the reference (none for the others)."""
    from agvtrack.export._tracker_c import PREVIEW_LAWS

    if kind not in PREVIEW_LAWS:
        return []
    return [float(t) for t in controller.law().preview_times]


# --------------------------------------------------------------------------- public
def to_c(
    net_or_controller: Any,
    folder: str | os.PathLike[str],
    name: str | None = None,
    *,
    gl_samples: int | None = None,
    precision: str = "float64",
    force: bool = False,
) -> tuple[Path, Path]:
    """Write ``NAME.h`` and ``NAME.c``: a network function or a controller step function.

    Parameters
    ----------
    net_or_controller : MLP or Controller
        A network, a PID, FOPID or neural two-loop controller, a Kanayama, LQR or pure pursuit
        controller, the neural tracker or the preview tracker (scalar gains, one filter for the
        batch, no per-member weights); a twist-output law, a ``SteadyStateTwist`` of either
        tracker, or a ``TwistDrive`` of those (its twist law is written: ``twist`` out).
    folder : path-like
        Folder for the two files (created if needed).
    name : str, optional
        C identifier used for the files, the function and the prefix of every symbol; default
        ``"net"`` for a network, the controller's ``name`` otherwise.
    gl_samples : int, optional
        History length [samples] of full-memory Grünwald–Letnikov operators (required only for
        them; memory ``8·gl_samples`` bytes per operator).
    precision : {"float64", "float32"}
        Arithmetic of the generated code: ``double`` (default) or ``float`` throughout (types,
        constants rounded to float, the ``float`` functions of ``<math.h>``).
    force : bool
        Replace existing ``NAME.c``/``NAME.h`` that agvtrack did not write.

    Returns
    -------
    (Path, Path)
        The header and the source written.

    Raises
    ------
    ConfigError
        For an unsupported object or name, array-valued gains, a full-memory GL operator
        without ``gl_samples``, or files that may not be replaced.
    """
    if gl_samples is not None and (
        isinstance(gl_samples, bool)
        or not isinstance(gl_samples, int | np.integer)
        or gl_samples < 1
    ):
        raise ConfigError("gl_samples", gl_samples, "an integer >= 1 [samples]")
    net_or_controller = deployed_law(net_or_controller)
    if name is None:
        raw = (
            "net"
            if isinstance(net_or_controller, MLP)
            else str(getattr(net_or_controller, "name", "controller"))
        )
        name = re.sub(r"\W", "_", raw)
        if not _C_IDENTIFIER.fullmatch(name) or name in _C_KEYWORDS:
            name = f"agvtrack_{name}"
    name = _check_name(name)
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError("folder", str(folder), "a folder for NAME.c and NAME.h")
    header_path = check_destination(folder / f"{name}.h", "c", force, "name")
    source_path = check_destination(folder / f"{name}.c", "c", force, "name")
    if precision not in PRECISIONS:
        raise ConfigError("precision", precision, f"one of {list(PRECISIONS)}")
    from agvtrack.control.base import compiled_law_of
    from agvtrack.export._tracker_c import STEADY_TWIST_LAWS, TRACKER_LAWS

    manifest = None
    if isinstance(net_or_controller, MLP):
        header, source = _network_files(net_or_controller, name)
    else:
        steady = steady_twist_parts(net_or_controller)
        law = net_or_controller if steady is None else steady[0]
        kind = compiled_law_of(law)
        if steady is not None and kind not in STEADY_TWIST_LAWS:
            raise ConfigError(
                "controller.law",
                type(law).__name__,
                f"a law of {list(STEADY_TWIST_LAWS)} inside a SteadyStateTwist",
            )
        if kind in TRACKER_LAWS:
            header, source = _tracker_files(net_or_controller, kind, name)
        else:
            header, source = _controller_files(net_or_controller, name, gl_samples)
            kind = "two_loop"
        manifest_path = check_destination(folder / f"{name}{MANIFEST_SUFFIX}", "c", force, "name")
        preview_times = _preview_times(law, kind)
        manifest = {
            "schema_version": 1,
            "kind": MANIFEST_KIND,
            "name": name,
            "law": kind,
            "controller": type(net_or_controller).__name__,
            "precision": precision,
            "sample_time": float(net_or_controller.sample_time),
            "n_measurement": 5,
            "n_reference": 7,
            "n_preview": len(preview_times),
            "preview_times": preview_times,
            "source": source_path.name,
            "header": header_path.name,
        }
        if is_twist(net_or_controller):  # a voltage law's manifest stays as it was
            manifest["output"] = "twist"
    if precision == "float32":
        header, source = single_precision(header), single_precision(source)
    write_export(header_path, header.encode("utf-8"), "c")
    write_export(source_path, source.encode("utf-8"), "c")
    if manifest is not None:
        text = json.dumps(manifest, indent=2) + "\n"
        write_export(manifest_path, text.encode("utf-8"), "c")
    return header_path, source_path
