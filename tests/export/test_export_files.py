"""Exports never replace a file agvtrack did not write: a record with its hash says which."""

from __future__ import annotations

import json

import numpy as np
import pytest
from export_helpers import make_network
from scipy.io import savemat

from agvtrack.errors import ConfigError
from agvtrack.export import to_c, to_mat, to_onnx
from agvtrack.export._files import record_path, written_by_agvtrack


def test_a_users_savemat_file_is_not_replaced_without_force(tmp_path):
    users = tmp_path / "data.mat"
    savemat(users, {"measurements": np.arange(6.0).reshape(2, 3)})  # a real MAT-file
    before = users.read_bytes()
    net = make_network(("tansig", "purelin"))
    with pytest.raises(ConfigError, match=r"^path: .*not one.*--force"):
        to_mat(net, users)
    assert users.read_bytes() == before
    assert not record_path(users).exists()
    to_mat(net, users, force=True)
    assert users.read_bytes() != before and written_by_agvtrack(users, "mat")
    to_mat(net, users)  # now an earlier, unchanged export: replaced without force


def test_a_users_onnx_model_is_not_replaced_without_force(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("Relu", ["x"], ["y"])],
        "users",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])],
    )
    users = tmp_path / "model.onnx"
    onnx.save(helper.make_model(graph), str(users))
    before = users.read_bytes()
    net = make_network(("tansig", "purelin"))
    with pytest.raises(ConfigError, match="not one"):
        to_onnx(net, users)
    assert users.read_bytes() == before
    to_onnx(net, users, force=True)
    assert onnx.load(str(users)).graph.input[0].name == "x"
    record = json.loads(record_path(users).read_text())
    assert record["kind"] == "export_record" and record["format"] == "onnx"
    assert record["file"] == "model.onnx" and record["bytes"] == users.stat().st_size


def test_an_export_edited_since_is_not_replaced_without_force(tmp_path):
    net = make_network(("tansig", "purelin"))
    header, source = to_c(net, tmp_path)
    assert written_by_agvtrack(source, "c") and written_by_agvtrack(header, "c")
    source.write_text(source.read_text() + "/* my fix */\n")  # banner kept, content changed
    with pytest.raises(ConfigError, match="not one"):
        to_c(net, tmp_path)
    assert source.read_text().endswith("/* my fix */\n")
    to_c(net, tmp_path, force=True)
    assert written_by_agvtrack(source, "c")


def test_a_record_of_another_format_or_a_foreign_record_does_not_vouch(tmp_path):
    net = make_network(("tansig", "purelin"))
    path = to_mat(net, tmp_path / "net.mat")
    assert not written_by_agvtrack(path, "onnx")
    record_path(path).write_text("{}")
    with pytest.raises(ConfigError, match="not one"):
        to_mat(net, path)
    fresh = tmp_path / "fresh.mat"
    record_path(fresh).write_text("my notes")  # someone else's file where the record goes
    with pytest.raises(ConfigError, match="not one"):
        to_mat(net, fresh)
    assert record_path(fresh).read_text() == "my notes" and not fresh.exists()
