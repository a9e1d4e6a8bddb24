"""augment: PETR's and BEVDet's sampling reproduced draw for draw; BEV augmentation leaves image-space targets alone."""

from __future__ import annotations

import numpy as np
import pytest

import depthlabels as dl
from depthlabels.augment import BEVAugConfig, BEVTransform, ImageAugConfig, sample_rng
from depthlabels.frame import CameraFrame
from depthlabels.testing import camera_rig, random_boxes, surface_points

SOURCE = (900, 1600)


def petr_reference(rng, conf, H, W, training):
    """PETR's ResizeCropFlipImage._sample_augmentation, transcribed (global np.random → ``rng``)."""
    fH, fW = conf["final_dim"]
    if training:
        resize = rng.uniform(*conf["resize_lim"])
        resize_dims = (int(W * resize), int(H * resize))
        newW, newH = resize_dims
        crop_h = int((1 - rng.uniform(*conf["bot_pct_lim"])) * newH) - fH
        crop_w = int(rng.uniform(0, max(0, newW - fW)))
        flip = False
        if conf["rand_flip"] and rng.choice([0, 1]):
            flip = True
        rotate = rng.uniform(*conf["rot_lim"])
    else:
        resize = max(fH / H, fW / W)
        resize_dims = (int(W * resize), int(H * resize))
        newW, newH = resize_dims
        crop_h = int((1 - np.mean(conf["bot_pct_lim"])) * newH) - fH
        crop_w = int(max(0, newW - fW) / 2)
        flip, rotate = False, 0
    return resize, resize_dims, (crop_w, crop_h, crop_w + fW, crop_h + fH), flip, rotate


def bevdet_reference(rng, conf, H, W, training):
    """BEVDet's PrepareImageInputs.sample_augmentation, transcribed."""
    fH, fW = conf["input_size"]
    resize = float(fW) / float(W)
    if training:
        resize += rng.uniform(*conf["resize"])
        resize_dims = (int(W * resize), int(H * resize))
        newW, newH = resize_dims
        crop_h = int((1 - rng.uniform(*conf["crop_h"])) * newH) - fH
        crop_w = int(rng.uniform(0, max(0, newW - fW)))
        flip = conf["flip"] and rng.choice([0, 1])
        rotate = rng.uniform(*conf["rot"])
    else:
        resize += conf["resize_test"]
        resize_dims = (int(W * resize), int(H * resize))
        newW, newH = resize_dims
        crop_h = int((1 - np.mean(conf["crop_h"])) * newH) - fH
        crop_w = int(max(0, newW - fW) / 2)
        flip, rotate = False, 0
    return resize, resize_dims, (crop_w, crop_h, crop_w + fW, crop_h + fH), bool(flip), rotate


def _as_reference(frame: CameraFrame):
    (h, w), (fh, fw) = frame.resized_size, frame.size
    x0, y0 = frame.crop
    return frame.resize, (w, h), (x0, y0, x0 + fw, y0 + fh), frame.flip, frame.rotate_deg


PETR_CONF = {"resize_lim": (0.47, 0.625), "final_dim": (320, 800), "bot_pct_lim": (0.0, 0.1),
             "rot_lim": (-3.0, 3.0), "H": 900, "W": 1600, "rand_flip": True}
BEVDET_CONF = {"input_size": (256, 704), "resize": (-0.06, 0.11), "rot": (-5.4, 5.4), "flip": True,
               "crop_h": (0.0, 0.05), "resize_test": 0.04}


@pytest.mark.parametrize("training", [True, False])
def test_petr_sampling_draw_for_draw(training):
    ours = ImageAugConfig(final_dim=(320, 800), resize_lim=(0.47, 0.625), bot_pct_lim=(0.0, 0.1),
                          rot_lim=(-3.0, 3.0), rand_flip=True)
    mine, theirs = np.random.RandomState(7), np.random.RandomState(7)
    flips = set()
    for _ in range(50):
        frame = ours.sample(SOURCE, mine, train=training)
        ref = petr_reference(theirs, PETR_CONF, *SOURCE, training)
        assert _as_reference(frame) == ref  # bit for bit: the same formulas on the same draws
        flips.add(frame.flip)
    assert flips == ({False, True} if training else {False})
    if not training:  # 900x1600 → resize 0.5 → 450x800; cut the bottom 5 % (mean of bot_pct_lim), keep 320 rows
        assert frame.resize == 0.5 and frame.crop == (0, int(0.95 * 450) - 320) and frame.resized_size == (450, 800)


@pytest.mark.parametrize("training", [True, False])
def test_bevdet_sampling_per_camera_draw_for_draw(training):
    ours = ImageAugConfig(final_dim=(256, 704), resize_lim=(-0.06, 0.11), bot_pct_lim=(0.0, 0.05),
                          rot_lim=(-5.4, 5.4), rand_flip=True, resize_mode="offset", resize_test=0.04,
                          per_camera=True)
    mine, theirs = np.random.RandomState(3), np.random.RandomState(3)
    for _ in range(10):
        frames = ours.sample_cameras([SOURCE] * 6, mine, train=training)
        refs = [bevdet_reference(theirs, BEVDET_CONF, *SOURCE, training) for _ in range(6)]
        for frame, ref in zip(frames, refs):
            assert _as_reference(frame) == ref  # bit for bit: the same formulas on the same draws
        assert len({f.crop for f in frames}) > (1 if training else 0)


