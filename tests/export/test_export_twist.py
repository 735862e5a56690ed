"""Twist-output laws exported: C99 and ONNX artefacts that return ``(v, ω)``, closed through a
TwistDrive exactly as the Python law is.

On the 10 s lemniscate from a start offset at 24 V, the loaded artefact of a twist-output
Kanayama, LQR or pure pursuit inside a TwistDrive must give the Python controller's closed loop
to 1e-9 m in float64 and within the float32 bound of docs/export.md (about five times the
largest difference measured, forward and reversing).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from export_cbuild import compiler

from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.lqr import LQRController
from agvtrack.control.pure_pursuit import PurePursuitController
from agvtrack.control.twist import TwistDrive
from agvtrack.errors import ConfigError
from agvtrack.export import load_c, load_onnx, to_c, to_onnx
from agvtrack.sim import simulate
from agvtrack.trajectory import Lemniscate
from agvtrack.vehicle import Vehicle

SUPPLY = 24.0  # [V]
FLOAT64_BOUND = 1e-9  # [m]

#: name -> (builder, float32 bound [m]: about five times the largest difference measured)
TWIST_LAWS = {
    "kanayama": (lambda: KanayamaController(output="twist"), 3e-8),
    "lqr": (lambda: LQRController(output="twist"), 1.2e-7),
    "pure_pursuit-path": (
        lambda: PurePursuitController(reference=Lemniscate(), output="twist"),
        2e-8,
    ),
    "pure_pursuit-arc": (lambda: PurePursuitController(output="twist"), 4e-8),
}


def twist_loop(planner, reference=None) -> np.ndarray:
    """Positions ``(T, 2)`` [m] of ``planner`` inside a TwistDrive on the 10 s run from a start
    offset at 24 V (the lemniscate by default)."""
    result = simulate(
        Vehicle(),
        TwistDrive(planner),
        Lemniscate() if reference is None else reference,
        duration=10.0,
        pose_offset=np.array([0.15, -0.1, 0.2]),
        voltage_limit=SUPPLY,
        kernel="numpy",
    )
    assert not np.any(result.diverged)
    return np.asarray(result.state)[..., :2]


def _build(key: str):
    controller = TWIST_LAWS[key][0]()
    if isinstance(controller, LQRController):
        controller.reset(1)  # the kinematic gain tables are built at reset
    return controller


def _loaded(artefact: str, controller, folder, precision: str):
    if artefact == "c":
        compiler()
        to_c(controller, folder, "law", precision=precision)
        return load_c(folder)
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    return load_onnx(to_onnx(controller, folder / "law.onnx", precision=precision))


def _cases():
    for key in TWIST_LAWS:
        for artefact in ("c", "onnx"):
            for precision in ("float64", "float32"):
                fast = precision == "float64" and (
                    (artefact == "c") == (key in ("kanayama", "pure_pursuit-path"))
                )
                yield pytest.param(
                    key,
                    artefact,
                    precision,
                    marks=[] if fast else [pytest.mark.slow],
                    id=f"{key}-{artefact}-{precision}",
                )


@pytest.mark.parametrize(("key", "artefact", "precision"), list(_cases()))
def test_the_loaded_twist_law_closes_the_loop_like_python(key, artefact, precision, tmp_path):
    controller = _build(key)
    loaded = _loaded(artefact, controller, tmp_path, precision)
    assert loaded.output == "twist" and loaded.precision == precision
    want = twist_loop(controller)
    got = twist_loop(loaded)
    error = float(np.max(np.abs(got - want)))
    print(f"{artefact} {key} twist {precision}: max position difference {error:.3g} m")
    bound = FLOAT64_BOUND if precision == "float64" else TWIST_LAWS[key][1]
    assert np.isfinite(error) and error <= bound
    if precision == "float32":
        assert error > 0.0  # the float32 artefact really runs in single precision


@pytest.mark.parametrize(
    ("key", "artefact"),
    [
        ("kanayama", "c"),
        ("lqr", "onnx"),
        pytest.param("kanayama", "onnx", marks=pytest.mark.slow),
        pytest.param("lqr", "c", marks=pytest.mark.slow),
    ],
)
def test_the_loaded_twist_law_reverses_like_python(key, artefact, tmp_path):
    """On the lemniscate driven in reverse (v_r < 0 throughout): Kanayama's σ k_θ and the
    LQR's reversing table of the kinematic design."""
    controller = _build(key)
    loaded = _loaded(artefact, controller, tmp_path, "float64")
    reference = Lemniscate(reverse=True)
    error = float(np.max(np.abs(twist_loop(loaded, reference) - twist_loop(controller, reference))))
    print(f"{artefact} {key} twist reversing: max position difference {error:.3g} m")
    assert np.isfinite(error) and error <= FLOAT64_BOUND


