"""Damaged stores: every read raises StoreError naming store, sample and array; verify lists the damage."""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from depthlabels import StoreError, open_targets
from depthlabels.store import WriterLock, create_store, lock_path
from tests.store._fake import make_spec
from tests.store.test_layout import N, write_shards


@pytest.fixture()
def full(tmp_path: Path):
    """A complete 5-sample store (shards of 2)."""
    spec = make_spec()
    tokens = [f"tok{i}" for i in range(N)]
    path = tmp_path / "t.zarr"
    create_store(path, spec, tokens)
    return path, spec, tokens, write_shards(path, spec, (0, 1, 2))


def shard_file(path: Path, array: str, shard: int) -> Path:
    files = [p for p in (path / array / "c" / str(shard)).rglob("*") if p.is_file()] if array != "done" else []
    return files[0] if files else path / array / "c" / str(shard)


def flip_bit(file: Path, at: int) -> None:
    data = bytearray(file.read_bytes())
    data[at] ^= 0x10
    file.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", ["delete", "truncate", "flip-chunk", "flip-index", "empty"])
@pytest.mark.parametrize(("array", "read"), [("depth", "maps"), ("bins", "maps"), ("boxes3d", "geometry"),
                                             ("boxes2d", "boxes"), ("cameras", "geometry"), ("sample_info", "boxes"),
                                             ("lidar_pose", "geometry"),
                                             ("points", "lidar_points"), ("points_box", "lidar_points")])
def test_damaged_shard_raises_naming_store_sample_and_array(full, damage, array, read):
    path, _, tokens, _ = full
    file = shard_file(path, array, 1)  # samples 2 and 3
    if damage == "delete":
        file.unlink()
    elif damage == "truncate":
        file.write_bytes(file.read_bytes()[:-7])
    elif damage == "flip-chunk":
        flip_bit(file, 5)  # inside the first inner chunk (sample 2 for per-sample arrays)
    elif damage == "flip-index":
        flip_bit(file, file.stat().st_size - 10)
    else:
        file.write_bytes(b"")
    store = open_targets(path)
    reader = {"maps": store.__getitem__, "geometry": store.geometry, "boxes": store.boxes,
              "lidar_points": store.lidar_points}[read]
    with pytest.raises(StoreError) as err:
        reader(2)
    msg = str(err.value)
    assert str(path) in msg and "'tok2' (index 2)" in msg and f"array {array!r}" in msg and "repair" in msg
    for i in (0, 1, 4):  # other shards are untouched
        reader(i)
    damaged = store.verify()
    assert 2 in damaged and set(damaged) <= {2, 3}
    assert any(array in p for p in damaged[2])


def test_a_zero_byte_or_garbage_done_chunk_means_not_done(full):
    path, spec, tokens, _ = full
    (path / "done" / "c" / "1").write_bytes(b"")
    store = open_targets(path)
    assert store.done.tolist() == [True, True, False, False, True]
    with pytest.raises(StoreError, match="not done"):
        store[2]
    (path / "done" / "c" / "0").write_bytes(b"\x01\x07garb")
    assert open_targets(path).done.tolist() == [False, False, False, False, True]
    state = create_store(path, spec, tokens)
    assert state.resumed and state.todo_shards.tolist() == [0, 1]


@pytest.mark.parametrize("damage", ["delete", "truncate", "flip"])
def test_a_damaged_token_chunk_is_refused_then_rewritten_on_resume(full, damage):
    path, spec, tokens, _ = full
    file = path / "sample_token" / "c" / "0"
    if damage == "delete":
        file.unlink()
    elif damage == "truncate":
        file.write_bytes(file.read_bytes()[:-3])
    else:
        flip_bit(file, 9)
    with pytest.raises(StoreError, match="array 'sample_token'"):
        open_targets(path)
    state = create_store(path, spec, tokens)  # same spec and sample count: the tokens are rewritten
    assert state.resumed and state.todo_shards.tolist() == []
    assert open_targets(path).sample_tokens == tuple(tokens)


def test_resume_redoes_the_shards_of_damaged_samples(full):
    path, spec, tokens, _ = full
    flip_bit(shard_file(path, "depth", 2), 3)
    state = create_store(path, spec, tokens)
    assert sorted(state.damaged) == [4] and state.todo_shards.tolist() == [2]
    assert open_targets(path).done.tolist() == [True, True, True, True, False]  # cleared until redone


# -- the writer lock ---------------------------------------------------------------------------
def test_lock_is_exclusive_and_released(tmp_path):
    store = tmp_path / "s.zarr"
    with WriterLock(store) as lock:
        holder = json.loads(lock_path(store).read_text())
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        assert abs(holder["started"] - time.time()) < 60
        with pytest.raises(StoreError) as err:
            WriterLock(store).acquire()
        msg = str(err.value)
        assert f"pid {os.getpid()}" in msg and "--force-unlock" in msg and str(store) in msg
        assert lock.held
    assert not lock_path(store).exists()


def test_stale_lock_of_a_dead_process_is_broken_with_a_note(tmp_path, caplog):
    import subprocess
    import sys

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    store = tmp_path / "s.zarr"
    lock_path(store).write_text(json.dumps({"pid": int(dead.stdout), "host": socket.gethostname(), "started": 1.0}))
    with caplog.at_level("WARNING"), WriterLock(store):
        assert json.loads(lock_path(store).read_text())["pid"] == os.getpid()
    assert "stale lock" in caplog.text and dead.stdout.strip() in caplog.text


def test_lock_of_another_host_is_refused_unless_forced(tmp_path, caplog):
    store = tmp_path / "s.zarr"
    lock_path(store).write_text(json.dumps({"pid": 1, "host": "elsewhere.example", "started": 1.0}))
    with pytest.raises(StoreError, match="host 'elsewhere.example'.*another host"):
        WriterLock(store).acquire()
    with caplog.at_level("WARNING"), WriterLock(store, force_unlock=True):
        assert json.loads(lock_path(store).read_text())["pid"] == os.getpid()
    assert "--force-unlock" in caplog.text


def test_a_missing_array_is_refused_and_overwrite_rebuilds(full):
    path, spec, tokens, _ = full
    import shutil

    shutil.rmtree(path / "boxes2d")
    with pytest.raises(StoreError, match="array 'boxes2d' is missing"):
        open_targets(path)
    with pytest.raises(StoreError, match="array 'boxes2d' is missing.*--overwrite"):
        create_store(path, spec, tokens)
    state = create_store(path, spec, tokens, overwrite=True)
    assert not state.resumed and open_targets(path).done.sum() == 0