def test_petr_draws_once_per_sample_and_presets_are_the_anchors():
    frames = ImageAugConfig.preset("petr").sample_cameras([SOURCE] * 6, sample_rng(0, 0))
    assert len(set(frames)) == 1 and frames[0].size == (320, 800)
    assert 0.47 <= frames[0].resize <= 0.625
    bevdet = ImageAugConfig.preset("bevdet")
    assert bevdet.per_camera and bevdet.final_dim == (256, 704) and bevdet.rot_lim == (-5.4, 5.4)
    assert ImageAugConfig.from_dict(bevdet.to_dict()) == bevdet
    with pytest.raises(dl.ConfigError, match="preset"):
        ImageAugConfig.preset("nope")
    with pytest.raises(dl.ConfigError, match="low <= high"):
        ImageAugConfig(final_dim=(256, 704), resize_lim=(0.5, 0.4))
    with pytest.raises(dl.ConfigError, match="rng"):
        ImageAugConfig.preset("petr").sample(SOURCE)


def test_sample_rng_is_reproducible_per_sample():
    policy = ImageAugConfig.preset("bevdet")
    a = policy.sample_cameras([SOURCE] * 6, sample_rng(5, 17, epoch=2))
    b = policy.sample_cameras([SOURCE] * 6, sample_rng(5, 17, epoch=2))
    c = policy.sample_cameras([SOURCE] * 6, sample_rng(5, 18, epoch=2))
    assert a == b and a != c


def test_sample_streams_are_uniform_and_independent():
    """SplitMix64 streams: draws in [0, 1) with the moments of a uniform, no two streams of one seed
    alike (neighbouring indices, epochs and seeds), and choice reaching every element equally."""
    streams = [sample_rng(1, i, e) for e in range(3) for i in range(2000)]
    draws = np.array([[rng.random() for _ in range(8)] for rng in streams])
    assert draws.min() >= 0.0 and draws.max() < 1.0
    assert abs(draws.mean() - 0.5) < 0.005 and abs(draws.var() - 1 / 12) < 0.003
    firsts = draws[:, 0]
    assert len(np.unique(firsts)) == len(firsts)  # every (epoch, index) its own stream
    assert abs(np.corrcoef(firsts[:-1], firsts[1:])[0, 1]) < 0.03  # neighbouring indices unrelated
    assert abs(np.corrcoef(draws[:, 0], draws[:, 1])[0, 1]) < 0.03  # successive draws unrelated
    assert sample_rng(1, 5).random() != sample_rng(2, 5).random()
    picks = np.bincount([sample_rng(0, i).choice([0, 1, 2]) for i in range(6000)], minlength=3)
    assert picks.min() > 1850  # ~2000 each
    rng = sample_rng(3, 4)
    assert all(-2.0 <= rng.uniform(-2.0, 3.0) <= 3.0 for _ in range(1000))
    with pytest.raises(IndexError):
        rng.choice([])


# -- BEV augmentation ---------------------------------------------------------------------------
TRANSFORMS = [BEVTransform(17.0, 1.04, False, False), BEVTransform(-12.0, 0.96, True, False),
              BEVTransform(5.0, 1.0, False, True), BEVTransform(-20.0, 1.05, True, True)]


@pytest.mark.parametrize("bev", TRANSFORMS)
def test_bev_transform_moves_box_corners_with_its_matrix(bev):
    boxes = random_boxes(np.random.default_rng(1), 20)
    moved = dl.box_corners(bev.apply_boxes(boxes))  # (N, 8, 3)
    expect = dl.box_corners(boxes) @ bev.matrix.T
    for got, want in zip(moved, expect):  # same corner set (a flip reorders the corners)
        distances = np.linalg.norm(got[:, None] - want[None], axis=2)
        assert distances.min(axis=1).max() < 1e-9


@pytest.mark.parametrize("bev", TRANSFORMS)
def test_image_space_targets_are_invariant_under_bev_augmentation(bev):
    """Boxes and points moved by the BEV transform, cameras by its inverse: every pixel target stays."""
    lidar2img, _, _ = camera_rig(SOURCE)
    boxes, _ = dl.testing.demo_boxes(seed=2)
    points = surface_points(boxes, seed=2)
    config = dl.DepthConfig(stride=16)
    kinds = ("objects", "lidar", "object-lidar")
    before = dl.object_depth_targets(boxes, lidar2img, SOURCE, config, points=points, targets=kinds)
    after = dl.object_depth_targets(bev.apply_boxes(boxes), bev.apply_lidar2img(lidar2img), SOURCE, config,
                                    points=bev.apply_points(points), targets=kinds)
    assert before.fg.mean() > 0.02
    np.testing.assert_array_equal(after.valid, before.valid)
    np.testing.assert_allclose(after.boxes2d[before.valid], before.boxes2d[before.valid], atol=1e-6)
    np.testing.assert_array_equal(after.owner, before.owner)
    np.testing.assert_allclose(after.depth, before.depth, rtol=1e-6)
    np.testing.assert_array_equal(after.bins, before.bins)
    np.testing.assert_allclose(after.lidar_depth, before.lidar_depth, rtol=1e-5)
    np.testing.assert_allclose(after.object_lidar_depth, before.object_lidar_depth, rtol=1e-5)


def test_bev_sampling_and_test_mode():
    policy = BEVAugConfig.preset("bevdet")
    draws = [policy.sample(sample_rng(0, i)) for i in range(200)]
    assert all(-22.5 <= t.rotate_deg <= 22.5 and 0.95 <= t.scale <= 1.05 for t in draws)
    assert 60 < sum(t.flip_dx for t in draws) < 140 and 60 < sum(t.flip_dy for t in draws) < 140
    assert policy.sample(train=False) == BEVTransform()
    np.testing.assert_allclose(BEVTransform().matrix, np.eye(3))
    assert not any(t.flip_dx or t.flip_dy for t in (BEVAugConfig.preset("petr").sample(sample_rng(0, i))
                                                    for i in range(20)))
    with pytest.raises(dl.ConfigError, match="flip_dx_ratio"):
        BEVAugConfig(flip_dx_ratio=1.5)
