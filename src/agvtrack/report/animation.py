"""Animations of closed-loop runs: the vehicle's body and wheels on the path, with the reference.

One panel per run, side by side, all on the same time base: each panel shows the reference path
(dashed), the path driven so far, the body and the two driven wheels at the current pose and
the reference point the vehicle should be at (a red cross). Frames are written with
matplotlib's animation writers: :class:`~matplotlib.animation.PillowWriter` for ``.gif``,
:class:`~matplotlib.animation.FFMpegWriter` for ``.mp4`` (needs ``ffmpeg`` on the ``PATH``).

Runs come from run folders (:func:`load_runs`): ``agvtrack simulate`` folders (a
:meth:`SimResult.save` NPZ, or ``timeseries.csv``) and ``agvtrack reproduce`` folders (one NPZ
per controller under ``timeseries/``), or NPZ files themselves.

Example
-------
>>> from agvtrack.report.animation import load_runs, write_animation   # doctest: +SKIP
>>> runs = load_runs(["runs/reproduce"], select=["fopid", "kanayama"])  # doctest: +SKIP
>>> write_animation(runs, "run.gif", fps=10)                            # doctest: +SKIP
"""

from __future__ import annotations

import math
import numbers
import os
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.patches import Polygon

from agvtrack._validate import (
    NONE,
    Boolean,
    InstanceOf,
    Interval,
    check_constraints,
    check_memory,
)
from agvtrack.errors import ConfigError, ModelFileError
from agvtrack.report.figures import REFERENCE_STYLE, new_figure
from agvtrack.sim import SimResult
from agvtrack.trajectory import ReferenceSample

__all__ = [
    "FORMATS",
    "FRAME_INDICES_CONSTRAINTS",
    "LOAD_RUNS_CONSTRAINTS",
    "SCENE_CONSTRAINTS",
    "WRITE_ANIMATION_CONSTRAINTS",
    "AnimationInfo",
    "Scene",
    "VehicleShape",
    "frame_indices",
    "load_runs",
    "write_animation",
]

#: Output suffix -> matplotlib writer name.
FORMATS = {".gif": "pillow", ".mp4": "ffmpeg"}
RUN_DIR_ALLOWED = (
    "a run folder written by agvtrack simulate or reproduce (a SimResult NPZ, "
    "timeseries/*.npz or timeseries.csv), or a SimResult NPZ file"
)


def _grid(count: int) -> tuple[int, int]:
    """Rows and columns of the panels of ``count`` runs (at most three a row)."""
    cols = min(count, 3)
    return math.ceil(count / cols), cols


def _figure_inches(count: int, panel_size: float) -> tuple[float, float]:
    """Width and height [inch] of the figure of ``count`` panels with a title band."""
    rows, cols = _grid(count)
    return panel_size * cols, panel_size * rows + 0.4


def _time_base(runs: Mapping[str, SimResult]) -> np.ndarray:
    """The longest run's time grid [s]: the frames' clock."""
    return max((r.t for r in runs.values()), key=lambda t: t[-1] - t[0])


def _animation_bytes(frames: int, width: int, height: int, writer: str) -> float:
    """Memory [bytes] a writer holds for an animation of ``frames`` frames of ``width`` ×
    ``height`` pixels.

    Pillow (the GIF writer) keeps every frame, 4 bytes per pixel, until it writes the file;
    ffmpeg (MP4) is handed one frame at a time. Both hold the figure's RGBA canvas and the
    frame copied out of it.
    """
    pixels = float(width) * float(height)
    held = frames if writer == "pillow" else 0
    return (held + 2) * pixels * 4.0


