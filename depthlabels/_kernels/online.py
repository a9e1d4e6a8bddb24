"""numba kernels of the online targets (``training.OnlineTargets``): a batch of augmented samples in two calls.

``augment_kernel`` moves every sample of a batch to its augmented frame — each camera's
``lidar2img`` through its image matrix and the BEV transform, the GT boxes through the BEV
transform, the matrices made from the frames' parameters with the arithmetic of
``geometry.image_aug_matrix`` and ``augment.BEVTransform.matrix`` (so they are the same bits) —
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

__all__ = ["augment_kernel", "batch_targets_kernel", "bev_matrix", "image_matrix"]


@kernel()
def image_matrix(frame, out):
    """``geometry.image_aug_matrix`` of one camera frame, the same arithmetic in the same order.

    frame (7,) float64: resize, crop x0, crop y0, flip (1.0 / 0.0), rotate_deg, output W, output H
    (the rotation is about the output centre and the flip over the output width, as
    ``CameraFrame.matrix``). out (3, 3) float64.
    """
    sx = frame[0]
    x0, y0 = frame[1], frame[2]
    if frame[3] != 0.0:
        a_u, t_u = -sx, frame[5] + x0
    else:
        a_u, t_u = sx, -x0
    t_v = -y0
    out[2, 0], out[2, 1], out[2, 2] = 0.0, 0.0, 1.0
    if frame[4] == 0.0:
        out[0, 0], out[0, 1], out[0, 2] = a_u, 0.0, t_u
        out[1, 0], out[1, 1], out[1, 2] = 0.0, sx, t_v
        return
    theta = math.radians(frame[4])
    c, s = math.cos(theta), math.sin(theta)
    cu, cv = frame[5] / 2.0, frame[6] / 2.0
    du, dv = t_u - cu, t_v - cv
    out[0, 0], out[0, 1], out[0, 2] = c * a_u, s * sx, c * du + s * dv + cu
    out[1, 0], out[1, 1], out[1, 2] = -s * a_u, c * sx, -s * du + c * dv + cv


@kernel()
def bev_matrix(transform, out):
    """``augment.BEVTransform.matrix``, the same arithmetic in the same order: transform (4,) float64
    rotate_deg, scale, flip_dx, flip_dy (1.0 / 0.0); out (3, 3) float64 ``F @ S @ R``."""
    a = math.radians(transform[0])
    c, s = math.cos(a), math.sin(a)
    fx = -1.0 if transform[2] != 0.0 else 1.0
    fy = -1.0 if transform[3] != 0.0 else 1.0
    k = transform[1]
    out[0, 0], out[0, 1], out[0, 2] = fx * k * c, -fx * k * s, 0.0
    out[1, 0], out[1, 1], out[1, 2] = fy * k * s, fy * k * c, 0.0
    out[2, 0], out[2, 1], out[2, 2] = 0.0, 0.0, k


@kernel()
def augment_kernel(src_cams, frames, frame_of, transforms, box_start, boxes, cams_out, boxes_out, bev_out):
    """Fill ``cams_out`` (B, M, 4, 4), ``boxes_out`` (sum N, 7) and ``bev_out`` (B, 3, 3) with the
    augmented frames' values.

    src_cams (B, M, 4, 4) float64 source ``lidar2img``; frames (F, 7) float64 camera frames (see
    ``image_matrix``), camera m of sample b using row ``frame_of[b, m]`` (a frame shared by every
    camera of a sample is one row); transforms (B, 4) float64 BEV transforms (see ``bev_matrix``):
    the identity (0, 1, 0, 0) moves nothing, boxes and matrices pass through untouched. boxes
    (sum N, 7) float64, sample b's rows ``box_start[b]:box_start[b + 1]``.

    Per camera: ``A4 @ src`` then, for a BEV transform B = F k R, ``@ inv(B4)`` with
    ``inv(B4)[:3, :3] = Bᵀ / k²`` (F and R orthogonal). Per box: centre ``B @ xyz``, size
    ``k·(l, w, h)``, yaw + rotation, then ``π - yaw`` (x mirrored), ``-yaw`` (y mirrored), wrapped
    by ``atan2(sin, cos)``.
    """
    n_samples, n_cams = src_cams.shape[0], src_cams.shape[1]
    t = np.empty((4, 4))
    inv = np.empty((3, 3))
    img_aug = np.empty((frames.shape[0], 3, 3))
    for f in range(frames.shape[0]):
        image_matrix(frames[f], img_aug[f])
    for b in range(n_samples):
        tr = transforms[b]
        moved = not (tr[0] == 0.0 and tr[1] == 1.0 and tr[2] == 0.0 and tr[3] == 0.0)
        bev = bev_out[b]
        bev_matrix(tr, bev)
        k2 = bev[2, 2] * bev[2, 2]
        for i in range(3):
            for j in range(3):
                inv[i, j] = bev[j, i] / k2
        for m in range(n_cams):
            aug = img_aug[frame_of[b, m]]
            for i in range(4):  # t = A4 @ src: A4 = [[A, 0], [0, 1]]
                for j in range(4):
                    if i < 3:
                        s = 0.0
                        for q in range(3):
                            s += aug[i, q] * src_cams[b, m, q, j]
                        t[i, j] = s
                    else:
                        t[i, j] = src_cams[b, m, 3, j]
            for i in range(4):
                if moved:  # t @ inv(B4): inv(B4) = [[Bᵀ/k², 0], [0, 1]]
                    for j in range(3):
                        s = 0.0
                        for q in range(3):
                            s += t[i, q] * inv[q, j]
                        cams_out[b, m, i, j] = s
                    cams_out[b, m, i, 3] = t[i, 3]
                else:
                    for j in range(4):
                        cams_out[b, m, i, j] = t[i, j]
        scale = bev[2, 2]
        yaw_rotation = math.radians(tr[0])
        for n in range(box_start[b], box_start[b + 1]):
            if not moved:
                for j in range(7):
                    boxes_out[n, j] = boxes[n, j]
                continue
            x, y, z = boxes[n, 0], boxes[n, 1], boxes[n, 2]
            for i in range(3):
                boxes_out[n, i] = bev[i, 0] * x + bev[i, 1] * y + bev[i, 2] * z
            for j in range(3, 6):
                boxes_out[n, j] = boxes[n, j] * scale
            yaw = boxes[n, 6] + yaw_rotation
            if tr[2] != 0.0:
                yaw = math.pi - yaw
            if tr[3] != 0.0:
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
