"""numba kernels of the online targets (``training.OnlineTargets``): a batch of augmented samples in two calls.

``draw_kernel`` draws every sample's augmentation parameters (``augment.ImageAugConfig`` /
``BEVAugConfig`` train mode on ``augment.sample_rng``'s SplitMix64 stream: the same draws, in the
same order, with the same arithmetic, so the same bits as the Python policies give),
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

__all__ = ["augment_kernel", "batch_targets_kernel", "bev_matrix", "draw_kernel", "image_matrix"]

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2⁻⁵³

# Image policy parameters (``draw_kernel``'s ``image``), ``augment.ImageAugConfig``'s fields in order.
IMAGE_FH, IMAGE_FW, RESIZE_LO, RESIZE_HI, BOT_LO, BOT_HI, ROT_LO, ROT_HI, RAND_FLIP, OFFSET, PER_CAMERA = range(11)
# BEV policy parameters (``draw_kernel``'s ``bev``): ``augment.BEVAugConfig``'s, then 1.0 when there is one.
BEV_ROT_LO, BEV_ROT_HI, SCALE_LO, SCALE_HI, FLIP_DX, FLIP_DY, BEV_ON = range(7)


@kernel(inline="always")
def _mix64(z):
    """SplitMix64's output function (``augment._mix64``) on a uint64, wrapping as it does."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@kernel(inline="always")
def _next_unit(state):
    """Draw ``SampleStream.random()`` from ``state`` (a (1,) uint64 array, advanced): [0, 1)."""
    state[0] += _GAMMA
    return float(_mix64(state[0]) >> np.uint64(11)) * _TO_UNIT


@kernel()
def draw_kernel(seed, epoch, indices, sizes, image, bev, frames_out, frame_of_out, transforms_out, ok_out):
    """Each sample's ``OnlineTargets._draw`` in train mode with an image policy, as kernel arrays.

    seed, epoch : uint64 (``augment.sample_rng``'s, in range); indices (B,) uint64 < 2³²; sizes
    (B, M, 2) int64 source (H, W) of each camera; image (11,) / bev (7,) float64 policy
    parameters (the constants above). Out: frames_out (B·M, 7) float64 rows of ``image_matrix``
    (only the first of a sample's rows when one draw serves all its cameras), frame_of_out (B, M)
    int64, transforms_out (B, 4) float64 rows of ``bev_matrix``, ok_out (B,) bool: False where a
    resize leaves a camera no pixels (``ImageAugConfig.sample`` / ``CameraFrame`` raise there; the
    caller redraws in Python for the error).

    The draws per camera: resize, bottom cut, crop x, flip (only with ``rand_flip``), rotation;
    then per sample: BEV rotation, scale, flip x, flip y (``ImageAugConfig.sample``,
    ``BEVAugConfig.sample``). Python's ``a + (b - a) * random()`` and ``int()`` (truncation) are
    the same IEEE operations here, so the rows equal ``training._frame_row`` of the Python frames.
    """
    n_samples, n_cams = sizes.shape[0], sizes.shape[1]
    fh, fw = image[IMAGE_FH], image[IMAGE_FW]
    state = np.empty(1, np.uint64)
    base = _mix64(seed)
    row = 0
    for b in range(n_samples):
        state[0] = _mix64(base + ((epoch << np.uint64(32)) | indices[b]))
        ok_out[b] = True
        draws = n_cams if image[PER_CAMERA] != 0.0 else min(n_cams, 1)
        for m in range(n_cams):
            h, w = float(sizes[b, m, 0]), float(sizes[b, m, 1])
            if m >= draws:  # the first camera's draw, resized for this camera's size
                frame_of_out[b, m] = frame_of_out[b, 0]
                if int(w * frames_out[frame_of_out[b, 0], 0]) < 1 or int(h * frames_out[frame_of_out[b, 0], 0]) < 1:
                    ok_out[b] = False
                continue
            resize = image[RESIZE_LO] + (image[RESIZE_HI] - image[RESIZE_LO]) * _next_unit(state)
            if image[OFFSET] != 0.0:
                resize = fw / w + resize
            new_w, new_h = int(w * resize), int(h * resize)
            cut = image[BOT_LO] + (image[BOT_HI] - image[BOT_LO]) * _next_unit(state)
            crop_h = int((1.0 - cut) * new_h) - int(fh)
            crop_w = int(float(max(0, new_w - int(fw))) * _next_unit(state))
            flip = 0.0
            if image[RAND_FLIP] != 0.0:
                flip = 1.0 if min(int(_next_unit(state) * 2.0), 1) == 1 else 0.0
            rotate = image[ROT_LO] + (image[ROT_HI] - image[ROT_LO]) * _next_unit(state)
            if new_w < 1 or new_h < 1 or not (resize > 0.0 and math.isfinite(resize)):
                ok_out[b] = False
            out = frames_out[row]
            out[0], out[1], out[2], out[3], out[4], out[5], out[6] = resize, crop_w, crop_h, flip, rotate, fw, fh
            frame_of_out[b, m] = row
            row += 1
        tr = transforms_out[b]
        if bev[BEV_ON] == 0.0:
            tr[0], tr[1], tr[2], tr[3] = 0.0, 1.0, 0.0, 0.0
            continue
        tr[0] = bev[BEV_ROT_LO] + (bev[BEV_ROT_HI] - bev[BEV_ROT_LO]) * _next_unit(state)
        tr[1] = bev[SCALE_LO] + (bev[SCALE_HI] - bev[SCALE_LO]) * _next_unit(state)
        tr[2] = 1.0 if _next_unit(state) < bev[FLIP_DX] else 0.0
        tr[3] = 1.0 if _next_unit(state) < bev[FLIP_DY] else 0.0
    return row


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
