"""B2: the version found from the dataroot; a whole-dataset run asks for a split; eval defaults to val."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from depthlabels.cli.main import cli
from depthlabels.data.nuscenes import NuScenesTables, detect_version, table_folders
from depthlabels.data.splits import named_splits, require_split, validation_split
from depthlabels.errors import ConfigError, DatasetError
from tests.data._tiny_dataroot import VERSION as TINY_VERSION
from tests.data._tiny_dataroot import write_tiny_dataroot


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    return write_tiny_dataroot(tmp_path_factory.mktemp("options") / "root")


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    from depthlabels.data.synth import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("options-synth") / "root", scenes=2, samples=2, seed=3,
                                   results=False, sweeps=0, boxes_per_sample=4)


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def test_detect_version_finds_the_one_table_folder(tiny_root, tmp_path):
    assert detect_version(tiny_root) == TINY_VERSION
    assert NuScenesTables(tiny_root).version == TINY_VERSION
    (tiny_root / "samples").mkdir(exist_ok=True)  # other folders do not count
    assert table_folders(tiny_root) == [TINY_VERSION]
    lyft_like = tmp_path / "lyft"
    (lyft_like / "v1.01-train").mkdir(parents=True)
    assert detect_version(lyft_like) == "v1.01-train"


def test_detect_version_zero_or_several_lists_what_is_there(tiny_root, tmp_path):
    empty = tmp_path / "empty"
    (empty / "maps").mkdir(parents=True)
    (empty / "README.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"empty: no table folder v1\.0-\* \(it holds README\.txt, maps/\)"):
        detect_version(empty)
    two = tmp_path / "two"
    shutil.copytree(tiny_root, two)
    (two / "v1.0-mini").mkdir()
    with pytest.raises(DatasetError, match=r"2 table folders \(v1\.0-mini, v1\.0-tiny\)"):
        NuScenesTables(two)
    with pytest.raises(DatasetError, match="dataroot not found"):
        detect_version(tmp_path / "nowhere")


def test_missing_version_names_the_folder_that_exists(tiny_root):
    with pytest.raises(DatasetError, match=r"no table folder for version 'v1\.0-trainval'.*table folders there: "
                                           r"v1\.0-tiny"):
        NuScenesTables(tiny_root, "v1.0-trainval")


def test_require_split_lists_the_splits(tiny_root, synth_root):
    assert require_split(None, TINY_VERSION, tiny_root) == "all"  # no named splits: every sample
    assert require_split("val", "v1.0-mini", synth_root) == "val"
    assert named_splits("v1.0-mini", synth_root) == ["mini_train", "mini_val", "train", "val"]
    with pytest.raises(ConfigError, match=r"has the splits mini_train, mini_val, train, val; choose one, or 'all'"):
        require_split(None, "v1.0-mini", synth_root)
    assert NuScenesTables(synth_root).sample_tokens("all") == NuScenesTables(synth_root).sample_tokens()


def test_validation_split(tiny_root, synth_root, tmp_path):
    assert validation_split("v1.0-mini") == "mini_val"
    assert validation_split("v1.0-trainval") == "val"
    assert validation_split("v1.0-mini", synth_root) == "val"  # its splits.json's val
    with pytest.raises(ConfigError, match="no validation split"):
        validation_split(TINY_VERSION, tiny_root)


def test_precompute_without_split_is_refused_and_all_runs(synth_root, tmp_path):
    out = tmp_path / "s.zarr"
    refused = invoke("precompute", "--dataroot", synth_root, "--out", out, "--stride", "16", "--quiet")
    assert refused.exit_code == 2, refused.output
    assert "--split" in refused.output and "mini_train, mini_val, train, val" in refused.output
    assert "'all'" in refused.output and not out.exists()
    done = invoke("precompute", "--dataroot", synth_root, "--split", "all", "--out", out, "--stride", "16")
    assert done.exit_code == 0, done.output
    assert "4 samples" in done.output  # both scenes: version found (v1.0-mini), split all
    val = invoke("precompute", "--dataroot", synth_root, "--split", "val", "--out", tmp_path / "v.zarr",
                 "--stride", "16")
    assert val.exit_code == 0 and "2 samples" in val.output, val.output


@pytest.mark.parametrize("command", ["precompute", "gt", "eval"])
def test_commands_name_the_table_folders(command, tiny_root, tmp_path):
    two = tmp_path / "two"
    shutil.copytree(tiny_root, two)
    (two / "v1.0-mini").mkdir()
    args = {"precompute": ["precompute", "--dataroot", two, "--out", tmp_path / "s.zarr"],
            "gt": ["gt", "--dataroot", two, "--out", tmp_path / "gt.json"],
            "eval": ["eval", tmp_path / "r.json", "--dataroot", two, "--out", tmp_path / "e"]}[command]
    result = invoke(*args)
    assert result.exit_code == 2 and "v1.0-mini, v1.0-tiny" in result.output, result.output
    assert "Traceback" not in result.output
    wrong = invoke(*args, "--version", "v1.0-trainval")
    assert wrong.exit_code == 2 and "table folders there: v1.0-mini, v1.0-tiny" in wrong.output, wrong.output


def test_gt_finds_version_and_validation_split(synth_root, tmp_path):
    out = tmp_path / "gt.json"
    result = invoke("gt", "--dataroot", synth_root, "--out", out)
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["source"]["version"] == "v1.0-mini" and doc["source"]["split"] == "val"
    assert len(doc["samples"]) == 2  # the one val scene's two samples
