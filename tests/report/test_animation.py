"""``agvtrack animate``: frames, sizes and the drawn pose checked against the simulated state."""

from __future__ import annotations

import math
import shutil
import subprocess

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image
from typer.testing import CliRunner

from agvtrack.cli import app
from agvtrack.control.kanayama import KanayamaController
from agvtrack.control.pid import PIDController
from agvtrack.errors import ConfigError
from agvtrack.io import write_npz
from agvtrack.report.animation import (
    Scene,
    VehicleShape,
    frame_indices,
    load_runs,
    write_animation,
)
from agvtrack.sim import simulate
from agvtrack.trajectory import Circle
from agvtrack.vehicle import Vehicle

runner = CliRunner()


@pytest.fixture(scope="module")
def run_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("animate")
    vehicle = Vehicle()
    reference = Circle(duration=2.0)
    runs = {
        "pid": simulate(vehicle, PIDController.default("paper"), reference, voltage_limit=24.0),
        "kanayama": simulate(vehicle, KanayamaController(vehicle.params), reference),
    }
    for name, result in runs.items():
        (root / name).mkdir()
        result.save(root / name / "result.npz")
    # a reproduce-like folder: several controllers under timeseries/, plus other NPZ kinds
    (root / "both" / "timeseries").mkdir(parents=True)
    for name, result in runs.items():
        result.save(root / "both" / "timeseries" / f"{name}.npz")
    write_npz(root / "both" / "teacher_data.npz", {"t": np.zeros(3)}, kind="teacher_data")
    return root, runs


@pytest.mark.slow
def test_gif_has_the_expected_frames_and_size(run_dirs, tmp_path) -> None:
    root, runs = run_dirs
    out = tmp_path / "run.gif"
    result = runner.invoke(app, ["animate", str(root / "pid"), "--out", str(out), "--every", "20"])
    assert result.exit_code == 0, result.output
    samples = runs["pid"].t.size  # 201: frames at samples 0, 20, ..., 200
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == len(range(0, samples, 20)) == 11
        assert gif.size == (4 * 80, round(4.4 * 80))  # one 4-inch panel + title band, 80 dpi
    # an existing file is not replaced without --force
    again = runner.invoke(app, ["animate", str(root / "pid"), "--out", str(out)])
    assert again.exit_code == 2 and "--force" in again.output


@pytest.mark.slow
def test_two_runs_side_by_side_from_one_reproduce_folder(run_dirs, tmp_path) -> None:
    root, _ = run_dirs
    runs = load_runs([root / "both"])
    assert list(runs) == ["kanayama", "pid"]  # teacher_data.npz is not a run
    out = tmp_path / "both.gif"
    result = runner.invoke(
        app,
        [
            "animate",
            str(root / "both"),
            "--controllers",
            "pid,kanayama",
            "--out",
            str(out),
            "--every",
            "50",
            "--fps",
            "5",
        ],
    )
    assert result.exit_code == 0, result.output
    with Image.open(out) as gif:
        assert gif.n_frames == 5 and gif.size == (2 * 4 * 80, round(4.4 * 80))
        assert gif.info["duration"] == pytest.approx(1000 / 5, abs=10)  # 5 fps
    labels = list(load_runs([root / "pid", root / "kanayama"]))
    assert labels == ["pid", "kanayama"]


def test_drawn_vehicle_pose_matches_the_state(run_dirs) -> None:
    _, runs = run_dirs
    shape = VehicleShape()
    scene = Scene({"pid": runs["pid"]}, shape)
    run = runs["pid"]
    k = 137
    scene.draw(k)
    x, y, theta = run.state[0, k, :3]
    rotation = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    expected = shape.body() @ rotation.T + [x, y]
    drawn = scene.bodies["pid"].get_xy()
    np.testing.assert_allclose(drawn[: len(expected)], expected, atol=1e-12)
    # wheels: centred at ±L on the axle through P0 = (x, y), perpendicular to the heading
    right, left = (p.get_xy()[:4].mean(axis=0) for p in scene.wheels["pid"])
    np.testing.assert_allclose((right + left) / 2, [x, y], atol=1e-12)
    normal = np.array([-math.sin(theta), math.cos(theta)])
    np.testing.assert_allclose(left - right, 2 * shape.half_track * normal, atol=1e-12)
    target = scene.targets["pid"].get_xydata()[0]
    np.testing.assert_allclose(target, [run.reference.x[k], run.reference.y[k]])
    np.testing.assert_array_equal(scene.trails["pid"].get_xdata(), run.state[0, : k + 1, 0])


