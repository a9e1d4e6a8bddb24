"""``depthlabels targets`` on the real mmdet3d demo sample."""

from __future__ import annotations

import numpy as np
from click.testing import CliRunner

import depthlabels as dl
from depthlabels.cli.main import cli
from tests.test_boxes import load_demo


def test_targets_command_on_the_real_sample(mmdet3d_demo_dir, tmp_path):
    pkl = next(mmdet3d_demo_dir.glob("*.pkl"))
    out = tmp_path / "t.npz"
    png = tmp_path / "t.png"
    res = CliRunner().invoke(cli, ["targets", "--info", str(pkl), "--preset", "crossdtr", "--stride", "8",
                                   "--targets", "objects,lidar", "--out", str(out), "--png", str(png)])
    assert res.exit_code == 0, res.output
    assert "ca9a282c9e77460f8360f564131a8af5" in res.output and png.stat().st_size > 10_000
    with np.load(out) as npz:
        saved = {k: npz[k] for k in npz.files}
    _, cams, lidar2img, boxes, _ = load_demo(mmdet3d_demo_dir)
    order = [list(saved["cameras"]).index(c) for c in cams]
    ref = dl.object_depth_targets(boxes, lidar2img, (900, 1600), dl.DepthConfig.preset("crossdtr", stride=8))
    assert saved["depth"].shape == (6, 112, 200) and saved["bins"].dtype == np.uint8
    # the command keeps detection classes with points: its painted cells are a subset of all boxes'
    fg = saved["owner"][order] >= 0
    assert fg.any() and np.all(ref.fg[fg])
    assert np.all(saved["lidar_depth"] >= 0) and (saved["lidar_depth"] > 0).sum() > 1000


def test_targets_command_bad_index_exit_2(mmdet3d_demo_dir, tmp_path):
    pkl = next(mmdet3d_demo_dir.glob("*.pkl"))
    res = CliRunner().invoke(cli, ["targets", "--info", str(pkl), "--index", "5", "--out", str(tmp_path / "x.npz")])
    assert res.exit_code == 2 and "out of range" in res.output and "Traceback" not in res.output
