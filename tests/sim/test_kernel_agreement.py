"""The compiled closed loop agrees with the NumPy loop for drawn settings, not only chosen ones.

Hypothesis draws the gains (shared or one per member), the fractional orders and realisation,
the topology and anti-windup, the actuator limit (the simulator's, and whether the controller
knows it), the measurement noise (level, own or common), the batch size, the initial pose
offsets, the seed and, for the position trackers, whether the reference is driven in reverse;
``simulate`` runs each draw with ``kernel="auto"`` (the compiled loop) and
``kernel="numpy"``. State, voltage and current trajectories agree to 1e-12 relative to each
component's range, as in ``test_kernels.py``, and divergence flags exactly.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack.control.fopid import DEFAULT_FOPID_GAINS, FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.lqr import LQRController
from agvtrack.control.pid import DEFAULT_GAINS, PIDController
from agvtrack.sim import SimResult, simulate
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle

#: Short runs: the loops either agree from the first sample on or not at all, and a short run
#: keeps the NumPy reference cheap enough for many draws.
DURATION = 1.0
TOLERANCE = 1e-12
#: Sensor noise pattern [m, m, rad, m/s, rad/s], scaled by the drawn level.
NOISE_PATTERN = np.array([1.0, 1.0, 2.0, 2.0, 1.0])
EXAMPLES = settings(max_examples=15, deadline=None)


def assert_loops_agree(compiled: SimResult, reference: SimResult) -> None:
    """The compiled run equals the NumPy run to :data:`TOLERANCE` relative per component."""
    assert compiled.info["kernel"] == "compiled"
    assert reference.info["kernel"] == "numpy"
    for name in ("state", "voltages", "currents"):
        a, b = getattr(compiled, name), getattr(reference, name)
        scale = np.maximum(np.max(np.abs(b), axis=(0, 1)), 1e-300)
        worst = np.max(np.abs(a - b), axis=(0, 1)) / scale
        assert np.all(worst <= TOLERANCE), f"{name}: relative differences {worst}"
    np.testing.assert_array_equal(compiled.diverged, reference.diverged)


@st.composite
def run_settings(draw: st.DrawFn) -> dict:
    """The simulator's options for one draw, and the batch size."""
    batch = draw(st.integers(1, 5))
    seed = draw(st.integers(0, 2**16))
    offsets = np.random.default_rng(seed).normal(0.0, draw(st.floats(0.0, 0.05)), (batch, 3))
    noise_level = draw(st.sampled_from([0.0, 1e-4, 1e-3, 3e-3]))
    options = dict(
        duration=DURATION,
        batch_size=batch,
        pose_offset=offsets,
        voltage_limit=draw(st.one_of(st.none(), st.floats(6.0, 24.0))),
        seed=seed,
        on_divergence="flag",
    )
    if noise_level > 0:
        options["measurement_noise"] = noise_level * NOISE_PATTERN
        options["common_noise"] = draw(st.booleans())
    return options


def scales(draw: st.DrawFn, batch: int, low: float = 0.7, high: float = 1.3) -> float | np.ndarray:
    """A factor on a tuned gain: one for the batch, or one per member."""
    if batch > 1 and draw(st.booleans()):
        return np.array(draw(st.lists(st.floats(low, high), min_size=batch, max_size=batch)))
    return draw(st.floats(low, high))


def scaled_gains(draw: st.DrawFn, gains, batch: int, fractional: bool = False):
    """Tuned gains of one loop, each scaled by a drawn factor; drawn orders for a FOPID loop."""
    changes = {name: getattr(gains, name) * scales(draw, batch) for name in ("kp", "ki", "kd")}
    if fractional:
        changes |= {name: scales(draw, batch, 0.5, 1.5) for name in ("lam", "mu")}
    return replace(gains, **changes)


