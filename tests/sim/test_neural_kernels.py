"""The neural controllers' compiled laws against the NumPy loop (the reference implementation).

NeuralController (FOPID features of every realisation, tapped delays, removeconstantrows and
mapminmax processing, every transfer function, shared and per-member weights) and
NNTrackerController (shared and per-member weights, per-member model), batch sizes 1 and 7,
with measurement noise, the simulator's and the controller's voltage limits, load torques and
per-member vehicle parameters: state, voltage and current trajectories agree to 1e-12 relative
(to each component's range). Controllers the kernels do not implement run the NumPy loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from agvtrack.control.fopid import FOPIDController
from agvtrack.control.neural import NeuralController, OnlineLMSettings, OnlineNeuralController
from agvtrack.control.nn_tracker import NNTrackerController, load_shipped, make_network
from agvtrack.experiments.closed_loop import ClosedLoopProblem
from agvtrack.nn import MLP
from agvtrack.sim import simulate
from agvtrack.sim.neural_kernels import NN_TRACKER_LAW
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle, VehicleParams

# slow: compiles (or loads) the neural kernel families
pytestmark = pytest.mark.slow

DURATION = 4.0
NOISE = [1e-3, 1e-3, 2e-3, 2e-3, 1e-3]


def _assert_agree(fast, slow, tol: float = 1e-12) -> None:
    assert fast.info["kernel"] == "compiled"
    assert slow.info["kernel"] == "numpy"
    for name in ("state", "voltages", "currents"):
        a, b = getattr(fast, name), getattr(slow, name)
        scale = np.maximum(np.max(np.abs(b), axis=(0, 1)), 1e-300)
        worst = np.max(np.abs(a - b), axis=(0, 1)) / scale
        assert np.all(worst <= tol), f"{name}: relative differences {worst}"
    np.testing.assert_array_equal(fast.diverged, slow.diverged)


def _fopid_like(sizes, transfer, gains, span, seed: int, constant: int | None = None) -> MLP:
    """A configured network close to ``gains · [e, I, D]`` on a box of features.

    The hidden layers keep their initial weights; the output layer is the least-squares fit
    (through the inverse of a ``tansig`` output). ``constant``: a feature held at zero in the
    fitting data, which ``removeconstantrows`` then drops.
    """
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (400, 3)) * np.asarray(span)
    if constant is not None:
        x[:, constant] = 0.0
    y = (x @ np.asarray(gains, dtype=float))[:, None]
    net = MLP(sizes, transfer, seed=seed).configure(x, y)
    xp, yp = net.process_inputs(x), net.process_targets(y)
    ws, bs = net.unpack()
    a = xp
    for w, b, tf in zip(ws[:-1], bs[:-1], net._tf[:-1], strict=True):
        a = tf.apply(a @ w.T + b)
    target = yp if net.transfer[-1] == "purelin" else np.arctanh(0.95 * yp)
    solution, *_ = np.linalg.lstsq(np.c_[a, np.ones(len(a))], target, rcond=None)
    ws[-1][...] = solution[:-1].T
    bs[-1][...] = solution[-1]
    return net


def _gains(topology: str) -> tuple[list[float], list[float]]:
    teacher = FOPIDController.default(topology)
    return (
        [teacher.heading.kp, teacher.heading.ki, teacher.heading.kd],
        [teacher.speed.kp, teacher.speed.ki, teacher.speed.kd],
    )


def _nets(topology: str = "paper", variant: str = "paper"):
    heading, speed = _gains(topology)
    if variant == "paper":
        return (
            _fopid_like((3, 7, 1), ("tansig", "purelin"), heading, [0.5, 0.5, 5.0], 1),
            _fopid_like((3, 10, 1), ("tansig", "purelin"), speed, [0.3, 0.3, 3.0], 2),
        )
    # every transfer function, two hidden layers, a tansig output, a dropped constant input
    return (
        _fopid_like((3, 6, 4, 1), ("logsig", "poslin", "purelin"), heading, [0.5, 0.5, 5], 3),
        _fopid_like((3, 8, 1), ("tansig", "tansig"), speed, [0.3, 0.3, 3.0], 4, constant=1),
    )


def _neural_controllers(batch: int) -> dict[str, object]:
    def per_member(ctrl: NeuralController, seed: int) -> NeuralController:
        rng = np.random.default_rng(seed)
        theta = ctrl.get_params() * (1.0 + 0.05 * rng.uniform(-1, 1, (batch, ctrl.n_params)))
        ctrl.set_member_params(theta)
        return ctrl

    return {
        "nn-paper-oustaloup": lambda: NeuralController(*_nets()),
        "nn-paper-per-member-weights": lambda: per_member(NeuralController(*_nets()), 1),
        "nn-mixer-refined-controller-limit": lambda: NeuralController(
            *_nets("mixer"),
            topology="mixer",
            voltage_limit=10.0,
            feature_options={
                loop: {**options, "realization": "refined"}
                for loop, options in _default_options("mixer").items()
            },
        ),
        "nn-gl-features-per-member": lambda: per_member(
            NeuralController(
                *_nets(),
                feature_options={
                    loop: {**options, "realization": "gl"}
                    for loop, options in _default_options("paper").items()
                },
            ),
            2,
        ),
        "nn-every-transfer-and-processing": lambda: per_member(
            NeuralController(*_nets(variant="other")), 3
        ),
        "nn-delay-features": lambda: NeuralController(*_nets(), features="delays"),
    }


def _default_options(topology: str) -> dict:
    from agvtrack.control.neural import default_feature_options

    return default_feature_options(topology)


def _tracker_controllers(batch: int) -> dict[str, object]:
    net, _ = load_shipped()

    def spread(value: float, seed: int) -> np.ndarray | float:
        rng = np.random.default_rng(seed)
        return value * (1.0 + 0.2 * rng.uniform(-1, 1, batch)) if batch > 1 else value

    def per_member_theta() -> np.ndarray:
        rng = np.random.default_rng(5)
        return net.get_params() + 0.05 * rng.normal(size=(batch, net.n_params))

    return {
        "tracker-shipped": lambda: NNTrackerController(net),
        "tracker-per-member-weights-and-model": lambda: NNTrackerController(
            net,
            VehicleParams(mass=spread(22.0, 1), friction_linear=spread(5.0, 2)),
            theta=per_member_theta(),
            voltage_limit=10.0,
        ),
        "tracker-fresh-network": lambda: NNTrackerController(make_network(6, seed=3)),
    }


def _all_controllers(batch: int) -> dict[str, object]:
    return {**_neural_controllers(batch), **_tracker_controllers(batch)}


NAMES = sorted(_all_controllers(1))


def _spread_run(rng, batch: int, seed: int):
    """A vehicle with per-member mass (B > 1) and the options of a run with start offsets, the
    simulator's 12 V limit, measurement noise and per-member load torques."""
    params = VehicleParams(mass=20.0 + rng.uniform(-2, 2, batch)) if batch > 1 else None
    options = dict(
        duration=DURATION,
        batch_size=batch,
        pose_offset=rng.normal(0.0, 0.05, (batch, 3)),
        voltage_limit=12.0,
        measurement_noise=NOISE,
        load_torque=np.abs(rng.normal(0.05, 0.02, (batch, 2))),
        seed=seed,
    )
    return Vehicle(params), options


