"""The synthetic nuScenes generator: determinism, schema, content, detections, sensor files, CLI, devkit."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pyquaternion import Quaternion

from depthlabels.data.categories import CATEGORY_TO_DETECTION
from depthlabels.data.splits import split_scenes
from depthlabels.data.synth import (
    TABLE_NAMES,
    DetectionNoise,
    SyntheticDataset,
    annotation_velocities,
    synthetic_results,
    synthetic_tables,
    write_results_document,
    write_sensor_files,
    write_synthetic_dataset,
    write_tables,
)
from depthlabels.errors import ConfigError
from tests._devkit import run_devkit

# per-table: field -> python type(s) of its JSON value in real nuScenes v1.0
SCHEMA = {
    "attribute": {"token": str, "name": str, "description": str},
    "calibrated_sensor": {"token": str, "sensor_token": str, "translation": list, "rotation": list,
                          "camera_intrinsic": list},
    "category": {"token": str, "name": str, "description": str},
    "ego_pose": {"token": str, "timestamp": int, "rotation": list, "translation": list},
    "instance": {"token": str, "category_token": str, "nbr_annotations": int, "first_annotation_token": str,
                 "last_annotation_token": str},
    "log": {"token": str, "logfile": str, "vehicle": str, "date_captured": str, "location": str},
    "map": {"category": str, "token": str, "filename": str, "log_tokens": list},
    "sample": {"token": str, "timestamp": int, "prev": str, "next": str, "scene_token": str},
    "sample_annotation": {"token": str, "sample_token": str, "instance_token": str, "visibility_token": str,
                          "attribute_tokens": list, "translation": list, "size": list, "rotation": list,
                          "prev": str, "next": str, "num_lidar_pts": int, "num_radar_pts": int},
    "sample_data": {"token": str, "sample_token": str, "ego_pose_token": str, "calibrated_sensor_token": str,
                    "timestamp": int, "fileformat": str, "is_key_frame": bool, "height": int, "width": int,
                    "filename": str, "prev": str, "next": str},
    "scene": {"token": str, "log_token": str, "nbr_samples": int, "first_sample_token": str,
              "last_sample_token": str, "name": str, "description": str},
    "sensor": {"token": str, "channel": str, "modality": str},
    "visibility": {"description": str, "token": str, "level": str},
}
CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    """A 2-scene v1.0-mini dataroot with results (no sensor files)."""
    return write_synthetic_dataset(tmp_path_factory.mktemp("synth"), scenes=2, samples=8, seed=3)


@pytest.fixture(scope="module")
def tables(synth_root) -> dict[str, list[dict]]:
    return {name: json.loads((synth_root / "v1.0-mini" / f"{name}.json").read_text()) for name in TABLE_NAMES}


@pytest.fixture(scope="module")
def results(synth_root) -> dict:
    return json.loads((synth_root / "results.json").read_text())


@pytest.fixture(scope="module")
def sensor_root(tmp_path_factory) -> Path:
    """A tiny dataroot with LiDAR files and images (1 scene, 2 keyframes, 1 sweep between)."""
    return write_synthetic_dataset(tmp_path_factory.mktemp("sensors"), scenes=1, samples=2, seed=5, lidar=True,
                                   images=True, results=False)


def _by_token(records):
    return {r["token"]: r for r in records}


def _channel_of(tables):
    sensors = _by_token(tables["sensor"])
    return {c["token"]: sensors[c["sensor_token"]]["channel"] for c in tables["calibrated_sensor"]}


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ---- determinism -------------------------------------------------------------------------------

def test_same_seed_same_bytes(tmp_path):
    kwargs = dict(scenes=2, samples=2, seed=11, lidar=True, images=True, sweeps=1)
    a = _files(write_synthetic_dataset(tmp_path / "a", **kwargs))
    b = _files(write_synthetic_dataset(tmp_path / "b", **kwargs))
    assert sorted(a) == sorted(b)
    assert any(name.endswith(".pcd.bin") for name in a) and any(name.endswith(".jpg") for name in a)
    assert "results.json" in a
    for name in a:
        assert a[name] == b[name], name
    c = _files(write_synthetic_dataset(tmp_path / "c", **{**kwargs, "seed": 12}))
    assert c["v1.0-mini/sample_annotation.json"] != a["v1.0-mini/sample_annotation.json"]


def test_scene_content_depends_only_on_seed_and_index():
    small = synthetic_tables(2, 3, seed=4)
    large = synthetic_tables(4, 3, seed=4, val_scenes=1)
    # scene 0 (sorted by name) has the same annotations in both sets
    first = lambda ds: [a["translation"] for a in ds.tables["sample_annotation"]  # noqa: E731
                        if a["sample_token"] in {s["token"] for s in ds.tables["sample"]
                                                 if s["scene_token"] == ds.tables["scene"][0]["token"]}]
    assert first(small) == first(large)


# ---- schema ------------------------------------------------------------------------------------

def test_fields_and_types_match_the_nuscenes_schema(tables):
    for name, fields in SCHEMA.items():
        assert tables[name], name
        for record in tables[name]:
            assert set(record) == set(fields), (name, set(record) ^ set(fields))
            for field, kind in fields.items():
                assert isinstance(record[field], kind), (name, field, record[field])
                if kind is int:
                    assert not isinstance(record[field], bool), (name, field)


def test_field_names_match_the_real_lyft_tables(tables, fixtures_dir):
    root = fixtures_dir / "lyft-real" / "v1.01-train" / "v1.01-train"
    for name in TABLE_NAMES:
        real = json.loads((root / f"{name}.json").read_text())
        assert set(real[0]) == set(tables[name][0]), (name, set(real[0]) ^ set(tables[name][0]))


def test_tokens_are_unique_32_hex(tables):
    for name in TABLE_NAMES:
        tokens = [r["token"] for r in tables[name]]
        assert len(tokens) == len(set(tokens)), name
        if name != "visibility":  # nuScenes visibility tokens are "1".."4"
            assert all(len(t) == 32 and int(t, 16) >= 0 for t in tokens), name
    assert sorted(r["token"] for r in tables["visibility"]) == ["1", "2", "3", "4"]


def test_every_referenced_token_exists(tables, synth_root):
    idx = {name: _by_token(tables[name]) for name in TABLE_NAMES}

    def ok(table, token, empty=False):
        return (empty and token == "") or token in idx[table]

    for s in tables["scene"]:
        assert ok("log", s["log_token"])
        assert ok("sample", s["first_sample_token"]) and ok("sample", s["last_sample_token"])
    for s in tables["sample"]:
        assert ok("scene", s["scene_token"]) and ok("sample", s["prev"], True) and ok("sample", s["next"], True)
    for sd in tables["sample_data"]:
        assert ok("sample", sd["sample_token"]) and ok("ego_pose", sd["ego_pose_token"])
        assert ok("calibrated_sensor", sd["calibrated_sensor_token"])
        assert ok("sample_data", sd["prev"], True) and ok("sample_data", sd["next"], True)
    for c in tables["calibrated_sensor"]:
        assert ok("sensor", c["sensor_token"])
    for i in tables["instance"]:
        assert ok("category", i["category_token"])
        assert ok("sample_annotation", i["first_annotation_token"])
        assert ok("sample_annotation", i["last_annotation_token"])
    for a in tables["sample_annotation"]:
        assert ok("sample", a["sample_token"]) and ok("instance", a["instance_token"])
        assert ok("visibility", a["visibility_token"])
        assert all(ok("attribute", t) for t in a["attribute_tokens"])
        assert ok("sample_annotation", a["prev"], True) and ok("sample_annotation", a["next"], True)
    logs_with_map = [t for m in tables["map"] for t in m["log_tokens"]]
    assert sorted(logs_with_map) == sorted(idx["log"])
    for m in tables["map"]:
        assert (synth_root / m["filename"]).is_file()
    # every pose / calibration is used
    assert {sd["ego_pose_token"] for sd in tables["sample_data"]} == set(idx["ego_pose"])
    assert {sd["calibrated_sensor_token"] for sd in tables["sample_data"]} == set(idx["calibrated_sensor"])


def test_linked_lists_are_consistent(tables):
    samples = _by_token(tables["sample"])
    anns = _by_token(tables["sample_annotation"])
    for scene in tables["scene"]:
        chain, token = [], scene["first_sample_token"]
        while token:
            chain.append(token)
            assert samples[token]["scene_token"] == scene["token"]
            token = samples[token]["next"]
        assert chain[-1] == scene["last_sample_token"] and len(chain) == scene["nbr_samples"]
        times = [samples[t]["timestamp"] for t in chain]
        assert all(0.49e6 < b - a < 0.51e6 for a, b in zip(times, times[1:]))  # 2 Hz keyframes
    for inst in tables["instance"]:
        chain, token = [], inst["first_annotation_token"]
        while token:
            assert anns[token]["instance_token"] == inst["token"]
            chain.append(token)
            nxt = anns[token]["next"]
            if nxt:
                assert anns[nxt]["prev"] == token
                assert samples[anns[nxt]["sample_token"]]["prev"] == anns[token]["sample_token"]
            token = nxt
        assert chain[-1] == inst["last_annotation_token"] and len(chain) == inst["nbr_annotations"]
    assert sum(i["nbr_annotations"] for i in tables["instance"]) == len(tables["sample_annotation"])
    # sample_data chains: one per (scene, channel), time-ordered, keyframes of every sample
    sds = _by_token(tables["sample_data"])
    channel = _channel_of(tables)
    heads = [sd for sd in tables["sample_data"] if sd["prev"] == ""]
    assert len(heads) == len(tables["scene"]) * 8
    for head in heads:
        token, last_t, keys = head["token"], -1, 0
        while token:
            sd = sds[token]
            assert sd["timestamp"] > last_t
            assert channel[sd["calibrated_sensor_token"]] == channel[head["calibrated_sensor_token"]]
            last_t, keys = sd["timestamp"], keys + sd["is_key_frame"]
            if not sd["is_key_frame"]:  # a sweep lies between two keyframes and belongs to the later one
                owner = samples[sd["sample_token"]]
                assert sd["filename"].startswith("sweeps/") and owner["prev"]
                assert samples[owner["prev"]]["timestamp"] < sd["timestamp"] < owner["timestamp"]
            token = sd["next"]
        scene = samples[head["sample_token"]]["scene_token"]
        assert keys == next(s["nbr_samples"] for s in tables["scene"] if s["token"] == scene)


# ---- content -------------------------------------------------------------------------------------

def test_rig_timing_and_calibration(tables):
    channel = _channel_of(tables)
    calibs = {}
    for c in tables["calibrated_sensor"]:
        calibs.setdefault(channel[c["token"]], []).append(c)
    assert sorted(calibs) == sorted(CAMERAS + ("LIDAR_TOP", "RADAR_FRONT"))
    for cam in CAMERAS:
        focal = [c["camera_intrinsic"][0][0] for c in calibs[cam]]
        expected = 809.0 if cam == "CAM_BACK" else 1266.0
        assert all(abs(f - expected) < 20 for f in focal), (cam, focal)
        assert len({json.dumps(c["translation"]) for c in calibs[cam]}) == len(tables["scene"])  # per-scene jitter
    assert all(c["camera_intrinsic"] == [] for c in calibs["LIDAR_TOP"])
    # LIDAR_TOP mounted like nuScenes: sensor x axis points to the ego's right
    rot = Quaternion(calibs["LIDAR_TOP"][0]["rotation"]).rotation_matrix
    assert rot[:, 0] @ np.array([0.0, -1.0, 0.0]) > 0.99
    # camera optical axes point along their nominal yaw
    yaw = {"CAM_FRONT": 0, "CAM_FRONT_LEFT": 55, "CAM_FRONT_RIGHT": -55, "CAM_BACK": 180, "CAM_BACK_LEFT": 110,
           "CAM_BACK_RIGHT": -110}
    for cam, deg in yaw.items():
        axis = Quaternion(calibs[cam][0]["rotation"]).rotation_matrix[:, 2]
        assert axis @ [math.cos(math.radians(deg)), math.sin(math.radians(deg)), 0.0] > 0.99, cam

    # cameras fire 0-50 ms from the LiDAR keyframe, each with its own ego pose
    poses = _by_token(tables["ego_pose"])
    key = {}
    for sd in tables["sample_data"]:
        if sd["is_key_frame"]:
            key[(sd["sample_token"], channel[sd["calibrated_sensor_token"]])] = sd
            assert poses[sd["ego_pose_token"]]["timestamp"] == sd["timestamp"]
            if channel[sd["calibrated_sensor_token"]].startswith("CAM"):
                assert (sd["width"], sd["height"], sd["fileformat"]) == (1600, 900, "jpg")
    offsets, moved = [], 0
    for s in tables["sample"]:
        lidar = key[(s["token"], "LIDAR_TOP")]
        assert lidar["timestamp"] == s["timestamp"]
        for cam in CAMERAS:
            sd = key[(s["token"], cam)]
            offsets.append(sd["timestamp"] - lidar["timestamp"])
            moved += poses[sd["ego_pose_token"]]["translation"] != poses[lidar["ego_pose_token"]]["translation"]
    offsets = np.abs(offsets)
    assert offsets.max() <= 50_000 and np.mean(offsets > 0) > 0.9
    assert moved > 0


def test_categories_attributes_and_visibility(tables):
    cats = {c["token"]: c["name"] for c in tables["category"]}
    attrs = {a["token"]: a["name"] for a in tables["attribute"]}
    inst_cat = {i["token"]: cats[i["category_token"]] for i in tables["instance"]}
    assert len(cats) == 23 and set(inst_cat.values()) == set(cats.values())  # all 23 used
    assert sorted(attrs.values()) == sorted([
        "vehicle.moving", "vehicle.parked", "vehicle.stopped", "cycle.with_rider", "cycle.without_rider",
        "pedestrian.moving", "pedestrian.standing", "pedestrian.sitting_lying_down"])
    seen_attrs = set()
    for a in tables["sample_annotation"]:
        cat = inst_cat[a["instance_token"]]
        names = [attrs[t] for t in a["attribute_tokens"]]
        assert len(names) <= 1
        if cat.startswith("human.pedestrian"):
            prefix = "pedestrian."
        elif cat in ("vehicle.bicycle", "vehicle.motorcycle"):
            prefix = "cycle."
        elif cat.startswith("vehicle."):
            prefix = "vehicle."
        else:
            prefix = None
        if prefix is None:
            assert names == [], (cat, names)
        else:
            assert len(names) == 1 and names[0].startswith(prefix), (cat, names)
        seen_attrs.update(names)
        assert a["visibility_token"] in "1234"
        w, l, h = a["size"]
        assert all(0.2 < x < 25 for x in (w, l, h))
        assert abs(a["translation"][2] - h / 2) < 0.2  # standing on the ground (global z = 0)
    assert len(seen_attrs) >= 6
    # realistic sizes: cars ~ 1.9 x 4.6 m, pedestrians ~ 1.75 m tall
    car = np.array([a["size"] for a in tables["sample_annotation"] if inst_cat[a["instance_token"]] == "vehicle.car"])
    assert np.allclose(car.mean(0), [1.95, 4.62, 1.73], atol=0.3)


def test_zero_point_and_single_annotation_cases(tables):
    anns = tables["sample_annotation"]
    zero = [a for a in anns if a["num_lidar_pts"] == 0 and a["num_radar_pts"] == 0]
    assert 0 < len(zero) < len(anns) / 2
    assert any(a["num_radar_pts"] > 0 for a in anns)
    single = [i for i in tables["instance"] if i["nbr_annotations"] == 1]
    assert single
    vel = annotation_velocities(tables)
    assert all(np.isnan(vel[i["first_annotation_token"]]).all() for i in single)
    multi = [i for i in tables["instance"] if i["nbr_annotations"] > 2]
    assert all(np.isfinite(vel[i["first_annotation_token"]]).all() for i in multi)
    assert any(np.linalg.norm(vel[i["first_annotation_token"]][:2]) > 2 for i in multi)  # some move


def _box_local(ann, point):
    return Quaternion(ann["rotation"]).inverse.rotate(np.asarray(point) - np.asarray(ann["translation"]))


def test_bicycles_parked_inside_racks(tables):
    cats = {c["token"]: c["name"] for c in tables["category"]}
    inst_cat = {i["token"]: cats[i["category_token"]] for i in tables["instance"]}
    attrs = {a["token"]: a["name"] for a in tables["attribute"]}
    by_sample: dict[str, list[dict]] = {}
    for a in tables["sample_annotation"]:
        by_sample.setdefault(a["sample_token"], []).append(a)
    in_rack = 0
    for anns in by_sample.values():
        racks = [a for a in anns if inst_cat[a["instance_token"]] == "static_object.bicycle_rack"]
        for bike in (a for a in anns if inst_cat[a["instance_token"]] == "vehicle.bicycle"):
            for rack in racks:
                x, y, z = _box_local(rack, bike["translation"])
                w, l, h = rack["size"]
                if abs(x) <= l / 2 and abs(y) <= w / 2 and abs(z) <= h / 2:
                    in_rack += 1
                    assert [attrs[t] for t in bike["attribute_tokens"]] == ["cycle.without_rider"]
    assert in_rack >= 2


def test_a_box_straddles_a_side_cameras_image_plane(tables):
    poses, calibs = _by_token(tables["ego_pose"]), _by_token(tables["calibrated_sensor"])
    channel = _channel_of(tables)
    by_sample: dict[str, list[dict]] = {}
    for a in tables["sample_annotation"]:
        by_sample.setdefault(a["sample_token"], []).append(a)
    straddles = 0
    for sd in tables["sample_data"]:
        if not (sd["is_key_frame"] and channel[sd["calibrated_sensor_token"]] in CAMERAS[1:3] + CAMERAS[4:]):
            continue
        pose, cal = poses[sd["ego_pose_token"]], calibs[sd["calibrated_sensor_token"]]
        for a in by_sample[sd["sample_token"]]:
            w, l, h = a["size"]
            corners = np.array([[sx * l / 2, sy * w / 2, sz * h / 2]
                                for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)])
            glob = [Quaternion(a["rotation"]).rotate(c) + a["translation"] for c in corners]
            ego = [Quaternion(pose["rotation"]).inverse.rotate(g - np.asarray(pose["translation"])) for g in glob]
            cam = np.array([Quaternion(cal["rotation"]).inverse.rotate(e - np.asarray(cal["translation"]))
                            for e in ego])
            if cam[:, 2].min() < 0 < cam[:, 2].max() and np.hypot(*np.mean(cam, 0)[[0, 2]]) < 5:
                straddles += 1
    assert straddles >= len(tables["sample"])  # the car beside the ego, in every sample


def test_splits_use_official_scene_names(synth_root, tables):
    splits = json.loads((synth_root / "v1.0-mini" / "splits.json").read_text())
    assert set(splits) == {"train", "val"}
    assert set(splits["val"]) <= set(split_scenes("mini_val", "v1.0-mini"))
    assert set(splits["train"]) <= set(split_scenes("mini_train", "v1.0-mini"))
    assert sorted(splits["train"] + splits["val"]) == sorted(s["name"] for s in tables["scene"])
    assert len(splits["val"]) == 1


def test_trainval_names_and_overflow():
    from depthlabels.data.synth._dataset import _scene_names

    train, val = _scene_names("v1.0-trainval", 860, None)
    assert len(val) == 150 and set(val) == set(split_scenes("val", "v1.0-trainval"))
    official_train = set(split_scenes("train", "v1.0-trainval"))
    assert len(train) == 710 and len(set(train) & official_train) == 700
    overflow = sorted(set(train) - official_train)
    assert overflow[0] == "scene-1111" and len(overflow) == 10
    ds = synthetic_tables(3, 1, version="v1.0-trainval")
    assert ds.eval_set == "val" and len(ds.splits["val"]) == 2
    assert set(ds.splits["val"]) <= set(split_scenes("val", "v1.0-trainval"))


@pytest.mark.parametrize("kwargs, field", [
    ({"version": "v1.0-test"}, "version"),
    ({"scenes": 0}, "scenes"),
    ({"samples": 0}, "samples"),
    ({"seed": -1}, "seed"),
    ({"sweeps": -1}, "sweeps"),
    ({"boxes_per_sample": 0.0}, "boxes_per_sample"),
    ({"val_scenes": 3}, "val_scenes"),
    ({"scenes": 3, "val_scenes": 3}, "val_scenes"),
])
def test_bad_arguments_raise_config_error(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        synthetic_tables(**{"scenes": 2, **kwargs})


# ---- detections --------------------------------------------------------------------------------

def test_results_format(results, tables, synth_root):
    splits = json.loads((synth_root / "v1.0-mini" / "splits.json").read_text())
    val_scenes = {s["token"] for s in tables["scene"] if s["name"] in splits["val"]}
    val_samples = {s["token"] for s in tables["sample"] if s["scene_token"] in val_scenes}
    assert set(results["meta"]) == {"use_camera", "use_lidar", "use_radar", "use_map", "use_external"}
    assert set(results["results"]) == val_samples
    valid_attr = {"car": "vehicle.", "truck": "vehicle.", "bus": "vehicle.", "trailer": "vehicle.",
                  "construction_vehicle": "vehicle.", "pedestrian": "pedestrian.", "motorcycle": "cycle.",
                  "bicycle": "cycle.", "traffic_cone": None, "barrier": None}
    for token, boxes in results["results"].items():
        assert 0 < len(boxes) <= 500
        for box in boxes:
            assert set(box) == {"sample_token", "translation", "size", "rotation", "velocity", "detection_name",
                                "detection_score", "attribute_name"}
            assert box["sample_token"] == token
            assert len(box["translation"]) == 3 and len(box["size"]) == 3 and len(box["velocity"]) == 2
            assert abs(np.linalg.norm(box["rotation"]) - 1) < 1e-9 and min(box["size"]) > 0
            assert 0.0 <= box["detection_score"] <= 1.0
            prefix = valid_attr[box["detection_name"]]
            assert box["attribute_name"] == "" if prefix is None else box["attribute_name"].startswith(prefix)
        scores = [b["detection_score"] for b in boxes]
        assert scores == sorted(scores, reverse=True)


def _ego_xy(ds: SyntheticDataset) -> dict[str, np.ndarray]:
    channel = _channel_of(ds.tables)
    poses = _by_token(ds.tables["ego_pose"])
    return {sd["sample_token"]: np.asarray(poses[sd["ego_pose_token"]]["translation"][:2])
            for sd in ds.tables["sample_data"]
            if sd["is_key_frame"] and channel[sd["calibrated_sensor_token"]] == "LIDAR_TOP"}


def test_results_have_depth_ray_duplicates_and_quality_scores():
    ds = synthetic_tables(2, 6, seed=8)
    res = synthetic_results(ds)["results"]
    ego = _ego_xy(ds)
    gt = {}
    for a in ds.tables["sample_annotation"]:
        gt.setdefault(a["sample_token"], []).append(np.asarray(a["translation"][:2]))
    duplicates, near_scores, far_scores = 0, [], []
    for token, boxes in res.items():
        rel = np.array([b["translation"][:2] for b in boxes]) - ego[token]
        bearing, dist = np.arctan2(rel[:, 1], rel[:, 0]), np.hypot(rel[:, 0], rel[:, 1])
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                if (abs(bearing[i] - bearing[j]) < 1e-9 and boxes[i]["detection_name"] == boxes[j]["detection_name"]
                        and 0.1 < abs(dist[i] / dist[j] - 1) < 0.7):
                    duplicates += 1
        g = np.array(gt[token])
        for b in boxes:
            err = np.min(np.linalg.norm(g - np.asarray(b["translation"][:2]), axis=1))
            (near_scores if err < 0.5 else far_scores).append(b["detection_score"])
    assert duplicates >= 3
    assert np.mean(near_scores) > np.mean(far_scores) + 0.2  # scores correlate with quality


def test_perfect_detections_copy_the_ground_truth():
    ds = synthetic_tables(2, 4, seed=9)
    res = synthetic_results(ds, noise=DetectionNoise.perfect())["results"]
    cats = {c["token"]: c["name"] for c in ds.tables["category"]}
    inst_cat = {i["token"]: cats[i["category_token"]] for i in ds.tables["instance"]}
    val = set(ds.sample_tokens("val"))
    expected = sorted(tuple(a["translation"]) for a in ds.tables["sample_annotation"]
                      if a["sample_token"] in val and CATEGORY_TO_DETECTION.get(inst_cat[a["instance_token"]]))
    got = sorted(tuple(b["translation"]) for boxes in res.values() for b in boxes)
    assert got == expected
    assert len({b["detection_score"] for boxes in res.values() for b in boxes}) == 1  # all scores equal


def test_results_cap_and_injection(tmp_path):
    ds = synthetic_tables(2, 3, seed=2)
    capped = synthetic_results(ds, max_boxes_per_sample=5)["results"]
    assert max(len(v) for v in capped.values()) == 5
    # a test can edit the tables (here: make every instance single-annotation -> NaN GT velocity) and write both
    for a in ds.tables["sample_annotation"]:
        a["prev"] = a["next"] = ""
    vel = annotation_velocities(ds.tables)
    assert all(np.isnan(v).all() for v in vel.values())
    res = synthetic_results(ds, noise=DetectionNoise.perfect())
    assert all(b["velocity"] == [0.0, 0.0] for boxes in res["results"].values() for b in boxes)
    path = write_results_document(tmp_path / "r.json", res)
    assert json.loads(path.read_text()) == res
    write_tables(tmp_path / "root", ds)
    assert json.loads((tmp_path / "root" / "v1.0-mini" / "sample_annotation.json").read_text())[0]["prev"] == ""
    with pytest.raises(ConfigError, match="noise"):
        synthetic_results(ds, noise={"detect_prob": 1.0})
    with pytest.raises(ConfigError, match="detect_prob"):
        DetectionNoise(detect_prob=1.5)


# ---- sensor files ----------------------------------------------------------------------------------

def _points_in_box(points: np.ndarray, center, size_wlh, quat) -> int:
    """Slow obvious reference: points (N, 3) inside a box given in the same frame."""
    rot = Quaternion(quat).rotation_matrix
    local = (points - np.asarray(center)) @ rot
    w, l, h = size_wlh
    return int(np.sum((np.abs(local[:, 0]) <= l / 2) & (np.abs(local[:, 1]) <= w / 2) & (np.abs(local[:, 2]) <= h / 2)))


def test_lidar_files(sensor_root):
    root = sensor_root
    tables = {name: json.loads((root / "v1.0-mini" / f"{name}.json").read_text()) for name in TABLE_NAMES}
    channel = _channel_of(tables)
    poses, calibs = _by_token(tables["ego_pose"]), _by_token(tables["calibrated_sensor"])
    lidar_sds = [sd for sd in tables["sample_data"] if channel[sd["calibrated_sensor_token"]] == "LIDAR_TOP"]
    assert len(lidar_sds) == 3  # 2 keyframes + 1 sweep
    exact = total = 0
    for sd in lidar_sds:
        raw = (root / sd["filename"]).read_bytes()
        assert len(raw) % 20 == 0
        pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 5)
        assert 20_000 <= len(pts) <= 45_000
        assert np.all(np.isfinite(pts)) and set(np.unique(pts[:, 4])) <= set(range(32))
        assert np.linalg.norm(pts[:, :2], axis=1).max() < 80
        if not sd["is_key_frame"]:
            continue
        pose, cal = poses[sd["ego_pose_token"]], calibs[sd["calibrated_sensor_token"]]
        # LiDAR -> global, through pyquaternion (independent of the generator's helpers)
        ego = pts[:, :3].astype(np.float64) @ Quaternion(cal["rotation"]).rotation_matrix.T + cal["translation"]
        glob = ego @ Quaternion(pose["rotation"]).rotation_matrix.T + pose["translation"]
        assert np.median(glob[:, 2]) == pytest.approx(0.0, abs=0.1)  # mostly ground at global z = 0
        for a in (a for a in tables["sample_annotation"] if a["sample_token"] == sd["sample_token"]):
            count = _points_in_box(glob, a["translation"], a["size"], a["rotation"])
            assert count >= a["num_lidar_pts"], a["token"]
            exact += count == a["num_lidar_pts"]
            total += 1
    assert exact >= 0.8 * total  # more only where boxes overlap (bicycles in racks)


def test_image_files(sensor_root):
    import cv2

    tables = {name: json.loads((sensor_root / "v1.0-mini" / f"{name}.json").read_text()) for name in TABLE_NAMES}
    channel = _channel_of(tables)
    cams = [sd for sd in tables["sample_data"] if channel[sd["calibrated_sensor_token"]].startswith("CAM")]
    assert len(cams) == 6 * 3
    backgrounds = 0
    for sd in cams:
        image = cv2.imread(str(sensor_root / sd["filename"]))
        assert image is not None and image.shape == (900, 1600, 3)
        backgrounds += np.ptp(image.reshape(-1, 3), axis=0).max() < 120  # gradient only: no box drawn
    assert backgrounds < len(cams)  # boxes are drawn into some images
    assert not any((sensor_root / "samples" / "RADAR_FRONT").glob("*"))


def test_write_sensor_files_selects_kinds(tmp_path):
    ds = synthetic_tables(1, 1, seed=1, sweeps=0)
    written = write_sensor_files(tmp_path, ds, lidar=True, images=False)
    assert len(written) == 1 and written[0].name.endswith(".pcd.bin")


# ---- CLI ---------------------------------------------------------------------------------------------

def test_cli_help():
    from depthlabels.cli.synth import synth

    out = CliRunner().invoke(synth, ["--help"])
    assert out.exit_code == 0
    for option in ("--scenes", "--samples", "--seed", "--version", "--lidar", "--images", "--no-results"):
        assert option in out.output


def test_cli_run_and_errors(tmp_path):
    from depthlabels.cli.main import cli

    runner = CliRunner()
    out = runner.invoke(cli, ["synth", str(tmp_path / "d"), "--scenes", "3", "--samples", "2", "--seed", "4",
                              "--version", "v1.0-trainval", "--no-results"])
    assert out.exit_code == 0, out.output
    root = tmp_path / "d" / "v1.0-trainval"
    assert len(json.loads((root / "scene.json").read_text())) == 3
    assert len(json.loads((root / "sample.json").read_text())) == 6
    assert not (tmp_path / "d" / "results.json").exists()
    assert str(tmp_path / "d") in out.output
    out = runner.invoke(cli, ["synth", str(tmp_path / "e"), "--scenes", "4", "--val-scenes", "3"])
    assert out.exit_code == 2 and "val_scenes" in out.output and "Traceback" not in out.output
    (tmp_path / "file").write_text("x")
    out = runner.invoke(cli, ["synth", str(tmp_path / "file")])
    assert out.exit_code == 2


# ---- the official devkit -------------------------------------------------------------------------

@pytest.mark.devkit
@pytest.mark.parametrize("version", ["v1.0-mini", "v1.0-trainval"])
def test_devkit_loads_and_evaluates(tmp_path, version):
    root = write_synthetic_dataset(tmp_path / "d", scenes=2, samples=6, seed=21, version=version)
    ds = synthetic_tables(2, 6, seed=21, version=version)
    res = json.loads((root / "results.json").read_text())
    doc = run_devkit("synth_devkit_eval.py", root, version, root / "results.json", ds.eval_set, tmp_path / "eval")

    assert doc["tables"] == {name: len(ds.tables[name]) for name in TABLE_NAMES}
    assert doc["anns_per_sample"] == len(ds.tables["sample_annotation"])
    assert doc["channels"] == sorted(CAMERAS + ("LIDAR_TOP", "RADAR_FRONT")) and doc["channels_per_sample"] == [8]
    assert doc["sweeps"] == sum(not sd["is_key_frame"] for sd in ds.tables["sample_data"])
    val = set(ds.sample_tokens("val"))
    cats = {c["token"]: c["name"] for c in ds.tables["category"]}
    inst_cat = {i["token"]: cats[i["category_token"]] for i in ds.tables["instance"]}
    assert doc["gt_samples"] == len(val)
    assert doc["gt_boxes"] == sum(
        1 for a in ds.tables["sample_annotation"]
        if a["sample_token"] in val and CATEGORY_TO_DETECTION.get(inst_cat[a["instance_token"]]))
    assert doc["pred_samples"] == len(val) and doc["pred_boxes"] == sum(map(len, res["results"].values()))
    ours = annotation_velocities(ds.tables)
    for token, devkit_velocity in doc["velocities"].items():
        np.testing.assert_allclose(ours[token], devkit_velocity, rtol=1e-9, atol=1e-9)
    assert any(np.isnan(v).all() for v in doc["velocities"].values())
    from depthlabels.data.synth._sensors import box_corners_wlh  # corner order = devkit Box.corners()

    anns = {a["token"]: a for a in ds.tables["sample_annotation"]}
    for token, corners in doc["corners"].items():
        a = anns[token]
        mine = box_corners_wlh(np.array([a["translation"]]), np.array([a["size"]]),
                               np.array([Quaternion(a["rotation"]).rotation_matrix]))[0]
        np.testing.assert_allclose(mine, corners, atol=1e-9)
    assert doc["cam_front_boxes"] > 0
    metrics = doc["metrics"]
    assert 0.0 < metrics["mean_ap"] < 1.0 and math.isfinite(metrics["mean_ap"])
    assert 0.0 < metrics["nd_score"] < 1.0
    assert all(0.0 <= ap <= 1.0 for ap in metrics["mean_dist_aps"].values())


@pytest.mark.devkit
def test_devkit_controlled_case_class_range_and_perfect_scores(tmp_path):
    """Edited tables: two val cars just inside / outside the 50 m car range, everything else far away."""
    ds = synthetic_tables(2, 2, seed=30)
    cats = {c["token"]: c["name"] for c in ds.tables["category"]}
    inst_cat = {i["token"]: cats[i["category_token"]] for i in ds.tables["instance"]}
    val = ds.sample_tokens("val")
    for token in val:
        ego = ds.ego_translation(token)
        anns = ds.annotations(token)
        for a in anns:
            a["translation"] = [ego[0], ego[1] + 200.0, a["size"][2] / 2]  # beyond every class range
        cars = [a for a in anns if inst_cat[a["instance_token"]] == "vehicle.car"][:2]
        assert len(cars) == 2
        for a, dist in zip(cars, (49.9, 50.1)):
            a["translation"] = [ego[0] + dist, ego[1], a["size"][2] / 2]
            a["num_lidar_pts"] = max(a["num_lidar_pts"], 10)
    root = tmp_path / "d"
    write_tables(root, ds)
    write_results_document(root / "results.json", synthetic_results(ds, noise=DetectionNoise.perfect()))
    doc = run_devkit("synth_devkit_eval.py", root, ds.version, root / "results.json", ds.eval_set, tmp_path / "eval")
    assert doc["gt_samples"] == len(val)
    assert doc["gt_boxes_filtered"] == len(val)  # 49.9 m kept, 50.1 m and 200 m dropped
    assert doc["pred_boxes_filtered"] == len(val)
    assert doc["metrics"]["label_aps"]["car"] == pytest.approx({"0.5": 1.0, "1.0": 1.0, "2.0": 1.0, "4.0": 1.0})
    assert doc["metrics"]["mean_ap"] == pytest.approx(0.1)  # one class of ten has GT, detected perfectly
