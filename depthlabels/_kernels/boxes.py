"""numba kernels of the 2D-box rules exact / corners / crossdtr (``boxes.boxes_2d``, docs/conventions.md).

Per-box functions (``box2d_one`` and the rules behind it) take the camera matrices (M, 3 or 4, 4) (rows 0-2 used), the
corners (N, 8, 3) in the LiDAR frame and indices (m, n) — indices rather than array views, since a
view costs a reference count in a hot loop — write ``uv[m, n] = [u1, v1, u2, v2]`` and return
whether the box is visible under the rule. The batch kernel ``boxes2d_kernel`` and the fused targets kernel (``_kernels.targets``) both use them.
Depth-range filtering is left to the callers.
"""

from __future__ import annotations

import numpy as np

from .jit import kernel
from .constants import BOX_EDGES, CORNER_SIGNS

__all__ = ["box_corners_one", "centre_depth", "box2d_one", "boxes2d_kernel"]

# The box layout, as plain contiguous arrays numba freezes into the kernels.
_EDGE_A = np.ascontiguousarray(BOX_EDGES[:, 0])
_EDGE_B = np.ascontiguousarray(BOX_EDGES[:, 1])
_SX = np.ascontiguousarray(CORNER_SIGNS[:, 0])
_SY = np.ascontiguousarray(CORNER_SIGNS[:, 1])
_SZ = np.ascontiguousarray(CORNER_SIGNS[:, 2])


@kernel(inline="always")
def box_corners_one(boxes, n, out):
    """Corners (8, 3) of box n of (N, 7) ``boxes`` into ``out[n]`` (the formula of ``boxes.box_corners``)."""
    c = np.cos(boxes[n, 6])
    s = np.sin(boxes[n, 6])
    for k in range(8):
        hx = 0.5 * boxes[n, 3] * _SX[k]
        hy = 0.5 * boxes[n, 4] * _SY[k]
        out[n, k, 0] = c * hx - s * hy + boxes[n, 0]
        out[n, k, 1] = s * hx + c * hy + boxes[n, 1]
        out[n, k, 2] = 0.5 * boxes[n, 5] * _SZ[k] + boxes[n, 2]


@kernel(inline="always")
def _project_corners(cams, m, corners, n, h):
    """h[k] = cams[m] @ [corners[n, k], 1] for the 8 corners (indices, not views: no refcounting)."""
    for k in range(8):
        x = corners[n, k, 0]
        y = corners[n, k, 1]
        z = corners[n, k, 2]
        for i in range(3):
            h[k, i] = cams[m, i, 0] * x + cams[m, i, 1] * y + cams[m, i, 2] * z + cams[m, i, 3]


@kernel(inline="always")
def centre_depth(cams, m, points, n):
    """Third homogeneous coordinate of points[n, :3] in camera m (camera z in metres)."""
    return cams[m, 2, 0] * points[n, 0] + cams[m, 2, 1] * points[n, 1] + cams[m, 2, 2] * points[n, 2] + cams[m, 2, 3]


@kernel(inline="always")
def _store(uv, m, n, u1, v1, u2, v2):
    uv[m, n, 0] = u1
    uv[m, n, 1] = v1
    uv[m, n, 2] = u2
    uv[m, n, 3] = v2


@kernel(inline="always")
def _canvas_box(u1, v1, u2, v2, width, height, uv, m, n):
    """Intersect [u1, u2] x [v1, v2] with the canvas [0, W] x [0, H], store it; True iff positive area."""
    u1 = max(u1, 0.0)
    v1 = max(v1, 0.0)
    u2 = min(u2, width)
    v2 = min(v2, height)
    _store(uv, m, n, u1, v1, u2, v2)
    return u2 > u1 and v2 > v1


