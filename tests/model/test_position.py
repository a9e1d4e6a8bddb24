"""PETR's 3D position embedding against a slow obvious reference; its encoder and the query embedding."""

from __future__ import annotations

import numpy as np
import pytest

from tests.model._torch import import_torch

torch = import_torch()

from depthlabels.testing import camera_rig  # noqa: E402
from depthlabels.errors import ConfigError  # noqa: E402
from depthlabels.geometry import apply_image_aug, aug_resize, project  # noqa: E402
from depthlabels.model import PositionEncoder3D, inverse_sigmoid, pos2posemb3d, position_embedding_3d  # noqa: E402
from depthlabels.model.position import frustum_depths  # noqa: E402

RANGE = (-61.2, -61.2, -10.0, 61.2, 61.2, 10.0)


def reference(lidar2img, image_size, feat_size, depth_num, depth_start, prange, lid):
    """Loop over cameras, cells and depths: (u·d, v·d, d, 1) through inv(lidar2img), normalized."""
    b, n = lidar2img.shape[:2]
    h, w = feat_size
    img_h, img_w = image_size
    depth_max = prange[3]
    if lid:
        size = (depth_max - depth_start) / (depth_num * (1 + depth_num))
        depths = [depth_start + size * k * (k + 1) for k in range(depth_num)]
    else:
        depths = [depth_start + (depth_max - depth_start) / depth_num * k for k in range(depth_num)]
    coords = np.zeros((b, n, 3 * depth_num, h, w))
    outside = np.zeros((b, n, h, w), dtype=bool)
    for i in range(b):
        for j in range(n):
            inv = np.linalg.inv(lidar2img[i, j])
            for y in range(h):
                for x in range(w):
                    u, v = x * img_w / w, y * img_h / h
                    bad = 0
                    for k, d in enumerate(depths):
                        p = inv @ np.array([u * max(d, 1e-5), v * max(d, 1e-5), d, 1.0])
                        for a in range(3):
                            value = (p[a] - prange[a]) / (prange[a + 3] - prange[a])
                            coords[i, j, 3 * k + a, y, x] = value
                            bad += value < 0 or value > 1
                    outside[i, j, y, x] = bad > depth_num * 0.5
    return coords, outside


@pytest.fixture(scope="module")
def cameras():
    lidar2img, _, _ = camera_rig((900, 1600))
    small = apply_image_aug(lidar2img, aug_resize(88 / 1600, 50 / 900))  # 50 x 88 images
    return np.stack([small[:3], small[3:]])  # (B=2, N=3, 4, 4)


