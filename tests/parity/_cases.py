"""Randomized synthetic evaluation cases with the edge cases the devkit's semantics hinge on.

Each case is a small synthetic dataroot (``depthlabels.data.synth`` building blocks: tables in
memory, edited, written) plus a results file, edited to hit one rule: equal scores, scores of 0,
NaN GT / predicted velocities, bicycles in racks, boxes exactly at the class range and exactly at
a matching threshold, a class without predictions, a class without ground truth, empty samples,
exactly 500 boxes, ``num_pts`` in the results, a shuffled sample order (the tie order is the
file's), a custom configuration, a trainval-version set.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Callable

import numpy as np

from depthlabels.data.synth import DetectionNoise, synthetic_results, synthetic_tables, write_results_document, write_tables

GRID = 1.0 / 1024  # coordinates on this grid make "exactly at the threshold" exact in float64


class Case:
    """A built case: where its files are and how to evaluate it."""

    def __init__(self, name: str, dataroot: Path, version: str, eval_set: str, results: Path,
                 config: Path | None = None):
        self.name = name
        self.dataroot = dataroot
        self.version = version
        self.eval_set = eval_set
        self.results = results
        self.config = config

    def devkit_entry(self, out: Path) -> dict:
        return {"name": self.name, "dataroot": str(self.dataroot), "version": self.version,
                "eval_set": self.eval_set, "results": str(self.results), "out": str(out / self.name),
                "config": str(self.config) if self.config else None}


# -- table helpers -------------------------------------------------------------------------------
def _lidar_poses(tables: dict) -> dict[str, dict]:
    channel = {s["token"]: s["channel"] for s in tables["sensor"]}
    calib = {c["token"]: channel[c["sensor_token"]] for c in tables["calibrated_sensor"]}
    poses = {p["token"]: p for p in tables["ego_pose"]}
    return {sd["sample_token"]: poses[sd["ego_pose_token"]] for sd in tables["sample_data"]
            if sd["is_key_frame"] and calib[sd["calibrated_sensor_token"]] == "LIDAR_TOP"}


def _category_of_ann(tables: dict) -> dict[str, str]:
    cat = {c["token"]: c["name"] for c in tables["category"]}
    inst = {i["token"]: cat[i["category_token"]] for i in tables["instance"]}
    return {a["token"]: inst[a["instance_token"]] for a in tables["sample_annotation"]}


def _snap(v: float) -> float:
    return round(v / GRID) * GRID


def _snap_lidar_poses(tables: dict) -> None:
    for pose in _lidar_poses(tables).values():
        pose["translation"] = [_snap(pose["translation"][0]), _snap(pose["translation"][1]), 0.0]


def _box(token: str, t, size=(1.9, 4.5, 1.6), name="car", score=0.5, attr="vehicle.parked",
         yaw: float = 0.3, vel=(0.0, 0.0)) -> dict:
    return {"sample_token": token, "translation": [float(x) for x in t], "size": list(size),
            "rotation": [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], "velocity": list(vel),
            "detection_name": name, "detection_score": float(score), "attribute_name": attr}


def _val_tokens(ds) -> list[str]:
    return ds.sample_tokens("val")


# -- case builders: (rng) -> (dataset, results, config or None) ------------------------------------------
def _base(rng, scenes=3, samples=5, boxes=14, version="v1.0-mini", noise=None):
    seed = int(rng.integers(0, 2**31))
    ds = synthetic_tables(scenes, samples, seed, version, boxes_per_sample=boxes, sweeps=0)
    return ds, noise


def _results(ds, noise=None, seed=None):
    return synthetic_results(ds, noise=noise, seed=seed)


def case_random(rng):
    ds, _ = _base(rng)
    noise = DetectionNoise(
        detect_prob=float(rng.uniform(0.6, 1.0)), radial_sigma=float(rng.uniform(0.02, 0.3)),
        false_positives=float(rng.uniform(0, 8)), duplicate_prob=float(rng.uniform(0, 0.4)),
        flip_prob=float(rng.uniform(0, 0.2)), score_sigma=float(rng.uniform(0.1, 1.5)))
    return ds, _results(ds, noise), None


def case_perfect(rng):
    ds, _ = _base(rng)
    return ds, _results(ds, DetectionNoise.perfect()), None


def case_equal_scores(rng):
    ds, _ = _base(rng)
    res = _results(ds)
    for boxes in res["results"].values():
        for b in boxes:
            b["detection_score"] = round(b["detection_score"], 1)  # many exact ties
            if b["detection_name"] == "car":
                b["detection_score"] = 0.5
    return ds, res, None


def case_zero_scores(rng):
    ds, _ = _base(rng)
    res = _results(ds)
    for boxes in res["results"].values():
        for b in boxes:
            if rng.random() < 0.25 or b["detection_name"] == "pedestrian":
                b["detection_score"] = 0.0
    return ds, res, None


def case_nan_gt_velocity(rng):
    ds, _ = _base(rng)
    for ann in ds.tables["sample_annotation"]:
        if rng.random() < 0.35:
            ann["prev"] = ""
            ann["next"] = ""
    return ds, _results(ds), None


def case_nan_pred_velocity(rng):
    ds, _ = _base(rng)
    res = _results(ds)
    for boxes in res["results"].values():
        for b in boxes:
            if rng.random() < 0.3:
                b["velocity"] = [math.nan, math.nan]
    return ds, res, None


def case_bike_racks(rng):
    ds, _ = _base(rng, boxes=20)
    res = _results(ds)
    cats = _category_of_ann(ds.tables)
    val = set(_val_tokens(ds))
    for ann in ds.tables["sample_annotation"]:
        if cats[ann["token"]] == "static_object.bicycle_rack" and ann["sample_token"] in val:
            t = ann["translation"]
            boxes = res["results"][ann["sample_token"]]
            boxes.append(_box(ann["sample_token"], t, (0.6, 1.7, 1.2), "bicycle", 0.9, "cycle.without_rider"))
            boxes.append(_box(ann["sample_token"], [t[0] + 0.1, t[1], t[2]], (0.8, 2.0, 1.4), "motorcycle", 0.8,
                              "cycle.without_rider"))
            far = [t[0] + ann["size"][1] + 3.0, t[1], t[2]]
            boxes.append(_box(ann["sample_token"], far, (0.6, 1.7, 1.2), "bicycle", 0.7, "cycle.with_rider"))
    return ds, res, None


def case_class_range(rng):
    """GT and predictions exactly at the class range (filtered: strict <) and just inside."""
    ds, _ = _base(rng)
    _snap_lidar_poses(ds.tables)
    poses = _lidar_poses(ds.tables)
    res = _results(ds)
    cats = _category_of_ann(ds.tables)
    val = _val_tokens(ds)
    ranges = {"car": 50.0, "pedestrian": 40.0, "barrier": 30.0, "bicycle": 40.0}
    moved = 0
    for ann in ds.tables["sample_annotation"]:
        s = ann["sample_token"]
        if s not in val:
            continue
        from depthlabels.data.categories import CATEGORY_TO_DETECTION

        det = CATEGORY_TO_DETECTION.get(cats[ann["token"]])
        if det not in ranges or moved >= 12:
            continue
        e = poses[s]["translation"]
        sign = 1.0 if moved % 2 == 0 else -1.0
        inside = moved % 3 == 2
        r = ranges[det] - (GRID if inside else 0.0)
        if moved % 4 < 2:
            ann["translation"] = [e[0] + sign * r, e[1], ann["translation"][2]]
        else:
            ann["translation"] = [e[0], e[1] + sign * r, ann["translation"][2]]
        assert math.hypot(ann["translation"][0] - e[0], ann["translation"][1] - e[1]) == r
        attr = {"car": "vehicle.parked", "pedestrian": "pedestrian.standing", "bicycle": "cycle.with_rider"}.get(det, "")
        res["results"][s].append(_box(s, ann["translation"], ann["size"], det, 0.95, attr))
        moved += 1
    assert moved >= 4
    return ds, res, None


def _fma_sensitive_offset(g, th: float, rng) -> tuple[float, float]:
    """An offset at ~``th`` from ``g`` (xy) on which ``sqrt(dx*dx + dy*dy) < th`` and the devkit's
    ``np.linalg.norm`` (``sqrt(fma(dy, dy, dx*dx))``) disagree: only an exact emulation passes."""
    from fractions import Fraction

    for _ in range(5000):
        a = rng.uniform(0.2, 1.3)
        tx = g[0] + th * math.cos(a)
        dx = tx - g[0]
        ty0 = g[1] + math.sqrt(th * th - dx * dx)
        for k in range(-4, 5):
            ty = ty0 + k * math.ulp(ty0)
            dy = ty - g[1]
            plain = math.sqrt(dx * dx + dy * dy)
            fused = math.sqrt(float(Fraction(dy) * Fraction(dy) + Fraction(dx * dx)))
            if (plain < th) != (fused < th):
                return dx, dy
    raise AssertionError("no FMA-sensitive offset found")


def case_match_threshold(rng):
    """Predictions exactly at 0.5 / 1 / 2 / 4 m from a GT box, axis-aligned (exact) and diagonal."""
    ds, _ = _base(rng)
    res = _results(ds, DetectionNoise(false_positives=1.0, duplicate_prob=0.0))
    cats = _category_of_ann(ds.tables)
    val = set(_val_tokens(ds))
    from depthlabels.data.categories import CATEGORY_TO_DETECTION

    offsets = [(0.5, 0.0), (0.0, -1.0), (2.0, 0.0), (-4.0, 0.0), (0.3, 0.4), (0.6, 0.8), (1.2, 1.6), (2.4, -3.2),
               (0.5 - GRID, 0.0), (0.0, 2.0 + GRID)]
    k = 0
    for ann in ds.tables["sample_annotation"]:
        det = CATEGORY_TO_DETECTION.get(cats[ann["token"]])
        if ann["sample_token"] not in val or det not in ("car", "pedestrian", "truck") or ann["num_lidar_pts"] == 0:
            continue
        ann["translation"] = [_snap(ann["translation"][0]), _snap(ann["translation"][1]), ann["translation"][2]]
        dx, dy = offsets[k % len(offsets)]
        t = [ann["translation"][0] + dx, ann["translation"][1] + dy, ann["translation"][2]]
        attr = {"car": "vehicle.moving", "truck": "vehicle.parked", "pedestrian": "pedestrian.moving"}[det]
        res["results"][ann["sample_token"]].append(_box(ann["sample_token"], t, ann["size"], det, 0.99, attr))
        k += 1
    assert k >= len(offsets)
    return ds, res, None


def case_fma_threshold(rng):
    """Predictions within one ulp of each threshold, where only the devkit's exact rounding
    (``sqrt(fma(dy, dy, dx*dx))``) decides the match. One val sample is moved near the global
    origin (where a double resolves such offsets); its other boxes fall out of range."""
    from depthlabels.data.categories import CATEGORY_TO_DETECTION

    ds, _ = _base(rng)
    res = _results(ds)
    token = _val_tokens(ds)[2]
    _lidar_poses(ds.tables)[token]["translation"] = [-5.0, -5.0, 0.0]
    cats = _category_of_ann(ds.tables)
    anns = [a for a in ds.tables["sample_annotation"] if a["sample_token"] == token
            and CATEGORY_TO_DETECTION.get(cats[a["token"]]) not in (None, "bicycle", "motorcycle")]
    spots = [(0.0, 0.0), (10.0, 0.0), (-10.0, 0.0), (0.0, 10.0), (10.0, 10.0), (-10.0, 10.0)]
    preds = []
    for i, (ann, g) in enumerate(zip(anns, spots)):
        det = CATEGORY_TO_DETECTION[cats[ann["token"]]]
        th = (0.5, 1.0, 2.0, 4.0, 0.5, 1.0)[i]
        ann["translation"] = [g[0], g[1], 1.0]
        ann["num_lidar_pts"] = 5
        dx, dy = _fma_sensitive_offset(g, th, rng)
        attr = {"pedestrian": "pedestrian.moving", "traffic_cone": "", "barrier": ""}.get(det, "vehicle.parked")
        preds.append(_box(token, [g[0] + dx, g[1] + dy, 1.0], ann["size"], det, 0.9 - 0.01 * i, attr))
    assert len(preds) >= 4
    res["results"][token] = preds
    return ds, res, None


def case_empty_class_predictions(rng):
    ds, _ = _base(rng)
    res = _results(ds)
    for token, boxes in res["results"].items():
        res["results"][token] = [b for b in boxes if b["detection_name"] not in ("truck", "pedestrian")]
    return ds, res, None


def case_class_without_gt(rng):
    ds, _ = _base(rng)
    cats = _category_of_ann(ds.tables)
    res = _results(ds)
    drop_inst = {a["instance_token"] for a in ds.tables["sample_annotation"]
                 if cats[a["token"]] in ("vehicle.bus.rigid", "vehicle.bus.bendy", "vehicle.trailer")}
    ds.tables["sample_annotation"] = [a for a in ds.tables["sample_annotation"] if a["instance_token"] not in drop_inst]
    ds.tables["instance"] = [i for i in ds.tables["instance"] if i["token"] not in drop_inst]
    val = _val_tokens(ds)
    res["results"][val[0]].append(_box(val[0], [0.0, 0.0, 1.0], (2.9, 11.0, 3.5), "bus", 0.6, "vehicle.moving"))
    return ds, res, None


def case_empty_samples(rng):
    ds, _ = _base(rng)
    res = _results(ds)
    tokens = list(res["results"])
    for t in tokens[::2]:
        res["results"][t] = []
    return ds, res, None


def case_max_boxes(rng):
    ds, _ = _base(rng)
    res = _results(ds)
    poses = _lidar_poses(ds.tables)
    token = _val_tokens(ds)[1]
    boxes = res["results"][token]
    e = poses[token]["translation"]
    while len(boxes) < 500:
        r, a = rng.uniform(1, 45), rng.uniform(-math.pi, math.pi)
        boxes.append(_box(token, [e[0] + r * math.cos(a), e[1] + r * math.sin(a), 1.0], name="car",
                          score=float(rng.random())))
    return ds, res, None


def case_num_pts_field(rng):
    ds, _ = _base(rng)
    res = _results(ds)
    for boxes in res["results"].values():
        for b in boxes:
            if rng.random() < 0.2:
                b["num_pts"] = int(rng.integers(0, 3))
    return ds, res, None


def case_shuffled_order(rng):
    """Sample order of the file differs from the tables', with many tied scores."""
    ds, _ = _base(rng)
    res = _results(ds)
    items = list(res["results"].items())
    rng.shuffle(items)
    for _, boxes in items:
        rng.shuffle(boxes)
        for b in boxes:
            b["detection_score"] = round(b["detection_score"] * 4) / 4
    res["results"] = dict(items)
    return ds, res, None


