"""TinyCrossDTR / TinyBackbone: output grids match the targets' grid, shapes, gradients to every parameter."""

from __future__ import annotations

import numpy as np
import pytest

from tests.model._torch import import_torch

torch = import_torch()

from depthlabels.config import DepthConfig  # noqa: E402
from depthlabels.testing import camera_rig, demo_boxes  # noqa: E402
from depthlabels.errors import ConfigError  # noqa: E402
from depthlabels.geometry import apply_image_aug, aug_resize  # noqa: E402
from depthlabels.model import DDNLoss, TinyBackbone, TinyCrossDTR  # noqa: E402
from depthlabels.targets import object_depth_targets  # noqa: E402


@pytest.mark.parametrize("stride", [2, 8, 16])
def test_backbone_grid_is_the_config_grid(stride):
    net = TinyBackbone(8, stride, num_groups=4)
    for size in ((45, 83), (64, 176), (17, 16)):
        out = net(torch.zeros(2, 3, *size))
        h, w, _, _ = DepthConfig(stride=stride).output_shape(size)
        assert out.shape == (2, 8, h, w)


def test_backbone_rejects_odd_stride():
    with pytest.raises(ConfigError, match="power of two"):
        TinyBackbone(8, 6, num_groups=4)


@pytest.fixture(scope="module")
def scene():
    size = (45, 83)  # odd sizes on purpose
    lidar2img, _, _ = camera_rig((900, 1600))
    lidar2img = apply_image_aug(lidar2img, aug_resize(size[1] / 1600, size[0] / 900))
    return size, lidar2img


def test_forward_shapes_and_training_step(scene):
    size, lidar2img = scene
    config = DepthConfig(stride=8, num_bins=12)
    torch.manual_seed(0)
    model = TinyCrossDTR(config, num_classes=4, embed_dims=16, num_queries=7, num_layers=2, num_heads=2,
                         ffn_dims=32, num_groups=4)
    images = torch.rand(2, 6, 3, *size)
    cams = torch.as_tensor(np.stack([lidar2img] * 2), dtype=torch.float32)
    out = model(images, cams)
    h, w, _, _ = config.output_shape(size)
    assert out["depth"].logits.shape == (12, 13, h, w)
    assert out["depth"].embed.shape == (2, 6, 16, -(-h // 2), -(-w // 2))
    assert out["cls_logits"].shape == (2, 2, 7, 4) and out["box_preds"].shape == (2, 2, 7, 10)
    centres = out["box_preds"][..., [0, 1, 4]]
    lo, hi = torch.tensor([-61.2, -61.2, -10.0]), torch.tensor([61.2, 61.2, 10.0])
    assert torch.all((centres >= lo) & (centres <= hi))

    # the targets of the same cameras fit the depth logits; one step reaches every parameter
    t = object_depth_targets(demo_boxes()[0], lidar2img, size, config)
    bins = torch.from_numpy(np.stack([t.bins] * 2))
    fg = torch.from_numpy(np.stack([t.fg] * 2))
    loss = DDNLoss()(out["depth"].logits, bins, fg)
    loss = loss + out["cls_logits"].square().mean() + out["box_preds"].square().mean()
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert missing == []


def test_rejects_mismatched_inputs(scene):
    size, lidar2img = scene
    model = TinyCrossDTR(DepthConfig(stride=8, num_bins=4), embed_dims=8, num_queries=3, num_heads=2, num_groups=4)
    with pytest.raises(ConfigError, match="lidar2img"):
        model(torch.rand(1, 6, 3, *size), torch.zeros(1, 5, 4, 4))
    with pytest.raises(ConfigError, match="output_size"):
        TinyCrossDTR(DepthConfig(output_size=(4, 8)))
