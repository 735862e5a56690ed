"""Properties of every command over hostile input files: one line, exit status 2, nothing left.

Each file input (``--config``, ``--waypoints``, network files, training data, a run folder for
``animate``, the network of ``export``) is given a file drawn from hostile kinds: a device that
never ends (``/dev/zero``), a pipe with no writer, a folder, a sparse file one byte over the
kind's size limit, binary or non-UTF-8 bytes, nesting deeper than any configuration needs, and
malformed or out-of-range contents. Every answer must come at once, as one ``error:`` line and
exit status 2, with no traceback and nothing written at ``--out``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st
from test_cli_fuzz import SETTINGS, _assert_one_line_error

from agvtrack.io import MAX_FILE_BYTES

#: (command line with FILE where the hostile path goes, kind of file it expects)
TARGETS: dict[str, tuple[list[str], str]] = {
    "simulate --config": (["simulate", "--config", "FILE"], "toml"),
    "simulate --waypoints": (["simulate", "--waypoints", "FILE", "--duration", "1"], "waypoints"),
    "simulate nn": (
        ["simulate", "--controller", "nn", "--orientation", "FILE", "--velocity", "FILE"],
        "json",
    ),
    "robustness --config": (["robustness", "--config", "FILE"], "toml"),
    "train-tracker --config": (["train-tracker", "--config", "FILE"], "toml"),
    "train-tracker --start-weights": (
        ["train-tracker", "--quick", "--start-weights", "FILE"],
        "json",
    ),
    "train --data": (["train", "--data", "FILE", "--inputs", "a", "--targets", "b"], "csv"),
    "export": (["export", "FILE", "--format", "onnx"], "json"),
    "animate": (["animate", "FILE"], "run"),
}

DEEP = {
    "toml": "a = " + "[" * 5000 + "]" * 5000 + "\n",
    "json": "[" * 100_000 + "]" * 100_000,
    "waypoints": "x,y\n" + "0,0\n1,0\n" * 3,
    "csv": "a,b\n" + "[" * 1000 + ",1\n",
    "run": "t,x\n1,2\n",
}
MALFORMED = {
    "toml": ["[sim\n", "a = = 1\n", "[[x]]\n[x]\n", "[vehicle]\nmass = -1\n"],
    "json": ['{"kind": "mlp"', "[]", '{"kind": "other", "schema_version": 1}', "null"],
    "waypoints": [
        "x,y\n0,0\n",
        "x,y,t\n0,0,-1\n1,0,1\n2,1,2\n",
        "x,y,t\n0,0,3\n1,0,1\n2,1,2\n",
        "x,y\n0,0\n1e300,0\n2e300,1\n",
        "x,y\n0,0\nnan,1\n2,2\n",
        "a,b\n1,2\n3,4\n",
    ],
    "csv": ["a,b\n", "a,b\n1,x\n", "a,c\n1,2\n", "a,b\n1,inf\n2,3\n"],
    "run": ["not,a,timeseries\n"],
}
KINDS = [
    "device",
    "pipe",
    "folder",
    "too_large",
    "binary",
    "not_utf8",
    "deep",
    "malformed",
    "empty",
]


def _hostile(folder: Path, kind: str, expects: str, data: st.DataObject) -> Path:
    """A hostile file of ``kind`` for an input expecting ``expects``, made in ``folder``."""
    path = folder / "hostile"
    if kind == "device":
        return Path("/dev/zero")
    if kind == "pipe":
        os.mkfifo(path)
        return path
    if kind == "folder":
        path.mkdir()
        return path
    if kind == "too_large":
        limit = MAX_FILE_BYTES["csv" if expects == "run" else expects]
        target = path
        if expects == "run":  # a run folder whose time series is too large to animate
            path.mkdir()
            target = path / "timeseries.csv"
        with open(target, "wb") as handle:
            handle.truncate(limit + 1)  # sparse: costs no disk
        return path
    if kind == "binary":
        # a NUL first: whitespace-only bytes would be a valid, empty configuration
        content = b"\x00" + data.draw(st.binary(max_size=64))
    elif kind == "not_utf8":
        content = b"\xff\xfe" + data.draw(st.binary(max_size=32))
    elif kind == "deep":
        content = DEEP[expects].encode()
    elif kind == "malformed":
        content = data.draw(st.sampled_from(MALFORMED[expects])).encode()
    else:
        content = b""
    if expects == "run":
        path.mkdir()
        (path / "timeseries.csv").write_bytes(content)
    else:
        path.write_bytes(content)
    return path


@SETTINGS
@given(data=st.data())
def test_hostile_files_are_one_line_at_once(data: st.DataObject) -> None:
    target = data.draw(st.sampled_from(sorted(TARGETS)))
    template, expects = TARGETS[target]
    # an empty TOML file is a valid configuration: all defaults
    kind = data.draw(
        st.sampled_from([k for k in KINDS if not (k == "empty" and expects == "toml")])
    )
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        hostile = str(_hostile(folder, kind, expects, data))
        args = [hostile if part == "FILE" else part for part in template]
        suffix = {"animate": "out.gif", "export": "out.onnx"}.get(template[0], "out")
        _assert_one_line_error(args, folder / suffix)
