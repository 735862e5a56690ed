"""Pipelines users run, built from the experiments and the report (no CLI here).

* :mod:`~agvtrack.app.reproduce`: the paper's experiment end to end, written to one run folder
  (``agvtrack reproduce``).
* :mod:`~agvtrack.app.benchmark`: the benchmark of trackers, its selection steps and its report
  (``agvtrack benchmark``).
* :mod:`~agvtrack.app.training`: a tracker's training, its weights and record in one run folder
  (``agvtrack train-tracker``, ``agvtrack train-preview``).

This layer may import :mod:`agvtrack.experiments` and :mod:`agvtrack.report`; neither of them
imports it.
"""
