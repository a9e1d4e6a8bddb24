"""Greedy centre-distance matching and per-match TP errors (kernels in ``_kernels.matching``).

The devkit's ``accumulate``: predictions of one class are visited in descending
``(score, flat index)`` order (``sorted((score, i))[::-1]``: among equal scores the *later*
box comes first); each takes the closest (xy) ground-truth box of the same class and sample
that is not taken yet (strict ``<``, so the first of equally close boxes wins), and is a true
positive when that distance is strictly below the threshold.

Distances are rounded as the devkit's ``np.linalg.norm`` of a 2-vector computes them
(``sqrt(fma(dy, dy, dx * dx))``, BLAS ``ddot`` on x86-64 with FMA), so that a box exactly at a
threshold falls on the same side.
"""

from __future__ import annotations

import math

import numpy as np

from .._kernels.matching import greedy_match_kernel, heading_kernel, pair_errors_kernel
from ..errors import ConfigError

__all__ = ["sort_order", "greedy_match", "pair_errors", "distance_xy", "quaternion_yaw", "load_kernels"]


def quaternion_yaw(rotation: np.ndarray) -> np.ndarray:
    """Yaw (rad) of quaternions as the devkit's ``quaternion_yaw(Quaternion(q))`` computes it.

    ``arctan2`` of the rotated +x axis, from pyquaternion's rotation matrix with its rounding
    (a non-unit quaternion is normalised; a zero quaternion gives the zero matrix, so yaw 0).

    Parameters
    ----------
    rotation : ndarray of shape (N, 4), float64
        Quaternions ``(w, x, y, z)``, finite, any norm.

    Returns
    -------
    ndarray of shape (N,), float64
        Yaw in (-π, π].
    """
    q = np.ascontiguousarray(rotation, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ConfigError(f"quaternion_yaw: rotation: expected shape (N, 4) as (w, x, y, z), got {q.shape}")
    heading = heading_kernel(q)
    return np.arctan2(heading[:, 1], heading[:, 0])


def load_kernels() -> None:
    """Load (or compile) the kernels now, with tiny inputs: the first call of a cached numba
    kernel in a process costs ~0.3 s, which then does not land inside a timed evaluation."""
    one = np.zeros((1, 2))
    greedy_match_kernel(np.zeros(1, np.int64), np.zeros(1, np.int64), one, np.array([0, 1], np.int64), one,
                         np.ones(1))
    pair_errors_kernel(one, one, one, one, np.ones((1, 3)), np.ones((1, 3)), np.zeros(1), np.zeros(1), 1.0)
    heading_kernel(np.ones((1, 4)))


def sort_order(score: np.ndarray) -> np.ndarray:
    """Visit order of predictions: descending ``(score, index)``, the devkit's tie order.

    Parameters
    ----------
    score : ndarray of shape (P,), float64
        Scores in flat order (samples in file order, then boxes).

    Returns
    -------
    ndarray of shape (P,), int64
        Indices into ``score``; among equal scores the larger index comes first.
    """
    score = np.asarray(score, dtype=np.float64)
    if score.ndim != 1:
        raise ConfigError(f"sort_order: score: expected shape (P,), got {score.shape}")
    return np.argsort(score, kind="stable")[::-1].astype(np.int64)


def distance_xy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """xy centre distance (m) of (N, >=2) arrays, rounded as the matching kernel does."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] < 2 or a.shape[0] != b.shape[0] or b.ndim != 2 or b.shape[1] < 2:
        raise ConfigError(f"distance_xy: expected two (N, >=2) arrays of one length, got {a.shape} and {b.shape}")
    a = np.ascontiguousarray(a[:, :2])
    b = np.ascontiguousarray(b[:, :2])
    zero = np.zeros(a.shape[0])
    ones = np.ones((a.shape[0], 3))
    return pair_errors_kernel(a, b, a, a, ones, ones, zero, zero, 2 * math.pi)[0]


def greedy_match(order: np.ndarray, pred_sample: np.ndarray, pred_xy: np.ndarray, gt_ptr: np.ndarray,
                 gt_xy: np.ndarray, thresholds) -> np.ndarray:
    """Greedy matching of one class's predictions to its ground truth at several thresholds.

    Parameters
    ----------
    order : ndarray of shape (P,), int64
        Visit order (see :func:`sort_order`), indices into the prediction arrays.
    pred_sample : ndarray of shape (P,), int64
        Sample index of each prediction (into ``gt_ptr``).
    pred_xy : ndarray of shape (P, 2), float64
        Prediction centres (m, global xy).
    gt_ptr : ndarray of shape (S + 1,), int64
        Ground truth of sample ``s`` is ``gt_xy[gt_ptr[s]:gt_ptr[s + 1]]``, in annotation order.
    gt_xy : ndarray of shape (G, 2), float64
        Ground-truth centres (m, global xy).
    thresholds : sequence of float, length T
        Match thresholds (m); a match needs a distance strictly below.

    Returns
    -------
    ndarray of shape (T, P), int64
        For the k-th visited prediction, the index of its ground-truth match, or -1 (a false
        positive).
    """
    order = np.ascontiguousarray(order, dtype=np.int64)
    pred_sample = np.ascontiguousarray(pred_sample, dtype=np.int64)
    pred_xy = np.ascontiguousarray(pred_xy, dtype=np.float64).reshape(-1, 2)
    gt_ptr = np.ascontiguousarray(gt_ptr, dtype=np.int64)
    gt_xy = np.ascontiguousarray(gt_xy, dtype=np.float64).reshape(-1, 2)
    ths = np.ascontiguousarray(thresholds, dtype=np.float64).reshape(-1)
    if pred_xy.shape[0] != pred_sample.shape[0] or order.shape[0] > pred_xy.shape[0]:
        raise ConfigError("greedy_match: order, pred_sample and pred_xy disagree in length")
    if pred_sample.size and (pred_sample.min() < 0 or pred_sample.max() >= gt_ptr.shape[0] - 1):
        raise ConfigError("greedy_match: a pred_sample index is outside gt_ptr")
    if gt_ptr.size == 0 or gt_ptr[-1] != gt_xy.shape[0]:
        raise ConfigError("greedy_match: gt_ptr must end at len(gt_xy)")
    return greedy_match_kernel(order, pred_sample, pred_xy, gt_ptr, gt_xy, ths)


def pair_errors(pred_xy, gt_xy, pred_vel, gt_vel, pred_wlh, gt_wlh, pred_yaw, gt_yaw, period: float):
    """TP errors of matched pairs: translation, velocity, scale and orientation.

    Parameters
    ----------
    pred_xy, gt_xy : ndarray of shape (M, 2), float64
        Centres (m, global xy) of the matched prediction and ground truth.
    pred_vel, gt_vel : ndarray of shape (M, 2), float64
        Velocities (m/s, global xy); NaN propagates.
    pred_wlh, gt_wlh : ndarray of shape (M, 3), float64
        Sizes ``(w, l, h)`` (m).
    pred_yaw, gt_yaw : ndarray of shape (M,), float64
        Yaw (rad) from the quaternions (the devkit's ``quaternion_yaw``).
    period : float
        Orientation period (rad): 2π, or π for barriers.

    Returns
    -------
    trans, vel, scale, orient : ndarray of shape (M,), float64
        Centre distance (m), velocity error (m/s), ``1 - IoU`` of aligned boxes, and the
        absolute yaw difference (rad) in [0, π].
    """
    m = np.shape(pred_xy)[0] if np.ndim(pred_xy) else -1
    arrays = {"pred_xy": (pred_xy, (m, 2)), "gt_xy": (gt_xy, (m, 2)), "pred_vel": (pred_vel, (m, 2)),
              "gt_vel": (gt_vel, (m, 2)), "pred_wlh": (pred_wlh, (m, 3)), "gt_wlh": (gt_wlh, (m, 3)),
              "pred_yaw": (pred_yaw, (m,)), "gt_yaw": (gt_yaw, (m,))}
    for name, (value, shape) in arrays.items():
        if np.shape(value) != shape:
            raise ConfigError(f"pair_errors: {name}: expected shape {shape}, got {np.shape(value)}")
    if isinstance(period, bool) or not isinstance(period, (int, float, np.floating)) or not period > 0:
        raise ConfigError(f"pair_errors: period: expected a positive angle (rad), got {period!r}")
    c = {name: np.ascontiguousarray(value, dtype=np.float64) for name, (value, _) in arrays.items()}
    return pair_errors_kernel(c["pred_xy"], c["gt_xy"], c["pred_vel"], c["gt_vel"], c["pred_wlh"], c["gt_wlh"],
                               c["pred_yaw"], c["gt_yaw"], float(period))
