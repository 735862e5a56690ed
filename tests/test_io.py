"""Saving and loading: atomic writes, versioned files, run folders complete or marked failed."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from agvtrack.errors import ModelFileError
from agvtrack.io import RunFolder, atomic_write_text, read_json, read_npz, write_json, write_npz


def test_atomic_write_leaves_no_temporary_and_uses_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a" / "b.txt", "hello")
    finally:
        os.umask(old)
    assert path.read_text() == "hello"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in path.parent.iterdir()] == ["b.txt"]


def test_json_round_trip_checks_kind_and_version(tmp_path: Path) -> None:
    path = write_json(tmp_path / "m.json", {"x": np.arange(3), "inf": float("inf")}, kind="demo")
    document = read_json(path, kind="demo")
    assert document["x"] == [0, 1, 2]
    assert document["inf"] == "inf"
    with pytest.raises(ModelFileError, match="kind is 'demo'; expected 'other'"):
        read_json(path, kind="other")
    path.write_text('{"kind": "demo", "schema_version": 99}')
    with pytest.raises(ModelFileError, match="schema_version is 99"):
        read_json(path, kind="demo")
    path.write_text("{not json")
    with pytest.raises(ModelFileError, match="not a valid JSON file"):
        read_json(path, kind="demo")


def test_npz_round_trip_refuses_other_kinds(tmp_path: Path) -> None:
    path = write_npz(tmp_path / "a.npz", {"a": np.eye(2)}, kind="demo")
    np.testing.assert_array_equal(read_npz(path, kind="demo")["a"], np.eye(2))
    with pytest.raises(ModelFileError, match="not an agvtrack 'other' file"):
        read_npz(path, kind="other")


def test_run_folder_is_complete_or_marked_failed(tmp_path: Path) -> None:
    target = tmp_path / "run"
    with RunFolder(target) as folder:
        (folder / "a.txt").write_text("1")
        assert not target.exists()  # nothing visible until complete
    assert (target / "a.txt").read_text() == "1"
    with pytest.raises(RuntimeError, match="boom"), RunFolder(target) as folder:
        (folder / "b.txt").write_text("2")
        raise RuntimeError("boom")
    assert (target / "a.txt").exists()  # the previous complete run is untouched
    failed = tmp_path / "run.failed"
    assert "RuntimeError: boom" in (failed / "FAILED.txt").read_text()
    assert (failed / "b.txt").exists()
    with RunFolder(target) as folder:
        (folder / "c.txt").write_text("3")
    assert sorted(p.name for p in target.iterdir()) == ["c.txt"]
    assert not failed.exists()