def case_missing_attributes(rng):
    ds, _ = _base(rng)
    for ann in ds.tables["sample_annotation"]:
        if rng.random() < 0.3:
            ann["attribute_tokens"] = []
    res = _results(ds)
    for boxes in res["results"].values():
        for b in boxes:
            if rng.random() < 0.3:
                b["attribute_name"] = ""
    return ds, res, None


def case_yaw_flips(rng):
    ds, _ = _base(rng)
    res = _results(ds, DetectionNoise(flip_prob=0.5, yaw_sigma=0.3))
    for boxes in res["results"].values():
        for b in boxes:
            if b["detection_name"] == "barrier" and rng.random() < 0.5:
                w, x, y, z = b["rotation"]
                b["rotation"] = [-z, y, -x, w]  # q * (0, 0, 0, 1): yaw + pi
    return ds, res, None


def case_custom_config(rng):
    ds, _ = _base(rng)
    cfg = {
        "class_range": {"car": 45, "truck": 55.5, "bus": 50, "trailer": 40, "construction_vehicle": 50,
                        "pedestrian": 35, "motorcycle": 40, "bicycle": 30, "traffic_cone": 25, "barrier": 30},
        "dist_fcn": "center_distance", "dist_ths": [0.25, 1.0, 3.0], "dist_th_tp": 1.0,
        "min_recall": 0.2, "min_precision": 0.05, "max_boxes_per_sample": 500, "mean_ap_weight": 3,
    }
    return ds, _results(ds), cfg


