"""Greedy centre-distance matching and per-match TP errors, as numba kernels.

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
from numba.core import types
from numba.extending import intrinsic

from .._kernels.jit import kernel
from ..errors import ConfigError

__all__ = ["sort_order", "greedy_match", "pair_errors", "distance_xy", "load_kernels"]


@intrinsic
def _fma(typingctx, a, b, c):
    """Fused multiply-add ``a * b + c`` with one rounding (LLVM ``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@kernel(inline="always")
def _norm2(dx: float, dy: float) -> float:
    return math.sqrt(_fma(dy, dy, dx * dx))


@kernel()
def _greedy_match_kernel(order, pred_sample, pred_xy, gt_ptr, gt_xy, thresholds):
    n_th = thresholds.shape[0]
    n_pred = order.shape[0]
    match = np.full((n_th, n_pred), -1, dtype=np.int64)
    taken = np.zeros((n_th, gt_xy.shape[0]), dtype=np.bool_)
    for t in range(n_th):
        threshold = thresholds[t]
        for k in range(n_pred):
            p = order[k]
            s = pred_sample[p]
            best = np.inf
            best_g = -1
            for g in range(gt_ptr[s], gt_ptr[s + 1]):
                if taken[t, g]:
                    continue
                d = _norm2(pred_xy[p, 0] - gt_xy[g, 0], pred_xy[p, 1] - gt_xy[g, 1])
                if d < best:
                    best = d
                    best_g = g
            if best < threshold:
                taken[t, best_g] = True
                match[t, k] = best_g
    return match


@kernel()
def _pair_errors_kernel(pred_xy, gt_xy, pred_vel, gt_vel, pred_wlh, gt_wlh, pred_yaw, gt_yaw, period):
    n = pred_xy.shape[0]
    trans = np.empty(n)
    vel = np.empty(n)
    scale = np.empty(n)
    orient = np.empty(n)
    for i in range(n):
        trans[i] = _norm2(pred_xy[i, 0] - gt_xy[i, 0], pred_xy[i, 1] - gt_xy[i, 1])
        vel[i] = _norm2(pred_vel[i, 0] - gt_vel[i, 0], pred_vel[i, 1] - gt_vel[i, 1])
        vol_gt = gt_wlh[i, 0] * gt_wlh[i, 1] * gt_wlh[i, 2]
        vol_pred = pred_wlh[i, 0] * pred_wlh[i, 1] * pred_wlh[i, 2]
        inter = min(gt_wlh[i, 0], pred_wlh[i, 0]) * min(gt_wlh[i, 1], pred_wlh[i, 1]) \
            * min(gt_wlh[i, 2], pred_wlh[i, 2])
        scale[i] = 1.0 - inter / (vol_gt + vol_pred - inter)
        diff = (gt_yaw[i] - pred_yaw[i] + period / 2) % period - period / 2
        if diff > math.pi:
            diff = diff - 2 * math.pi
        orient[i] = abs(diff)
    return trans, vel, scale, orient


def load_kernels() -> None:
    """Load (or compile) the kernels now, with tiny inputs: the first call of a cached numba
    kernel in a process costs ~0.3 s, which then does not land inside a timed evaluation."""
    one = np.zeros((1, 2))
    _greedy_match_kernel(np.zeros(1, np.int64), np.zeros(1, np.int64), one, np.array([0, 1], np.int64), one,
                         np.ones(1))
    _pair_errors_kernel(one, one, one, one, np.ones((1, 3)), np.ones((1, 3)), np.zeros(1), np.zeros(1), 1.0)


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
    return np.argsort(score, kind="stable")[::-1].astype(np.int64)


def distance_xy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """xy centre distance (m) of (N, >=2) arrays, rounded as the matching kernel does."""
    a = np.ascontiguousarray(a[:, :2], dtype=np.float64)
    b = np.ascontiguousarray(b[:, :2], dtype=np.float64)
    zero = np.zeros(a.shape[0])
    ones = np.ones((a.shape[0], 3))
    return _pair_errors_kernel(a, b, a, a, ones, ones, zero, zero, 2 * math.pi)[0]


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
    return _greedy_match_kernel(order, pred_sample, pred_xy, gt_ptr, gt_xy, ths)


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
    def c(x, width=None):
        x = np.ascontiguousarray(x, dtype=np.float64)
        return x.reshape(-1, width) if width else x.reshape(-1)

    return _pair_errors_kernel(c(pred_xy, 2), c(gt_xy, 2), c(pred_vel, 2), c(gt_vel, 2),
                               c(pred_wlh, 3), c(gt_wlh, 3), c(pred_yaw), c(gt_yaw), float(period))
