"""Fractional calculus: Grünwald–Letnikov and L1 operators, Oustaloup filters, discretisation.

Time domain (:mod:`agvtrack.fractional.operators`)
    :func:`gl_weights`, :func:`lubich_weights`, :func:`gl_derivative` (orders 1–3, every sample
    exact to the scheme, batch on leading axes), :func:`caputo_l1`, streaming :class:`GLStream`.
Frequency domain (:mod:`agvtrack.fractional.oustaloup`)
    :func:`oustaloup` (plain or refined) gives a continuous ``(zeros, poles, gain)`` of
    ``s^alpha`` for any real ``alpha``.
Sampled realisation (:mod:`agvtrack.fractional.discrete`)
    :func:`discretize` (matched pole–zero or Tustin) gives a :class:`DigitalFilter` of
    second-order sections, streamed by :class:`SOSFilter` and exported to JSON or a C header.
Analysis (:mod:`agvtrack.fractional.frequency`)
    :func:`fopid_frequency_response`, :func:`zpk_frequency_response`,
    :func:`approximation_response`, :func:`crossover_warning` (numbers only; the Bode plot is
    :func:`agvtrack.report.fractional_plots.bode_plot`: this core package imports nothing from
    the layers above it, matplotlib included).
"""

from agvtrack.fractional.discrete import DigitalFilter, SOSFilter, discretize
from agvtrack.fractional.frequency import (
    BandEdgeWarning,
    approximation_error,
    approximation_response,
    crossover_warning,
    fopid_frequency_response,
    fractional_power_response,
    gain_crossovers,
    zpk_frequency_response,
)
from agvtrack.fractional.operators import (
    LUBICH_GENERATORS,
    GLStream,
    caputo_l1,
    gl_derivative,
    gl_weights,
    lubich_weights,
    power_series_power,
)
from agvtrack.fractional.oustaloup import ZPK, oustaloup, split_order

__all__ = [
    "LUBICH_GENERATORS",
    "ZPK",
    "BandEdgeWarning",
    "DigitalFilter",
    "GLStream",
    "SOSFilter",
    "approximation_error",
    "approximation_response",
    "caputo_l1",
    "crossover_warning",
    "discretize",
    "fopid_frequency_response",
    "fractional_power_response",
    "gain_crossovers",
    "gl_derivative",
    "gl_weights",
    "lubich_weights",
    "oustaloup",
    "power_series_power",
    "split_order",
    "zpk_frequency_response",
]
