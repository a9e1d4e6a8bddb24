"""mmdet3d / BEVDepth info readers on the real fixtures, checked against the pkls' own matrices and records."""

from __future__ import annotations

import copy
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest
from pyquaternion import Quaternion

from depthlabels.data import DETECTION_CLASSES
from depthlabels.data.info_pickle import unpickle_info
from depthlabels.data.mmdet3d import MMDET3D_CLASSES, info_format, load_info_pkl
from depthlabels.errors import DatasetError
from tests.conftest import require_path

DEMO_PKL = "n015-2018-07-24-11-22-45+0800.pkl"


def _raw(path: Path):
    """The pkl as plain pickle reads it (independent of our restricted unpickler)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numpy 2 warns about the numpy.core names in old pkls
        with open(path, "rb") as f:
            return pickle.load(f)


@pytest.fixture(scope="module")
def demo_pkl(mmdet3d_demo_dir: Path) -> Path:
    return require_path(mmdet3d_demo_dir / DEMO_PKL)


@pytest.fixture(scope="module")
def nus_info_pkl(fixtures_dir: Path) -> Path:
    return require_path(fixtures_dir / "nuscenes-real" / "mmdet3d-tests" / "nus_info.pkl")


@pytest.fixture(scope="module")
def bevdepth_pkl(fixtures_dir: Path) -> Path:
    return require_path(fixtures_dir / "nuscenes-real" / "bevdepth-sample" / "infos.pkl")


def _pose(record) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Quaternion(record["rotation"]).rotation_matrix
    out[:3, 3] = record["translation"]
    return out


# -- mmdet3d v2 ----------------------------------------------------------------------------------------
def test_demo_lidar2img_is_cam2img_at_lidar2cam_of_the_pkl(demo_pkl):
    raw = _raw(demo_pkl)["data_list"][0]
    (info,) = load_info_pkl(demo_pkl)
    assert info_format(_raw(demo_pkl)) == "v2"
    assert info.token == "ca9a282c9e77460f8360f564131a8af5"
    assert info.channels == tuple(raw["images"])
    biggest_ego_motion = 0.0
    for cam in info.cameras:
        ref = raw["images"][cam.channel]
        k4 = np.eye(4)
        k4[:3, :3] = ref["cam2img"]
        np.testing.assert_allclose(cam.lidar2img, k4 @ np.array(ref["lidar2cam"]), rtol=1e-15, atol=1e-12)
        np.testing.assert_array_equal(cam.lidar2cam, ref["lidar2cam"])
        assert (cam.height, cam.width) == (900, 1600)
        assert cam.filename == ref["img_path"] and cam.token == ref["sample_data_token"]
        # README: the pkl's lidar2cam has the LiDAR -> camera ego motion; inv(cam2ego) @ lidar2ego has not
        static = np.linalg.inv(np.array(ref["cam2ego"])) @ np.array(raw["lidar_points"]["lidar2ego"])
        biggest_ego_motion = max(biggest_ego_motion, float(np.abs(static - cam.lidar2cam).max()))
    assert biggest_ego_motion > 0.1
    np.testing.assert_array_equal(info.lidar.lidar2ego, raw["lidar_points"]["lidar2ego"])
    np.testing.assert_array_equal(info.lidar.ego2global, raw["ego2global"])
    assert info.timestamp == 1532402927647951


def test_demo_boxes_project_onto_the_pkls_camera_instances(demo_pkl):
    """Independent check of lidar2img and boxes: mmdet3d's cam_instances centre_2d / depth."""
    raw = _raw(demo_pkl)["data_list"][0]
    (info,) = load_info_pkl(demo_pkl, classes=None, min_points=None)
    assert len(info.gt) == len(raw["instances"])
    centres = np.c_[info.gt.boxes[:, :3], np.ones(len(info.gt))]
    checked = 0
    for cam in info.cameras:
        proj = centres @ cam.lidar2img.T
        depth = proj[:, 2]
        uv = proj[:, :2] / depth[:, None]
        for inst in raw["cam_instances"][cam.channel]:
            err = np.linalg.norm(uv - np.array(inst["center_2d"]), axis=1) + np.where(depth > 0, 0, np.inf)
            best = int(np.argmin(err))
            assert err[best] < 0.01, (cam.channel, err[best])
            assert abs(depth[best] - inst["depth"]) < 1e-4
            checked += 1
    assert checked == sum(len(v) for v in raw["cam_instances"].values()) > 50