def test_gif_frame_shows_the_reference_point_where_the_state_says(run_dirs, tmp_path) -> None:
    root, runs = run_dirs
    out = tmp_path / "ref.gif"
    result = runner.invoke(app, ["animate", str(root / "pid"), "--out", str(out), "--every", "40"])
    assert result.exit_code == 0, result.output
    frame, k = 4, 160  # the fifth frame shows sample 160
    scene = Scene({"pid": runs["pid"]})
    scene.draw(k)
    scene.fig.canvas.draw()
    ax = scene.fig.axes[0]
    run = runs["pid"]
    px, py = ax.transData.transform((run.reference.x[k], run.reference.y[k]))
    with Image.open(out) as gif:
        gif.seek(frame)
        rgb = np.asarray(gif.convert("RGB"), dtype=int)
    red = (rgb[..., 0] > 200) & (rgb[..., 1] < 70) & (rgb[..., 2] < 70)
    rows, cols = np.nonzero(red)
    assert rows.size > 10
    height = rgb.shape[0]
    assert np.mean(cols) == pytest.approx(px, abs=2.0)
    assert np.mean(rows) == pytest.approx(height - py, abs=2.0)


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="mp4 needs ffmpeg on the PATH")
def test_mp4_with_ffmpeg(run_dirs, tmp_path) -> None:
    root, _ = run_dirs
    out = tmp_path / "run.mp4"
    result = runner.invoke(app, ["animate", str(root / "pid"), "--out", str(out), "--every", "25"])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[4:8] == b"ftyp"
    if shutil.which("ffprobe"):
        probe = subprocess.run(
            [
                "ffprobe",
                "-v",
                "error",
                "-count_frames",
                "-select_streams",
                "v:0",
                "-show_entries",
                "stream=nb_read_frames,width,height",
                "-of",
                "csv=p=0",
                str(out),
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        width, height, frames = (int(v) for v in probe.stdout.strip().split(","))
        assert (width, height, frames) == (320, 352, 9)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["/no/such/run"], "RUN_DIR"),
        (["{root}/both/teacher_data.npz"], "RUN_DIR"),
        (["{root}/pid", "--out", "{tmp}/x.avi"], "--out"),
        (["{root}/pid", "--fps", "0"], "--fps"),  # the command checks its flags first
        (["{root}/pid", "--every", "0"], "--every"),
        (["{root}/pid", "--member", "3"], "member"),
        (["{root}/both", "--controllers", "pid,fopid"], "controllers"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(run_dirs, tmp_path, args, field) -> None:
    root, _ = run_dirs
    argv = [a.format(root=root, tmp=tmp_path) for a in args]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "never.gif")]
    result = runner.invoke(app, ["animate", *argv])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {field}:"), result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "never.gif").exists()


@given(st.integers(1, 5000), st.integers(1, 600))
def test_frame_indices_cover_the_run_in_steps_of_every(samples: int, every: int) -> None:
    frames = frame_indices(samples, every)
    assert frames[0] == 0 and frames[-1] == samples - 1
    steps = np.diff(frames)
    assert np.all(steps >= 1) and np.all(steps <= every)
    assert np.all(steps[:-1] == every)
    assert frames.size == len(range(0, samples, every)) + (1 if (samples - 1) % every else 0)


@given(st.one_of(st.floats(max_value=0.0), st.just(math.nan), st.just(math.inf), st.booleans()))
def test_frame_rate_must_be_a_finite_positive_number(run_dirs, fps) -> None:
    root, runs = run_dirs
    out = root / "never.gif"
    with pytest.raises(ConfigError, match="^fps: got"):
        write_animation({"pid": runs["pid"]}, out, fps=fps)
    assert not out.exists()


@pytest.mark.parametrize(("suffix", "held"), [(".gif", 11 + 2), (".mp4", 2)])
def test_frames_above_the_memory_limit_are_refused_before_drawing(
    run_dirs, tmp_path, suffix, held
) -> None:
    # 11 frames of 320×352 px (--every 20 at 80 dpi): the GIF writer holds all of them, 4
    # bytes per pixel, beside the canvas and its copy; ffmpeg one at a time
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        pytest.skip("ffmpeg is not installed")
    root, _ = run_dirs
    out = tmp_path / f"big{suffix}"
    needed = held * 320 * 352 * 4
    argv = ["animate", str(root / "pid"), "--every", "20", "--out", str(out)]
    result = runner.invoke(app, argv, env={"AGVTRACK_MEMORY_LIMIT": str(needed - 1)})
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --dpi: got 80"), result.output
    assert "11 frames of 320×352 px" in lines[0] and "above the memory limit" in lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []
    if suffix == ".gif":  # exactly the estimate fits
        result = runner.invoke(app, argv, env={"AGVTRACK_MEMORY_LIMIT": str(needed)})
        assert result.exit_code == 0, result.output
        with Image.open(out) as gif:
            assert (gif.n_frames, gif.size) == (11, (320, 352))


def test_a_huge_gif_is_refused_at_once_under_the_default_limit(run_dirs, tmp_path) -> None:
    # 201 frames of 4000×4400 px at --dpi 1000: 14 GB held by the GIF writer
    root, _ = run_dirs
    out = tmp_path / "huge.gif"
    argv = ["animate", str(root / "pid"), "--every", "1", "--dpi", "1000", "--out", str(out)]
    result = runner.invoke(app, argv, env={"AGVTRACK_MEMORY_LIMIT": "4G"})
    assert result.exit_code == 2, result.output
    assert result.output.startswith("error: --dpi: got 1000") and "201 frames" in result.output
    assert not out.exists()


@pytest.mark.slow
def test_each_run_stages_its_frames_under_a_name_of_its_own(run_dirs, tmp_path, monkeypatch):
    import os

    from agvtrack.report import animation

    root, runs = run_dirs
    staged: list[str] = []
    real = os.replace

    def recording(src, dst):  # noqa: ANN001, ANN202
        staged.append(os.path.basename(src))
        return real(src, dst)

    monkeypatch.setattr(animation.os, "replace", recording)
    for _ in range(2):
        write_animation({"pid": runs["pid"]}, tmp_path / "run.gif", every=100)
    assert len(staged) == 2 and staged[0] != staged[1]
    assert all(name.startswith(".run.") and name.endswith(".partial.gif") for name in staged)
    assert str(os.getpid()) in staged[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif"]  # nothing staged is left
