"""OnlineTargetsDataset: augmented images, matrices and online targets of one draw; the same in worker processes."""

from __future__ import annotations

import numpy as np
import pytest

from tests.model._torch import import_torch

torch = import_torch()

import depthlabels as dl  # noqa: E402
from depthlabels.augment import BEVAugConfig, ImageAugConfig  # noqa: E402
from depthlabels.model import OnlineTargetsDataset, collate_targets  # noqa: E402
from depthlabels.model.dataset import read_image  # noqa: E402
from depthlabels.training import DatasetSource, OnlineTargets  # noqa: E402

POLICY = ImageAugConfig(final_dim=(64, 176), resize_lim=(0.1, 0.13), rot_lim=(-8.0, 8.0), rand_flip=True,
                        per_camera=True)
CONFIG = dl.DepthConfig(stride=8, num_bins=16)


@pytest.fixture(scope="module")
def source(synth_root):
    return DatasetSource.from_tables(synth_root, "v1.0-mini")


def test_items_are_the_augmented_sample(source):
    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=4)
    data = OnlineTargetsDataset(source, online)
    assert len(data) == len(source) == 20
    item = data[7]
    expect = online(source[7], 7, epoch=0)
    assert item["token"] == source[7].token
    assert item["images"].shape == (6, 3, 64, 176) and item["bins"].shape == (6, 8, 22)
    np.testing.assert_array_equal(item["bins"].numpy(), expect.targets.bins)
    np.testing.assert_allclose(item["lidar2img"].numpy(), expect.lidar2img, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(item["bev"].numpy(), expect.augmentation.bev.matrix, atol=1e-6)
    frames = expect.augmentation.frames
    assert any(f.flip for f in frames) and any(abs(f.rotate_deg) > 1 for f in frames)  # this draw has both
    for m, (cam, frame) in enumerate(zip(source[7].cameras, frames)):
        warped = frame.warp(read_image(cam.filename)).transpose(2, 0, 1).astype(np.float32) / 255.0
        np.testing.assert_allclose(item["images"][m].numpy(), warped, atol=1e-6)
    data.set_epoch(1)
    assert not np.array_equal(data[7]["lidar2img"].numpy(), item["lidar2img"].numpy())


def test_worker_processes_draw_the_same_augmentations(source):
    online = OnlineTargets(CONFIG, POLICY, BEVAugConfig.preset("bevdet"), seed=9)
    data = OnlineTargetsDataset(source, online, images=False)
    batches = {}
    for workers in (0, 2):
        loader = torch.utils.data.DataLoader(data, batch_size=4, num_workers=workers, collate_fn=collate_targets)
        batches[workers] = [b for _, b in zip(range(2), loader)]
    for a, b in zip(batches[0], batches[2]):
        assert a["token"] == b["token"] and "images" not in a
        assert torch.equal(a["bins"], b["bins"]) and torch.equal(a["lidar2img"], b["lidar2img"])


def test_lidar_kinds_read_the_points(synth_root, tmp_path):
    from depthlabels.data.synth import write_synthetic_dataset

    root = write_synthetic_dataset(tmp_path / "lidar", scenes=1, samples=2, seed=1, lidar=True, sweeps=0,
                                   results=False)
    source = DatasetSource.from_tables(root, "v1.0-mini")
    online = OnlineTargets(CONFIG, POLICY, targets=("objects", "lidar", "object-lidar"))
    item = OnlineTargetsDataset(source, online, images=False)[1]
    assert item["lidar_depth"].shape == item["depth"].shape and bool((item["lidar_depth"] > 0).any())
    with pytest.raises(dl.ConfigError, match="OnlineTargets"):
        OnlineTargetsDataset(source, CONFIG)