def test_demo_boxes_labels_and_default_filter(demo_pkl):
    raw = _raw(demo_pkl)["data_list"][0]
    categories = _raw(demo_pkl)["metainfo"]["categories"]
    names = sorted(categories, key=categories.get)
    (everything,) = load_info_pkl(demo_pkl, classes=None, min_points=None)
    np.testing.assert_array_equal(everything.gt.boxes, [ins["bbox_3d"] for ins in raw["instances"]])
    assert list(everything.gt.detection_name) == [names[ins["bbox_label_3d"]] if ins["bbox_label_3d"] >= 0 else ""
                                                  for ins in raw["instances"]]
    assert "" in set(everything.gt.detection_name)  # label -1: a category without detection class
    np.testing.assert_array_equal(everything.gt.velocity, [ins["velocity"] for ins in raw["instances"]])
    (default,) = load_info_pkl(demo_pkl)
    expected = [i for i, ins in enumerate(raw["instances"])
                if ins["bbox_label_3d"] >= 0 and names[ins["bbox_label_3d"]] in DETECTION_CLASSES
                and ins["num_lidar_pts"] + ins["num_radar_pts"] >= 1]
    assert 0 < len(expected) < len(raw["instances"])
    np.testing.assert_array_equal(default.gt.boxes, everything.gt.boxes[expected])
    (cars,) = load_info_pkl(demo_pkl, classes=("car",), min_points=None)
    assert set(cars.gt.detection_name) == {"car"}


def test_nus_info_two_samples_class_list_and_point_counts(nus_info_pkl):
    raw = _raw(nus_info_pkl)
    infos = load_info_pkl(nus_info_pkl, classes=None, min_points=None)
    assert [i.token for i in infos] == [d["token"] for d in raw["data_list"]] and len(infos) == 2
    classes = raw["metainfo"]["CLASSES"]
    assert tuple(classes) == MMDET3D_CLASSES
    for info, d in zip(infos, raw["data_list"]):
        assert list(info.gt.detection_name) == [classes[i["bbox_label_3d"]] if i["bbox_label_3d"] >= 0 else ""
                                                for i in d["instances"]]
        assert info.gt.num_points.tolist() == [i["num_lidar_pts"] + i["num_radar_pts"] for i in d["instances"]]
        assert info.timestamp == round(d["timestamp"] * 1e6)
    # point counts, not the (overwritten upstream) bbox_3d_isvalid, decide min_points
    (first, _) = load_info_pkl(nus_info_pkl, classes=None, min_points=1)
    assert not raw["data_list"][0]["instances"][0]["bbox_3d_isvalid"]
    assert first.gt.boxes[0].tolist() == raw["data_list"][0]["instances"][0]["bbox_3d"]


# -- BEVDepth raw records ---------------------------------------------------------------------------------
def test_bevdepth_lidar2img_from_records_uses_each_cameras_ego_pose(bevdepth_pkl):
    raw = _raw(bevdepth_pkl)[0]
    (info,) = load_info_pkl(bevdepth_pkl)
    assert info_format(_raw(bevdepth_pkl)) == "records"
    lidar = raw["lidar_infos"]["LIDAR_TOP"]
    lidar2global = _pose(lidar["ego_pose"]) @ _pose(lidar["calibrated_sensor"])
    assert info.channels == tuple(raw["cam_infos"])
    for cam in info.cameras:
        rec = raw["cam_infos"][cam.channel]
        k4 = np.eye(4)
        k4[:3, :3] = rec["calibrated_sensor"]["camera_intrinsic"]
        expected = k4 @ np.linalg.inv(_pose(rec["ego_pose"]) @ _pose(rec["calibrated_sensor"])) @ lidar2global
        np.testing.assert_allclose(cam.lidar2img, expected, rtol=1e-12, atol=1e-8)
        # with the LiDAR's ego pose instead of the camera's the matrix differs
        static = k4 @ np.linalg.inv(_pose(lidar["ego_pose"]) @ _pose(rec["calibrated_sensor"])) @ lidar2global
        assert np.abs(static - cam.lidar2img).max() > 1.0
        assert (cam.height, cam.width) == (rec["height"], rec["width"])
        assert cam.filename == rec["filename"]


