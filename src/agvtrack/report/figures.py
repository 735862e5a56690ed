"""Figures of closed-loop runs: paths, errors, coordinates against time, voltages.

Every function takes a mapping ``label -> SimResult`` so that one figure compares controllers
(the paper's Figures 11–13 overlay FOPID and NN), plots batch member ``member`` of each, and
returns a :class:`matplotlib.figure.Figure`. :func:`save_figure` writes a PNG atomically.

The figures are built for reading in a report:

* each controller keeps one colour, line style and marker in every figure, so curves that lie on
  top of each other stay distinguishable; a legend entry says ``"= fopid"`` when the curve
  coincides with an earlier one to within 0.1 % of the plotted range;
* legends sit outside the axes (they hide no data);
* time plots whose curves settle early (say in 5 of 40 s) get a second column zoomed on the
  transient;
* voltage plots draw the voltage limit at ±limit, log axes read ``0.01``, ``1e-6`` (not mathtext
  powers with their 70 % exponents), every axis names its unit;
* :func:`save_figure` records the size of the figure's smallest text in the PNG (a ``tEXt``
  chunk, :data:`~agvtrack.report.html.SMALLEST_TEXT_KEY`): the HTML report shows a figure
  across the page when two per row would make that text smaller than 9 px, and the browser
  test checks the size every figure is shown at.

No figure touches pyplot or the global matplotlib backend: :func:`new_figure` builds a
:class:`~matplotlib.figure.Figure` on its own Agg canvas.
"""

from __future__ import annotations

import io
import math
import re
import sys
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine
from matplotlib.text import Text
from matplotlib.ticker import LogFormatterSciNotation

from agvtrack import workers
from agvtrack.io import atomic_write_bytes
from agvtrack.report.html import SMALLEST_TEXT_KEY
from agvtrack.sim import SimResult

Results = Mapping[str, SimResult]
REFERENCE_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.2, "label": "desired"}
#: The voltage limit's lines on voltage plots.
LIMIT_STYLE = {"color": "#b22222", "linestyle": (0, (6, 3)), "linewidth": 1.0, "alpha": 0.8}
#: Line styles and markers cycled over the labels of one figure (colours are the default cycle).
LINE_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (8, 2)))
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
#: Two curves "coincide" when they differ by at most this fraction of the plotted range.
COINCIDE_FRACTION = 1e-3
#: A time plot gets a zoom column when its curves settle before this fraction of the horizon.
ZOOM_FRACTION = 0.5


def new_figure(figsize: tuple[float, float] = (7.5, 5.5), **kwargs: Any) -> Figure:
    """A :class:`~matplotlib.figure.Figure` with its own Agg canvas (no pyplot, no backend switch).

    Parameters
    ----------
    figsize : (float, float)
        Width and height [inch].
    **kwargs
        Passed to :class:`~matplotlib.figure.Figure` (e.g. ``layout="constrained"``).
    """
    fig = Figure(figsize=figsize, **kwargs)
    FigureCanvasAgg(fig)
    return fig


class _FigureFactory:
    """The two pyplot calls older callers use (``subplots``, ``figure``), without pyplot."""

    @staticmethod
    def subplots(
        nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float] = (6.4, 4.8), **kwargs: Any
    ) -> tuple[Figure, Any]:
        fig = new_figure(figsize)
        return fig, fig.subplots(nrows, ncols, **kwargs)

    @staticmethod
    def figure(figsize: tuple[float, float] = (6.4, 4.8), **kwargs: Any) -> Figure:
        return new_figure(figsize, **kwargs)


#: Deprecated stand-in for ``matplotlib.pyplot`` (``plt.subplots``, ``plt.figure``); use
#: :func:`new_figure`.
plt = _FigureFactory()


#: Mathtext draws sub- and superscripts at this fraction of the text's size (matplotlib's
#: ``SHRINK_FACTOR``): ``$10^{-6}$`` has a 7 pt exponent in 10 pt text.
_SCRIPT_SHRINK = 0.7
_SCRIPTED_MATH = re.compile(r"\$[^$]*[\^_][^$]*\$")


def smallest_text_points(fig: Figure) -> float | None:
    """Size [pt] of the smallest text ``fig`` draws, or ``None`` when it draws none.

    Every non-blank :class:`~matplotlib.text.Text` under no invisible artist counts (tick
    labels, legend entries, titles, annotations); text with mathtext sub- or superscripts counts
    at the size those are drawn (:data:`_SCRIPT_SHRINK` of its own). Draw the figure first so
    that tick labels are those shown.
    """
    sizes = []
    for text in _drawn_texts(fig):
        size = float(text.get_fontsize())
        if _SCRIPTED_MATH.search(text.get_text()):
            size *= _SCRIPT_SHRINK
        sizes.append(size)
    return min(sizes) if sizes else None


