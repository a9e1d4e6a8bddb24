"""The shared ground-truth rules (data/gt_rules.py) against hand-derived values."""

from __future__ import annotations

import math

import numpy as np

from depthlabels.data.gt_rules import box_velocities, keep_boxes, velocity_to_lidar
from depthlabels.geometry import transform_matrix


def test_box_velocities_hand_derived():
    # rows: 0 -> 1 -> 2 one instance (0.5 s apart), 3 alone, 4 -> 5 four seconds apart, 6 -> 7 same time
    prev = np.array([-1, 0, 1, -1, -1, 4, -1, 6])
    nxt = np.array([1, 2, -1, -1, 5, -1, 7, -1])
    stamp = np.array([0, 500_000, 1_000_000, 0, 0, 4_000_000, 7, 7])
    translation = np.array([[0, 0, 0], [1, 2, 0], [3, 4, 1], [9, 9, 9], [0, 0, 0], [4, 0, 0], [0, 0, 0],
                            [1, 0, 0]], dtype=np.float64)
    v = box_velocities(prev, nxt, stamp, translation)
    np.testing.assert_allclose(v[0], [2, 4, 0])  # forward difference
    np.testing.assert_allclose(v[1], [3, 4, 1])  # centred: (row 2 - row 0) / 1 s
    np.testing.assert_allclose(v[2], [4, 4, 2])  # backward difference
    assert np.isnan(v[3]).all()  # single annotation
    assert np.isnan(v[4]).all() and np.isnan(v[5]).all()  # 4 s > max_time_diff
    assert v[6, 0] == math.inf and np.isnan(v[6, 1])  # zero time difference: x / 0, 0 / 0 as numpy
    np.testing.assert_allclose(box_velocities(prev, nxt, stamp, translation, max_time_diff=5.0)[4], [1, 0, 0])
    assert box_velocities(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((0, 3))).shape == (0, 3)


def test_velocity_to_lidar_drops_vz_and_rotates():
    quarter = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # +90 deg about z
    ego2global = transform_matrix(quarter, [10.0, 0.0, 0.0])
    lidar2ego = np.eye(4)
    v = velocity_to_lidar(np.array([[0.0, 1.0, 5.0], [np.nan] * 3]), lidar2ego, ego2global)
    np.testing.assert_allclose(v[0], [1.0, 0.0], atol=1e-12)  # global +y is ego +x
    assert np.isnan(v[1]).all() and v.shape == (2, 2)


def test_keep_boxes():
    names = ["car", "pedestrian", "", "car"]
    points = np.array([0, 3, 5, 1])
    assert keep_boxes(names, points, None, ("car",), 1).tolist() == [False, False, False, True]
    assert keep_boxes(names, points, None, None, None).all()
    assert keep_boxes(names, None, np.array([True, False, True, True]), None, 1).tolist() == [True, False, True, True]
    assert keep_boxes(names, None, None, ("car", "pedestrian"), 1).tolist() == [True, True, False, True]
