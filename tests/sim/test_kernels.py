"""The compiled closed loop against the NumPy loop it replaces (the reference implementation).

Every controller with a kernel, batch sizes 1 and 7, with measurement noise (own and common),
actuator saturation (the simulator's and the controller's), load torques (constant and
time-varying) and per-member vehicle parameters and gains: state, voltage and current
trajectories agree to 1e-12 relative (to each component's range), divergence flags exactly.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from agvtrack.control.base import TwoLoopController
from agvtrack.control.fopid import FOPIDChannel, FOPIDController
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.lqr import LQRController
from agvtrack.control.pid import PIDChannel, PIDController, PIDGains
from agvtrack.control.pure_pursuit import PurePursuitController
from agvtrack.errors import ConfigError, SimulationDiverged
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle, Lemniscate
from agvtrack.vehicle import Vehicle, VehicleParams

# slow: compiles (or loads) every kernel family, serial and parallel
pytestmark = pytest.mark.slow

DURATION = 4.0


def _assert_agree(fast, slow, tol: float = 1e-12) -> None:
    assert fast.info["kernel"] == "compiled"
    assert slow.info["kernel"] == "numpy"
    for name in ("state", "voltages", "currents"):
        a, b = getattr(fast, name), getattr(slow, name)
        scale = np.maximum(np.max(np.abs(b), axis=(0, 1)), 1e-300)
        worst = np.max(np.abs(a - b), axis=(0, 1)) / scale
        assert np.all(worst <= tol), f"{name}: relative differences {worst}"
    np.testing.assert_array_equal(fast.diverged, slow.diverged)


def _controllers(batch: int) -> dict[str, object]:
    def spread(value: float) -> np.ndarray | float:
        """``value`` spread by ±20 % over the members (the same numbers on every call)."""
        rng = np.random.default_rng(int(value * 1000))
        return value * (1.0 + 0.2 * rng.uniform(-1, 1, batch)) if batch > 1 else value

    def fopid(realization: str, **options) -> FOPIDController:
        return FOPIDController.default("paper", realization=realization, **options)

    return {
        "pid-paper": lambda: PIDController.default("paper"),
        "pid-mixer-back-calculation": lambda: PIDController.default(
            "mixer", anti_windup="back_calculation", voltage_limit=20.0
        ),
        "pid-per-member-gains": lambda: PIDController(
            PIDGains(kp=spread(70.0), ki=spread(35.0), kd=spread(12.0), derivative_filter=0.02),
            PIDGains(kp=spread(95.0), ki=57.0, kd=7.5, derivative_filter=0.02),
        ),
        "pid-channels-with-output-limits": lambda: TwoLoopController(
            PIDChannel(kp=70.0, ki=35.0, kd=12.0, output_limits=(-9.0, 9.0)),
            PIDChannel(kp=95.0, ki=57.0, output_limits=(-9.0, 9.0), anti_windup="none"),
            topology="mixer",
        ),
        "fopid-oustaloup": lambda: fopid("oustaloup"),
        "fopid-refined": lambda: fopid("refined"),
        "fopid-gl-full-memory": lambda: fopid("gl"),
        "fopid-gl-short-memory": lambda: fopid("gl", gl_memory=0.5, gl_order=2),
        "fopid-per-member-orders": lambda: TwoLoopController(
            FOPIDChannel(
                kp=62.5, ki=42.0, kd=21.5, lam=spread(0.96), mu=spread(0.73), derivative_filter=0.02
            ),
            FOPIDChannel(
                kp=95.4,
                ki=57.8,
                kd=7.6,
                lam=1.0,
                mu=spread(0.99),
                derivative_filter=0.02,
                realization="oustaloup",
            ),
        ),
        "fopid-gl-per-member-orders": lambda: TwoLoopController(
            FOPIDChannel(
                kp=62.5,
                ki=42.0,
                kd=21.5,
                lam=spread(0.96),
                mu=0.8,
                realization="gl",
                derivative_filter=0.02,
            ),
            FOPIDChannel(
                kp=95.4,
                ki=57.8,
                kd=7.6,
                lam=1.0,
                mu=spread(0.99),
                realization="gl",
                gl_memory=0.3,
                derivative_filter=0.02,
            ),
        ),
        "kanayama": lambda: KanayamaController(),
        "kanayama-mismatched-per-member-model": lambda: KanayamaController(
            VehicleParams(mass=spread(22.0)), kx=spread(1.0), voltage_limit=18.0
        ),
        "lqr": lambda: LQRController(),
        "lqr-mismatched-model-per-member-weights-own-limit": lambda: LQRController(
            VehicleParams(mass=24.0),
            q_cross=spread(2500.0),
            r_voltage=spread(1.0 / 144.0),
            voltage_limit=10.0,
            grid=(5, 6),
        ),
        "pure-pursuit": lambda: PurePursuitController(),
        "pure-pursuit-per-member-gains-own-limit-short-lookahead": lambda: PurePursuitController(
            VehicleParams(mass=24.0),
            lookahead=spread(0.05),
            ki_speed=spread(60.0),
            kp_speed=spread(8.0),
            voltage_limit=10.0,
            window_points=41,
        ),
    }


CONTROLLER_NAMES = sorted(_controllers(1))


@pytest.mark.parametrize("batch", [1, 7])
@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_kernel_equals_numpy_loop_with_noise_saturation_loads(name: str, batch: int) -> None:
    make = _controllers(batch)[name]
    rng = np.random.default_rng(3)
    params = VehicleParams(mass=20.0 + rng.uniform(-2, 2, batch)) if batch > 1 else None
    vehicle = Vehicle(params)
    options = dict(
        duration=DURATION,
        batch_size=batch,
        pose_offset=rng.normal(0.0, 0.05, (batch, 3)),
        voltage_limit=12.0,
        measurement_noise=[1e-3, 1e-3, 2e-3, 2e-3, 1e-3],
        load_torque=np.abs(rng.normal(0.05, 0.02, (batch, 2))),
        seed=5,
    )
    fast = simulate(vehicle, make(), Circle(), kernel="auto", **options)
    slow = simulate(vehicle, make(), Circle(), kernel="numpy", **options)
    _assert_agree(fast, slow)
    own_limit = getattr(make(), "voltage_limit", None) or np.inf
    assert np.any(np.abs(slow.voltages) == min(12.0, own_limit))  # saturation was exercised


@pytest.mark.parametrize(
    "name", ["pid-paper", "fopid-oustaloup", "kanayama", "lqr", "pure-pursuit"]
)
def test_kernel_equals_numpy_with_common_noise_time_varying_load_and_slower_sampling(
    name: str,
) -> None:
    make = _controllers(7)[name]

    def load(t: float) -> np.ndarray:
        return np.array([0.1 * np.sin(t), 0.05 + 0.02 * t])

    options = dict(
        duration=DURATION,
        dt=0.005,
        batch_size=7,
        pose_offset=np.random.default_rng(1).normal(0.0, 0.05, (7, 3)),
        measurement_noise=[1e-3, 1e-3, 2e-3, 2e-3, 1e-3],
        common_noise=True,
        load_torque=load,
    )
    fast = simulate(Vehicle(), make(), Lemniscate(), kernel="auto", **options)
    slow = simulate(Vehicle(), make(), Lemniscate(), kernel="numpy", **options)
    _assert_agree(fast, slow)


@pytest.mark.parametrize("name", ["pid-paper", "fopid-oustaloup", "kanayama", "lqr"])
def test_kernel_equals_numpy_with_a_noise_series_and_a_member_runs_alike_in_any_batch(
    name: str,
) -> None:
    # the benchmark's and the tracker's training runs: each member its own precomputed noise
    series = np.random.default_rng(4).standard_normal((7, 401, 5)) * [1e-3, 1e-3, 2e-3, 2e-3, 0]
    offsets = np.random.default_rng(1).normal(0.0, 0.05, (7, 3))
    options = dict(duration=DURATION, batch_size=7, pose_offset=offsets, voltage_limit=12.0)
    make = _controllers(1)[name]
    fast = simulate(Vehicle(), make(), Lemniscate(), measurement_noise_series=series, **options)
    slow = simulate(
        Vehicle(), make(), Lemniscate(), measurement_noise_series=series, kernel="numpy", **options
    )
    _assert_agree(fast, slow)
    quiet = simulate(Vehicle(), make(), Lemniscate(), **options)
    assert np.max(np.abs(quiet.state - fast.state)) > 1e-6  # the noise reached the controller
    # the members in the reverse order: each member's run is the same to the bit
    order = np.arange(7)[::-1]
    reordered = simulate(
        Vehicle(),
        make(),
        Lemniscate(),
        duration=DURATION,
        batch_size=7,
        pose_offset=offsets[order],
        voltage_limit=12.0,
        measurement_noise_series=series[order],
    )
    np.testing.assert_array_equal(reordered.state[order], fast.state)


@pytest.mark.parametrize(
    "name",
    [
        "kanayama",
        "kanayama-mismatched-per-member-model",
        "lqr",
        "lqr-mismatched-model-per-member-weights-own-limit",
    ],
)
@pytest.mark.parametrize(
    "reference",
    [Circle(reverse=True), Lemniscate(reverse=True)],
    ids=["circle-reversing", "lemniscate-reversing"],
)
def test_kernel_equals_numpy_on_a_reference_driven_in_reverse(name: str, reference) -> None:
    # v_r < 0 throughout: Kanayama's sign(v_r) k_θ and the LQR's reversing gain table
    make = _controllers(7)[name]
    options = dict(
        duration=DURATION,
        batch_size=7,
        pose_offset=np.random.default_rng(2).normal(0.0, 0.05, (7, 3)),
        voltage_limit=12.0,
        measurement_noise=[1e-3, 1e-3, 2e-3, 2e-3, 1e-3],
        seed=6,
    )
    fast = simulate(Vehicle(), make(), reference, kernel="auto", **options)
    slow = simulate(Vehicle(), make(), reference, kernel="numpy", **options)
    assert np.all(slow.reference.v < 0)
    _assert_agree(fast, slow)
    assert np.max(slow.position_error[:, -1]) < np.max(slow.position_error[:, 0]) + 0.05


@pytest.mark.parametrize("batch", [1, 7])
@pytest.mark.parametrize("reference", [Circle(), Lemniscate()])
def test_pure_pursuit_on_its_own_reference_runs_compiled_and_equals_numpy(
    reference, batch: int
) -> None:
    # the windows tabled before the run at k h against the NumPy loop's t_k + τ, also where
    # the sample time is not a power-of-two multiple of dt (0.03 s: 3 steps of 0.01 s)
    def make() -> PurePursuitController:
        return PurePursuitController(
            reference=reference, sample_time=0.03, lookahead=0.3, window_points=81
        )

    options = dict(
        duration=DURATION,
        batch_size=batch,
        pose_offset=np.random.default_rng(2).normal(0.0, 0.05, (batch, 3)),
        voltage_limit=8.0,
        measurement_noise=[1e-3, 1e-3, 2e-3, 2e-3, 1e-3],
        seed=4,
    )
    fast = simulate(Vehicle(), make(), reference, kernel="auto", **options)
    slow = simulate(Vehicle(), make(), reference, kernel="numpy", **options)
    _assert_agree(fast, slow)


def test_kernel_equals_numpy_with_armature_inductance() -> None:
    vehicle = Vehicle(VehicleParams(armature_inductance=0.02))
    options = dict(duration=2.0, dt=0.001, voltage_limit=12.0)
    fast = simulate(vehicle, PIDController.default("paper"), Circle(), **options)
    slow = simulate(vehicle, PIDController.default("paper"), Circle(), kernel="numpy", **options)
    _assert_agree(fast, slow)


def test_flagged_divergence_freezes_the_same_members_in_both_loops() -> None:
    # Member 2's speed gain is far beyond what the 10 ms sampling tolerates: its loop is unstable.
    speed_gains = np.array([95.0, 95.0, 1e4, 95.0])

    def make() -> PIDController:
        return PIDController(PIDGains(kp=70.0, ki=35.0), PIDGains(kp=speed_gains, ki=57.0))

    options = dict(duration=3.0, batch_size=4, on_divergence="flag", state_bound=50.0)
    fast = simulate(Vehicle(), make(), Circle(), **options)
    slow = simulate(Vehicle(), make(), Circle(), kernel="numpy", **options)
    np.testing.assert_array_equal(slow.diverged, [False, False, True, False])
    _assert_agree(fast, slow)
    assert np.all(fast.voltages[2, -10:] == 0.0)


def test_raised_divergence_names_the_same_time_and_member() -> None:
    def make() -> PIDController:
        return PIDController(PIDGains(kp=70.0), PIDGains(kp=np.array([95.0, 2e4, 1e4])))

    messages = []
    for kernel in ("auto", "numpy"):
        with pytest.raises(SimulationDiverged) as info:
            simulate(
                Vehicle(),
                make(),
                Circle(),
                duration=3.0,
                batch_size=3,
                state_bound=50.0,
                kernel=kernel,
            )
        messages.append(str(info.value))
    assert messages[0] == messages[1]
    assert "batch member 1" in messages[0]  # the more unstable of the two


def test_an_lqr_model_with_armature_inductance_runs_the_numpy_loop() -> None:
    # seven error states (currents): no kernel, the NumPy loop runs and says so
    model = VehicleParams(armature_inductance=0.02)
    vehicle = Vehicle(model)
    result = simulate(vehicle, LQRController(model), Circle(), duration=0.5, dt=0.001)
    assert result.info["kernel"] == "numpy"


def test_controllers_without_a_kernel_and_subclasses_run_the_numpy_loop() -> None:
    class Louder(PIDController):
        def step(self, obs):
            return 1.1 * super().step(obs)

    result = simulate(Vehicle(), Louder.default("paper"), Circle(), duration=1.0)
    assert result.info["kernel"] == "numpy"
    plain = simulate(Vehicle(), PIDController.default("paper"), Circle(), duration=1.0)
    assert plain.info["kernel"] == "compiled"
    assert not np.allclose(result.voltages, plain.voltages)


def test_an_unknown_kernel_name_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"sim.kernel: got 'fast'; expected one of"):
        simulate(Vehicle(), PIDController.default("paper"), Circle(), kernel="fast")


def test_a_run_split_into_chunks_equals_the_numpy_loop(monkeypatch) -> None:
    import importlib

    # the module (the package's attribute of that name is the function)
    simulate_module = importlib.import_module("agvtrack.sim.simulate")
    monkeypatch.setattr(simulate_module, "_CHUNK_NUMBERS", 64)  # a few samples per chunk
    options = dict(
        duration=2.0,
        batch_size=3,
        pose_offset=np.random.default_rng(4).normal(0.0, 0.05, (3, 3)),
        measurement_noise=[1e-3, 1e-3, 2e-3, 2e-3, 1e-3],
        load_torque=lambda t: np.array([0.05, 0.05 * t]),
    )
    controller = FOPIDController.default("mixer", sample_time=0.02)
    fast = simulate(Vehicle(), controller, Circle(), dt=0.005, **options)
    slow = simulate(Vehicle(), controller, Circle(), dt=0.005, kernel="numpy", **options)
    _assert_agree(fast, slow)


def test_a_familys_first_run_waits_for_its_compile_lock_and_later_runs_do_not(
    monkeypatch, tmp_path
) -> None:
    """Another process holding the lock of a loop (compiling it) delays this process's first
    run of that loop until it lets go; once run, the loop takes no lock (it is loaded). The lock
    of another loop (another family, or the same family's parallel loop) delays nothing."""
    import subprocess
    import sys
    import time

    pytest.importorskip("fcntl")
    from agvtrack.sim import kernels
    from agvtrack.sim._families import FAMILY_KANAYAMA, FAMILY_TWO_LOOP

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))  # the locks' folder only
    released = tmp_path / "released"
    holder = (
        "import fcntl, sys, time\n"
        "f = open(sys.argv[1], 'a'); fcntl.lockf(f, fcntl.LOCK_EX)\n"
        "print('locked', flush=True); time.sleep(float(sys.argv[2]))\n"
        f"open({str(released)!r}, 'w').write(repr(time.time()))\n"
        "fcntl.lockf(f, fcntl.LOCK_UN)\n"
    )

    def hold(loop: tuple[str, bool], seconds: float) -> subprocess.Popen:
        lock = kernels.compile_lock_path(loop)
        proc = subprocess.Popen(
            [sys.executable, "-c", holder, str(lock), str(seconds)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert proc.stdout.readline().strip() == "locked"
        return proc

    def run() -> None:
        # one member: the two-loop family's serial loop
        simulate(Vehicle(), PIDController.default("paper"), Circle(), duration=0.2)

    def finished_before_release(loop: tuple[str, bool], seconds: float, first: bool) -> bool:
        """Whether this process's run (its first of the loop, or not) ended before another
        process holding the lock of ``loop`` for ``seconds`` let go of it."""
        if first:
            monkeypatch.setattr(kernels, "_RAN", set())
        proc = hold(loop, seconds)
        run()
        finished = time.time()
        proc.wait()
        release = float(released.read_text())
        released.unlink()
        return finished < release

    run()  # compiled or loaded beforehand: what is timed below is the wait alone
    assert not finished_before_release((FAMILY_TWO_LOOP, True), 1.0, first=True)  # it waited
    assert finished_before_release((FAMILY_TWO_LOOP, True), 3.0, first=False)  # no lock taken
    assert finished_before_release((FAMILY_KANAYAMA, True), 3.0, first=True)  # another family's
    assert finished_before_release((FAMILY_TWO_LOOP, False), 3.0, first=True)  # its parallel loop's


def test_each_loop_has_its_compile_lock_in_the_cache_it_protects(monkeypatch, tmp_path) -> None:
    """NUMBA_CACHE_DIR's locks are inside it, one per compiled loop, and one cache's processes
    share them whatever their user; an unwritable cache gets locks of its own in the temporary
    directory."""
    from agvtrack.sim import kernels
    from agvtrack.sim._families import FAMILIES, FAMILY_TWO_LOOP

    loops = [(family, serial) for family in FAMILIES for serial in (True, False)]
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    cache = (tmp_path / "cache").resolve()
    assert kernels.kernel_cache_dir() == cache
    assert kernels.compile_lock_path((FAMILY_TWO_LOOP, True)) == (
        cache / "agvtrack-kernels-two_loop-serial.lock"
    )
    assert kernels.compile_lock_path((FAMILY_TWO_LOOP, False)) == (
        cache / "agvtrack-kernels-two_loop-parallel.lock"
    )
    assert kernels.compile_lock_path("env.tracking_sample") == (
        cache / "agvtrack-kernels-env.tracking_sample.lock"
    )
    paths = {kernels.compile_lock_path(loop) for loop in [*loops, "env.tracking_sample"]}
    assert len(paths) == len(loops) + 1 and {path.parent for path in paths} == {cache}
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "other"))
    other = kernels.compile_lock_path((FAMILY_TWO_LOOP, True))
    assert other.parent == (tmp_path / "other").resolve()
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    package = kernels.kernel_cache_dir()
    assert package == Path(kernels.__file__).resolve().parent / "__pycache__"
    monkeypatch.setattr(kernels.os, "access", lambda path, mode: False)
    fallback = kernels.compile_lock_path((FAMILY_TWO_LOOP, True))
    assert fallback.parent == Path(tempfile.gettempdir()) and fallback.name.endswith(".lock")
    assert fallback != other and fallback.parent != package
    assert fallback != kernels.compile_lock_path((FAMILY_TWO_LOOP, False))


