"""Loading networks: every field checked, a bad field named, never a network that outputs NaN.

Property-based (hypothesis): MLP construction from generated layer sizes, and loading of saved
networks with one generated corruption of a field.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agvtrack.errors import ModelFileError
from agvtrack.nn import MLP


def _trained_doc() -> dict:
    rng = np.random.default_rng(0)
    x = rng.uniform(-2.0, 2.0, (40, 3))
    x[:, 2] = 0.5  # a constant input: removeconstantrows has something to remove
    y = np.sin(x[:, :1]) + 10.0
    net = MLP([3, 4, 1], seed=0).configure(x, y)
    return {"schema_version": 1, "kind": "mlp", **net.to_dict()}


DOC = _trained_doc()
X_PROBE = np.random.default_rng(1).uniform(-2.0, 2.0, (16, 3))


def _write(tmp_path, doc) -> object:
    path = tmp_path / "net.json"
    path.write_text(json.dumps(doc))
    return path


def _output_steps(doc):
    return doc["output_processing"]["settings"]["steps"]


@pytest.mark.parametrize("value", [None, [None], [], [1.0, 2.0], [float("nan")], [0.0], "1"])
def test_bad_mapminmax_gain_is_refused_and_named(tmp_path, value):
    doc = copy.deepcopy(DOC)
    steps = _output_steps(doc)
    index = [s["name"] for s in steps].index("mapminmax")
    steps[index]["gain"] = value
    with pytest.raises(
        ModelFileError, match=rf"output_processing\.settings\.steps\[{index}\]\.gain"
    ):
        MLP.load(_write(tmp_path, doc))


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["input_processing"]["settings"]["steps"][0].update(keep=[0, 7]), "keep"),
        (lambda d: d["input_processing"]["settings"]["steps"][0].update(value=[None]), "value"),
        (lambda d: d["input_processing"]["settings"]["steps"][1].update(xoffset=None), "xoffset"),
        (lambda d: d["input_processing"]["settings"]["steps"][1].update(xmin=[0.0, "a"]), "xmin"),
        (lambda d: d["input_processing"]["settings"].update(steps=[{"name": "pca"}]), "name"),
        (lambda d: d.update(input_range=[[0, 1]]), "input_range"),
        (lambda d: d.update(weights=[None] * len(d["weights"])), "weights"),
        (lambda d: d.update(configured="yes"), "configured"),
        (lambda d: d.update(seed=1.5), "seed"),
    ],
)
def test_every_field_is_checked(tmp_path, mutate, field):
    doc = copy.deepcopy(DOC)
    mutate(doc)
    with pytest.raises(ModelFileError, match=field):
        MLP.load(_write(tmp_path, doc))


def _leaves(node, path=()):
    """Paths of every scalar in a JSON document (list entries included)."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaves(value, (*path, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _leaves(value, (*path, i))
    else:
        yield path


LEAVES = [p for p in _leaves(DOC) if p and p[0] not in ("kind", "schema_version")]


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    leaf=st.sampled_from(LEAVES),
    value=st.sampled_from([None, float("nan"), float("inf"), -1e308, 0, -1, "x", [], {}, True]),
)
def test_a_corrupted_field_is_an_error_or_harmless(tmp_path, leaf, value):
    doc = copy.deepcopy(DOC)
    node = doc
    for key in leaf[:-1]:
        node = node[key]
    node[leaf[-1]] = value
    path = tmp_path / "net.json"
    # json writes nan/inf as NaN/Infinity, which Python's json reads back as floats
    path.write_text(json.dumps(doc))
    try:
        net = MLP.load(path)
    except ModelFileError as exc:
        assert str(exc).startswith(str(path))
        return
    # loaded: then the network must still be usable, finite outputs on finite inputs
    with np.errstate(all="ignore"):
        y = net(X_PROBE)
    assert y.shape == (16, 1) and np.all(np.isfinite(y)), (leaf, value)


@given(
    sizes=st.lists(st.integers(1, 6), min_size=2, max_size=4),
    seed=st.integers(0, 2**31 - 1),
)
@settings(max_examples=40, deadline=None)
def test_construction_from_valid_sizes(sizes, seed):
    net = MLP(sizes, seed=seed)
    expected = sum(sizes[i + 1] * (sizes[i] + 1) for i in range(len(sizes) - 1))
    assert net.n_params == expected and net.params.shape == (expected,)
    assert np.all(np.isfinite(net.params))
    y = net(np.zeros((2, sizes[0])))
    assert y.shape == (2, sizes[-1]) and np.all(np.isfinite(y))
    again = MLP.from_dict(net.to_dict())
    np.testing.assert_array_equal(again.params, net.params)


@given(
    sizes=st.one_of(
        st.lists(st.integers(-3, 0), min_size=2, max_size=3),
        st.lists(st.integers(1, 5), min_size=0, max_size=1),
        st.lists(st.floats(1.1, 4.9).filter(lambda v: v != int(v)), min_size=2, max_size=3),
        st.just(["3", "x"]),
    )
)
@settings(max_examples=40, deadline=None)
def test_construction_from_invalid_sizes_names_layer_sizes(sizes):
    with pytest.raises(ValueError, match="layer_sizes"):
        MLP(sizes)


def test_a_folder_or_unreadable_path_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match="is a folder"):
        MLP.load(tmp_path)
    binary = tmp_path / "net.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ModelFileError, match="not a valid JSON"):
        MLP.load(binary)