def case_trainval(rng):
    ds, _ = _base(rng, scenes=5, samples=4, boxes=12, version="v1.0-trainval")
    return ds, _results(ds), None


def case_lidar_frame(rng):
    """A file written in the LiDAR frame (a user mistake): almost nothing matches."""
    ds, _ = _base(rng)
    res = _results(ds)
    poses = _lidar_poses(ds.tables)
    for token, boxes in res["results"].items():
        e = poses[token]["translation"]
        for b in boxes:
            b["translation"] = [b["translation"][0] - e[0], b["translation"][1] - e[1], b["translation"][2]]
    return ds, res, None


BUILDERS: list[tuple[str, Callable]] = [
    ("random_a", case_random), ("random_b", case_random), ("random_c", case_random), ("random_d", case_random),
    ("perfect", case_perfect), ("equal_scores", case_equal_scores), ("zero_scores", case_zero_scores),
    ("nan_gt_velocity", case_nan_gt_velocity), ("nan_pred_velocity", case_nan_pred_velocity),
    ("bike_racks", case_bike_racks), ("class_range", case_class_range), ("match_threshold", case_match_threshold),
    ("fma_threshold", case_fma_threshold),
    ("empty_class_predictions", case_empty_class_predictions), ("class_without_gt", case_class_without_gt),
    ("empty_samples", case_empty_samples), ("max_boxes", case_max_boxes), ("num_pts_field", case_num_pts_field),
    ("shuffled_order", case_shuffled_order), ("missing_attributes", case_missing_attributes),
    ("yaw_flips", case_yaw_flips), ("custom_config", case_custom_config), ("trainval", case_trainval),
    ("lidar_frame", case_lidar_frame),
]


def build_cases(root: Path, seed: int = 20240601) -> list[Case]:
    """Write every case under ``root``; deterministic for ``seed``."""
    cases = []
    for i, (name, builder) in enumerate(BUILDERS):
        rng = np.random.default_rng([seed, i])
        ds, res, cfg = builder(rng)
        dataroot = root / name
        write_tables(dataroot, ds)
        results = write_results_document(dataroot / "results.json", copy.deepcopy(res))
        config = None
        if cfg is not None:
            config = dataroot / "config.json"
            config.write_text(json.dumps(cfg))
        cases.append(Case(name, dataroot, ds.version, ds.eval_set, results, config))
    return cases
