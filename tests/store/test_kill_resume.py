"""Real runs of ``depthlabels precompute`` killed, raced and repaired.

* SIGKILL of a run (and, with --workers 2, of its whole process group), once after some
  shards are done and at random moments: a rerun gives the arrays of an uninterrupted run.
* SIGKILL or SIGTERM of the parent only: no worker process outlives it by 2 s (local pool
  and a Dask LocalCluster).
* Two runs started 0-50 ms apart: exactly one proceeds, the other exits 2 naming the holder;
  ``--overwrite`` during a run exits 2 and leaves the run's store intact.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from tests.store.conftest import VERSION, assert_same_arrays

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]
N_SAMPLES = 16


@pytest.fixture(scope="module")
def kill_root(tmp_path_factory) -> Path:
    from depthlabels.data.synth import write_synthetic_dataset

    root = tmp_path_factory.mktemp("kill") / "dataroot"
    return write_synthetic_dataset(root, scenes=2, samples=N_SAMPLES // 2, seed=11, lidar=True, results=False,
                                   sweeps=0)


def command(root: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-c", "from depthlabels.cli.main import main; main()", "precompute", "--dataroot", str(root),
            "--version", VERSION, "--split", "all", "--out", str(out), "--stride", "8", "--image-size", "90x176",
            "--targets", "objects,lidar", "--shard-size", "1", "--quiet", *extra]


def start(cmd: list[str], **kwargs) -> subprocess.Popen:
    kwargs.setdefault("stdout", subprocess.DEVNULL)
    kwargs.setdefault("stderr", subprocess.DEVNULL)
    return subprocess.Popen(cmd, cwd=REPO, start_new_session=True, **kwargs)


def kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=60)


def done_count(out: Path) -> int:
    chunks = out / "done" / "c"
    return len([p for p in chunks.iterdir() if ".partial" not in p.name]) if chunks.is_dir() else 0


def finish(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr


@pytest.fixture(scope="module")
def reference(kill_root: Path, tmp_path_factory) -> tuple[Path, float]:
    out = tmp_path_factory.mktemp("kill-ref") / "ref.zarr"
    t0 = time.perf_counter()
    finish(command(kill_root, out, "--workers", "1"))
    return out, time.perf_counter() - t0


def kill_after_some_done(cmd: list[str], out: Path, at_least: int) -> int:
    proc = start(cmd)
    deadline = time.monotonic() + 300
    while done_count(out) < at_least and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    kill_group(proc)
    return done_count(out)


def test_kill_after_some_samples_then_resume(kill_root, reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "a.zarr"
    done = kill_after_some_done(command(kill_root, out, "--workers", "1"), out, 3)
    assert 3 <= done < N_SAMPLES, done  # really interrupted mid-run
    finish(command(kill_root, out))
    assert_same_arrays(ref, out)


def test_kill_two_workers_then_resume(kill_root, reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "w.zarr"
    done = kill_after_some_done(command(kill_root, out, "--workers", "2"), out, 2)
    assert 2 <= done < N_SAMPLES, done
    finish(command(kill_root, out, "--workers", "2"))
    assert_same_arrays(ref, out)


@pytest.mark.parametrize("workers", ["1", "2"])
def test_kills_of_the_group_at_random_moments_then_resume(kill_root, reference, tmp_path, workers):
    ref, seconds = reference
    rng = np.random.default_rng(int(workers))
    out = tmp_path / "r.zarr"
    history = []
    for _ in range(3):
        proc = start(command(kill_root, out, "--workers", workers))
        time.sleep(float(rng.uniform(0.0, seconds)))
        kill_group(proc)
        history.append(done_count(out))
    finish(command(kill_root, out, "--workers", workers))
    assert_same_arrays(ref, out)  # every array, bit for bit
    assert history == sorted(history)  # done flags are never lost


def _descendants_after(proc: subprocess.Popen, count: int, timeout: float = 300) -> list[psutil.Process]:
    """The process's descendants once at least ``count`` exist."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            kids = psutil.Process(proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            kids = []
        if len(kids) >= count:
            return kids
        assert proc.poll() is None, "the run ended before its workers started"
        time.sleep(0.05)
    raise AssertionError("the workers never started")


