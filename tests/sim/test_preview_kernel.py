"""The preview tracker's compiled law (family ``nn_preview``) against the NumPy loop.

The NumPy law of :class:`~agvtrack.control.preview_tracker.PreviewTrackerController` is the
reference: state, voltage and current trajectories of the compiled loop agree with it to
1e-12 relative to each component's range (as for every other family), for the shipped
parameters with and without a reference of the controller's own, forwards and in reverse,
per-member parameter vectors on per-member plants, at the voltage limit in both saturation
stages (``"steer"``, with runs that keep the steering behind a reference that needs nearly all
the voltage, and ``"clip"``; the integrators held per channel by the controller's own
limit and by the actuator's notification), with measurement noise and a plant
that differs from the model, a timed reference, the residuals of the training's closed-loop
Jacobian problem; and for drawn settings (a Hypothesis property, as
``test_kernel_agreement.py`` draws them for the other families).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_kernel_agreement import assert_loops_agree, run_settings, scales

from agvtrack.control.preview_tracker import PreviewTrackerController, load_weights
from agvtrack.sim import simulate
from agvtrack.sim.neural_kernels import NN_PREVIEW_LAW
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle, VehicleParams

# slow: compiles (or loads) the preview tracker's loops
pytestmark = pytest.mark.slow

DURATION = 4.0
NOISE = [1e-3, 1e-3, 2e-3, 2e-3, 1e-3]
OFFSETS = np.array([[0.05, -0.03, 0.1], [-0.1, 0.08, -0.2], [0.0, 0.15, 0.3]])


def _run_both(factory, reference, vehicle=None, **options):
    vehicle = Vehicle() if vehicle is None else vehicle
    options = {"duration": DURATION, "pose_offset": OFFSETS, "batch_size": 3, **options}
    compiled = simulate(vehicle, factory(), reference, kernel="auto", **options)
    numpy_loop = simulate(vehicle, factory(), reference, kernel="numpy", **options)
    return compiled, numpy_loop


@pytest.mark.parametrize("reverse", [False, True])
@pytest.mark.parametrize("own_reference", [False, True])
def test_shipped_law_agrees_forwards_and_in_reverse_with_and_without_its_reference(
    reverse: bool, own_reference: bool
) -> None:
    reference = Lemniscate(reverse=reverse)

    def controller() -> PreviewTrackerController:
        own = reference if own_reference else None
        return PreviewTrackerController.from_file(reference=own, voltage_limit=24.0)

    assert_loops_agree(*_run_both(controller, reference, voltage_limit=24.0))


def test_per_member_parameters_on_per_member_plants_agree() -> None:
    net, gains, _ = load_weights()
    theta = np.concatenate((net.get_params(), gains))
    rng = np.random.default_rng(4)
    thetas = theta * (1.0 + 0.05 * rng.uniform(-1.0, 1.0, (3, theta.size)))
    plants = Vehicle(VehicleParams(mass=np.array([20.0, 22.0, 25.0]), friction_linear=5.0))
    reference = Circle(duration=DURATION)

    def controller() -> PreviewTrackerController:
        return PreviewTrackerController(net, theta=thetas, reference=reference)

    compiled, numpy_loop = _run_both(controller, reference, plants)
    assert_loops_agree(compiled, numpy_loop)
    assert not np.array_equal(compiled.state[0], compiled.state[1])


@pytest.mark.parametrize("saturation", ["steer", "clip"])
@pytest.mark.parametrize("own_limit", [True, False])
def test_at_the_voltage_limit_the_integrators_hold_as_on_the_numpy_path(
    own_limit: bool, saturation: str
) -> None:
    # a wide start offset at 6 V: the voltages sit at the limit for a while, so the
    # conditional integration (the controller's own clip, or the actuator's notification when
    # the controller does not know the limit) decides the integrals
    net, _, _ = load_weights()
    reference = Lemniscate()

    def controller() -> PreviewTrackerController:
        limit = 6.0 if own_limit else None
        return PreviewTrackerController(
            net, (40.0, 60.0), reference=reference, voltage_limit=limit, saturation=saturation
        )

    offsets = np.array([[0.3, -0.3, 0.5], [-0.4, 0.2, -0.6], [0.2, 0.4, 1.0]])
    compiled, numpy_loop = _run_both(controller, reference, pose_offset=offsets, voltage_limit=6.0)
    assert_loops_agree(compiled, numpy_loop)
    at_limit = np.mean(np.abs(numpy_loop.voltages) >= 6.0 - 1e-12)
    assert at_limit > 0.05, at_limit


#: 1.2 m/s on a 7.64 m circle: 22.9 V of feed-forward in steady state, 1.1 V below 24 V.
FAST_CIRCLE = {"speed": 1.2, "period": 40.0, "clockwise": False, "duration": DURATION}
#: Starts behind that reference: the demand passes the limit while the reference needs
#: nearly all of it (the steering branch of ``saturation="steer"``).
BEHIND = np.array([[-0.3, 0.0, 0.0], [-0.2, 0.05, 0.05], [-0.4, -0.05, -0.1]])


def _counting_steered(controller: PreviewTrackerController) -> list[int]:
    """Count, on ``controller``, the members and samples whose demand kept its steering."""
    counts: list[int] = []
    limit_voltages = controller.limit_voltages

    def counted(voltages: np.ndarray, near_limit: np.ndarray):
        beyond = np.any(np.abs(voltages) > controller.voltage_limit, axis=1)
        counts.append(int(np.sum(near_limit & beyond)))
        return limit_voltages(voltages, near_limit)

    controller.limit_voltages = counted  # type: ignore[method-assign]
    return counts


@pytest.mark.parametrize("own_reference", [True, False])
@pytest.mark.parametrize("saturation", ["steer", "clip"])
def test_behind_a_reference_that_needs_nearly_all_the_voltage_both_stages_agree(
    saturation: str, own_reference: bool
) -> None:
    reference = Circle(**FAST_CIRCLE)

    def controller() -> PreviewTrackerController:
        own = reference if own_reference else None
        return PreviewTrackerController.from_file(
            reference=own, voltage_limit=24.0, saturation=saturation
        )

    options = {"duration": DURATION, "pose_offset": BEHIND, "batch_size": 3}
    numpy_controller = controller()
    steered = _counting_steered(numpy_controller)
    numpy_loop = simulate(
        Vehicle(), numpy_controller, reference, kernel="numpy", voltage_limit=24.0, **options
    )
    compiled = simulate(
        Vehicle(), controller(), reference, kernel="auto", voltage_limit=24.0, **options
    )
    assert compiled.info["kernel"] == "compiled"
    assert_loops_agree(compiled, numpy_loop)
    if saturation == "steer":
        assert sum(steered) > 1000, sum(steered)  # of 1200: mostly in the steering branch
    else:
        assert sum(steered) == 0


def test_per_member_parameters_in_the_steering_branch_agree() -> None:
    net, gains, _ = load_weights()
    theta = np.concatenate((net.get_params(), gains))
    rng = np.random.default_rng(5)
    thetas = theta * (1.0 + 0.05 * rng.uniform(-1.0, 1.0, (3, theta.size)))
    thetas[:, -2:] = [[40.0, 60.0], [20.0, 10.0], [0.0, 30.0]]  # a zero gain among them
    plants = Vehicle(VehicleParams(mass=np.array([20.0, 22.0, 24.0])))
    reference = Circle(**FAST_CIRCLE)

    def controller() -> PreviewTrackerController:
        return PreviewTrackerController(net, theta=thetas, reference=reference, voltage_limit=24.0)

    numpy_controller = controller()
    steered = _counting_steered(numpy_controller)
    options = {"duration": DURATION, "pose_offset": BEHIND, "batch_size": 3, "voltage_limit": 24.0}
    numpy_loop = simulate(plants, numpy_controller, reference, kernel="numpy", **options)
    compiled = simulate(plants, controller(), reference, kernel="auto", **options)
    assert compiled.info["kernel"] == "compiled"
    assert_loops_agree(compiled, numpy_loop)
    assert sum(steered) > 600, sum(steered)  # of 1200 member-samples


def test_noise_loads_and_a_plant_unlike_the_model_agree() -> None:
    plant = Vehicle(VehicleParams(armature_resistance=1.3 * VehicleParams().armature_resistance))
    reference = Lemniscate()
    loads = np.abs(np.random.default_rng(2).normal(0.05, 0.02, (3, 2)))

    def controller() -> PreviewTrackerController:
        return PreviewTrackerController.from_file(reference=reference, voltage_limit=24.0)

    assert_loops_agree(
        *_run_both(
            controller,
            reference,
            plant,
            voltage_limit=24.0,
            measurement_noise=NOISE,
            load_torque=loads,
            seed=3,
        )
    )


def test_slower_sampling_than_the_plant_step_agrees() -> None:
    reference = Circle(duration=DURATION)

    def controller() -> PreviewTrackerController:
        return PreviewTrackerController.from_file(reference=reference, sample_time=0.02)

    assert_loops_agree(*_run_both(controller, reference, dt=0.005, measurement_noise=NOISE))


def test_the_descriptor_carries_the_saturation_stage_the_kernel_compiles() -> None:
    from agvtrack.control.preview_tracker import STEERING_MARGIN

    for mode in ("steer", "clip"):
        law = PreviewTrackerController.from_file(voltage_limit=24.0, saturation=mode).law()
        assert (law.saturation, law.steering_margin) == (mode, STEERING_MARGIN)
    assert PreviewTrackerController.from_file().law().saturation == "steer"  # the default


def test_only_the_law_version_the_kernel_implements_runs_compiled(monkeypatch) -> None:
    assert PreviewTrackerController.KERNEL_LAW == NN_PREVIEW_LAW
    controller = PreviewTrackerController.from_file()
    assert simulate(Vehicle(), controller, Circle(), duration=0.2).info["kernel"] == "compiled"
    monkeypatch.setattr(PreviewTrackerController, "KERNEL_LAW", "changed")
    assert simulate(Vehicle(), controller, Circle(), duration=0.2).info["kernel"] == "numpy"

    class Louder(PreviewTrackerController):
        def step(self, obs):
            return 1.1 * super().step(obs)

    net, gains, _ = load_weights()
    assert simulate(Vehicle(), Louder(net, gains), Circle(), duration=0.2).info["kernel"] == "numpy"


@settings(max_examples=12, deadline=None)
@given(options=run_settings(), data=st.data())
def test_preview_kernel_agrees_with_the_numpy_loop(options: dict, data: st.DataObject) -> None:
    batch = options["batch_size"]
    net, gains, _ = load_weights()
    theta = np.concatenate((net.get_params(), gains))
    factor = scales(data.draw, batch, 0.9, 1.1)
    thetas = theta * np.reshape(factor, (-1, 1))  # one vector, or one per member
    known_limit = options["voltage_limit"] if data.draw(st.booleans()) else None
    saturation = data.draw(st.sampled_from(["steer", "clip"]))
    reverse = data.draw(st.booleans())
    reference = Lemniscate(reverse=reverse) if options["seed"] % 2 else Circle(reverse=reverse)
    own = reference if data.draw(st.booleans()) else None

    def controller() -> PreviewTrackerController:
        return PreviewTrackerController(
            net, theta=thetas, reference=own, voltage_limit=known_limit, saturation=saturation
        )

    compiled = simulate(Vehicle(), controller(), reference, kernel="auto", **options)
    numpy_loop = simulate(Vehicle(), controller(), reference, kernel="numpy", **options)
    assert_loops_agree(compiled, numpy_loop)


def test_a_timed_reference_of_its_own_agrees() -> None:
    # speed changes ahead: the preview table sees them coming, as the NumPy law does
    reference = Circle(duration=DURATION, speed_changes=[(1.0, 0.5), (3.0, 0.2)], speed_ramp=0.5)

    def controller() -> PreviewTrackerController:
        return PreviewTrackerController.from_file(reference=reference, voltage_limit=24.0)

    assert_loops_agree(*_run_both(controller, reference, voltage_limit=24.0))


def test_the_closed_loop_jacobian_problem_sees_the_same_residuals_on_both_loops(
    monkeypatch,
) -> None:
    """Stage 2 of the training: perturbed parameter vectors, one per batch member, each with
    the scenario's reference of its own; the same residuals from the kernel as from NumPy."""
    from dataclasses import replace

    import agvtrack.sim
    from agvtrack.experiments.preview_tracker import PREVIEW_TRAINING_SUITE
    from agvtrack.experiments.tracker import TrackerRunsProblem

    net, gains, _ = load_weights()

    def members(thetas: np.ndarray, scenario) -> PreviewTrackerController:
        reference = scenario.build_reference()
        return PreviewTrackerController(net, theta=thetas, reference=reference, voltage_limit=24.0)

    suite = tuple(replace(s, duration=2.0) for s in PREVIEW_TRAINING_SUITE[:3])
    problem = TrackerRunsProblem(net, suite, 2, 24.0, extra_draws=True, factory=members)
    theta = np.concatenate((net.get_params(), gains))
    thetas = theta + 1e-6 * np.eye(theta.size)[[0, 7, theta.size - 2, theta.size - 1]]
    original = agvtrack.sim.simulate
    kernels: list[str] = []

    def recorded(*args, **kwargs):
        result = original(*args, **kwargs)
        kernels.append(result.info["kernel"])
        return result

    monkeypatch.setattr(agvtrack.sim, "simulate", recorded)
    fast = problem.residuals(thetas)
    assert "compiled" in kernels
    monkeypatch.setattr(
        agvtrack.sim, "simulate", lambda *a, **k: original(*a, **{**k, "kernel": "numpy"})
    )
    slow = problem.residuals(thetas)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12 * np.abs(slow).max())


def test_a_fresh_narrow_network_agrees() -> None:
    # 4 hidden units: the output layer's sums take the short path of NumPy's pairwise order
    from agvtrack.control.preview_tracker import make_network

    net = make_network(4, seed=7)
    reference = Lemniscate(reverse=True)

    def controller() -> PreviewTrackerController:
        return PreviewTrackerController(net, (30.0, 20.0), reference=reference)

    assert_loops_agree(*_run_both(controller, reference, voltage_limit=24.0))
