"""3D boxes: corners, converters from dataset records, and the 2D box of each box in each camera.

Boxes are ``(N, 7)`` float64 ``[x, y, z, l, w, h, yaw]`` in the LiDAR frame, ``z`` at the
gravity centre, yaw (rad) about +z from +x. mmdet3d's layouts (box objects, bottom-centred
tensors of mmdet3d >= 1.0 and 0.x) are converted by :func:`boxes_from_convention`, never guessed.
The four 2D-box rules (``exact``, ``corners``, ``crossdtr``, ``devkit``) and the box conventions
are specified in docs/conventions.md.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Mapping, Sequence

import numpy as np

from ._kernels.constants import CORNER_SIGNS, RULE_CODE
from ._parse import parse_boxes, parse_image_size, parse_lidar2img
from .config import RULES, DepthConfig
from .errors import ConfigError
from .geometry import invert_rigid, quaternion_to_rotation, transform_matrix

__all__ = [
    "Boxes2D",
    "box_corners",
    "boxes_from_annotations",
    "boxes_from_mmdet3d",
    "boxes_2d",
    "select_boxes",
    "BOX_CONVENTIONS",
    "boxes_from_convention",
    "is_box_object",
]


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """The 8 corners of each box, in nuscenes-devkit ``Box.corners()`` order.

    Parameters
    ----------
    boxes : array_like of shape (N, 7)
        ``[x, y, z, l, w, h, yaw]``, LiDAR frame, metres / radians, z = gravity centre.

    Returns
    -------
    ndarray of shape (N, 8, 3), float64
        Corners 0-3 form the front face (+x of the box, the heading), 4-7 the back face;
        within a face: (+y, +z), (-y, +z), (-y, -z), (+y, -z).
    """
    b = parse_boxes(boxes, allow_nonfinite=True)
    half = 0.5 * b[:, None, 3:6] * CORNER_SIGNS[None]  # (N, 8, 3): (l, w, h) along (x, y, z)
    cos, sin = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    out = np.empty_like(half)
    out[..., 0] = cos * half[..., 0] - sin * half[..., 1] + b[:, None, 0]
    out[..., 1] = sin * half[..., 0] + cos * half[..., 1] + b[:, None, 1]
    out[..., 2] = half[..., 2] + b[:, None, 2]
    return out


def boxes_from_annotations(
    translation: np.ndarray,
    size_wlh: np.ndarray,
    rotation: np.ndarray,
    lidar_calib: Mapping,
    lidar_pose: Mapping,
) -> np.ndarray:
    """nuScenes ``sample_annotation`` boxes (global frame) → ``(N, 7)`` LiDAR-frame boxes.

    Parameters
    ----------
    translation : array_like of shape (N, 3)
        Box centres in the global frame, metres.
    size_wlh : array_like of shape (N, 3)
        ``[w, l, h]`` metres, as nuScenes records store them.
    rotation : array_like of shape (N, 4)
        Orientation quaternions ``(w, x, y, z)`` in the global frame.
    lidar_calib, lidar_pose : dict
        The LiDAR's ``calibrated_sensor`` and the ``ego_pose`` at the LiDAR timestamp.

    Returns
    -------
    ndarray of shape (N, 7), float64
        ``[x, y, z, l, w, h, yaw]`` with yaw = the angle of the box's heading (+x axis) about +z in
        the LiDAR frame (the devkit's ``quaternion_yaw`` of the LiDAR-frame Box; pitch and roll,
        which the (N, 7) layout cannot hold, are dropped).
    """
    t = np.asarray(translation, dtype=np.float64).reshape(-1, 3)
    size = np.asarray(size_wlh, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(rotation, dtype=np.float64).reshape(-1, 4)
    if not (len(t) == len(size) == len(q)):
        raise ConfigError(f"boxes_from_annotations: {len(t)} translations, {len(size)} sizes, {len(q)} rotations")
    global2lidar = invert_rigid(
        transform_matrix(lidar_pose["rotation"], lidar_pose["translation"])
        @ transform_matrix(lidar_calib["rotation"], lidar_calib["translation"])
    )
    centres = t @ global2lidar[:3, :3].T + global2lidar[:3, 3]
    if len(q) == 0:
        return np.zeros((0, 7))
    rot_lidar = global2lidar[:3, :3] @ quaternion_to_rotation(q)  # (N, 3, 3)
    yaw = np.arctan2(rot_lidar[:, 1, 0], rot_lidar[:, 0, 0])
    return np.column_stack([centres, size[:, 1], size[:, 0], size[:, 2], yaw])


def boxes_from_mmdet3d(bbox_3d: np.ndarray) -> np.ndarray:
    """mmdet3d info ``bbox_3d`` / ``gt_boxes`` rows ``[x, y, z, l, w, h, yaw, (vx, vy)]`` → (N, 7).

    mmdet3d >= 1.0's nuScenes converter stores the gravity centre and the LiDAR-frame yaw;
    extra columns (velocity) are dropped. Not for the bottom-centred tensor of a box object, nor
    for 0.x rows: see :func:`boxes_from_convention` and ``data.mmdet3d.load_info_pkl(legacy_boxes=True)``.
    """
    return parse_boxes(np.asarray(bbox_3d, dtype=np.float64).reshape(-1, np.shape(bbox_3d)[-1] if np.size(bbox_3d) else 7),
                       "bbox_3d", allow_nonfinite=True)


#: Layouts of a plain (N, 7+) box array or tensor (docs/conventions.md, "mmdet3d's box conventions").
BOX_CONVENTIONS = ("depthlabels", "mmdet3d", "mmdet3d-v0")


def is_box_object(boxes: object) -> bool:
    """Whether ``boxes`` is a box object (mmdet3d's ``LiDARInstance3DBoxes`` or alike): it has
    ``gravity_center``, ``dims`` and ``yaw``, through which it is read."""
    return all(hasattr(boxes, name) for name in ("gravity_center", "dims", "yaw"))


def _to_numpy(value: object, name: str) -> np.ndarray:
    """A torch tensor (any device) or array_like as a float64 ndarray."""
    for step in ("detach", "cpu"):
        if hasattr(value, step):
            value = getattr(value, step)()
    if hasattr(value, "numpy"):
        value = value.numpy()
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected numbers, got {type(value).__name__}") from None


def _parse_convention(box_convention: object) -> str:
    if box_convention not in BOX_CONVENTIONS:
        raise ConfigError(f"box_convention: expected one of {BOX_CONVENTIONS}, got {box_convention!r}")
    return box_convention  # type: ignore[return-value]


def _box_object_convention(boxes: object) -> str:
    """The convention of an mmdet3d box object, from the version of the mmdet3d that defines its class.

    mmdet3d 1.0.0rc0 changed the LiDAR box convention (``(l, w, h)`` instead of ``(w, l, h)``, yaw
    from +x counter-clockwise); a box object of mmdet3d < 1.0 is ``"mmdet3d-v0"``, else ``"mmdet3d"``.

    Raises
    ------
    ConfigError
        The class is not mmdet3d's (or its version cannot be read): pass ``box_convention``.
    """
    module = type(boxes).__module__ or ""
    root = sys.modules.get(module.split(".")[0]) if module.split(".")[0] == "mmdet3d" else None
    version = str(getattr(root, "__version__", ""))
    major = version.split(".")[0]
    if not major.isdigit():
        raise ConfigError(
            f"boxes: cannot tell the convention of a {type(boxes).__name__} box object (class from "
            f"{module!r}, mmdet3d version {version or 'unknown'}): pass box_convention='mmdet3d' (mmdet3d >= 1.0) "
            f"or 'mmdet3d-v0' (mmdet3d 0.x)")
    return "mmdet3d-v0" if int(major) < 1 else "mmdet3d"


def boxes_from_convention(boxes: object, box_convention: str | None = "depthlabels") -> np.ndarray:
    """Boxes in a named layout, or an mmdet3d box object → ``(N, 7)`` depthlabels boxes.

    Parameters
    ----------
    boxes : array_like or tensor of shape (N, 7+), or a box object
        A box object (anything with ``gravity_center``, ``dims`` and ``yaw``, as mmdet3d's
        ``LiDARInstance3DBoxes``) is read through those attributes; ``box_convention`` (or, when
        None, the version of mmdet3d that defines the object's class) says what its ``dims`` and
        ``yaw`` mean. A plain array or tensor is read in ``box_convention``; columns after the
        seventh (velocity) are dropped.
    box_convention : {"depthlabels", "mmdet3d", "mmdet3d-v0"} or None, default "depthlabels"
        ``"depthlabels"``: ``[x, y, z, l, w, h, yaw]``, z at the gravity centre (also mmdet3d >= 1.0
        info ``bbox_3d`` / ``gt_boxes``).
        ``"mmdet3d"``: the tensor of an mmdet3d >= 1.0 ``LiDARInstance3DBoxes``, ``[x, y, z_bottom,
        l, w, h, yaw]``.
        ``"mmdet3d-v0"``: the tensor of an mmdet3d 0.x ``LiDARInstance3DBoxes``, ``[x, y, z_bottom,
        w, l, h, yaw_v0]`` with ``yaw = -yaw_v0 - π/2``.
        None: allowed for box objects only.

    Returns
    -------
    ndarray of shape (N, 7), float64
        ``[x, y, z, l, w, h, yaw]``, LiDAR frame, z at the gravity centre.

    Raises
    ------
    ConfigError
        An unknown convention, a plain array without one, ``"depthlabels"`` for a box object, or
        a box object whose convention cannot be told.
    """
    if is_box_object(boxes):
        convention = _box_object_convention(boxes) if box_convention is None else _parse_convention(box_convention)
        if convention == "depthlabels":
            raise ConfigError("box_convention: a box object is mmdet3d's: expected 'mmdet3d' or 'mmdet3d-v0' "
                              "(or None to read it from mmdet3d's version), got 'depthlabels'")
        centre = _to_numpy(boxes.gravity_center, "boxes.gravity_center").reshape(-1, 3)
        dims = _to_numpy(boxes.dims, "boxes.dims").reshape(-1, 3)
        yaw = _to_numpy(boxes.yaw, "boxes.yaw").reshape(-1)
        out = np.empty((len(centre), 7))
        out[:, :3] = centre
        raw_z = None
    else:
        if box_convention is None:
            raise ConfigError(f"box_convention: a plain array of boxes needs one of {BOX_CONVENTIONS}, got None")
        convention = _parse_convention(box_convention)
        raw = parse_boxes(_to_numpy(boxes, "boxes"), allow_nonfinite=True)
        if convention == "depthlabels":
            return raw
        out = raw.copy()
        dims, yaw, raw_z = raw[:, 3:6], raw[:, 6], raw[:, 2]
    if convention == "mmdet3d":
        out[:, 3:6] = dims
        out[:, 6] = yaw
    else:  # mmdet3d-v0: dims are (w, l, h), yaw_v0 = -yaw - pi/2
        out[:, 3] = dims[:, 1]
        out[:, 4] = dims[:, 0]
        out[:, 5] = dims[:, 2]
        out[:, 6] = -yaw - np.pi / 2
    if raw_z is not None:  # a tensor holds the bottom centre
        out[:, 2] = raw_z + 0.5 * out[:, 5]
    return out


@dataclasses.dataclass(frozen=True)
class Boxes2D:
    """2D boxes of N 3D boxes in M cameras.

    Attributes
    ----------
    uv : ndarray of shape (M, N, 4), float64
        ``[u1, v1, u2, v2]`` in full-image pixels (pixel edges: the canvas is [0, W] x [0, H]);
        meaningful only where ``valid``.
    valid : ndarray of shape (M, N), bool
        The box is visible in the camera under the rule and passes the depth range.
    depth : ndarray of shape (M, N), float64
        Centre depth ``d_c`` (metres along the optical axis) of each box in each camera.
    """

    uv: np.ndarray
    valid: np.ndarray
    depth: np.ndarray


def boxes_2d(
    boxes: np.ndarray,
    lidar2img: np.ndarray,
    image_size: Sequence[int],
    config: DepthConfig | None = None,
    *,
    rule: str | None = None,
) -> Boxes2D:
    """2D box of every 3D box in every camera, with a validity mask.

    Parameters
    ----------
    boxes : array_like of shape (N, 7)
        LiDAR-frame boxes ``[x, y, z, l, w, h, yaw]``.
    lidar2img : array_like of shape (M, 4, 4) or (M, 3, 4)
        Camera matrices (a single (4, 4) is taken as M = 1).
    image_size : (int, int)
        Image (H, W) in pixels.
    config : DepthConfig, optional
        Supplies ``rule``, ``z_near``, ``depth_min``, ``depth_max`` and ``depth_filter``.
    rule : {"exact", "corners", "crossdtr", "devkit"}, optional
        Overrides ``config.rule``.

    Returns
    -------
    Boxes2D
        ``uv`` (M, N, 4) full-image pixels, ``valid`` (M, N), ``depth`` (M, N) centre depth in metres.
        Valid means: visible under the rule, positive area on the canvas, finite box, and (when
        ``config.depth_filter``) centre depth in [depth_min, depth_max].
    """
    config = config or DepthConfig()
    rule = rule or config.rule
    if rule not in RULES:
        raise ConfigError(f"boxes_2d: rule must be one of {RULES}, got {rule!r}")
    b = parse_boxes(boxes, allow_nonfinite=True)
    t = parse_lidar2img(lidar2img)
    height, width = parse_image_size(image_size)
    finite = np.all(np.isfinite(b), axis=1)
    if rule == "devkit":
        uv, valid, depth = _boxes2d_devkit(box_corners(b), b[:, :3], t, width, height)
    else:
        from ._kernels.boxes import boxes2d_kernel  # numba, imported on first use

        uv, valid, depth = boxes2d_kernel(RULE_CODE[rule], b, t, float(width), float(height), config.z_near)
    valid &= finite[None, :]
    if config.depth_filter:
        valid &= (depth >= config.depth_min) & (depth <= config.depth_max)
    return Boxes2D(uv=uv, valid=valid, depth=depth)


def _boxes2d_devkit(corners: np.ndarray, centres: np.ndarray, t: np.ndarray, width: int, height: int):
    """nuscenes-devkit ``export_2d_annotations_as_json``: corners with d > 0 → convex hull ∩ canvas → bounds.

    Vectorised with shapely 2 (no Python loop per box). Where the devkit would fail (fewer than
    three corners in front, or a hull that only touches the canvas) the box is invalid.
    """
    import shapely

    m, n = t.shape[0], corners.shape[0]
    h = np.einsum("mij,nkj->mnki", t[:, :, :3], corners) + t[:, None, None, :, 3]  # (M, N, 8, 3)
    d = h[..., 2]
    in_front = d > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = h[..., :2] / d[..., None]
    depth = np.einsum("mij,nj->mni", t[:, :, :3], centres)[..., 2] + t[:, None, 2, 3]
    out = np.zeros((m, n, 4))
    valid = np.zeros((m, n), dtype=bool)
    flat_front = in_front.reshape(-1, 8)
    enough = flat_front.sum(axis=1) >= 3
    if not enough.any():
        return out, valid, depth
    pairs = np.flatnonzero(enough)
    sel = flat_front[pairs]
    coords = uv.reshape(-1, 8, 2)[pairs][sel]
    indices = np.repeat(np.arange(len(pairs)), sel.sum(axis=1))
    hulls = shapely.convex_hull(shapely.multipoints(coords, indices=indices))
    clipped = shapely.intersection(hulls, shapely.box(0.0, 0.0, float(width), float(height)))
    is_polygon = (shapely.get_type_id(clipped) == 3) & (shapely.area(clipped) > 0)
    bounds = shapely.bounds(clipped)
    flat_out = out.reshape(-1, 4)
    flat_valid = valid.reshape(-1)
    flat_out[pairs[is_polygon]] = bounds[is_polygon]
    flat_valid[pairs[is_polygon]] = True
    return out, valid, depth


def select_boxes(
    config: DepthConfig,
    n: int,
    *,
    labels: Sequence[str] | None = None,
    num_points: np.ndarray | None = None,
    visibility: Sequence[str] | None = None,
) -> np.ndarray:
    """Boolean (N,) mask of the boxes that pass ``config``'s class, visibility and point filters.

    Each filter applies only when its per-box array is given: ``labels`` (detection names) against
    ``config.classes``, ``visibility`` (tokens "1".."4") against ``config.visibilities``, and
    ``num_points`` (e.g. num_lidar_pts + num_radar_pts) against ``config.min_points``.
    """
    keep = np.ones(n, dtype=bool)
    for name, values in (("labels", labels), ("num_points", num_points), ("visibility", visibility)):
        if values is not None and len(values) != n:
            raise ConfigError(f"{name}: expected {n} values (one per box), got {len(values)}")
    if labels is not None and config.classes is not None:
        keep &= np.isin(np.asarray(labels, dtype=str), np.asarray(config.classes, dtype=str))
    if visibility is not None and config.visibilities is not None:
        keep &= np.isin(np.asarray(visibility, dtype=str), np.asarray(config.visibilities, dtype=str))
    if num_points is not None:
        keep &= np.asarray(num_points) >= config.min_points
    return keep
