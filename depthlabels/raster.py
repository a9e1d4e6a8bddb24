"""Nearest-object and LiDAR depth maps on the output grid (wrappers of ``_kernels.raster``, one call per sample).

Grid: an output of ``(H_out, W_out)`` cells over an ``(H, W)`` image; cell ``(r, c)`` covers
image pixels ``[c·sx, (c+1)·sx) × [r·sy, (r+1)·sy)`` with ``sy = cell_h``, ``sx = cell_w``
(``out_shape = (H_out, W_out, cell_h, cell_w)``, see :func:`output_geometry`). Image
coordinates ``(u, v)`` are pixels, u to the right, v down, the pixel ``(i, j)`` covering
``[j, j+1) × [i, i+1)``. Depth is camera z in metres. docs/raster.md gives every rule.

The kernels (``depthlabels/_kernels/raster.py``) take contiguous fixed-dtype arrays and run
parallel over cameras (or points), each thread writing its own slice — the rasterizer only above
``PARALLEL_MIN_CELLS`` output cells, one thread below; the wrappers here validate and convert.
"""

from __future__ import annotations

import math
import numbers
from typing import Sequence

import numpy as np

from ._kernels import raster as kernels
from ._kernels.constants import PIXEL_CODE
from ._parse import parse_boxes, parse_image_size, parse_lidar2img, parse_points
from .config import PIXEL_RULES, DepthConfig
from .errors import ConfigError

__all__ = [
    "output_geometry",
    "rasterize_boxes",
    "lidar_depth_map",
    "projected_lidar_depth_map",
    "points_in_boxes",
    "point_box_pairs",
    "object_lidar_depth",
    "projected_object_lidar_depth",
]

#: Below this many output cells (M·H_out·W_out) one thread is faster than waking the pool
#: (stride 16 on six 900x1600 cameras is 34 200 cells; stride 4 is 540 000).
PARALLEL_MIN_CELLS = 1 << 18


# -- argument parsing ------------------------------------------------------------------------


def output_geometry(
    image_size: Sequence[int],
    stride: int | DepthConfig | None = None,
    output_size: Sequence[int] | None = None,
) -> tuple[int, int, float, float]:
    """Output grid ``(H_out, W_out, cell_h, cell_w)`` of an image of ``(H, W)`` pixels.

    Parameters
    ----------
    image_size : (int, int)
        Input image (H, W) in pixels.
    stride : int or DepthConfig, optional
        Cell size in pixels: output ``ceil(H / stride) x ceil(W / stride)``. A DepthConfig
        supplies its own ``stride`` / ``output_size`` (then ``output_size`` must be None).
    output_size : (int, int), optional
        Explicit (H_out, W_out); cells are then ``H / H_out`` by ``W / W_out`` pixels.

    Returns
    -------
    (int, int, float, float)
        Exactly :meth:`DepthConfig.output_shape`.

    Examples
    --------
    >>> output_geometry((900, 1600), 16)
    (57, 100, 16.0, 16.0)
    >>> output_geometry((900, 1600), output_size=(450, 800))
    (450, 800, 2.0, 2.0)
    """
    if isinstance(stride, DepthConfig):
        if output_size is not None:
            raise ConfigError("output_geometry: give a DepthConfig or output_size, not both")
        return stride.output_shape(image_size)
    if stride is None and output_size is None:
        raise ConfigError("output_geometry: give stride, output_size or a DepthConfig")
    fields = {"output_size": tuple(output_size)} if output_size is not None else {"stride": stride}
    return DepthConfig(**fields).output_shape(image_size)  # validates like the config does


_INTS = (int, np.integer)
_REALS = (int, float, np.integer, np.floating)


def _parse_out_shape(out_shape: object) -> tuple[int, int, float, float]:
    try:
        h_out, w_out, cell_h, cell_w = out_shape  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ConfigError(f"out_shape: expected (H_out, W_out, cell_h, cell_w), got {out_shape!r}") from None
    if not (isinstance(h_out, _INTS) and isinstance(w_out, _INTS) and isinstance(cell_h, _REALS)
            and isinstance(cell_w, _REALS) and not isinstance(h_out, bool) and not isinstance(w_out, bool)
            and h_out > 0 and w_out > 0 and 0 < cell_h < math.inf and 0 < cell_w < math.inf):
        raise ConfigError(
            f"out_shape: expected positive integer H_out, W_out and positive cell sizes, got {out_shape!r}"
        )
    return int(h_out), int(w_out), float(cell_h), float(cell_w)


