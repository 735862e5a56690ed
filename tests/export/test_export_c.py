"""C99 export compiled with the system compiler and compared with Python sample by sample."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from export_cbuild import controller_runner, network_function
from export_helpers import assert_close, closed_loop, loop_nets, make_network, test_inputs
from hypothesis import given
from hypothesis import strategies as st

from agvtrack.control.base import TwoLoopController
from agvtrack.control.fopid import FOPIDChannel, FOPIDController
from agvtrack.control.neural import NeuralController, OnlineNeuralController
from agvtrack.control.pid import PIDChannel, PIDController
from agvtrack.errors import ConfigError
from agvtrack.export import to_c
from agvtrack.export.c import c_literal

ACTUATOR = 10.0  # the actuator clips harder than the controllers' own 12 V limit


def test_network_c_matches_forward_pass(network, tmp_path):
    header, source = to_c(network, tmp_path, "net_under_test")
    assert header.name == "net_under_test.h" and source.name == "net_under_test.c"
    assert "void net_under_test(const double *x, double *y);" in header.read_text()
    fn = network_function(tmp_path, "net_under_test")
    X = test_inputs()
    assert_close(fn(X, network.n_outputs), network(X))


def test_network_c_restores_constant_output(tmp_path):
    net = make_network(("tansig", "purelin"))
    to_c(net, tmp_path, "k")
    got = network_function(tmp_path, "k")(test_inputs(20), 3)
    np.testing.assert_array_equal(got[:, 1], -7.0)


CONTROLLERS = {
    "pid-paper-clamp": lambda: PIDController.default("paper", voltage_limit=12.0),
    "pid-mixer-back": lambda: PIDController.default(
        "mixer", voltage_limit=12.0, anti_windup="back_calculation"
    ),
    "pid-none-unlimited": lambda: PIDController.default("paper", anti_windup="none"),
    "fopid-oustaloup": lambda: FOPIDController.default("paper", voltage_limit=12.0),
    "fopid-refined-mixer": lambda: FOPIDController.default(
        "mixer", voltage_limit=12.0, realization="refined", anti_windup="back_calculation"
    ),
    "fopid-matched": lambda: FOPIDController.default(
        "paper", voltage_limit=12.0, discretization="matched"
    ),
    "fopid-gl-short": lambda: FOPIDController.default(
        "paper", voltage_limit=12.0, realization="gl", gl_memory=0.5, gl_order=2
    ),
    "fopid-gl-full": lambda: FOPIDController.default("paper", voltage_limit=12.0, realization="gl"),
    "channel-limits": lambda: TwoLoopController(
        PIDChannel(kp=80.0, ki=60.0, kd=5.0, derivative_filter=0.02, output_limits=(-6.0, 6.0)),
        FOPIDChannel(
            kp=90.0,
            ki=50.0,
            kd=2.0,
            lam=0.95,
            mu=0.85,
            derivative_filter=0.02,
            output_limits=(-8.0, 9.0),
            anti_windup="back_calculation",
            tracking_time=0.3,
        ),
        topology="mixer",
        voltage_limit=11.0,
        name="mixed",
    ),
    "nn-fopid-features": lambda: NeuralController(*loop_nets(), voltage_limit=12.0),
    "nn-delays-unlimited": lambda: NeuralController(*loop_nets(), features="delays"),
    "nn-delays-mixer": lambda: NeuralController(
        *loop_nets(), features="delays", topology="mixer", voltage_limit=12.0
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(CONTROLLERS))
def test_controller_c_matches_python_step(kind, tmp_path):
    controller = CONTROLLERS[kind]()
    steps = 4000 if kind in ("fopid-oustaloup", "nn-fopid-features") else 1500  # 40 s, 15 s
    inputs, outputs = closed_loop(controller, steps, ACTUATOR)
    assert np.mean(np.abs(outputs) >= ACTUATOR) > 0.02  # the run saturates: anti-windup acts
    to_c(controller, tmp_path, "ctl", gl_samples=steps)
    got, done = controller_runner(tmp_path, "ctl")(inputs, ACTUATOR)
    assert done == steps
    assert_close(got, outputs)


def test_full_memory_gl_reports_a_full_history(tmp_path):
    controller = FOPIDController.default("paper", realization="gl")
    inputs, outputs = closed_loop(controller, 300)
    to_c(controller, tmp_path, "gl", gl_samples=200)
    got, done = controller_runner(tmp_path, "gl")(inputs, ACTUATOR)
    assert done == 200  # the 201st step returned -1
    assert_close(got[:200], outputs[:200])
    assert np.all(np.isnan(got[200:]))


def test_header_documents_the_interface(tmp_path):
    header, _ = to_c(FOPIDController.default("paper"), tmp_path)
    text = header.read_text()
    assert header.name == "fopid.h"
    for declaration in (
        "typedef struct {",
        "} fopid_state;",
        "void fopid_reset(fopid_state *s);",
        "int fopid_step(fopid_state *s, const double *inputs, double *outputs);",
        "void fopid_applied(fopid_state *s, const double *voltages);",
        "#define FOPID_SAMPLE_TIME 0.01",
    ):
        assert declaration in text


def test_refusals(tmp_path):
    with pytest.raises(ConfigError, match="gl_samples"):
        to_c(FOPIDController.default("paper", realization="gl"), tmp_path)
    per_member = PIDController.default("paper")
    per_member.heading.kp = np.array([1.0, 2.0])
    with pytest.raises(ConfigError, match="controller.heading.kp"):
        to_c(per_member, tmp_path)
    orientation, velocity = loop_nets()
    online = OnlineNeuralController(orientation, velocity, FOPIDController.default("paper"))
    with pytest.raises(ConfigError, match="online adaptation"):
        to_c(online, tmp_path)
    for bad in ("int", "9lives", "a-b", "", "tanh"):
        with pytest.raises(ConfigError, match="C identifier"):
            to_c(make_network(("tansig", "purelin")), tmp_path, bad)
    with pytest.raises(ConfigError, match="MLP or a TwoLoopController"):
        to_c(object(), tmp_path, "x")
    assert not any(tmp_path.iterdir())  # nothing written by a refused export


def test_refuses_to_replace_foreign_c_files(tmp_path):
    (tmp_path / "net.c").write_text("int main(void) { return 0; }\n")
    net = make_network(("tansig", "purelin"))
    with pytest.raises(ConfigError, match="not one"):
        to_c(net, tmp_path)
    assert (tmp_path / "net.c").read_text().startswith("int main")
    assert not (tmp_path / "net.h").exists()
    to_c(net, tmp_path, force=True)
    to_c(net, tmp_path)  # an earlier export is replaced without force
    assert (tmp_path / "net.c").read_text().startswith("/* Generated by agvtrack.export")


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_c_literals_round_trip(value):
    text = c_literal(value)
    assert float(text) == value and ("." in text or "e" in text)
    assert np.copysign(1.0, float(text)) == np.copysign(1.0, value)


@given(st.text(max_size=12))
def test_names_are_checked_at_the_boundary(text):
    import re
    import tempfile

    net = make_network(("tansig", "purelin"))
    with tempfile.TemporaryDirectory() as folder:
        valid = re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", text) is not None
        try:
            header, source = to_c(net, folder, text)
        except ConfigError as exc:
            assert exc.field == "name" and "C identifier" in str(exc)
            assert not list(Path(folder).iterdir())
        else:
            assert valid and header.stem == source.stem == text