def test_bevdepth_boxes_and_velocities_from_annotation_records(bevdepth_pkl):
    raw = _raw(bevdepth_pkl)[0]
    (info,) = load_info_pkl(bevdepth_pkl, classes=None, min_points=None)
    lidar = raw["lidar_infos"]["LIDAR_TOP"]
    global2lidar = np.linalg.inv(_pose(lidar["ego_pose"]) @ _pose(lidar["calibrated_sensor"]))
    assert list(info.gt.token) == [a["token"] for a in raw["ann_infos"]]
    for row, ann in zip(info.gt.boxes, raw["ann_infos"]):
        centre = global2lidar[:3, :3] @ np.array(ann["translation"]) + global2lidar[:3, 3]
        heading = global2lidar[:3, :3] @ Quaternion(ann["rotation"]).rotation_matrix @ [1.0, 0.0, 0.0]
        np.testing.assert_allclose(row[:3], centre, atol=1e-9)
        np.testing.assert_allclose(row[3:6], np.array(ann["size"])[[1, 0, 2]])
        assert abs(np.angle(np.exp(1j * (row[6] - np.arctan2(heading[1], heading[0]))))) < 1e-9
    np.testing.assert_array_equal(info.gt.velocity_global, [a["velocity"] for a in raw["ann_infos"]])
    rot = (_pose(lidar["ego_pose"]) @ _pose(lidar["calibrated_sensor"]))[:3, :3]
    v = np.array([a["velocity"] for a in raw["ann_infos"]])
    v[:, 2] = 0.0
    np.testing.assert_allclose(info.gt.velocity, (v @ rot)[:, :2], atol=1e-12)
    assert list(info.gt.category) == [a["category_name"] for a in raw["ann_infos"]]


# -- legacy (mmdet3d < 1.1 "infos") ---------------------------------------------------------------------------
def _legacy_from_v2(raw_v2: dict) -> dict:
    d = raw_v2["data_list"][0]
    names = sorted(raw_v2["metainfo"]["categories"], key=raw_v2["metainfo"]["categories"].get)

    def qt(matrix):
        m = np.array(matrix)
        q = Quaternion(matrix=m[:3, :3], atol=1e-6)
        return [q.w, q.x, q.y, q.z], m[:3, 3].tolist()

    l2e_q, l2e_t = qt(d["lidar_points"]["lidar2ego"])
    e2g_q, e2g_t = qt(d["ego2global"])
    cams = {}
    for channel, cam in d["images"].items():
        cam2lidar = np.linalg.inv(np.array(cam["lidar2cam"]))
        cams[channel] = {"data_path": "samples/" + cam["img_path"], "cam_intrinsic": np.array(cam["cam2img"]),
                         "sensor2lidar_rotation": cam2lidar[:3, :3], "sensor2lidar_translation": cam2lidar[:3, 3],
                         "sample_data_token": cam["sample_data_token"], "timestamp": int(cam["timestamp"] * 1e6)}
    inst = d["instances"]
    return {"metadata": {"version": "v1.0-mini"}, "infos": [{
        "token": d["token"], "timestamp": int(round(d["timestamp"] * 1e6)),
        "lidar_path": d["lidar_points"]["lidar_path"],
        "lidar2ego_rotation": l2e_q, "lidar2ego_translation": l2e_t,
        "ego2global_rotation": e2g_q, "ego2global_translation": e2g_t, "cams": cams,
        "gt_boxes": np.array([i["bbox_3d"] for i in inst]),
        "gt_names": np.array([names[i["bbox_label_3d"]] if i["bbox_label_3d"] >= 0 else "animal" for i in inst]),
        "gt_velocity": np.array([i["velocity"] for i in inst]),
        "num_lidar_pts": np.array([i["num_lidar_pts"] for i in inst]),
        "num_radar_pts": np.array([i["num_radar_pts"] for i in inst]),
        "valid_flag": np.array([i["bbox_3d_isvalid"] for i in inst]),
    }]}


