"""Generated bad options for the commands that take a run or a model: one line, exit status 2.

The companion of ``test_cli_fuzz.py`` for ``animate``, ``export``, ``benchmark`` and
``train-tracker``: every case is bad by construction, so a command that accepted one would
start real work. ``train-tracker``'s stage-2 settings are in its ``--config`` file: their bad
values are among ``test_cli_fuzz.py``'s configuration cases.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_cli_fuzz import (
    HUGE_INT,
    NEGATIVE_INT,
    NOT_A_NUMBER,
    NOT_AN_INT,
    NOT_NONNEGATIVE,
    NOT_POSITIVE,
    SETTINGS,
    _assert_one_line_error,
    _not,
    runner,
)

from agvtrack.cli import app
from agvtrack.nn import MLP

BAD_OPTIONS: dict[str, dict[str, st.SearchStrategy[str]]] = {
    "animate": {
        "--fps": st.one_of(NOT_POSITIVE, st.sampled_from(["1e300", "1001"])),
        "--every": st.one_of(st.integers(max_value=0).map(str), NOT_AN_INT),
        "--member": st.one_of(NEGATIVE_INT, NOT_AN_INT, st.just("7")),
        "--dpi": st.one_of(
            st.integers(max_value=9).map(str), st.integers(min_value=1001).map(str), NOT_AN_INT
        ),
        "--controllers": st.sampled_from(["nope", "pid,nope"]),
    },
    "export": {
        "--format": _not(("onnx", "c", "mat")),
        "--name": st.one_of(st.sampled_from(["1abc", "a-b", "", "int", "a b"]), st.just("n" * 300)),
    },
    "benchmark": {
        "--controllers": st.sampled_from(["", "pid,,fopid", "bang_bang", " , "]),
        "--seeds": st.one_of(st.integers(max_value=0).map(str), NOT_AN_INT),
        "--duration": NOT_POSITIVE,
        "--chunk-size": st.one_of(st.sampled_from(["0", "3", "-5"]), NOT_AN_INT),
        "--seed": st.one_of(NEGATIVE_INT, NOT_AN_INT),
        "--tracker-weights": st.sampled_from(["missing.json", "."]),
        "--scheduler": st.sampled_from(["local-cluster:0", "local-cluster:x"]),
    },
    "train-tracker": {
        "--seed": st.one_of(NEGATIVE_INT, NOT_AN_INT),
        "--closed-loop-iterations": st.one_of(NEGATIVE_INT, NOT_AN_INT, NOT_A_NUMBER, HUGE_INT),
        "--teacher-gain": st.sampled_from(
            ["q_along", "q_along=x", "=3", "kx=0", "kx=-2", "bogus=2", "kx=nan", "q_along=30"]
        ),
        "--start-weights": st.sampled_from(["missing.json", "."]),
        "--wide-offset-std": st.one_of(
            NOT_NONNEGATIVE, st.sampled_from(["1.5", "1e3", "inf"]), NOT_A_NUMBER
        ),
    },
}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A short simulate run folder and a small network file."""
    root = tmp_path_factory.mktemp("inputs")
    run = root / "run"
    result = runner.invoke(app, ["simulate", "--duration", "0.5", "--out", str(run)])
    assert result.exit_code == 0, result.output
    net = MLP([2, 3, 1])
    x = np.random.default_rng(0).normal(size=(20, 2))
    net.configure(x, x[:, :1] ** 2)
    net.save(root / "net.json")
    return {"run": run, "net": root / "net.json"}


def _base(command: str, inputs: dict[str, Path]) -> list[str]:
    if command == "animate":
        return ["animate", str(inputs["run"])]
    if command == "export":
        return ["export", str(inputs["net"]), "--format", "onnx"]
    return [command, "--quick"]


@pytest.mark.slow
@SETTINGS
@given(data=st.data())
def test_bad_options_of_the_output_commands(inputs: dict[str, Path], data: st.DataObject) -> None:
    command = data.draw(st.sampled_from(sorted(BAD_OPTIONS)))
    option = data.draw(st.sampled_from(sorted(BAD_OPTIONS[command])))
    value = data.draw(BAD_OPTIONS[command][option])
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        args = _base(command, inputs)
        if option in args:
            at = args.index(option)
            del args[at : at + 2]
        if option == "--name":
            args[args.index("onnx")] = "c"
        suffix = {"animate": "out.gif", "export": "out.onnx"}.get(command, "out")
        _assert_one_line_error([*args, option, value], folder / suffix)


@pytest.mark.parametrize("command", ["benchmark", "train-tracker"])
def test_a_negative_seed_is_one_line_before_any_work(command: str, tmp_path: Path) -> None:
    # Once a ValueError traceback from numpy's seeding, after the imitator's training began.
    _assert_one_line_error([command, "--quick", "--seed", "-1"], tmp_path / "out")
    assert not (tmp_path / "out.failed").exists()
