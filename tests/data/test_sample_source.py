"""Info pkls as a source: the synthetic generator's v2 and legacy pkls give the tables' inputs and targets."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from depthlabels.data.info_pickle import unpickle_info
from depthlabels.data.mmdet3d import InfoPkl, load_info_pkl
from depthlabels.data.source import open_source
from depthlabels.data.synth import INFO_LAYOUTS, info_pkl_path, write_synthetic_dataset
from depthlabels.errors import ConfigError, DatasetError


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("source") / "root", scenes=3, samples=3, seed=5,
                                   results=False, sweeps=0, boxes_per_sample=12, infos=True)


def _targets(info):
    from depthlabels import object_depth_targets

    return object_depth_targets(info.gt.boxes, info.lidar2img, tuple(info.cameras[0].image_size),
                                labels=list(info.gt.detection_name), num_points=info.gt.num_points)


@pytest.mark.parametrize("layout", INFO_LAYOUTS)
@pytest.mark.parametrize("split", ["train", "val"])
def test_pkl_and_tables_give_equal_inputs_and_targets(root, layout, split):
    tables = open_source(dataroot=root, split=split)
    pkl = open_source(info=info_pkl_path(root, split, layout), dataroot=root)
    assert pkl.kind == "info" and tables.kind == "tables" and pkl.describe()["layout"] == layout
    assert sorted(pkl.tokens) == sorted(tables.tokens) and len(pkl) > 0
    # the pkl's order is sample.json's (the converter walks nusc.sample), the tables' scene then time
    table_order = [r["token"] for r in __import__("json").loads((root / "v1.0-mini" / "sample.json").read_text())]
    assert list(pkl.tokens) == [t for t in table_order if t in set(tables.tokens)]
    boxes_seen = 0
    for token in tables.tokens:
        a, b = tables.sample(token), pkl.sample(token)
        assert a.channels == b.channels
        np.testing.assert_array_equal(a.gt.boxes, b.gt.boxes)
        np.testing.assert_array_equal(a.gt.detection_name, b.gt.detection_name)
        np.testing.assert_array_equal(a.gt.num_points, b.gt.num_points)
        np.testing.assert_array_equal(a.gt.velocity, b.gt.velocity)
        np.testing.assert_allclose(a.lidar2img, b.lidar2img, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(a.image_sizes, b.image_sizes)
        assert [c.filename for c in a.cameras] == [c.filename for c in b.cameras]
        assert a.lidar.filename == b.lidar.filename and a.timestamp == b.timestamp
        ta, tb = _targets(a), _targets(b)
        np.testing.assert_array_equal(ta.depth, tb.depth)
        np.testing.assert_array_equal(ta.owner, tb.owner)
        boxes_seen += len(a.gt)
    assert boxes_seen > 0


def test_pkl_layouts_field_by_field(root):
    v2 = unpickle_info(info_pkl_path(root, "val", "v2"))
    assert set(v2) == {"metainfo", "data_list"}
    assert v2["metainfo"]["dataset"] == "nuscenes" and v2["metainfo"]["info_version"] == "1.1"
    first = v2["data_list"][0]
    assert set(first) == {"sample_idx", "token", "timestamp", "ego2global", "images", "lidar_points", "lidar_sweeps",
                          "instances"}
    assert isinstance(first["timestamp"], float) and first["timestamp"] < 1e10  # seconds
    cam = first["images"]["CAM_FRONT"]
    assert set(cam) == {"img_path", "cam2img", "sample_data_token", "timestamp", "cam2ego", "lidar2cam"}
    assert "/" not in cam["img_path"]  # mmdet3d >= 1.1 stores the file name; data_prefix adds samples/CAM
    assert set(first["instances"][0]) == {"bbox_3d", "bbox_label", "bbox_label_3d", "velocity", "num_lidar_pts",
                                          "num_radar_pts", "bbox_3d_isvalid"}
    legacy = unpickle_info(info_pkl_path(root, "val", "legacy"))
    assert set(legacy) == {"infos", "metadata"} and legacy["metadata"] == {"version": "v1.0-mini"}
    info = legacy["infos"][0]
    n = len(info["gt_names"])
    assert info["gt_boxes"].shape == (n, 7) and info["gt_velocity"].shape == (n, 2)
    assert info["valid_flag"].dtype == bool and info["cams"]["CAM_FRONT"]["data_path"].startswith("samples/CAM_FRONT/")


def _strip_gt(path: Path, out: Path, layout: str) -> Path:
    obj = unpickle_info(path)
    if layout == "v2":
        for info in obj["data_list"]:
            del info["instances"]
    else:
        for info in obj["infos"]:
            for key in ("gt_boxes", "gt_names", "gt_velocity", "num_lidar_pts", "num_radar_pts", "valid_flag"):
                del info[key]
    out.write_bytes(pickle.dumps(obj))
    return out


@pytest.mark.parametrize("layout", INFO_LAYOUTS)
def test_test_split_pkls_and_samples_without_boxes_read(root, tmp_path, layout):
    test_pkl = _strip_gt(info_pkl_path(root, "val", layout), tmp_path / "test.pkl", layout)
    infos = load_info_pkl(test_pkl, data_root=root)
    assert infos and all(len(i.gt) == 0 and i.gt.boxes.shape == (0, 7) for i in infos)
    obj = unpickle_info(info_pkl_path(root, "val", layout))
    if layout == "v2":
        obj["data_list"][0]["instances"] = []
    else:
        info = obj["infos"][0]
        info["gt_boxes"], info["gt_names"] = np.zeros((0, 7)), np.array([], dtype=str)
        for key in ("num_lidar_pts", "num_radar_pts"):
            info[key] = np.zeros(0, dtype=np.int64)
        info["gt_velocity"], info["valid_flag"] = np.zeros((0, 2)), np.zeros(0, dtype=bool)
    (empty, *rest) = load_info_pkl(obj, data_root=root)
    assert len(empty.gt) == 0 and rest


def test_source_errors_and_indexing(root):
    with pytest.raises(ConfigError, match="an info pkl is a split already"):
        open_source(info=info_pkl_path(root, "val", "v2"), split="val")
    with pytest.raises(ConfigError, match="give a dataroot"):
        open_source()
    source = open_source(dataroot=root, split="val", min_points=None, classes=None)
    assert source[-1].token == source.tokens[-1]
    with pytest.raises(ConfigError, match="out of range"):
        source[len(source)]
    with pytest.raises(DatasetError, match="no sample 'nope'"):
        source.sample("nope")
    again = pickle.loads(pickle.dumps(source))  # reopens its tables; the split stays resolved
    assert again.tokens == source.tokens and len(again[0].gt) == len(source[0].gt)
    assert source.describe() == {"kind": "tables", "dataroot": str(root), "version": "v1.0-mini", "split": "val",
                                 "where": str(root / "v1.0-mini")}
    pkl = open_source(info=info_pkl_path(root, "val", "legacy"), dataroot=root, cameras=["CAM_BACK", "CAM_FRONT"])
    assert pkl[0].channels == ("CAM_BACK", "CAM_FRONT")
    assert pickle.loads(pickle.dumps(pkl)).tokens == pkl.tokens
    assert len(InfoPkl(info_pkl_path(root, "val", "v2"))) == len(pkl)
