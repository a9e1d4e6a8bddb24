"""One sample's object-wise depth targets: boxes → 2D boxes → nearest-object raster → bins.

This is the one call training code makes per sample (``object_depth_targets``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ._kernels.constants import MODE_CODE, PIXEL_CODE, RULE_CODE
from ._parse import parse_boxes, parse_image_size, parse_lidar2img
from .boxes import BOX_CONVENTIONS, Boxes2D, is_box_object, boxes_2d, boxes_from_convention, select_boxes
from .config import DepthConfig
from .discretize import discretize, discretize_constants
from .errors import ConfigError
from .raster import lidar_depth_map, object_lidar_depth, rasterize_boxes

__all__ = ["DepthTargets", "object_depth_targets", "parse_targets", "TARGET_KINDS"]

#: Target kinds that ``object_depth_targets(..., targets=...)`` can make.
TARGET_KINDS = ("objects", "lidar", "object-lidar")


@dataclasses.dataclass(frozen=True, eq=False)
class DepthTargets:
    """Depth supervision of one sample in M cameras, on an (H_out, W_out) output grid.

    Attributes
    ----------
    depth : ndarray of shape (M, H_out, W_out), float32
        Centre depth (m) of the nearest covering box; 0 = background.
    bins : ndarray of shape (M, H_out, W_out), uint8 (int16 when num_bins > 255)
        ``discretize(depth)``; ``num_bins`` = background / out of range.
    owner : ndarray of shape (M, H_out, W_out), int32
        Index (into the input boxes) of the box that owns the cell; -1 = background.
    fg : ndarray of shape (M, H_out, W_out), bool
        ``owner >= 0`` (computed on first access).
    boxes2d : ndarray of shape (M, N, 4), float64
        ``[u1, v1, u2, v2]`` full-image pixels of every input box in every camera.
    valid : ndarray of shape (M, N), bool
        Which boxes were painted in which camera (rule, depth range and filters).
    box_depth : ndarray of shape (M, N), float64
        Centre depth of every box in every camera (m).
    lidar_depth, object_lidar_depth : ndarray of shape (M, H_out, W_out), float32 or None
        LiDAR point depth (min per cell, 0 = no point) and the ``object-lidar`` target, when asked for.
    config : DepthConfig
    """

    depth: np.ndarray
    bins: np.ndarray
    owner: np.ndarray
    boxes2d: np.ndarray
    valid: np.ndarray
    box_depth: np.ndarray
    config: DepthConfig
    lidar_depth: np.ndarray | None = None
    object_lidar_depth: np.ndarray | None = None

    @functools.cached_property
    def fg(self) -> np.ndarray:
        """(M, H_out, W_out) bool: cells owned by a box."""
        return self.owner >= 0


def parse_targets(targets: Iterable[str] | str) -> tuple[str, ...]:
    """Target kinds in canonical order (``TARGET_KINDS``), ``"objects"`` always included.

    ``targets`` is an iterable of kinds or a comma-separated string (``"objects,lidar"``).
    """
    kinds = [t.strip() for t in targets.split(",")] if isinstance(targets, str) else [str(t) for t in targets]
    kinds = [k for k in kinds if k]
    unknown = [k for k in kinds if k not in TARGET_KINDS]
    if unknown:
        raise ConfigError(f"targets: unknown kind(s) {unknown}; expected a comma-separated subset of "
                          f"{list(TARGET_KINDS)}")
    return tuple(k for k in TARGET_KINDS if k == "objects" or k in kinds)


def _from_results_dict(results: Mapping[str, Any], box_convention: str | None
                       ) -> tuple[np.ndarray, np.ndarray, tuple[int, int], dict]:
    """Unpack an mmdet3d-style pipeline ``results`` dict into depthlabels boxes, lidar2img, (H, W)."""
    missing = [k for k in ("gt_bboxes_3d", "lidar2img") if k not in results]
    if missing:
        raise ConfigError(f"results dict: missing key(s) {missing} (needs gt_bboxes_3d, lidar2img, img_shape)")
    raw = results["gt_bboxes_3d"]
    if box_convention is None and not is_box_object(raw):
        raise ConfigError(
            f"results dict: gt_bboxes_3d is a plain {type(raw).__name__}, whose box layout cannot be told: "
            f"pass box_convention= one of {BOX_CONVENTIONS} ('mmdet3d' for an mmdet3d >= 1.0 box tensor, "
            f"bottom centre; 'mmdet3d-v0' for mmdet3d 0.x; 'depthlabels' for gravity-centred [x, y, z, l, w, h, yaw])")
    boxes = boxes_from_convention(raw, box_convention)
    shape = results.get("img_shape", results.get("pad_shape", results.get("ori_shape")))
    if shape is None:
        raise ConfigError("results dict: missing key 'img_shape' (image height and width)")
    extras = {}
    if "gt_labels_3d" in results and "class_names" in results:
        names = np.asarray(results["class_names"], dtype=str)
        extras["labels"] = names[np.asarray(results["gt_labels_3d"], dtype=np.int64)]
    lidar2img = np.stack([np.asarray(t, dtype=np.float64) for t in results["lidar2img"]])
    return boxes, lidar2img, parse_image_size(shape, "img_shape", image_shape=True), extras


def object_depth_targets(
    boxes: np.ndarray | Mapping[str, Any],
    lidar2img: np.ndarray | Sequence[np.ndarray] | None = None,
    image_size: Sequence[int] | None = None,
    config: DepthConfig | None = None,
    *,
    labels: Sequence[str] | None = None,
    num_points: np.ndarray | None = None,
    visibility: Sequence[str] | None = None,
    points: np.ndarray | None = None,
    targets: Iterable[str] | str = ("objects",),
    box_convention: str | None = None,
) -> DepthTargets:
    """Object-wise sparse depth targets of one sample (CrossDTR), for M cameras at once.

    Parameters
    ----------
    boxes : array_like or tensor of shape (N, 7+), a box object, or an mmdet3d-style results dict
        LiDAR-frame boxes in ``box_convention`` (default: ``[x, y, z, l, w, h, yaw]``, z = gravity
        centre), or an mmdet3d box object (read through its ``gravity_center``, ``dims``, ``yaw``). A
        dict supplies ``gt_bboxes_3d`` (a box object, or a plain tensor with ``box_convention``),
        ``lidar2img`` (list of (4, 4)) and ``img_shape`` itself (and ``gt_labels_3d`` +
        ``class_names`` for the class filter).
    lidar2img : array_like of shape (M, 4, 4) or (M, 3, 4)
        LiDAR → image matrices, already including any image augmentation.
    image_size : (int, int)
        Input image (H, W) in pixels (after augmentation).
    config : DepthConfig, default ``DepthConfig()``
    labels, num_points, visibility : per-box arrays of length N, optional
        Detection names, point counts and visibility tokens for ``config``'s filters.
    points : array_like of shape (P, 3+), optional
        LiDAR points in the LiDAR frame (needed for the ``lidar`` and ``object-lidar`` targets).
    targets : subset of {"objects", "lidar", "object-lidar"}
        Extra targets; the object depth/bins/owner are always made.
    box_convention : {"depthlabels", "mmdet3d", "mmdet3d-v0"}, optional
        The layout of plain box arrays and tensors, or what a box object's ``dims`` / ``yaw`` mean
        (:func:`~depthlabels.boxes.boxes_from_convention`, docs/conventions.md). Default: plain
        ``boxes`` are ``"depthlabels"``; a box object's is read from its mmdet3d version; a results
        dict's plain ``gt_bboxes_3d`` needs it given (a ConfigError otherwise).

    Returns
    -------
    DepthTargets

    Examples
    --------
    >>> import numpy as np, depthlabels as dl
    >>> K = np.array([[1000., 0, 800], [0, 1000, 450], [0, 0, 1]])
    >>> cam_from_lidar = dl.transform_matrix(np.array([[0., -1, 0], [0, 0, -1], [1, 0, 0]]), [0, 0, 0])
    >>> t = dl.object_depth_targets(np.array([[10., 0, 0, 4, 2, 1.5, 0]]), [dl.intrinsics_4x4(K) @ cam_from_lidar], (900, 1600))
    >>> t.depth.shape, float(t.depth.max())
    ((1, 57, 100), 10.0)
    """
    config = config or DepthConfig()
    kinds = parse_targets(targets) if targets != ("objects",) else targets
    if not isinstance(boxes, np.ndarray) and isinstance(boxes, Mapping):
        b, lidar2img, image_size, extras = _from_results_dict(boxes, box_convention)
        labels = extras.get("labels", labels)
    elif is_box_object(boxes) or box_convention is not None:
        b = boxes_from_convention(boxes, box_convention)
    else:
        b = parse_boxes(boxes, allow_nonfinite=True)
    if lidar2img is None or image_size is None:
        raise ConfigError("object_depth_targets: lidar2img and image_size are required with an array of boxes")
    cams = parse_lidar2img(lidar2img)
    height, width = parse_image_size(image_size)
    out_shape = config.output_shape((height, width))

    keep = select_boxes(config, len(b), labels=labels, num_points=num_points, visibility=visibility)

    if config.rule == "devkit":  # shapely: the composed path
        found: Boxes2D = boxes_2d(b, cams, (height, width), config)
        uv, box_depth = found.uv, found.depth
        valid = found.valid & keep[None, :]
        depth, owner = rasterize_boxes(uv, box_depth, valid, out_shape, pixel=config.pixel)
        bins = discretize(depth, config.mode, config.depth_min, config.depth_max, config.num_bins)
        bins[owner < 0] = config.num_bins
    else:
        uv, valid, box_depth, depth, owner, bins = _fused_targets(b, keep, cams, (height, width), out_shape, config)
    lidar = obj_lidar = None
    if "lidar" in kinds or "object-lidar" in kinds:
        if points is None:
            raise ConfigError(f"targets {kinds}: LiDAR points are required (points=None)")
        pts = np.asarray(points)
        if "lidar" in kinds:
            lidar = lidar_depth_map(pts, cams, (height, width), out_shape, config.depth_min, config.depth_max)
        if "object-lidar" in kinds:
            obj_lidar = object_lidar_depth(depth, owner, pts, b, cams, (height, width), out_shape,
                                           config.depth_min, config.depth_max)
    return DepthTargets(
        depth=depth, bins=bins, owner=owner, boxes2d=uv, valid=valid,
        box_depth=box_depth, config=config, lidar_depth=lidar, object_lidar_depth=obj_lidar,
    )


_CONSTANTS: dict[tuple, np.ndarray] = {}


def _discretize_constants(config: DepthConfig) -> np.ndarray:
    """discretize's float32 constants for the config's mode and range (memoised: a hot path)."""
    key = (config.mode, config.depth_min, config.depth_max, config.num_bins)
    consts = _CONSTANTS.get(key)
    if consts is None:
        consts = _CONSTANTS[key] = discretize_constants(*key, np.dtype(np.float32))
    return consts


def _fused_targets(boxes, keep, cams, image_size, out_shape, config):
    """boxes_2d + rasterize_boxes + discretize in one numba call (rules exact / corners / crossdtr)."""
    from ._kernels.targets import targets_kernel  # numba, imported on first use

    m, n = cams.shape[0], boxes.shape[0]
    out_h, out_w, cell_h, cell_w = out_shape
    uv = np.empty((m, n, 4))
    valid = np.empty((m, n), np.bool_)
    box_depth = np.empty((m, n))
    depth = np.empty((m, out_h, out_w), np.float32)
    owner = np.empty((m, out_h, out_w), np.int32)
    bins = np.empty((m, out_h, out_w), config.bins_dtype)
    targets_kernel(boxes, keep, cams, float(image_size[1]), float(image_size[0]),
                   RULE_CODE[config.rule], config.z_near, config.depth_filter, config.depth_min, config.depth_max,
                   PIXEL_CODE[config.pixel], float(cell_h), float(cell_w), MODE_CODE[config.mode],
                   _discretize_constants(config), config.num_bins, uv, valid, box_depth, depth, owner, bins)
    return uv, valid, box_depth, depth, owner, bins