@pytest.mark.parametrize("batch", [1, 7])
@pytest.mark.parametrize("name", NAMES)
def test_kernel_equals_numpy_loop_with_noise_saturation_loads(name: str, batch: int) -> None:
    make = _all_controllers(batch)[name]
    vehicle, options = _spread_run(np.random.default_rng(3), batch, seed=5)
    fast = simulate(vehicle, make(), Circle(), kernel="auto", **options)
    slow = simulate(vehicle, make(), Circle(), kernel="numpy", **options)
    _assert_agree(fast, slow)
    assert np.any(np.abs(slow.voltages) >= 10.0)  # a limit was reached


@pytest.mark.parametrize("name", ["nn-paper-per-member-weights", "tracker-shipped"])
def test_kernel_equals_numpy_with_common_noise_time_varying_load_and_slower_sampling(
    name: str,
) -> None:
    make = _all_controllers(7)[name]

    def load(t: float) -> np.ndarray:
        return np.array([0.1 * np.sin(t), 0.05 + 0.02 * t])

    options = dict(
        duration=DURATION,
        dt=0.005,
        batch_size=7,
        pose_offset=np.random.default_rng(1).normal(0.0, 0.05, (7, 3)),
        measurement_noise=NOISE,
        common_noise=True,
        load_torque=load,
    )
    fast = simulate(Vehicle(), make(), Lemniscate(), kernel="auto", **options)
    slow = simulate(Vehicle(), make(), Lemniscate(), kernel="numpy", **options)
    _assert_agree(fast, slow)


