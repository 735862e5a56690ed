"""Every file input's memory estimate on the command line: one line, exit status 2, no folder.

A file whose planned memory (see ``tests/io/test_file_memory.py``) is above
``AGVTRACK_MEMORY_LIMIT`` is refused before it is read whole, naming its field and the file,
and before the output folder exists; 10⁷-row files are refused at once.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from agvtrack._validate import csv_table_bytes, parsed_text_bytes
from agvtrack.cli import app
from agvtrack.io import count_csv_cells, npz_array_bytes
from agvtrack.nn import MLP

runner = CliRunner()

TIMESERIES_COLUMNS = (
    "t,x,y,theta,v,omega,x_ref,y_ref,theta_ref,v_ref,omega_ref,E_R,E_L,i_R,i_L".split(",")
)


def _table_estimate(path: Path) -> float:
    with open(path, "rb") as handle:
        return csv_table_bytes(path.stat().st_size, *count_csv_cells(handle))


def _waypoints(folder: Path) -> tuple[list[str], Path, float, str]:
    path = folder / "w.csv"
    path.write_text("x,y\n" + "".join(f"{i * 0.1},{(i % 5) * 0.1}\n" for i in range(300)))
    with open(path, "rb") as handle:
        rows, cells = count_csv_cells(handle)
    estimate = csv_table_bytes(path.stat().st_size, rows, cells, kept=3)
    return ["simulate", "--waypoints", str(path)], path, estimate, "waypoints file"


def _config(folder: Path) -> tuple[list[str], Path, float, str]:
    path = folder / "c.toml"
    path.write_text("[sim]\nduration = 1.0\n# " + "padding " * 200 + "\n")
    estimate = parsed_text_bytes(path.stat().st_size, "toml")
    return ["simulate", "--config", str(path)], path, estimate, "--config"


def _network(folder: Path) -> tuple[list[str], Path, float, str]:
    path = folder / "o.json"
    MLP((3, 7, 1), ("tansig", "purelin"), seed=0).save(path)
    estimate = parsed_text_bytes(path.stat().st_size, "json")
    args = ["simulate", "--controller", "nn", "--orientation", str(path), "--velocity", str(path)]
    return args, path, estimate, "controller.orientation"


def _exported_network(folder: Path) -> tuple[list[str], Path, float, str]:
    path = folder / "n.json"
    MLP((3, 7, 1), ("tansig", "purelin"), seed=0).save(path)
    estimate = parsed_text_bytes(path.stat().st_size, "json")
    return ["export", str(path), "--format", "onnx"], path, estimate, "NETWORK"


def _training_data(folder: Path) -> tuple[list[str], Path, float, str]:
    path = folder / "d.csv"
    path.write_text("a,b\n" + "".join(f"{i},{i % 3}\n" for i in range(400)))
    args = ["train", "--data", str(path), "--inputs", "a", "--targets", "b"]
    return args, path, _table_estimate(path), "--data"


def _run_folder(folder: Path) -> tuple[list[str], Path, float, str]:
    run = folder / "run"
    run.mkdir()
    rows = np.zeros((200, len(TIMESERIES_COLUMNS)))
    buffer = io.StringIO()
    np.savetxt(buffer, rows, delimiter=",", header=",".join(TIMESERIES_COLUMNS), comments="")
    (run / "timeseries.csv").write_text(buffer.getvalue())
    return ["animate", str(run)], run, _table_estimate(run / "timeseries.csv"), "RUN_DIR"


def _result_file(folder: Path) -> tuple[list[str], Path, float, str]:
    from agvtrack.io import write_npz

    path = write_npz(folder / "r.npz", {"t": np.zeros(5000)}, kind="sim_result")
    return ["animate", str(path)], path, float(npz_array_bytes(path)), "RUN_DIR"


TARGETS: dict[str, Callable[[Path], tuple[list[str], Path, float, str]]] = {
    "simulate --waypoints": _waypoints,
    "simulate --config": _config,
    "simulate --orientation": _network,
    "train --data": _training_data,
    "export NETWORK": _exported_network,
    "animate RUN_DIR (timeseries.csv)": _run_folder,
    "animate RUN_DIR (NPZ)": _result_file,
}


def _refused_in_one_line(args: list[str], out: Path, limit: float) -> str:
    """``args --out out`` under the memory limit ``limit`` [bytes]: one ``error:`` line, exit
    2, nothing at ``out``; the line."""
    result = runner.invoke(
        app, [*args, "--out", str(out)], env={"AGVTRACK_MEMORY_LIMIT": str(int(limit))}
    )
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2, (args, result.exit_code, result.output)
    assert len(lines) == 1 and lines[0].startswith("error: "), (args, result.stderr)
    assert "Traceback" not in result.output
    assert not out.exists()
    assert not out.with_name(f"{out.name}.failed").exists()
    assert not list(out.parent.glob(f".{out.name}.*.partial"))
    return lines[0]


@settings(max_examples=24, deadline=None, database=None)
@given(target=st.sampled_from(sorted(TARGETS)), below=st.integers(1, 10_000))
def test_a_file_above_the_memory_limit_is_one_line_and_leaves_no_folder(
    tmp_path_factory: pytest.TempPathFactory, target: str, below: int
) -> None:
    folder = tmp_path_factory.mktemp("f")
    args, path, estimate, field = TARGETS[target](folder)
    out = folder / {"animate": "out.gif", "export": "out.onnx"}.get(args[0], "out")
    line = _refused_in_one_line(args, out, max(estimate - below, 1))
    assert line.startswith(f"error: {field}"), line
    assert str(path) in line
    assert "expected a smaller file" in line and "above the memory limit" in line, line


def _write_rows(path: Path, header: str, rows: int) -> None:
    with open(path, "w") as handle:
        handle.write(header + "\n")
        block = "0,0\n" * 100_000
        for _ in range(rows // 100_000):
            handle.write(block)


@pytest.mark.parametrize("kind", ["waypoints", "animate", "orientation"])
def test_ten_million_rows_are_refused_at_once(
    tmp_path: Path, kind: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    rows = 10**7
    if kind == "waypoints":
        path = tmp_path / "w.csv"
        _write_rows(path, "x,y", rows)
        args, out = ["simulate", "--waypoints", str(path)], tmp_path / "out"
    elif kind == "animate":
        (tmp_path / "run").mkdir()
        _write_rows(tmp_path / "run" / "timeseries.csv", "t,x", rows)
        args, out = ["animate", str(tmp_path / "run")], tmp_path / "out.gif"
    else:
        path = tmp_path / "o.json"
        path.write_text('{"kind": "mlp", "w": [' + "0," * (rows - 1) + "0]}")
        args = ["simulate", "--controller", "nn", "--orientation", str(path)]
        args += ["--velocity", str(path)]
        out = tmp_path / "out"

    def parsed(*args: object, **kwargs: object) -> None:
        raise AssertionError("the file was parsed before it was refused")

    # a parse of the table now ends in exit 1, which _refused_in_one_line does not accept
    monkeypatch.setattr(csv, "reader", parsed)
    line = _refused_in_one_line(args, out, 256 * 2**20)
    assert "MiB" in line, line