_FAMILY_RUNS = """
import os
import sys
import time
import numpy as np
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDController, PIDGains
from agvtrack.sim import _loops, simulate
from agvtrack.trajectory import Lemniscate
from agvtrack.vehicle import Vehicle

laws = {
    "two_loop": lambda: PIDController(PIDGains(kp=70.0, ki=35.0), PIDGains(kp=95.0, ki=57.0)),
    "kanayama": KanayamaController,
}
# start compiling once the given number of processes have imported (they compile at once)
barrier, together = sys.argv[1], int(sys.argv[2])
open(os.path.join(barrier, str(os.getpid())), "w").close()
deadline = time.monotonic() + 300
while len(os.listdir(barrier)) < together and time.monotonic() < deadline:
    time.sleep(0.01)
for family in sys.argv[3:]:
    runs = [
        simulate(Vehicle(), laws[family](), Lemniscate(), duration=0.5, kernel=kernel)
        for kernel in ("auto", "numpy")
    ]
    hits = sum(_loops.LOOPS[family][1].stats.cache_hits.values())
    same = np.array_equal(runs[0].state, runs[1].state)
    gap = float(np.max(np.abs(runs[0].state - runs[1].state)))
    print(family, runs[0].info["kernel"], hits, gap, same)
"""


def test_families_compiled_by_different_processes_share_one_cache_correctly(tmp_path) -> None:
    """Two processes compile two families into one fresh cache, at the same time (each loop
    has a compile lock of its own); a third loads both from it and each still runs its own law.
    (numba numbers what it compiles from a per-process counter that starts alike in every
    process; loops and laws that shared names across families once made a process that loaded
    both run one family's machine code for the other's.)"""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    barrier = tmp_path / "started"
    barrier.mkdir()

    def start(*families: str, together: int = 1) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-c", _FAMILY_RUNS, str(barrier), str(together), *families],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    def lines(process: subprocess.Popen) -> list[list[str]]:
        out, err = process.communicate(timeout=900)
        assert process.returncode == 0, err
        return [line.split() for line in out.splitlines()]

    compiling = [start("two_loop", together=2), start("kanayama", together=2)]
    compiled = [line for process in compiling for line in lines(process)]
    loaded = lines(start("two_loop", "kanayama"))
    assert (
        [line[0] for line in compiled] == [line[0] for line in loaded] == ["two_loop", "kanayama"]
    )
    for line in compiled:
        assert line[1:3] == ["compiled", "0"], line
    for line in loaded:
        assert line[1:3] == ["compiled", "1"], line  # from the cache, not compiled again
        assert float(line[3]) <= 1e-9, line  # its own law: the NumPy loop's states
    assert [line[3:] for line in loaded] == [line[3:] for line in compiled]
