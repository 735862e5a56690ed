"""A robustness study on a local dask cluster (127.0.0.1) that loses its workers or scheduler.

The study must stop with one clear message within the timeout (not wait forever), keep every
chunk that finished, and a rerun must resume from those chunks and give the same bits as an
uninterrupted in-process study.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from agvtrack.errors import DistributedError
from agvtrack.experiments import robustness
from agvtrack.experiments.robustness import ChunkCache, robustness_study
from agvtrack.metrics import SUMMARY_KEYS
from agvtrack.trajectory import Circle

if TYPE_CHECKING:
    from dask import distributed


@pytest.fixture(autouse=True, scope="module")
def _dask_extra() -> None:
    """Every test here needs dask.distributed (the extra ``agvtrack[dask]``): skipped without
    it, imported when the first test runs rather than when the suite is collected."""
    pytest.importorskip("dask.distributed")


STUDY = {
    "controllers": {"pid": "pid", "kanayama": "kanayama"},
    "reference": Circle(duration=2.0),
    "samples": 6,
    "seed": 5,
    "chunk_size": 2,
}
CHUNKS = 2 * 3


def _cluster() -> distributed.LocalCluster:
    from dask import distributed

    return distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )


def _assert_same(a, b) -> None:
    for label in a.controllers:
        for key in SUMMARY_KEYS:
            np.testing.assert_array_equal(a.metrics[label][key], b.metrics[label][key])
        np.testing.assert_array_equal(a.diverged[label], b.diverged[label])


def _resume_counts(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = robustness.run_chunk

    def counting(task):  # noqa: ANN001, ANN202
        calls.append(task.start)
        return real(task)

    monkeypatch.setattr(robustness, "run_chunk", counting)
    return calls


@pytest.mark.slow
def test_lost_workers_stop_the_study_with_a_message_and_a_rerun_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dask import distributed

    cache = tmp_path / "chunks"
    with _cluster() as cluster, distributed.Client(cluster, timeout=5) as client:

        lost_at: list[float] = []

        def lose_cluster_after_two(done: int, total: int) -> None:
            if done == 2:
                lost_at.append(time.monotonic())
                cluster.scale(0)  # every worker leaves; the tasks wait for one that never comes

        with pytest.raises(DistributedError) as info:
            robustness_study(
                **STUDY,
                client=client,
                progress=lose_cluster_after_two,
                cache_dir=cache,
                worker_timeout=1.0,
            )
        waited = time.monotonic() - lost_at[0]  # from the loss: not the cluster's start-up
    message = str(info.value)
    assert message.startswith("all dask workers lost: no progress for 1 s"), message
    assert "\n" not in message
    assert "run the same command again to resume" in message
    assert waited < 20.0  # stopped on the 1 s timeout, not after dask's own minutes
    kept = ChunkCache(cache).count()
    assert 2 <= kept < CHUNKS

    calls = _resume_counts(monkeypatch)
    resumed = robustness_study(**STUDY, cache_dir=cache)
    assert len(calls) == CHUNKS - kept  # only the chunks that had not finished were run
    monkeypatch.undo()
    _assert_same(robustness_study(**STUDY), resumed)


def test_a_changed_study_does_not_reuse_the_chunks_of_another(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cache = tmp_path / "chunks"
    robustness_study(**STUDY, cache_dir=cache)
    assert ChunkCache(cache).count() == CHUNKS
    calls = _resume_counts(monkeypatch)
    robustness_study(**(STUDY | {"seed": 6}), cache_dir=cache)
    assert len(calls) == CHUNKS


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_for(predicate, seconds: float) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_a_killed_scheduler_gives_one_line_and_the_rerun_resumes(tmp_path: Path) -> None:
    """End to end: scheduler and worker are processes on 127.0.0.1; the scheduler is killed."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = os.environ | {"PYTHONPATH": os.pathsep.join(sys.path)}
    run = [sys.executable, "-c"]
    scheduler = subprocess.Popen(
        [
            *run,
            f"from distributed.cli.dask_scheduler import main; main(['--host', '127.0.0.1', "
            f"'--port', '{port}', '--no-dashboard'])",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = subprocess.Popen(
        [
            *run,
            f"from distributed.cli.dask_worker import main; main(['{address}', "
            "'--nthreads', '1', '--no-nanny', '--no-dashboard'])",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    out = tmp_path / "study"
    chunks = tmp_path / ".study.chunks"
    args = ["--controllers", "pid,kanayama", "--samples", "8", "--chunk-size", "1"]
    args += ["--duration", "2", "--out", str(out)]
    command = [sys.executable, "-m", "agvtrack.cli", "robustness", *args]
    try:
        study = subprocess.Popen(
            [*command, "--scheduler", address, "--worker-timeout", "2"],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert _wait_for(lambda: len(list(chunks.glob("chunk-*.npz"))) >= 2, 600), (
            study.kill() or study.communicate()
        )
        scheduler.kill()
        start = time.monotonic()
        stdout, stderr = study.communicate(timeout=60)
        waited = time.monotonic() - start
    finally:
        for process in (scheduler, worker):
            process.kill()
            process.wait()
    progress_line = re.compile(r"^\d\d:\d\d:\d\d robustness: ")  # off a terminal
    lines = [line for line in stderr.splitlines() if line.strip() and not progress_line.match(line)]
    assert study.returncode == 2, stderr
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: lost the dask scheduler"), lines[0]
    assert "run the same command again to resume" in lines[0]
    assert waited < 30.0
    assert "FAILED.txt" in {p.name for p in (tmp_path / "study.failed").iterdir()}
    kept = len(list(chunks.glob("chunk-*.npz")))
    assert 2 <= kept < 16

    rerun = subprocess.run(command, env=env, capture_output=True, text=True, timeout=1800)
    assert rerun.returncode == 0, rerun.stderr
    assert (out / "robustness.json").is_file()
    assert not chunks.exists()  # the kept chunks are removed once the study is complete
    assert not (tmp_path / "study.failed").exists()