@dataclass(frozen=True)
class VehicleShape:
    """Outline of the drawn vehicle, in the body frame (x forward, y left) [m].

    P0, the midpoint of the driven axle, is the origin: it is the point ``(x, y)`` of the state.
    The default proportions follow the paper's Table 1 (``L`` = 0.6 m, ``r`` = 0.1 m).

    Attributes
    ----------
    half_track : float
        ``L`` [m]: each driven wheel sits at ``y = ±L``.
    wheel_radius : float
        ``r`` [m]: a wheel is drawn ``2r`` long and ``0.8 r`` wide.
    rear, front : float
        Body extent behind and ahead of P0 [m].
    half_width : float
        Half the body width [m] (inside the wheels).
    """

    half_track: float = 0.6
    wheel_radius: float = 0.1
    rear: float = 0.25
    front: float = 0.95
    half_width: float = 0.5

    def body(self) -> np.ndarray:
        """Body polygon corners, shape (5, 2): a rectangle with a pointed nose (heading)."""
        r, f, w = self.rear, self.front, self.half_width
        return np.array([[-r, -w], [f - 0.2 * w, -w], [f, 0.0], [f - 0.2 * w, w], [-r, w]])

    def wheels(self) -> tuple[np.ndarray, np.ndarray]:
        """Right and left wheel rectangles, each of shape (4, 2), centred at ``y = ∓L``."""
        length, width = self.wheel_radius, 0.4 * self.wheel_radius
        box = np.array([[-length, -width], [length, -width], [length, width], [-length, width]])
        return box + [0.0, -self.half_track], box + [0.0, self.half_track]


