"""numba kernel of :mod:`depthlabels.eval.rays`: the GT ray each false positive lies on."""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel

__all__ = ["ray_kernel"]


@kernel()
def ray_kernel(fp_xyz, fp_sample, gt_ptr, gt_xyz, gt_origin, use_3d, cos_tol, min_range_diff):
    n = fp_xyz.shape[0]
    best_gt = np.full(n, -1, dtype=np.int64)
    best_angle = np.full(n, np.inf)
    dims = 3 if use_3d else 2
    for i in range(n):
        s = fp_sample[i]
        for g in range(gt_ptr[s], gt_ptr[s + 1]):
            uu = 0.0
            vv = 0.0
            uv = 0.0
            for k in range(dims):
                u = gt_xyz[g, k] - gt_origin[g, k]
                v = fp_xyz[i, k] - gt_origin[g, k]
                uu += u * u
                vv += v * v
                uv += u * v
            if uu <= 0.0 or vv <= 0.0:
                continue
            ru = math.sqrt(uu)
            rv = math.sqrt(vv)
            cos_a = uv / (ru * rv)
            if cos_a < cos_tol or abs(rv - ru) < min_range_diff:
                continue
            angle = math.acos(min(1.0, cos_a))
            if angle < best_angle[i]:
                best_angle[i] = angle
                best_gt[i] = g
    return best_gt, best_angle
