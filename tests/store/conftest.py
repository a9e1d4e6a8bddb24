"""Fixtures of the store tests: a small synthetic dataroot (LiDAR files, no images) and a serial store."""

from __future__ import annotations

from pathlib import Path

import pytest

from depthlabels import DepthConfig

VERSION = "v1.0-mini"
#: The small configuration every store test uses: a 90x176 frame (900x1600 resized by 0.11 to 99x176, crop (0, 9)) at stride 8 → 12x22 cells.
CONFIG = DepthConfig(stride=8)
IMAGE_SIZE = (90, 176)
TARGETS = "objects,lidar,object-lidar"
#: 6 samples in 3 shards: every comparison between runs uses it (the row capacities follow the shards).
SHARD_SIZE = 2


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """2 scenes x 3 samples, LiDAR sweeps written (for the lidar targets), no images."""
    from depthlabels.data.synth import write_synthetic_dataset

    root = tmp_path_factory.mktemp("store-synth") / "dataroot"
    return write_synthetic_dataset(root, scenes=2, samples=3, seed=5, lidar=True, images=False, results=False,
                                   sweeps=0)


@pytest.fixture(scope="session")
def serial_store(synth_root: Path, tmp_path_factory) -> Path:
    """The reference store: a serial, uninterrupted run."""
    from depthlabels.precompute import precompute

    out = tmp_path_factory.mktemp("store-serial") / "serial.zarr"
    precompute(synth_root, VERSION, out, config=CONFIG, image_size=IMAGE_SIZE, targets=TARGETS, shard_size=SHARD_SIZE,
               workers=1)
    return out


def store_arrays(path: Path) -> dict:
    """Every array of a store, read in full (numpy)."""
    import zarr

    group = zarr.open_group(str(path), mode="r")
    return {name: arr[...] for name, arr in group.arrays()}


def assert_same_arrays(a: Path, b: Path) -> None:
    """Both stores hold the same arrays, bit for bit."""
    import numpy as np

    left, right = store_arrays(a), store_arrays(b)
    assert sorted(left) == sorted(right)
    for name in left:
        assert left[name].dtype == right[name].dtype, name
        assert left[name].shape == right[name].shape, name
        nan = left[name].dtype.kind == "f"  # unknown velocities are NaN
        assert np.array_equal(left[name], right[name], equal_nan=nan), name
