"""CameraFrame: the plan from sizes, the matrix, lidar2img and the image warp agree."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import depthlabels as dl
from depthlabels.frame import CameraFrame
from depthlabels.geometry import aug_crop, aug_hflip, aug_resize, aug_rotate, compose_aug
from depthlabels.testing import camera_rig

SOURCE = (900, 1600)


def test_fit_is_petrs_test_crop():
    frame = CameraFrame.fit(SOURCE, (512, 1408))
    assert frame.resize == pytest.approx(0.88) and frame.resized_size == (792, 1408) and frame.crop == (0, 280)
    assert np.allclose(frame.matrix, [[0.88, 0, 0], [0, 0.88, -280], [0, 0, 1]])
    small = CameraFrame.fit(SOURCE, (90, 176))  # resize max(0.1, 0.11) → 99x176, keep the bottom 90 rows
    assert small.resize == pytest.approx(0.11) and small.crop == (0, 9) and small.resized_size == (99, 176)
    identity = CameraFrame.fit(SOURCE, SOURCE)
    assert identity == CameraFrame.identity(SOURCE)
    assert identity.crop == (0, 0) and np.allclose(identity.matrix, np.eye(3))


@settings(max_examples=200, deadline=None)
@given(st.integers(10, 3000), st.integers(10, 3000), st.integers(1, 3000), st.integers(1, 3000))
def test_fit_covers_and_crops_bottom_centre(h0, w0, h, w):
    frame = CameraFrame.fit((h0, w0), (h, w))
    new_h, new_w = frame.resized_size
    assert new_h >= h and new_w >= w
    assert min(new_h - h0 * frame.resize, new_w - w0 * frame.resize) <= 1e-5  # one side fits exactly
    x0, y0 = frame.crop
    assert y0 + h == new_h  # bottom rows kept
    assert 0 <= x0 and abs((new_w - w - x0) - x0) <= 1  # centred columns
    corner = frame.matrix @ np.array([w0, h0, 1.0])
    assert np.allclose(corner[:2], [w0 * frame.resize - x0, h0 * frame.resize - y0])


def test_matrix_is_the_steps_composed_by_hand():
    """resize → crop → flip → rotate about the output centre, each step a hand-written map."""
    frame = CameraFrame(SOURCE, (256, 704), resize=0.47, crop=(31.0, 150.0), flip=True, rotate_deg=5.0)
    h, w = frame.size
    by_hand = compose_aug(aug_resize(0.47), aug_crop(31.0, 150.0), aug_hflip(w), aug_rotate(5.0, (w / 2, h / 2)))
    np.testing.assert_allclose(frame.matrix, by_hand, atol=1e-12)
    # a point by the steps themselves, written out: resized, shifted, mirrored, rotated about the centre
    u, v = 0.47 * 812.0 - 31.0, 0.47 * 377.0 - 150.0
    u = w - u
    a = np.radians(5.0)
    du, dv = u - w / 2, v - h / 2
    expect = [w / 2 + np.cos(a) * du + np.sin(a) * dv, h / 2 - np.sin(a) * du + np.cos(a) * dv]
    np.testing.assert_allclose((frame.matrix @ [812.0, 377.0, 1.0])[:2], expect, atol=1e-9)


def _dot_image(size, uv, sigma):
    """float32 image (H, W): a Gaussian dot of ``sigma`` px about pixel-edge coordinates ``uv``."""
    rows, cols = np.mgrid[0:size[0], 0:size[1]] + 0.5
    return np.exp(-((cols - uv[0]) ** 2 + (rows - uv[1]) ** 2) / (2 * sigma**2)).astype(np.float32)


def _centroid(image):
    rows, cols = np.mgrid[0:image.shape[0], 0:image.shape[1]] + 0.5
    mass = image.sum()
    assert mass > 0, "the dot left the image"
    return np.array([(image * cols).sum() / mass, (image * rows).sum() / mass])


FRAMES = {
    "resize": CameraFrame(SOURCE, (450, 800), resize=0.5),
    "fit": CameraFrame.fit(SOURCE, (256, 704)),
    "crop": CameraFrame(SOURCE, (300, 500), resize=0.61, crop=(137, 201)),
    "fractional crop": CameraFrame(SOURCE, (300, 500), resize=0.6134, crop=(137.4, 201.7)),
    "flip": CameraFrame(SOURCE, (256, 704), resize=0.47, crop=(31, 150), flip=True),
    "rotate": CameraFrame(SOURCE, (256, 704), resize=0.47, crop=(31, 150), rotate_deg=-5.4),
    "flip + rotate": CameraFrame(SOURCE, (256, 704), resize=0.4723, crop=(30.5, 150), flip=True, rotate_deg=5.4),
    "upscale": CameraFrame((90, 160), (200, 300), resize=2.3, crop=(20, 3), flip=True, rotate_deg=10.0),
}


@pytest.mark.parametrize("name", list(FRAMES))
def test_painted_dot_lands_where_the_matrix_projects_it(name):
    """A LiDAR point, projected with the frame's lidar2img, hits the centre of the dot painted at its
    source pixel and warped with the frame."""
    frame = FRAMES[name]
    h0, w0 = frame.source_size
    lidar2img, _, _ = camera_rig(frame.source_size, focal=0.8 * w0, yaws_deg=[0.0])
    rng = np.random.default_rng(len(name))
    sigma = 2.0 * max(1.0, 1.0 / frame.resize)  # >= 2 pixels in the source and in the output
    checked = 0
    while checked < 4:
        point = np.array([[rng.uniform(8.0, 30.0), rng.uniform(-4.0, 4.0), rng.uniform(-1.5, 1.0)]])
        u0, v0, _ = (a[0, 0] for a in dl.project(lidar2img, point))
        u, v, d = (a[0, 0] for a in dl.project(frame.apply(lidar2img), point))
        inside = 5 * sigma < u0 < w0 - 5 * sigma and 5 * sigma < v0 < h0 - 5 * sigma
        margin = 5 * sigma * frame.resize
        if not (inside and margin < u < frame.size[1] - margin and margin < v < frame.size[0] - margin):
            continue
        warped = frame.warp(_dot_image(frame.source_size, (u0, v0), sigma))
        assert warped.shape == frame.size
        np.testing.assert_allclose(_centroid(warped), [u, v], atol=0.05, err_msg=f"{name}: {frame}")
        checked += 1


def test_warp_keeps_channels_dtype_and_pads_with_zeros():
    image = np.full((*SOURCE, 3), 200, np.uint8)
    frame = CameraFrame(SOURCE, (300, 500), resize=0.25, crop=(-50, -20), flip=True)  # 225x400, crop outside
    out = frame.warp(image)
    assert out.shape == (300, 500, 3) and out.dtype == np.uint8
    # source rows 0..224 and columns 0..399 land at rows 20..244, columns 500-(50..449) = 51..450
    assert np.all(out[20:245, 51:450] == 200)
    assert np.all(out[:20] == 0) and np.all(out[245:] == 0) and np.all(out[:, :50] == 0) and np.all(out[:, 451:] == 0)


def test_apply_is_a4_times_lidar2img_and_keeps_depth():
    frame = FRAMES["flip + rotate"]
    lidar2img, _, _ = camera_rig(SOURCE)
    out = frame.apply(lidar2img)
    assert out.shape == lidar2img.shape
    np.testing.assert_allclose(out[:, :3, :], np.einsum("ij,mjk->mik", frame.matrix, lidar2img[:, :3, :]))
    np.testing.assert_array_equal(out[:, 2:], lidar2img[:, 2:])  # the depth row stays


def test_rescaled_is_the_frame_then_a_resize():
    frame = CameraFrame.fit(SOURCE, (512, 1408)).rescaled((256, 704))
    np.testing.assert_allclose(frame.matrix, aug_resize(0.5) @ CameraFrame.fit(SOURCE, (512, 1408)).matrix)
    assert frame.size == (256, 704) and frame.resized_size == (396, 704)
    with pytest.raises(dl.ConfigError, match="aspect ratio"):
        CameraFrame.fit(SOURCE, (512, 1408)).rescaled((256, 256))


def test_record_round_trip_and_errors():
    frame = FRAMES["flip + rotate"]
    assert CameraFrame.from_dict(frame.to_dict()) == frame
    old = {"source_size": [900, 1600], "size": [90, 176], "resize": 0.11, "resized_size": [99, 176], "crop": [0, 9]}
    assert CameraFrame.from_dict(old) == CameraFrame.fit(SOURCE, (90, 176))  # a store written before flips
    with pytest.raises(dl.ConfigError, match="source_size"):
        CameraFrame.from_dict({"size": [1, 1]})
    with pytest.raises(dl.ConfigError, match="resize"):
        CameraFrame(SOURCE, SOURCE, resize=0.0)
    with pytest.raises(dl.ConfigError, match="size"):
        CameraFrame(SOURCE, (0, 10))
    with pytest.raises(dl.ConfigError, match="900x1600"):
        FRAMES["crop"].warp(np.zeros((10, 10), np.uint8))
