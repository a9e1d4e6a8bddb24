"""numba kernels of :mod:`depthlabels.eval.matching`: greedy matching, pair errors, quaternion headings.

Distances and rotations are rounded as the devkit's numpy / BLAS calls compute them (a fused
multiply-add where ``ddot`` / ``dgemm`` use one); the module docstring of ``eval.matching`` gives
the matching rule, its wrappers validate and convert the arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba.core import types
from numba.extending import intrinsic

from .jit import kernel

__all__ = ["fma", "norm2", "greedy_match_kernel", "pair_errors_kernel", "heading_kernel"]


@intrinsic
def fma(typingctx, a, b, c):
    """Fused multiply-add ``a * b + c`` with one rounding (LLVM ``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@kernel(inline="always")
def norm2(dx: float, dy: float) -> float:
    return math.sqrt(fma(dy, dy, dx * dx))


@kernel()
def greedy_match_kernel(order, pred_sample, pred_xy, gt_ptr, gt_xy, thresholds):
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
                d = norm2(pred_xy[p, 0] - gt_xy[g, 0], pred_xy[p, 1] - gt_xy[g, 1])
                if d < best:
                    best = d
                    best_g = g
            if best < threshold:
                taken[t, best_g] = True
                match[t, k] = best_g
    return match


@kernel()
def pair_errors_kernel(pred_xy, gt_xy, pred_vel, gt_vel, pred_wlh, gt_wlh, pred_yaw, gt_yaw, period):
    n = pred_xy.shape[0]
    trans = np.empty(n)
    vel = np.empty(n)
    scale = np.empty(n)
    orient = np.empty(n)
    for i in range(n):
        trans[i] = norm2(pred_xy[i, 0] - gt_xy[i, 0], pred_xy[i, 1] - gt_xy[i, 1])
        vel[i] = norm2(pred_vel[i, 0] - gt_vel[i, 0], pred_vel[i, 1] - gt_vel[i, 1])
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


@kernel()
def heading_kernel(q):
    """The rotated +x axis ``(x, y)`` of each quaternion, rounded as the devkit computes it."""
    n = q.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        a, b, c, d = q[i, 0], q[i, 1], q[i, 2], q[i, 3]
        # pyquaternion's _normalise: np.dot(q, q) (BLAS ddot: a sequential FMA chain), then
        # q / sqrt(.) unless within 1e-14 of 1 or zero (a zero quaternion stays zero)
        squares = fma(d, d, fma(c, c, fma(b, b, a * a)))
        if not abs(1.0 - squares) < 1e-14:
            norm = math.sqrt(squares)
            if norm > 0:
                a, b, c, d = a / norm, b / norm, c / norm, d / norm
        # column 0 of (Q @ Qbar^T)[1:, 1:] (BLAS dgemm: over k in order, FMA); "+ 0.0" as the
        # devkit's dgemv with [1, 0, 0] turns -0.0 into +0.0
        out[i, 0] = fma(c, -c, fma(-d, d, fma(a, a, b * b))) + 0.0
        out[i, 1] = fma(-b, -c, fma(a, d, fma(d, a, c * b))) + 0.0
    return out