@pytest.mark.parametrize("lid", [True, False])
@pytest.mark.parametrize("prange", [RANGE, (-20.0, -20.0, -1.0, 20.0, 20.0, 1.0)])
def test_matches_reference(cameras, lid, prange):
    coords, outside = position_embedding_3d(torch.as_tensor(cameras), (50, 88), (4, 7), depth_num=5,
                                            position_range=prange, lid=lid)
    ref_coords, ref_outside = reference(cameras, (50, 88), (4, 7), 5, 1.0, prange, lid)
    assert coords.shape == (2, 3, 15, 4, 7) and coords.dtype == torch.float64
    np.testing.assert_allclose(coords.numpy(), ref_coords, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(outside.numpy(), ref_outside)
    if prange != RANGE:  # a flat range: the rays of the top and bottom rows leave it
        assert outside.any() and not outside.all()


def test_points_project_back_to_their_pixels(cameras):
    coords, _ = position_embedding_3d(torch.as_tensor(cameras, dtype=torch.float32), (50, 88), (5, 11), depth_num=4,
                                      position_range=RANGE)
    assert coords.dtype == torch.float32
    lo, hi = np.array(RANGE[:3]), np.array(RANGE[3:])
    xyz = coords.double().numpy().reshape(2, 3, 4, 3, 5, 11)  # (B, N, D, xyz, H, W)
    depths = frustum_depths(4, 1.0, 61.2).numpy()
    cam = 1
    points = xyz[1, cam].transpose(0, 2, 3, 1).reshape(-1, 3) * (hi - lo) + lo
    u, v, d = project(cameras[1, cam], points)
    grid_v, grid_u = np.meshgrid(np.arange(5) * 50 / 5, np.arange(11) * 88 / 11, indexing="ij")
    np.testing.assert_allclose(d.reshape(4, 5, 11), np.broadcast_to(depths[:, None, None], (4, 5, 11)), rtol=1e-4)
    np.testing.assert_allclose(u.reshape(4, 5, 11), np.broadcast_to(grid_u, (4, 5, 11)), atol=2e-3)
    np.testing.assert_allclose(v.reshape(4, 5, 11), np.broadcast_to(grid_v, (4, 5, 11)), atol=2e-3)


def test_depth_samples():
    lid = frustum_depths(64, 1.0, 61.2).numpy()
    assert lid[0] == 1.0 and lid[-1] < 61.2 and np.all(np.diff(np.diff(lid)) > 0)  # linearly increasing steps
    size = (61.2 - 1.0) / (64 * 65)
    assert lid[10] == pytest.approx(1.0 + size * 10 * 11)
    ud = frustum_depths(4, 2.0, 10.0, lid=False).numpy()
    np.testing.assert_allclose(ud, [2.0, 4.0, 6.0, 8.0])


def test_three_by_four_matrices(cameras):
    full, _ = position_embedding_3d(torch.as_tensor(cameras), (50, 88), (3, 5), depth_num=3)
    cut, _ = position_embedding_3d(torch.as_tensor(cameras[:, :, :3]), (50, 88), (3, 5), depth_num=3)
    torch.testing.assert_close(full, cut)


def test_bad_inputs(cameras):
    with pytest.raises(ConfigError, match="lidar2img"):
        position_embedding_3d(torch.zeros(2, 3, 3, 3), (50, 88), (3, 5))
    with pytest.raises(ConfigError, match="position_range"):
        position_embedding_3d(torch.as_tensor(cameras), (50, 88), (3, 5), position_range=(0, 0, 0, 1, 1))
    with pytest.raises(ConfigError, match="image_size"):
        position_embedding_3d(torch.as_tensor(cameras), (0, 88), (3, 5))


def test_encoder_shape_and_gradients(cameras):
    torch.manual_seed(0)
    enc = PositionEncoder3D(embed_dims=8, depth_num=6)
    pos, outside = enc(torch.as_tensor(cameras, dtype=torch.float32), (50, 88), (7, 11))
    assert pos.shape == (2, 3, 8, 7, 11) and pos.dtype == torch.float32 and outside.shape == (2, 3, 7, 11)
    assert enc.encoder[0].in_channels == 18
    pos.square().mean().backward()
    assert all(p.grad is not None and torch.any(p.grad != 0) for p in enc.parameters())


def test_inverse_sigmoid():
    x = torch.tensor([0.5, 0.25, 0.0, 1.0, -3.0])
    got = inverse_sigmoid(x)
    torch.testing.assert_close(got[:2], torch.tensor([0.0, float(np.log(1 / 3))]))
    assert float(got[2]) == pytest.approx(np.log(1e-5)) and float(got[3]) == pytest.approx(-np.log(1e-5))
    assert float(got[4]) == float(got[2])
    torch.testing.assert_close(torch.sigmoid(inverse_sigmoid(torch.tensor([0.1, 0.9]))), torch.tensor([0.1, 0.9]))


def test_pos2posemb3d():
    pos = torch.tensor([[0.0, 0.0, 0.0], [0.25, 0.5, 0.125]])
    emb = pos2posemb3d(pos, num_pos_feats=4)
    assert emb.shape == (2, 12)
    torch.testing.assert_close(emb[0], torch.tensor([0.0, 1.0, 0.0, 1.0] * 3))
    # first two features of each axis: sin / cos of 2π p (dim_t = 1); order y, x, z
    two_pi = 2 * np.pi
    for axis, p in ((0, 0.5), (1, 0.25), (2, 0.125)):
        assert float(emb[1, 4 * axis]) == pytest.approx(np.sin(two_pi * p), abs=1e-6)
        assert float(emb[1, 4 * axis + 1]) == pytest.approx(np.cos(two_pi * p), abs=1e-6)
