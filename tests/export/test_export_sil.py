"""Software in the loop: the exported C (and ONNX) artefact drives the simulated plant.

On a 10 s lemniscate from a start offset, with the actuator clipping at 24 V, the closed loop of
the loaded artefact must match the Python controller's: to 1e-9 m in float64, and within the
float32 bound of each controller (measured, documented in docs/export.md).
"""

from __future__ import annotations

import numpy as np
import pytest
from export_cbuild import compiler
from export_helpers import loop_nets

from agvtrack.control.base import TwoLoopController
from agvtrack.control.fopid import FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.lqr import LQRController
from agvtrack.control.neural import NeuralController
from agvtrack.control.nn_tracker import NNTrackerController
from agvtrack.control.pid import PIDChannel, PIDController
from agvtrack.control.pure_pursuit import PurePursuitController
from agvtrack.errors import ConfigError
from agvtrack.export import load_c, load_onnx, to_c, to_onnx
from agvtrack.sim import simulate
from agvtrack.trajectory import Lemniscate, Reference
from agvtrack.vehicle import Vehicle

SUPPLY = 24.0  # [V], the actuator limit of the closed loop
FLOAT64_BOUND = 1e-9  # [m]

#: name -> (builder, float32 bound on the position difference [m], slow)
#: The float32 bounds are about five times the largest difference measured (docs/export.md).
CONTROLLERS = {
    "pid": (lambda: PIDController.default("paper", voltage_limit=12.0), 3e-7, False),
    "pid-mixer-back": (
        lambda: PIDController.default("mixer", voltage_limit=12.0, anti_windup="back_calculation"),
        2e-7,
        True,
    ),
    "fopid": (lambda: FOPIDController.default("paper", voltage_limit=12.0), 3e-5, True),
    "fopid-gl-short": (
        lambda: FOPIDController.default(
            "paper", voltage_limit=12.0, realization="gl", gl_memory=0.5, gl_order=2
        ),
        3e-7,
        True,
    ),
    "nn-fopid-features": (lambda: NeuralController(*loop_nets(), voltage_limit=12.0), 3e-7, True),
    "nn-delays": (lambda: NeuralController(*loop_nets(), features="delays"), 5e-8, True),
    "kanayama": (lambda: KanayamaController(voltage_limit=20.0), 3e-8, False),
    "lqr": (lambda: LQRController.default(None), 5e-8, True),
    "nn_tracker": (lambda: NNTrackerController.from_file(None), 1.5e-7, False),
    "pure_pursuit-arc": (lambda: PurePursuitController.default(None), 5e-8, True),
    "pure_pursuit-path": (
        lambda: PurePursuitController.default(None, reference=Lemniscate(), voltage_limit=12.0),
        3e-8,
        False,
    ),
}


def closed_loop_positions(controller, reference: Reference | None = None) -> np.ndarray:
    """Positions ``(T, 2)`` [m] of the 10 s run from a start offset at 24 V on ``reference``
    (the lemniscate by default)."""
    result = simulate(
        Vehicle(),
        controller,
        Lemniscate() if reference is None else reference,
        duration=10.0,
        pose_offset=np.array([0.15, -0.1, 0.2]),
        voltage_limit=SUPPLY,
        kernel="numpy",
    )
    assert not np.any(result.diverged)
    return np.asarray(result.state)[..., :2]


def _params():
    for key, (_, _, slow) in CONTROLLERS.items():
        for precision in ("float64", "float32"):
            marks = [pytest.mark.slow] if slow or precision == "float32" else []
            if key == "kanayama" and precision == "float32":
                marks = []  # one float32 case stays in the fast tier
            yield pytest.param(key, precision, marks=marks, id=f"{key}-{precision}")


@pytest.mark.parametrize(("key", "precision"), list(_params()))
def test_loaded_c_closes_the_loop_like_python(key, precision, tmp_path):
    compiler()
    build, float32_bound, _ = CONTROLLERS[key]
    controller = build()
    if isinstance(controller, LQRController):
        controller.reset(1)  # the gain tables are built at reset
    to_c(controller, tmp_path, "ctl", precision=precision)
    loaded = load_c(tmp_path)
    assert loaded.sample_time == controller.sample_time and loaded.precision == precision
    want = closed_loop_positions(controller)
    got = closed_loop_positions(loaded)
    error = float(np.max(np.abs(got - want)))
    bound = FLOAT64_BOUND if precision == "float64" else float32_bound
    print(f"{key} {precision}: max position difference {error:.3g} m")
    assert np.isfinite(error) and error <= bound
    if precision == "float32":
        assert error > 0.0  # the float32 code really runs in single precision