@kernel(inline="always")
def _exact_one(h, width, height, z_near, uv, m, n):
    """``exact``: clip at d = z_near along the 12 edges, project, min/max, ∩ canvas."""
    u1 = np.inf
    v1 = np.inf
    u2 = -np.inf
    v2 = -np.inf
    kept = 0
    for k in range(8):  # corners in front of the near plane
        if h[k, 2] >= z_near:
            u = h[k, 0] / h[k, 2]
            v = h[k, 1] / h[k, 2]
            u1 = min(u1, u)
            u2 = max(u2, u)
            v1 = min(v1, v)
            v2 = max(v2, v)
            kept += 1
    if kept == 0:
        _store(uv, m, n, 0.0, 0.0, 0.0, 0.0)
        return False
    if kept < 8:  # edges crossing the near plane: interpolate in homogeneous image space
        for e in range(12):
            a = _EDGE_A[e]
            b = _EDGE_B[e]
            da = h[a, 2] - z_near
            db = h[b, 2] - z_near
            if (da >= 0.0) == (db >= 0.0):
                continue
            t = da / (da - db)
            w = h[a, 2] + t * (h[b, 2] - h[a, 2])
            u = (h[a, 0] + t * (h[b, 0] - h[a, 0])) / w
            v = (h[a, 1] + t * (h[b, 1] - h[a, 1])) / w
            u1 = min(u1, u)
            u2 = max(u2, u)
            v1 = min(v1, v)
            v2 = max(v2, v)
    return _canvas_box(u1, v1, u2, v2, width, height, uv, m, n)


@kernel(inline="always")
def _corners_one(h, width, height, z_near, uv, m, n):
    """``corners``: min/max of the 8 projected corners when every corner has d > z_near; ∩ canvas."""
    u1 = np.inf
    v1 = np.inf
    u2 = -np.inf
    v2 = -np.inf
    for k in range(8):
        if not h[k, 2] > z_near:
            _store(uv, m, n, 0.0, 0.0, 0.0, 0.0)
            return False
        u = h[k, 0] / h[k, 2]
        v = h[k, 1] / h[k, 2]
        u1 = min(u1, u)
        u2 = max(u2, u)
        v1 = min(v1, v)
        v2 = max(v2, v)
    return _canvas_box(u1, v1, u2, v2, width, height, uv, m, n)


@kernel(inline="always")
def _crossdtr_one(h, width, height, uv, m, n):
    """``crossdtr``: visible = any corner with 0<u<W, 0<v<H, d>1; valid = visible and all d>0.1;
    min/max of the 8 corners clamped to the canvas."""
    u1 = np.inf
    v1 = np.inf
    u2 = -np.inf
    v2 = -np.inf
    visible = False
    for k in range(8):
        d = h[k, 2]
        if not d > 0.1:
            _store(uv, m, n, 0.0, 0.0, 0.0, 0.0)
            return False
        u = h[k, 0] / d
        v = h[k, 1] / d
        if d > 1.0 and 0.0 < u < width and 0.0 < v < height:
            visible = True
        u1 = min(u1, u)
        u2 = max(u2, u)
        v1 = min(v1, v)
        v2 = max(v2, v)
    if not visible:
        _store(uv, m, n, 0.0, 0.0, 0.0, 0.0)
        return False
    _store(uv, m, n, min(max(u1, 0.0), width), min(max(v1, 0.0), height),
           min(max(u2, 0.0), width), min(max(v2, 0.0), height))
    return True


@kernel(inline="always")
def box2d_one(rule, cams, m, boxes, corners, n, width, height, z_near, h, uv):
    """Box n (``boxes`` (N, 7), ``corners`` (N, 8, 3)) in camera m under the rule code (``constants.RULE_CODE``):
    writes ``uv[m, n]``, returns visibility.

    ``h`` is an (8, 3) scratch array. uv of an invisible box is left at 0 (or at its clamped
    extent when only the canvas test fails).
    """
    _project_corners(cams, m, corners, n, h)
    if rule == 0:
        return _exact_one(h, width, height, z_near, uv, m, n)
    if rule == 1:
        return _corners_one(h, width, height, z_near, uv, m, n)
    return _crossdtr_one(h, width, height, uv, m, n)


@kernel()
def boxes2d_kernel(rule, boxes, cams, width, height, z_near):
    """All (N, 7) boxes in all cameras: ``uv`` (M, N, 4), ``valid`` (M, N), centre ``depth`` (M, N)."""
    m_count, n_count = cams.shape[0], boxes.shape[0]
    corners = np.empty((n_count, 8, 3))
    for n in range(n_count):
        box_corners_one(boxes, n, corners)
    uv = np.zeros((m_count, n_count, 4))
    valid = np.zeros((m_count, n_count), dtype=np.bool_)
    depth = np.zeros((m_count, n_count))
    h = np.empty((8, 3))
    for m in range(m_count):
        for n in range(n_count):
            depth[m, n] = centre_depth(cams, m, boxes, n)
            valid[m, n] = box2d_one(rule, cams, m, boxes, corners, n, width, height, z_near, h, uv)
    return uv, valid, depth