def test_closed_loop_jacobian_problem_sees_the_same_residuals_on_both_loops(monkeypatch) -> None:
    """The closed-loop LM's batched run of perturbed weights (per-member weights, flagged
    divergence): the same residuals from the kernel as from the NumPy loop."""
    import importlib

    ctrl = NeuralController(*_nets())
    problem = ClosedLoopProblem(ctrl, Vehicle(), Circle(duration=2.0), duration=2.0, subsample=5)
    theta = ctrl.get_params() + 1e-6 * np.eye(ctrl.n_params)[:9]
    fast = problem.run(theta)
    simulate_module = importlib.import_module("agvtrack.sim.simulate")
    original = simulate_module.simulate
    monkeypatch.setattr(
        "agvtrack.experiments.closed_loop.simulate",
        lambda *a, **k: original(*a, **{**k, "kernel": "numpy"}),
    )
    slow = problem.run(theta)
    _assert_agree(fast, slow)
    r_fast, r_slow = problem.residuals_of(fast), problem.residuals_of(slow)
    np.testing.assert_allclose(r_fast, r_slow, rtol=0, atol=1e-12 * np.abs(r_slow).max())


def _online(batch: int, settings: OnlineLMSettings, topology: str = "paper", **kwargs):
    heading, speed = _nets(topology)
    teacher = FOPIDController.default(topology, voltage_limit=kwargs.get("voltage_limit"))
    return OnlineNeuralController(heading, speed, teacher, settings, topology=topology, **kwargs)


ONLINE_CASES = {
    "paper-fopid-targets": dict(settings=dict(target="fopid")),
    "mixer-error-targets-controller-limit": dict(
        settings=dict(target="error"), topology="mixer", voltage_limit=10.0
    ),
}


@pytest.mark.parametrize("batch", [1, 7])
@pytest.mark.parametrize("case", sorted(ONLINE_CASES))
def test_online_law_and_its_record_equal_the_numpy_loop(case: str, batch: int) -> None:
    """The online controller's compiled law (network, teacher, the samples it records) with
    no update in the run: the same trajectories and the same windows as its ``step`` (noise,
    saturation, loads, per-member mass)."""
    spec = ONLINE_CASES[case]
    # min_samples above the run's 400 samples: every sample is pushed, none updates
    settings = OnlineLMSettings(window=500, min_samples=500, **spec["settings"])
    extra = {k: v for k, v in spec.items() if k != "settings"}
    rng = np.random.default_rng(4)
    vehicle, options = _spread_run(rng, batch, seed=2)
    fast_ctrl, slow_ctrl = _online(batch, settings, **extra), _online(batch, settings, **extra)
    fast = simulate(vehicle, fast_ctrl, Circle(), kernel="auto", **options)
    slow = simulate(vehicle, slow_ctrl, Circle(), kernel="numpy", **options)
    _assert_agree(fast, slow)
    for loop in ("heading", "speed"):
        a, b = fast_ctrl._loops[loop], slow_ctrl._loops[loop]
        assert a.count == b.count == 400
        for name in ("features", "targets"):
            x, y = getattr(a, name), getattr(b, name)
            scale = np.max(np.abs(y), axis=(0, 1))
            assert np.all(np.max(np.abs(x - y), axis=(0, 1)) <= 1e-12 * scale), (loop, name)


