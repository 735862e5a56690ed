"""The neural trackers' steady twist exported: ``SteadyStateTwist(nn_tracker / nn_preview)`` to
C99 and ONNX, closed through a TwistDrive as the Python law is.

On the 10 s lemniscate from a start offset at 24 V the loaded artefact inside a TwistDrive
must give the closed loop of ``make_controller({"name": ..., "output": "twist"})`` to 1e-9 m
in float64 and within the float32 bound of docs/export.md (about five times the largest
difference measured). The steady-twist map itself is checked on every branch of its closed
form against :func:`agvtrack.control.twist.steady_twist`.
"""

from __future__ import annotations

import ctypes
import functools
import json

import numpy as np
import pytest
from export_cbuild import build, compiler

from agvtrack.control import make_controller
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.twist import SteadyStateTwist, SteadyTwistMap, TwistDrive, steady_twist
from agvtrack.errors import ConfigError
from agvtrack.export import load_c, load_onnx, to_c, to_fmu, to_onnx
from agvtrack.sim import simulate
from agvtrack.trajectory import Lemniscate
from agvtrack.vehicle import Vehicle, VehicleParams

SUPPLY = 24.0  # [V]
FLOAT64_BOUND = 1e-9  # [m]
#: name -> float32 bound [m]: about five times the largest difference measured (C and ONNX)
FLOAT32_BOUNDS = {"nn_tracker": 1e-7, "nn_preview": 1.2e-7}


def twist_table(name: str):
    """What ``[controller] name = NAME, output = "twist"`` builds: a TwistDrive of the law's
    SteadyStateTwist."""
    return make_controller({"name": name, "output": "twist"}, None)


def twist_loop(drive) -> np.ndarray:
    """Positions ``(T, 2)`` [m] of a TwistDrive on the 10 s lemniscate from a start offset at
    24 V."""
    result = simulate(
        Vehicle(),
        drive,
        Lemniscate(),
        duration=10.0,
        pose_offset=np.array([0.15, -0.1, 0.2]),
        voltage_limit=SUPPLY,
        kernel="numpy",
    )
    assert not np.any(result.diverged)
    return np.asarray(result.state)[..., :2]


@functools.cache
def python_loop(name: str) -> np.ndarray:
    return twist_loop(twist_table(name))


def _loaded(artefact: str, controller, folder, precision: str):
    if artefact == "c":
        compiler()
        to_c(controller, folder, "law", precision=precision)
        return load_c(folder)
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    return load_onnx(to_onnx(controller, folder / "law.onnx", precision=precision))


def _cases():
    for name in FLOAT32_BOUNDS:
        for artefact in ("c", "onnx"):
            for precision in ("float64", "float32"):
                fast = precision == "float64" and (artefact == "c") == (name == "nn_tracker")
                yield pytest.param(
                    name,
                    artefact,
                    precision,
                    marks=[] if fast else [pytest.mark.slow],
                    id=f"{name}-{artefact}-{precision}",
                )


@pytest.mark.parametrize(("name", "artefact", "precision"), list(_cases()))
def test_the_loaded_steady_twist_closes_the_loop_like_python(name, artefact, precision, tmp_path):
    drive = twist_table(name)
    loaded = _loaded(artefact, drive, tmp_path, precision)
    assert loaded.output == "twist" and loaded.precision == precision
    error = float(np.max(np.abs(twist_loop(TwistDrive(loaded)) - python_loop(name))))
    print(f"{artefact} {name} steady twist {precision}: max position difference {error:.3g} m")
    bound = FLOAT64_BOUND if precision == "float64" else FLOAT32_BOUNDS[name]
    assert np.isfinite(error) and error <= bound
    if precision == "float32":
        assert error > 0.0  # the float32 artefact really runs in single precision


def test_the_steady_twist_artefacts_say_what_they_return(tmp_path):
    compiler()
    drive = twist_table("nn_preview")
    header, source = to_c(drive, tmp_path / "c", "law")
    assert "double *twist, law_state *state_out);" in header.read_text()
    code = source.read_text()
    assert "law_steady_twist(voltages, twist);" in code
    # the law inside is not told the actuator's clip: law_applied holds no integrator
    applied = code.split("void law_applied(law_state *s, const double *voltages)")[1]
    assert "held" not in applied.split("}")[0]
    manifest = json.loads((tmp_path / "c" / "law.agvtrack-c.json").read_text())
    assert manifest["output"] == "twist" and manifest["law"] == "nn_preview"
    assert manifest["controller"] == "SteadyStateTwist" and manifest["n_preview"] == 5
    # the same artefact from the SteadyStateTwist itself; the voltage tracker's is unchanged
    again = to_c(drive.planner, tmp_path / "again", "law")
    assert [p.read_bytes() for p in (header, source)] == [p.read_bytes() for p in again]
    to_c(drive.planner.law, tmp_path / "volts", "law")
    assert "output" not in json.loads((tmp_path / "volts" / "law.agvtrack-c.json").read_text())
    pytest.importorskip("onnx")
    import onnx

    model = onnx.load(to_onnx(drive, tmp_path / "law.onnx"))
    assert [i.name for i in model.graph.input] == ["measurement", "reference", "preview", "state"]
    assert [o.name for o in model.graph.output] == ["twist", "state_out"]
    assert {p.key: p.value for p in model.metadata_props}["output"] == "twist"


