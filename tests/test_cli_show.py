"""``show`` and ``inspect --tokens`` on a small store made from a synthetic dataroot with camera JPEGs.

``show`` reads the camera images from the dataroot the store records when --dataroot is
omitted, draws a blank panel with a note for a missing image (and OpenCV prints nothing of
its own), and takes a negative --sample index as Python does.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

import depthlabels as dl
from depthlabels.cli.main import cli

VERSION = "v1.0-mini"


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def make_store(root: Path, out: Path) -> Path:
    from depthlabels.precompute import precompute

    precompute(root, VERSION, out, config=dl.DepthConfig(stride=8), image_size=(90, 176))
    return out


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory) -> Path:
    """1 scene x 3 samples with camera JPEGs."""
    from depthlabels.data.synth import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("show") / "root", scenes=1, samples=3, seed=9,
                                   images=True, results=False, sweeps=0)


@pytest.fixture(scope="module")
def store(dataroot, tmp_path_factory) -> Path:
    return make_store(dataroot, tmp_path_factory.mktemp("show-store") / "s.zarr")


def test_show_reads_the_images_from_the_recorded_dataroot(store, dataroot, tmp_path):
    implicit = invoke("show", store, "--sample", "0", "--out", tmp_path / "implicit.png")
    assert implicit.exit_code == 0, implicit.output
    assert "6/6 camera images" in implicit.output
    explicit = invoke("show", store, "--sample", "0", "--dataroot", dataroot, "--out", tmp_path / "explicit.png")
    assert explicit.exit_code == 0 and "6/6 camera images" in explicit.output, explicit.output
    assert (tmp_path / "implicit.png").read_bytes() == (tmp_path / "explicit.png").read_bytes()
    blank = invoke("show", store, "--sample", "0", "--no-images", "--out", tmp_path / "blank.png")
    assert blank.exit_code == 0 and "0/6 camera images" in blank.output, blank.output
    assert (tmp_path / "blank.png").read_bytes() != (tmp_path / "implicit.png").read_bytes()
    both = invoke("show", store, "--sample", "0", "--no-images", "--dataroot", dataroot, "--out", tmp_path / "x.png")
    assert both.exit_code == 2 and "not both" in both.output


def test_show_takes_negative_indices_as_python_does(store, tmp_path):
    tokens = dl.open_targets(store).sample_tokens
    assert len(tokens) == 3
    for key, token in (("-1", tokens[2]), ("-3", tokens[0]), ("1", tokens[1])):
        result = invoke("show", store, "--sample", key, "--no-images", "--out", tmp_path / "x.png")
        assert result.exit_code == 0, result.output
        assert result.output.startswith(f"sample {token}:"), (key, result.output)
    for key in ("-4", "3"):
        result = invoke("show", store, "--sample", key, "--no-images", "--out", tmp_path / "x.png")
        assert result.exit_code == 2 and f"sample index {key} out of range for 3 samples" in result.output


def test_show_without_the_recorded_dataroot_is_an_error(dataroot, tmp_path):
    moved = tmp_path / "moved"
    shutil.copytree(dataroot, moved)
    store = make_store(moved, tmp_path / "s.zarr")
    shutil.rmtree(moved)
    result = invoke("show", store, "--sample", "0", "--out", tmp_path / "x.png")
    assert result.exit_code == 2, result.output
    assert result.output.strip().splitlines() == [
        f"error: {store}: the dataroot it records, {moved}, is not a folder; pass --dataroot (or --no-images)"]
    assert invoke("show", store, "--sample", "0", "--no-images", "--out", tmp_path / "x.png").exit_code == 0


def test_show_draws_a_blank_panel_for_a_missing_image_without_opencv_warnings(dataroot, tmp_path):
    """Run as a process so that stderr is captured at the file-descriptor level (OpenCV's log
    writes there directly, around Python's sys.stderr)."""
    root = tmp_path / "root"
    shutil.copytree(dataroot, root)
    store = make_store(root, tmp_path / "s.zarr")
    token = dl.open_targets(store).sample_tokens[0]
    tables = dl.data.NuScenesTables(root, VERSION)
    missing = root / tables.sample_data(token, "CAM_BACK")["filename"]
    missing.unlink()
    proc = subprocess.run([sys.executable, "-m", "depthlabels", "show", str(store), "--sample", token,
                           "--out", str(tmp_path / "x.png")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "5/6 camera images" in proc.stdout
    assert proc.stderr.strip().splitlines() == [
        f"note: no image for CAM_BACK: {missing}: cannot read the camera image: no such file; drew a blank panel"]
    assert "WARN" not in proc.stderr


def test_inspect_tokens_lists_the_samples(store):
    tokens = dl.open_targets(store).sample_tokens
    text = invoke("inspect", store, "--tokens")
    assert text.exit_code == 0, text.output
    assert text.output.splitlines() == [f"{i}\t{t}\tdone" for i, t in enumerate(tokens)]
    as_json = invoke("inspect", store, "--tokens", "--json")
    assert as_json.exit_code == 0, as_json.output
    assert json.loads(as_json.output) == [{"index": i, "token": t, "done": True} for i, t in enumerate(tokens)]
