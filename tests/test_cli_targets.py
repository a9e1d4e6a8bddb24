"""``depthlabels targets`` on the real mmdet3d demo sample."""

from __future__ import annotations

import subprocess
import sys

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


def test_targets_command_negative_index_is_pythons(mmdet3d_demo_dir, tmp_path):
    pkl = next(mmdet3d_demo_dir.glob("*.pkl"))
    last = CliRunner().invoke(cli, ["targets", "--info", str(pkl), "--index", "-1", "--out", str(tmp_path / "x.npz")])
    assert last.exit_code == 0 and last.output.startswith("sample ca9a282c9e77460f8360f564131a8af5:"), last.output
    before = CliRunner().invoke(cli, ["targets", "--info", str(pkl), "--index", "-2", "--out", str(tmp_path / "y.npz")])
    assert before.exit_code == 2 and "sample index -2 out of range (the pkl has 1 samples)" in before.output
    assert not (tmp_path / "y.npz").exists()


def test_targets_png_without_the_images_is_one_line_and_no_opencv_warning(mmdet3d_demo_dir, tmp_path):
    """As a process, so that stderr is captured at the file-descriptor level (OpenCV's logger)."""
    pkl = next(mmdet3d_demo_dir.glob("*.pkl"))
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run([sys.executable, "-m", "depthlabels", "targets", "--info", str(pkl), "--data-root",
                           str(empty), "--out", str(tmp_path / "t.npz"), "--png", str(tmp_path / "t.png")],
                          capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {empty}/")
    assert lines[0].endswith(".jpg: cannot read the camera image: no such file")
    assert "WARN" not in proc.stderr and not (tmp_path / "t.npz").exists()


def test_targets_choices_come_from_the_library(mmdet3d_demo_dir, tmp_path):
    help_text = CliRunner().invoke(cli, ["targets", "--help"]).output
    for name in dl.config.PRESETS:
        assert name in help_text
    assert ",".join(dl.targets.TARGET_KINDS) in help_text
    pkl = next(mmdet3d_demo_dir.glob("*.pkl"))
    bad = CliRunner().invoke(cli, ["targets", "--info", str(pkl), "--targets", "objects,radar",
                                   "--out", str(tmp_path / "x.npz")])
    assert bad.exit_code == 2 and bad.output.startswith("error: targets: unknown kind(s) ['radar']"), bad.output


def test_synth_version_choices_come_from_the_generator():
    from depthlabels.cli.synth import synth
    from depthlabels.data.synth import VERSIONS

    option = next(p for p in synth.params if p.name == "version")
    assert list(option.type.choices) == sorted(VERSIONS)