@pytest.mark.parametrize(
    ("artefact", "precision"),
    [
        ("c", "float64"),
        ("onnx", "float64"),
        pytest.param("c", "float32", marks=pytest.mark.slow),
        pytest.param("onnx", "float32", marks=pytest.mark.slow),
    ],
)
def test_loaded_lqr_reverses_like_python(tmp_path, artefact, precision):
    """On the lemniscate driven in reverse (v_r < 0 throughout) the artefact reads the
    reversing gain table at |v_r|, as LQRController.scheduled_gain does: the forward table
    there turns the heading error the wrong way (1.8 m off within the 10 s)."""
    controller = LQRController.default(None)
    controller.reset(1)  # the gain tables are built at reset
    if artefact == "c":
        compiler()
        to_c(controller, tmp_path, "ctl", precision=precision)
        loaded = load_c(tmp_path)
    else:
        pytest.importorskip("onnx")
        pytest.importorskip("onnxruntime")
        loaded = load_onnx(to_onnx(controller, tmp_path / "ctl.onnx", precision=precision))
    assert loaded.precision == precision
    reference = Lemniscate(reverse=True)
    assert np.all(np.asarray(reference.sample(np.linspace(0.0, 10.0, 101)).v) < 0.0)
    want = closed_loop_positions(controller, reference)
    got = closed_loop_positions(loaded, reference)
    error = float(np.max(np.abs(got - want)))
    print(f"{artefact} lqr reversing {precision}: max position difference {error:.3g} m")
    bound = FLOAT64_BOUND if precision == "float64" else CONTROLLERS["lqr"][1]
    assert np.isfinite(error) and error <= bound
    if precision == "float32":
        assert error > 0.0  # the float32 artefact really runs in single precision


@pytest.mark.parametrize("artefact", ["c", "onnx"])
def test_the_saturating_loop_feeds_the_applied_voltages_back(tmp_path, artefact):
    """With the actuator clipping harder than the controller, the artefact's anti-windup gets
    the applied voltages (CompiledController.applied, OnnxController.applied), as the Python
    channels do."""
    controller = TwoLoopController(
        PIDChannel(kp=300.0, ki=400.0, kd=1.0, derivative_filter=0.02),
        PIDChannel(kp=300.0, ki=400.0, anti_windup="back_calculation"),
        topology="mixer",
        voltage_limit=40.0,
        name="hard",
    )
    if artefact == "c":
        compiler()
        to_c(controller, tmp_path)
        loaded = load_c(tmp_path)
    else:
        pytest.importorskip("onnxruntime")
        loaded = load_onnx(to_onnx(controller, tmp_path / "hard.onnx"))
    want = closed_loop_positions(controller)
    got = closed_loop_positions(loaded)
    assert np.max(np.abs(got - want)) <= FLOAT64_BOUND
    # the actuator clipped: the run exercised the feedback of the applied voltages
    run = simulate(
        Vehicle(),
        controller,
        Lemniscate(),
        duration=10.0,
        pose_offset=np.array([0.15, -0.1, 0.2]),
        voltage_limit=SUPPLY,
        kernel="numpy",
    )
    assert np.mean(np.abs(np.asarray(run.voltages)) >= SUPPLY - 1e-12) > 0.01


def test_uniform_interface_in_every_header(tmp_path):
    for key in ("pid", "kanayama", "nn_tracker"):
        controller = CONTROLLERS[key][0]()
        header, _ = to_c(controller, tmp_path / key, "law", precision="float32")
        text = header.read_text()
        assert (
            "int law_update(const float *measurement, const float *reference, "
            "const law_state *state_in,"
        ) in text
        assert "double" not in text


def test_bad_requests(tmp_path):
    with pytest.raises(ConfigError, match="precision"):
        to_c(KanayamaController(), tmp_path, precision="float16")
    with pytest.raises(ConfigError, match="folder"):
        load_c(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="name"):
        load_c(tmp_path / "empty")
    compiler()
    to_c(KanayamaController(), tmp_path / "broken", "k")
    source = tmp_path / "broken" / "k.c"
    source.write_text(source.read_text() + "\nint unused_and_wrong(void) { return x; }\n")
    with pytest.raises(ConfigError, match="C that compiles"):
        load_c(tmp_path / "broken")
    to_c(KanayamaController(), tmp_path / "preview", "p")
    manifest = tmp_path / "preview" / "p.agvtrack-c.json"
    manifest.write_text(manifest.read_text().replace('"n_preview": 0', '"n_preview": 10'))
    with pytest.raises(ConfigError, match="n_preview"):
        load_c(tmp_path / "preview")
    to_c(KanayamaController(), tmp_path / "kept", "k")
    load_c(tmp_path / "kept", "k", build_folder=tmp_path / "build")
    assert len(list((tmp_path / "build").glob("libk_*.so"))) == 1
    with pytest.raises(ConfigError, match="one weight vector"):
        tracker = NNTrackerController.from_file(None)
        to_c(NNTrackerController(tracker.net, theta=np.stack([tracker.theta[0]] * 2)), tmp_path)


