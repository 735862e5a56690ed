"""The ``agvtrack`` command line. Each command lives in its own module and registers on ``app``."""

from agvtrack.cli import (
    animate,  # noqa: F401
    benchmark,  # noqa: F401
    export,  # noqa: F401
    race,  # noqa: F401
    reproduce,  # noqa: F401
    robustness,  # noqa: F401
    simulate,  # noqa: F401  (registers the command)
    train,  # noqa: F401
    train_preview,  # noqa: F401
    train_tracker,  # noqa: F401
    tune,  # noqa: F401
)
from agvtrack.cli.app import app

__all__ = ["app"]