@pytest.mark.parametrize(
    "artefact", ["c", pytest.param("onnx", marks=pytest.mark.slow)]
)
def test_the_loaded_voltage_kanayama_reverses_like_python(artefact, tmp_path):
    """The voltage law's heading term takes σ k_θ in the artefacts too (with k_θ, as they had
    it, the artefact's loop ended 0.78 m from the Python loop's on this reference)."""
    from test_export_sil import closed_loop_positions

    controller = KanayamaController(voltage_limit=20.0)
    loaded = _loaded(artefact, controller, tmp_path, "float64")
    reference = Lemniscate(reverse=True)
    want = closed_loop_positions(controller, reference)
    error = float(np.max(np.abs(closed_loop_positions(loaded, reference) - want)))
    assert np.isfinite(error) and error <= FLOAT64_BOUND


def test_the_twist_interface_and_manifest_say_what_the_artefact_returns(tmp_path):
    compiler()
    header, source = to_c(_build("pure_pursuit-path"), tmp_path / "twist", "law")
    text = header.read_text()
    assert "double *twist, law_state *state_out);" in text
    assert "twist[2] = v [m/s], omega [rad/s]" in text and "E_R" not in text.split("_applied")[1]
    assert "torque_voltages" not in source.read_text()  # no model below a twist
    manifest = json.loads((tmp_path / "twist" / "law.agvtrack-c.json").read_text())
    assert manifest["output"] == "twist" and manifest["law"] == "pure_pursuit"
    to_c(KanayamaController(), tmp_path / "volts", "law")
    assert "output" not in json.loads((tmp_path / "volts" / "law.agvtrack-c.json").read_text())


def test_twist_export_leaves_the_compiled_loop_refusing_the_twist_law():
    """The exporters read the twist law; the compiled simulator still refuses it (its law is
    a voltage law), as before."""
    controller = KanayamaController(output="twist")
    with pytest.raises(ConfigError, match="controller.output"):
        controller.law()


def test_a_twist_drive_exports_its_twist_law_and_the_command_line_takes_its_table(tmp_path):
    """``[controller] output = "twist"`` builds a TwistDrive; what is exported is the law inside
    (the wheel-speed loop is the base's), to C as to an FMU whose outputs are the twist."""
    from typer.testing import CliRunner

    from agvtrack.cli import app
    from agvtrack.export import to_fmu

    compiler()
    planner = KanayamaController(output="twist")
    header, source = to_c(TwistDrive(planner), tmp_path / "drive", "law")
    again = to_c(planner, tmp_path / "law", "law")
    assert [p.read_bytes() for p in (header, source)] == [p.read_bytes() for p in again]
    import zipfile

    with zipfile.ZipFile(to_fmu(TwistDrive(planner), tmp_path / "law.fmu")) as fmu:
        assert fmu.read("sources/law.c") == source.read_bytes()
        assert 'name="omega_c"' in fmu.read("modelDescription.xml").decode()
    table = tmp_path / "run.toml"
    table.write_text('[controller]\nname = "kanayama"\noutput = "twist"\n')
    out = tmp_path / "cli"
    result = CliRunner().invoke(app, ["export", str(table), "--format", "c", "--out", str(out)])
    assert result.exit_code == 0, result.output
    loaded = load_c(out)
    assert loaded.output == "twist"
    np.testing.assert_array_equal(twist_loop(loaded), twist_loop(planner))
