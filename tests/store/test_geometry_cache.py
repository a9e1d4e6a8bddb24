"""The reader's geometry cache: the same geometry as uncached reads, damage still caught, memory bounded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthlabels import StoreError, open_targets
from depthlabels.store import create_store
from tests.store._fake import make_spec
from tests.store.test_integrity import flip_bit, shard_file
from tests.store.test_layout import N, write_shards

FIELDS = ("token", "index", "timestamp", "lidar2img", "lidar2cam", "image_sizes", "store_aug", "lidar2ego",
          "ego2global", "boxes", "velocity", "labels", "names", "num_lidar_pts", "num_radar_pts", "visibility")


@pytest.fixture()
def full(tmp_path: Path):
    """A complete 5-sample store in shards of 5 (one shard holds every sample)."""
    spec = make_spec(shard_size=5)
    path = tmp_path / "t.zarr"
    create_store(path, spec, [f"tok{i}" for i in range(N)])
    write_shards(path, spec, (0,))
    return path


def assert_same_geometry(a, b) -> None:
    for field in FIELDS:
        x, y = getattr(a, field), getattr(b, field)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, field
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), field
        else:
            assert x == y, field


def test_cached_geometry_equals_uncached_reads(full):
    cached, uncached = open_targets(full), open_targets(full, geometry_cache=0)
    for i in [3, 0, 4, 1, 2, 3]:  # the first read decodes the shard, the others slice it
        assert_same_geometry(cached.geometry(i), uncached.geometry(i))
        assert_same_geometry(cached.geometry(i), cached._geometry(i, cached=False))
    assert cached._cache.nbytes > 0 and uncached._cache.nbytes == 0
    assert not cached.geometry(2).boxes.flags.writeable  # a caller cannot change the cache


def test_cache_stays_within_its_bound(full):
    store = open_targets(full)
    store.geometry(0)
    whole = store._cache.nbytes
    small = open_targets(full, geometry_cache=whole - 1)  # room for all but the last array decoded
    for i in range(N):
        assert_same_geometry(small.geometry(i), store.geometry(i))
    assert 0 < small._cache.nbytes <= whole - 1


@pytest.mark.parametrize("array", ["cameras", "lidar_pose", "sample_info", "boxes3d"])
def test_a_damaged_chunk_of_a_cached_shard_is_caught_on_its_first_read(full, array):
    file = shard_file(full, array, 0)
    flip_bit(file, 5)  # inside the first inner chunk: sample 0 (boxes3d: its first rows)
    store = open_targets(full)
    if array != "boxes3d":  # (the 5 samples' 20 box rows all lie in the damaged inner chunk)
        store.geometry(3)  # decodes the shard; sample 0's chunk fails verification and is left out
        assert store._cache.get((array, 0)) is not None
    for _ in range(2):  # the first read of it raises, and so does every later one
        with pytest.raises(StoreError) as err:
            store.geometry(0)
        msg = str(err.value)
        assert str(full) in msg and "'tok0' (index 0)" in msg and f"array {array!r}" in msg
    assert store._cache.get((array, 0)).bad == {0}
    assert 0 in store.verify()


def test_verify_reads_the_files_not_the_cache(full):
    store = open_targets(full)
    for i in range(N):
        store.geometry(i)
    flip_bit(shard_file(full, "cameras", 0), 5)  # after the shard was cached
    store.geometry(0)  # served from the verified copy (documented)
    damaged = store.verify()
    assert 0 in damaged and any("cameras" in p for p in damaged[0])