def run_both(
    controller_factory, options: dict, reverse: bool = False
) -> tuple[SimResult, SimResult]:
    reference = Lemniscate(reverse=reverse) if options["seed"] % 2 else Circle(reverse=reverse)
    compiled = simulate(Vehicle(), controller_factory(), reference, kernel="auto", **options)
    numpy_loop = simulate(Vehicle(), controller_factory(), reference, kernel="numpy", **options)
    return compiled, numpy_loop


@EXAMPLES
@given(options=run_settings(), data=st.data())
def test_pid_kernel_agrees_with_the_numpy_loop(options: dict, data: st.DataObject) -> None:
    batch = options["batch_size"]
    topology = data.draw(st.sampled_from(["paper", "mixer"]))
    tuned = DEFAULT_GAINS[topology]
    heading = scaled_gains(data.draw, tuned["heading"], batch)
    speed = scaled_gains(data.draw, tuned["speed"], batch)
    anti_windup = data.draw(st.sampled_from(["clamp", "back_calculation", "none"]))
    known_limit = options["voltage_limit"] if data.draw(st.booleans()) else None

    def controller() -> PIDController:
        return PIDController(
            heading,
            speed,
            topology=topology,
            anti_windup=anti_windup,
            voltage_limit=known_limit,
        )

    assert_loops_agree(*run_both(controller, options))


@EXAMPLES
@given(options=run_settings(), data=st.data())
def test_fopid_kernel_agrees_with_the_numpy_loop(options: dict, data: st.DataObject) -> None:
    batch = options["batch_size"]
    topology = data.draw(st.sampled_from(["paper", "mixer"]))
    tuned = DEFAULT_FOPID_GAINS[topology]
    heading = scaled_gains(data.draw, tuned["heading"], batch, fractional=True)
    speed = scaled_gains(data.draw, tuned["speed"], batch, fractional=True)
    realization = data.draw(st.sampled_from(["oustaloup", "refined", "gl"]))
    operators = {"realization": realization}
    if realization == "gl":
        operators["gl_memory"] = data.draw(st.sampled_from([None, 0.3]))
        operators["gl_order"] = data.draw(st.sampled_from([1, 2, 3]))
    else:
        operators["n"] = data.draw(st.integers(2, 6))
    known_limit = options["voltage_limit"] if data.draw(st.booleans()) else None

    def controller() -> FOPIDController:
        return FOPIDController(
            heading, speed, topology=topology, voltage_limit=known_limit, **operators
        )

    assert_loops_agree(*run_both(controller, options))


@EXAMPLES
@given(options=run_settings(), data=st.data())
def test_kanayama_kernel_agrees_with_the_numpy_loop(options: dict, data: st.DataObject) -> None:
    batch = options["batch_size"]
    gains = {
        "kx": 1.0 * scales(data.draw, batch, 0.5, 2.0),
        "ky": 16.0 * scales(data.draw, batch, 0.5, 2.0),
        "ktheta": 8.0 * scales(data.draw, batch, 0.5, 2.0),
        "k4": 5.0 * scales(data.draw, batch, 0.5, 2.0),
    }
    known_limit = options["voltage_limit"] if data.draw(st.booleans()) else None

    reverse = data.draw(st.booleans())

    def controller() -> KanayamaController:
        return KanayamaController(voltage_limit=known_limit, **gains)

    assert_loops_agree(*run_both(controller, options, reverse))


@settings(max_examples=10, deadline=None)
@given(options=run_settings(), data=st.data())
def test_lqr_kernel_agrees_with_the_numpy_loop(options: dict, data: st.DataObject) -> None:
    # a coarse grid keeps the two gain tables (forwards, reversing) of each design cheap
    batch = options["batch_size"]
    weights = {
        name: LQRController.DEFAULTS[name] * scales(data.draw, batch, 0.2, 5.0)
        for name in ("q_along", "q_cross", "q_heading", "r_voltage")
    }
    known_limit = options["voltage_limit"] if data.draw(st.booleans()) else None
    reverse = data.draw(st.booleans())

    def controller() -> LQRController:
        return LQRController(voltage_limit=known_limit, grid=(5, 6), **weights)

    assert_loops_agree(*run_both(controller, options, reverse))