@pytest.mark.parametrize("batch", [1, 3])
def test_online_learning_on_the_kernel_follows_the_numpy_loop(batch: int) -> None:
    """With updates every 10 samples: the updates at the same times, and weights and
    trajectories that agree to the per-sample round-off as the updates amplify it.

    Not to 1e-12: near a window's minimum an LM trial lowers the MSE by a few units of
    round-off, so whether it is accepted (and how many trials, hence μ) is decided by the
    kernel's per-sample round-off (1e-13); each such decision moves the weights by a step of
    that near-zero size. Measured here (noise, the 12 V limit, loads, per-member mass): weights
    4e-7 to 4e-6, states 3e-8 to 8e-8, voltages and currents up to 3e-7 relative (B = 1, 3). A
    kernel that recorded the wrong sample or target, or updated at another sample, differs by
    the weights' whole movement (1.1 to 1.4 here)."""
    settings = OnlineLMSettings(window=100, update_period=10, min_samples=50)
    vehicle, options = _spread_run(np.random.default_rng(6), batch, seed=3)
    fast_ctrl, slow_ctrl = _online(batch, settings), _online(batch, settings)
    fast = simulate(vehicle, fast_ctrl, Circle(), kernel="auto", **options)
    slow = simulate(vehicle, slow_ctrl, Circle(), kernel="numpy", **options)
    a, b = fast_ctrl.log_arrays(), slow_ctrl.log_arrays()
    assert len(b["t"]) == 36
    np.testing.assert_array_equal(a["t"], b["t"])
    theta = slow_ctrl.member_params()
    assert np.max(np.abs(theta - slow_ctrl.get_params())) > 0.5  # the weights did move
    assert np.max(np.abs(fast_ctrl.member_params() - theta)) <= 1e-5 * np.max(np.abs(theta))
    _assert_agree(fast, slow, tol=1e-6)


def _teacher_recorder(topology: str, limit: float | None, realization: str = "oustaloup"):
    from agvtrack.control.neural import FeatureExtractor, TeacherRecorder

    teacher = FOPIDController.default(topology, voltage_limit=limit)
    extractors = {
        loop: FeatureExtractor(
            "fopid", sample_time=teacher.sample_time, **{**options, "realization": realization}
        )
        for loop, options in _default_options(topology).items()
    }
    return TeacherRecorder(teacher, extractors)


RECORDER_CASES = {
    # the simulator's limit clips the teacher (its anti-windup is told)
    "paper-oustaloup-features": ("paper", None, "oustaloup"),
    "mixer-teacher-limit-gl-features": ("mixer", 10.0, "gl"),
}


@pytest.mark.parametrize("batch", [1, 7])
@pytest.mark.parametrize("case", sorted(RECORDER_CASES))
def test_teacher_recording_equals_the_numpy_loop(case: str, batch: int) -> None:
    """The teacher's run and what is recorded of it (features of the loop errors, the errors,
    the loop outputs) agree with the NumPy loop's Recorder to 1e-12 (noise, saturation, loads,
    per-member mass)."""
    topology, limit, realization = RECORDER_CASES[case]
    rng = np.random.default_rng(8)
    vehicle, options = _spread_run(rng, batch, seed=1)
    fast_rec = _teacher_recorder(topology, limit, realization)
    slow_rec = _teacher_recorder(topology, limit, realization)
    fast = simulate(vehicle, fast_rec, Circle(), kernel="auto", **options)
    slow = simulate(vehicle, slow_rec, Circle(), kernel="numpy", **options)
    _assert_agree(fast, slow)
    if limit is None:
        assert np.any(np.abs(slow.voltages) >= 12.0)  # the simulator's limit clipped
    np.testing.assert_array_equal(fast_rec.t, slow_rec.t)
    for name in ("features", "targets"):
        x, y = getattr(fast_rec, name), getattr(slow_rec, name)
        assert x.shape == y.shape == (batch, 400, 8 if name == "features" else 2)
        scale = np.max(np.abs(y), axis=(0, 1))
        assert np.all(np.max(np.abs(x - y), axis=(0, 1)) <= 1e-12 * scale), name


def test_an_online_controller_whose_teacher_has_no_kernel_runs_the_numpy_loop() -> None:
    from agvtrack.control.base import TwoLoopController

    class Teacher(TwoLoopController):
        pass

    heading, speed = _nets()
    base = FOPIDController.default("paper")
    teacher = Teacher(base.heading, base.speed, name="teacher")
    ctrl = OnlineNeuralController(heading, speed, teacher, OnlineLMSettings(min_samples=20))
    result = simulate(Vehicle(), ctrl, Circle(), duration=0.5)
    assert result.info["kernel"] == "numpy"
    assert len(ctrl.log["t"]) > 0  # its updates ran, in Python
    plain = OnlineNeuralController(heading, speed, base, OnlineLMSettings(min_samples=20))
    assert simulate(Vehicle(), plain, Circle(), duration=0.5).info["kernel"] == "compiled"


