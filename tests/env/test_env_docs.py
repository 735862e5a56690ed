"""The Python snippets of docs/env.md run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytest.importorskip("gymnasium")

DOC = Path(__file__).resolve().parents[2] / "docs" / "env.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def test_the_page_has_its_three_snippets():
    assert len(SNIPPETS) == 3


@pytest.mark.parametrize("index", range(len(SNIPPETS)))
def test_snippet_runs(index, capsys):
    exec(compile(SNIPPETS[index], f"{DOC}:snippet{index}", "exec"), {})  # noqa: S102
    capsys.readouterr()
