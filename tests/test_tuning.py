"""Population search and closed-loop tuning: known minima, invariants, the shipped defaults."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.config import load_config
from agvtrack.control import make_controller
from agvtrack.control.fopid import DEFAULT_FOPID_GAINS, FOPIDController
from agvtrack.control.pid import DEFAULT_GAINS, PIDController
from agvtrack.errors import ConfigError
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.tuning import (
    SENSOR_NOISE,
    SearchOptions,
    SearchResult,
    TuningProblem,
    default_bounds,
    differential_evolution,
    particle_swarm,
    refine,
    tune_controller,
)
from agvtrack.vehicle import Vehicle, VehicleParams

SHIFT = np.array([0.3, -1.2, 2.0])
SEARCHES = {"de": differential_evolution, "pso": particle_swarm}


def sphere(x: np.ndarray) -> np.ndarray:
    """Shifted sphere, minimum 0 at SHIFT."""
    return np.sum((x - SHIFT) ** 2, axis=1)


def rosenbrock(x: np.ndarray) -> np.ndarray:
    """2-D Rosenbrock, minimum 0 at (1, 1) in a curved valley."""
    return (1 - x[:, 0]) ** 2 + 100 * (x[:, 1] - x[:, 0] ** 2) ** 2


# ---------------------------------------------------------------- search on test functions
@pytest.mark.parametrize("method", ["de", "pso"])
def test_search_finds_shifted_sphere_minimum(method: str) -> None:
    found = SEARCHES[method](sphere, [[-5, 5]] * 3, popsize=20, generations=100, seed=0)
    assert np.max(np.abs(found.x - SHIFT)) < 1e-4
    assert found.cost == pytest.approx(float(sphere(found.x[None])[0]), abs=0)
    assert found.nfev == 20 * 101
    assert len(found.history) == 101
    assert all(b <= a for a, b in zip(found.history, found.history[1:], strict=False))


@pytest.mark.parametrize(
    ("method", "popsize", "generations", "tol"),
    [
        ("de", 20, 150, 1e-5),
        ("pso", 30, 200, 1e-3),
    ],
)
def test_search_finds_rosenbrock_minimum(method, popsize, generations, tol) -> None:
    found = SEARCHES[method](
        rosenbrock, [[-2, 2]] * 2, popsize=popsize, generations=generations, seed=0
    )
    assert np.max(np.abs(found.x - 1.0)) < tol


def test_refine_improves_a_rough_point_and_keeps_an_optimal_one() -> None:
    bounds = [[-5, 5]] * 3
    rough = SearchResult(np.array([1.0, 0.0, 0.0]), float(sphere(np.array([[1.0, 0, 0]]))[0]))
    polished = refine(sphere, rough, bounds, iterations=80, min_step=1e-7)
    assert polished.cost < 1e-8 * rough.cost
    assert np.max(np.abs(polished.x - SHIFT)) < 1e-4
    assert polished.method.endswith("+pattern")
    assert all(b <= a for a, b in zip(polished.history, polished.history[1:], strict=False))
    # at the exact minimum every probe is worse: the point and cost stay, the step only shrinks
    best = SearchResult(SHIFT.copy(), 0.0, [0.0], 1, "de")
    kept = refine(sphere, best, bounds, iterations=10, min_step=1e-12)
    assert np.array_equal(kept.x, SHIFT) and kept.cost == 0.0 and kept.method == "de"
    assert kept.nfev == 1 + 10 * 6


@pytest.mark.parametrize("method", ["de", "pso"])
def test_bounds_are_respected_even_with_the_minimum_outside(method: str) -> None:
    seen: list[np.ndarray] = []
    target = np.array([3.0, -3.0])  # outside the box [-1, 1]^2

    def cost(x: np.ndarray) -> np.ndarray:
        seen.append(x.copy())
        return np.sum((x - target) ** 2, axis=1)

    box = [[-1.0, 1.0], [-1.0, 1.0]]
    found = SEARCHES[method](cost, box, popsize=10, generations=40, seed=1, initial=[9.0, -9.0])
    found = refine(cost, found, box)
    everything = np.concatenate(seen)
    assert np.all(everything >= -1.0) and np.all(everything <= 1.0)
    np.testing.assert_allclose(found.x, [1.0, -1.0], atol=1e-3)


@pytest.mark.parametrize("method", ["de", "pso"])
def test_seeded_search_is_reproducible(method: str) -> None:
    run = SEARCHES[method]
    a = run(rosenbrock, [[-2, 2]] * 2, popsize=8, generations=10, seed=7)
    b = run(rosenbrock, [[-2, 2]] * 2, popsize=8, generations=10, seed=7)
    c = run(rosenbrock, [[-2, 2]] * 2, popsize=8, generations=10, seed=8)
    assert np.array_equal(a.x, b.x) and a.history == b.history
    assert a.history != c.history


@pytest.mark.parametrize("method", ["de", "pso"])
def test_initial_point_bounds_the_result(method: str) -> None:
    # the exact minimum given as a start point can never be lost
    found = SEARCHES[method](sphere, [[-5, 5]] * 3, popsize=6, generations=5, seed=0, initial=SHIFT)
    assert found.cost == 0.0 and np.array_equal(found.x, SHIFT)


def test_non_finite_costs_count_as_infinite() -> None:
    def cost(x: np.ndarray) -> np.ndarray:
        return np.where(x[:, 0] > 0, np.nan, sphere(np.c_[x, np.zeros((len(x), 1))]))

    found = differential_evolution(cost, [[-5, 5]] * 2, popsize=10, generations=30, seed=0)
    assert math.isfinite(found.cost) and found.x[0] <= 0


# ---------------------------------------------------------------- the closed-loop problem
def test_default_bounds_follow_fomcon_with_the_known_sign() -> None:
    fopid = default_bounds("fopid")
    assert fopid.shape == (10, 2) and default_bounds("pid").shape == (6, 2)
    orders = [3, 4, 8, 9]
    np.testing.assert_array_equal(fopid[orders], [[0.01, 1.99]] * 4)
    np.testing.assert_array_equal(np.delete(fopid, orders, axis=0), [[0.0, 1000.0]] * 6)


@pytest.mark.parametrize("noise", [None, SENSOR_NOISE])
def test_pid_point_is_exactly_the_pid_inside_the_fopid_problem(noise) -> None:
    # λ = μ = 1 makes the FOPID channel the integer PID: same cost as PIDController itself, with
    # and without (the same realisation of) the sensor noise
    problem = TuningProblem(kind="fopid", topology="mixer", duration=3.0, measurement_noise=noise)
    gains = DEFAULT_GAINS["mixer"]
    x = problem.vector(gains["heading"], gains["speed"])
    np.testing.assert_array_equal(x[[3, 4, 8, 9]], 1.0)
    fopid_cost = problem(x[None])[0]
    pid = simulate(
        Vehicle(),
        PIDController.default("mixer"),
        Circle(),
        duration=3.0,
        measurement_noise=noise,
        common_noise=True,
    )
    pid_problem = TuningProblem(kind="pid", topology="mixer", duration=3.0)
    pid_cost = pid_problem.score(pid)[0]
    assert fopid_cost == pytest.approx(pid_cost, rel=1e-12)


def test_sensor_noise_changes_the_cost_deterministically() -> None:
    noise_free = TuningProblem(kind="pid", duration=3.0, measurement_noise=None)
    noisy = TuningProblem(kind="pid", duration=3.0)  # the default sensor model
    assert noisy.measurement_noise == SENSOR_NOISE == (0.0, 0.0, 0.002, 0.002, 0.0)
    x = noisy.vector(DEFAULT_GAINS["paper"]["heading"], DEFAULT_GAINS["paper"]["speed"])
    weak = x * np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
    population = np.stack([x, weak, x])
    # same seed: the same cost bit for bit, in another batch composition too; equal members of a
    # batch see the same realisation, so they score exactly alike
    first, second = noisy(population), noisy(population)
    np.testing.assert_array_equal(first, second)
    assert first[0] == first[2]
    np.testing.assert_array_equal(noisy(x[None])[0], first[0])
    # another noise seed: another realisation, another cost
    other = TuningProblem(kind="pid", duration=3.0, noise_seed=1)(population)
    assert np.all(other != first)
    # zero noise is the noise-free cost of before the option existed, bit for bit
    zero = TuningProblem(kind="pid", duration=3.0, measurement_noise=[0.0] * 5)
    assert zero.measurement_noise is None
    plain = simulate(Vehicle(), PIDController.default("paper"), Circle(), duration=3.0)
    np.testing.assert_array_equal(zero(x[None])[0], noise_free.score(plain)[0])
    np.testing.assert_array_equal(noise_free(population), zero(population))
    # the noise is what makes the cost: noise-driven voltage peaks and errors
    assert np.all(first > noise_free(population))


def test_cost_terms_match_the_metrics() -> None:
    problem = TuningProblem(kind="pid", duration=2.0, voltage_cap=None)
    weighted = TuningProblem(
        kind="pid",
        duration=2.0,
        cost="ise",
        effort_weight=0.5,
        position_weight=3.0,
        voltage_cap=5.0,
    )
    x = problem.vector(DEFAULT_GAINS["paper"]["heading"], DEFAULT_GAINS["paper"]["speed"])
    run = problem.simulate(x[None])
    t = run.t
    e_h, e_v, e_p = run.heading_error[0], run.speed_error[0], run.position_error[0]
    itae = np.trapezoid(t * (np.abs(e_h) + np.abs(e_v)), t)
    assert problem.score(run)[0] == pytest.approx(itae, rel=1e-12)
    energy = np.trapezoid(np.sum(run.voltages[0] ** 2, axis=1), t)
    peak = np.abs(run.voltages[0]).max()
    assert peak > 5.0
    expected = (
        np.trapezoid(e_h**2 + e_v**2, t)
        + 3.0 * np.trapezoid(e_p**2, t)
        + 0.5 * energy
        + 10.0 * (peak - 5.0)
    )
    assert weighted.score(run)[0] == pytest.approx(expected, rel=1e-12)


def test_diverged_members_cost_infinity() -> None:
    problem = TuningProblem(kind="pid", duration=2.0)
    good = problem.vector(DEFAULT_GAINS["paper"]["heading"], DEFAULT_GAINS["paper"]["speed"])
    wild = np.full(6, 1000.0)  # kd = 1000 with τ_f = 0.02 s: the sampled loop is unstable
    costs = problem(np.stack([good, wild]))
    assert math.isfinite(costs[0]) and costs[1] == np.inf


@pytest.mark.slow
def test_short_closed_loop_tune_lowers_the_cost_below_the_start_point() -> None:
    result = tune_controller(
        TuningProblem(kind="fopid", topology="paper", duration=5.0),
        SearchOptions(popsize=8, generations=3, refine_iterations=3, seed=0),
    )
    assert result.start_cost is not None
    assert result.cost < result.start_cost
    # the reported cost is the cost of the reported gains, and the start point is the PID
    # (re-simulated in batches of another composition: equal to round-off)
    problem = TuningProblem(kind="fopid", topology="paper", duration=5.0)
    assert problem(result.x[None])[0] == pytest.approx(result.cost, rel=1e-9)
    assert result.comparison["tuned"] == pytest.approx(result.cost, rel=1e-9)
    assert result.comparison["pid"] == pytest.approx(result.start_cost, rel=1e-9)
    assert np.all(result.x >= default_bounds("fopid")[:, 0])
    assert np.all(result.x <= default_bounds("fopid")[:, 1])
    assert result.nfev == 8 * (3 + 1) + 3 * 20  # population x (generations + 1) + 3 batches of 2d
    # the tuned gains load as a [controller] table
    ctrl = make_controller(result.controller_table(), VehicleParams())
    assert isinstance(ctrl, FOPIDController)
    assert ctrl.heading_gains == result.gains["heading"]
    assert ctrl.speed_gains == result.gains["speed"]


# ---------------------------------------------------------------- the shipped defaults
# The shipped defaults under `agvtrack tune`'s default cost (ITAE heading + ITAE speed + 10 per
# volt above 24 V, default sensor noise, noise seed 0) on the full 40 s circle.


@pytest.mark.parametrize("topology", ["paper", "mixer"])
def test_tuned_fopid_defaults_beat_the_tuned_pid(topology: str) -> None:
    problem = TuningProblem(kind="fopid", topology=topology)
    fopid = DEFAULT_FOPID_GAINS[topology]
    pid = DEFAULT_GAINS[topology]
    x = np.stack(
        [
            problem.vector(fopid["heading"], fopid["speed"]),
            problem.vector(pid["heading"], pid["speed"]),  # λ = μ = 1: exactly the PID
        ]
    )
    run = problem.simulate(x)
    fopid_cost, pid_cost = problem.score(run)
    assert fopid_cost < pid_cost
    # both error terms are lower, and neither pays the voltage penalty on the tuning run
    for error in (run.heading_error, run.speed_error):
        itae = np.trapezoid(run.t * np.abs(error), run.t)
        assert itae[0] < itae[1]
    assert np.all(np.abs(run.voltages).max(axis=(1, 2)) <= 24.0)


# ---------------------------------------------------------------- bad options
@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"kind": "lqr"}, "tune.kind"),
        ({"topology": "crossed"}, "tune.topology"),
        ({"cost": "mse"}, "tune.cost"),
        ({"method": "nelder-mead"}, "tune.method"),
        ({"popsize": 3}, "tune.popsize"),
        ({"method": "pso", "popsize": 1}, "tune.popsize"),
        ({"generations": 0}, "tune.generations"),
        ({"effort_weight": -1.0}, "tune.effort_weight"),
        ({"position_weight": float("nan")}, "tune.position_weight"),
        ({"voltage_cap": 0.0}, "tune.voltage_cap"),
        ({"duration": -5.0}, "tune.duration"),
        ({"realization": "cfe"}, "tune.realization"),
        ({"bounds": [[0, 1]] * 3}, "tune.bounds"),
        ({"bounds": [[1, 0]] * 10}, "tune.bounds"),
        ({"bounds": [[0.0, 1000.0]] * 10}, "tune.bounds"),  # orders must stay inside (0, 2)
        ({"seed": 1.5}, "tune.seed"),
        ({"initial": "random"}, "tune.initial"),
        ({"initial": np.ones(4)}, "tune.initial"),
        ({"measurement_noise": [0.0, 0.002]}, "tune.measurement_noise"),
        ({"measurement_noise": [0.0, 0.0, -0.002, 0.0, 0.0]}, "tune.measurement_noise"),
        ({"noise_seed": -1}, "tune.noise_seed"),
    ],
)
def test_bad_options_are_rejected_naming_the_field(options: dict, field: str) -> None:
    problem_fields = {f.name for f in dataclasses.fields(TuningProblem)}
    problem = {k: v for k, v in options.items() if k in problem_fields}
    search = {k: v for k, v in options.items() if k not in problem_fields}
    with pytest.raises(ConfigError) as info:
        tune_controller(TuningProblem(**problem), SearchOptions(**search))
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: got ")


# ---------------------------------------------------------------- the command
runner = CliRunner()


@pytest.mark.slow
def test_tune_command_writes_loadable_gains_history_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "tuned"
    args = ["tune", "--controller", "pid", "--duration", "2", "--popsize", "4"]
    args += ["--generations", "1", "--no-refine", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    for name in ("gains.json", "history.json", "controller.toml", "convergence.png"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "comparison.png").stat().st_size > 0
    record = json.loads((out / "gains.json").read_text())
    assert record["schema_version"] == 1 and record["kind"] == "tuned_gains"
    history = json.loads((out / "history.json").read_text())["history"]
    assert len(history) == 2 and history[-1] == record["cost"]
    config = load_config(out / "controller.toml")
    ctrl = make_controller(config.controller, config.vehicle_params())
    assert isinstance(ctrl, PIDController)
    assert ctrl.heading_gains.to_dict() == record["gains"]["heading"]
    assert ctrl.speed_gains.to_dict() == record["gains"]["speed"]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--controller", "lqr"], "error: --controller: got 'lqr'; expected one of"),
        (["--cost", "mse"], "error: tune.cost: got 'mse'; expected one of"),
        (["--method", "nm"], "error: tune.method: got 'nm'; expected one of"),
        (["--topology", "x"], "error: tune.topology: got 'x'; expected one of"),
        (["--popsize", "2"], "error: tune.popsize: got 2; expected an integer >= 4"),
        (["--max-gain", "-1"], "error: --max-gain: got -1.0; expected a finite number > 0"),
        (["--heading-noise", "-0.1"], "error: --heading-noise: got -0.1; expected a finite"),
        (["--speed-noise", "nan"], "error: --speed-noise: got nan; expected a finite"),
        (  # a random PID population in [0, 1000]^6 that diverges entirely: nothing is written
            ["--controller", "pid", "--method", "pso", "--popsize", "4", "--generations", "1"]
            + ["--seed", "3", "--duration", "1", "--no-refine"],
            "error: --generations: got 1; expected a longer search",
        ),
    ],
)
def test_tune_command_bad_option_one_line_error(tmp_path: Path, args, expected) -> None:
    out = tmp_path / "o"
    result = runner.invoke(app, ["tune", *args, "--out", str(out)])
    assert result.exit_code == 2
    progress_line = re.compile(r"^\d\d:\d\d:\d\d tune: ")  # the search that ran, if any
    lines = [
        line
        for line in result.output.splitlines()
        if line.strip() and not progress_line.match(line)
    ]
    assert len(lines) == 1, result.output
    assert lines[0].startswith(expected), lines[0]
    assert not out.exists()


def test_refine_re_evaluates_a_start_point_outside_the_bounds() -> None:
    def sphere(x: np.ndarray) -> np.ndarray:
        return np.sum((x - 0.5) ** 2, axis=1)

    start = SearchResult(np.array([2.0, 0.5]), 0.0, [0.0], 1, "given")  # wrong, flattering cost
    result = refine(sphere, start, [[0.0, 1.0], [0.0, 1.0]], iterations=30)
    assert result.cost == pytest.approx(float(sphere(result.x[None])[0]), abs=1e-15)
    assert np.all((result.x >= 0.0) & (result.x <= 1.0))
    assert result.cost < 0.25  # from the clipped start (1.0, 0.5), cost 0.25, it improved


@pytest.mark.parametrize("cap", [0.0, -1.0, float("inf"), "24"])
def test_a_bad_voltage_cap_message_states_the_rule_it_applies(cap: object) -> None:
    # Zero is refused, so the message must not say ">= 0" (as it once did for negative caps).
    with pytest.raises(ConfigError) as info:
        TuningProblem(kind="pid", duration=2.0, voltage_cap=cap)
    assert info.value.field == "tune.voltage_cap"
    assert "> 0 [V]" in info.value.allowed and ">= 0" not in info.value.allowed