def _place(points: np.ndarray, x: float, y: float, theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.column_stack(
        [x + c * points[:, 0] - s * points[:, 1], y + s * points[:, 0] + c * points[:, 1]]
    )


_COUNT = Interval(numbers.Integral, 1, None)
_RUNS = InstanceOf(Mapping, "a mapping label -> SimResult")
_SHAPE = (InstanceOf(VehicleShape, "a VehicleShape"), NONE)

#: Constraints of :func:`frame_indices`'s parameters.
FRAME_INDICES_CONSTRAINTS = {"samples": _COUNT, "every": _COUNT}
#: Constraints of :func:`load_runs`'s parameters (paths are checked as run folders).
LOAD_RUNS_CONSTRAINTS = {
    "paths": InstanceOf(Sequence, "a sequence of run folders or NPZ files"),
    "member": Interval(numbers.Integral, 0, None),
    "select": (InstanceOf(Sequence, "a sequence of labels"), NONE),
}
#: Constraints of :class:`Scene`'s constructor parameters.
SCENE_CONSTRAINTS = {
    "runs": _RUNS,
    "shape": _SHAPE,
    "dpi": _COUNT,
    "panel_size": Interval(numbers.Real, 0, None, closed="neither", unit="inch"),
}
#: Constraints of :func:`write_animation`'s parameters (``out``'s suffix is checked after).
WRITE_ANIMATION_CONSTRAINTS = {
    "runs": _RUNS,
    "out": InstanceOf((str, os.PathLike), "a file path"),
    "fps": Interval(numbers.Real, 0, None, closed="neither"),
    "every": (_COUNT, NONE),
    "dpi": _COUNT,
    "shape": _SHAPE,
    "overwrite": Boolean(),
}


def frame_indices(samples: int, every: int) -> np.ndarray:
    """Sample indices shown as frames: every ``every``-th sample, and always the last one.

    Parameters
    ----------
    samples : int
        Number of samples ``T`` of the time grid (>= 1).
    every : int
        Decimation (>= 1).

    Returns
    -------
    ndarray of int, increasing, from 0 to ``samples - 1``
    """
    checked = check_constraints(FRAME_INDICES_CONSTRAINTS, {"samples": samples, "every": every})
    samples, every = checked["samples"], checked["every"]
    indices = np.arange(0, samples, every)
    if indices[-1] != samples - 1:
        indices = np.append(indices, samples - 1)
    return indices


# --------------------------------------------------------------------------- loading runs
def _npz_kind(path: Path) -> str | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            return str(data["kind"]) if "kind" in data.files else None
    except (ValueError, OSError):
        return None


def _from_csv(path: Path) -> SimResult:
    """A :class:`SimResult` from the ``timeseries.csv`` of ``agvtrack simulate`` (one member)."""
    try:
        table = np.genfromtxt(path, delimiter=",", names=True)
        t = np.asarray(table["t"], dtype=float)
        state = np.stack([table[n] for n in ("x", "y", "theta", "v", "omega")], axis=-1)[None]
        ref = {n: np.asarray(table[f"{n}_ref"], dtype=float) for n in ("x", "y", "theta", "v")}
        ref["omega"] = np.asarray(table["omega_ref"], dtype=float)
        voltages = np.stack([table["E_R"], table["E_L"]], axis=-1)[None]
        currents = np.stack([table["i_R"], table["i_L"]], axis=-1)[None]
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        raise ConfigError("RUN_DIR", str(path), f"{RUN_DIR_ALLOWED} ({exc})") from None
    zeros = np.zeros_like(t)
    reference = ReferenceSample(t=t, dv=zeros, domega=zeros, **ref)
    return SimResult(t, state, reference, voltages, currents, np.zeros(1, dtype=bool))


def _results_in(path: Path) -> dict[str, SimResult]:
    """Every SimResult a run folder (or NPZ file) holds, labelled by file stem."""
    if path.is_file():
        if path.suffix == ".csv":
            return {path.parent.name: _from_csv(path)}
        if _npz_kind(path) != "sim_result":
            raise ConfigError("RUN_DIR", str(path), RUN_DIR_ALLOWED)
        return {path.stem: SimResult.load(path)}
    if not path.is_dir():
        raise ConfigError("RUN_DIR", str(path), f"an existing path: {RUN_DIR_ALLOWED}")
    found = sorted(p for p in [*path.glob("*.npz"), *path.glob("timeseries/*.npz")])
    results = {p.stem: SimResult.load(p) for p in found if _npz_kind(p) == "sim_result"}
    if not results and (path / "timeseries.csv").is_file():
        results = {path.name: _from_csv(path / "timeseries.csv")}
    if not results:
        raise ConfigError("RUN_DIR", str(path), RUN_DIR_ALLOWED)
    return results


def load_runs(
    paths: Sequence[str | os.PathLike[str]],
    *,
    member: int = 0,
    select: Sequence[str] | None = None,
) -> dict[str, SimResult]:
    """The runs of one or several run folders, one batch member each, labelled for the panels.

    Parameters
    ----------
    paths : sequence of path-like
        Run folders or SimResult NPZ files. A folder of one run is labelled by its name; the
        runs of a folder with several (``agvtrack reproduce``) by their controller names,
        prefixed ``folder/`` when several paths are given.
    member : int
        Batch member animated (the same for every run).
    select : sequence of str, optional
        Keep only these labels, in this order.

    Returns
    -------
    dict of str to SimResult
        One-member results (batch axis of length 1).

    Raises
    ------
    ConfigError
        A path that is not a run folder, a member out of range, an unknown label.
    """
    member = check_constraints(
        LOAD_RUNS_CONSTRAINTS, {"paths": paths, "member": member, "select": select}
    )["member"]
    if not paths:
        raise ConfigError("RUN_DIR", [], f"at least one path: {RUN_DIR_ALLOWED}")
    runs: dict[str, SimResult] = {}
    for raw in paths:
        path = Path(raw)
        try:
            found = _results_in(path)
        except ModelFileError as exc:
            raise ConfigError("RUN_DIR", str(path), f"{RUN_DIR_ALLOWED} ({exc})") from None
        for stem, result in found.items():
            if len(found) == 1 and path.is_dir():
                label = path.name
            elif len(paths) > 1:
                label = f"{path.name}/{stem}"
            else:
                label = stem
            runs[label] = result
    for label, result in runs.items():
        if not 0 <= member < result.batch_size:
            raise ConfigError("member", member, f"an index in [0, {result.batch_size}) ({label})")
        runs[label] = _member(result, member)
    if select is not None:
        unknown = [name for name in select if name not in runs]
        if unknown or not select:
            raise ConfigError("controllers", ",".join(select), f"labels among {list(runs)}")
        runs = {name: runs[name] for name in select}
    return runs


def _member(result: SimResult, member: int) -> SimResult:
    pick = slice(member, member + 1)
    return SimResult(
        result.t,
        result.state[pick],
        result.reference,
        result.voltages[pick],
        result.currents[pick],
        result.diverged[pick],
        dict(result.info),
    )


# --------------------------------------------------------------------------- drawing
class Scene:
    """The figure of an animation and its moving artists; :meth:`draw` poses them at a time.

    Parameters
    ----------
    runs : mapping of str to SimResult
        One panel per run (member 0 of each is drawn).
    shape : VehicleShape
        Outline of the vehicle.
    dpi : int
        Resolution [dots per inch]; frames are ``figsize * dpi`` pixels.
    panel_size : float
        Width and height of one panel [inch].

    Attributes
    ----------
    fig : Figure
    times : ndarray
        The time base [s]: the time grid of the longest run.
    bodies, wheels, targets, trails : dict keyed by label
        The moving artists (body :class:`~matplotlib.patches.Polygon`, the two wheel polygons,
        the reference-point marker, the driven path so far).
    """

    def __init__(
        self,
        runs: Mapping[str, SimResult],
        shape: VehicleShape | None = None,
        dpi: int = 80,
        panel_size: float = 4.0,
    ) -> None:
        checked = check_constraints(
            SCENE_CONSTRAINTS, {"runs": runs, "shape": shape, "dpi": dpi, "panel_size": panel_size}
        )
        if not runs:
            raise ConfigError("runs", {}, "at least one labelled SimResult")
        self.runs = dict(runs)
        self.shape = shape or VehicleShape()
        self.dpi = checked["dpi"]
        panel_size = checked["panel_size"]
        rows, cols = _grid(len(self.runs))
        self.fig = new_figure(_figure_inches(len(self.runs), panel_size), dpi=self.dpi)
        self.fig.subplots_adjust(left=0.08, right=0.98, bottom=0.12, top=0.88, wspace=0.25)
        axes = np.atleast_1d(self.fig.subplots(rows, cols, squeeze=False).ravel())
        self.times = _time_base(self.runs)
        self.bodies: dict[str, Polygon] = {}
        self.wheels: dict[str, tuple[Polygon, Polygon]] = {}
        self.targets = {}
        self.trails = {}
        reach = max(self.shape.front, self.shape.rear, self.shape.half_track) + 0.2
        for index, (ax, (label, run)) in enumerate(zip(axes, self.runs.items(), strict=False)):
            ref = run.reference
            ax.plot(ref.x, ref.y, **{**REFERENCE_STYLE, "linewidth": 1.0})
            x, y = run.state[0, :, 0], run.state[0, :, 1]
            xs = np.concatenate([x, ref.x])
            ys = np.concatenate([y, ref.y])
            xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]
            ax.set_xlim(xs.min() - reach, xs.max() + reach)
            ax.set_ylim(ys.min() - reach, ys.max() + reach)
            ax.set_aspect("equal", adjustable="box")
            ax.set_title(label, fontsize="medium")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.grid(True, alpha=0.3)
            color = f"C{index % 10}"
            (self.trails[label],) = ax.plot([], [], color=color, linewidth=1.5, zorder=4)
            self.bodies[label] = ax.add_patch(
                Polygon(
                    self.shape.body(),
                    closed=True,
                    facecolor=color,
                    alpha=0.35,
                    zorder=2,
                    edgecolor="black",
                    linewidth=1.0,
                )
            )
            self.wheels[label] = tuple(
                ax.add_patch(Polygon(w, closed=True, facecolor="0.15", edgecolor="black", zorder=3))
                for w in self.shape.wheels()
            )
            (self.targets[label],) = ax.plot(
                [], [], "x", color="red", markersize=8, mew=2, zorder=5, label="reference point"
            )
        for ax in axes[len(self.runs) :]:
            ax.set_visible(False)
        self.clock = self.fig.suptitle("")

    def index_at(self, label: str, time: float) -> int:
        """Sample of run ``label`` shown at ``time`` [s] (its last sample after its end)."""
        t = self.runs[label].t
        return int(min(np.searchsorted(t, time - 1e-9 * max(1.0, abs(time))), len(t) - 1))

    def draw(self, frame: int) -> None:
        """Pose every artist at sample ``frame`` of :attr:`times`."""
        time = float(self.times[frame])
        for label, run in self.runs.items():
            k = self.index_at(label, time)
            x, y, theta = (float(v) for v in run.state[0, k, :3])
            self.bodies[label].set_xy(_place(self.shape.body(), x, y, theta))
            for patch, outline in zip(self.wheels[label], self.shape.wheels(), strict=True):
                patch.set_xy(_place(outline, x, y, theta))
            self.targets[label].set_data([run.reference.x[k]], [run.reference.y[k]])
            self.trails[label].set_data(run.state[0, : k + 1, 0], run.state[0, : k + 1, 1])
        self.clock.set_text(f"t = {time:6.2f} s")

    @property
    def pixel_size(self) -> tuple[int, int]:
        """Frame width and height [pixel]."""
        width, height = self.fig.get_size_inches() * self.dpi
        return int(round(width)), int(round(height))


