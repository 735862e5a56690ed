"""Pipelines users run, built from the experiments and the report.

* :mod:`~agvtrack.app.reproduce`: the paper's experiment end to end, written to one run folder
  (``agvtrack reproduce``).

This layer may import :mod:`agvtrack.experiments` and :mod:`agvtrack.report`; neither of them
imports it.
"""
