"""Ctrl-C in the command line: recorded, so that an error it causes is reported as the
interruption, and ended with one line and exit status 130.

Kept free of heavy imports: ``agvtrack`` installs it before it loads the command line.
"""

from __future__ import annotations

import signal
import sys
import time
from typing import Any, NoReturn

__all__ = ["EXIT_INTERRUPTED", "REPEAT_WINDOW", "exit_interrupted", "install", "interrupted"]

#: Exit status after a Ctrl-C (128 + SIGINT, what a shell reports for it).
EXIT_INTERRUPTED = 130
#: A Ctrl-C this soon after the previous one [s] is taken as the same press (a key bounce, a
#: double tap): it must not interrupt the clean-up the first one started. A later one does
#: raise again (the first can be dropped by C code, a compiler callback say).
REPEAT_WINDOW = 1.0

#: When the last Ctrl-C came (``time.monotonic()``), or None. C code interrupted by Ctrl-C (an
#: extension module's import, pydantic-core building a schema) may turn the KeyboardInterrupt
#: into another error: this tells the two apart.
interrupted_at: float | None = None


def interrupted() -> bool:
    """Whether a Ctrl-C came since :func:`install`."""
    return interrupted_at is not None


def _interrupt(signum: int, frame: Any) -> None:
    global interrupted_at
    now = time.monotonic()
    bounce = interrupted_at is not None and now - interrupted_at < REPEAT_WINDOW
    interrupted_at = now
    if not bounce:
        raise KeyboardInterrupt


def _unraisable(unraisable: Any) -> None:
    """``sys.unraisablehook`` while the handler is installed: a KeyboardInterrupt raised inside
    a C callback (llvmlite's object-cache notification while numba compiles, say) cannot reach
    Python and would print "Exception ignored in ..." with a traceback; the press is already
    recorded and handled, so it is dropped. Every other unraisable goes to the previous hook."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt) and interrupted():
        return
    _previous_unraisablehook(unraisable)


_previous_unraisablehook = sys.unraisablehook


def install() -> None:
    """Install the recording Ctrl-C handler in place of Python's (another program's handler,
    when agvtrack is embedded, is left alone), and the hook that keeps a Ctrl-C dropped by C
    code from printing a traceback."""
    global _previous_unraisablehook
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupt)
        if sys.unraisablehook is not _unraisable:
            _previous_unraisablehook = sys.unraisablehook
            sys.unraisablehook = _unraisable


def exit_interrupted(message: str, write: Any = None) -> NoReturn:
    """Write ``error: message`` (by ``write``, default stderr) and exit with status 130; a Ctrl-C
    from now on is ignored: the default action that Python restores while it shuts down would
    otherwise end the process by the signal."""
    if signal.getsignal(signal.SIGINT) is _interrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if write is None:
        sys.stderr.write(f"error: {message}\n")
    else:
        write(message)
    sys.exit(EXIT_INTERRUPTED)