def _parse_depth_range(depth_min: object, depth_max: object) -> tuple[float, float]:
    for name, value in (("depth_min", depth_min), ("depth_max", depth_max)):
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ConfigError(f"{name}: expected a finite depth in metres, got {value!r}")
    if not depth_min < depth_max:
        raise ConfigError(f"depth range: expected depth_min < depth_max, got ({depth_min!r}, {depth_max!r})")
    return float(depth_min), float(depth_max)


def _array(value: object, name: str, dtype: type, shape: tuple) -> np.ndarray:
    """``value`` as a C-contiguous array of ``dtype``; ``shape`` entries None = any size."""
    arr = np.ascontiguousarray(value, dtype=dtype)
    if arr.shape != shape and (arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape))):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ConfigError(f"{name}: expected shape {want}, got {np.shape(value)}")
    return arr


# -- public functions --------------------------------------------------------------------------


def rasterize_boxes(
    boxes2d: np.ndarray,
    box_depth: np.ndarray,
    valid: np.ndarray,
    out_shape: tuple[int, int, float, float],
    pixel: str = "center",
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-object depth map: every cell takes the centre depth of the nearest box covering it.

    Parameters
    ----------
    boxes2d : array_like of shape (M, N, 4), float64
        ``[u1, v1, u2, v2]`` of box n in camera m, full-image pixels (u right, v down).
    box_depth : array_like of shape (M, N), float
        Centre depth (camera z, metres) of box n in camera m; the smaller depth wins a cell,
        an exact tie goes to the lower box index.
    valid : array_like of shape (M, N), bool
        Boxes to paint; a box whose coordinates or depth are not finite is skipped as well.
    out_shape : (int, int, float, float)
        Output grid (H_out, W_out, cell_h, cell_w) (:func:`output_geometry`).
    pixel : {"center", "overlap", "truncate"}
        Which cells a box covers (ranges clamped to the grid; docs/raster.md):
        ``center``: cell centre ``((c+0.5)·cell_w, (r+0.5)·cell_h)`` in ``[u1, u2) x [v1, v2)``;
        ``overlap`` (MonoDETR): columns ``floor(u1/cell_w) .. ceil(u2/cell_w) - 1``, rows alike;
        ``truncate`` (CrossDTR): columns ``int(u1/cell_w) .. int(u2/cell_w) - 1``, rows alike.

    Returns
    -------
    depth : ndarray of shape (M, H_out, W_out), float32
        Depth (m) of the owning box; 0 = background.
    owner : ndarray of shape (M, H_out, W_out), int32
        Index n of the owning box; -1 = background. ``depth == float32(box_depth[m, owner])``.

    Examples
    --------
    >>> depth, owner = rasterize_boxes([[[0, 0, 32, 16], [16, 0, 64, 32]]], [[20.0, 10.0]],
    ...                                [[True, True]], (2, 4, 16.0, 16.0))
    >>> owner
    array([[[ 0,  1,  1,  1],
            [-1,  1,  1,  1]]], dtype=int32)
    """
    code = PIXEL_CODE.get(pixel) if isinstance(pixel, str) else None
    if code is None:
        raise ConfigError(f"rasterize_boxes: pixel must be one of {PIXEL_RULES}, got {pixel!r}")
    h_out, w_out, cell_h, cell_w = _parse_out_shape(out_shape)
    uv = np.ascontiguousarray(boxes2d, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[2] != 4:
        raise ConfigError(f"boxes2d: expected shape (M, N, 4) [u1, v1, u2, v2], got {np.shape(boxes2d)}")
    m, n = uv.shape[0], uv.shape[1]
    depth_in = _array(box_depth, "box_depth", np.float64, (m, n))
    valid_in = _array(valid, "valid", np.bool_, (m, n))
    if m > 1 and m * h_out * w_out >= PARALLEL_MIN_CELLS:
        # large: calloc's lazily zeroed pages and memset's streaming stores beat a loop
        depth = np.zeros((m, h_out, w_out), np.float32)
        owner = np.full((m, h_out, w_out), -1, np.int32)
        kernels.rasterize_parallel(uv, depth_in, valid_in, code, cell_h, cell_w, depth, owner)
    else:
        depth = np.empty((m, h_out, w_out), np.float32)
        owner = np.empty((m, h_out, w_out), np.int32)
        kernels.rasterize_serial(uv, depth_in, valid_in, code, cell_h, cell_w, depth, owner)
    return depth, owner


def lidar_depth_map(
    points: np.ndarray,
    lidar2img: np.ndarray,
    image_size: Sequence[int],
    out_shape: tuple[int, int, float, float],
    depth_min: float,
    depth_max: float,
) -> np.ndarray:
    """Sparse LiDAR depth per output cell: the smallest depth of the points that fall in it.

    Parameters
    ----------
    points : array_like of shape (P, 3+), float32 or float64
        LiDAR-frame points (m); columns after x, y, z are ignored.
    lidar2img : array_like of shape (M, 4, 4) or (M, 3, 4)
        ``d·[u, v, 1]ᵀ = T·[x, y, z, 1]ᵀ`` per camera (rows after the third are ignored).
    image_size : (int, int)
        Image (H, W) in pixels; a point is kept when ``0 <= u < W``, ``0 <= v < H`` and
        ``depth_min <= d < depth_max``.
    out_shape : (int, int, float, float)
        Output grid (H_out, W_out, cell_h, cell_w); a point lands in cell ``(floor(v / cell_h), floor(u / cell_w))``
        (clamped to the last row / column).
    depth_min, depth_max : float
        Depth range in metres.

    Returns
    -------
    ndarray of shape (M, H_out, W_out), float32
        Minimum depth (m) per cell; 0 = no point.
    """
    h_out, w_out, cell_h, cell_w = _parse_out_shape(out_shape)
    img_h, img_w = parse_image_size(image_size)
    lo, hi = _parse_depth_range(depth_min, depth_max)
    pts = parse_points(points)
    cams = parse_lidar2img(lidar2img)
    out = np.zeros((cams.shape[0], h_out, w_out), np.float32)
    if cams.shape[0] and pts.shape[0]:
        kernels.lidar_depth_kernel(pts, cams, float(img_h), float(img_w), cell_h, cell_w, lo, hi, out)
    return out


def projected_lidar_depth_map(
    uv: np.ndarray,
    depth: np.ndarray,
    camera: np.ndarray,
    n_cameras: int,
    image_size: Sequence[int],
    out_shape: tuple[int, int, float, float],
    depth_min: float,
    depth_max: float,
) -> np.ndarray:
    """:func:`lidar_depth_map` of points already projected into the cameras' images.

    The same rule: a point is kept when ``0 <= u < W``, ``0 <= v < H`` and
    ``depth_min <= d < depth_max``, lands in cell ``(floor(v / cell_h), floor(u / cell_w))``
    (clamped to the last row / column), and a cell takes the smallest ``float32(d)``. On
    ``geometry.project``'s (u, v, d) of the same points and ``lidar2img`` it equals
    :func:`lidar_depth_map`; on a store's fixed-point points (``TargetStore.lidar_points``)
    it differs only where the rounding moves a point across a cell border or the depth range.

    Parameters
    ----------
    uv : array_like of shape (P, 2), float
        Pixels ``[u, v]`` of each point in its camera's image (u right, v down).
    depth : array_like of shape (P,), float
        Camera z (m) of each point.
    camera : array_like of shape (P,), int
        Camera index of each point, ``0 <= camera < n_cameras``.
    n_cameras : int
        Cameras M of the output.
    image_size : (int, int)
        Image (H, W) in pixels.
    out_shape : (int, int, float, float)
        Output grid (H_out, W_out, cell_h, cell_w).
    depth_min, depth_max : float
        Depth range in metres.

    Returns
    -------
    ndarray of shape (M, H_out, W_out), float32
        Minimum depth (m) per cell; 0 = no point.

    Examples
    --------
    >>> projected_lidar_depth_map([[5.0, 3.0], [6.0, 2.0], [40.0, 3.0]], [12.0, 9.5, 7.0], [0, 0, 0], 1,
    ...                           (16, 32), (1, 2, 16.0, 16.0), 1.0, 60.0)
    array([[[9.5, 0. ]]], dtype=float32)
    """
    h_out, w_out, cell_h, cell_w = _parse_out_shape(out_shape)
    img_h, img_w = parse_image_size(image_size)
    lo, hi = _parse_depth_range(depth_min, depth_max)
    if isinstance(n_cameras, bool) or not isinstance(n_cameras, _INTS) or n_cameras < 0:
        raise ConfigError(f"n_cameras: expected a count >= 0, got {n_cameras!r}")
    pix, d, cam = _parse_projected(uv, depth, camera, int(n_cameras), "depth")
    out = np.zeros((int(n_cameras), h_out, w_out), np.float32)
    if d.size:
        kernels.projected_lidar_depth_kernel(pix, d, cam, float(img_h), float(img_w), cell_h, cell_w, lo, hi, out)
    return out


def _parse_projected(uv, depth, camera, n_cameras: int, depth_name: str) -> tuple[np.ndarray, ...]:
    """Projected points as (uv (P, 2) float64 pixels, depth (P,) float64 m, camera (P,) int64 in
    ``0..n_cameras-1``); ConfigError naming the argument otherwise."""
    pix = _array(uv, "uv", np.float64, (None, 2))
    n = pix.shape[0]
    d = _array(depth, depth_name, np.float64, (n,))
    cam = _array(camera, "camera", np.int64, (n,))
    if n and (cam.min() < 0 or cam.max() >= n_cameras):
        raise ConfigError(f"camera: expected indices 0..{n_cameras - 1}, got range [{cam.min()}, {cam.max()}]")
    return pix, d, cam


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Index of the first box that contains each point.

    Parameters
    ----------
    points : array_like of shape (P, 3+)
        LiDAR-frame points (m); columns after x, y, z are ignored.
    boxes : array_like of shape (N, 7+)
        LiDAR-frame boxes ``[x, y, z, l, w, h, yaw]`` (z = gravity centre, yaw about +z from +x);
        a point is inside when ``|local x| <= l/2``, ``|local y| <= w/2``, ``|local z| <= h/2``.

    Returns
    -------
    ndarray of shape (P,), int32
        Lowest index of a box containing the point; -1 = none.

    Examples
    --------
    >>> points_in_boxes([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]], [[0, 0, 0, 2, 1, 1, 0.0]])
    array([ 0, -1], dtype=int32)
    """
    pts = parse_points(points)
    b = parse_boxes(boxes, allow_nonfinite=True)
    out = np.full(pts.shape[0], -1, np.int32)
    if pts.shape[0] and b.shape[0]:
        kernels.points_in_boxes_kernel(pts, b, out)
    return out


def point_box_pairs(points: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (point, box) pair where the box contains the point, with the test of :func:`object_lidar_depth`.

    A point inside several (overlapping) boxes gives one pair per box; a point inside none gives
    one pair with box -1. This is what a store keeps with its projected points (``points_box``),
    so that :func:`projected_object_lidar_depth` can make the ``object-lidar`` target from them.

    Parameters
    ----------
    points : array_like of shape (P, 3+)
        LiDAR-frame points (m); columns after x, y, z are ignored.
    boxes : array_like of shape (N, 7+)
        LiDAR-frame boxes ``[x, y, z, l, w, h, yaw]`` (z = gravity centre); a point is inside when
        ``|local x| <= l/2``, ``|local y| <= w/2``, ``|local z| <= h/2`` (faces included).

    Returns
    -------
    point : ndarray of shape (K,), int64
        Row of ``points``, ascending (K >= P: every point at least once).
    box : ndarray of shape (K,), int64
        Row of ``boxes`` containing it (ascending for one point), -1 = none.

    Examples
    --------
    >>> point_box_pairs([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]], [[0, 0, 0, 2, 1, 1, 0.0], [0.5, 0, 0, 2, 1, 1, 0.0]])
    (array([0, 0, 1]), array([ 0,  1, -1]))
    """
    pts = parse_points(points)
    b = parse_boxes(boxes, allow_nonfinite=True)
    if not pts.shape[0]:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return kernels.point_box_pairs_kernel(pts, b)


def object_lidar_depth(
    depth: np.ndarray,
    owner: np.ndarray,
    points: np.ndarray,
    boxes: np.ndarray,
    lidar2img: np.ndarray,
    image_size: Sequence[int],
    out_shape: tuple[int, int, float, float],
    depth_min: float,
    depth_max: float,
    box_index: np.ndarray | None = None,
) -> np.ndarray:
    """The ``object-lidar`` target: object masks filled with LiDAR depth where the object has points.

    Inside object j's mask (``owner == j``), a cell hit by LiDAR points that lie inside object
    j's 3D box takes the smallest depth of those points; the mask's other cells keep the
    centre depth, background stays 0. Points are kept and assigned to cells exactly as in
    :func:`lidar_depth_map`.

    Parameters
    ----------
    depth : array_like of shape (M, H_out, W_out), float32
        Object depth map of :func:`rasterize_boxes` (m, 0 = background).
    owner : array_like of shape (M, H_out, W_out), int32
        Owner map of :func:`rasterize_boxes` (-1 = background).
    points : array_like of shape (P, 3+)
        LiDAR-frame points (m).
    boxes : array_like of shape (N, 7+)
        LiDAR-frame 3D boxes ``[x, y, z, l, w, h, yaw]``.
    lidar2img : array_like of shape (M, 4, 4) or (M, 3, 4)
    image_size : (int, int)
        Image (H, W) in pixels.
    out_shape : (int, int, float, float)
        Output grid (H_out, W_out, cell_h, cell_w); must match ``depth.shape[1:]``.
    depth_min, depth_max : float
        Depth range (m) of the LiDAR points used.
    box_index : array_like of shape (K,), int, optional
        Owner value j refers to ``boxes[box_index[j]]`` (when ``owner`` was made from a subset
        or a reordering of ``boxes``). Default: the identity, owner j is ``boxes[j]``.

    Returns
    -------
    ndarray of shape (M, H_out, W_out), float32
    """
    h_out, w_out, cell_h, cell_w = _parse_out_shape(out_shape)
    img_h, img_w = parse_image_size(image_size)
    lo, hi = _parse_depth_range(depth_min, depth_max)
    cams = parse_lidar2img(lidar2img)
    m = cams.shape[0]
    dep = _array(depth, "depth", np.float32, (m, h_out, w_out))
    own = _array(owner, "owner", np.int32, (m, h_out, w_out))
    pts = parse_points(points)
    b = parse_boxes(boxes, allow_nonfinite=True)
    if box_index is None:
        index = np.arange(b.shape[0], dtype=np.int64)
    else:
        index = _array(box_index, "box_index", np.int64, (None,))
        if index.size and (index.min() < 0 or index.max() >= b.shape[0]):
            raise ConfigError(f"box_index: values must be rows of boxes (0..{b.shape[0] - 1}), "
                                   f"got range [{index.min()}, {index.max()}]")
    top = int(own.max()) if own.size else -1
    if top >= index.shape[0]:
        raise ConfigError(f"owner: value {top} has no box (boxes / box_index has {index.shape[0]} entries)")
    if own.size and int(own.min()) < -1:
        raise ConfigError(f"owner: expected -1 (background) or a box index, got {int(own.min())}")
    out = dep.copy()
    if m and pts.shape[0] and top >= 0:
        kernels.object_lidar_kernel(own, index, b, pts, cams, float(img_h), float(img_w), cell_h, cell_w, lo, hi, out)
    return out


def projected_object_lidar_depth(
    depth: np.ndarray,
    owner: np.ndarray,
    uv: np.ndarray,
    point_depth: np.ndarray,
    camera: np.ndarray,
    box: np.ndarray,
    image_size: Sequence[int],
    out_shape: tuple[int, int, float, float],
    depth_min: float,
    depth_max: float,
    box_index: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`object_lidar_depth` of points already projected into the images, each with its 3D box.

    Inside object j's mask (``owner == j``), a cell hit by points whose ``box`` is object j
    (``box_index[j]``) takes their smallest ``float32`` depth; the mask's other cells keep the
    centre depth, background stays 0. Points are kept and assigned to cells as in
    :func:`projected_lidar_depth_map`. ``box`` comes from :func:`point_box_pairs` (a point in
    two boxes appears twice, once with each), so on the (u, v, d) of ``geometry.project`` for
    the same points and ``lidar2img`` this equals :func:`object_lidar_depth`; on a store's
    fixed-point points (``TargetStore.lidar_points``) it differs only where the rounding moves a
    point across a cell border or the depth range.

    Any image augmentation (resize, crop, flip, rotation) moves ``uv`` only, so membership holds
    for every augmented frame; a BEV augmentation (global rotation, scale, flip) moves boxes and
    points together, so it changes neither the membership nor the pixels and depth of a point.

    Parameters
    ----------
    depth : array_like of shape (M, H_out, W_out), float32
        Object depth map of :func:`rasterize_boxes` (m, 0 = background).
    owner : array_like of shape (M, H_out, W_out), int32
        Owner map of :func:`rasterize_boxes` (-1 = background).
    uv : array_like of shape (P, 2), float
        Pixels ``[u, v]`` of each point in its camera's image (the frame of ``depth``).
    point_depth : array_like of shape (P,), float
        Camera z (m) of each point.
    camera : array_like of shape (P,), int
        Camera index of each point, ``0 <= camera < M``.
    box : array_like of shape (P,), int
        Box (a row of the boxes ``owner`` refers to through ``box_index``) containing the point
        in 3D; -1 = none.
    image_size : (int, int)
        Image (H, W) in pixels.
    out_shape : (int, int, float, float)
        Output grid (H_out, W_out, cell_h, cell_w); must match ``depth.shape[1:]``.
    depth_min, depth_max : float
        Depth range (m) of the points used.
    box_index : array_like of shape (K,), int, optional
        Owner value j refers to box ``box_index[j]``. Default: the identity.

    Returns
    -------
    ndarray of shape (M, H_out, W_out), float32

    Examples
    --------
    >>> projected_object_lidar_depth([[[20.0, 0.0]]], [[[0, -1]]], [[5.0, 3.0], [6.0, 2.0]], [12.0, 9.5],
    ...                              [0, 0], [0, -1], (16, 32), (1, 2, 16.0, 16.0), 1.0, 60.0)
    array([[[12.,  0.]]], dtype=float32)
    """
    h_out, w_out, cell_h, cell_w = _parse_out_shape(out_shape)
    img_h, img_w = parse_image_size(image_size)
    lo, hi = _parse_depth_range(depth_min, depth_max)
    dep = _array(depth, "depth", np.float32, (None, h_out, w_out))
    m = dep.shape[0]
    own = _array(owner, "owner", np.int32, (m, h_out, w_out))
    pix, d, cam = _parse_projected(uv, point_depth, camera, m, "point_depth")
    n = d.shape[0]
    boxes_of = _array(box, "box", np.int64, (n,))
    if n and boxes_of.min() < -1:
        raise ConfigError(f"box: expected -1 (no box) or a box row, got {int(boxes_of.min())}")
    top = int(own.max()) if own.size else -1
    if own.size and int(own.min()) < -1:
        raise ConfigError(f"owner: expected -1 (background) or a box index, got {int(own.min())}")
    if box_index is None:
        index = np.arange(max(top + 1, 0), dtype=np.int64)
    else:
        index = _array(box_index, "box_index", np.int64, (None,))
        if top >= index.shape[0]:
            raise ConfigError(f"owner: value {top} has no box (box_index has {index.shape[0]} entries)")
    out = dep.copy()
    if m and n and top >= 0:
        kernels.projected_object_lidar_kernel(own, index, pix, d, cam, boxes_of, float(img_h), float(img_w),
                                              cell_h, cell_w, lo, hi, out)
    return out