@dataclass(frozen=True)
class AnimationInfo:
    """What :func:`write_animation` wrote: file, frames, frame size [pixel], fps, decimation."""

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    every: int


def write_animation(
    runs: Mapping[str, SimResult],
    out: str | os.PathLike[str],
    *,
    fps: float = 20.0,
    every: int | None = None,
    dpi: int = 80,
    shape: VehicleShape | None = None,
    overwrite: bool = True,
) -> AnimationInfo:
    """Write an animation of ``runs`` side by side to ``out`` (``.gif`` or ``.mp4``), atomically.

    Parameters
    ----------
    runs : mapping of str to SimResult
        Labelled runs (member 0 of each), e.g. from :func:`load_runs`.
    out : path-like
        Output file; its suffix picks the writer (:data:`FORMATS`).
    fps : float
        Frames per second of the file (> 0).
    every : int, optional
        Show every ``every``-th sample of the time base (and the last). Default: the decimation
        that plays in real time at ``fps``, ``round(1 / (fps dt))`` (at least 1).
    dpi : int
        Resolution; a panel is 4 inches square.
    shape : VehicleShape, optional
        Outline of the vehicle (default: the paper's proportions).
    overwrite : bool
        Replace an existing ``out`` (otherwise a ConfigError).

    Raises
    ------
    ConfigError
        Unknown suffix, ``.mp4`` without ffmpeg, bad ``fps``/``every``/``dpi``, or an existing
        ``out`` with ``overwrite=False``, or frames that would not fit in memory
        (:func:`_animation_bytes` above :func:`agvtrack._validate.memory_limit`); checked before
        any frame is drawn.
    """
    from matplotlib import animation

    checked = check_constraints(
        WRITE_ANIMATION_CONSTRAINTS,
        {
            "runs": runs,
            "out": out,
            "fps": fps,
            "every": every,
            "dpi": dpi,
            "shape": shape,
            "overwrite": overwrite,
        },
    )
    fps, every, dpi = checked["fps"], checked["every"], checked["dpi"]
    out = Path(out)
    writer_name = FORMATS.get(out.suffix.lower())
    if writer_name is None:
        raise ConfigError("--out", str(out), f"a file name ending in one of {list(FORMATS)}")
    if not animation.writers.is_available(writer_name):
        raise ConfigError("--out", str(out), "a .gif (ffmpeg, needed for .mp4, is not installed)")
    if out.exists() and not overwrite:
        raise ConfigError("--out", str(out), "a path that does not exist yet (or --force)")
    if out.exists() and not out.is_file():
        raise ConfigError("--out", str(out), "a file path (a folder is in the way)")
    times = _time_base(runs)
    dt = float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    if every is None:
        every = max(1, round(1.0 / (fps * dt)))
    frames = frame_indices(len(times), every)
    width, height = (round(side * dpi) for side in _figure_inches(len(runs), 4.0))
    kind = "GIF" if writer_name == "pillow" else "MP4"
    check_memory(  # before the figure exists: its canvas alone is width × height × 4 bytes
        "--dpi",
        dpi,
        _animation_bytes(int(frames.size), width, height, writer_name),
        f"the {kind}'s {frames.size} frames of {width}×{height} px (fewer with a larger "
        "--every, smaller with a lower --dpi)",
        smaller="animation",
    )
    scene = Scene(runs, shape, dpi)
    writer = animation.writers[writer_name](fps=fps)
    out.parent.mkdir(parents=True, exist_ok=True)
    # a staging name of this run's own: two runs on one --out never write the same file
    partial = out.parent / f".{out.stem}.{os.getpid()}-{secrets.token_hex(4)}.partial{out.suffix}"
    try:
        with writer.saving(scene.fig, str(partial), dpi=scene.dpi):
            for frame in frames:
                scene.draw(int(frame))
                writer.grab_frame()
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    width, height = scene.pixel_size
    return AnimationInfo(out, int(frames.size), width, height, fps, every)
