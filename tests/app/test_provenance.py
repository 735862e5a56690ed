"""What the pipelines record about the machine and the time of a run."""

from __future__ import annotations

import platform
import re

from agvtrack.app._provenance import machine, utc_minute


def test_the_machine_is_the_system_the_architecture_and_the_python() -> None:
    expected = f"{platform.system()} {platform.machine()}, python {platform.python_version()}"
    assert machine() == expected


def test_the_date_is_to_the_minute_in_utc() -> None:
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", utc_minute())
