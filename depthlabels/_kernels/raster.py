"""numba kernels of :mod:`depthlabels.raster`: cell ranges, the sort-and-paint step, LiDAR depth, points in boxes,
object-LiDAR depth (from 3D points, or from projected points that carry their box).

Grid and pixel conventions are those of ``raster`` (docs/raster.md). Kernels are parallel over
cameras (or points), each thread writing its own slice of a pre-allocated output.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .jit import kernel

__all__ = [
    "cell_range",
    "paint_nearest",
    "rasterize_serial",
    "rasterize_parallel",
    "lidar_depth_kernel",
    "points_in_boxes_kernel",
    "point_box_pairs_kernel",
    "object_lidar_kernel",
    "projected_object_lidar_kernel",
]


@kernel(inline="always")
def _first_center_at_or_after(x, s, n):
    """Smallest c in [0, n] with (c + 0.5)·s >= x (n if none): the exact test, not a rounded ceil."""
    t = x / s - 0.5
    if t <= 0.0:
        c = 0
    elif t >= n:
        c = n
    else:
        c = int(np.ceil(t))
    while c > 0 and (c - 0.5) * s >= x:
        c -= 1
    while c < n and (c + 0.5) * s < x:
        c += 1
    return c


@kernel(inline="always")
def _clamp_index(value, n):
    """A float cell bound → int in [0, n] (done in floats first: no overflow on huge values)."""
    if value <= 0.0:
        return 0
    if value >= n:
        return n
    return int(value)


@kernel(inline="always")
def cell_range(lo, hi, s, n, pixel):
    """[start, stop) cells along one axis (n cells of s pixels) covered by the box side [lo, hi) (pixels)."""
    if pixel == 0:  # center: cell centre in [lo, hi)
        return _first_center_at_or_after(lo, s, n), _first_center_at_or_after(hi, s, n)
    if pixel == 1:  # overlap: floor(lo / s) .. ceil(hi / s) - 1
        return _clamp_index(np.floor(lo / s), n), _clamp_index(np.ceil(hi / s), n)
    # truncate: int(lo / s) .. int(hi / s) - 1, int() rounding toward zero
    return _clamp_index(np.trunc(lo / s), n), _clamp_index(np.trunc(hi / s), n)


@kernel(inline="always")
def paint_nearest(uv, m, keys, index, count, depth32, box_bins, pixel, cell_h, cell_w, own, dep, bns, with_bins):
    """Paint boxes ``index[:count]`` of camera m into its maps: the nearest wins, a tie goes to the first box.

    This is the one copy of the rule, used by the composed path (``rasterize_boxes``) and the
    fused targets kernel. Boxes are sorted by ``keys`` with a stable sort, then painted far →
    near with slice stores (no per-cell depth test; measured ~1.7x faster than explicit row
    loops, which take a view per row): a nearer box
    overwrites a farther one, and among equal keys the box listed first is painted last and wins.

    Parameters
    ----------
    uv : ndarray of shape (M, N, 4), float64
        ``[u1, v1, u2, v2]`` full-image pixels.
    m : int
        The camera.
    keys : ndarray of shape (K,), float64, K >= count
        Sort key of each listed box: its centre depth (m) in camera m.
    index : ndarray of shape (K,), int64
        Box index n of each listed box, in increasing order (that order breaks ties).
    count : int
        Number of listed boxes.
    depth32 : ndarray of shape (K,), float32
        Depth painted for each listed box.
    box_bins : ndarray of shape (K,), int32
        Bin painted for each listed box (read only when ``with_bins``).
    pixel : int
        ``constants.PIXEL_CODE`` of the pixel rule.
    cell_h, cell_w : float
        Cell size in pixels.
    own, dep, bns : ndarray of shape (H_out, W_out), int32, float32 and an integer dtype
        Camera m's owner, depth and bins maps, painted in place (``bns`` only when ``with_bins``).
    with_bins : bool
    """
    h_out, w_out = own.shape
    order = np.argsort(keys[:count], kind="mergesort")
    for t in range(count - 1, -1, -1):
        slot = order[t]
        n = index[slot]
        c0, c1 = cell_range(uv[m, n, 0], uv[m, n, 2], cell_w, w_out, pixel)
        if c1 <= c0:
            continue
        r0, r1 = cell_range(uv[m, n, 1], uv[m, n, 3], cell_h, h_out, pixel)
        own[r0:r1, c0:c1] = np.int32(n)
        dep[r0:r1, c0:c1] = depth32[slot]
        if with_bins:
            bns[r0:r1, c0:c1] = box_bins[slot]


@kernel()
def _paint_camera(boxes2d, box_depth, valid, m, pixel, cell_h, cell_w, dep, own, clear):
    """Rasterize camera m into its (H_out, W_out) slices ``dep`` and ``own`` (``paint_nearest``).

    ``clear``: set ``own`` to -1 and ``dep`` to 0 first (else they arrive so). A box is painted
    when valid with a finite depth and finite ``boxes2d`` (M, N, 4).
    """
    n_boxes = box_depth.shape[1]
    h_out, w_out = own.shape
    if clear:
        for r in range(h_out):
            orow = own[r]
            drow = dep[r]
            for c in range(w_out):
                orow[c] = -1
            for c in range(w_out):
                drow[c] = 0.0
    keys = np.empty(n_boxes, np.float64)
    index = np.empty(n_boxes, np.int64)
    depth32 = np.empty(n_boxes, np.float32)
    k = 0
    for j in range(n_boxes):
        d = box_depth[m, j]
        if valid[m, j] and math.isfinite(d) and math.isfinite(boxes2d[m, j, 0]) \
                and math.isfinite(boxes2d[m, j, 1]) and math.isfinite(boxes2d[m, j, 2]) \
                and math.isfinite(boxes2d[m, j, 3]):
            keys[k] = d
            index[k] = j
            depth32[k] = np.float32(d)
            k += 1
    no_bins = np.empty(0, np.int32)
    no_map = np.empty((0, 0), np.uint8)
    paint_nearest(boxes2d, m, keys, index, k, depth32, no_bins, pixel, cell_h, cell_w, own, dep, no_map, False)


@kernel()
def rasterize_serial(boxes2d, box_depth, valid, pixel, cell_h, cell_w, depth_out, owner_out):
    """One thread; the outputs arrive uninitialised (small grids: clearing in cache is cheapest)."""
    for m in range(box_depth.shape[0]):
        _paint_camera(boxes2d, box_depth, valid, m, pixel, cell_h, cell_w, depth_out[m], owner_out[m], True)


@kernel(parallel=True)
def rasterize_parallel(boxes2d, box_depth, valid, pixel, cell_h, cell_w, depth_out, owner_out):
    """A thread per camera; the outputs arrive cleared (large grids: calloc'd zero pages, memset)."""
    for m in numba.prange(box_depth.shape[0]):
        _paint_camera(boxes2d, box_depth, valid, m, pixel, cell_h, cell_w, depth_out[m], owner_out[m], False)


@kernel(inline="always")
def _project_to_cell(cam, x, y, z, img_h, img_w, cell_h, cell_w, h_out, w_out, depth_min, depth_max):
    """(depth, row, col) of a LiDAR point in one camera; row = -1 when it is not kept."""
    d = cam[2, 0] * x + cam[2, 1] * y + cam[2, 2] * z + cam[2, 3]
    if not (d >= depth_min and d < depth_max):
        return d, -1, -1
    u = (cam[0, 0] * x + cam[0, 1] * y + cam[0, 2] * z + cam[0, 3]) / d
    v = (cam[1, 0] * x + cam[1, 1] * y + cam[1, 2] * z + cam[1, 3]) / d
    r, c = _cell_of(u, v, img_h, img_w, cell_h, cell_w, h_out, w_out)
    return d, r, c


@kernel(inline="always")
def _cell_of(u, v, img_h, img_w, cell_h, cell_w, h_out, w_out):
    """(row, col) of the cell holding image point (u, v); (-1, -1) outside ``[0, W) x [0, H)``."""
    if not (u >= 0.0 and u < img_w and v >= 0.0 and v < img_h):
        return -1, -1
    return min(int(math.floor(v / cell_h)), h_out - 1), min(int(math.floor(u / cell_w)), w_out - 1)


@kernel(parallel=True)
def lidar_depth_kernel(points, cams, img_h, img_w, cell_h, cell_w, depth_min, depth_max, out):
    """Min float32 depth of the points falling in each cell, per camera (0 = none)."""
    h_out, w_out = out.shape[1], out.shape[2]
    for m in numba.prange(cams.shape[0]):
        cam = cams[m]
        dst = out[m]
        for p in range(points.shape[0]):
            d, r, c = _project_to_cell(cam, points[p, 0], points[p, 1], points[p, 2], img_h, img_w,
                                       cell_h, cell_w, h_out, w_out, depth_min, depth_max)
            if r < 0:
                continue
            d32 = np.float32(d)
            cur = dst[r, c]
            if cur == 0.0 or d32 < cur:
                dst[r, c] = d32


@kernel()
def projected_lidar_depth_kernel(uv, depth, camera, img_h, img_w, cell_h, cell_w, depth_min, depth_max, out):
    """Min float32 depth of already-projected points per cell of their camera (0 = none); one thread."""
    h_out, w_out = out.shape[1], out.shape[2]
    for p in range(depth.shape[0]):
        d = depth[p]
        if not (d >= depth_min and d < depth_max):
            continue
        r, c = _cell_of(uv[p, 0], uv[p, 1], img_h, img_w, cell_h, cell_w, h_out, w_out)
        if r < 0:
            continue
        d32 = np.float32(d)
        cur = out[camera[p], r, c]
        if cur == 0.0 or d32 < cur:
            out[camera[p], r, c] = d32


@kernel()
def _box_frames(boxes):
    """(N, 8) per box: centre x, y, z, cos(yaw), sin(yaw), l/2, w/2, h/2."""
    frames = np.empty((boxes.shape[0], 8), np.float64)
    for b in range(boxes.shape[0]):
        frames[b, 0] = boxes[b, 0]
        frames[b, 1] = boxes[b, 1]
        frames[b, 2] = boxes[b, 2]
        frames[b, 3] = math.cos(boxes[b, 6])
        frames[b, 4] = math.sin(boxes[b, 6])
        frames[b, 5] = boxes[b, 3] / 2
        frames[b, 6] = boxes[b, 4] / 2
        frames[b, 7] = boxes[b, 5] / 2
    return frames


@kernel(inline="always")
def _inside(frame, x, y, z):
    """Is (x, y, z) in the box: |local x| <= l/2, |local y| <= w/2, |local z| <= h/2 (faces included)."""
    dx = x - frame[0]
    dy = y - frame[1]
    dz = z - frame[2]
    if not abs(dz) <= frame[7]:
        return False
    lx = frame[3] * dx + frame[4] * dy
    ly = frame[3] * dy - frame[4] * dx
    return abs(lx) <= frame[5] and abs(ly) <= frame[6]


@kernel(parallel=True)
def points_in_boxes_kernel(points, boxes, out):
    frames = _box_frames(boxes)
    for p in numba.prange(points.shape[0]):
        hit = -1
        for b in range(frames.shape[0]):
            if _inside(frames[b], points[p, 0], points[p, 1], points[p, 2]):
                hit = b
                break
        out[p] = hit


@kernel(parallel=True)
def object_lidar_kernel(owner, box_index, boxes, points, cams, img_h, img_w, cell_h, cell_w,
                         depth_min, depth_max, out):
    """Where a cell's owner box contains LiDAR points projecting into the cell: their min depth."""
    frames = _box_frames(boxes)
    h_out, w_out = out.shape[1], out.shape[2]
    for m in numba.prange(cams.shape[0]):
        cam = cams[m]
        own = owner[m]
        hit = np.zeros((h_out, w_out), np.float32)
        any_hit = False
        for p in range(points.shape[0]):
            x, y, z = points[p, 0], points[p, 1], points[p, 2]
            d, r, c = _project_to_cell(cam, x, y, z, img_h, img_w, cell_h, cell_w, h_out, w_out,
                                       depth_min, depth_max)
            if r < 0:
                continue
            j = own[r, c]
            if j < 0 or not _inside(frames[box_index[j]], x, y, z):
                continue
            d32 = np.float32(d)
            cur = hit[r, c]
            if cur == 0.0 or d32 < cur:
                hit[r, c] = d32
                any_hit = True
        if any_hit:
            dst = out[m]
            for r in range(h_out):
                for c in range(w_out):
                    if hit[r, c] != 0.0:
                        dst[r, c] = hit[r, c]


@kernel()
def point_box_pairs_kernel(points, boxes):
    """Every (point, containing box) pair: a point once per box that contains it (ascending box), or once
    with box -1 when none does; pairs in point order. The containment test is :func:`_inside`."""
    frames = _box_frames(boxes)
    n = points.shape[0]
    total = 0
    for p in range(n):
        k = 0
        for b in range(frames.shape[0]):
            if _inside(frames[b], points[p, 0], points[p, 1], points[p, 2]):
                k += 1
        total += max(k, 1)
    point = np.empty(total, np.int64)
    box = np.empty(total, np.int64)
    at = 0
    for p in range(n):
        first = at
        for b in range(frames.shape[0]):
            if _inside(frames[b], points[p, 0], points[p, 1], points[p, 2]):
                point[at] = p
                box[at] = b
                at += 1
        if at == first:
            point[at] = p
            box[at] = -1
            at += 1
    return point, box


@kernel()
def projected_object_lidar_kernel(owner, box_index, uv, depth, camera, box, img_h, img_w, cell_h, cell_w,
                                  depth_min, depth_max, out):
    """:func:`object_lidar_kernel` on already-projected points that carry the box containing them: a point
    counts in a cell whose owner j has ``box_index[j] == box[p]``; one thread."""
    h_out, w_out = out.shape[1], out.shape[2]
    hit = np.zeros(out.shape, np.float32)
    for p in range(depth.shape[0]):
        if box[p] < 0:
            continue
        d = depth[p]
        if not (d >= depth_min and d < depth_max):
            continue
        r, c = _cell_of(uv[p, 0], uv[p, 1], img_h, img_w, cell_h, cell_w, h_out, w_out)
        if r < 0:
            continue
        m = camera[p]
        j = owner[m, r, c]
        if j < 0 or box_index[j] != box[p]:
            continue
        d32 = np.float32(d)
        cur = hit[m, r, c]
        if cur == 0.0 or d32 < cur:
            hit[m, r, c] = d32
    for m in range(out.shape[0]):
        for r in range(h_out):
            for c in range(w_out):
                if hit[m, r, c] != 0.0:
                    out[m, r, c] = hit[m, r, c]
