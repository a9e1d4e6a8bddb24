"""Rigid transforms, quaternions, camera matrices and projection.

Frames: LiDAR / ego x forward, y left, z up; camera x right, y down, z forward; global = the
nuScenes world frame. Matrices are named ``<to>_from_<from>`` or ``<from>2<to>`` (``lidar2img``)
and act on column vectors: ``p_img = lidar2img @ p_lidar``.

Image augmentation: a 3x3 pixel-space matrix ``A`` maps original pixels to augmented pixels,
``[u', v', 1]ᵀ = A [u, v, 1]ᵀ``; it left-multiplies the intrinsics (``K' = A K``), so that
``lidar2img' = A4 @ lidar2img`` projects straight into the augmented image.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from .errors import ConfigError, DatasetError

__all__ = [
    "quaternion_to_rotation",
    "rotation_to_quaternion",
    "quaternion_multiply",
    "quaternion_about_axis",
    "yaw_from_quaternion",
    "transform_matrix",
    "invert_rigid",
    "intrinsics_4x4",
    "lidar2cam_from_records",
    "lidar2img_from_records",
    "camera_matrices_from_records",
    "project",
    "aug_resize",
    "aug_crop",
    "aug_hflip",
    "aug_rotate",
    "compose_aug",
    "image_aug_matrix",
    "apply_image_aug",
]


# -- quaternions -------------------------------------------------------------------------
def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions.

    Parameters
    ----------
    q : array_like of shape (..., 4)
        Quaternions ``(w, x, y, z)`` (nuScenes / pyquaternion order). They are normalised first,
        as pyquaternion does.

    Returns
    -------
    ndarray of shape (..., 3, 3), float64
        ``R`` such that ``R @ v`` rotates ``v``.

    Raises
    ------
    ConfigError
        If a quaternion has zero (or non-finite) norm.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ConfigError(f"quaternion: expected shape (..., 4) as (w, x, y, z), got {q.shape}")
    if q.shape == (4,):  # one calibration record: plain floats are ~10x faster than array ops
        return _rotation_of_one(*q.tolist())
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm == 0):
        raise ConfigError("quaternion: zero or non-finite norm cannot define a rotation")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    rot = np.empty(q.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1 - 2 * (y * y + z * z)
    rot[..., 0, 1] = 2 * (x * y - z * w)
    rot[..., 0, 2] = 2 * (x * z + y * w)
    rot[..., 1, 0] = 2 * (x * y + z * w)
    rot[..., 1, 1] = 1 - 2 * (x * x + z * z)
    rot[..., 1, 2] = 2 * (y * z - x * w)
    rot[..., 2, 0] = 2 * (x * z - y * w)
    rot[..., 2, 1] = 2 * (y * z + x * w)
    rot[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return rot


def _rotation_of_one(w: float, x: float, y: float, z: float) -> np.ndarray:
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(norm) or norm == 0:
        raise ConfigError("quaternion: zero or non-finite norm cannot define a rotation")
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)`` with w >= 0 of rotation matrices (..., 3, 3) → (..., 4).

    Shepperd's method, vectorised: per matrix, the largest of (trace, R00, R11, R22) picks the
    numerically safe branch.
    """
    rot = np.asarray(rot, dtype=np.float64)
    if rot.shape[-2:] != (3, 3):
        raise ConfigError(f"rotation: expected shape (..., 3, 3), got {rot.shape}")
    m = rot.reshape(-1, 3, 3)
    r00, r11, r22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    branch = np.argmax(np.stack([r00 + r11 + r22, r00, r11, r22], axis=1), axis=1)
    out = np.empty((m.shape[0], 4))
    with np.errstate(invalid="ignore", divide="ignore"):  # the unused branches may take sqrt(< 0)
        s = 2.0 * np.sqrt(1.0 + np.stack([r00 + r11 + r22, r00 - r11 - r22, r11 - r00 - r22, r22 - r00 - r11], 1))
        d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
        a01, a02, a12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
        candidates = np.stack([
            np.stack([0.25 * s[:, 0], d21 / s[:, 0], d02 / s[:, 0], d10 / s[:, 0]], 1),
            np.stack([d21 / s[:, 1], 0.25 * s[:, 1], a01 / s[:, 1], a02 / s[:, 1]], 1),
            np.stack([d02 / s[:, 2], a01 / s[:, 2], 0.25 * s[:, 2], a12 / s[:, 2]], 1),
            np.stack([d10 / s[:, 3], a02 / s[:, 3], a12 / s[:, 3], 0.25 * s[:, 3]], 1),
        ], 1)
    out = candidates[np.arange(m.shape[0]), branch]
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out.reshape(rot.shape[:-2] + (4,))


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions (..., 4) ``(w, x, y, z)``, broadcast.

    As rotations, ``a * b`` applies ``b`` first, then ``a`` (pyquaternion's ``a * b``).
    """
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quaternion_about_axis(axis: int, angle: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of rotations by ``angle`` (..., rad) about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    angle = np.asarray(angle, dtype=np.float64)
    out = np.zeros(angle.shape + (4,))
    out[..., 0] = np.cos(angle / 2)
    out[..., 1 + axis] = np.sin(angle / 2)
    return out


def yaw_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Heading yaw (rad, about +z) of quaternions (..., 4) ``(w, x, y, z)``.

    The angle of the rotated +x axis in the xy plane: the devkit's ``quaternion_yaw``. It equals
    pyquaternion's ``yaw_pitch_roll[0]`` for rotations about z only.
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


# -- rigid transforms ----------------------------------------------------------------------
def transform_matrix(rotation: np.ndarray, translation: np.ndarray, inverse: bool = False) -> np.ndarray:
    """A 4x4 rigid transform from a rotation and a translation.

    Parameters
    ----------
    rotation : array_like of shape (4,) or (3, 3)
        A ``(w, x, y, z)`` quaternion or a rotation matrix.
    translation : array_like of shape (3,)
        Metres.
    inverse : bool
        Return the inverse transform ``[Rᵀ, -Rᵀ t]`` instead.

    Returns
    -------
    ndarray of shape (4, 4), float64
    """
    rotation = np.asarray(rotation, dtype=np.float64)
    rot = quaternion_to_rotation(rotation) if rotation.shape == (4,) else rotation
    if rot.shape != (3, 3):
        raise ConfigError(f"rotation: expected a (4,) quaternion or a (3, 3) matrix, got shape {rotation.shape}")
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    out = np.eye(4)
    if inverse:
        out[:3, :3] = rot.T
        out[:3, 3] = -rot.T @ t
    else:
        out[:3, :3] = rot
        out[:3, 3] = t
    return out


def invert_rigid(transform: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4) without a general matrix inverse."""
    transform = np.asarray(transform, dtype=np.float64)
    rot_t = np.swapaxes(transform[..., :3, :3], -1, -2)
    out = np.zeros_like(transform)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, transform[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def intrinsics_4x4(intrinsic: np.ndarray) -> np.ndarray:
    """Embed a (3, 3) (or (3, 4)) camera intrinsic matrix into a (4, 4) identity (the mmdet3d convention)."""
    k = np.asarray(intrinsic, dtype=np.float64)
    if k.shape not in ((3, 3), (3, 4), (4, 4)):
        raise ConfigError(f"camera intrinsic: expected shape (3, 3), got {k.shape}")
    out = np.eye(4)
    out[: k.shape[0], : k.shape[1]] = k
    return out


def _record_transform(record: Mapping, what: str, inverse: bool = False) -> np.ndarray:
    try:
        rotation = np.asarray(record["rotation"], dtype=np.float64)
        translation = np.asarray(record["translation"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        token = record.get("token", "?") if isinstance(record, Mapping) else "?"
        raise DatasetError(f"{what} record {token}: missing or malformed rotation/translation ({exc})") from None
    token = record.get("token", "?")
    if rotation.shape != (4,) or translation.shape != (3,):
        raise DatasetError(f"{what} record {token}: rotation must have 4 values and translation 3, "
                           f"got {rotation.shape} and {translation.shape}")
    if not (np.all(np.isfinite(rotation)) and np.all(np.isfinite(translation))):
        raise DatasetError(f"{what} record {token}: field 'rotation'/'translation' has NaN or inf")
    if np.linalg.norm(rotation) < 1e-6:
        raise DatasetError(f"{what} record {token}: field 'rotation' is a zero quaternion")
    return transform_matrix(rotation, translation, inverse=inverse)


def lidar2cam_from_records(lidar_calib: Mapping, lidar_pose: Mapping, cam_calib: Mapping, cam_pose: Mapping) -> np.ndarray:
    """LiDAR → camera transform (4, 4) from nuScenes records, the way the field does it.

    LiDAR → ego at the LiDAR timestamp (``lidar_calib``) → global (``lidar_pose``) → ego at the
    camera's own timestamp (``cam_pose``) → camera (``cam_calib``).

    Parameters
    ----------
    lidar_calib, cam_calib : dict
        ``calibrated_sensor`` records: ``translation`` (3,) metres and ``rotation`` (w, x, y, z),
        the sensor's pose in the ego frame.
    lidar_pose, cam_pose : dict
        ``ego_pose`` records at the LiDAR's and at the camera's timestamp: the ego's pose in the
        global frame, same keys.

    Returns
    -------
    ndarray of shape (4, 4), float64
        ``p_cam = lidar2cam @ [x, y, z, 1]`` (camera x right, y down, z forward; metres).

    Raises
    ------
    DatasetError
        A record lacks a field, or has NaN / inf values or a zero quaternion (names the record token).
    """
    ego2global_lidar = _record_transform(lidar_pose, "ego_pose (LiDAR)")
    lidar2ego = _record_transform(lidar_calib, "calibrated_sensor (LiDAR)")
    global2ego_cam = _record_transform(cam_pose, "ego_pose (camera)", inverse=True)
    ego2cam = _record_transform(cam_calib, "calibrated_sensor (camera)", inverse=True)
    return ego2cam @ global2ego_cam @ ego2global_lidar @ lidar2ego


def camera_matrices_from_records(
    lidar_calib: Mapping,
    lidar_pose: Mapping,
    cam_calib: Mapping,
    cam_pose: Mapping,
    intrinsic: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(lidar2cam, lidar2img)`` (4, 4) each, in one walk: see :func:`lidar2img_from_records`."""
    k = _checked_intrinsic(cam_calib, intrinsic)
    lidar2cam = lidar2cam_from_records(lidar_calib, lidar_pose, cam_calib, cam_pose)
    return lidar2cam, intrinsics_4x4(k) @ lidar2cam


def _checked_intrinsic(cam_calib: Mapping, intrinsic: np.ndarray | None) -> np.ndarray:
    if intrinsic is None:
        intrinsic = cam_calib.get("camera_intrinsic")
    token = cam_calib.get("token", "?")
    try:
        k = np.asarray(intrinsic, dtype=np.float64)
    except (TypeError, ValueError):
        k = np.zeros(0)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise DatasetError(f"calibrated_sensor record {token}: field 'camera_intrinsic' must be a finite 3x3 matrix")
    if abs(np.linalg.det(k)) < 1e-9:
        raise DatasetError(f"calibrated_sensor record {token}: field 'camera_intrinsic' is singular")
    return k


def lidar2img_from_records(
    lidar_calib: Mapping,
    lidar_pose: Mapping,
    cam_calib: Mapping,
    cam_pose: Mapping,
    intrinsic: np.ndarray | None = None,
) -> np.ndarray:
    """LiDAR → image matrix (4, 4): ``intrinsics_4x4(K) @ lidar2cam_from_records(...)``.

    Parameters
    ----------
    lidar_calib, lidar_pose, cam_calib, cam_pose : dict
        As for :func:`lidar2cam_from_records`.
    intrinsic : array_like of shape (3, 3), optional
        Camera matrix K in pixels; defaults to ``cam_calib["camera_intrinsic"]``. Pass an augmented
        ``A @ K`` (or use :func:`apply_image_aug`) for resized / cropped images.

    Returns
    -------
    ndarray of shape (4, 4), float64
        ``d·[u, v, 1, 1/d]ᵀ = lidar2img @ [x, y, z, 1]ᵀ`` (u, v pixels; d metres).

    Raises
    ------
    DatasetError
        K is missing, not 3x3, non-finite or singular, or a record is malformed.
    """
    return camera_matrices_from_records(lidar_calib, lidar_pose, cam_calib, cam_pose, intrinsic)[1]


# -- projection ------------------------------------------------------------------------------
def project(camera_matrix: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project 3D points with camera matrices: ``d·[u, v, 1]ᵀ = T·(p ⊕ 1)``.

    Parameters
    ----------
    camera_matrix : array_like of shape (..., 3, 4) or (..., 4, 4)
        ``lidar2img`` matrices (any batch shape, e.g. (M,) cameras). Only the first 3 rows are used.
    points : array_like of shape (N, 3) (or (N, 3+): extra columns are ignored)
        Points in the frame T expects (LiDAR), metres.

    Returns
    -------
    u, v, d : ndarrays of shape (..., N), float64
        Pixel coordinates and the third homogeneous coordinate ``d`` (camera z in metres when
        K's last row is [0, 0, 1]). ``u``, ``v`` are NaN where ``d == 0``; points behind the camera
        (d < 0) are *not* mirrored away — callers must mask with ``d > z_near``.
    """
    t = np.asarray(camera_matrix, dtype=np.float64)
    if t.ndim < 2 or t.shape[-1] != 4 or t.shape[-2] not in (3, 4):
        raise ConfigError(f"camera matrix: expected shape (..., 3, 4) or (..., 4, 4), got {t.shape}")
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ConfigError(f"points: expected shape (N, 3), got {p.shape}")
    h = np.einsum("...ij,nj->...in", t[..., :3, :3], p[:, :3]) + t[..., :3, 3:4]
    d = h[..., 2, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(d != 0, 1.0 / np.where(d != 0, d, 1.0), np.nan)
    return h[..., 0, :] * inv, h[..., 1, :] * inv, d


# -- image augmentation (3x3, pixel space) ---------------------------------------------------------
def aug_resize(scale_x: float, scale_y: float | None = None) -> np.ndarray:
    """Resize by ``scale_x`` (and ``scale_y``, default the same): u' = sx·u, v' = sy·v."""
    sy = scale_x if scale_y is None else scale_y
    return np.diag([float(scale_x), float(sy), 1.0])


def aug_crop(x0: float, y0: float) -> np.ndarray:
    """Crop whose top-left corner is pixel (x0, y0) of the input: u' = u - x0, v' = v - y0."""
    out = np.eye(3)
    out[0, 2] = -float(x0)
    out[1, 2] = -float(y0)
    return out


def aug_hflip(width: float) -> np.ndarray:
    """Horizontal flip of an image ``width`` pixels wide (pixel edges): u' = width - u."""
    out = np.eye(3)
    out[0, 0] = -1.0
    out[0, 2] = float(width)
    return out


def aug_rotate(angle_deg: float, center: Sequence[float]) -> np.ndarray:
    """Rotate the image content by ``angle_deg`` (counter-clockwise as displayed) about ``center`` (u, v).

    In image coordinates (v down) a displayed counter-clockwise rotation by θ maps
    (u, v) ↦ c + R(-θ)(p - c) with R the usual rotation matrix; this matches
    ``cv2.getRotationMatrix2D(center, angle_deg, 1)``.
    """
    theta = math.radians(angle_deg)
    cos, sin = math.cos(theta), math.sin(theta)
    cu, cv = float(center[0]), float(center[1])
    rot = np.array([[cos, sin, 0.0], [-sin, cos, 0.0], [0.0, 0.0, 1.0]])
    return aug_crop(-cu, -cv) @ rot @ aug_crop(cu, cv)


def compose_aug(*steps: np.ndarray) -> np.ndarray:
    """Compose augmentation steps applied in the given order (first step first): ``A_n ⋯ A_1``."""
    out = np.eye(3)
    for step in steps:
        step = np.asarray(step, dtype=np.float64)
        if step.shape != (3, 3):
            raise ConfigError(f"augmentation step: expected a (3, 3) matrix, got {step.shape}")
        out = step @ out
    return out


def image_aug_matrix(
    resize: float | tuple[float, float] = 1.0,
    crop: tuple[float, float] = (0.0, 0.0),
    flip_width: float | None = None,
    rotate_deg: float = 0.0,
    rotate_center: tuple[float, float] | None = None,
) -> np.ndarray:
    """The usual BEVDet/PETR-style image augmentation as one 3x3 matrix: resize → crop → flip → rotate.

    Parameters
    ----------
    resize : float or (float, float)
        Scale factor, or (sx, sy) scale factors.
    crop : (float, float)
        Top-left corner (x0, y0) of the crop in the resized image (pixels).
    flip_width : float or None
        Width of the cropped image to flip horizontally; None = no flip.
    rotate_deg : float
        Counter-clockwise rotation about ``rotate_center`` (default: no rotation).
    rotate_center : (float, float) or None
        Rotation centre (u, v) in the final image (required when ``rotate_deg`` != 0).
    """
    sx, sy = (float(resize), float(resize)) if np.isscalar(resize) else (float(resize[0]), float(resize[1]))
    x0, y0 = float(crop[0]), float(crop[1])
    # compose_aug(aug_resize, aug_crop, aug_hflip, aug_rotate) in closed form: this runs for every
    # sample of a training epoch, where eight small numpy products cost more than the targets
    if flip_width is None:
        a_u, t_u = sx, -x0  # u after resize + crop: a_u·u + t_u
    else:
        a_u, t_u = -sx, float(flip_width) + x0  # then u ↦ width - u
    t_v = -y0
    if not rotate_deg:
        return np.array([[a_u, 0.0, t_u], [0.0, sy, t_v], [0.0, 0.0, 1.0]])
    if rotate_center is None:
        raise ConfigError("image_aug_matrix: rotate_center is required when rotate_deg is set")
    theta = math.radians(rotate_deg)
    c, s = math.cos(theta), math.sin(theta)
    cu, cv = float(rotate_center[0]), float(rotate_center[1])
    du, dv = t_u - cu, t_v - cv  # the translation, relative to the centre
    return np.array([[c * a_u, s * sy, c * du + s * dv + cu],
                     [-s * a_u, c * sy, -s * du + c * dv + cv],
                     [0.0, 0.0, 1.0]])


def apply_image_aug(lidar2img: np.ndarray, aug: np.ndarray) -> np.ndarray:
    """Make camera matrices (..., 4, 4) follow an augmented image: ``A4 @ lidar2img``.

    ``aug`` is a (3, 3) pixel-space matrix (or (..., 3, 3), one per camera). The third row stays
    [0, 0, 1], so ``d`` (depth) is unchanged.
    """
    aug = np.asarray(aug, dtype=np.float64)
    t = np.asarray(lidar2img, dtype=np.float64)
    if t.shape[-2:] != (4, 4):
        raise ConfigError(f"lidar2img: expected shape (..., 4, 4), got {t.shape}")
    a4 = np.zeros(aug.shape[:-2] + (4, 4))  # (not broadcast_to(eye(4)).copy(): ~3x slower, a hot path)
    a4[..., :3, :3] = aug
    a4[..., 3, 3] = 1.0
    return a4 @ t
