"""Head decoding: a hand-computed case, the mmdet3d attribute rule, and GT -> encode -> decode -> eval."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthlabels.errors import ConfigError
from depthlabels.eval import evaluate, load_results
from depthlabels.eval.config import TP_METRICS, load_config
from depthlabels.eval.filters import filter_mask
from depthlabels.geometry import yaw_from_quaternion
from depthlabels.eval.head import (
    PETR_CLASS_NAMES, decode_outputs, default_attributes, encode_boxes, to_results, write_results,
)


def _logit(p):
    return math.log(p / (1 - p))


def test_hand_computed_decode():
    logits = np.full((3, 10), -8.0)
    logits[0, 8] = _logit(0.9)  # pedestrian (mmdet3d order)
    logits[2, 0] = _logit(0.6)  # car
    logits[1, 3] = _logit(0.3)  # bus, below the threshold
    reg = np.zeros((3, 10))
    reg[0] = [1.0, 2.0, math.log(0.7), math.log(0.6), 0.9, math.log(1.8), 1.0, 0.0, 0.5, -0.5]
    reg[2] = [30.0, -4.0, math.log(4.5), math.log(1.9), 0.8, math.log(1.6), 0.0, -1.0, 0.0, 0.0]
    reg[1] = [70.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]  # also outside the post-centre range
    det = decode_outputs(logits, reg, score_threshold=0.5, max_num=5)
    assert [det.class_names[i] for i in det.labels] == ["pedestrian", "car"]
    assert det.scores == pytest.approx([0.9, 0.6])
    # pedestrian: l = 0.7, w = 0.6, yaw = atan2(1, 0) = pi/2
    assert det.boxes[0] == pytest.approx([1.0, 2.0, 0.9, 0.7, 0.6, 1.8, math.pi / 2])
    assert det.boxes[1] == pytest.approx([30.0, -4.0, 0.8, 4.5, 1.9, 1.6, math.pi])
    assert det.velocity[0] == pytest.approx([0.5, -0.5])
    # the old convention: (d0, d1) = (w, l), yaw = -yaw_old - pi/2
    old = decode_outputs(logits, reg, score_threshold=0.5, box_convention="mmdet3d-v0")
    assert old.boxes[0] == pytest.approx([1.0, 2.0, 0.9, 0.6, 0.7, 1.8, -math.pi])
    # without the threshold and range the bus is back, and max_num cuts
    assert len(decode_outputs(logits, reg, post_center_range=None, max_num=3)) == 3


def test_to_results_hand_computed():
    det = decode_outputs(np.array([[_logit(0.8)] + [-9.0] * 9]),
                         np.array([[10.0, 0.0, math.log(4.0), math.log(2.0), 1.0, math.log(1.5), 0.0, 1.0, 1.0, 0.0]]),
                         score_threshold=0.5)
    rot90 = np.array([[0.0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    l2e = rot90.copy()
    l2e[:3, 3] = [1.0, 0.0, 2.0]
    e2g = np.eye(4)
    e2g[:3, 3] = [100.0, 200.0, 0.0]
    (box,) = to_results(det, "tok", l2e, e2g)
    # centre: rot90 @ (10, 0, 1) + (1, 0, 2) = (1, 10, 3); + (100, 200, 0)
    assert box["translation"] == pytest.approx([101.0, 210.0, 3.0])
    assert box["size"] == pytest.approx([2.0, 4.0, 1.5])  # (w, l, h)
    assert yaw_from_quaternion(np.array(box["rotation"])) == pytest.approx(math.pi / 2)
    assert box["velocity"] == pytest.approx([0.0, 1.0])
    assert box["detection_name"] == "car" and box["attribute_name"] == "vehicle.moving"
    assert box["detection_score"] == pytest.approx(0.8)
    assert to_results(det, "tok", l2e, e2g, ego_range={"car": 9.0}) == []


def test_default_attributes_follow_mmdet3d():
    names = ["car", "car", "bus", "pedestrian", "pedestrian", "bicycle", "motorcycle", "barrier", "trailer"]
    v = np.array([[0.3, 0.0], [0.1, 0.1], [0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.5], [0.0, 0.1],
                  [5.0, 0.0], [0.0, 0.0]])
    assert default_attributes(names, v) == [
        "vehicle.moving", "vehicle.parked", "vehicle.stopped", "pedestrian.moving", "pedestrian.standing",
        "cycle.with_rider", "cycle.without_rider", "", "vehicle.parked"]


def test_bad_head_outputs():
    with pytest.raises(ConfigError):
        decode_outputs(np.zeros((2, 9)), np.zeros((2, 10)))
    with pytest.raises(ConfigError):
        decode_outputs(np.zeros((2, 10)), np.zeros((3, 10)))
    with pytest.raises(ConfigError):
        decode_outputs(np.full((1, 10), np.nan), np.zeros((1, 10)))
    with pytest.raises(ConfigError):
        decode_outputs(np.zeros((1, 10)), np.zeros((1, 10)), box_convention="kitti")


@pytest.mark.parametrize("convention", ["mmdet3d", "mmdet3d-v0"])
def test_round_trip_gt_encode_decode_eval_is_perfect(tmp_path, synth_gt, convention):
    gt = synth_gt
    b = gt.boxes
    keep, _ = filter_mask(b, b.sample, gt, load_config())
    results = {}
    for s, token in enumerate(gt.sample_tokens):
        rows = np.flatnonzero(keep & (b.sample == s))
        l2g = gt.lidar2global[s]
        rot = l2g[:3, :3]
        centre = (b.translation[rows] - l2g[:3, 3]) @ rot  # global -> LiDAR
        heading = np.stack([np.cos(yaw_from_quaternion(b.rotation[rows])),
                            np.sin(yaw_from_quaternion(b.rotation[rows])), np.zeros(rows.size)], axis=1) @ rot
        yaw = np.arctan2(heading[:, 1], heading[:, 0])
        vel = np.nan_to_num(b.velocity[rows])
        vel_l = (np.concatenate([vel, np.zeros((rows.size, 1))], axis=1) @ rot)[:, :2]
        lidar_boxes = np.concatenate([centre, b.size[rows][:, [1, 0, 2]], yaw[:, None]], axis=1)
        reg = encode_boxes(lidar_boxes, vel_l, box_convention=convention)
        names = [b.detection_names()[i] for i in rows]
        logits = np.full((rows.size, 10), -12.0)
        logits[np.arange(rows.size), [PETR_CLASS_NAMES.index(n) for n in names]] = 5.0
        det = decode_outputs(logits, reg, score_threshold=0.5, box_convention=convention)
        attrs = [b.attribute_names()[rows[q]] for q in np.argsort(-logits.max(axis=1), kind="stable")]
        results[token] = to_results(det, token, l2g, np.eye(4), attributes=attrs)
    path = write_results(tmp_path / "results.json", results)
    preds, meta = load_results(path)
    assert meta["use_camera"] is True and len(preds) == int(keep.sum())
    s = evaluate(path, gt).summary
    present = [n for n in s["mean_dist_aps"] if (b.label[keep] == load_config().class_names.index(n)).any()]
    assert len(present) >= 5
    for name in present:
        assert s["mean_dist_aps"][name] == pytest.approx(1.0)
        for metric in TP_METRICS:
            err = s["label_tp_errors"][name][metric]
            if not math.isnan(err):
                # a (N, 7) LiDAR box and a 2D LiDAR velocity have no roll / pitch, and the synthetic
                # LiDAR is tilted by ~0.01 deg: orientation and velocity come back within that
                tol = {"orient_err": 1e-3, "vel_err": 5e-3}.get(metric, 1e-6)
                assert err == pytest.approx(0.0, abs=tol), (name, metric, err)


def test_encode_boxes_checks_shapes():
    from depthlabels.eval.head import encode_boxes

    with pytest.raises(ConfigError, match=r"boxes: expected shape \(N, 7\)"):
        encode_boxes(np.ones((3, 5)))
    with pytest.raises(ConfigError, match=r"velocity: expected shape \(3, 2\)"):
        encode_boxes(np.ones((3, 7)), np.zeros((2, 2)))
