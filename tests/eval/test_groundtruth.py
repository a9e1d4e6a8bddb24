"""Ground truth from the tables and the table-free GT JSON file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from depthlabels.data.categories import CATEGORY_TO_DETECTION, DETECTION_CLASSES
from depthlabels.data.nuscenes import NuScenesTables
from depthlabels.errors import DatasetError
from depthlabels.eval import gt_from_tables, read_gt_json, write_gt_json


def test_gt_from_tables_reads_what_the_devkit_reads(synth_root, synth_gt):
    tables = NuScenesTables(synth_root, "v1.0-mini")
    tokens = tables.sample_tokens("mini_val")
    assert synth_gt.sample_tokens == tuple(tokens)
    inst = {r["token"]: r["category_token"] for r in tables.table("instance")}
    cat = {r["token"]: r["name"] for r in tables.table("category")}
    attr = {r["token"]: r["name"] for r in tables.table("attribute")}
    b = synth_gt.boxes
    row = 0
    racks = 0
    for s, token in enumerate(tokens):
        for ann in tables.sample_annotations(token):
            name = cat[inst[ann["instance_token"]]]
            racks += name == "static_object.bicycle_rack"
            det = CATEGORY_TO_DETECTION.get(name)
            if det is None:
                continue
            assert b.sample[row] == s and DETECTION_CLASSES[b.label[row]] == det
            assert b.translation[row].tolist() == list(ann["translation"])
            assert b.size[row].tolist() == list(ann["size"]) and b.rotation[row].tolist() == list(ann["rotation"])
            assert b.num_pts[row] == ann["num_lidar_pts"] + ann["num_radar_pts"]
            expected_attr = attr[ann["attribute_tokens"][0]] if ann["attribute_tokens"] else ""
            assert b.attribute_names()[row] == expected_attr
            vel = tables.box_velocity(ann["token"])[:2]
            assert np.array_equal(b.velocity[row], vel, equal_nan=True)
            row += 1
        pose = tables.sensor_records(token, "LIDAR_TOP")[2]
        assert synth_gt.ego_translation[s].tolist() == list(pose["translation"])
    assert row == len(b) and racks == synth_gt.rack_sample.size > 0
    assert synth_gt.camera_sample.size == 6 * len(tokens)
    assert synth_gt.lidar2global.shape == (len(tokens), 4, 4)


def test_gt_json_round_trip(tmp_path, synth_gt):
    b = synth_gt.boxes
    assert np.isnan(b.velocity).any()  # single-annotation instances
    path = write_gt_json(synth_gt, tmp_path / "gt.json")
    back = read_gt_json(path)
    assert back.sample_tokens == synth_gt.sample_tokens
    for field in ("sample", "translation", "size", "rotation", "label", "attribute", "num_pts"):
        assert np.array_equal(getattr(back.boxes, field), getattr(b, field)), field
    assert np.array_equal(back.boxes.velocity, b.velocity, equal_nan=True)
    assert np.array_equal(back.ego_translation, synth_gt.ego_translation)
    assert np.array_equal(back.rack_translation, synth_gt.rack_translation)
    assert np.array_equal(back.lidar2global, synth_gt.lidar2global)
    assert np.array_equal(back.camera_centre, synth_gt.camera_centre)
    assert back.source["version"] == "v1.0-mini"


def _minimal(**sample) -> dict:
    box = {"translation": [1.0, 2.0, 0.5], "size": [2.0, 4.5, 1.6], "rotation": [1.0, 0.0, 0.0, 0.0],
           "velocity": [None, 0.0], "num_pts": 3, "detection_name": "car", "attribute_name": "vehicle.parked"}
    s = {"token": "tok", "ego_translation": [0.0, 0.0, 0.0], "boxes": [box]}
    s.update(sample)
    return {"format": "depthlabels-gt", "format_version": 1, "samples": [s]}


def test_minimal_hand_written_gt_json(tmp_path):
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(_minimal()))
    gt = read_gt_json(path)
    assert len(gt.boxes) == 1 and math.isnan(gt.boxes.velocity[0, 0]) and gt.lidar2global is None
    assert gt.camera_sample is None


@pytest.mark.parametrize("mutate,needles", [
    (lambda d: d.update(format="other"), ["'format'"]),
    (lambda d: d["samples"][0]["boxes"][0].pop("size"), ["'tok'", "box 0", "'size'"]),
    (lambda d: d["samples"][0]["boxes"][0].update(size=[1.0, 2.0]), ["'tok'", "box 0", "'size'"]),
    (lambda d: d["samples"][0]["boxes"][0].update(size=[0.0, 2.0, 1.0]), ["'tok'", "box 0", "'size'"]),
    (lambda d: d["samples"][0]["boxes"][0].update(detection_name="tank"), ["'tok'", "box 0", "'detection_name'"]),
    (lambda d: d["samples"][0]["boxes"][0].update(attribute_name="x.y"), ["'tok'", "box 0", "'attribute_name'"]),
    (lambda d: d["samples"][0].update(ego_translation=[0.0, 0.0]), ["'tok'", "'ego_translation'"]),
    (lambda d: d["samples"].append(dict(d["samples"][0])), ["'tok'", "listed twice"]),
])
def test_bad_gt_json(tmp_path, mutate, needles):
    doc = _minimal()
    mutate(doc)
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(DatasetError) as info:
        read_gt_json(path)
    for needle in needles:
        assert needle in str(info.value), str(info.value)


def test_gt_json_not_json(tmp_path):
    path = tmp_path / "gt.json"
    path.write_text("{")
    with pytest.raises(DatasetError, match="not valid JSON"):
        read_gt_json(path)


def test_two_attributes_are_refused(tmp_path):
    from depthlabels.data.synth import synthetic_tables, write_tables

    ds = synthetic_tables(3, 2, 1, boxes_per_sample=6, sweeps=0)
    attrs = [a["token"] for a in ds.tables["attribute"]]
    val = set(ds.sample_tokens("val"))
    ann = next(a for a in ds.tables["sample_annotation"] if a["sample_token"] in val and a["attribute_tokens"])
    ann["attribute_tokens"] = attrs[:2]
    write_tables(tmp_path, ds)
    with pytest.raises(DatasetError, match=f"{ann['token']}.*attribute_tokens"):
        gt_from_tables(NuScenesTables(tmp_path, "v1.0-mini"), "mini_val")
