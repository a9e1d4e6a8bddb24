"""NuScenesTables / splits / load_sample against the official nuscenes-devkit and hand-derived values."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from depthlabels.data import (
    DETECTION_CLASSES,
    NuScenesTables,
    iter_samples,
    load_sample,
    official_splits,
    split_scenes,
)
from depthlabels.data.categories import CATEGORY_TO_DETECTION, category_to_detection_name
from depthlabels.errors import ConfigError, DatasetError
from tests._devkit import run_devkit
from tests.conftest import require_path
from tests.data._tiny_dataroot import VERSION as TINY_VERSION
from tests.data._tiny_dataroot import write_tiny_dataroot

LYFT_VERSION = "v1.01-train"


@pytest.fixture(scope="module")
def lyft_root(fixtures_dir: Path) -> Path:
    return require_path(fixtures_dir / "lyft-real" / "v1.01-train")


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    return write_tiny_dataroot(tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def tiny(tiny_root: Path) -> NuScenesTables:
    return NuScenesTables(tiny_root, TINY_VERSION)


@pytest.fixture(scope="module")
def lyft(lyft_root: Path) -> NuScenesTables:
    return NuScenesTables(lyft_root, LYFT_VERSION)


def _synth_root(tmp_path_factory) -> Path:
    """A small synthetic dataroot from depthlabels.data.synth."""
    from depthlabels.data.synth import write_synthetic_dataset

    out = tmp_path_factory.mktemp("synth")
    write_synthetic_dataset(out, scenes=2, samples=5, seed=0)
    return out


def _version_of(root: Path) -> str:
    folders = [p.name for p in root.iterdir() if p.is_dir() and (p / "sample.json").exists()]
    assert len(folders) == 1, folders
    return folders[0]


# -- devkit parity ---------------------------------------------------------------------------------
@pytest.fixture(scope="module", params=["lyft", "tiny", "synth"])
def parity_case(request, tmp_path_factory):
    if request.param == "lyft":
        root, version = request.getfixturevalue("lyft_root"), LYFT_VERSION
    elif request.param == "tiny":
        root, version = request.getfixturevalue("tiny_root"), TINY_VERSION
    else:
        root = _synth_root(tmp_path_factory)
        version = _version_of(root)
    dump = run_devkit("reader_dump.py", str(root), version)
    return NuScenesTables(root, version), dump


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.devkit
def test_same_samples_in_scene_time_order(parity_case):
    tables, dump = parity_case
    expected = [s["token"] for s in sorted(dump["samples"], key=lambda s: (s["scene_name"], s["timestamp"]))]
    assert tables.sample_tokens() == expected
    assert len(tables) == len(dump["samples"])


@pytest.mark.devkit
def test_cameras_lidar2img_and_lidar_pose_match_devkit(parity_case):
    tables, dump = parity_case
    for ref in dump["samples"]:
        info = load_sample(tables, ref["token"], classes=None, min_points=None)
        assert info.timestamp == ref["timestamp"] and info.scene_name == ref["scene_name"]
        assert set(info.channels) == set(ref["cameras"])
        assert list(info.channels) == [c for c in tables.channels() if c in ref["cameras"]]
        assert info.lidar.filename == ref["lidar_filename"]
        np.testing.assert_allclose(info.lidar.lidar2ego, ref["lidar2ego"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(info.lidar.ego2global, ref["ego2global"], rtol=1e-13, atol=1e-9)
        for cam in info.cameras:
            rc = ref["cameras"][cam.channel]
            assert (cam.filename, cam.width, cam.height, cam.token) == (rc["filename"], rc["width"], rc["height"],
                                                                       rc["token"])
            np.testing.assert_array_equal(cam.intrinsic, rc["intrinsic"])
            np.testing.assert_allclose(cam.lidar2cam, rc["lidar2cam"], rtol=0, atol=1e-9)
            np.testing.assert_allclose(cam.lidar2img, rc["lidar2img"], rtol=1e-12, atol=1e-7)


@pytest.mark.devkit
def test_boxes_and_labels_match_devkit_lidar_frame_boxes(parity_case):
    tables, dump = parity_case
    total = 0
    for ref in dump["samples"]:
        gt = load_sample(tables, ref["token"], classes=None, min_points=None).gt
        anns = ref["annotations"]
        assert list(gt.token) == [a["token"] for a in anns]
        total += len(anns)
        if not anns:
            continue
        center = np.array([a["center"] for a in anns])
        lwh = np.array([a["wlh"] for a in anns])[:, [1, 0, 2]]
        np.testing.assert_allclose(gt.boxes[:, :3], center, rtol=0, atol=1e-9)
        np.testing.assert_allclose(gt.boxes[:, 3:6], lwh, rtol=0, atol=0)
        # yaw = heading of the box's x axis in the LiDAR x-y plane (the devkit's quaternion_yaw);
        # pyquaternion's z-y'-x'' yaw (mmdet3d's converter) differs by O(pitch * roll) when the
        # LiDAR is tilted: ~1e-4 rad on Lyft
        np.testing.assert_allclose(_wrap(gt.boxes[:, 6] - np.array([a["yaw"] for a in anns])), 0, atol=1e-9)
        ypr = np.array([a["yaw_pitch_roll"] for a in anns])
        np.testing.assert_allclose(_wrap(gt.boxes[:, 6] - ypr[:, 0]), 0, atol=2e-3)
        for field in ("category", "detection_name", "attribute", "visibility", "instance_token"):
            assert list(getattr(gt, field)) == [a[field] for a in anns], field
        assert gt.num_lidar_pts.tolist() == [a["num_lidar_pts"] for a in anns]
        assert gt.num_radar_pts.tolist() == [a["num_radar_pts"] for a in anns]
    assert total > 0


@pytest.mark.devkit
def test_velocities_match_devkit_box_velocity_bitwise(parity_case):
    tables, dump = parity_case
    compared = nan_rows = 0
    for ref in dump["samples"]:
        info = load_sample(tables, ref["token"], classes=None, min_points=None)
        lidar2global_rot = (info.lidar.ego2global @ info.lidar.lidar2ego)[:3, :3]
        for i, ann in enumerate(ref["annotations"]):
            ours = info.gt.velocity_global[i]
            if ann["velocity"] == "error":
                # the devkit raises KeyError on a link to an absent annotation; we treat it as absent
                a = tables.get("sample_annotation", ann["token"])
                assert not (a["prev"] in tables.rows("sample_annotation") or a["next"] in
                            tables.rows("sample_annotation"))
                assert np.all(np.isnan(ours))
                continue
            np.testing.assert_array_equal(ours, np.array(ann["velocity"], dtype=np.float64))
            np.testing.assert_array_equal(tables.box_velocity(ann["token"]), ours)
            compared += 1
            nan_rows += bool(np.isnan(ours).any())
            # LiDAR-frame velocity: the global (vx, vy, 0) rotated into the LiDAR frame
            expected = (lidar2global_rot.T @ np.array([ours[0], ours[1], 0.0]))[:2]
            np.testing.assert_allclose(info.gt.velocity[i], expected, rtol=0, atol=1e-12)
    if tables.version != LYFT_VERSION:  # the Lyft subset's links all point outside it
        assert compared > 0 and 0 < nan_rows < compared


@pytest.mark.devkit
def test_splits_json_and_category_mapping_equal_devkit():
    ref = run_devkit("reader_constants.py")
    ours = official_splits()
    assert set(ours) == {"train", "val", "test", "mini_train", "mini_val"}
    for name, scenes in ours.items():
        assert list(scenes) == ref["splits"][name], name
    assert list(DETECTION_CLASSES) == ref["detection_names"]
    for category, detection in ref["category_to_detection"].items():
        assert category_to_detection_name(category) == detection, category
    assert set(CATEGORY_TO_DETECTION) == {c for c, d in ref["category_to_detection"].items() if d is not None}


# -- tables API ------------------------------------------------------------------------------------
def test_lyft_camera_set_comes_from_the_data(lyft):
    assert lyft.channels() == ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
                               "CAM_BACK_RIGHT", "CAM_FRONT_ZOOMED")
    assert lyft.lidar_channel == "LIDAR_TOP"
    info = load_sample(lyft, lyft.sample_tokens()[0])
    assert info.channels == lyft.channels()
    assert info.lidar2img.shape == (7, 4, 4)
    assert info.image_sizes.tolist() == [[1080, 1920]] * 7
    # Lyft annotations carry num_lidar_pts = -1 and 0 radar points: the default filter drops them
    assert len(info.gt) == 0
    assert len(load_sample(lyft, lyft.sample_tokens()[0], classes=None, min_points=None).gt) == 4


def test_get_table_and_errors(tiny):
    sample = tiny.get("sample", "sample-0-1")
    assert sample["prev"] == "sample-0-0" and sample["scene_token"] == "scene-0"
    sample["prev"] = "changed"  # a copy: the tables are not touched
    assert tiny.get("sample", "sample-0-1")["prev"] == "sample-0-0"
    assert [r["token"] for r in tiny.table("scene")] == ["scene-0", "scene-1"]
    with pytest.raises(DatasetError, match=r"sample\.json.*'nope'"):
        tiny.get("sample", "nope")
    with pytest.raises(DatasetError, match="unknown table 'samples'"):
        tiny.get("samples", "sample-0-1")
    with pytest.raises(DatasetError, match="unknown table"):
        tiny.table("lidarseg")
    assert tiny.scene_of_sample("sample-1-2")["name"] == "tiny-scene-0001"
    sd = tiny.sample_data("sample-0-0", "CAM_BACK")
    assert sd["channel"] == "CAM_BACK" and sd["is_key_frame"] and sd["sample_token"] == "sample-0-0"
    with pytest.raises(DatasetError, match="no keyframe for channel 'CAM_FRONT_ZOOMED'"):
        tiny.sample_data("sample-0-0", "CAM_FRONT_ZOOMED")
    anns = tiny.sample_annotations("sample-0-0")
    assert [a["sample_token"] for a in anns] == ["sample-0-0"] * len(anns) and len(anns) == 4


def test_channels_in_nuscenes_order_and_keyframes_only(tiny, tiny_root):
    # the sensor table lists CAM_BACK_RIGHT third; channels() uses the usual nuScenes order
    assert tiny.channels() == ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
                               "CAM_BACK_RIGHT")
    keyframes = tiny.table("sample_data")
    assert all(r["is_key_frame"] for r in keyframes) and len(keyframes) == 7 * 8
    assert len(tiny.table("ego_pose")) == 7 * 8
    full = NuScenesTables(tiny_root, TINY_VERSION, keyframes_only=False)
    assert len(full.table("sample_data")) == 7 * 9 and len(full.table("ego_pose")) == 7 * 9
    sweep = next(r["token"] for r in full.table("sample_data") if not r["is_key_frame"])
    with pytest.raises(DatasetError, match="only keyframe"):
        tiny.get("sample_data", sweep)
    assert full.get("sample_data", sweep)["channel"] == "LIDAR_TOP"
    with pytest.raises(DatasetError, match="no lidar sensor with channel 'LIDAR_FRONT'"):
        NuScenesTables(tiny_root, TINY_VERSION, lidar_channel="LIDAR_FRONT")


def test_box_velocity_hand_derived(tiny):
    # tiny car (instance 0 of each scene) moves +5 m, -2 m per sample; samples 0.5 s apart,
    # except a 4 s gap between samples 1 and 2 of scene 0
    def car(sample):
        return next(a["token"] for a in tiny.sample_annotations(sample) if a["instance_token"] in ("inst-0", "inst-7"))

    np.testing.assert_allclose(tiny.box_velocity(car("sample-1-0")), [10.0, -4.0, 0.0])  # next only, 0.5 s
    np.testing.assert_allclose(tiny.box_velocity(car("sample-1-1")), [10.0, -4.0, 0.0])  # centred, 1.0 s
    np.testing.assert_allclose(tiny.box_velocity(car("sample-0-0")), [10.0, -4.0, 0.0])
    np.testing.assert_allclose(tiny.box_velocity(car("sample-0-3")), [10.0, -4.0, 0.0])  # prev only, 0.5 s
    assert np.all(np.isnan(tiny.box_velocity(car("sample-0-1"))))  # centred over 5 s > 2 x 1.5 s
    assert np.all(np.isnan(tiny.box_velocity(car("sample-0-2"))))
    # a larger max_time_diff allows the centred difference across the gap: (+10 m, -4 m) / 5 s
    np.testing.assert_allclose(tiny.box_velocity(car("sample-0-1"), max_time_diff=3.0), [2.0, -0.8, 0.0])
    barrier = next(a["token"] for a in tiny.sample_annotations("sample-0-0") if a["instance_token"] == "inst-3")
    assert np.all(np.isnan(tiny.box_velocity(barrier)))  # a single annotation
    toks = [car("sample-1-0"), barrier]
    np.testing.assert_array_equal(tiny.box_velocities(toks), np.stack([tiny.box_velocity(t) for t in toks]))


def test_default_filter_is_detection_classes_with_points(tiny):
    checked = 0
    for info in iter_samples(tiny):
        records = tiny.sample_annotations(info.token)
        cats = {r["token"]: tiny.get("category", tiny.get("instance", r["instance_token"])["category_token"])["name"]
                for r in records}
        expected = [r["token"] for r in records
                    if category_to_detection_name(cats[r["token"]]) in DETECTION_CLASSES
                    and r["num_lidar_pts"] + r["num_radar_pts"] >= 1]
        assert list(info.gt.token) == expected
        assert set(info.gt.detection_name) <= set(DETECTION_CLASSES)
        checked += len(records) - len(expected)
    assert checked > 0  # the filter did drop boxes
    token = "sample-1-1"
    cars = load_sample(tiny, token, classes=("car",), min_points=None).gt
    assert set(cars.detection_name) == {"car"} and len(cars) == 1
    everything = load_sample(tiny, token, classes=None, min_points=None).gt
    assert len(everything) == len(tiny.sample_annotations(token))
    assert "" in set(everything.detection_name)  # animal / debris have no detection class
    many = load_sample(tiny, token, classes=None, min_points=20).gt
    assert np.all(many.num_points >= 20) and len(many) < len(everything)


def test_load_sample_camera_selection(tiny):
    info = load_sample(tiny, "sample-0-0", cameras=["CAM_BACK", "CAM_FRONT"])
    assert info.channels == ("CAM_BACK", "CAM_FRONT")
    assert info.camera("CAM_FRONT").image_size == (900, 1600)
    with pytest.raises(DatasetError, match="no camera 'CAM_BACK_LEFT'"):
        info.camera("CAM_BACK_LEFT")
    with pytest.raises(DatasetError, match="not a camera"):
        load_sample(tiny, "sample-0-0", cameras=["RADAR_FRONT"])
    with pytest.raises(DatasetError, match="no keyframe for channel 'CAM_X'"):
        load_sample(tiny, "sample-0-0", cameras=["CAM_X"])
    with pytest.raises(DatasetError, match="'sample-9-9'"):
        load_sample(tiny, "sample-9-9")


def test_lidar2img_uses_each_cameras_own_ego_pose(tiny):
    from depthlabels.geometry import transform_matrix

    info = load_sample(tiny, "sample-1-1")
    for cam in info.cameras:
        sd, calib, pose = tiny.sensor_records("sample-1-1", cam.channel)
        assert pose["token"] != tiny.sample_data("sample-1-1", "LIDAR_TOP")["ego_pose_token"]
        global2cam = transform_matrix(calib["rotation"], calib["translation"], inverse=True) @ transform_matrix(
            pose["rotation"], pose["translation"], inverse=True)
        np.testing.assert_allclose(cam.lidar2cam, global2cam @ info.lidar.lidar2global, atol=1e-9)
        wrong = transform_matrix(calib["rotation"], calib["translation"], inverse=True) @ np.linalg.inv(
            info.lidar.ego2global) @ info.lidar.lidar2global
        assert not np.allclose(cam.lidar2cam, wrong, atol=1e-6)  # the poses differ in this data


# -- splits ----------------------------------------------------------------------------------------
def test_official_splits_per_version():
    assert len(split_scenes("train", "v1.0-trainval")) == 700
    assert len(split_scenes("val", "v1.0-trainval")) == 150
    assert len(split_scenes("test", "v1.0-test")) == 150
    assert split_scenes("mini_val", "v1.0-mini") == ["scene-0103", "scene-0916"]
    assert len(split_scenes("mini_train", "v1.0-mini")) == 8
    for split, version in (("val", "v1.0-mini"), ("mini_train", "v1.0-trainval"), ("train", "v1.0-test"),
                           ("test", "v1.0-trainval"), ("train", "v1.01-train")):
        with pytest.raises(ConfigError, match=f"'{split}' is not a split of version"):
            split_scenes(split, version)
    with pytest.raises(ConfigError, match="unknown split 'trian'"):
        split_scenes("trian", "v1.0-trainval")


def test_official_split_on_a_dataroot_without_it(tiny):
    with pytest.raises(ConfigError, match="has no official splits"):
        tiny.sample_tokens("val")


def test_dataroot_splits_json_overrides(tiny_root, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(tiny_root, root)
    (root / TINY_VERSION / "splits.json").write_text(json.dumps({"train": ["tiny-scene-0000"],
                                                                  "val": ["tiny-scene-0001"]}))
    tables = NuScenesTables(root, TINY_VERSION)
    assert tables.sample_tokens("val") == ["sample-1-0", "sample-1-1", "sample-1-2"]
    assert tables.sample_tokens("train") == [f"sample-0-{k}" for k in range(4)]
    assert [s.token for s in iter_samples(tables, "val")] == tables.sample_tokens("val")
    assert split_scenes("val", TINY_VERSION, root) == ["tiny-scene-0001"]
    (root / TINY_VERSION / "splits.json").write_text(json.dumps({"val": ["tiny-scene-0009"]}))
    with pytest.raises(DatasetError, match="absent from scene.json"):
        tables.sample_tokens("val")
    (root / TINY_VERSION / "splits.json").write_text(json.dumps({"val": "tiny-scene-0001"}))
    with pytest.raises(DatasetError, match=r"splits\.json: split 'val': expected a list"):
        tables.sample_tokens("val")


def test_custom_split_file_of_scenes_and_tokens(tiny, tmp_path):
    path = tmp_path / "split.txt"
    path.write_text("# my split\ntiny-scene-0001\n\nsample-0-2  # one sample of scene 0\n")
    assert tiny.sample_tokens(path) == ["sample-0-2", "sample-1-0", "sample-1-1", "sample-1-2"]
    assert tiny.sample_tokens(str(path)) == tiny.sample_tokens(path)
    assert tiny.sample_tokens(["sample-1-1", "sample-0-0"]) == ["sample-0-0", "sample-1-1"]
    path.write_text("tiny-scene-0001\nscene-0103\n")
    with pytest.raises(DatasetError, match=r"split\.txt: 1 of 2 entries that are neither .* line 2: 'scene-0103'"):
        tiny.sample_tokens(path, strict=True)
    warnings = []
    assert tiny.sample_tokens(path, warn=warnings.append) == ["sample-1-0", "sample-1-1", "sample-1-2"]
    assert len(warnings) == 1 and "line 2: 'scene-0103'" in warnings[0] and "the 1 present are used" in warnings[0]
    path.write_text("scene-0103\n")
    with pytest.raises(DatasetError, match="none of its entries is present"):
        tiny.sample_tokens(path)
    with pytest.raises(ConfigError, match="unknown split"):
        tiny.sample_tokens(str(tmp_path / "missing.txt"))

