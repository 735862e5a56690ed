"""Properties of every command over generated bad options and configurations: one line, exit 2.

Every case is bad by construction (a value outside what the option allows, an integer of 2**64,
a malformed or non-UTF-8 file, an unknown key), so a command that accepted one would start real
work; the properties are that each answer is a single ``error: ...`` line on standard error,
exit status 2, no traceback, and nothing left behind: no output folder, no ``NAME.failed``, no
staging folder.

The default (``repeatable``) profile draws a few dozen cases per property, in-process through
typer's ``CliRunner``; ``HYPOTHESIS_PROFILE=explore`` draws :data:`EXPLORE_EXAMPLES` (2000) new
ones per property to hunt for bugs.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from agvtrack.cli import app

runner = CliRunner()

# bad values of an option by what it takes
NOT_A_NUMBER = st.sampled_from(["abc", "", "1,2", "0x", "--"])
NON_FINITE = st.sampled_from(["nan", "inf", "-inf", "1e400"])
NEGATIVE = st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=False).map(repr)
NOT_POSITIVE = st.one_of(NEGATIVE, st.just("0"), NON_FINITE, NOT_A_NUMBER)
NOT_NONNEGATIVE = st.one_of(NEGATIVE, NON_FINITE, NOT_A_NUMBER)
NEGATIVE_INT = st.integers(max_value=-1).map(str)
#: Integers no option takes (2**63 and beyond overflow the int64 every count ends up in).
HUGE_INT = st.one_of(st.integers(min_value=2**63), st.sampled_from([str(2**64), "10" * 20])).map(
    str
)
NOT_AN_INT = st.one_of(NOT_A_NUMBER, st.sampled_from(["1.5", "1e3", "1e9"]), HUGE_INT)
NAME = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8)


def _not(choices: tuple[str, ...]) -> st.SearchStrategy[str]:
    return NAME.filter(lambda text: text not in choices)


BAD_OPTIONS: dict[str, dict[str, st.SearchStrategy[str]]] = {
    "simulate": {
        "--duration": NOT_POSITIVE,
        "--dt": NOT_POSITIVE,
        "--voltage-limit": NOT_POSITIVE,
        "--seed": st.one_of(NEGATIVE_INT, NOT_AN_INT),
        "--controller": _not(("pid", "fopid", "kanayama", "nn", "open_loop")),
        "--trajectory": _not(("circle", "line", "lemniscate", "sinusoid", "rounded_square")),
        "--topology": _not(("paper", "mixer")),
        "--voltages": st.sampled_from(["1", "1,2,3", "a,b", "nan,1", ""]),
    },
    "tune": {
        "--controller": _not(("pid", "fopid")),
        "--cost": _not(("itae", "ise", "iae", "itse")),
        "--method": _not(("de", "pso")),
        "--topology": _not(("paper", "mixer")),
        "--popsize": st.one_of(st.integers(max_value=3).map(str), NOT_AN_INT),
        "--generations": st.one_of(
            st.integers(max_value=0).map(str), st.integers(min_value=100_001).map(str), NOT_AN_INT
        ),
        "--seed": st.one_of(NEGATIVE_INT, NOT_AN_INT),
        "--max-gain": NOT_POSITIVE,
        "--heading-noise": NOT_NONNEGATIVE,
        "--speed-noise": NOT_NONNEGATIVE,
        "--voltage-cap": NOT_POSITIVE,
        "--effort-weight": NOT_NONNEGATIVE,
        "--position-weight": NOT_NONNEGATIVE,
        "--duration": st.one_of(NEGATIVE, st.just("0"), st.sampled_from(["nan", "inf"])),
    },
    "train": {
        "--hidden": st.one_of(st.sampled_from(["0", "-3", "a", "3,,2", "2.5", ""]), HUGE_INT),
        "--transfer": st.one_of(_not(("tansig", "logsig", "purelin")), st.just("tansig")),
        "--algorithm": _not(("lm", "br", "gd", "gdm", "gdx", "rprop", "scg", "bfg", "cgf")),
        "--epochs": st.one_of(NEGATIVE_INT, st.just("0"), NOT_AN_INT),
        "--goal": NOT_NONNEGATIVE,
        "--max-fail": st.one_of(NEGATIVE, st.just("0"), st.just("nan"), NOT_A_NUMBER),
        "--damping": _not(("matlab", "nielsen", "delayed")),
        "--seed": st.one_of(NEGATIVE_INT, NOT_AN_INT),
        "--inputs": st.sampled_from(["", "x1,,x2", "nope", "y", "x1,x1"]),
    },
    "reproduce": {"--seed": st.one_of(NEGATIVE_INT, NOT_AN_INT)},
    "robustness": {
        "--samples": st.one_of(
            st.integers(max_value=0).map(str), st.integers(min_value=10**7 + 1).map(str), NOT_AN_INT
        ),
        "--seed": st.one_of(NEGATIVE_INT, NOT_AN_INT),
        "--chunk-size": st.one_of(st.integers(max_value=0).map(str), NOT_AN_INT),
        "--duration": NOT_POSITIVE,
        "--voltage-limit": NOT_POSITIVE,
        "--worker-timeout": NOT_POSITIVE,
        "--controllers": st.sampled_from(["", "pid,,fopid", "bang_bang", "pid,pid", "nn", " , "]),
        "--scheduler": st.sampled_from(["local-cluster:0", "local-cluster:x", "local-cluster:-2"]),
        "--trajectory": _not(("circle", "line", "lemniscate", "sinusoid", "rounded_square")),
    },
}

# bad TOML documents per command: (table or None for top level, key, bad value)
BAD_TOML_VALUE = st.sampled_from(['"text"', "-1.0", "nan", "inf", "true", "[1.0]", "{a = 1}"])
CONFIG_CASES: dict[str, st.SearchStrategy[str]] = {
    "simulate": st.one_of(
        st.builds(
            lambda key, value: f"[vehicle]\n{key} = {value}\n",
            st.sampled_from(["mass", "wheel_radius", "inertia", "armature_resistance"]),
            st.sampled_from(['"text"', "-1.0", "nan", "inf", "true", "0.0", "[]"]),
        ),
        st.just("[vehicle]\nwheel_radius = 1e-300\n"),
        st.builds(
            lambda key, value: f"[sim]\n{key} = {value}\n",
            st.sampled_from(["duration", "dt", "voltage_limit", "seed"]),
            BAD_TOML_VALUE,
        ),
        st.builds(lambda key: f"[sim]\n{key} = 1\n", NAME.map(lambda k: f"unknown_{k}")),
        st.builds(
            lambda name: f"[controller]\nname = '{name}'\n",
            _not(("pid", "fopid", "kanayama", "nn", "open_loop")),
        ),
        st.builds(
            lambda key, value: f"[controller]\nname = 'fopid'\n{key} = {value}\n",
            st.sampled_from(["sample_time", "voltage_limit"]),
            st.sampled_from(['"text"', "-1.0", "0.0", "true"]),
        ),
        st.builds(lambda table: f"{table} = 3\n", st.sampled_from(["vehicle", "sim", "reference"])),
    ),
    "reproduce": st.one_of(
        st.builds(
            lambda key, value: f"[online]\n{key} = {value}\n",
            st.sampled_from(["window", "update_period", "min_samples", "max_trials"]),
            st.sampled_from(["0", "-1", '"x"', "1.5"]),
        ),
        st.builds(
            lambda key, value: f"[closed_loop]\n{key} = {value}\n",
            st.sampled_from(["heading_weight", "speed_weight", "position_weight"]),
            st.sampled_from(["inf", "nan", "-1.0", '"x"']),
        ),
        st.just("[data]\noffset_scale = [0.1]\n"),
        st.just("[data]\nmeasurement_noise = [0.0, 0.1]\n"),
        st.builds(lambda value: f"seed = {value}\n", st.sampled_from(["-1", '"x"', "1.5"])),
        st.builds(lambda key: f"{key} = 1\n", NAME.map(lambda k: f"unknown_{k}")),
    ),
    "robustness": st.one_of(
        st.builds(
            lambda key, value: f"[variations]\n{key} = {value}\n",
            st.sampled_from(["mass", "inertia", "backemf_constant", "nope"]),
            st.sampled_from(["1.5", "-0.1", '"x"', "nan", "1.0"]),
        ),
        st.builds(
            lambda key, value: f"{key} = {value}\n",
            st.sampled_from(["samples", "seed", "chunk_size", "dt", "duration"]),
            st.sampled_from(["-1", '"x"', "nan", "true", "[1]"]),
        ),
        st.builds(lambda key: f"{key} = 1\n", NAME.map(lambda k: f"unknown_{k}")),
    ),
    "train-tracker": st.one_of(
        st.builds(
            lambda key, value: f"[tracker]\n{key} = {value}\n",
            st.sampled_from(["closed_loop_seeds", "max_fail", "hidden"]),
            st.sampled_from(["0", "-1", "1.5", '"x"', "true", "nan", "[1]"]),
        ),
        st.builds(
            lambda value: f"[tracker]\nseed = {value}\n",
            st.sampled_from(["-1", "1.5", '"x"', "true"]),
        ),
        st.builds(
            lambda key, value: f"[tracker]\n{key} = {value}\n",
            st.sampled_from(["closed_loop_duration", "damping_tau", "anchor_weight"]),
            st.sampled_from(["-1.0", "nan", "inf", "-inf", '"x"', "true", "{a = 1}"]),
        ),
        st.builds(
            lambda name, value: f"[tracker.residual_scales]\n{name} = {value}\n",
            st.sampled_from(["along", "cross", "heading", "bogus"]),
            st.sampled_from(["0", "-1.0", "nan", '"x"', "true"]),
        ),
        st.builds(
            lambda value: f"[tracker]\nvalidation_metric = {value}\n",
            st.sampled_from(['"rmse"', '""', '"COST"', "1"]),
        ),
        st.builds(
            lambda value: f"[tracker]\nequal_runs = {value}\n",
            st.sampled_from(['"true"', "1", "0.0", "[true]"]),
        ),
        st.builds(lambda key: f"[tracker]\n{key} = 1\n", NAME.map(lambda k: f"unknown_{k}")),
        st.builds(lambda key: f"[{key}]\nmax_fail = 2\n", NAME.filter(lambda k: k != "tracker")),
        st.just("tracker = 3\n"),
    ),
}
BROKEN_FILES = st.one_of(
    st.binary(min_size=1, max_size=40).map(lambda b: b"\xff\xfe" + b),  # not UTF-8
    st.sampled_from([b"[sim\n", b"a = = 1\n", b"[[x]]\n[x]\n"]),  # not TOML
)

CSV = "x1,x2,y\n" + "".join(f"{i},{i * i % 7},{i % 3}\n" for i in range(12))


def _assert_one_line_error(args: list[str], out: Path) -> None:
    """``args --out out`` answers one ``error:`` line, exit 2, and leaves nothing at ``out``."""
    result = runner.invoke(app, [*args, "--out", str(out)])
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2, (args, result.exit_code, result.output)
    assert len(lines) == 1 and lines[0].startswith("error: "), (args, result.stderr)
    assert "Traceback" not in result.output, args
    assert not out.exists(), args  # nothing complete
    assert not out.with_name(f"{out.name}.failed").exists(), args  # nor a begun run
    assert not list(out.parent.glob(f".{out.name}.*.partial")), args  # nor its staging


def _base(command: str, folder: Path, quick: bool = True) -> list[str]:
    """The command with its required options (and, for option cases, a short run)."""
    if command == "train":
        data = folder / "d.csv"
        data.write_text(CSV)
        return ["train", "--data", str(data), "--inputs", "x1,x2", "--targets", "y"]
    short = {"simulate": ["--duration", "0.5"], "robustness": ["--samples", "2"]}
    return [command, *(short.get(command, []) if quick else [])]


#: Cases per property with ``HYPOTHESIS_PROFILE=explore`` (and with the default profile).
EXPLORE_EXAMPLES = 2000
REPEATABLE_EXAMPLES = 40
EXPLORE = os.environ.get("HYPOTHESIS_PROFILE") == "explore"

SETTINGS = settings(
    max_examples=EXPLORE_EXAMPLES if EXPLORE else REPEATABLE_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    database=None,
)


@pytest.mark.slow
@SETTINGS
@given(data=st.data())
def test_bad_options_of_every_command(data: st.DataObject) -> None:
    command = data.draw(st.sampled_from(sorted(BAD_OPTIONS)))
    option = data.draw(st.sampled_from(sorted(BAD_OPTIONS[command])))
    value = data.draw(BAD_OPTIONS[command][option])
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        args = _base(command, folder)
        if option in args:
            at = args.index(option)
            del args[at : at + 2]
        if option == "--voltages":
            args += ["--controller", "open_loop"]
        _assert_one_line_error([*args, option, value], folder / "out")


@pytest.mark.slow
@SETTINGS
@given(data=st.data())
def test_bad_configurations_of_every_command(data: st.DataObject) -> None:
    command = data.draw(st.sampled_from(sorted(CONFIG_CASES)))
    broken = data.draw(st.booleans())
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        config = folder / "c.toml"
        if broken:
            config.write_bytes(data.draw(BROKEN_FILES))
        else:
            config.write_text(data.draw(CONFIG_CASES[command]))
        # no command-line overrides: they would replace the configuration's bad value
        args = [*_base(command, folder, quick=False), "--config", str(config)]
        _assert_one_line_error(args, folder / "out")


def test_config_that_is_a_folder_or_missing(tmp_path: Path) -> None:
    for command in sorted(CONFIG_CASES):
        for path in (tmp_path, tmp_path / "missing.toml"):
            _assert_one_line_error(
                [*_base(command, tmp_path, quick=False), "--config", str(path)], tmp_path / "out"
            )
