"""FMI 2.0 co-simulation FMUs: FMPy reads and simulates them, their outputs are the Python step's.

The tests that run an FMU need FMPy (``pip install fmpy``); without it they are skipped.
"""

from __future__ import annotations

import numpy as np
import pytest
from export_cbuild import compiler
from export_helpers import loop_nets

from agvtrack.control import make_controller
from agvtrack.control.base import Controller, Observation
from agvtrack.control.fopid import FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.lqr import LQRController
from agvtrack.control.neural import NeuralController
from agvtrack.control.nn_tracker import NNTrackerController
from agvtrack.control.pid import PIDController
from agvtrack.control.pure_pursuit import PurePursuitController
from agvtrack.control.twist import SteadyStateTwist, TwistDrive
from agvtrack.errors import ConfigError
from agvtrack.export import to_fmu
from agvtrack.export.fmu import ACTUATOR_LIMIT
from agvtrack.sim import simulate
from agvtrack.trajectory import Lemniscate
from agvtrack.vehicle import Vehicle


def needs_fmpy():
    """FMPy, or a skip of the test without it."""
    return pytest.importorskip("fmpy")


CONTROLLERS = {
    "pid": lambda: PIDController.default("mixer", voltage_limit=12.0),
    "fopid": lambda: FOPIDController.default("paper", voltage_limit=12.0),
    "nn": lambda: NeuralController(*loop_nets(), voltage_limit=12.0),
    "kanayama": lambda: KanayamaController(voltage_limit=20.0),
    "lqr": lambda: LQRController.default(None),
    "pure_pursuit": lambda: PurePursuitController.default(None, reference=Lemniscate()),
    "nn_tracker": lambda: NNTrackerController.from_file(None),
}


