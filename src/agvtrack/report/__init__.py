"""agvtrack.report: every figure, animation and run-folder report; matplotlib only here.

Modules (import the one you need; importing this package loads no matplotlib):

* :mod:`~agvtrack.report.figures`: closed-loop runs (paths, errors, coordinates, voltages);
* :mod:`~agvtrack.report.training_plots`: training figures in the style of ``nntraintool``;
* :mod:`~agvtrack.report.robustness_plots`: Monte-Carlo distributions and sensitivities;
* :mod:`~agvtrack.report.fractional_plots`: Bode plots of fractional approximations;
* :mod:`~agvtrack.report.animation`: GIF/MP4 of the vehicle on its path (``agvtrack animate``);
* :mod:`~agvtrack.report.reproduce`: the run folder and HTML report of ``agvtrack reproduce``;
* :mod:`~agvtrack.report.html`: the HTML writer.

No module switches the matplotlib backend or uses pyplot: figures are
:class:`matplotlib.figure.Figure` objects on their own Agg canvas.
"""
