"""agvtrack.report."""
