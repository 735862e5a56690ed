"""Saving and loading: atomic writes, versioned files, run folders complete or marked failed."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from agvtrack.errors import ConfigError, ModelFileError
from agvtrack.io import (
    RUN_MANIFEST,
    RunFolder,
    atomic_write_text,
    is_run_folder,
    mark_run_folder,
    read_json,
    read_npz,
    utc_timestamp,
    write_json,
    write_npz,
)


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
    with pytest.raises(RuntimeError, match="boom"), RunFolder(target, force=True) as folder:
        (folder / "b.txt").write_text("2")
        raise RuntimeError("boom")
    assert (target / "a.txt").exists()  # the previous complete run is untouched
    failed = tmp_path / "run.failed"
    assert "RuntimeError: boom" in (failed / "FAILED.txt").read_text()
    assert (failed / "b.txt").exists()
    with RunFolder(target, force=True) as folder:
        (folder / "c.txt").write_text("3")
    assert sorted(p.name for p in target.iterdir()) == [RUN_MANIFEST, "c.txt"]
    assert not failed.exists()


def _write_run(target: Path, name: str, **kwargs) -> None:
    with RunFolder(target, **kwargs) as folder:
        (folder / name).write_text(name)


def test_a_folder_with_user_files_is_refused_and_left_untouched(tmp_path: Path) -> None:
    user = tmp_path / "mydata"
    user.mkdir()
    (user / "thesis.tex").write_text("precious")
    for force in (False, True):
        with pytest.raises(ConfigError, match="files agvtrack did not write"):
            _write_run(user, "a.txt", force=force)
    assert sorted(p.name for p in user.iterdir()) == ["thesis.tex"]
    assert (user / "thesis.tex").read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mydata"]


def test_a_file_in_the_way_is_refused(tmp_path: Path) -> None:
    (tmp_path / "out").write_text("mine")
    with pytest.raises(ConfigError, match="a file is in the way"):
        _write_run(tmp_path / "out", "a.txt", force=True)
    assert (tmp_path / "out").read_text() == "mine"


@pytest.mark.parametrize("name", [".", "..", "/", "~", "CWD", "PARENT", "sub/.."])
def test_protected_folders_are_never_accepted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str
) -> None:
    work = tmp_path / "parent" / "work"
    work.mkdir(parents=True)
    (work / "keep.txt").write_text("k")
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "parent"))
    path = {"~": Path.home(), "CWD": work, "PARENT": tmp_path}.get(name, Path(name))
    with pytest.raises(ConfigError, match="--out"):
        _write_run(path, "a.txt", force=True)
    assert (work / "keep.txt").read_text() == "k"
    assert sorted(p.name for p in work.iterdir()) == ["keep.txt"]


def test_an_earlier_run_is_replaced_only_with_force(tmp_path: Path) -> None:
    target = tmp_path / "run"
    _write_run(target, "first.txt")
    assert is_run_folder(target)
    with pytest.raises(ConfigError, match="pass --force to replace it, or choose another"):
        _write_run(target, "second.txt")
    assert (target / "first.txt").exists()
    _write_run(target, "second.txt", force=True)
    assert not (target / "first.txt").exists()
    assert (target / "second.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.lock", "run"]  # the lock stays


def test_an_empty_folder_is_accepted(tmp_path: Path) -> None:
    target = tmp_path / "empty"
    target.mkdir()
    _write_run(target, "a.txt")
    assert (target / "a.txt").exists()


def test_the_manifest_names_the_command(tmp_path: Path) -> None:
    _write_run(tmp_path / "run", "a.txt", command="simulate")
    manifest = json.loads((tmp_path / "run" / RUN_MANIFEST).read_text())
    assert manifest["kind"] == "run_folder"
    assert manifest["command"] == "simulate"
    assert manifest["schema_version"] == 1


def test_a_kill_between_the_two_renames_is_recovered(tmp_path: Path) -> None:
    target = tmp_path / "run"
    _write_run(target, "old.txt")
    # the state a kill after "rename the old folder aside" leaves: NAME gone, .NAME.old there
    os.replace(target, tmp_path / ".run.old")
    with pytest.raises(ConfigError, match="pass --force"):
        _write_run(target, "new.txt")  # the old run is back, and protected again
    assert (target / "old.txt").exists()
    assert not (tmp_path / ".run.old").exists()


def test_a_kill_after_the_swap_deletes_the_old_folder_next_time(tmp_path: Path) -> None:
    target = tmp_path / "run"
    # the state a kill after the swap leaves: the new NAME complete, the old one still aside
    _write_run(target, "new.txt")
    aside = tmp_path / ".run.old"
    aside.mkdir()
    mark_run_folder(aside, "simulate")
    (aside / "old.txt").write_text("old")
    _write_run(target, "newer.txt", force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.lock", "run"]  # the lock stays
    assert (target / "newer.txt").exists()


def test_the_swap_renames_aside_before_it_deletes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "run"
    _write_run(target, "old.txt")
    calls: list[tuple[str, str]] = []
    real_replace = os.replace

    def recording_replace(src, dst) -> None:  # noqa: ANN001
        if Path(src).parent == tmp_path:  # the folder renames, not the files written inside
            calls.append((Path(src).name, Path(dst).name))
        if Path(dst).name == "run" and Path(src).name.endswith(".partial"):
            # the moment between the two renames: the old run is safe aside
            assert (tmp_path / ".run.old" / "old.txt").exists()
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", recording_replace)
    _write_run(target, "new.txt", force=True)
    assert [(src if dst != "run" else "staging", dst) for src, dst in calls] == [
        ("run", ".run.old"),
        ("staging", "run"),
    ]
    assert calls[1][0].startswith(".run.") and calls[1][0].endswith(".partial")


def test_interrupt_leaves_a_failed_folder(tmp_path: Path) -> None:
    target = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt), RunFolder(target) as folder:
        (folder / "half.txt").write_text("1")
        raise KeyboardInterrupt
    assert "KeyboardInterrupt" in (tmp_path / "run.failed" / "FAILED.txt").read_text()
    assert not target.exists()


def test_an_unwritable_parent_is_refused_before_any_work(tmp_path: Path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        with pytest.raises(ConfigError, match="a writable location"):
            RunFolder(locked / "run").__enter__()
    finally:
        locked.chmod(0o700)


def test_a_second_run_on_the_same_folder_is_refused_at_once(tmp_path: Path) -> None:
    target = tmp_path / "run"
    _write_run(target, "old.txt")
    with RunFolder(target, force=True) as first:
        (first / "a.txt").write_text("1")
        for force in (False, True):
            with pytest.raises(ConfigError, match=r"another agvtrack run holds \.run\.lock"):
                _write_run(target, "b.txt", force=force)
        assert first.exists()  # the second run touched nothing of the first's
    assert sorted(p.name for p in target.iterdir()) == [RUN_MANIFEST, "a.txt"]
    _write_run(target, "c.txt", force=True)  # released: the next run may write
    assert (target / "c.txt").exists()


def test_each_run_stages_in_its_own_folder(tmp_path: Path) -> None:
    one, two = RunFolder(tmp_path / "run"), RunFolder(tmp_path / "run")
    assert one.partial != two.partial
    assert one.partial.name.startswith(f".run.{os.getpid()}-")
    assert one.partial.name.endswith(".partial")


def test_staging_folders_of_dead_runs_are_cleaned_only_when_ours(tmp_path: Path) -> None:
    target = tmp_path / "run"
    dead = tmp_path / ".run.123-0badf00d.partial"
    dead.mkdir()
    (dead / RUN_MANIFEST).write_text(json.dumps({"kind": "run_folder"}))
    legacy = tmp_path / ".run.partial"
    legacy.mkdir()
    users = tmp_path / ".run.456-deadbeef.partial"
    users.mkdir()
    (users / "notes.txt").write_text("mine")
    _write_run(target, "a.txt")
    assert not dead.exists() and not legacy.exists()
    assert (users / "notes.txt").read_text() == "mine"


def test_a_failure_on_a_full_disk_still_leaves_name_failed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    target = tmp_path / "run"
    with pytest.raises(OSError), RunFolder(target):
        real_write_text = Path.write_text

        def full(self: Path, *args, **kwargs):  # noqa: ANN002, ANN003, ANN202
            if self.name == "FAILED.txt":
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_write_text(self, *args, **kwargs)

        monkeypatch.setattr(Path, "write_text", full)
        raise OSError(errno.ENOSPC, "No space left on device")
    assert (tmp_path / "run.failed").is_dir()
    assert not target.exists()


@pytest.mark.parametrize("path", ["a" * 201, "x/" * 2001, "with\0nul"], ids=["name", "path", "nul"])
def test_over_long_paths_are_refused_naming_the_option(tmp_path: Path, path: str) -> None:
    with pytest.raises(ConfigError, match=r"^--out: .*a path of at most 4000 bytes"):
        RunFolder(tmp_path / path).__enter__()
    assert list(tmp_path.iterdir()) == []


def test_read_limited_reads_no_more_than_the_limit(tmp_path: Path) -> None:
    from agvtrack.io import read_limited

    def refuse(reason: str) -> ConfigError:
        return ConfigError("--x", "f", reason)

    path = tmp_path / "f"
    path.write_bytes(b"12345")
    assert read_limited(path, 5, refuse) == b"12345"
    with pytest.raises(ConfigError, match="a file of at most 4 bytes"):
        read_limited(path, 4, refuse)
    with pytest.raises(ConfigError, match="a regular file"):
        read_limited("/dev/zero", 1 << 20, refuse)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="a regular file"):  # at once: no writer is awaited
        read_limited(fifo, 1 << 20, refuse)
    with pytest.raises(ConfigError, match="an existing file"):
        read_limited(tmp_path / "missing", 10, refuse)
    with pytest.raises(ConfigError, match="this is a folder"):
        read_limited(tmp_path, 10, refuse)


def test_json_and_toml_nested_too_deep_are_refused(tmp_path: Path) -> None:
    from agvtrack.config import read_toml
    from agvtrack.io import MAX_NESTING

    fine = tmp_path / "fine.json"
    fine.write_text(json.dumps({"kind": "k", "schema_version": 1, "x": [[1]] * 3}))
    assert read_json(fine, kind="k")["x"] == [[1]] * 3
    for depth in (MAX_NESTING + 1, 100_000):  # the second is beyond Python's recursion limit
        deep = tmp_path / f"deep{depth}.json"
        deep.write_text(
            '{"kind": "k", "schema_version": 1, "x": ' + "[" * depth + "]" * depth + "}"
        )
        with pytest.raises(ModelFileError, match=f"nested at most {MAX_NESTING} levels"):
            read_json(deep, kind="k")
    toml = tmp_path / "deep.toml"
    toml.write_text("a = " + "[" * 3000 + "]" * 3000 + "\n")
    with pytest.raises(ConfigError, match=f"^--config: .*nested at most {MAX_NESTING} levels"):
        read_toml(toml)
    with pytest.raises(ConfigError, match="^--config: .*regular file"):
        read_toml("/dev/zero")


def test_an_oversized_json_is_refused_before_it_is_read(tmp_path: Path) -> None:
    from agvtrack.io import MAX_FILE_BYTES

    big = tmp_path / "big.json"
    with open(big, "wb") as handle:
        handle.truncate(MAX_FILE_BYTES["json"] + 1)  # sparse
    with pytest.raises(ModelFileError, match="a file of at most 64 MiB"):
        read_json(big, kind="mlp")


def test_the_recorded_date_is_utc_to_the_second():
    import datetime
    import re

    stamp = utc_timestamp()
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", stamp)
    then = datetime.datetime.strptime(stamp, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=datetime.UTC)
    assert abs(datetime.datetime.now(datetime.UTC) - then) < datetime.timedelta(minutes=1)
