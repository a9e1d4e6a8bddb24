"""Depth-ray false positives on hand-built scenes."""

from __future__ import annotations

import math

import pytest

from depthlabels.errors import ConfigError
from depthlabels.eval import evaluate, ray_analysis
from depthlabels.eval.rays import ray_false_positives
from tests.eval._builders import boxes, ground_truth

EGO = [[0.0, 0.0, 0.0]]
GT = [{"s": 0, "t": (20.0, 0.0, 1.0)}, {"s": 0, "t": (0.0, -25.0, 1.0)}]
PREDS = [
    {"s": 0, "t": (20.1, 0.0, 1.0), "score": 0.9},    # TP of GT 0
    {"s": 0, "t": (30.0, 0.2, 1.0), "score": 0.8},    # behind GT 0 on its ray (0.38 deg, +10 m): ray FP
    {"s": 0, "t": (12.0, -0.1, 1.0), "score": 0.7},   # in front of GT 0 (0.48 deg, -8 m): ray FP
    {"s": 0, "t": (21.5, 0.0, 1.0), "score": 0.6},    # on the ray but only 1.5 m off: plain FP
    {"s": 0, "t": (20.0, 10.0, 1.0), "score": 0.5},   # 26.6 deg off the ray: plain FP
    {"s": 0, "t": (0.3, -35.0, 1.0), "score": 0.4},   # behind GT 1 (0.49 deg): ray FP (GT 1 unmatched)
]


def test_ray_false_positives_from_the_ego():
    gt = ground_truth(["s0"], GT, ego=EGO)
    result = evaluate(boxes(["s0"], PREDS), gt)
    fp_rows, ray_gt, angle = ray_false_positives(result, "car")
    assert sorted(fp_rows.tolist()) == [1, 2, 3, 4, 5]
    by_row = dict(zip(fp_rows.tolist(), ray_gt.tolist()))
    assert by_row == {1: 0, 2: 0, 3: -1, 4: -1, 5: 1}
    assert math.degrees(angle[fp_rows.tolist().index(1)]) == pytest.approx(math.degrees(math.atan2(0.2, 30)))
    stats = ray_analysis(result)
    car = stats["classes"]["car"]
    assert stats["origin"] == "ego"
    assert (car["false_positives"], car["ray_false_positives"]) == (5, 3)
    assert car["rate"] == pytest.approx(3 / 5)
    assert (car["gt_with_ray_fp"], car["max_per_gt"]) == (2, 2)
    assert car["ray_fp_per_gt_hit"] == pytest.approx(1.5) and car["ray_fp_per_gt"] == pytest.approx(1.5)
    assert stats["classes"]["truck"]["false_positives"] == 0


def test_tolerance_and_threshold_are_honoured():
    gt = ground_truth(["s0"], GT, ego=EGO)
    result = evaluate(boxes(["s0"], PREDS), gt)
    assert ray_analysis(result, angle_tol_deg=0.4)["classes"]["car"]["ray_false_positives"] == 1
    # at 4 m, the 1.5 m-off box matches nothing new, but a range offset of 8 m and 10 m still counts
    assert ray_analysis(result, threshold=4.0)["classes"]["car"]["ray_false_positives"] == 3
    with pytest.raises(ConfigError):
        ray_analysis(result, threshold=3.0)
    with pytest.raises(ConfigError):
        ray_analysis(result, angle_tol_deg=0.0)


def test_camera_centre_gives_3d_rays():
    # a camera 1.5 m up at the origin: a box on the camera's ray through GT 0 drops in height
    cam = [(0, (0.0, 0.0, 2.0))]
    gt = ground_truth(["s0"], [{"s": 0, "t": (20.0, 0.0, 1.0)}], ego=EGO, cameras=cam)
    on_ray = {"s": 0, "t": (30.0, 0.0, 0.5), "score": 0.8}     # 2 + 1.5 * (1 - 2) ... on the 3D ray
    above = {"s": 0, "t": (30.0, 0.0, 4.0), "score": 0.7}      # same bearing, 4.2 deg above the ray
    result = evaluate(boxes(["s0"], [{"s": 0, "t": (20.0, 0.0, 1.0), "score": 0.9}, on_ray, above]), gt)
    stats = ray_analysis(result)
    assert stats["origin"] == "camera"
    assert stats["classes"]["car"]["ray_false_positives"] == 1
    _, ray_gt, _ = ray_false_positives(result, "car")
    assert sorted(ray_gt.tolist()) == [-1, 0]


@pytest.mark.parametrize("use_3d", [False, True])
def test_ray_kernel_equals_reference(use_3d):
    import numpy as np

    from depthlabels._kernels.rays import ray_kernel

    rng = np.random.default_rng(4)
    n_samples, n_gt, n_fp = 4, 30, 200
    gt_sample = np.sort(rng.integers(0, n_samples, n_gt))
    gt_xyz = rng.uniform(-40, 40, (n_gt, 3))
    origin = rng.normal(0, 1, (n_gt, 3))
    fp_sample = rng.integers(0, n_samples, n_fp)
    pick = rng.integers(0, n_gt, n_fp)
    scale = rng.uniform(0.5, 1.5, (n_fp, 1))
    fp_xyz = origin[pick] + (gt_xyz[pick] - origin[pick]) * scale + rng.normal(0, 0.2, (n_fp, 3))
    ptr = np.searchsorted(gt_sample, np.arange(n_samples + 1))
    tol, th = math.radians(1.5), 2.0
    got, got_angle = ray_kernel(fp_xyz, fp_sample, ptr, gt_xyz, origin, use_3d, math.cos(tol), th)
    d = 3 if use_3d else 2
    for i in range(n_fp):
        best, best_g = math.inf, -1
        for g in range(n_gt):
            if gt_sample[g] != fp_sample[i]:
                continue
            u, v = gt_xyz[g, :d] - origin[g, :d], fp_xyz[i, :d] - origin[g, :d]
            cos = float(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)))
            if cos < math.cos(tol) or abs(np.linalg.norm(v) - np.linalg.norm(u)) < th:
                continue
            angle = math.acos(min(1.0, cos))
            if angle < best:
                best, best_g = angle, g
        assert got[i] == best_g
        if best_g >= 0:
            assert got_angle[i] == pytest.approx(best, abs=1e-9)
    assert 10 < (got >= 0).sum() < n_fp
