"""The ``precompute``, ``inspect`` and ``show`` commands, in-process with click's CliRunner."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import depthlabels as dl
from depthlabels.cli.main import cli
from tests.store.conftest import TARGETS, VERSION, assert_same_arrays

SUMMARY = re.compile(
    r"^precompute: (\d+) samples \((\d+) written, (\d+) already done\) in [\d.]+ s, [\d.]+ samples/s, "
    r"[\d.]+ [kM]?B \([\d.]+ [kM]?B/sample\) -> (.+)$"
)


def invoke(*args: str):
    return CliRunner().invoke(cli, [str(a) for a in args])


def precompute_args(root: Path, out: Path, *extra: str) -> list[str]:
    return ["precompute", "--dataroot", str(root), "--version", VERSION, "--split", "all", "--out", str(out),
            "--stride", "8", "--image-size", "90x176", *extra]


def test_precompute_command_matches_the_library(synth_root, serial_store, tmp_path):
    out = tmp_path / "cli.zarr"
    result = invoke(*precompute_args(synth_root, out, "--targets", TARGETS))
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1
    match = SUMMARY.match(lines[0])
    assert match, lines[0]
    assert match.groups()[:3] == ("6", "6", "0") and match.group(4) == str(out.resolve())
    assert_same_arrays(serial_store, out)
    again = invoke(*precompute_args(synth_root, out, "--targets", TARGETS))
    assert again.exit_code == 0 and SUMMARY.match(again.output.strip()).groups()[:3] == ("6", "0", "6")
    quiet = invoke(*precompute_args(synth_root, out, "--targets", TARGETS, "--quiet"))
    assert quiet.exit_code == 0 and quiet.output == ""


def test_progress_bar_follows_the_reports(monkeypatch):
    import io

    from depthlabels.cli.precompute import _ProgressBar

    stream = io.StringIO()
    monkeypatch.setattr("sys.stderr", stream)
    bar = _ProgressBar()
    for finished in (0, 2, 5):
        bar(finished, 5)
        assert bar._bar.pos == finished and bar._bar.length == 5
    bar.close()
    assert "samples" in stream.getvalue()


def test_precompute_refuses_another_config(synth_root, tmp_path):
    out = tmp_path / "s.zarr"
    assert invoke(*precompute_args(synth_root, out, "--quiet")).exit_code == 0
    result = invoke(*precompute_args(synth_root, out, "--preset", "monodetr"))
    assert result.exit_code == 2
    assert result.output.startswith("error: ") and "Traceback" not in result.output
    for field in ("config.depth_max: 61.2 in the store, 60.0 requested", "config.num_bins: 64 in the store, 80",
                  'config.pixel: "center" in the store, "overlap" requested', "--overwrite", str(out.resolve())):
        assert field in result.output
    assert dl.open_targets(out).config.num_bins == 64
    result = invoke(*precompute_args(synth_root, out, "--preset", "monodetr", "--overwrite", "--quiet"))
    assert result.exit_code == 0, result.output
    assert dl.open_targets(out).config == dl.DepthConfig.preset("monodetr", stride=8)


@pytest.mark.parametrize(("extra", "message"), [
    (("--output-size", "12x22"), "--stride or --output-size, not both"),
    (("--targets", "objects,normals"), "unknown kind(s) ['normals']"),
    (("--workers", "2", "--dask-scheduler", "tcp://127.0.0.1:1"), "--workers or --dask-scheduler"),
    (("--workers", "0"), "--workers"),
])
def test_precompute_bad_options_exit_2(synth_root, tmp_path, extra, message):
    result = invoke(*precompute_args(synth_root, tmp_path / "x.zarr", *extra))
    assert result.exit_code == 2 and message in result.output, result.output
    assert "Traceback" not in result.output and not (tmp_path / "x.zarr").exists()


def test_precompute_bad_sizes_and_dataroot_exit_2(synth_root, tmp_path):
    bad = invoke("precompute", "--dataroot", synth_root, "--version", VERSION, "--split", "all", "--out", tmp_path / "x.zarr",
                 "--image-size", "0x176")
    assert bad.exit_code == 2 and "--image-size" in bad.output
    missing = invoke("precompute", "--dataroot", tmp_path / "nowhere", "--out", tmp_path / "x.zarr")
    assert missing.exit_code == 2 and "nowhere" in missing.output
    version = invoke("precompute", "--dataroot", synth_root, "--version", "v1.0-trainval", "--out", tmp_path / "x.zarr")
    assert version.exit_code == 2 and "error: " in version.output and "v1.0-trainval" in version.output
    assert not (tmp_path / "x.zarr").exists()


def test_inspect_prints_config_completion_bytes_and_fg(serial_store):
    store = dl.open_targets(serial_store)
    depth = np.stack([store[i]["depth"] for i in range(len(store))])
    fg = (depth > 0).mean(axis=(0, 2, 3))
    text = invoke("inspect", serial_store)
    assert text.exit_code == 0, text.output
    assert "completion: 6/6 samples done (100.0%)" in text.output
    assert f"config_hash: {store.config.hash()}" in text.output and "stride=8" in text.output
    for cam, value in zip(store.cameras, fg):
        assert re.search(rf"^  {cam}\s+{value:.4f}$", text.output, re.M), cam
    doc = json.loads(invoke("inspect", serial_store, "--json").output)
    assert (doc["done"], doc["total"]) == (6, 6) and doc["config"] == store.config.to_dict()
    assert [doc["fg_fraction"][c] for c in store.cameras] == pytest.approx(fg.tolist())
    on_disk = sum(f.stat().st_size for f in Path(serial_store).rglob("*") if f.is_file())
    assert doc["bytes"]["total"] == on_disk and 0 < doc["bytes_per_sample"] < on_disk / 6
    assert invoke("inspect", Path(serial_store).parent / "missing.zarr").exit_code == 2


@pytest.fixture(scope="module")
def image_store(tmp_path_factory):
    """A one-sample dataroot with camera JPEGs and its store."""
    from depthlabels.data.synth import write_synthetic_dataset
    from depthlabels.precompute import precompute

    base = tmp_path_factory.mktemp("show")
    root = write_synthetic_dataset(base / "root", scenes=1, samples=1, seed=9, images=True, results=False, sweeps=0)
    precompute(root, VERSION, base / "s.zarr", config=dl.DepthConfig(stride=8), image_size=(90, 176))
    return root, base / "s.zarr"


def test_show_writes_a_montage(image_store, tmp_path):
    import cv2

    root, store_path = image_store
    store = dl.open_targets(store_path)
    token = store.sample_tokens[0]
    blank = invoke("show", store_path, "--sample", token, "--no-images", "--out", tmp_path / "blank.png")
    assert blank.exit_code == 0, blank.output
    assert f"sample {token}: {len(store.boxes(0)['camera'])} boxes, 0/6 camera images" in blank.output
    framed = invoke("show", store_path, "--sample", "0", "--dataroot", root, "--out", tmp_path / "img.png")
    assert framed.exit_code == 0 and "6/6 camera images" in framed.output, framed.output
    a, b = cv2.imread(str(tmp_path / "blank.png")), cv2.imread(str(tmp_path / "img.png"))
    assert a.shape == b.shape == (2 * 45 + 44, 3 * 88, 3)  # 2 rows x 3 tiles of 90x176 at scale 0.5, the legend
    a, b = a[:90], b[:90]  # the tiles
    background = (a == 40).all(axis=2)  # the blank canvas where no depth and no box is drawn
    assert 0.2 < background.mean() < 0.99
    assert (b[background] != 40).any(axis=1).mean() > 0.5  # the images show through there
    assert not (a[~background] == 40).all()  # depth colours and box outlines on the blank canvases


def test_show_errors_exit_2(image_store, tmp_path):
    _, store_path = image_store
    unknown = invoke("show", store_path, "--sample", "feedface", "--out", tmp_path / "x.png")
    assert unknown.exit_code == 2 and "no sample with token 'feedface'" in unknown.output
    target = invoke("show", store_path, "--sample", "0", "--target", "lidar_depth", "--out", tmp_path / "x.png")
    assert target.exit_code == 2 and "no 'lidar_depth' array" in target.output
    suffix = invoke("show", store_path, "--sample", "0", "--out", tmp_path / "x.nope")
    assert suffix.exit_code == 2 and "cannot write" in suffix.output
