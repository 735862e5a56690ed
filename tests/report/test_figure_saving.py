"""Writing figures: one draw gives savefig's pixels, and a second process writes the same files."""

from __future__ import annotations

import functools
import io
import os
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from agvtrack import workers
from agvtrack.report.figures import (
    SMALLEST_TEXT_KEY,
    new_figure,
    readable_log_ticks,
    readable_number,
    run_beside,
    save_figure,
    smallest_text_points,
)


def _pixels(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGBA"))


def _constrained_figure():
    fig = new_figure((6.0, 4.0), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    t = np.linspace(0.0, 10.0, 500)
    axes[0].plot(t, np.sin(t), label="sin")
    axes[1].semilogy(t, np.exp(-t), label="decay")
    axes[1].set_xlabel("time [s]")
    axes[0].set_ylabel("$e_v$ [m/s]")
    fig.legend(loc="outside lower center", ncols=2)
    fig.suptitle("a constrained figure")
    return fig


@pytest.mark.slow
def test_constrained_figure_saved_from_one_draw_has_savefigs_pixels(tmp_path) -> None:
    path = save_figure(_constrained_figure(), tmp_path / "one_draw.png", dpi=90)
    buffer = io.BytesIO()
    _constrained_figure().savefig(buffer, format="png", dpi=90)
    ours, reference = _pixels(path.read_bytes()), _pixels(buffer.getvalue())
    assert ours.shape == reference.shape == (360, 540, 4)  # 6 x 4 inch at 90 dpi, not cropped
    np.testing.assert_array_equal(ours, reference)


def test_figure_without_layout_engine_is_still_cropped_to_its_tight_box(tmp_path) -> None:
    fig = new_figure((6.0, 4.0))
    fig.subplots().plot([0, 1], [0, 1])
    width, height = Image.open(save_figure(fig, tmp_path / "tight.png", dpi=100)).size
    # the default subplot margins are cropped away: smaller than the 600 x 400 canvas
    assert width < 600 and height < 400


def _pid_into(path: Path) -> None:
    path.write_text(str(os.getpid()), encoding="utf-8")


def _write_pid(path: Path) -> functools.partial[None]:
    return functools.partial(_pid_into, path)


def _failing(calls: Path) -> None:
    with calls.open("a", encoding="utf-8") as handle:
        handle.write(f"{os.getpid()}\n")
    raise ValueError("figure could not be drawn")


def _slow(tmp_path: Path) -> None:
    child_pid = tmp_path / "child_pid"
    partial = tmp_path / "child_pid.partial"
    partial.write_text(str(os.getpid()), encoding="utf-8")
    partial.replace(child_pid)  # the foreground never reads a half-written file
    time.sleep(30)
    (tmp_path / "late").write_text("written", encoding="utf-8")


@pytest.mark.skipif(not workers.second_core_free(), reason="needs a second core")
def test_background_tasks_run_in_a_child_process_while_the_foreground_runs_here(tmp_path) -> None:
    marks = [tmp_path / "a", tmp_path / "b"]
    here = tmp_path / "here"
    run_beside([_write_pid(m) for m in marks], _write_pid(here))
    assert int(here.read_text()) == os.getpid()
    pids = {int(m.read_text()) for m in marks}
    assert len(pids) == 1 and os.getpid() not in pids


def test_without_a_second_core_everything_runs_here(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(workers, "second_core_free", lambda: False)
    mark = tmp_path / "a"
    run_beside([_write_pid(mark)], lambda: None)
    assert int(mark.read_text()) == os.getpid()


def test_a_failing_background_task_raises_its_error_here(tmp_path) -> None:
    calls = tmp_path / "calls"
    with pytest.raises(ValueError, match="could not be drawn"):
        run_beside([functools.partial(_failing, calls)], lambda: None)
    # the error surfaced in this process (where the task was run again after the child failed)
    assert str(os.getpid()) in calls.read_text().split()


@pytest.mark.skipif(not workers.second_core_free(), reason="needs a second core")
def test_a_failing_foreground_stops_and_reaps_the_child(tmp_path) -> None:
    child_pid = tmp_path / "child_pid"

    def fail_once_the_child_runs() -> None:
        deadline = time.monotonic() + 60
        while not child_pid.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        raise RuntimeError("foreground failed")

    with pytest.raises(RuntimeError, match="foreground failed"):
        run_beside([functools.partial(_slow, tmp_path)], fail_once_the_child_runs)
    pid = int(child_pid.read_text())
    assert pid != os.getpid()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # already reaped: stopped, not left running or as a zombie
    assert not (tmp_path / "late").exists()


def _smallest_recorded(path: Path) -> float:
    with Image.open(path) as image:
        image.load()
        return float(image.text[SMALLEST_TEXT_KEY])


@pytest.mark.parametrize("layout", ["constrained", None])
def test_the_png_records_the_smallest_text_drawn_mathtext_scripts_included(tmp_path, layout):
    from matplotlib.figure import Figure

    fig = new_figure((5.0, 4.0), layout="constrained") if layout else Figure((5.0, 4.0))
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], label="line")
    ax.set_ylabel("speed [m/s]", fontsize=11)
    ax.tick_params(labelsize=10)
    path = save_figure(fig, tmp_path / "plain.png")
    assert _smallest_recorded(path) == pytest.approx(10.0)
    ax.legend(fontsize=6.5)
    assert _smallest_recorded(save_figure(fig, tmp_path / "legend.png")) == pytest.approx(6.5)
    # an invisible or blank text is not drawn and does not count
    fig.legends.clear()
    ax.get_legend().set_visible(False)
    ax.set_title(" ", fontsize=4)
    assert _smallest_recorded(save_figure(fig, tmp_path / "hidden.png")) == pytest.approx(10.0)
    # a 10 pt "$E_R$" draws its R at 7 pt
    ax.set_xlabel("$E_R$ [V]", fontsize=10)
    assert smallest_text_points(fig) == pytest.approx(7.0)


def test_log_ticks_are_plain_numbers_or_short_powers_of_ten():
    assert [readable_number(v) for v in (1e-6, 3e-7, 0.05, 20.0, 1e5, 2.5e6, 0.0, -1e-6)] == [
        "1e-6",
        "3e-7",
        "0.05",
        "20",
        "1e+5",
        "2.5e+6",
        "0",
        "-1e-6",
    ]
    fig = new_figure((5.0, 4.0), layout="constrained")
    ax = fig.add_subplot()
    ax.semilogy([0, 1, 2], [1e-9, 1e-4, 10.0])
    readable_log_ticks(ax)
    fig.canvas.draw()
    labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
    assert labels and not [text for text in labels if "$" in text or "10^" in text], labels
    assert smallest_text_points(fig) >= 10.0  # no 7 pt mathtext exponent


def test_a_figure_too_fine_for_half_the_page_is_shown_across(tmp_path) -> None:
    from agvtrack.report.html import (
        CONTENT_WIDTH_PX,
        STYLE,
        Section,
        figure_text_px,
        shown_across,
        write_report,
    )

    assert f"max-width: {CONTENT_WIDTH_PX}px" in STYLE  # the width the rule assumes

    def saved(name: str, size: tuple[float, float], fontsize: float) -> Path:
        fig = new_figure(size, layout="constrained")
        ax = fig.add_subplot()
        ax.plot([0, 1], [0, 1])
        ax.tick_params(labelsize=fontsize)
        ax.set_xlabel("x [m]", fontsize=fontsize)
        ax.set_ylabel("y [m]", fontsize=fontsize)
        return save_figure(fig, tmp_path / name, dpi=100)

    small = saved("small.png", (5.0, 4.0), 10.0)  # 500 px: shown whole two per row
    tall = saved("tall.png", (14.0, 12.0), 10.0)  # 1400 px in 571: 10 pt reads 5.7 px
    assert figure_text_px(small, 570.8) == pytest.approx(10 * 100 / 72, rel=1e-3)
    assert figure_text_px(tall, 570.8) == pytest.approx(10 * 100 / 72 * 570.8 / 1400, rel=1e-2)
    assert not shown_across(small) and shown_across(tall)
    report = write_report(
        tmp_path / "report.html", "t", [Section("s", figures=[("small.png", ""), ("tall.png", "")])]
    )
    html = report.read_text()
    assert (
        "<figure><a href='small.png'>" in html
        and "<figure class='wide'><a href='tall.png'>" in html
    )
