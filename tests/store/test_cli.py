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
from tests.store.conftest import SHARD_SIZE, TARGETS, VERSION, assert_same_arrays

SUMMARY = re.compile(
    r"^precompute: (\d+) samples \((\d+) written, (\d+) already done\) in [\d.]+ s, [\d.]+ samples/s, "
    r"[\d.]+ [kM]?B \([\d.]+ [kM]?B/sample\) -> (.+)$"
)


def invoke(*args: str):
    return CliRunner().invoke(cli, [str(a) for a in args])


def precompute_args(root: Path, out: Path, *extra: str) -> list[str]:
    return ["precompute", "--dataroot", str(root), "--version", VERSION, "--split", "all", "--out", str(out),
            "--stride", "8", "--image-size", "90x176", "--shard-size", str(SHARD_SIZE), *extra]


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


def test_progress_bar_shows_a_rate_and_a_smoothed_eta(monkeypatch):
    import io

    from depthlabels.cli.precompute import ProgressBar

    stream = io.StringIO()
    monkeypatch.setattr("sys.stderr", stream)
    now = [0.0]
    bar = ProgressBar(halflife=10.0, clock=lambda: now[0])
    bar(0, 2000)
    assert "samples 0/2000 (0.0%)" in bar.text and "ETA --" in bar.text
    now[0] = 30.0  # start-up: 100 samples in 30 s
    bar(100, 2000)
    assert "3.3 samples/s" in bar.text and "ETA 9m30s" in bar.text
    now[0] = 40.0  # then 100 samples/s for 10 s (one half-life): half of each rate
    bar(1100, 2000)
    assert "(55.0%)  51.7 samples/s  ETA 17s" in bar.text
    bar.close()
    assert "\r" in stream.getvalue()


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
    (("--workers", "0"), "expected 'auto' or a positive integer"),
    (("--workers", "many"), "expected 'auto' or a positive integer"),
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
    assert "completion: 6/6 samples done (100.0%), 2 samples per shard" in text.output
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


@pytest.mark.parametrize(("target", "damage"), [
    ("depth/c/1/0/0/0", "delete"), ("depth/c/1/0/0/0", "truncate"), ("depth/c/1/0/0/0", "flip"),
    ("boxes3d/c/1/0", "flip"), ("sample_token/c/0", "delete"), ("sample_token/c/0", "flip"),
])
def test_damage_is_reported_by_verify_and_repaired_by_a_rerun(synth_root, serial_store, tmp_path, target, damage):
    import shutil

    out = tmp_path / "d.zarr"
    shutil.copytree(serial_store, out)
    file = out / target
    if damage == "delete":
        file.unlink()
    elif damage == "truncate":
        file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
    else:
        data = bytearray(file.read_bytes())
        data[len(data) // 3] ^= 0x04
        file.write_bytes(bytes(data))
    result = invoke("inspect", out, "--verify")
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    store_name = str(out)
    if target.startswith("sample_token"):
        assert "array 'sample_token'" in result.output and store_name in result.output
    else:
        tokens = dl.open_targets(serial_store).sample_tokens
        listed = re.findall(r"^  damaged (\d+) ([0-9a-f]+): ", result.output, re.M)
        assert listed and {int(i) for i, _ in listed} <= {2, 3}  # shard 1 holds samples 2 and 3
        assert all(tokens[int(i)] == t for i, t in listed)
        assert f"{len(listed)} damaged sample(s)" in result.output
        with pytest.raises(dl.StoreError, match=rf"{re.escape(store_name)}: sample '{listed[0][1]}'.*array"):
            dl.open_targets(out)[int(listed[0][0])] if "depth" in target else dl.open_targets(out).geometry(int(listed[0][0]))
    again = invoke(*precompute_args(synth_root, out, "--targets", TARGETS, "--quiet"))
    assert again.exit_code == 0, again.output
    assert invoke("inspect", out, "--verify").exit_code == 0
    assert_same_arrays(serial_store, out)


def test_a_lock_held_elsewhere_exits_2_naming_the_holder_unless_forced(synth_root, tmp_path):
    import json as _json

    out = tmp_path / "l.zarr"
    lock = out.with_name(out.name + ".lock")
    lock.write_text(_json.dumps({"pid": 4242, "host": "trainer-07.example", "started": 1.0e9}))
    refused = invoke(*precompute_args(synth_root, out, "--quiet"))
    assert refused.exit_code == 2 and "Traceback" not in refused.output
    assert "pid 4242 on host 'trainer-07.example'" in refused.output and "--force-unlock" in refused.output
    assert not out.exists() and lock.exists()
    forced = invoke(*precompute_args(synth_root, out, "--quiet", "--force-unlock"))
    assert forced.exit_code == 0, forced.output
    assert dl.open_targets(out).done.all() and not lock.exists()


def test_precompute_from_an_info_pkl(tmp_path):
    from depthlabels.data.synth import info_pkl_path, write_synthetic_dataset

    root = write_synthetic_dataset(tmp_path / "root", scenes=2, samples=2, seed=3, results=False, sweeps=0,
                                   infos=True)
    pkl = info_pkl_path(root, "val", "v2")
    out = tmp_path / "i.zarr"
    ok = invoke("precompute", "--dataroot", root, "--info", pkl, "--out", out, "--stride", "8", "--image-size",
                "90x176")
    assert ok.exit_code == 0, ok.output
    assert SUMMARY.match(ok.output.strip()) and dl.open_targets(out).done.all()
    both = invoke("precompute", "--dataroot", root, "--info", pkl, "--split", "val", "--out", tmp_path / "x.zarr")
    assert both.exit_code == 2 and "no --version / --split" in both.output and not (tmp_path / "x.zarr").exists()
