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


def test_decoder_defaults_read_the_boxes_the_model_encodes(scene):
    """Wired together with defaults, ``decode_outputs`` gets the sizes the model's box code means.

    The box head is made to emit one known box (a 4.5 m long, 1.9 m wide car at yaw 0.3) for every
    query; decoding with ``decode_outputs``' defaults must give l = 4.5, w = 1.9 (not swapped), and
    the same boxes as the model's own ``decode_box_preds``.
    """
    from depthlabels import decode_outputs
    from depthlabels.model import BOX_CODE, decode_box_preds

    size, lidar2img = scene
    torch.manual_seed(0)
    model = TinyCrossDTR(DepthConfig(stride=8, num_bins=4), num_classes=10, embed_dims=8, num_queries=5,
                         num_heads=2, num_groups=4)
    length, width, height, yaw, velocity = 4.5, 1.9, 1.6, 0.3, (1.0, -0.5)
    code = {"log_l": np.log(length), "log_w": np.log(width), "log_h": np.log(height),
            "sin_yaw": np.sin(yaw), "cos_yaw": np.cos(yaw), "vx": velocity[0], "vy": velocity[1]}
    last = model.reg_branch[-1]
    with torch.no_grad():
        last.weight[[BOX_CODE.index(k) for k in code]] = 0.0
        for name, value in code.items():
            last.bias[BOX_CODE.index(name)] = float(value)
    images = torch.rand(1, 6, 3, *size)
    with torch.no_grad():
        out = model(images, torch.as_tensor(lidar2img[None], dtype=torch.float32))
    preds = out["box_preds"][-1, 0].double()
    ours, our_velocity = decode_box_preds(preds)
    assert torch.allclose(ours[:, 3:], torch.tensor([length, width, height, yaw], dtype=torch.float64))
    decoded = decode_outputs(out["cls_logits"][-1, 0].double().numpy(), preds.numpy(), post_center_range=None)
    assert decoded.boxes.shape == (5 * 10, 7)  # every (query, class) pair; centres compared as a set
    np.testing.assert_allclose(decoded.boxes[:, 3:], np.tile([length, width, height, yaw], (50, 1)), atol=1e-9)
    np.testing.assert_allclose(np.unique(decoded.boxes[:, :3].round(9), axis=0),
                               np.unique(ours[:, :3].numpy().round(9), axis=0))
    np.testing.assert_allclose(decoded.velocity, np.tile(velocity, (50, 1)), atol=1e-12)
    np.testing.assert_allclose(our_velocity.numpy(), np.tile(velocity, (5, 1)), atol=1e-12)
