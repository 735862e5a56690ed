"""The Python snippets of docs/export.md run as written, in order, and give what they claim."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from export_cbuild import compiler

DOC = Path(__file__).resolve().parents[2] / "docs" / "export.md"


def test_export_guide_snippets_run(tmp_path, monkeypatch, capsys):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("control.statesp")  # not "control": tests/control would be found
    compiler()  # skips without a C compiler
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) >= 5
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(DOC), "exec"), namespace)
    net, X_test = namespace["net"], namespace["X_test"]
    assert np.max(np.abs(namespace["y"] - net(X_test))) <= 1e-12 * np.max(np.abs(net(X_test)))
    assert np.max(np.abs(namespace["y_c"] - net(X_test).ravel())) <= 1e-12 * np.max(
        np.abs(net(X_test))
    )
    for name in ("tiny.json", "tiny.onnx", "tiny.mat", "c_out/tiny.c", "c_out/fopid.h"):
        assert (tmp_path / name).exists()
    capsys.readouterr()
