"""The fused numba kernel behind ``object_depth_targets`` (rules exact / corners / crossdtr).

One call per sample does what ``boxes_2d`` → ``rasterize_boxes`` → ``discretize`` do in three:
corners, 2D boxes and validity of every box in every camera, the nearest-object raster, and the
bins — with no Python in between. A cell's bin is the bin of its owner's float32 depth, so each
box is discretized once and its bin painted with its depth (the same values a per-cell pass over
the depth map gives). It calls the kernels of those modules, the sort-and-paint step included
(``raster.paint_nearest``); tests/test_targets.py checks that both paths give identical arrays.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .boxes import box2d_one, box_corners_one, centre_depth
from .discretize import target_kernel
from .raster import paint_nearest

__all__ = ["targets_kernel"]


@kernel()
def targets_kernel(boxes, keep, cams, width, height, rule, z_near, depth_filter, depth_min, depth_max,
                   pixel, cell_h, cell_w, mode, consts, num_bins,
                   uv, valid, box_depth, depth_out, owner_out, bins_out):
    """Fill ``uv`` (M, N, 4), ``valid`` (M, N), ``box_depth`` (M, N) and the (M, H, W) maps.

    boxes (N, 7) float64 LiDAR frame; keep (N,) bool (class / point / visibility filters);
    cams (M, 3 or 4, 4) float64 (rows 0-2 used); ``consts`` are ``discretize``'s float32 constants for ``mode``.
    Outputs arrive uninitialised.
    """
    n_boxes = boxes.shape[0]
    n_cams, h_out, w_out = owner_out.shape
    owner_out[:] = -1
    depth_out[:] = 0.0
    bins_out[:] = num_bins
    corners = np.empty((n_boxes, 8, 3))
    usable = np.empty(n_boxes, np.bool_)
    for n in range(n_boxes):
        box_corners_one(boxes, n, corners)
        ok = keep[n]
        for k in range(7):
            ok = ok and math.isfinite(boxes[n, k])
        usable[n] = ok
    h = np.empty((8, 3))
    keys = np.empty(n_boxes, np.float64)
    index = np.empty(n_boxes, np.int64)
    d32 = np.empty(n_boxes, np.float32)
    box_bins = np.empty(n_boxes, np.int32)
    for m in range(n_cams):
        k = 0
        for n in range(n_boxes):
            d = centre_depth(cams, m, boxes, n)
            box_depth[m, n] = d
            seen = box2d_one(rule, cams, m, boxes, corners, n, width, height, z_near, h, uv)
            ok = seen and usable[n] and (not depth_filter or depth_min <= d <= depth_max)
            valid[m, n] = ok
            if ok:
                keys[k] = d
                index[k] = n
                k += 1
        # per-box bins, from the float32 depth the map holds
        for t in range(k):
            d32[t] = np.float32(keys[t])
        target_kernel(d32[:k], mode, consts, True, box_bins[:k])
        paint_nearest(uv, m, keys, index, k, d32, box_bins, pixel, cell_h, cell_w,
                      owner_out[m], depth_out[m], bins_out[m], True)
