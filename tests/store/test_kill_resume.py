"""A precompute run killed with SIGKILL and rerun gives the arrays of an uninterrupted run.

Real kills of a real ``depthlabels precompute`` process (and, with --workers 2, of its whole
process group): once after some samples are done (polling the ``done`` chunks), and at random
moments of a run (start-up and store creation included).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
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
            "--targets", "objects,lidar", "--block-size", "1", "--quiet", *extra]


def start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=60)


def done_count(out: Path) -> int:
    chunks = out / "done" / "c"
    return len([p for p in chunks.iterdir() if not p.name.endswith(".partial")]) if chunks.is_dir() else 0


def finish(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr


@pytest.fixture(scope="module")
def reference(kill_root: Path, tmp_path_factory) -> tuple[Path, float]:
    out = tmp_path_factory.mktemp("kill-ref") / "ref.zarr"
    t0 = time.perf_counter()
    finish(command(kill_root, out))
    return out, time.perf_counter() - t0


def kill_after_some_done(cmd: list[str], out: Path, at_least: int) -> int:
    proc = start(cmd)
    deadline = time.monotonic() + 120
    while done_count(out) < at_least and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    kill_group(proc)
    return done_count(out)


def test_kill_after_some_samples_then_resume(kill_root, reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "a.zarr"
    done = kill_after_some_done(command(kill_root, out), out, 3)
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


def test_kills_at_random_moments_then_resume(kill_root, reference, tmp_path):
    ref, seconds = reference
    rng = np.random.default_rng(0)
    out = tmp_path / "r.zarr"
    history = []
    for _ in range(3):
        proc = start(command(kill_root, out))
        time.sleep(float(rng.uniform(0.0, seconds)))
        kill_group(proc)
        history.append(done_count(out))
    finish(command(kill_root, out))
    assert_same_arrays(ref, out)
    assert history == sorted(history)  # done flags are never lost