def test_only_the_neural_trackers_export_inside_a_steady_twist(tmp_path):
    with pytest.raises(ConfigError, match="controller.law"):
        to_c(SteadyStateTwist(KanayamaController()), tmp_path / "c", "law")
    pytest.importorskip("onnx")
    with pytest.raises(ConfigError, match="controller.law"):
        to_onnx(SteadyStateTwist(KanayamaController()), tmp_path / "law.onnx")


#: Voltages on every branch of the closed form for a centre of mass 0.4 m ahead (threshold
#: -41.4 V of E_R + E_L): monotone, one root beyond the threshold, the middle one of three.
def _branch_voltages(vehicle: Vehicle) -> np.ndarray:
    rng = np.random.default_rng(3)
    twists = np.array([[-1.2, 0.9], [-1.0, -1.4], [-0.9, 1.3], [-1.5, 0.0], [-1.5, 0.05]])
    grid = np.c_[rng.uniform(-30.0, 30.0, 300), rng.uniform(-30.0, 30.0, 300)]
    return np.r_[vehicle.steady_voltages(twists[:, 0], twists[:, 1]), grid, [[0.0, 0.0]]]


def test_the_c_steady_twist_is_the_python_map_on_every_branch(tmp_path):
    """NAME_steady_twist (static in NAME.c, reached by including the source) against
    steady_twist, for a model whose three-root region lies inside ±24 V."""
    compiler()
    params = VehicleParams().replace(com_offset=0.4)
    vehicle = Vehicle(params)
    tracker = make_controller({"name": "nn_tracker"}, params)
    to_c(SteadyStateTwist(tracker, vehicle_params=params), tmp_path, "law")
    probe = tmp_path / "probe.c"
    probe.write_text(
        '#include "law.c"\n'
        "void probe(const double *voltages, double *twist) { law_steady_twist(voltages, twist); }\n"
    )
    library = build(tmp_path, [probe], "probe")
    library.probe.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    voltages = _branch_voltages(vehicle)
    m = SteadyTwistMap.of(vehicle)
    stiffness = m.beta + m.mu_over_alpha * voltages.sum(axis=1)
    assert np.any(stiffness < 0.0) and np.any(stiffness > 0.0)
    want = steady_twist(vehicle, voltages)
    got = np.empty_like(want)
    for k, row in enumerate(np.ascontiguousarray(voltages)):
        library.probe(row.ctypes.data, got[k].ctypes.data)
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)


def test_the_onnx_steady_twist_is_the_python_map_where_it_has_one_root(tmp_path):
    """The graph of SteadyTwistMap.twist (no float64 hyperbolic kernels in onnxruntime) against
    steady_twist; NaN for the middle root of three, which it does not compute."""
    onnx = pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    from agvtrack.export._onnx_laws import Builder, Tensor, _steady_twist

    for params in (VehicleParams(), VehicleParams().replace(com_offset=0.4)):
        vehicle = Vehicle(params)
        m = SteadyTwistMap.of(vehicle)
        g = Builder(onnx, np.float64)
        twist = _steady_twist(g, m, Tensor(g, "voltages"))
        g.nodes.append(onnx.helper.make_node("Identity", [twist.name], ["twist"]))
        double = onnx.TensorProto.DOUBLE
        graph = onnx.helper.make_graph(
            g.nodes,
            "steady_twist",
            [onnx.helper.make_tensor_value_info("voltages", double, ["B", 2])],
            [onnx.helper.make_tensor_value_info("twist", double, ["B", 2])],
            initializer=g.initializers,
        )
        model = onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)])
        model.ir_version = 8
        session = ort.InferenceSession(
            model.SerializeToString(), providers=["CPUExecutionProvider"]
        )
        voltages = _branch_voltages(vehicle)
        got = session.run(None, {"voltages": voltages})[0]
        want = steady_twist(vehicle, voltages)
        stiffness = m.beta + m.mu_over_alpha * voltages.sum(axis=1)
        root = np.sqrt(np.abs(stiffness) / (3.0 * m.cubic))
        ratio = (voltages[:, 0] - voltages[:, 1]) / (2.0 * m.cubic * root**3)
        three = (stiffness < 0.0) & (np.abs(ratio) <= 1.0)
        np.testing.assert_allclose(got[~three], want[~three], rtol=0.0, atol=1e-12)
        assert np.all(np.isnan(got[three, 1]))


def test_the_fmu_of_a_steady_twist_is_written_and_names_its_twist(tmp_path):
    """The FMU of a twist table (FMPy's agreement: test_export_fmu.py)."""
    import zipfile

    compiler()
    path = to_fmu(twist_table("nn_tracker"), tmp_path / "tracker.fmu")
    with zipfile.ZipFile(path) as fmu:
        description = fmu.read("modelDescription.xml").decode()
        wrapper = fmu.read("sources/fmi2_tracker.c").decode()
    assert 'name="v_c"' in description and 'name="omega_c"' in description
    assert "actuator_limit" not in description and "actuator_limit" not in wrapper