#: ONNX: name -> (builder, float32 bound [m]); measured differences in docs/export.md.
ONNX_CONTROLLERS = {
    key: (CONTROLLERS[key][0], CONTROLLERS[key][1])
    for key in (
        "pid",
        "pid-mixer-back",
        "fopid",
        "fopid-gl-short",
        "nn-fopid-features",
        "nn-delays",
        "kanayama",
        "lqr",
        "nn_tracker",
        "pure_pursuit-arc",
        "pure_pursuit-path",
    )
}


def _onnx_params():
    for key in ONNX_CONTROLLERS:
        for precision in ("float64", "float32"):
            fast = key == "kanayama" or (key in ("nn_tracker", "pid") and precision == "float64")
            marks = [] if fast else [pytest.mark.slow]
            yield pytest.param(key, precision, marks=marks, id=f"{key}-{precision}")


@pytest.mark.parametrize(("key", "precision"), list(_onnx_params()))
def test_loaded_onnx_closes_the_loop_like_python(key, precision, tmp_path):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    build, float32_bound = ONNX_CONTROLLERS[key]
    controller = build()
    if isinstance(controller, LQRController):
        controller.reset(1)
    path = to_onnx(controller, tmp_path / "ctl.onnx", precision=precision)
    loaded = load_onnx(path)
    assert loaded.sample_time == controller.sample_time and loaded.precision == precision
    want = closed_loop_positions(controller)
    got = closed_loop_positions(loaded)
    error = float(np.max(np.abs(got - want)))
    bound = FLOAT64_BOUND if precision == "float64" else float32_bound
    print(f"onnx {key} {precision}: max position difference {error:.3g} m")
    assert np.isfinite(error) and error <= bound
    if precision == "float32":
        assert error > 0.0


def test_onnx_refuses_what_it_cannot_write(tmp_path):
    pytest.importorskip("onnx")
    with pytest.raises(ConfigError, match="precision"):
        to_onnx(KanayamaController(), tmp_path / "k.onnx", precision="float16")
    with pytest.raises(ConfigError, match="controller"):
        to_onnx(object(), tmp_path / "k.onnx")
    full_memory = FOPIDController.default("paper", realization="gl")
    with pytest.raises(ConfigError, match="short memory"):
        to_onnx(full_memory, tmp_path / "gl.onnx")
    (tmp_path / "net.onnx").write_bytes(b"not a model")
    with pytest.raises(ConfigError, match="path"):
        load_onnx(tmp_path / "net.onnx")


#: Registered controllers no exporter writes, and why.
NOT_EXPORTED = {
    "nmpc": "an optimiser per sample",
    "open_loop": "no law of the measurement",
}


def test_every_registered_controller_exports_or_is_refused_by_name(tmp_path):
    """A controller added to the registry either exports (C and ONNX) or is refused here."""
    pytest.importorskip("onnx")
    from agvtrack.control import CONTROLLER_NAMES, make_controller
    from agvtrack.vehicle import VehicleParams

    orientation, velocity = loop_nets()
    orientation.save(tmp_path / "orientation.json")
    velocity.save(tmp_path / "velocity.json")
    options = {
        "nn": {"orientation": str(tmp_path / "orientation.json"),
               "velocity": str(tmp_path / "velocity.json")},
        "open_loop": {"voltages": [1.0, 1.0]},
    }  # fmt: skip
    for name in CONTROLLER_NAMES:
        controller = make_controller({"name": name, **options.get(name, {})}, VehicleParams())
        controller.reset(1)
        if name in NOT_EXPORTED:
            with pytest.raises(ConfigError, match="controller"):
                to_c(controller, tmp_path / name)
            with pytest.raises(ConfigError, match="controller"):
                to_onnx(controller, tmp_path / f"{name}.onnx")
            continue
        header, _ = to_c(controller, tmp_path / name, "law")
        assert "law_update(" in header.read_text(), name
        assert to_onnx(controller, tmp_path / f"{name}.onnx").is_file(), name
