"""``agvtrack train`` as a user meets it: the run folder, the summary and one-line errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.nn import MLP, STOP_REASONS
from agvtrack.nn.record import stop_sentence

runner = CliRunner()


def _csv(path: Path, p: int = 120, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, (p, 3))
    y = np.sin(x[:, 0]) + 0.5 * x[:, 1] * x[:, 2]
    lines = ["x1,x2,name,x3,y"]
    lines += [
        f"{a!r},{b!r},s{i},{c!r},{t!r}"
        for i, ((a, b, c), t) in enumerate(zip(x.tolist(), y.tolist(), strict=True))
    ]
    path.write_text("\n".join(lines) + "\n")
    return x, y


@pytest.mark.slow
def test_train_writes_network_record_figures_and_a_true_summary(tmp_path: Path) -> None:
    data = tmp_path / "d.csv"
    x, y = _csv(data)
    out = tmp_path / "run"
    args = ["train", "--data", str(data), "--inputs", "x1,x2,x3", "--targets", "y"]
    args += ["--hidden", "4", "--epochs", "25", "--seed", "3", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    for name in ("network.json", "record.json", "summary.json"):
        assert json.loads((out / name).read_text())["schema_version"] == 1
    for name in ("performance", "training_state", "regression", "error_histogram"):
        assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    net = MLP.load(out / "network.json")
    rec = json.loads((out / "record.json").read_text())["record"]
    assert net.layer_sizes == (3, 4, 1) and net.transfer == ["tansig", "purelin"]
    # the CSV columns were read in the order given, skipping the text column
    np.testing.assert_array_equal(net.input_chain.steps[-1].xmin, x.min(axis=0))
    # the summary line and the per-split numbers are those of the saved network
    assert f"best epoch {rec['best_epoch']}" in result.output
    # MATLAB's stop string stays in the record and the summary; the output says it in words
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop"] == rec["stop"] in STOP_REASONS.values()
    sentence = stop_sentence(rec["stop"], rec["parameters"])
    assert sentence.startswith("Stopped") and summary["stop_message"] == sentence
    assert sentence in " ".join(result.output.split())
    for split, key in (("training", "train_ind"), ("validation", "val_ind"), ("test", "test_ind")):
        idx = np.asarray(rec[key])
        err = y[idx] - net(x[idx])[:, 0]
        mse = float(np.mean(err**2))
        r = float(np.corrcoef(y[idx], net(x[idx])[:, 0])[0, 1])
        line = re.search(rf"{split}\s+(\d+) samples\s+MSE (\S+)\s+R (\S+)", result.output)
        assert line is not None, result.output
        assert int(line.group(1)) == idx.size
        assert line.group(2) == f"{mse:.4e}"
        assert line.group(3) == f"{r:.6f}"
    assert rec["best_vperf"] == pytest.approx(
        float(np.mean((y[rec["val_ind"]] - net(x[rec["val_ind"]])[:, 0]) ** 2)), rel=1e-9
    )


@pytest.mark.slow
@pytest.mark.parametrize("hidden", [["--hidden", "4,3"], ["--hidden", "4", "--hidden", "3"]])
def test_several_hidden_layers(tmp_path: Path, hidden: list[str]) -> None:
    data = tmp_path / "d.csv"
    _csv(data, p=60)
    out = tmp_path / "run"
    args = ["train", "--data", str(data), "--inputs", "x1,x3", "--targets", "y", *hidden]
    args += ["--transfer", "logsig,tansig,purelin", "--epochs", "2", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    net = MLP.load(out / "network.json")
    assert net.layer_sizes == (2, 4, 3, 1)
    assert net.transfer == ["logsig", "tansig", "purelin"]


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"--data": "missing.csv"}, "error: --data: got 'missing.csv'; expected an existing CSV"),
        (
            {"--inputs": "x1,x9"},
            "error: --inputs: got 'x9'; expected a column of d.csv: x1, x2, name, x3, y",
        ),
        (
            {"--inputs": "x1,name"},
            "error: --data (row 1, column 'name'): got 's0'; expected a finite number",
        ),
        ({"--targets": "zz"}, "error: --targets: got 'zz'; expected a column of d.csv"),
        (
            {"--algorithm": "sgd"},
            "error: --algorithm: got 'sgd'; expected one of lm, br, gauss-newton, newton",
        ),
        ({"--hidden": "0"}, "error: --hidden: got '0'; expected positive integers"),
        ({"--hidden": "7,x"}, "error: --hidden: got '7,x'; expected positive integers"),
        ({"--transfer": "tansig"}, "error: --transfer: got 'tansig'; expected 2 names"),
        ({"--transfer": "tanh,purelin"}, "error: --transfer: got 'tanh'; expected one of tansig"),
        ({"--goal": "-1"}, "error: --goal: got -1.0; expected a finite number >= 0"),
    ],
)
def test_bad_input_is_one_line_naming_the_field(
    tmp_path: Path, change: dict[str, str], expected: str
) -> None:
    data = tmp_path / "d.csv"
    _csv(data, p=20)
    options = {"--data": str(data), "--inputs": "x1,x2,x3", "--targets": "y"}
    options["--out"] = str(tmp_path / "o")
    options.update({k: (str(tmp_path / v) if k == "--data" else v) for k, v in change.items()})
    args = ["train"] + [item for pair in options.items() for item in pair]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    expected = expected.replace("'missing.csv'", repr(str(tmp_path / "missing.csv")))
    assert lines[0].startswith(expected), lines[0]
    assert not (tmp_path / "o").exists()


def test_non_numeric_cell_is_reported_by_row_and_column(tmp_path: Path) -> None:
    data = tmp_path / "d.csv"
    data.write_text("a,b,y\n1,2,3\n4,oops,6\n7,8,nan\n")
    result = runner.invoke(
        app,
        [
            "train",
            "--data",
            str(data),
            "--inputs",
            "a,b",
            "--targets",
            "y",
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert result.exit_code == 2
    assert "--data (row 2, column 'b'): got 'oops'; expected a finite number" in result.output


@pytest.mark.slow
def test_quoted_names_after_a_space_are_read_as_quoted_fields(tmp_path: Path) -> None:
    # `a, "b c"` is the columns a and `b c` (not `"b c"` with its quotes), values alike
    rng = np.random.default_rng(1)
    x = rng.uniform(-1.0, 1.0, (30, 2))
    y = x[:, 0] - 2.0 * x[:, 1]
    rows = zip(x.tolist(), y.tolist(), strict=True)
    lines = ['a, "b c", "y"'] + [f'{p!r}, "{q!r}", {t!r}' for (p, q), t in rows]
    data = tmp_path / "d.csv"
    data.write_text("\n".join(lines) + "\n")
    out = tmp_path / "o"
    args = ["train", "--data", str(data), "--inputs", "a,b c", "--targets", "y"]
    result = runner.invoke(app, [*args, "--hidden", "2", "--epochs", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    net = MLP.load(out / "network.json")
    np.testing.assert_array_equal(net.input_chain.steps[-1].xmin, x.min(axis=0))
    np.testing.assert_array_equal(net.output_chain.steps[-1].xmax, [y.max()])


ROOT = Path(__file__).resolve().parents[2]


def _readme_command(program: str) -> list[str]:
    """The README's ``agvtrack PROGRAM ...`` line, split as a shell would."""
    import shlex

    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    line = next(line for line in lines if line.startswith(f"agvtrack {program} "))
    return shlex.split(line)[1:]


@pytest.mark.slow
def test_the_readme_train_example_runs_as_written(tmp_path: Path, monkeypatch) -> None:
    args = _readme_command("train")
    data = Path(args[args.index("--data") + 1])
    assert not data.is_absolute() and (ROOT / data).is_file()  # the project ships it
    out = args.index("--out") + 1
    args[out] = str(tmp_path / "net")  # only where the run goes changes
    monkeypatch.chdir(ROOT)
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "net" / "summary.json").read_text())
    assert summary["inputs"] == ["x1", "x2", "x3"] and summary["layer_sizes"] == [3, 7, 1]
    assert summary["splits"]["test"]["R"] > 0.99  # y is a smooth function of x1, x2, x3
    for name in ("performance", "training_state", "regression", "error_histogram"):
        assert (tmp_path / "net" / f"{name}.png").is_file()
