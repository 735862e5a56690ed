"""agvtrack.experiments."""
