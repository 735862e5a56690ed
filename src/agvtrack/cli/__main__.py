"""``python -m agvtrack.cli``: the same command line as ``agvtrack``."""

from agvtrack.cli import app

if __name__ == "__main__":
    app(prog_name="agvtrack")