def test_a_subclass_of_the_neural_controller_runs_the_numpy_loop() -> None:
    class Louder(NeuralController):
        def step(self, obs):
            return 1.1 * super().step(obs)

    result = simulate(Vehicle(), Louder(*_nets()), Circle(), duration=0.5)
    assert result.info["kernel"] == "numpy"
    plain = simulate(Vehicle(), NeuralController(*_nets()), Circle(), duration=0.5)
    assert plain.info["kernel"] == "compiled"


def test_the_tracker_kernel_runs_only_the_law_version_it_implements(monkeypatch) -> None:
    net, _ = load_shipped()
    assert NNTrackerController.KERNEL_LAW == NN_TRACKER_LAW
    result = simulate(Vehicle(), NNTrackerController(net), Circle(), duration=0.5)
    assert result.info["kernel"] == "compiled"
    monkeypatch.setattr(NNTrackerController, "KERNEL_LAW", "ff-mlp-v2")
    changed = simulate(Vehicle(), NNTrackerController(net), Circle(), duration=0.5)
    assert changed.info["kernel"] == "numpy"
    monkeypatch.delattr(NNTrackerController, "KERNEL_LAW")
    unmarked = simulate(Vehicle(), NNTrackerController(net), Circle(), duration=0.5)
    assert unmarked.info["kernel"] == "numpy"


def test_every_compiled_function_of_the_loops_is_defined_in_the_loops_file() -> None:
    """numba invalidates a cached loop when the file defining it changes, not when a file it
    calls into does: every jitted function of the simulator (and every one the loops reach as
    a global) must live in _loops.py, or an edited law would load a stale cached loop."""
    import importlib
    import pkgutil

    from numba.extending import is_jitted

    import agvtrack.sim
    from agvtrack.sim import _loops

    for info in pkgutil.iter_modules(agvtrack.sim.__path__):
        module = importlib.import_module(f"agvtrack.sim.{info.name}")
        for name, value in vars(module).items():
            if is_jitted(value):
                assert value.py_func.__module__ == _loops.__name__, (info.name, name)
    assert sum(is_jitted(value) for value in vars(_loops).values()) > 30


def test_every_family_has_its_cached_loops_and_they_take_only_data() -> None:
    """One entry of LOOPS per family name, each loop cached on disk and called with arrays and
    numbers only (a function argument would put a dispatcher's address in the machine code)."""
    import inspect

    from numba.extending import is_jitted

    from agvtrack.sim import _families, _loops

    assert set(_loops.LOOPS) == set(_families.FAMILIES)
    for family, (parallel, serial) in _loops.LOOPS.items():
        for loop in (parallel, serial):
            if loop is None:
                continue
            assert is_jitted(loop), family
            parameters = list(inspect.signature(loop.py_func).parameters)
            assert parameters == ["controller", "span", "settings", "inputs", "carry", "outputs"]


def test_a_familys_loop_is_saved_to_the_kernel_cache_and_loaded_from_it(tmp_path) -> None:
    """In a fresh cache a first process compiles the tracker's serial loop and writes it to
    the cache directory the compile lock names; a second process loads it (no compile)."""
    import os
    import subprocess
    import sys

    script = (
        "from agvtrack.control.nn_tracker import NNTrackerController, load_shipped\n"
        "from agvtrack.sim import _loops, simulate\n"
        "from agvtrack.sim.kernels import compile_lock_path\n"
        "from agvtrack.trajectory import Circle\n"
        "from agvtrack.vehicle import Vehicle\n"
        "r = simulate(Vehicle(), NNTrackerController(load_shipped()[0]), Circle(), duration=0.2)\n"
        "loop = _loops.LOOPS['nn_tracker'][1]\n"
        "lock = compile_lock_path(('nn_tracker', True))\n"
        "print(r.info['kernel'], sum(loop.stats.cache_hits.values()), lock)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run() -> list[str]:
        done = subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
        )
        assert "NumbaWarning" not in done.stderr, done.stderr
        return done.stdout.split()

    first, second = run(), run()
    assert first[:2] == ["compiled", "0"] and second[:2] == ["compiled", "1"]
    lock = tmp_path / "cache" / "agvtrack-kernels-nn_tracker-serial.lock"
    assert first[2] == second[2] == str(lock) and lock.is_file()
    assert list((tmp_path / "cache").rglob("*nn_tracker_serial*.nbi"))