def test_legacy_infos_give_the_same_sample(demo_pkl, tmp_path):
    raw = _raw(demo_pkl)
    legacy = _legacy_from_v2(raw)
    path = tmp_path / "legacy.pkl"
    path.write_bytes(pickle.dumps(legacy))
    (ours,) = load_info_pkl(path)
    (ref,) = load_info_pkl(demo_pkl)
    assert info_format(legacy) == "legacy"
    assert ours.channels == ref.channels and ours.token == ref.token
    for a, b in zip(ours.cameras, ref.cameras):
        np.testing.assert_allclose(a.lidar2img, b.lidar2img, rtol=1e-10, atol=1e-7)
        assert (a.height, a.width) == (900, 1600)
    np.testing.assert_allclose(ours.lidar.lidar2ego, ref.lidar.lidar2ego, atol=1e-6)
    np.testing.assert_allclose(ours.lidar.ego2global, ref.lidar.ego2global, atol=1e-6)
    np.testing.assert_array_equal(ours.gt.boxes, ref.gt.boxes)
    np.testing.assert_array_equal(ours.gt.detection_name, ref.gt.detection_name)
    # mmdet3d 0.x boxes: [x, y, z, w, l, h, -yaw - pi/2]
    old = copy.deepcopy(legacy)
    b = old["infos"][0]["gt_boxes"]
    old["infos"][0]["gt_boxes"] = np.c_[b[:, :3], b[:, 4], b[:, 3], b[:, 5], -b[:, 6] - np.pi / 2]
    (converted,) = load_info_pkl(old, legacy_boxes=True)
    np.testing.assert_allclose(converted.gt.boxes[:, :6], ref.gt.boxes[:, :6])
    np.testing.assert_allclose(np.angle(np.exp(1j * (converted.gt.boxes[:, 6] - ref.gt.boxes[:, 6]))), 0, atol=1e-12)
    # without a nuScenes version and sizes the image size must be given
    del old["metadata"]
    with pytest.raises(DatasetError, match=r"sample 'ca9a282c9e77460f8360f564131a8af5'.*height/width.*image_size"):
        load_info_pkl(old)
    (sized,) = load_info_pkl(old, image_size=(450, 800))
    assert sized.image_sizes.tolist() == [[450, 800]] * 6


# -- safety and errors ---------------------------------------------------------------------------------------
class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_restricted_unpickler_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"data_list": [_Payload(marker)]}))
    with pytest.raises(DatasetError, match=r"evil\.pkl: the pickle references (posix|nt|os)\.system"):
        unpickle_info(path)
    assert not marker.exists()
    path.write_bytes(pickle.dumps({"x": np.arange(3), "y": np.float32(2.5), "z": {1, 2}}))
    obj = unpickle_info(path)
    np.testing.assert_array_equal(obj["x"], [0, 1, 2])
    assert obj["y"] == np.float32(2.5) and obj["z"] == {1, 2}


def test_load_info_pkl_joins_data_root(demo_pkl, mmdet3d_demo_dir):
    (info,) = load_info_pkl(demo_pkl, data_root=mmdet3d_demo_dir)
    for cam in info.cameras:
        assert Path(cam.filename).is_file() and Path(cam.filename).parent == mmdet3d_demo_dir
    assert Path(info.lidar.filename).is_file()


def test_pkl_errors(tmp_path, demo_pkl):
    with pytest.raises(DatasetError, match="info pkl not found"):
        load_info_pkl(tmp_path / "nope.pkl")
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(demo_pkl.read_bytes()[:1000])
    with pytest.raises(DatasetError, match=r"bad\.pkl: not a readable pickle"):
        load_info_pkl(bad)
    with pytest.raises(DatasetError, match="unrecognised info layout"):
        load_info_pkl({"samples": []})
    raw = _raw(demo_pkl)
    del raw["data_list"][0]["ego2global"]
    with pytest.raises(DatasetError, match="sample 'ca9a282c9e77460f8360f564131a8af5': field 'ego2global'"):
        load_info_pkl(raw)
    raw = _raw(demo_pkl)
    raw["data_list"][0]["images"]["CAM_BACK"]["cam2img"] = [[1.0, 0.0], [0.0, 1.0]]
    with pytest.raises(DatasetError, match=r"field 'images\.CAM_BACK\.cam2img'.*\(3, 3\)"):
        load_info_pkl(raw)
    raw = _raw(demo_pkl)
    raw["metainfo"]["dataset"] = "other"
    with pytest.raises(DatasetError, match="image_size"):
        load_info_pkl(raw)
