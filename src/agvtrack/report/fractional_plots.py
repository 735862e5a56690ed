"""Bode plots of fractional operators, FOPID laws and their approximations.

The numbers come from :mod:`agvtrack.fractional.frequency`; this module only draws them.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from agvtrack.fractional.frequency import approximation_error, approximation_response
from agvtrack.report.figures import new_figure

__all__ = ["bode_plot"]


def bode_plot(
    w: np.ndarray,
    ideal: np.ndarray,
    approximations: Mapping[str, object],
    *,
    band: tuple[float, float] | None = None,
    title: str | None = None,
) -> Figure:
    """Bode plot of approximations against an ideal response, with their errors.

    Parameters
    ----------
    w : array_like, shape (K,)
        Angular frequencies [rad/s].
    ideal : array_like of complex, shape (K,)
        The ideal response, e.g. :func:`agvtrack.fractional.fractional_power_response` or
        :func:`agvtrack.fractional.fopid_frequency_response`.
    approximations : mapping of label -> response
        Each value is a complex array of shape (K,), a continuous ``(zeros, poles, gain)``
        triple, or a :class:`~agvtrack.fractional.DigitalFilter` (plotted below its Nyquist
        frequency only).
    band : (wb, wh), optional
        Approximation band [rad/s], drawn as vertical lines.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Four panels: magnitude [dB], phase [deg], magnitude error [dB], phase error [deg]. The
        figure is not shown or saved; call :func:`agvtrack.report.figures.save_figure`.
    """
    w = np.asarray(w, dtype=float)
    ideal = approximation_response(np.asarray(ideal, dtype=complex), w)  # checks w and shape
    fig = new_figure((10, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    (ax_mag, ax_err_mag), (ax_ph, ax_err_ph) = axes
    ax_mag.semilogx(w, 20 * np.log10(np.abs(ideal)), "k", lw=2.5, alpha=0.4, label="ideal")
    ax_ph.semilogx(w, np.degrees(np.angle(ideal)), "k", lw=2.5, alpha=0.4, label="ideal")
    for label, item in approximations.items():
        h = approximation_response(item, w)
        err_mag, err_ph = approximation_error(h, ideal)
        ax_mag.semilogx(w, 20 * np.log10(np.abs(h)), label=label)
        ax_ph.semilogx(w, np.degrees(np.angle(h)), label=label)
        ax_err_mag.semilogx(w, err_mag, label=label)
        ax_err_ph.semilogx(w, err_ph, label=label)
    ax_mag.set_ylabel("magnitude [dB]")
    ax_ph.set_ylabel("phase [deg]")
    ax_err_mag.set_ylabel("magnitude error [dB]")
    ax_err_ph.set_ylabel("phase error [deg]")
    for ax in axes.ravel():
        ax.grid(True, which="both", alpha=0.3)
        if band is not None:
            for edge in band:
                ax.axvline(edge, color="0.5", ls="--", lw=0.8)
    for ax in axes[1]:
        ax.set_xlabel("angular frequency [rad/s]")
    ax_mag.legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig
