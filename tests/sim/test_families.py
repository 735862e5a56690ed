"""The protocol between controllers and the compiled loop: declared families and their packers.

A controller class names the family of the compiled loop it implements (``compiled_law``);
the simulator selects the packer by that name and knows no concrete class. Only the class that
declares the family qualifies: its subclasses run on the NumPy path.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import numpy as np
import pytest

import agvtrack.control
from agvtrack.control.base import (
    CHANNEL_MLP,
    CHANNEL_PID,
    FEATURE_EXTRACTOR,
    Channel,
    Controller,
    compiled_law_of,
)
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.nn_tracker import (
    FEATURE_SCALES,
    OUTPUT_SCALE,
    NNTrackerController,
    load_shipped,
)
from agvtrack.control.pid import PIDChannel, PIDController
from agvtrack.sim._families import FAMILIES
from agvtrack.sim.kernels import _PACKERS, VoltageReplay, kernel_spec
from agvtrack.vehicle import Vehicle, VehicleParams


def _declaring_classes() -> dict[str, type]:
    """Every class of :mod:`agvtrack.control` that declares ``compiled_law`` itself."""
    found: dict[str, type] = {}
    for module_info in pkgutil.iter_modules(agvtrack.control.__path__):
        module = importlib.import_module(f"agvtrack.control.{module_info.name}")
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == module.__name__ and "compiled_law" in vars(cls):
                found[cls.__qualname__] = cls
    return found


def test_every_declared_controller_family_has_a_packer_and_every_family_a_controller() -> None:
    classes = _declaring_classes()
    controllers = {
        name: vars(cls)["compiled_law"]
        for name, cls in classes.items()
        if issubclass(cls, Controller) and vars(cls)["compiled_law"] is not None
    }
    assert controllers == {
        "TwoLoopController": "two_loop",
        "PIDController": "two_loop",
        "FOPIDController": "two_loop",
        "KanayamaController": "kanayama",
        "LQRController": "lqr",
        "PurePursuitController": "pure_pursuit",
        "NeuralController": "neural",
        "OnlineNeuralController": "online_neural",
        "NNTrackerController": "nn_tracker",
        "TeacherRecorder": "teacher_record",
        "PreviewTrackerController": "nn_preview",
    }
    # every family but the voltage replay (the simulator's own measuring device, no controller)
    assert VoltageReplay.compiled_law == "replay"
    assert set(controllers.values()) | {"replay"} == set(FAMILIES) == set(_PACKERS)
    channels = {
        name: vars(cls)["compiled_law"]
        for name, cls in classes.items()
        if not issubclass(cls, Controller) and vars(cls)["compiled_law"] is not None
    }
    assert channels == {
        "PIDChannel": CHANNEL_PID,
        "FOPIDChannel": CHANNEL_PID,
        "NeuralChannel": CHANNEL_MLP,
        "FeatureExtractor": FEATURE_EXTRACTOR,
    }
    assert all(issubclass(classes[name], Channel) for name in ("PIDChannel", "NeuralChannel"))


def test_a_subclass_inherits_no_compiled_law() -> None:
    class Louder(PIDController):
        pass

    class Declared(PIDController):
        compiled_law = "two_loop"

    class Quieter(PIDChannel):
        pass

    assert compiled_law_of(PIDController.default("paper")) == "two_loop"
    assert compiled_law_of(Louder.default("paper")) is None
    assert compiled_law_of(Declared.default("paper")) == "two_loop"
    assert compiled_law_of(PIDChannel(kp=1.0)) == CHANNEL_PID
    assert compiled_law_of(Quieter(kp=1.0)) is None
    assert compiled_law_of(object()) is None


def test_a_two_loop_controller_with_a_channel_of_no_compiled_law_has_no_kernel() -> None:
    from agvtrack.control.base import TwoLoopController

    class Quieter(PIDChannel):
        def step(self, error, dt):
            return 0.5 * super().step(error, dt)

    plain = TwoLoopController(PIDChannel(kp=2.0), PIDChannel(kp=1.0))
    plain.reset(1)
    assert kernel_spec(plain, 1, 10).family == "two_loop"
    quieter = TwoLoopController(Quieter(kp=2.0), PIDChannel(kp=1.0))
    quieter.reset(1)
    assert kernel_spec(quieter, 1, 10) is None


def test_the_kanayama_law_describes_the_controller() -> None:
    model = Vehicle(VehicleParams(mass=np.array([20.0, 25.0])))
    ctrl = KanayamaController(model, kx=np.array([1.0, 2.0]), ky=3.0, voltage_limit=9.0)
    law = ctrl.law()
    np.testing.assert_array_equal(law.kx, [1.0, 2.0])
    assert (law.ky, law.ktheta, law.k4, law.voltage_limit) == (3.0, 8.0, 5.0, 9.0)
    assert law.model is ctrl.vehicle


def test_the_tracker_law_describes_the_controller(monkeypatch) -> None:
    net, _ = load_shipped()
    ctrl = NNTrackerController(net, voltage_limit=11.0)
    law = ctrl.law()
    assert law.version == NNTrackerController.KERNEL_LAW
    assert law.layer_sizes == tuple(net.sizes)
    np.testing.assert_array_equal(law.weights, ctrl.theta)
    np.testing.assert_array_equal(law.feature_scales, FEATURE_SCALES)
    assert (law.output_scale, law.voltage_limit) == (OUTPUT_SCALE, 11.0)
    assert law.model is ctrl.vehicle
    monkeypatch.delattr(NNTrackerController, "KERNEL_LAW")
    assert ctrl.law().version is None


@pytest.mark.parametrize("memory", [None, 6])
def test_the_grunwald_letnikov_weights_are_the_streams_own(memory: int | None) -> None:
    """The public weights the packer reads give the stream's output on a history."""
    from agvtrack.fractional import GLStream

    stream = GLStream(np.array([0.5, -0.3]), 0.01, memory, batch_size=2)
    signal = np.random.default_rng(0).normal(size=(2, 10))
    for k in range(signal.shape[1]):
        y = stream.step(signal[:, k])
    n = signal.shape[1] if memory is None else memory
    weights = stream.weights(n)
    assert weights.shape == (2, n)
    expected = np.einsum("bi,bi->b", signal[:, ::-1][:, :n], weights)
    np.testing.assert_allclose(y, expected, rtol=1e-12)
