"""numba kernels of the online targets (``training.OnlineTargets``): a batch of augmented samples in two calls.

``augment_kernel`` moves every sample of a batch to its augmented frame — each camera's
``lidar2img`` through its image matrix and the BEV transform, the GT boxes through the BEV
transform (the formulas of ``training.Augmentation.lidar2img`` and ``augment.BEVTransform``) —
and ``batch_targets_kernel`` makes each sample's object targets with the fused targets kernel
(``_kernels.targets.targets_kernel``, the one ``object_depth_targets`` calls), so a sample's
targets are exactly ``object_depth_targets`` of its augmented boxes and matrices. Each sample is
computed by the same scalar code whatever else is in its batch: a batch of one gives the same
bits as a batch of many.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .targets import targets_kernel

__all__ = ["augment_kernel", "batch_targets_kernel"]


@kernel()
def augment_kernel(src_cams, img_aug, bev, bev_yaw, bev_flip, moved, box_start, boxes, cams_out, boxes_out):
    """Fill ``cams_out`` (B, M, 4, 4) and ``boxes_out`` (sum N, 7) with the augmented frames' values.

    src_cams (B, M, 4, 4) float64 source ``lidar2img``; img_aug (B, M, 3, 3) float64 source pixels →
    augmented pixels; bev (B, 3, 3) float64 ``F @ k R`` (original → augmented LiDAR frame, scale k);
    bev_yaw (B,) float64 rotation (rad); bev_flip (B, 2) bool (x, y mirrored); moved (B,) bool
    (False: no BEV transform, boxes and matrices pass through untouched). boxes (sum N, 7)
    float64, sample b's rows ``box_start[b]:box_start[b + 1]``.

    Per camera: ``A4 @ src`` then, when moved, ``@ inv(B4)`` with ``inv(B4)[:3, :3] = Bᵀ / k²``
    (F and R orthogonal). Per box: centre ``B @ xyz``, size ``k·(l, w, h)``, yaw + rotation, then
    ``π - yaw`` (x mirrored), ``-yaw`` (y mirrored), wrapped by ``atan2(sin, cos)``.
    """
    n_samples, n_cams = src_cams.shape[0], src_cams.shape[1]
    t = np.empty((4, 4))
    inv = np.empty((3, 3))
    for b in range(n_samples):
        k2 = bev[b, 2, 2] * bev[b, 2, 2]
        for i in range(3):
            for j in range(3):
                inv[i, j] = bev[b, j, i] / k2
        for m in range(n_cams):
            for i in range(4):  # t = A4 @ src: A4 = [[A, 0], [0, 1]]
                for j in range(4):
                    if i < 3:
                        s = 0.0
                        for q in range(3):
                            s += img_aug[b, m, i, q] * src_cams[b, m, q, j]
                        t[i, j] = s
                    else:
                        t[i, j] = src_cams[b, m, 3, j]
            for i in range(4):
                if moved[b]:  # t @ inv(B4): inv(B4) = [[Bᵀ/k², 0], [0, 1]]
                    for j in range(3):
                        s = 0.0
                        for q in range(3):
                            s += t[i, q] * inv[q, j]
                        cams_out[b, m, i, j] = s
                    cams_out[b, m, i, 3] = t[i, 3]
                else:
                    for j in range(4):
                        cams_out[b, m, i, j] = t[i, j]
        scale = bev[b, 2, 2]
        for n in range(box_start[b], box_start[b + 1]):
            if not moved[b]:
                for j in range(7):
                    boxes_out[n, j] = boxes[n, j]
                continue
            x, y, z = boxes[n, 0], boxes[n, 1], boxes[n, 2]
            for i in range(3):
                boxes_out[n, i] = bev[b, i, 0] * x + bev[b, i, 1] * y + bev[b, i, 2] * z
            for j in range(3, 6):
                boxes_out[n, j] = boxes[n, j] * scale
            yaw = boxes[n, 6] + bev_yaw[b]
            if bev_flip[b, 0]:
                yaw = math.pi - yaw
            if bev_flip[b, 1]:
                yaw = -yaw
            boxes_out[n, 6] = math.atan2(math.sin(yaw), math.cos(yaw))


@kernel()
def batch_targets_kernel(boxes, box_start, keep, cams, width, height, rule, z_near, depth_filter, depth_min, depth_max,
                         pixel, cell_h, cell_w, mode, consts, num_bins, uv, valid, box_depth, depth_out, owner_out,
                         bins_out):
    """``targets_kernel`` on each sample of a batch.

    boxes (sum N, 7) float64 and keep (sum N,) bool, sample b's rows ``box_start[b]:box_start[b + 1]``;
    cams (B, M, 4, 4) float64. Per-box outputs are flat, sample b's block starting at
    ``M · box_start[b]``: ``uv`` (M · sum N · 4,) float64 (sample b's block read as (M, N_b, 4)),
    ``valid`` (M · sum N,) bool and ``box_depth`` (M · sum N,) float64 (blocks read as (M, N_b)).
    The maps are (B, M, H, W). Outputs arrive uninitialised.
    """
    n_cams = cams.shape[1]
    for b in range(cams.shape[0]):
        lo, hi = box_start[b], box_start[b + 1]
        n = hi - lo
        at = n_cams * lo
        targets_kernel(boxes[lo:hi], keep[lo:hi], cams[b], width, height, rule, z_near, depth_filter, depth_min,
                       depth_max, pixel, cell_h, cell_w, mode, consts, num_bins,
                       uv[4 * at:4 * (at + n_cams * n)].reshape((n_cams, n, 4)),
                       valid[at:at + n_cams * n].reshape((n_cams, n)),
                       box_depth[at:at + n_cams * n].reshape((n_cams, n)),
                       depth_out[b], owner_out[b], bins_out[b])
