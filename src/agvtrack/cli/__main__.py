"""``python -m agvtrack.cli``: the same as the ``agvtrack`` command."""

from agvtrack.cli import app

app(prog_name="agvtrack")
