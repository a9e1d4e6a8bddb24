"""DepthTargetsDataset: images and lidar2img in the store's camera frame, targets from the store."""

from __future__ import annotations

from pathlib import Path

import os

import numpy as np
import pytest

from tests.model._torch import import_torch

torch = import_torch()

from depthlabels.data.nuscenes import NuScenesTables  # noqa: E402
from depthlabels.data.samples import load_sample  # noqa: E402
from depthlabels.errors import DatasetError, StoreError  # noqa: E402
from depthlabels.geometry import apply_image_aug, aug_resize  # noqa: E402
from depthlabels.model import DepthTargetsDataset, collate_targets  # noqa: E402
from depthlabels.frame import CameraFrame  # noqa: E402
from depthlabels.store import open_targets  # noqa: E402
from depthlabels.targets import object_depth_targets  # noqa: E402

from .conftest import CONFIG, IMAGE_SIZE  # noqa: E402


@pytest.fixture(scope="module")
def dataset(synth_root, small_store):
    return DepthTargetsDataset(synth_root, small_store)


def test_items(dataset, small_store):
    store = open_targets(small_store)
    assert len(dataset) == len(store) == 20
    item = dataset[3]
    h, w, _, _ = CONFIG.output_shape(IMAGE_SIZE)
    assert item["token"] == store.sample_tokens[3]
    assert item["images"].shape == (6, 3, *IMAGE_SIZE) and item["images"].dtype == torch.float32
    assert 0.0 <= float(item["images"].min()) and float(item["images"].max()) <= 1.0
    assert item["lidar2img"].shape == (6, 4, 4) and item["lidar2img"].dtype == torch.float32
    assert item["bins"].shape == (6, h, w) and item["bins"].dtype == torch.int64
    assert item["fg"].dtype == torch.bool and item["depth"].dtype == torch.float32
    stored = store[item["token"]]
    np.testing.assert_array_equal(item["bins"].numpy(), stored["bins"])
    np.testing.assert_array_equal(item["fg"].numpy(), stored["depth"] > 0)
    assert bool(item["fg"].any())
    batch = collate_targets([dataset[0], dataset[1]])
    assert batch["images"].shape == (2, 6, 3, *IMAGE_SIZE) and batch["token"] == list(store.sample_tokens[:2])


def test_lidar2img_is_the_targets_frame(dataset, synth_root):
    """Targets remade from the item's lidar2img and the sample's boxes equal the stored ones."""
    tables = NuScenesTables(synth_root, "v1.0-mini")
    for index in (0, 11):
        item = dataset[index]
        sample = load_sample(tables, item["token"], cameras=dataset.store.cameras)
        gt = sample.gt
        remade = object_depth_targets(gt.boxes, item["lidar2img"].double().numpy(), IMAGE_SIZE, CONFIG,
                                      labels=gt.detection_name, num_points=gt.num_points, visibility=gt.visibility)
        assert (remade.bins == item["bins"].numpy()).mean() > 0.999  # float32 matrices: a rare edge cell may differ
        plan = CameraFrame.fit(sample.cameras[0].image_size, IMAGE_SIZE)
        np.testing.assert_allclose(item["lidar2img"].numpy(), apply_image_aug(sample.lidar2img, plan.matrix),
                                   rtol=1e-6, atol=1e-4)


def test_images_follow_the_matrix(dataset):
    """The synthetic background's horizon (source row edge v = H0 / 2) lands where lidar2img's frame puts it."""
    item = dataset[0]
    plan = CameraFrame.fit((900, 1600), IMAGE_SIZE)
    expect = plan.matrix[1, 1] * 450.0 + plan.matrix[1, 2]  # 46.5
    gray = item["images"][:, 1].numpy()  # (N, H, W) green channel: the background is gray
    profile = np.median(gray.reshape(6, IMAGE_SIZE[0], -1), axis=(0, 2))  # median over cameras and columns
    edge = int(np.argmax(np.abs(np.diff(profile)))) + 1  # first row below the jump
    assert abs(edge - expect) <= 1.0, (edge, expect)


def test_resize_to_a_network_size(synth_root, tmp_path):
    """A store in the source frame, read at a smaller input size: matrices scale with the images."""
    from depthlabels.precompute import precompute

    out = tmp_path / "source.zarr"
    config = CONFIG.replace(stride=32)
    tables = NuScenesTables(synth_root, "v1.0-mini")
    token = tables.sample_tokens()[0]
    precompute(synth_root, "v1.0-mini", out, config=config, split=[tables.scene_of_sample(token)["name"]])
    data = DepthTargetsDataset(synth_root, out, image_size=(90, 160), sample_tokens=[token])
    item = data[0]
    assert item["images"].shape == (6, 3, 90, 160) and item["bins"].shape == (6, 29, 50)
    sample = load_sample(tables, token, cameras=data.store.cameras)
    np.testing.assert_allclose(item["lidar2img"].numpy(), apply_image_aug(sample.lidar2img, aug_resize(0.1, 0.1)),
                               rtol=1e-6, atol=1e-4)


def test_errors(synth_root, small_store, tmp_path):
    with pytest.raises(StoreError, match="no-such-token"):
        DepthTargetsDataset(synth_root, small_store, sample_tokens=["no-such-token"])
    data = DepthTargetsDataset(synth_root, small_store)
    sample = load_sample(data.tables, data.tokens[0], cameras=data.store.cameras)
    missing = sample.cameras[2].filename
    backup = tmp_path / "backup.jpg"
    backup.write_bytes(Path(missing).read_bytes())
    try:
        os.remove(missing)
        with pytest.raises(DatasetError, match="cannot read"):
            data[0]
    finally:
        with open(missing, "wb") as f:
            f.write(backup.read_bytes())