def _drawn_texts(artist: Any) -> Iterator[Text]:
    """The non-blank texts of ``artist`` and its children, none under an invisible artist."""
    if not artist.get_visible():
        return
    if isinstance(artist, Text) and artist.get_text().strip():
        yield artist
    for child in artist.get_children():
        yield from _drawn_texts(child)


def _png_metadata(fig: Figure) -> dict[str, str]:
    smallest = smallest_text_points(fig)
    return {} if smallest is None else {SMALLEST_TEXT_KEY: f"{smallest:.2f}"}


def _with_png_text(png: bytes, text: Mapping[str, str]) -> bytes:
    """``png`` with a ``tEXt`` chunk per ``key: value`` of ``text`` after its header chunk."""
    header_end = 8 + 4 + 4 + 13 + 4  # signature, then IHDR: length, type, 13 bytes, CRC
    chunks = []
    for key, value in text.items():
        body = b"tEXt" + key.encode("latin-1") + b"\0" + value.encode("latin-1")
        crc = zlib.crc32(body).to_bytes(4, "big")
        chunks.append((len(body) - 4).to_bytes(4, "big") + body + crc)
    return png[:header_end] + b"".join(chunks) + png[header_end:]


def _render_png(fig: Figure, dpi: float) -> bytes:
    """PNG of ``fig`` at ``dpi`` from ONE draw of its Agg canvas.

    ``Figure.savefig`` draws a figure with a layout engine twice (a draw without output to run
    the layout, then the drawing itself), although the draw runs the layout engine anyway;
    drawing the canvas once and encoding its buffer gives the same pixels in half the time.
    """
    original = fig.dpi
    fig.dpi = dpi
    try:
        fig.canvas.draw()
        buffer = io.BytesIO()
        matplotlib.image.imsave(
            buffer,
            fig.canvas.buffer_rgba(),
            format="png",
            origin="upper",
            dpi=dpi,
            metadata=_png_metadata(fig),
        )
    finally:
        fig.dpi = original
    return buffer.getvalue()


