"""depthlabels.info_targets: one sample of an info pkl -> targets -> .npz (+ picture)."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import numpy as np
import pytest

import depthlabels as dl
from depthlabels.data.mmdet3d import load_info_pkl
from depthlabels.data.points import load_points
from depthlabels.info_targets import (NPZ_ARRAYS, info_sample_targets, pick_sample, save_targets_npz,
                                      write_info_targets)

TOKEN = "ca9a282c9e77460f8360f564131a8af5"  # the one sample of the real mmdet3d demo pkl


@pytest.fixture()
def demo_pkl(mmdet3d_demo_dir):
    return next(mmdet3d_demo_dir.glob("*.pkl"))


@pytest.fixture()
def pkl_without_images(demo_pkl, tmp_path):
    """The demo pkl and its LiDAR file in a folder without the camera JPEGs."""
    folder = tmp_path / "no-images"
    folder.mkdir()
    shutil.copy2(demo_pkl, folder / demo_pkl.name)
    for lidar in demo_pkl.parent.glob("*.pcd.bin"):
        shutil.copy2(lidar, folder / lidar.name)
    return folder / demo_pkl.name


def test_pick_sample_by_index_token_and_negative_index():
    samples = [SimpleNamespace(token=t) for t in ("a", "b", "c")]
    assert pick_sample(samples, "x.pkl", index=1).token == "b"
    assert pick_sample(samples, "x.pkl", index=-1).token == "c"  # as Python counts
    assert pick_sample(samples, "x.pkl", index=-3).token == "a"
    assert pick_sample(samples, "x.pkl", index=2, token="a").token == "a"  # the token wins
    with pytest.raises(dl.DatasetError, match=r"x\.pkl: sample index -4 out of range \(the pkl has 3 samples\)"):
        pick_sample(samples, "x.pkl", index=-4)
    with pytest.raises(dl.DatasetError, match="sample index 3 out of range"):
        pick_sample(samples, "x.pkl", index=3)
    with pytest.raises(dl.DatasetError, match="x.pkl: no sample with token 'zz'"):
        pick_sample(samples, "x.pkl", token="zz")


def test_npz_holds_the_targets_of_the_sample(demo_pkl, tmp_path):
    config = dl.DepthConfig.preset("crossdtr", stride=8)
    out = tmp_path / "targets.data"  # no .npz suffix: numpy must not add one
    summary = write_info_targets(demo_pkl, out, config=config, targets="objects,lidar")
    assert summary.files == (out,) and out.is_file() and not (tmp_path / "targets.data.npz").exists()
    (sample,) = load_info_pkl(demo_pkl, data_root=demo_pkl.parent)
    expected = dl.object_depth_targets(sample.gt.boxes, np.stack([c.lidar2img for c in sample.cameras]),
                                       (900, 1600), config, labels=sample.gt.detection_name,
                                       points=load_points(sample.lidar.filename),
                                       targets=("objects", "lidar"))
    with np.load(out) as npz:
        assert set(npz.files) == {"cameras", *NPZ_ARRAYS, "lidar_depth"}
        assert list(npz["cameras"]) == [c.channel for c in sample.cameras]
        for name in (*NPZ_ARRAYS, "lidar_depth"):
            np.testing.assert_array_equal(npz[name], getattr(expected, name), err_msg=name)
    assert summary.token == TOKEN and summary.cameras == 6
    assert summary.boxes_painted == int(expected.valid.sum()) > 0
    assert summary.fg_fraction == pytest.approx(float(expected.fg.mean()))


def test_targets_need_no_images_but_the_picture_does(pkl_without_images, tmp_path):
    out, png = tmp_path / "t.npz", tmp_path / "t.png"
    summary = write_info_targets(pkl_without_images, out)  # objects only: the pkl is enough
    assert summary.files == (out,)
    out.unlink()
    with pytest.raises(dl.DatasetError, match=r"__CAM_FRONT__\d+\.jpg: cannot read the camera image: no such file$"):
        write_info_targets(pkl_without_images, out, png=png)
    assert not out.exists() and not png.exists()  # the picture is drawn before anything is written


def test_lidar_kinds_read_the_point_cloud(pkl_without_images, tmp_path):
    for lidar in pkl_without_images.parent.glob("*.pcd.bin"):
        lidar.unlink()
    sample, targets = info_sample_targets(pkl_without_images)
    assert targets.lidar_depth is None and sample.token == TOKEN
    with pytest.raises(dl.DatasetError, match="LIDAR_TOP.*LiDAR file not found"):
        info_sample_targets(pkl_without_images, targets=["lidar"])
    with pytest.raises(dl.ConfigError, match="unknown kind"):
        info_sample_targets(pkl_without_images, targets="objects,radar")


def test_save_targets_npz_leaves_out_absent_targets(tmp_path):
    boxes = np.array([[10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]])
    lidar2img = np.array([[[800.0, -1000.0, 0.0, 0.0], [450.0, 0.0, -1000.0, 0.0], [1.0, 0.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0, 1.0]]])
    targets = dl.object_depth_targets(boxes, lidar2img, (900, 1600), dl.DepthConfig(stride=16))
    path = save_targets_npz(tmp_path / "one", targets, ["CAM_FRONT"])
    with np.load(path) as npz:
        assert set(npz.files) == {"cameras", *NPZ_ARRAYS}
        assert npz["fg"].any() and npz["depth"].shape == (1, 57, 100)
