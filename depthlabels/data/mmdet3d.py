"""Readers for mmdet3d-style info pkls → :class:`~depthlabels.data.info.SampleInfo`.

Three layouts are recognised (:func:`load_info_pkl` picks by the pkl's keys):

``v2`` (mmdet3d >= 1.1, ``{"metainfo", "data_list"}``)
    ``images[CAM].cam2img`` (3x3) and ``lidar2cam`` (4x4, which already contains the ego motion
    between the LiDAR and the camera timestamps), ``lidar_points.lidar2ego``, ``ego2global``,
    ``instances[].bbox_3d`` (LiDAR frame ``[x, y, z, l, w, h, yaw]``, gravity centre),
    ``bbox_label_3d`` (index into ``metainfo["categories"]`` / ``"classes"``, -1 = ignored),
    ``velocity`` (LiDAR frame), ``num_lidar_pts`` / ``num_radar_pts``, ``bbox_3d_isvalid``.
``legacy`` (mmdet3d < 1.1 and the BEVDet / BEVFormer / PETR family, ``{"infos", "metadata"}``)
    ``cams[CAM].cam_intrinsic``, ``sensor2lidar_rotation`` / ``sensor2lidar_translation``
    (camera → LiDAR), ``lidar2ego_*`` / ``ego2global_*`` (translation + wxyz quaternion),
    ``gt_boxes``, ``gt_names``, ``gt_velocity``, ``num_lidar_pts``, ``num_radar_pts``,
    ``valid_flag``. mmdet3d 1.0 rewrote ``gt_boxes`` into the LiDAR convention used here
    (``[x, y, z, l, w, h, yaw]``); pkls made by mmdet3d 0.x hold ``[x, y, z, w, l, h, -yaw - π/2]``:
    pass ``legacy_boxes=True`` for those.
``records`` (BEVDepth, a list of samples)
    raw nuScenes records: ``cam_infos[CAM]`` / ``lidar_infos["LIDAR_TOP"]`` with
    ``calibrated_sensor`` and ``ego_pose``, ``ann_infos`` = ``sample_annotation`` records
    (global frame, size ``w, l, h``) with ``category_name`` and a global ``velocity``.

:func:`load_info_pkl` reads a pkl into SampleInfos.
Unpickling never imports mmdet3d (or anything else) and admits no object arrays:
:func:`depthlabels.data.info_pickle.unpickle_info`.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ..errors import DatasetError
from .categories import CATEGORY_TO_DETECTION, DETECTION_CLASSES, MMDET3D_CLASSES
from .gt_rules import keep_boxes, velocity_to_lidar
from .info import CameraInfo, GTBoxes, LidarInfo, SampleInfo
from .info_pickle import unpickle_info

__all__ = ["InfoPkl", "load_info_pkl", "info_format", "MMDET3D_CLASSES"]

#: nuScenes camera images are all 1600 x 900; v2 pkls of dataset "nuscenes" without sizes use it.
NUSCENES_IMAGE_SIZE = (900, 1600)


def info_format(obj: Any) -> str:
    """``"v2"``, ``"legacy"`` or ``"records"`` for an unpickled info object (DatasetError otherwise)."""
    if isinstance(obj, Mapping) and "data_list" in obj:
        return "v2"
    if isinstance(obj, Mapping) and "infos" in obj:
        return "legacy"
    if isinstance(obj, list) and (not obj or (isinstance(obj[0], Mapping) and "cam_infos" in obj[0])):
        return "records"
    if isinstance(obj, list) and obj and isinstance(obj[0], Mapping) and "cams" in obj[0]:
        return "legacy"
    keys = list(obj)[:8] if isinstance(obj, Mapping) else type(obj).__name__
    raise DatasetError(f"unrecognised info layout (keys {keys}): expected 'data_list' (mmdet3d v2), "
                       "'infos' (mmdet3d legacy) or a list of samples with 'cam_infos' (BEVDepth)")


# -- public reader -----------------------------------------------------------------------------------
class InfoPkl:
    """The samples of an info pkl, in the pkl's order, each converted to a :class:`SampleInfo` when read.

    Parameters are those of :func:`load_info_pkl`. ``len()``, ``tokens``, ``sample(i)`` and
    iteration; ``layout`` is ``"v2"``, ``"legacy"`` or ``"records"``; ``path`` the file (None
    for an object). Test-split pkls (no GT fields) and samples without boxes give empty GT.

    Raises
    ------
    DatasetError
        In the constructor: an unreadable / unsafe pkl or an unknown layout; in ``sample``: a
        missing or malformed field (named with the sample token), a camera without a known image size.
    """

    def __init__(
        self,
        source: str | Path | Any,
        *,
        data_root: str | Path | None = None,
        classes: Sequence[str] | None = DETECTION_CLASSES,
        min_points: int | None = 1,
        image_size: tuple[int, int] | None = None,
        legacy_boxes: bool = False,
    ) -> None:
        self.path = Path(source) if isinstance(source, (str, Path)) else None
        self._where = str(source) if self.path is not None else "info object"
        obj = unpickle_info(source) if self.path is not None else source
        try:
            self.layout = info_format(obj)
        except DatasetError as exc:
            raise DatasetError(f"{self._where}: {exc}") from None
        options: dict[str, Any] = dict(data_root=data_root, classes=classes, min_points=min_points,
                                       image_size=image_size)
        if self.layout == "v2":
            meta = obj.get("metainfo", {}) or {}
            if image_size is None and str(meta.get("dataset", meta.get("DATASET", ""))).lower() == "nuscenes":
                options["image_size"] = NUSCENES_IMAGE_SIZE
            self._infos = _listed(obj["data_list"], self._where, "data_list")
            options["prefix"] = _uses_data_prefix(self._infos, data_root)
            self._convert = functools.partial(_from_v2, label_names=_label_names(meta), **options)
            self._token_key = ("token", "sample_idx")
        elif self.layout == "legacy":
            meta = (obj.get("metadata", {}) or {}) if isinstance(obj, Mapping) else {}
            if image_size is None and str(meta.get("version", "")).startswith("v1.0-"):
                options["image_size"] = NUSCENES_IMAGE_SIZE
            self._infos = _listed(obj["infos"] if isinstance(obj, Mapping) else obj, self._where, "infos")
            self._convert = functools.partial(_from_legacy, legacy_boxes=legacy_boxes, **options)
            self._token_key = ("token",)
        else:
            self._infos = _listed(obj, self._where, "samples")
            self._convert = functools.partial(_from_records, **options)
            self._token_key = ("sample_token",)

    def __len__(self) -> int:
        return len(self._infos)

    @property
    def tokens(self) -> list[str]:
        """The sample tokens, in the pkl's order."""
        return [self._token(i) for i in range(len(self._infos))]

    def _token(self, index: int) -> str:
        info = self._infos[index]
        for key in self._token_key:
            if isinstance(info, Mapping) and key in info:
                return str(info[key])
        raise DatasetError(f"{self._where}: sample #{index}: field {self._token_key[0]!r} missing")

    def sample(self, index: int) -> SampleInfo:
        """Sample ``index`` (in the pkl's order) as a :class:`SampleInfo`."""
        info = self._infos[index]
        if not isinstance(info, Mapping):
            raise DatasetError(f"{self._where}: sample #{index}: expected a dict, got {type(info).__name__}")
        try:
            return self._convert(info)
        except _MissingField as exc:
            raise DatasetError(f"{self._where}: sample {exc.token!r}: field {exc.field!r} missing or malformed"
                               f"{': ' + exc.detail if exc.detail else ''}") from None

    def __iter__(self) -> Iterator[SampleInfo]:
        return (self.sample(i) for i in range(len(self._infos)))