def save_figure(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Save ``fig`` as PNG to ``path`` atomically (and release it if pyplot manages it).

    A figure with a constrained layout is written as laid out: that layout already keeps every
    artist (outside legends and titles included) inside the canvas, and the tight bounding box
    would draw the whole figure a second time only to crop a few pixels of margin. Other figures
    are cropped to their tight bounding box.
    """
    fitted = isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine)
    if fitted and isinstance(fig.canvas, FigureCanvasAgg):
        data = _render_png(fig, dpi)
    else:
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
        # known once drawn (the tick labels are set while drawing): added to the file after
        data = _with_png_text(buffer.getvalue(), _png_metadata(fig))
    pyplot = sys.modules.get("matplotlib.pyplot")
    if pyplot is not None:
        pyplot.close(fig)
    return atomic_write_bytes(path, data)


def _run_all(tasks: Sequence[Callable[[], object]]) -> None:
    for task in tasks:
        task()


class Beside:
    """Tasks started in a worker process by :func:`start_beside`."""

    def __init__(self, background: Sequence[Callable[[], object]]) -> None:
        self.background = list(background)
        self._job: workers.Job[None] | None = None
        if self.background and workers.second_core_free():
            self._job = workers.start(_run_all, self.background, what="drawing figures")

    @property
    def pid(self) -> int | None:
        """The worker's process id while it runs, or None."""
        return None if self._job is None else self._job.pid

    def wait(self) -> None:
        """Wait for the worker; run the tasks here if there was none or it failed."""
        if self._job is not None:
            job, self._job = self._job, None
            try:  # Ctrl-C while waiting: the job stops its worker and the interruption goes on
                job.result()
                return
            except Exception:  # drawn again here, so that the error is raised in this process
                pass
        for task in self.background:
            task()

    def stop(self) -> None:
        """Stop the worker if it still runs (no-op otherwise)."""
        if self._job is not None:
            self._job.cancel()
            self._job = None


def start_beside(background: Sequence[Callable[[], object]]) -> Beside:
    """Start the ``background`` tasks in a worker process while this one goes on.

    Rendering a figure is pure-Python matplotlib work (layout, text, ticks) that holds the GIL,
    so figures drawn beside other work take its wall time away only in another process. The
    worker is started by :func:`agvtrack.workers.start` (the tasks and their data are pickled
    to it in memory: each must be a :func:`functools.partial` of a module-level function), writes
    its files and dies with this process. Without a second core
    (:func:`agvtrack.workers.second_core_free`) the tasks run at :meth:`Beside.wait`; if the
    worker fails, they run again there (so an error is raised in this process, with its
    ordinary message).

    Parameters
    ----------
    background : sequence of callables
        Tasks whose only effect is writing files (e.g. saving figures).
    """
    return Beside(background)


def run_beside(
    background: Sequence[Callable[[], object]], foreground: Callable[[], object]
) -> None:
    """Run ``foreground`` here while a worker process runs the ``background`` tasks
    (:func:`start_beside`); an error or Ctrl-C in ``foreground`` stops the worker."""
    child = start_beside(background)
    try:
        foreground()
    except BaseException:
        child.stop()
        raise
    child.wait()


def readable_number(value: float) -> str:
    """A tick value as an engineer writes it: ``0.05``, ``20``, ``3e-6``, ``2e+5`` (no mathtext).

    Values from 0.001 to 99 999 are written plainly, others as mantissa and exponent without
    zero padding.
    """
    if value == 0 or 1e-3 <= abs(value) < 1e5:
        return f"{value:.6g}"
    text = f"{value:.3g}"
    if "e" not in text:
        return text
    mantissa, exponent = text.split("e")
    return f"{mantissa}e{int(exponent):+d}" if int(exponent) > 0 else f"{mantissa}e{int(exponent)}"


class ReadableLogFormatter(LogFormatterSciNotation):
    """Log-axis tick labels as :func:`readable_number` (full-size text, not ``10^{-6}``
    mathtext with its 70 % exponent) on the ticks matplotlib chooses to label."""

    def __call__(self, x: float, pos: int | None = None) -> str:
        return readable_number(x) if super().__call__(x, pos) else ""


def readable_log_ticks(axes: Axes, which: str = "y") -> None:
    """Label the log ``which`` axis (``"x"``, ``"y"`` or ``"both"``) of ``axes`` with
    :class:`ReadableLogFormatter`."""
    axis_list = {"x": [axes.xaxis], "y": [axes.yaxis], "both": [axes.xaxis, axes.yaxis]}[which]
    for axis in axis_list:
        axis.set_major_formatter(ReadableLogFormatter())
        axis.set_minor_formatter(ReadableLogFormatter(labelOnlyBase=False))


def _first(results: Results) -> SimResult:
    if not results:
        raise ValueError("results: expected at least one labelled SimResult")
    return next(iter(results.values()))


def line_style(index: int, count: int, samples: int) -> dict[str, Any]:
    """Colour, line style and markers of the ``index``-th of ``count`` curves of ``samples`` points.

    Markers are staggered (each curve starts at a different offset) so that markers of curves
    lying on top of each other do not hide one another.
    """
    every = max(1, samples // 12)
    return {
        "color": f"C{index % 10}",
        "linestyle": LINE_STYLES[index % len(LINE_STYLES)],
        "marker": MARKERS[index % len(MARKERS)],
        "markevery": (min(samples - 1, (index * every) // max(count, 1)), every),
        "markersize": 4.5,
        "markerfacecolor": "none",
        "linewidth": 1.5,
    }


def coincidence_labels(curves: Mapping[str, np.ndarray]) -> dict[str, str]:
    """Legend labels that say which curve coincides with an earlier one.

    Two curves coincide when their largest difference is at most :data:`COINCIDE_FRACTION` of
    the range spanned by all curves; the later one is labelled ``"name (= earlier)"``.
    """
    arrays = {k: np.asarray(v, dtype=float) for k, v in curves.items()}
    finite = [a[np.isfinite(a)] for a in arrays.values()]
    finite = [a for a in finite if a.size]
    span = float(np.ptp(np.concatenate(finite))) if finite else 0.0
    tolerance = COINCIDE_FRACTION * span
    labels: dict[str, str] = {}
    seen: list[str] = []
    for name, values in arrays.items():
        twin = next(
            (
                other
                for other in seen
                if arrays[other].shape == values.shape
                and np.all(np.abs(arrays[other] - values) <= tolerance)
            ),
            None,
        )
        labels[name] = f"{name} (= {twin})" if twin is not None else name
        seen.append(name)
    return labels


def settling_end(t: np.ndarray, curves: Sequence[np.ndarray], band: float = 0.05) -> float:
    """Last time any curve is farther than ``band`` of its range from its final value [s]."""
    t = np.asarray(t, dtype=float)
    end = float(t[0])
    for values in curves:
        y = np.asarray(values, dtype=float)
        ok = np.isfinite(y)
        if not ok.any():
            continue
        span = float(np.ptp(y[ok]))
        if span == 0.0:
            continue
        outside = np.nonzero(ok & (np.abs(y - y[ok][-1]) > band * span))[0]
        if outside.size:
            end = max(end, float(t[outside[-1]]))
    return end


def _nice_ceil(value: float) -> float:
    """Smallest of 1, 2, 2.5, 5 times a power of ten that is >= ``value`` (> 0)."""
    power = 10.0 ** math.floor(math.log10(value))
    for step in (1.0, 2.0, 2.5, 5.0, 10.0):
        if step * power >= value * (1 - 1e-12):
            return step * power
    return 10.0 * power


def zoom_window(t: np.ndarray, curves: Sequence[np.ndarray]) -> float | None:
    """End of the zoomed transient [s], or ``None`` when the curves do not settle early.

    The window is 1.5 times the settling time of :func:`settling_end` (at least 5 % of the
    horizon), rounded up to 1, 2, 2.5 or 5 times a power of ten; no zoom when that is half the
    horizon or more.
    """
    t = np.asarray(t, dtype=float)
    horizon = float(t[-1] - t[0])
    if horizon <= 0:
        return None
    end = settling_end(t, curves)
    window = _nice_ceil(max(1.5 * (end - t[0]), 0.05 * horizon))
    if window >= ZOOM_FRACTION * horizon:
        return None
    return float(t[0] + window)


def _legend_below(fig: Figure, axes: Axes) -> None:
    handles, labels = axes.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(3, len(labels)))


def _time_figure(
    t: np.ndarray,
    panels: Sequence[tuple[str, Mapping[str, np.ndarray], np.ndarray | None]],
    title: str | None = None,
    titles: Sequence[str] | None = None,
    limit: float | None = None,
) -> Figure:
    """Stacked time panels (one per ``(ylabel, label -> curve, reference)``), zoom column if
    every curve settles early; ``limit`` draws ``±limit`` in every panel (the voltage limit)."""
    every = [
        c
        for _, curves, ref in panels
        for c in [*curves.values(), *([ref] if ref is not None else [])]
    ]
    zoom = zoom_window(t, every)
    cols = 2 if zoom is not None else 1
    fig = new_figure((7.5 if cols == 1 else 11.0, 2.6 * len(panels) + 1.2), layout="constrained")
    axes = np.atleast_2d(
        fig.subplots(len(panels), cols, sharex="col", squeeze=False, width_ratios=[1.6, 1][:cols])
    )
    samples = len(t)
    for row, (ylabel, curves, ref) in enumerate(panels):
        labels = coincidence_labels(curves)
        for col in range(cols):
            ax = axes[row, col]
            if ref is not None:
                ax.plot(t, ref, **REFERENCE_STYLE)
            if limit is not None:
                for sign in (1.0, -1.0):
                    ax.axhline(
                        sign * limit,
                        label=f"±{limit:g} V limit" if sign > 0 else None,
                        **LIMIT_STYLE,
                    )
            shown = samples if col == 0 else int(np.count_nonzero(t <= zoom))
            for index, (name, values) in enumerate(curves.items()):
                ax.plot(t, values, label=labels[name], **line_style(index, len(curves), shown))
            ax.grid(True, alpha=0.3)
            ax.set_ylabel(ylabel)  # the zoom column too: every axis says its unit
            if titles is not None and row < len(titles):
                ax.set_title(titles[row] + (" (zoom)" if col == 1 else ""), fontsize="medium")
        if zoom is not None:
            axes[row, 1].set_xlim(float(t[0]), zoom)
            inside = t <= zoom
            shown = [v[inside] for v in curves.values()] + (
                [ref[inside]] if ref is not None else []
            )
            lo = min(float(np.nanmin(v)) for v in shown)
            hi = max(float(np.nanmax(v)) for v in shown)
            pad = 0.05 * (hi - lo) or 1e-12
            axes[row, 1].set_ylim(lo - pad, hi + pad)
    for col in range(cols):
        axes[-1, col].set_xlabel("time [s]" if col == 0 else f"time [s], first {zoom - t[0]:g} s")
    if title:
        fig.suptitle(title)
    _legend_below(fig, axes[0, 0])
    return fig


def plot_path(results: Results, member: int = 0, title: str = "Desired and actual paths") -> Figure:
    """x–y path of each run against the reference (the paper's Figure 11), positions in m."""
    fig = new_figure((6.4, 7.0), layout="constrained")
    ax = fig.subplots()
    ref = _first(results).reference
    ax.plot(ref.x, ref.y, **REFERENCE_STYLE)
    xs = {k: r.state[member, :, 0] for k, r in results.items()}
    ys = {k: r.state[member, :, 1] for k, r in results.items()}
    joined = {k: np.concatenate([xs[k], ys[k]]) for k in results}
    labels = coincidence_labels(joined)
    for index, name in enumerate(results):
        ax.plot(
            xs[name], ys[name], label=labels[name], **line_style(index, len(results), len(xs[name]))
        )
    ax.plot(ref.x[0], ref.y[0], "ko", markersize=4, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    _legend_below(fig, ax)
    return fig


def _signal_figure(
    results: Results,
    signals: Sequence[tuple[str, Callable[[SimResult], np.ndarray]]],
    titles: Sequence[str] | None = None,
    limit: float | None = None,
) -> Figure:
    """One time panel per ``(ylabel, signal of a result)``, every run in each, no reference."""
    first = _first(results)
    panels = [
        (ylabel, {k: signal(r) for k, r in results.items()}, None) for ylabel, signal in signals
    ]
    return _time_figure(first.t, panels, titles=titles, limit=limit)


def plot_errors(results: Results, member: int = 0) -> Figure:
    """Speed [m/s] and heading [rad] errors against time (the paper's Figures 12a and 12b)."""
    return _signal_figure(
        results,
        [
            ("speed error [m/s]", lambda r: r.speed_error[member]),
            ("heading error [rad]", lambda r: r.heading_error[member]),
        ],
        titles=["(a) velocity tracking error", "(b) orientation tracking error"],
    )


def plot_coordinates(results: Results, member: int = 0) -> Figure:
    """X and Y [m] against time, desired and actual (the paper's Figures 13a and 13b)."""
    first = _first(results)
    panels = [
        (
            f"{name} [m]",
            {k: r.state[member, :, index] for k, r in results.items()},
            np.asarray(getattr(first.reference, name)),
        )
        for index, name in ((0, "x"), (1, "y"))
    ]
    fig = _time_figure(first.t, panels, titles=["(a) X-axis tracking", "(b) Y-axis tracking"])
    return fig


def plot_position_error(results: Results, member: int = 0) -> Figure:
    """Distance to the reference point and signed cross-track error [cm] against time."""
    return _signal_figure(
        results,
        [
            ("position error [cm]", lambda r: 100 * r.position_error[member]),
            ("cross-track error [cm]", lambda r: 100 * r.cross_track[member]),
        ],
    )


def plot_voltages(results: Results, member: int = 0, voltage_limit: float | None = None) -> Figure:
    """Right and left motor voltages [V] against time, the voltage limit drawn at ±limit.

    ``voltage_limit`` [V] defaults to the runs' own (``SimResult.info["voltage_limit"]``, the
    largest when they differ); no limit lines without one.
    """
    if voltage_limit is None:
        limits = [r.info.get("voltage_limit") for r in results.values()]
        limits = [float(v) for v in limits if v is not None and 0 < float(v) < math.inf]
        voltage_limit = max(limits) if limits else None
    return _signal_figure(
        results,
        [
            ("right motor voltage E_R [V]", lambda r: r.voltages[member, :, 0]),
            ("left motor voltage E_L [V]", lambda r: r.voltages[member, :, 1]),
        ],
        limit=voltage_limit,
    )


RUN_FIGURES = {
    "path.png": plot_path,
    "errors.png": plot_errors,
    "coordinates.png": plot_coordinates,
    "position_error.png": plot_position_error,
    "voltages.png": plot_voltages,
}


def save_run_figures(results: Results, out_dir: str | Path, member: int = 0) -> list[Path]:
    """Write every figure of :data:`RUN_FIGURES` for ``results`` into ``out_dir``."""
    out_dir = Path(out_dir)
    return [
        save_figure(make(results, member), out_dir / name) for name, make in RUN_FIGURES.items()
    ]
