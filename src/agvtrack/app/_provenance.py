"""What the pipelines' records say about when and where a run happened."""

from __future__ import annotations

import platform
import time

__all__ = ["machine", "utc_minute"]


def machine() -> str:
    """The operating system, architecture and Python version (``"Linux x86_64, python 3.12.3"``)."""
    return f"{platform.system()} {platform.machine()}, python {platform.python_version()}"


def utc_minute() -> str:
    """The current time to the minute in UTC (``"2026-01-31 14:05 UTC"``)."""
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