def _alive(processes: list[psutil.Process]) -> list[int]:
    out = []
    for p in processes:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p.pid)
        except psutil.NoSuchProcess:
            pass
    return out


def _assert_gone_within_2_s(workers, message):
    """Two seconds after their parent died, none of ``workers`` runs (any left are killed, then failed)."""
    time.sleep(2.0)
    try:
        assert _alive(workers) == [], message
    finally:
        for p in workers:
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_die_with_their_parent(kill_root, tmp_path, sig):
    proc = start(command(kill_root, tmp_path / "p.zarr", "--workers", "2"))
    workers = _descendants_after(proc, 2)
    time.sleep(0.5)  # let them get to work
    os.kill(proc.pid, sig)  # the parent only, not its group
    proc.wait(timeout=60)
    _assert_gone_within_2_s(workers, "workers outlived their parent")


_DASK_DRIVER = """
import sys, distributed
from depthlabels import DepthConfig
from depthlabels.precompute import precompute
if __name__ == "__main__":
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        precompute(sys.argv[1], sys.argv[2], sys.argv[3], config=DepthConfig(stride=8), image_size=(90, 176),
                   targets="objects,lidar", shard_size=1, dask_scheduler=c.scheduler_address)
"""


def test_local_cluster_workers_die_with_their_parent(kill_root, tmp_path):
    out = tmp_path / "d.zarr"
    proc = start([sys.executable, "-c", _DASK_DRIVER, str(kill_root), VERSION, str(out)])
    workers = _descendants_after(proc, 3)  # the two worker processes (and a resource tracker)
    deadline = time.monotonic() + 300
    while done_count(out) < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    _assert_gone_within_2_s(workers, "Dask workers outlived the driver")


def test_two_runs_started_together_exactly_one_proceeds(kill_root, reference, tmp_path):
    ref, _ = reference
    for k, delay_ms in enumerate((0, 10, 25, 50)):
        out = tmp_path / f"race{k}.zarr"
        first = start(command(kill_root, out, "--workers", "1"), stderr=subprocess.PIPE, text=True)
        time.sleep(delay_ms / 1000)
        second = start(command(kill_root, out, "--workers", "1"), stderr=subprocess.PIPE, text=True)
        codes, errors = [], []
        for proc in (first, second):
            _, err = proc.communicate(timeout=600)
            codes.append(proc.returncode)
            errors.append(err)
        assert sorted(codes) == [0, 2], (delay_ms, codes, errors)
        loser = errors[codes.index(2)]
        assert "holds the writer lock" in loser and "pid " in loser and "Traceback" not in loser, loser
        assert_same_arrays(ref, out)
        assert not out.with_name(out.name + ".lock").exists()


def test_overwrite_during_a_run_exits_2(kill_root, reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "o.zarr"
    run = start(command(kill_root, out, "--workers", "1"))
    lock = out.with_name(out.name + ".lock")
    deadline = time.monotonic() + 300
    while not lock.exists() and time.monotonic() < deadline:
        time.sleep(0.005)
    other = subprocess.run(command(kill_root, out, "--preset", "monodetr", "--overwrite"), cwd=REPO,
                           capture_output=True, text=True, timeout=600)
    assert other.returncode == 2 and "holds the writer lock" in other.stderr, other.stderr
    assert run.wait(timeout=600) == 0
    assert_same_arrays(ref, out)


def test_a_stale_lock_is_broken_and_interrupted_overwrite_leftovers_cleaned(kill_root, reference, tmp_path):
    import json
    import socket

    ref, _ = reference
    out = tmp_path / "s.zarr"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    out.with_name(out.name + ".lock").write_text(json.dumps({"pid": int(dead.stdout), "host": socket.gethostname(),
                                                             "started": time.time()}))
    leftover = out.with_name(out.name + ".deleting-0badf00d")
    (leftover / "depth").mkdir(parents=True)
    proc = subprocess.run(command(kill_root, out, "--workers", "1"), cwd=REPO, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0 and "stale lock" in proc.stderr, proc.stderr
    assert not leftover.exists()
    assert_same_arrays(ref, out)