class Recorder(Controller):
    """Runs a controller and records what it saw and returned at every sample."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.sample_time = inner.sample_time
        self.name = inner.name
        self.output = getattr(inner, "output", "voltage")  # a twist law's records its twist
        self.inputs: list[np.ndarray] = []
        self.outputs: list[np.ndarray] = []

    def reset(self, batch_size: int) -> None:
        self.inner.reset(batch_size)

    def step(self, obs: Observation) -> np.ndarray:
        voltages = self.inner.step(obs)
        ref = obs.reference
        fields = [ref.x, ref.y, ref.theta, ref.v, ref.omega, ref.dv, ref.domega]
        self.inputs.append(np.r_[obs.state[0, :5], [float(f) for f in fields]])
        self.outputs.append(np.array(voltages[0]))
        return voltages

    def applied(self, voltages: np.ndarray) -> None:
        self.inner.applied(voltages)


def recorded_loop(controller) -> tuple[np.ndarray, np.ndarray]:
    """What ``controller`` saw and returned on 3 s of the lemniscate at 24 V (a twist law's
    twist, with the TwistDrive below it)."""
    recorder = Recorder(controller)
    simulate(
        Vehicle(),
        TwistDrive(recorder) if recorder.output == "twist" else recorder,
        Lemniscate(),
        duration=3.0,
        pose_offset=np.array([0.15, -0.1, 0.2]),
        voltage_limit=24.0,
        kernel="numpy",
    )
    return np.array(recorder.inputs), np.array(recorder.outputs)


def fmu_outputs(path, inputs: np.ndarray, step: float, twist: bool = False) -> np.ndarray:
    """Step the FMU with FMPy's low-level FMU2Slave through the recorded inputs (a voltage
    law's with its actuator limit at 24 V; a twist law's FMU has none)."""
    needs_fmpy()
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    description = read_model_description(str(path), validate=True)
    folder = extract(str(path))
    slave = FMU2Slave(
        guid=description.guid,
        unzipDirectory=folder,
        modelIdentifier=description.coSimulation.modelIdentifier,
        instanceName="controller",
    )
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    if not twist:
        slave.setReal([ACTUATOR_LIMIT], [24.0])  # the simulator's actuator clips at 24 V
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    out = np.empty((len(inputs), 2))
    for k, row in enumerate(inputs):
        slave.setReal(list(range(12)), list(row))
        slave.doStep(currentCommunicationPoint=k * step, communicationStepSize=step)
        out[k] = slave.getReal([12, 13])
    slave.terminate()
    slave.freeInstance()
    return out


@pytest.mark.slow
@pytest.mark.parametrize("key", list(CONTROLLERS))
def test_fmu_outputs_are_the_python_step(key, tmp_path):
    needs_fmpy()
    compiler()
    controller = CONTROLLERS[key]()
    if isinstance(controller, LQRController):
        controller.reset(1)
    path = to_fmu(controller, tmp_path / "ctl.fmu")
    inputs, want = recorded_loop(controller)
    got = fmu_outputs(path, inputs, controller.sample_time)
    assert np.max(np.abs(got - want)) <= 1e-9 * max(1.0, float(np.max(np.abs(want))))


def test_fmpy_simulates_the_fmu(tmp_path):
    fmpy = needs_fmpy()
    compiler()
    controller = KanayamaController(voltage_limit=20.0)
    path = to_fmu(controller, tmp_path / "kanayama.fmu", precision="float32")
    inputs, want = recorded_loop(controller)
    got = fmu_outputs(path, inputs, controller.sample_time)
    assert 0.0 < np.max(np.abs(got - want)) <= 1e-4 * float(np.max(np.abs(want)))  # float32
    # FMPy's own simulation loop, with inputs held as a signal over time
    t = np.arange(len(inputs)) * controller.sample_time
    names = ["x", "y", "theta", "v", "omega", "x_r", "y_r", "theta_r", "v_r", "omega_r", "dv_r",
             "domega_r"]  # fmt: skip
    signal = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in names])
    signal["time"] = t
    for i, n in enumerate(names):
        signal[n] = inputs[:, i]
    result = fmpy.simulate_fmu(
        str(path), stop_time=float(t[-1]), step_size=controller.sample_time, input=signal
    )
    assert result.dtype.names == ("time", "E_R", "E_L")
    assert np.all(np.isfinite(result["E_R"])) and np.max(np.abs(result["E_R"])) > 0.0


def test_fmu_refusals(tmp_path):
    with pytest.raises(ConfigError, match=".fmu"):
        to_fmu(KanayamaController(), tmp_path / "k.zip")
    with pytest.raises(ConfigError, match="name"):
        to_fmu(KanayamaController(), tmp_path / "not-an-identifier.fmu")


def test_fmu_archive_without_fmpy(tmp_path):
    """The archive holds what FMI 2.0 asks for, and replaces only an earlier export."""
    import zipfile

    compiler()
    path = to_fmu(KanayamaController(), tmp_path / "kanayama.fmu")
    with zipfile.ZipFile(path) as fmu:
        names = set(fmu.namelist())
        description = fmu.read("modelDescription.xml").decode()
    assert {
        "modelDescription.xml",
        "binaries/linux64/kanayama.so",
        "sources/kanayama.c",
        "sources/kanayama.h",
        "sources/fmi2_kanayama.c",
    } <= names
    assert 'modelIdentifier="kanayama"' in description and 'stepSize="0.01"' in description
    to_fmu(KanayamaController(kx=2.0), path)  # an earlier export: replaced
    (tmp_path / "other.fmu").write_bytes(b"someone else's")
    with pytest.raises(ConfigError, match="force"):
        to_fmu(KanayamaController(), tmp_path / "other.fmu")


TWIST_CONTROLLERS = {
    "kanayama": lambda: KanayamaController(output="twist"),
    "lqr": lambda: LQRController(output="twist"),
    "pure_pursuit": lambda: PurePursuitController(reference=Lemniscate(), output="twist"),
    "nn_tracker": lambda: SteadyStateTwist(NNTrackerController.from_file(None)),
    "nn_preview": lambda: make_controller({"name": "nn_preview", "output": "twist"}, None),
}


@pytest.mark.parametrize(
    "key", [k if k == "nn_tracker" else pytest.param(k, marks=pytest.mark.slow)
            for k in TWIST_CONTROLLERS]
)  # fmt: skip
def test_a_twist_fmu_outputs_the_python_twist(key, tmp_path):
    """A twist law's FMU (or a TwistDrive's, the table of output = "twist"): outputs v_c, omega_c
    [m/s, rad/s], equal to the Python law's twist over a closed loop through its TwistDrive."""
    needs_fmpy()
    compiler()
    from fmpy import read_model_description

    controller = TWIST_CONTROLLERS[key]()
    if isinstance(controller, LQRController):
        controller.reset(1)
    path = to_fmu(controller, tmp_path / "twist.fmu")
    description = read_model_description(str(path), validate=True)
    outputs = [v for v in description.modelVariables if v.causality == "output"]
    assert [(v.name, v.unit, v.valueReference) for v in outputs] == [
        ("v_c", "m/s", 12), ("omega_c", "rad/s", 13)
    ]  # fmt: skip
    assert "actuator_limit" not in {v.name for v in description.modelVariables}
    law = controller.planner if isinstance(controller, TwistDrive) else controller
    inputs, want = recorded_loop(law)
    got = fmu_outputs(path, inputs, law.sample_time, twist=True)
    assert np.max(np.abs(got - want)) <= 1e-9 * max(1.0, float(np.max(np.abs(want))))


def test_fmpy_simulates_a_twist_fmu_and_the_command_line_writes_one(tmp_path):
    fmpy = needs_fmpy()
    compiler()
    from typer.testing import CliRunner

    from agvtrack.cli import app

    table = tmp_path / "run.toml"
    table.write_text('[controller]\nname = "nn_tracker"\noutput = "twist"\n')
    path = tmp_path / "tracker.fmu"
    result = CliRunner().invoke(
        app, ["export", str(table), "--format", "fmu", "--out", str(path)]
    )
    assert result.exit_code == 0, result.output
    law = make_controller({"name": "nn_tracker", "output": "twist"}, None).planner
    inputs, want = recorded_loop(law)
    t = np.arange(len(inputs)) * law.sample_time
    names = ["x", "y", "theta", "v", "omega", "x_r", "y_r", "theta_r", "v_r", "omega_r", "dv_r",
             "domega_r"]  # fmt: skip
    signal = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in names])
    signal["time"] = t
    for i, n in enumerate(names):
        signal[n] = inputs[:, i]
    result = fmpy.simulate_fmu(
        str(path), stop_time=float(t[-1]), step_size=law.sample_time, input=signal
    )
    assert result.dtype.names == ("time", "v_c", "omega_c")
    assert np.all(np.isfinite(result["v_c"])) and np.max(np.abs(result["v_c"])) > 0.1
