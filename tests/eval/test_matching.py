"""The numba matching and TP-error kernels against the devkit's per-box loops (tests/eval/_reference.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthlabels.errors import ConfigError
from depthlabels.eval.matching import distance_xy, greedy_match, pair_errors, sort_order
from tests.eval import _reference as ref


def _csr(gt_sample, n_samples):
    return np.searchsorted(np.asarray(gt_sample), np.arange(n_samples + 1), side="left")


@pytest.mark.parametrize("seed", range(4))
def test_sort_order_is_the_devkit_tie_order(seed):
    rng = np.random.default_rng(seed)
    scores = np.round(rng.random(200), 1)  # many exact ties
    scores[:5] = 0.0
    assert sort_order(scores).tolist() == ref.sort_order(scores.tolist())


def test_sort_order_ties_put_the_later_box_first():
    assert sort_order(np.array([0.5, 0.5, 0.9, 0.5])).tolist() == [2, 3, 1, 0]


@pytest.mark.parametrize("seed", range(6))
def test_greedy_match_equals_reference(seed):
    rng = np.random.default_rng(seed)
    n_samples = 5
    gt_sample = np.sort(rng.integers(0, n_samples, 40))
    gt_xy = np.round(rng.uniform(0, 12, (40, 2)), 1)  # coarse grid: equal distances happen
    gt_xy[1] = gt_xy[0]  # two GT boxes at the same spot
    gt_sample[1] = gt_sample[0]
    pred_sample = rng.integers(0, n_samples, 60)
    pred_xy = gt_xy[rng.integers(0, 40, 60)] + np.round(rng.normal(0, 1.0, (60, 2)), 1)
    scores = np.round(rng.random(60), 1)
    ths = [0.5, 1.0, 2.0, 4.0]
    order = sort_order(scores)
    got = greedy_match(order, pred_sample, pred_xy, _csr(gt_sample, n_samples), gt_xy, ths)
    for t, th in enumerate(ths):
        order_ref, match_ref = ref.greedy_match(scores, pred_sample, pred_xy, gt_sample, gt_xy, th)
        assert order.tolist() == order_ref
        assert got[t].tolist() == match_ref


def test_match_needs_a_distance_strictly_below_the_threshold():
    gt_xy = np.array([[400.0, 1000.0]])
    pred_xy = np.array([[400.5, 1000.0], [400.0, np.nextafter(1000.5, 0)]])
    ptr = np.array([0, 1])
    m = greedy_match(np.array([0]), np.array([0, 0]), pred_xy, ptr, gt_xy, [0.5, 0.6])
    assert m[:, 0].tolist() == [-1, 0]
    m = greedy_match(np.array([1]), np.array([0, 0]), pred_xy, ptr, gt_xy, [0.5])
    assert m[0, 0] == 0


def test_first_of_equally_close_gt_wins_and_taken_gt_is_skipped():
    gt_xy = np.array([[1.0, 0.0], [-1.0, 0.0]])
    pred_xy = np.array([[0.0, 0.0], [0.0, 0.0]])
    m = greedy_match(np.array([0, 1]), np.array([0, 0]), pred_xy, np.array([0, 2]), gt_xy, [2.0, 1.0])
    assert m[0].tolist() == [0, 1]
    assert m[1].tolist() == [-1, -1]  # distance 1.0 is not < 1.0


def test_gt_of_other_samples_never_matches():
    m = greedy_match(np.array([0]), np.array([1]), np.array([[0.0, 0.0]]), np.array([0, 1, 1]),
                     np.array([[0.0, 0.0]]), [4.0])
    assert m.tolist() == [[-1]]


def test_empty_inputs():
    m = greedy_match(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.array([0, 0]),
                     np.zeros((0, 2)), [1.0, 2.0])
    assert m.shape == (2, 0)


def test_inconsistent_inputs_raise():
    with pytest.raises(ConfigError, match="pred_sample index"):
        greedy_match(np.array([0]), np.array([3]), np.zeros((1, 2)), np.array([0, 1]), np.zeros((1, 2)), [1.0])
    with pytest.raises(ConfigError, match="gt_ptr"):
        greedy_match(np.array([0]), np.array([0]), np.zeros((1, 2)), np.array([0, 2]), np.zeros((1, 2)), [1.0])


def test_distance_rounds_like_numpy_norm():
    rng = np.random.default_rng(1)
    a = rng.uniform(-500, 500, (5000, 2))
    b = a + rng.normal(0, 2, (5000, 2))
    expected = np.array([np.linalg.norm(np.array(p) - np.array(q)) for p, q in zip(b, a)])
    assert np.array_equal(distance_xy(b, a), expected)  # bit for bit (FMA as BLAS ddot)


@pytest.mark.parametrize("period", [2 * math.pi, math.pi])
def test_pair_errors_equal_reference(period):
    rng = np.random.default_rng(7)
    n = 300
    pxy, gxy = rng.uniform(-50, 50, (n, 2)), rng.uniform(-50, 50, (n, 2))
    pv, gv = rng.normal(0, 3, (n, 2)), rng.normal(0, 3, (n, 2))
    gv[:20] = np.nan
    pw, gw = rng.uniform(0.3, 5, (n, 3)), rng.uniform(0.3, 5, (n, 3))
    pyaw, gyaw = rng.uniform(-4, 4, n), rng.uniform(-4, 4, n)
    pyaw[-3:] = gyaw[-3:] + np.array([math.pi, -math.pi, math.pi / 2])
    trans, vel, scale, orient = pair_errors(pxy, gxy, pv, gv, pw, gw, pyaw, gyaw, period)
    for i in range(n):
        assert trans[i] == ref.norm2(pxy[i] - gxy[i])
        if i < 20:
            assert math.isnan(vel[i])
        else:
            assert vel[i] == ref.norm2(pv[i] - gv[i])
        assert scale[i] == pytest.approx(ref.scale_err(gw[i], pw[i]), abs=1e-15)
        gq = [math.cos(gyaw[i] / 2), 0, 0, math.sin(gyaw[i] / 2)]
        pq = [math.cos(pyaw[i] / 2), 0, 0, math.sin(pyaw[i] / 2)]
        assert orient[i] == pytest.approx(ref.yaw_diff(gq, pq, period), abs=1e-12)
    assert np.all((orient >= 0) & (orient <= math.pi / 2 + 1e-12 if period == math.pi else orient <= math.pi + 1e-12))