def _uses_data_prefix(infos: list, data_root: str | Path | None) -> bool:
    """mmdet3d >= 1.1 stores file names only, under its ``data_prefix`` ``samples/<channel>/``.

    True unless there is no ``data_root`` or the first sample's LiDAR file lies directly in it
    (a folder of loose files, such as mmdet3d's demo).
    """
    if data_root is None:
        return False
    try:
        name = str(infos[0]["lidar_points"]["lidar_path"])
    except (IndexError, KeyError, TypeError):
        return True
    return not (name and (Path(data_root) / name).is_file())


def _listed(value: Any, where: str, field: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise DatasetError(f"{where}: field {field!r}: expected a list of samples, got {type(value).__name__}")
    return list(value)


def load_info_pkl(
    source: str | Path | Any,
    *,
    data_root: str | Path | None = None,
    classes: Sequence[str] | None = DETECTION_CLASSES,
    min_points: int | None = 1,
    image_size: tuple[int, int] | None = None,
    legacy_boxes: bool = False,
) -> list[SampleInfo]:
    """Every sample of an info pkl as :class:`SampleInfo` (the pkl's order; cameras in the pkl's order).

    Parameters
    ----------
    source : str, Path or the unpickled object
        The pkl (read with :func:`~depthlabels.data.info_pickle.unpickle_info`) or what it holds.
    data_root : str or Path, optional
        Joined in front of the stored image / LiDAR paths. For mmdet3d v2 pkls, which store
        file names only, a ``data_root`` with a ``samples/`` folder (a nuScenes dataroot) also
        gets mmdet3d's ``data_prefix``: ``samples/<channel>/<name>``.
    classes : sequence of str or None
        Detection names to keep (default: the 10 nuScenes classes); None keeps all boxes,
        including ignored labels (detection name '').
    min_points : int or None
        Keep boxes with ``num_lidar_pts + num_radar_pts >= min_points``; where the pkl has no
        counts, ``min_points >= 1`` keeps boxes whose ``valid_flag`` / ``bbox_3d_isvalid`` is
        true. None keeps all.
    image_size : (H, W), optional
        Image size for pkls that do not store one (mmdet3d v2). Default: the record's
        ``height`` / ``width``, else 900 x 1600 when the pkl says it is nuScenes (v2
        ``metainfo["dataset"]``, legacy ``metadata["version"]`` ``v1.0-*``).
    legacy_boxes : bool
        ``gt_boxes`` of a legacy pkl are mmdet3d 0.x boxes ``[x, y, z, w, l, h, -yaw - π/2]``.

    Raises
    ------
    DatasetError
        Unreadable / unsafe pkl, unknown layout, a missing field (named with the sample token),
        or a camera without a known image size.
    """
    return list(InfoPkl(source, data_root=data_root, classes=classes, min_points=min_points,
                        image_size=image_size, legacy_boxes=legacy_boxes))


class _MissingField(Exception):
    def __init__(self, token: str, field: str, detail: str = ""):
        super().__init__(field)
        self.token, self.field, self.detail = token, field, detail


def _get(mapping: Any, key: str, token: str, field: str | None = None) -> Any:
    try:
        return mapping[key]
    except (KeyError, TypeError, IndexError):
        raise _MissingField(token, field or key) from None


def _matrix(value: Any, shape: tuple[int, ...], token: str, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _MissingField(token, field, f"expected a {shape} matrix") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise _MissingField(token, field, f"expected a finite {shape} matrix, got shape {arr.shape}")
    return arr


def _label_names(meta: Mapping) -> tuple[str, ...]:
    cats = meta.get("categories")
    if isinstance(cats, Mapping):  # name -> label; ignored names map to -1 (update_infos_to_v2 adds them)
        labelled = {int(label): str(name) for name, label in cats.items() if int(label) >= 0}
        return tuple(labelled.get(i, "") for i in range(max(labelled, default=-1) + 1))
    for key in ("classes", "CLASSES"):
        if meta.get(key) is not None:
            return tuple(meta[key])
    return MMDET3D_CLASSES


def _boxes(value: Any, n: int, token: str, field: str) -> np.ndarray:
    """(n, 7+) float64 boxes of a pkl field; (0, 7) when there are none."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _MissingField(token, field, "expected (N, 7+) numbers") from None
    if n == 0 and arr.size == 0:
        return np.zeros((0, 7))
    if arr.ndim != 2 or arr.shape[0] != n or arr.shape[1] < 7:
        raise _MissingField(token, field, f"expected ({n}, 7+), got shape {arr.shape}")
    return arr


def _prefixed(name: str, channel: str, prefix: bool) -> str:
    """mmdet3d's ``data_prefix`` for a bare file name: ``samples/<channel>/<name>``."""
    return f"samples/{channel}/{name}" if prefix and name and "/" not in name else name


def _join(data_root: str | Path | None, path: str) -> str:
    return os.path.join(str(data_root), path) if data_root is not None and path else path


def _size(record: Mapping, image_size, token: str, channel: str) -> tuple[int, int]:
    if record.get("height") and record.get("width"):
        return int(record["height"]), int(record["width"])
    if image_size is not None:
        return int(image_size[0]), int(image_size[1])
    raise _MissingField(token, f"images.{channel}.height/width", "pass image_size=(H, W)")


def _micro(ts: Any) -> int:
    """Timestamps: µs ints stay, float seconds (mmdet3d v2) become µs."""
    if isinstance(ts, (int, np.integer)):
        return int(ts)
    value = float(ts)
    return int(round(value * 1e6)) if value < 1e11 else int(round(value))


# -- v2 ----------------------------------------------------------------------------------------------
def _from_v2(info, *, label_names, data_root, classes, min_points, image_size, prefix) -> SampleInfo:
    from ..geometry import intrinsics_4x4

    token = str(info.get("token", info.get("sample_idx", "?")))
    cams = []
    for channel, cam in _get(info, "images", token).items():
        if "cam2img" not in cam or "lidar2cam" not in cam:  # mmdet3d leaves absent cameras empty
            continue
        k = _matrix(cam["cam2img"], (3, 3), token, f"images.{channel}.cam2img")
        lidar2cam = _matrix(cam["lidar2cam"], (4, 4), token, f"images.{channel}.lidar2cam")
        height, width = _size(cam, image_size, token, channel)
        cams.append(CameraInfo(
            channel=channel, filename=_join(data_root, _prefixed(str(cam.get("img_path", "")), channel, prefix)),
            width=width, height=height,
            intrinsic=k, lidar2cam=lidar2cam, lidar2img=intrinsics_4x4(k) @ lidar2cam,
            token=str(cam.get("sample_data_token", "")), timestamp=_micro(cam.get("timestamp", 0)),
        ))
    points = _get(info, "lidar_points", token)
    lidar = LidarInfo(
        filename=_join(data_root, _prefixed(str(points.get("lidar_path", "")), "LIDAR_TOP", prefix)),
        lidar2ego=_matrix(_get(points, "lidar2ego", token, "lidar_points.lidar2ego"), (4, 4), token,
                          "lidar_points.lidar2ego"),
        ego2global=_matrix(_get(info, "ego2global", token), (4, 4), token, "ego2global"),
        timestamp=_micro(info.get("timestamp", 0)),
    )
    instances = info.get("instances", []) or []  # a test-split pkl has none
    n = len(instances)
    boxes = _boxes([_get(ins, "bbox_3d", token, f"instances[{i}].bbox_3d") for i, ins in enumerate(instances)],
                   n, token, "instances[].bbox_3d")
    labels = [int(ins.get("bbox_label_3d", ins.get("bbox_label", -1))) for ins in instances]
    detection = [label_names[lab] if 0 <= lab < len(label_names) else "" for lab in labels]
    has_points = n > 0 and all("num_lidar_pts" in ins for ins in instances)
    n_lidar = np.array([ins.get("num_lidar_pts", -1) for ins in instances], dtype=np.int64)
    n_radar = np.array([ins.get("num_radar_pts", 0) for ins in instances], dtype=np.int64)
    valid = np.array([bool(ins.get("bbox_3d_isvalid", True)) for ins in instances], dtype=bool)
    velocity = np.array([ins.get("velocity", (math.nan, math.nan)) for ins in instances],
                        dtype=np.float64).reshape(n, 2)
    keep = keep_boxes(detection, n_lidar + n_radar if has_points else None, valid, classes, min_points)
    from ..boxes import boxes_from_mmdet3d

    gt = GTBoxes.build(
        boxes_from_mmdet3d(boxes[keep]) if keep.any() else np.zeros((0, 7)),
        detection_name=[d for d, k in zip(detection, keep) if k],
        num_lidar_pts=n_lidar[keep], num_radar_pts=n_radar[keep],
        velocity=velocity[keep],
    )
    return SampleInfo(token=token, timestamp=_micro(info.get("timestamp", 0)), scene_name="",
                      cameras=tuple(cams), lidar=lidar, gt=gt)


# -- legacy ------------------------------------------------------------------------------------------
def _pose(info: Mapping, prefix: str, token: str) -> np.ndarray:
    from ..geometry import transform_matrix

    rot = _matrix(_get(info, f"{prefix}_rotation", token), (4,), token, f"{prefix}_rotation")
    if np.linalg.norm(rot) < 1e-6:
        raise _MissingField(token, f"{prefix}_rotation", "quaternion of zero norm")
    return transform_matrix(rot, _matrix(_get(info, f"{prefix}_translation", token), (3,), token,
                                         f"{prefix}_translation"))


def _from_legacy(info, *, data_root, classes, min_points, image_size, legacy_boxes) -> SampleInfo:
    from ..geometry import intrinsics_4x4

    token = str(info.get("token", "?"))
    cams = []
    for channel, cam in _get(info, "cams", token).items():
        k = _matrix(_get(cam, "cam_intrinsic", token, f"cams.{channel}.cam_intrinsic"), (3, 3), token,
                    f"cams.{channel}.cam_intrinsic")
        rot = _matrix(_get(cam, "sensor2lidar_rotation", token, f"cams.{channel}.sensor2lidar_rotation"),
                      (3, 3), token, f"cams.{channel}.sensor2lidar_rotation")
        trans = _matrix(_get(cam, "sensor2lidar_translation", token, f"cams.{channel}.sensor2lidar_translation"),
                        (3,), token, f"cams.{channel}.sensor2lidar_translation")
        if abs(np.linalg.det(rot)) < 1e-6:
            raise _MissingField(token, f"cams.{channel}.sensor2lidar_rotation", "singular matrix")
        # as mmdet3d's NuScenesDataset: a general inverse (the stored rotation need not be exactly orthonormal)
        lidar2cam = np.eye(4)
        lidar2cam[:3, :3] = np.linalg.inv(rot)
        lidar2cam[:3, 3] = -lidar2cam[:3, :3] @ trans
        height, width = _size(cam, image_size, token, channel)
        cams.append(CameraInfo(
            channel=channel, filename=_join(data_root, str(cam.get("data_path", ""))), width=width, height=height,
            intrinsic=k, lidar2cam=lidar2cam, lidar2img=intrinsics_4x4(k) @ lidar2cam,
            token=str(cam.get("sample_data_token", "")), timestamp=_micro(cam.get("timestamp", 0)),
        ))
    lidar = LidarInfo(filename=_join(data_root, str(info.get("lidar_path", ""))),
                      lidar2ego=_pose(info, "lidar2ego", token), ego2global=_pose(info, "ego2global", token),
                      timestamp=_micro(info.get("timestamp", 0)))
    names = [str(x) for x in info.get("gt_names", [])]  # a test-split pkl has no GT fields
    n = len(names)
    raw = _boxes(info.get("gt_boxes", np.zeros((0, 7))), n, token, "gt_boxes")
    boxes = raw[:, :7].copy()
    if legacy_boxes:  # mmdet3d 0.x: [x, y, z, w, l, h, -yaw - pi/2]
        boxes[:, 3:6] = raw[:, [4, 3, 5]]
        boxes[:, 6] = -raw[:, 6] - np.pi / 2
    detection = [CATEGORY_TO_DETECTION.get(x, x if x in DETECTION_CLASSES else "") for x in names]
    has_points = "num_lidar_pts" in info and "num_radar_pts" in info
    n_lidar = np.asarray(info.get("num_lidar_pts", np.full(n, -1)), dtype=np.int64).reshape(n)
    n_radar = np.asarray(info.get("num_radar_pts", np.zeros(n)), dtype=np.int64).reshape(n)
    valid = np.asarray(info.get("valid_flag", np.ones(n, dtype=bool)), dtype=bool).reshape(n)
    velocity = np.asarray(info.get("gt_velocity", np.full((n, 2), np.nan)), dtype=np.float64).reshape(n, 2)
    keep = keep_boxes(detection, n_lidar + n_radar if has_points else None, valid, classes, min_points)
    from ..boxes import boxes_from_mmdet3d

    gt = GTBoxes.build(
        boxes_from_mmdet3d(boxes[keep]) if keep.any() else np.zeros((0, 7)),
        category=[x for x, k in zip(names, keep) if k],
        detection_name=[d for d, k in zip(detection, keep) if k],
        num_lidar_pts=n_lidar[keep], num_radar_pts=n_radar[keep], velocity=velocity[keep],
    )
    return SampleInfo(token=token, timestamp=_micro(info.get("timestamp", 0)), scene_name="",
                      cameras=tuple(cams), lidar=lidar, gt=gt, scene_token=str(info.get("scene_token", "")))


# -- raw records (BEVDepth) ----------------------------------------------------------------------------
def _record(rec: Any, token: str, field: str) -> dict:
    if not isinstance(rec, Mapping):
        raise _MissingField(token, field)
    rot = _matrix(rec.get("rotation"), (4,), token, f"{field}.rotation")
    _matrix(rec.get("translation"), (3,), token, f"{field}.translation")
    if np.linalg.norm(rot) < 1e-6:
        raise _MissingField(token, f"{field}.rotation", "quaternion of zero norm")
    return dict(rec)


def _from_records(info, *, data_root, classes, min_points, image_size) -> SampleInfo:
    from ..boxes import boxes_from_annotations
    from ..geometry import lidar2cam_from_records, lidar2img_from_records, transform_matrix

    token = str(info.get("sample_token", "?"))
    lidar_info = _get(_get(info, "lidar_infos", token), "LIDAR_TOP", token, "lidar_infos.LIDAR_TOP")
    lidar_calib = _record(lidar_info.get("calibrated_sensor"), token, "lidar_infos.LIDAR_TOP.calibrated_sensor")
    lidar_pose = _record(lidar_info.get("ego_pose"), token, "lidar_infos.LIDAR_TOP.ego_pose")
    cams = []
    for channel, cam in _get(info, "cam_infos", token).items():
        calib = _record(cam.get("calibrated_sensor"), token, f"cam_infos.{channel}.calibrated_sensor")
        pose = _record(cam.get("ego_pose"), token, f"cam_infos.{channel}.ego_pose")
        k = _matrix(calib.get("camera_intrinsic"), (3, 3), token, f"cam_infos.{channel}.calibrated_sensor"
                                                                   ".camera_intrinsic")
        height, width = _size(cam, image_size, token, channel)
        cams.append(CameraInfo(
            channel=channel, filename=_join(data_root, str(cam.get("filename", ""))), width=width, height=height,
            intrinsic=k, lidar2cam=lidar2cam_from_records(lidar_calib, lidar_pose, calib, pose),
            lidar2img=lidar2img_from_records(lidar_calib, lidar_pose, calib, pose, k),
            token=str(cam.get("token", "")), timestamp=_micro(cam.get("timestamp", 0)),
        ))
    lidar2ego = transform_matrix(lidar_calib["rotation"], lidar_calib["translation"])
    ego2global = transform_matrix(lidar_pose["rotation"], lidar_pose["translation"])
    lidar = LidarInfo(filename=_join(data_root, str(lidar_info.get("filename", ""))), lidar2ego=lidar2ego,
                      ego2global=ego2global, timestamp=_micro(lidar_info.get("timestamp", 0)))
    anns = list(info.get("ann_infos", []) or [])
    for i, ann in enumerate(anns):
        for field, count in (("translation", 3), ("size", 3), ("rotation", 4)):
            _matrix(ann.get(field), (count,), token, f"ann_infos[{i}].{field}")
    category = [str(a.get("category_name", "")) for a in anns]
    detection = [CATEGORY_TO_DETECTION.get(c, "") for c in category]
    n_lidar = np.array([a.get("num_lidar_pts", -1) for a in anns], dtype=np.int64)
    n_radar = np.array([a.get("num_radar_pts", 0) for a in anns], dtype=np.int64)
    keep = keep_boxes(detection, n_lidar + n_radar, None, classes, min_points)
    kept = [a for a, k in zip(anns, keep) if k]
    n = len(kept)
    boxes = boxes_from_annotations(
        np.array([a["translation"] for a in kept], dtype=np.float64).reshape(n, 3),
        np.array([a["size"] for a in kept], dtype=np.float64).reshape(n, 3),
        np.array([a["rotation"] for a in kept], dtype=np.float64).reshape(n, 4),
        lidar_calib, lidar_pose,
    )
    velocity_global = np.array([a.get("velocity", (math.nan,) * 3) for a in kept], dtype=np.float64).reshape(n, 3)
    velocity = velocity_to_lidar(velocity_global, lidar2ego, ego2global)
    gt = GTBoxes.build(
        boxes,
        category=[c for c, k in zip(category, keep) if k],
        detection_name=[d for d, k in zip(detection, keep) if k],
        visibility=[str(a.get("visibility_token", "")) for a in kept],
        num_lidar_pts=n_lidar[keep], num_radar_pts=n_radar[keep],
        instance_token=[str(a.get("instance_token", "")) for a in kept],
        token=[str(a.get("token", "")) for a in kept],
        velocity=velocity, velocity_global=velocity_global,
    )
    return SampleInfo(token=token, timestamp=_micro(info.get("timestamp", 0)), scene_name="",
                      cameras=tuple(cams), lidar=lidar, gt=gt, scene_token=str(info.get("scene_token", "")))
