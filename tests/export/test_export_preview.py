"""The preview tracker exported whole (C99 and ONNX) and back in the loop.

The artefact's step takes the reference ahead as an input (``preview``); the SIL controllers of
:func:`load_c` and :func:`load_onnx` feed it from the reference they are given, as the Python
controller samples its own (or, without one, the arc of the reference sample: the C code
extrapolates it itself). On the 10 s lemniscate from a start offset at 24 V the loaded
artefact's closed loop equals the Python controller's to 1e-9 m in float64 and within the
float32 bound documented in docs/export.md. Both saturation stages are exported: behind a fast
circle whose reference needs nearly all the voltage, the artefact keeps its steering
(``saturation="steer"``) or clips each wheel (``"clip"``) as the Python law does, its two
integrators held per channel.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from export_cbuild import compiler

from agvtrack.control.preview_tracker import PREVIEW_TIMES, PreviewTrackerController
from agvtrack.errors import ConfigError
from agvtrack.export import load_c, load_onnx, to_c, to_onnx
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle

SUPPLY = 24.0  # [V]
FLOAT64_BOUND = 1e-9  # [m]
#: About five times the largest float32 difference measured (2.3e-8 m, docs/export.md).
FLOAT32_BOUND = 1.2e-7  # [m]


def closed_loop(controller, supply: float = SUPPLY, offset=(0.15, -0.1, 0.2), reference=None):
    """The 10 s run on ``reference`` (default: the lemniscate) from a start offset with the
    actuator clipping at ``supply``."""
    result = simulate(
        Vehicle(),
        controller,
        Lemniscate() if reference is None else reference,
        duration=10.0,
        pose_offset=np.asarray(offset),
        voltage_limit=supply,
        kernel="numpy",
    )
    assert not np.any(result.diverged)
    return result


def _loaded(artefact: str, controller, folder, precision: str, reference):
    if artefact == "c":
        compiler()
        to_c(controller, folder, "preview", precision=precision)
        return load_c(folder, reference=reference)
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    path = to_onnx(controller, folder / "preview.onnx", precision=precision)
    return load_onnx(path, reference=reference)


def _cases():
    for artefact in ("c", "onnx"):
        for preview in ("arc", "reference"):
            for precision in ("float64", "float32"):
                fast = precision == "float64" and (artefact, preview) in (
                    ("c", "arc"),
                    ("onnx", "reference"),
                )
                marks = [] if fast else [pytest.mark.slow]
                yield pytest.param(
                    artefact,
                    preview,
                    precision,
                    marks=marks,
                    id=f"{artefact}-{preview}-{precision}",
                )


@pytest.mark.parametrize(("artefact", "preview", "precision"), list(_cases()))
def test_the_loaded_artefact_closes_the_loop_like_python(artefact, preview, precision, tmp_path):
    reference = Lemniscate() if preview == "reference" else None
    controller = PreviewTrackerController.from_file(reference=reference, voltage_limit=SUPPLY)
    loaded = _loaded(artefact, controller, tmp_path, precision, reference)
    assert loaded.sample_time == controller.sample_time and loaded.precision == precision
    want = closed_loop(controller).state[..., :2]
    got = closed_loop(loaded).state[..., :2]
    error = float(np.max(np.abs(got - want)))
    print(f"{artefact} nn_preview {preview} {precision}: max position difference {error:.3g} m")
    bound = FLOAT64_BOUND if precision == "float64" else FLOAT32_BOUND
    assert np.isfinite(error) and error <= bound
    if precision == "float32":
        assert error > 0.0  # the float32 artefact really runs in single precision


@pytest.mark.parametrize(
    ("artefact", "own_limit", "saturation"),
    [("c", None, "steer"), ("onnx", None, "steer"),
     pytest.param("c", 8.0, "steer", marks=pytest.mark.slow),
     pytest.param("onnx", 8.0, "steer", marks=pytest.mark.slow),
     pytest.param("c", 8.0, "clip", marks=pytest.mark.slow),
     pytest.param("onnx", 8.0, "clip", marks=pytest.mark.slow)],
)  # fmt: skip
def test_at_the_voltage_limit_the_artefact_holds_its_integrators_like_python(
    artefact, own_limit, saturation, tmp_path
):
    """An actuator at 8 V, a wide start offset and strong integral gains: the integrators'
    conditional integration (the controller's own clip, or the actuator's notification through
    ``applied`` when the controller does not know the limit) decides the run."""
    reference = Lemniscate()
    net = PreviewTrackerController.from_file().net
    controller = PreviewTrackerController(
        net, (40.0, 60.0), reference=reference, voltage_limit=own_limit, saturation=saturation
    )
    loaded = _loaded(artefact, controller, tmp_path, "float64", reference)
    offset = (0.4, -0.3, 0.6)
    want = closed_loop(controller, 8.0, offset)
    got = closed_loop(loaded, 8.0, offset)
    assert np.max(np.abs(got.state[..., :2] - want.state[..., :2])) <= FLOAT64_BOUND
    assert np.mean(np.abs(want.voltages) >= 8.0 - 1e-12) > 0.05
    # without the anti-windup the same run ends elsewhere: the test sees the integrators
    free = PreviewTrackerController(net, (40.0, 60.0), reference=reference, voltage_limit=None)
    free.applied = lambda voltages: None  # type: ignore[method-assign]
    unprotected = closed_loop(free, 8.0, offset)
    assert np.max(np.abs(unprotected.state[..., :2] - want.state[..., :2])) > 1e-6


#: 1.2 m/s on a 7.64 m circle: 22.9 V of feed-forward in steady state, 1.1 V below 24 V.
FAST_CIRCLE = {"speed": 1.2, "period": 40.0, "clockwise": False, "duration": 10.0}
#: Behind that reference the demand passes the limit while it needs nearly all of it.
BEHIND = (-0.3, 0.0, 0.0)
#: About five times the largest float32 difference measured behind the fast circle, per
#: saturation stage (2.0e-6 m steering, 1.4e-6 m clipping, C and ONNX; docs/export.md).
FLOAT32_NEAR_LIMIT_BOUND = {"steer": 1.0e-5, "clip": 7.0e-6}  # [m]


def _steering_kept(controller: PreviewTrackerController) -> list[int]:
    """Count, on ``controller``, the samples whose demand kept its steering."""
    counts: list[int] = []
    limit_voltages = controller.limit_voltages

    def counted(voltages: np.ndarray, near_limit: np.ndarray):
        beyond = np.any(np.abs(voltages) > controller.voltage_limit, axis=1)
        counts.append(int(np.sum(near_limit & beyond)))
        return limit_voltages(voltages, near_limit)

    controller.limit_voltages = counted  # type: ignore[method-assign]
    return counts


def _near_limit_cases():
    for artefact in ("c", "onnx"):
        for saturation in ("steer", "clip"):
            for precision in ("float64", "float32"):
                fast = precision == "float64" and saturation == "steer"
                yield pytest.param(
                    artefact,
                    saturation,
                    precision,
                    marks=[] if fast else [pytest.mark.slow],
                    id=f"{artefact}-{saturation}-{precision}",
                )


@pytest.mark.parametrize(("artefact", "saturation", "precision"), list(_near_limit_cases()))
def test_behind_a_reference_that_needs_nearly_all_the_voltage_the_artefact_acts_like_python(
    artefact, saturation, precision, tmp_path
):
    reference = Circle(**FAST_CIRCLE)
    controller = PreviewTrackerController.from_file(
        reference=reference, voltage_limit=SUPPLY, saturation=saturation
    )
    loaded = _loaded(artefact, controller, tmp_path, precision, reference)
    steered = _steering_kept(controller)
    want = closed_loop(controller, offset=BEHIND, reference=reference).state[..., :2]
    got = closed_loop(loaded, offset=BEHIND, reference=reference).state[..., :2]
    error = float(np.max(np.abs(got - want)))
    print(f"{artefact} nn_preview {saturation} near the limit {precision}: {error:.3g} m")
    if saturation == "steer":
        assert sum(steered) > 900, sum(steered)  # of 1000 samples: in the steering branch
    else:
        assert sum(steered) == 0
    bound = FLOAT64_BOUND if precision == "float64" else FLOAT32_NEAR_LIMIT_BOUND[saturation]
    assert np.isfinite(error) and error <= bound
    if precision == "float32":
        assert error > 0.0


def test_the_interface_takes_the_preview_and_the_manifest_says_its_times(tmp_path):
    compiler()
    controller = PreviewTrackerController.from_file(voltage_limit=SUPPLY)
    header, _ = to_c(controller, tmp_path, "law", precision="float32")
    text = header.read_text()
    assert (
        "int law_update(const float *measurement, const float *reference, const float *preview,"
    ) in text
    assert f"#define LAW_N_PREVIEW {PREVIEW_TIMES.size}" in text
    assert "double" not in text
    manifest = json.loads((tmp_path / "law.agvtrack-c.json").read_text())
    assert manifest["law"] == "nn_preview"
    assert manifest["n_preview"] == PREVIEW_TIMES.size
    assert manifest["preview_times"] == PREVIEW_TIMES.tolist()


def test_per_member_parameters_are_refused_by_name(tmp_path):
    controller = PreviewTrackerController.from_file()
    thetas = np.stack([controller.theta[0]] * 2)
    per_member = PreviewTrackerController(controller.net, theta=thetas)
    with pytest.raises(ConfigError, match="one parameter vector"):
        to_c(per_member, tmp_path)
    pytest.importorskip("onnx")
    with pytest.raises(ConfigError, match="one parameter vector"):
        to_onnx(per_member, tmp_path / "law.onnx")


def test_agvtrack_export_takes_the_preview_trackers_parameter_file(tmp_path):
    """``agvtrack export nn_preview.json`` writes the whole law; loaded, it runs the loop."""
    from importlib import resources

    from typer.testing import CliRunner

    from agvtrack.cli import app

    compiler()
    weights = tmp_path / "nn_preview.json"
    weights.write_bytes((resources.files("agvtrack") / "data" / "nn_preview.json").read_bytes())
    folder = tmp_path / "c"
    result = CliRunner().invoke(
        app, ["export", str(weights), "--format", "c", "--out", str(folder)]
    )
    assert result.exit_code == 0, result.output
    assert result.stdout.count("\n") == 1 and "nn_preview" in result.stdout
    loaded = load_c(folder)
    assert loaded.manifest["law"] == "nn_preview"
    want = closed_loop(PreviewTrackerController.from_file(weights)).state[..., :2]
    assert np.max(np.abs(closed_loop(loaded).state[..., :2] - want)) <= FLOAT64_BOUND


@pytest.mark.slow
@pytest.mark.parametrize("preview", ["arc", "reference"])
def test_the_fmu_steps_like_the_python_law(preview, tmp_path):
    """Without a reference of its own the FMU passes no preview (its law extrapolates the
    reference sample's arc); with one, it reads the reference ahead from the table compiled
    into it, where the Python controller samples its own (FMPy steps it)."""
    pytest.importorskip("fmpy")
    from test_export_fmu import fmu_outputs, recorded_loop

    from agvtrack.export import to_fmu

    compiler()
    reference = Lemniscate() if preview == "reference" else None
    controller = PreviewTrackerController.from_file(reference=reference, voltage_limit=SUPPLY)
    path = to_fmu(controller, tmp_path / "preview.fmu")
    inputs, want = recorded_loop(controller)
    got = fmu_outputs(path, inputs, controller.sample_time)
    assert np.max(np.abs(got - want)) <= 1e-9 * max(1.0, float(np.max(np.abs(want))))
    if reference is not None:  # the table matters: the arc law's voltages are others
        _, arc = recorded_loop(PreviewTrackerController.from_file(voltage_limit=SUPPLY))
        assert np.max(np.abs(arc - want)) > 0.1


@pytest.mark.slow
def test_the_fmu_of_a_reference_of_its_own_fails_past_the_end_of_its_table(tmp_path):
    """The table covers the reference's duration and the preview horizon (1.5 s + 1 s here):
    a step past it is an error, as pure pursuit's C returns -1 past its path table."""
    fmpy = pytest.importorskip("fmpy")
    from test_export_fmu import fmu_outputs, recorded_loop

    from agvtrack.export import to_fmu

    compiler()
    reference = Lemniscate(duration=1.5)
    controller = PreviewTrackerController.from_file(reference=reference, voltage_limit=SUPPLY)
    path = to_fmu(controller, tmp_path / "preview.fmu")
    inputs, want = recorded_loop(controller)  # 3 s
    samples = round(1.5 / controller.sample_time) + 1  # t = 0 .. 1.5 s are in the table
    got = fmu_outputs(path, inputs[:samples], controller.sample_time)
    assert np.max(np.abs(got - want[:samples])) <= 1e-9 * float(np.max(np.abs(want)))
    with pytest.raises(fmpy.fmi1.FMICallException, match="fmi2DoStep"):
        fmu_outputs(path, inputs[: samples + 1], controller.sample_time)
