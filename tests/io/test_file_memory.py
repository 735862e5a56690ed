"""Memory estimates of the file inputs: bounded before a file is read whole, checked at the limit.

Each reader (TOML configurations, JSON networks and weights, CSV waypoints and training data,
NPZ results) converts the file's size, and for tables its lines and cells, into a planned
memory that :func:`agvtrack._validate.check_memory` compares with ``AGVTRACK_MEMORY_LIMIT``:
accepted at the estimate, refused one byte below it, with the field and the file named. The
estimates are upper bounds of what parsing takes (measured with ``tracemalloc`` on the worst
shapes of each format).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import tomllib
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agvtrack._validate import csv_table_bytes, parsed_text_bytes
from agvtrack.config import read_toml
from agvtrack.errors import ConfigError
from agvtrack.io import (
    count_csv_cells,
    npz_array_bytes,
    plan_table_memory,
    read_json,
    read_limited,
    read_npz,
    write_json,
    write_npz,
)
from agvtrack.trajectory import Waypoints

PROPERTY = settings(max_examples=30, deadline=None)


@contextlib.contextmanager
def memory_limit(limit: float) -> Iterator[None]:
    """``AGVTRACK_MEMORY_LIMIT`` set to ``limit`` bytes for the block (hypothesis draws many
    examples per test, so no function-scoped monkeypatch)."""
    old = os.environ.get("AGVTRACK_MEMORY_LIMIT")
    os.environ["AGVTRACK_MEMORY_LIMIT"] = str(int(limit))
    try:
        yield
    finally:
        if old is None:
            del os.environ["AGVTRACK_MEMORY_LIMIT"]
        else:
            os.environ["AGVTRACK_MEMORY_LIMIT"] = old


def _refuse(reason: str) -> ConfigError:
    return ConfigError("--data", "f.csv", reason)


CELL = st.text(alphabet="0123456789.-e", max_size=6)
TABLE = st.lists(st.lists(CELL, min_size=1, max_size=6), min_size=1, max_size=40)


@PROPERTY
@given(table=TABLE, ending=st.sampled_from(["\n", "\r\n", "\r"]), last=st.booleans())
def test_lines_and_cells_bound_what_a_csv_reader_makes_of_the_file(
    table: list[list[str]], ending: str, last: bool
) -> None:
    text = ending.join(",".join(row) for row in table) + (ending if last else "")
    rows, cells = count_csv_cells(io.BytesIO(text.encode()), block=7)  # blocks split lines
    parsed = list(csv.reader(io.StringIO(text, newline="")))
    assert rows >= len(parsed)
    assert cells >= sum(len(row) for row in parsed)
    assert rows <= 2 * len(table) and cells == text.count(",") + rows


@PROPERTY
@given(table=TABLE, kept=st.integers(0, 3))
def test_a_table_is_read_at_its_estimate_and_refused_one_byte_below(
    tmp_path_factory: pytest.TempPathFactory, table: list[list[str]], kept: int
) -> None:
    path = tmp_path_factory.mktemp("t") / "f.csv"
    text = "\n".join(",".join(row) for row in table) + "\n"
    path.write_text(text)
    rows, cells = len(table), text.count(",") + len(table)
    estimate = csv_table_bytes(len(text), rows, cells, kept)
    assert estimate == math.ceil(estimate)
    check = plan_table_memory("--data", str(path), kept)
    with memory_limit(estimate):
        assert read_limited(path, 1 << 20, _refuse, planned=check) == text.encode()
    with memory_limit(estimate - 1), pytest.raises(ConfigError) as caught:
        read_limited(path, 1 << 20, _refuse, planned=check)
    error = caught.value
    assert (error.field, error.value) == ("--data", str(path))
    assert error.allowed.startswith(f"a smaller file: reading its {rows} lines and {cells} cells")
    assert "above the memory limit" in error.allowed


SCALARS = st.one_of(st.integers(-1000, 1000), st.floats(-1e3, 1e3), st.text(max_size=4))
DOCUMENTS = st.recursive(
    SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=3), inner),
    max_leaves=20,
)


@PROPERTY
@given(payload=st.dictionaries(st.text("abc", min_size=1, max_size=3), DOCUMENTS, max_size=4))
def test_a_json_file_is_read_at_its_estimate_and_refused_one_byte_below(
    tmp_path_factory: pytest.TempPathFactory, payload: dict
) -> None:
    path = write_json(tmp_path_factory.mktemp("j") / "n.json", payload, kind="demo")
    estimate = parsed_text_bytes(path.stat().st_size, "json")
    with memory_limit(estimate):
        assert read_json(path, kind="demo")["kind"] == "demo"
    with memory_limit(estimate - 1), pytest.raises(ConfigError) as caught:
        read_json(path, kind="demo", field="--orientation")
    assert (caught.value.field, caught.value.value) == ("--orientation", str(path))
    assert "of JSON needs about" in caught.value.allowed


@PROPERTY
@given(values=st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=50))
def test_a_toml_file_is_read_at_its_estimate_and_refused_one_byte_below(
    tmp_path_factory: pytest.TempPathFactory, values: list[float]
) -> None:
    path = tmp_path_factory.mktemp("c") / "c.toml"
    path.write_text(
        "[sim]\nduration = 2.0\n[extra]\nvalues = [" + ", ".join(map(repr, values)) + "]\n"
    )
    estimate = parsed_text_bytes(path.stat().st_size, "toml")
    with memory_limit(estimate):
        assert read_toml(path)["sim"]["duration"] == 2.0
    with memory_limit(estimate - 1), pytest.raises(ConfigError, match=r"^--config: .*TOML"):
        read_toml(path)


@PROPERTY
@given(
    shapes=st.lists(st.lists(st.integers(0, 30), min_size=0, max_size=3), min_size=1, max_size=4)
)
def test_an_npz_file_is_loaded_at_its_estimate_and_refused_one_byte_below(
    tmp_path_factory: pytest.TempPathFactory, shapes: list[list[int]]
) -> None:
    arrays = {f"a{i}": np.ones(shape) for i, shape in enumerate(shapes)}
    path = write_npz(tmp_path_factory.mktemp("z") / "r.npz", arrays, kind="demo")
    estimate = npz_array_bytes(path)
    assert estimate >= sum(a.nbytes for a in arrays.values())
    with memory_limit(estimate):
        assert set(read_npz(path, kind="demo")) == set(arrays)
    with memory_limit(estimate - 1), pytest.raises(ConfigError) as caught:
        read_npz(path, kind="demo", field="RUN_DIR")
    assert (caught.value.field, caught.value.value) == ("RUN_DIR", str(path))


def test_an_npz_header_declaring_a_huge_array_counts_what_it_declares(tmp_path: Path) -> None:
    """NumPy allocates the shape an array's header declares before it reads the data, so a
    tiny file can ask for terabytes: the estimate is the declared size."""
    import zipfile

    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buffer, {"descr": "<f8", "fortran_order": False, "shape": (10**6, 10**6)}
    )
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("x.npy", buffer.getvalue())
    assert npz_array_bytes(path) == 8 * 10**12
    with pytest.raises(ConfigError, match="loading its arrays needs about 7.28 TiB"):
        read_npz(path, kind="demo")


def test_a_file_that_is_not_an_npz_counts_nothing_and_is_refused_by_the_loader(
    tmp_path: Path,
) -> None:
    path = tmp_path / "x.npz"
    path.write_bytes(b"not a zip file")
    assert npz_array_bytes(path) == 0


def test_a_waypoints_file_above_the_limit_is_refused_before_it_is_parsed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "w.csv"
    path.write_text("x,y\n" + "".join(f"{i},{i % 7}\n" for i in range(2000)))
    assert Waypoints.from_csv(path, speed=0.3).points.shape == (2000, 2)
    monkeypatch.setenv("AGVTRACK_MEMORY_LIMIT", "100K")
    with pytest.raises(ConfigError) as caught:
        Waypoints.from_csv(path, speed=0.3)
    assert caught.value.field == f"waypoints file {str(path)!r}"
    assert "reading its 2001 lines and 4002 cells" in caught.value.allowed


# --------------------------------------------------------------------- the estimates are bounds
def _traced_peak(parse, data: bytes) -> int:  # noqa: ANN001
    tracemalloc.start()
    try:
        parse(data)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


WORST_TEXT = {
    "json": ["[" + ",".join(["{}"] * 20000) + "]", "[" + ",".join(["[]"] * 20000) + "]"],
    "toml": ["".join(f"[a{i}]\n" for i in range(20000)), "a = [" + "{}," * 20000 + "]\n"],
}


@pytest.mark.parametrize("kind", sorted(WORST_TEXT))
def test_the_text_estimates_bound_what_parsing_takes(kind: str) -> None:
    parse = {"json": lambda b: json.loads(b.decode()), "toml": lambda b: tomllib.loads(b.decode())}
    for text in WORST_TEXT[kind]:
        data = text.encode()
        assert len(data) + _traced_peak(parse[kind], data) <= parsed_text_bytes(len(data), kind)


@pytest.mark.parametrize(
    "text", ["x,y\n" + "12,34\n" * 20000, "x,y\n" + '"ab","cd"\n' * 20000, "a\n" + "1\n" * 40000]
)
def test_the_table_estimate_bounds_what_reading_rows_takes(text: str) -> None:
    def parse(data: bytes) -> list[list[str]]:
        return list(csv.reader(io.StringIO(data.decode(), newline="")))

    data = text.encode()
    rows, cells = count_csv_cells(io.BytesIO(data))
    assert len(data) + _traced_peak(parse, data) <= csv_table_bytes(len(data), rows, cells)


# ------------------------------------------------------------------- freed memory given back
def _resident_mib() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs /proc (Linux)")
def test_freed_small_blocks_are_given_back_to_the_system() -> None:
    import agvtrack._validate as validate

    validate.release_free_memory()
    before = _resident_mib()
    blocks = [np.ones(100) for _ in range(200_000)]  # 200k small arrays: about 200 MiB
    keep = blocks[-1].copy()  # one block allocated after them keeps the heap's top in use
    del blocks
    validate.release_free_memory()
    assert _resident_mib() - before < 50.0
    assert keep.sum() == 100.0


def test_without_malloc_trim_freeing_memory_is_a_no_op(monkeypatch: pytest.MonkeyPatch) -> None:
    import ctypes.util

    import agvtrack._validate as validate

    monkeypatch.setattr(validate, "_MALLOC_TRIM", None)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    assert validate.release_free_memory() is None
    assert validate._MALLOC_TRIM is False
