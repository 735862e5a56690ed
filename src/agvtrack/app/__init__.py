"""Pipelines users run (reproduce, benchmark, ...): experiments plus their reports, no CLI."""
