"""``agvtrack`` and ``python -m agvtrack``: the command line, started so that a Ctrl-C while it
loads ends it with one line and exit status 130, like a Ctrl-C later on (not a traceback)."""

from __future__ import annotations

from agvtrack import _interrupts


def main() -> None:
    """Load the command line and run it."""
    _interrupts.install()
    try:
        from agvtrack.cli import app

        app(prog_name="agvtrack")
    except SystemExit:
        raise
    except BaseException:
        if not _interrupts.interrupted():
            raise
        _interrupts.exit_interrupted("interrupted")


if __name__ == "__main__":
    main()
