"""Ctrl-C handling: a KeyboardInterrupt that C code cannot pass on prints no traceback."""

from __future__ import annotations

import signal
import sys
from types import SimpleNamespace

import pytest

from agvtrack import _interrupts


@pytest.fixture
def installed(monkeypatch):
    previous_handler = signal.getsignal(signal.SIGINT)
    seen: list[BaseException] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u.exc_value))
    monkeypatch.setattr(_interrupts, "interrupted_at", None)
    monkeypatch.setattr(
        _interrupts, "_previous_unraisablehook", _interrupts._previous_unraisablehook
    )
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _interrupts.install()
        yield seen
    finally:
        signal.signal(signal.SIGINT, previous_handler)


def test_a_recorded_ctrl_c_dropped_by_c_code_is_not_printed_and_others_still_are(installed):
    seen = installed
    assert sys.unraisablehook is _interrupts._unraisable
    other = ValueError("from a callback")
    sys.unraisablehook(SimpleNamespace(exc_value=other))
    assert seen == [other]  # every other unraisable reaches the previous hook
    stray = KeyboardInterrupt()
    sys.unraisablehook(SimpleNamespace(exc_value=stray))
    assert seen == [other, stray]  # no Ctrl-C recorded: not ours to drop
    with pytest.raises(KeyboardInterrupt):
        _interrupts._interrupt(signal.SIGINT, None)
    sys.unraisablehook(SimpleNamespace(exc_value=KeyboardInterrupt()))
    assert seen == [other, stray]  # the recorded press, dropped by C code: nothing printed
