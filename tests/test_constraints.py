"""Every public parameter under the constraint mechanism has a declared constraint, and a bad value
for any declared field is a ConfigError naming that field (scikit-learn's
``test_check_param_validation`` idea, over agvtrack's tables of :mod:`agvtrack._validate`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from numbers import Integral, Real

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack import _validate
from agvtrack._validate import NONE, ArrayLike, Boolean, Interval, Pair, StrOptions
from agvtrack.env import TrackingConfig, TrackingVectorEnv
from agvtrack.env.core import (
    DEFAULT_REFERENCE_RANGES,
    DEFAULT_WEIGHTS,
    RANGE_CONSTRAINT,
    TRACKING_CONSTRAINTS,
    VARIABLE_FIELDS,
    VARIATION_CONSTRAINT,
    WEIGHT_CONSTRAINT,
)
from agvtrack.env.vector import NUM_ENVS_CONSTRAINT
from agvtrack.errors import ConfigError
from agvtrack.nn import (
    MLP,
    AdamOptions,
    Division,
    Evaluation,
    GDOptions,
    LMOptions,
    NewtonOptions,
    Stop,
    train,
)
from agvtrack.nn.train import TRAIN_CONSTRAINTS
from agvtrack.optim import LM_CONSTRAINTS, SolverOptions, levenberg_marquardt
from agvtrack.report.animation import (
    FRAME_INDICES_CONSTRAINTS,
    LOAD_RUNS_CONSTRAINTS,
    SCENE_CONSTRAINTS,
    WRITE_ANIMATION_CONSTRAINTS,
    Scene,
    frame_indices,
    load_runs,
    write_animation,
)

OPTIONS_CLASSES = [Stop, LMOptions, GDOptions, AdamOptions, NewtonOptions, Division, Evaluation]
FUNCTIONS = [
    (train, TRAIN_CONSTRAINTS),
    (levenberg_marquardt, LM_CONSTRAINTS),
    (frame_indices, FRAME_INDICES_CONSTRAINTS),
    (load_runs, LOAD_RUNS_CONSTRAINTS),
    (Scene, SCENE_CONSTRAINTS),
    (write_animation, WRITE_ANIMATION_CONSTRAINTS),
]


# ----------------------------------------------------------------------------- coverage
@pytest.mark.parametrize(("function", "table"), FUNCTIONS, ids=lambda f: getattr(f, "__name__", ""))
def test_every_parameter_of_the_public_functions_has_a_constraint(function, table):
    parameters = list(inspect.signature(function).parameters)
    assert parameters == list(table), set(parameters) ^ set(table)


@pytest.mark.parametrize("cls", [*OPTIONS_CLASSES, SolverOptions], ids=lambda c: c.__name__)
def test_every_field_of_the_options_classes_has_a_constraint(cls):
    names = [f.name for f in dataclasses.fields(cls)]
    assert names == list(cls.CONSTRAINTS), set(names) ^ set(cls.CONSTRAINTS)
    constructor = list(inspect.signature(cls).parameters)
    assert constructor == names
    assert cls.__dataclass_params__.frozen


def test_every_setting_of_the_environments_has_a_constraint():
    # TrackingEnv(**settings) and TrackingVectorEnv(n, **settings) build a TrackingConfig
    names = [f.name for f in dataclasses.fields(TrackingConfig)]
    assert names == list(TRACKING_CONSTRAINTS), set(names) ^ set(TRACKING_CONSTRAINTS)
    assert list(inspect.signature(TrackingConfig).parameters) == names
    vector = list(inspect.signature(TrackingVectorEnv).parameters)
    assert vector == ["num_envs", "config", "render_mode", "settings"]


def test_solver_options_are_the_option_parameters_of_levenberg_marquardt_in_order():
    # levenberg_marquardt builds SolverOptions positionally from its own option parameters
    parameters = list(inspect.signature(levenberg_marquardt).parameters)
    fields = [f.name for f in dataclasses.fields(SolverOptions)]
    start = parameters.index(fields[0])
    assert parameters[start : start + len(fields)] == fields


def test_nn_train_takes_at_most_twelve_parameters():
    assert len(inspect.signature(train).parameters) <= 12


def test_options_are_frozen_and_refuse_unknown_keys():
    options = LMOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.mu = 1.0  # type: ignore[misc]
    with pytest.raises(ConfigError, match=r"^options\.learning_rate: got") as info:
        GDOptions.coerce("options", {"learning_rate": 0.1})
    assert info.value.field == "options.learning_rate"


# ----------------------------------------------------------------------------- bad values
def _below(interval: Interval) -> st.SearchStrategy:
    if interval.left is None:
        return st.nothing()
    left = float(interval.left)
    outside = st.floats(max_value=left - max(1.0, abs(left)) * 1e-9, allow_nan=False)
    if interval.closed in ("right", "neither"):
        outside = outside | st.just(left)
    if interval.allow_inf:
        outside = outside.filter(lambda v: not (v == -math.inf and left == -math.inf))
    return outside


def _above(interval: Interval) -> st.SearchStrategy:
    if interval.right is None:
        return st.nothing()
    right = float(interval.right)
    outside = st.floats(min_value=right + max(1.0, abs(right)) * 1e-9, allow_nan=False)
    if interval.closed in ("left", "neither"):
        outside = outside | st.just(right)
    return outside


def _bad_for_interval(interval: Interval) -> st.SearchStrategy:
    numeric_text = st.floats(0.01, 10).map(str)
    bad = st.booleans() | numeric_text | st.just(math.nan) | _below(interval) | _above(interval)
    if not interval.allow_inf:
        bad = bad | st.sampled_from([math.inf, -math.inf])
    if interval.kind is Integral:
        # an integer-valued float is not an integer count either
        bad = bad | st.floats(allow_nan=False, allow_infinity=False).filter(
            lambda v: interval.left is None or v >= interval.left
        )
    elif interval.left is not None and interval.left > -math.inf:
        bad = bad | st.integers(max_value=math.floor(interval.left) - 1)
    return bad


def _bad_values(rule) -> st.SearchStrategy:
    """Values outside ``rule`` by its declaration (not by asking the checker)."""
    alternatives = rule if isinstance(rule, tuple) else (rule,)
    main = alternatives[0]
    if isinstance(main, Interval):
        bad = _bad_for_interval(main)
    elif isinstance(main, Boolean):
        bad = st.integers(0, 1) | st.sampled_from(["True", "false", "yes"])
    elif isinstance(main, StrOptions):
        bad = st.text(max_size=8).filter(lambda s: s not in main.options) | st.integers()
    elif isinstance(main, Pair):
        item = main.item
        good = st.floats(item.left, 0.999) if isinstance(item, Interval) else st.just(0.5)
        bad = (
            st.lists(good, max_size=4).filter(lambda v: len(v) != 2).map(tuple)
            | st.tuples(_bad_for_interval(item), good)
            | st.tuples(good, _bad_for_interval(item))
            | st.just("ab")
        )
    else:  # pragma: no cover - the tables below only hold the kinds above
        raise AssertionError(rule)
    if NONE not in alternatives:
        bad = bad | st.none()
    return bad


def _checked_fields():
    """(class, field, rule) of every field whose constraint says which values are bad."""
    for cls in [*OPTIONS_CLASSES, SolverOptions]:
        for name, rule in cls.CONSTRAINTS.items():
            alternatives = rule if isinstance(rule, tuple) else (rule,)
            if any(isinstance(a, ArrayLike) for a in alternatives):
                continue  # checked against the data (fd_step against x0, ratios, indices)
            if isinstance(alternatives[0], Interval | Boolean | StrOptions | Pair):
                yield cls, name, rule


CHECKED = list(_checked_fields())


def test_the_property_test_covers_every_scalar_field():
    covered = {(cls.__name__, name) for cls, name, _ in CHECKED}
    # array-like fields (division ratios and indices, fd_step) are checked against the data
    assert len(covered) >= 40 and ("GDOptions", "max_perf_inc") in covered


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_a_bad_value_of_any_field_is_a_config_error_naming_it(data):
    cls, name, rule = data.draw(st.sampled_from(CHECKED), label="field")
    value = data.draw(_bad_values(rule), label="value")
    with pytest.raises(ConfigError) as info:
        cls(**{name: value})
    assert info.value.field == getattr(cls, "FIELD_PREFIX", "") + name


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_a_bad_option_given_to_train_is_refused_before_training(data):
    cls, name, rule = data.draw(
        st.sampled_from([c for c in CHECKED if c[0] in (LMOptions, GDOptions, AdamOptions)])
    )
    value = data.draw(_bad_values(rule))
    algorithm = {LMOptions: "lm", GDOptions: "gdx", AdamOptions: "adam"}[cls]
    calls = []
    with pytest.raises(ConfigError) as info:
        train(MLP([2, 3, 1]), X, Y, algorithm, options={name: value}, progress=calls.append)
    assert info.value.field == name and calls == []


# ----------------------------------------------------------------------------- the named cases
RNG = np.random.default_rng(0)
X = RNG.uniform(-1, 1, (30, 2))
Y = X[:, 0] * X[:, 1]


@pytest.mark.parametrize(
    ("algorithm", "cls", "options", "field"),
    [
        ("lm", LMOptions, {"mu": "0.001"}, "mu"),
        ("lm", LMOptions, {"mu": True}, "mu"),
        ("adam", AdamOptions, {"adam_betas": (2, -1)}, "adam_betas"),
        ("gda", GDOptions, {"lr_inc": -5}, "lr_inc"),
        ("gda", GDOptions, {"max_perf_inc": "x"}, "max_perf_inc"),
    ],
)
def test_the_values_train_used_to_accept_are_refused_naming_the_field(
    algorithm, cls, options, field
):
    with pytest.raises(ConfigError, match=f"^{field}: got") as info:
        cls(**options)
    assert info.value.field == field
    with pytest.raises(ConfigError, match=f"^{field}: got") as info:
        train(MLP([2, 3, 1]), X, Y, algorithm, options=options)  # the mapping form
    assert info.value.field == field


@pytest.mark.parametrize(
    ("options", "field"),
    [({"mu0": "0.001"}, "mu0"), ({"mu0": True}, "mu0"), ({"tau": -5}, "tau")],
)
def test_levenberg_marquardt_refuses_the_same_values(options, field):
    with pytest.raises(ConfigError, match=f"^{field}: got"):
        levenberg_marquardt(lambda b: b - 1.0, [0.0, 0.0], **options)


def test_the_checker_is_the_one_of_validate():
    # one style: the numbers the table refuses are the ones the scalar checks refuse
    table = {"dt": Interval(Real, 0, None, closed="neither", unit="s")}
    for value in (0.0, -1.0, math.nan, math.inf, True, "1"):
        with pytest.raises(ConfigError) as table_error:
            _validate.check_constraints(table, {"dt": value})
        with pytest.raises(ConfigError) as scalar_error:
            _validate.positive("dt", value, "s")
        assert str(table_error.value) == str(scalar_error.value)


# ----------------------------------------------------------------------------- env, animation
def _declared_scalars(table):
    """(name, rule) of the entries of ``table`` whose alternatives all say which values are bad."""
    for name, rule in table.items():
        alternatives = rule if isinstance(rule, tuple) else (rule,)
        if all(
            isinstance(a, Interval | Boolean | StrOptions | Pair) or a is NONE for a in alternatives
        ):
            yield name, rule


ENV_CHECKED = list(_declared_scalars(TRACKING_CONSTRAINTS))
ANIMATION_CHECKED = [
    (function, name, rule)
    for function, table in [
        (frame_indices, FRAME_INDICES_CONSTRAINTS),
        (load_runs, LOAD_RUNS_CONSTRAINTS),
        (Scene, SCENE_CONSTRAINTS),
        (write_animation, WRITE_ANIMATION_CONSTRAINTS),
    ]
    for name, rule in _declared_scalars(table)
]
# arguments that are valid for everything checked before the parameter under test
ANIMATION_ARGUMENTS = {
    frame_indices: {"samples": 10, "every": 2},
    load_runs: {"paths": ["no/such/run"]},
    Scene: {"runs": {}},
    write_animation: {"runs": {}, "out": "never.gif"},
}


def test_the_env_and_animation_property_tests_cover_their_numbers():
    assert {"voltage_limit", "sample_time", "dt", "duration", "termination_penalty"} <= {
        name for name, _ in ENV_CHECKED
    }
    covered = {(f.__name__, name) for f, name, _ in ANIMATION_CHECKED}
    assert {("write_animation", "fps"), ("write_animation", "every"), ("Scene", "dpi")} <= covered
    assert ("load_runs", "member") in covered and ("frame_indices", "samples") in covered


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_a_bad_env_setting_is_a_config_error_naming_it(data):
    name, rule = data.draw(st.sampled_from(ENV_CHECKED), label="setting")
    value = data.draw(_bad_values(rule), label="value")
    with pytest.raises(ConfigError) as info:
        TrackingConfig(**{name: value})
    assert info.value.field == f"env.{name}"


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_a_bad_entry_of_an_env_mapping_is_a_config_error_naming_it(data):
    kind = data.draw(st.sampled_from(["weights", "parameter_variations", "reference_ranges"]))
    if kind == "weights":
        key = data.draw(st.sampled_from(list(DEFAULT_WEIGHTS)))
        value = data.draw(_bad_values(WEIGHT_CONSTRAINT).filter(lambda v: v is not None))
        settings_, field = {"weights": {key: value}}, f"env.weights.{key}"
    elif kind == "parameter_variations":
        key = data.draw(st.sampled_from(list(VARIABLE_FIELDS)))
        value = data.draw(_bad_values(VARIATION_CONSTRAINT).filter(lambda v: v is not None))
        settings_, field = {kind: {key: value}}, f"env.parameter_variations.{key}"
    else:
        reference = data.draw(st.sampled_from(list(DEFAULT_REFERENCE_RANGES)))
        option = data.draw(st.sampled_from(list(DEFAULT_REFERENCE_RANGES[reference])))
        value = data.draw(_bad_values(RANGE_CONSTRAINT).filter(lambda v: v is not None))
        settings_ = {kind: {reference: {option: value}}}
        field = f"env.reference_ranges.{reference}.{option}"
    with pytest.raises(ConfigError) as info:
        TrackingConfig(**settings_)
    assert info.value.field == field


def test_a_reference_range_with_low_above_high_is_refused_naming_it():
    with pytest.raises(ConfigError, match=r"^env\.reference_ranges\.line\.speed: got"):
        TrackingConfig(reference_ranges={"line": {"speed": (0.3, 0.1)}})


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_a_bad_animation_parameter_is_a_config_error_naming_it(data, tmp_path_factory):
    function, name, rule = data.draw(st.sampled_from(ANIMATION_CHECKED), label="parameter")
    value = data.draw(_bad_values(rule), label="value")
    arguments = dict(ANIMATION_ARGUMENTS[function])
    out = tmp_path_factory.mktemp("animation") / "never.gif"
    if function is write_animation:
        arguments["out"] = str(out)
    with pytest.raises(ConfigError) as info:
        function(**(arguments | {name: value}))
    assert info.value.field == name
    assert not out.exists() and not list(out.parent.iterdir())


@settings(max_examples=40, deadline=None)
@given(value=_bad_values(NUM_ENVS_CONSTRAINT))
def test_a_bad_number_of_vector_members_is_refused_naming_it(value):
    with pytest.raises(ConfigError) as info:
        TrackingVectorEnv(value)
    assert info.value.field == "env.num_envs"
