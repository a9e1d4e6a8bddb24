"""nuScenes tables → :class:`~depthlabels.data.info.SampleInfo`: cameras, LiDAR and ground truth.

``load_sample(tables, token)`` builds one sample; ``iter_samples(tables, split)`` walks a
split in scene / time order. Ground truth follows mmdet3d's nuScenes converter: boxes in the
reference LiDAR frame of the keyframe, velocities from ``box_velocity`` (global, then rotated
into the LiDAR frame with vz = 0), and by default only the 10 detection classes with at least
one LiDAR or radar point (mmdet3d's ``valid_flag``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..errors import DatasetError
from .categories import CATEGORY_TO_DETECTION, DETECTION_CLASSES
from .gt_rules import keep_boxes, velocity_to_lidar
from .info import CameraInfo, GTBoxes, LidarInfo, SampleInfo
from .nuscenes import NuScenesTables

__all__ = ["load_sample", "iter_samples"]


def iter_samples(
    tables: NuScenesTables,
    split: str | Path | Sequence[str] | None = None,
    *,
    classes: Sequence[str] | None = DETECTION_CLASSES,
    min_points: int | None = 1,
    cameras: Sequence[str] | None = None,
) -> Iterator[SampleInfo]:
    """Yield :func:`load_sample` for every sample of ``split`` (``tables.sample_tokens(split)`` order)."""
    for token in tables.sample_tokens(split):
        yield load_sample(tables, token, classes=classes, min_points=min_points, cameras=cameras)


def load_sample(
    tables: NuScenesTables,
    token: str,
    *,
    classes: Sequence[str] | None = DETECTION_CLASSES,
    min_points: int | None = 1,
    cameras: Sequence[str] | None = None,
) -> SampleInfo:
    """One keyframe as a :class:`SampleInfo`.

    Parameters
    ----------
    tables : NuScenesTables
    token : str
        Sample token.
    classes : sequence of str or None
        Detection names to keep (default: the 10 nuScenes detection classes); None keeps every
        annotation, including categories without a detection class.
    min_points : int or None
        Keep boxes with ``num_lidar_pts + num_radar_pts >= min_points`` (1 = mmdet3d's
        ``valid_flag``); None keeps all.
    cameras : sequence of str or None
        Camera channels to include, in this order; each must have a keyframe in the sample.
        Default: every camera of ``tables.channels()`` that has a keyframe in the sample.

    Raises
    ------
    DatasetError
        Unknown sample, a requested camera without keyframe, a sample without a keyframe of the
        reference LiDAR, or an annotation with a non-finite box or several attributes.
    """
    sample = tables.record("sample", token)
    scene = tables.record("scene", sample.scene_token)
    lidar_sd = tables.keyframe(token, tables.lidar_channel)
    lidar_calib = tables.get("calibrated_sensor", lidar_sd.calibrated_sensor_token)
    lidar_pose = tables.get("ego_pose", lidar_sd.ego_pose_token)

    from ..geometry import camera_matrices_from_records, transform_matrix

    if cameras is None:
        have = tables.keyframe_records(token)
        cameras = [c for c in tables.channels() if c in have]
    cams = []
    for channel in cameras:
        sd = tables.keyframe(token, channel)
        if sd.sensor_modality != "camera":
            raise DatasetError(f"{tables.table_path('sensor')}: channel {channel!r} is a {sd.sensor_modality}, "
                               "not a camera")
        calib = tables.get("calibrated_sensor", sd.calibrated_sensor_token)
        pose = tables.get("ego_pose", sd.ego_pose_token)
        lidar2cam, lidar2img = camera_matrices_from_records(lidar_calib, lidar_pose, calib, pose)
        cams.append(CameraInfo(
            channel=channel,
            filename=str(tables.dataroot / sd.filename),
            width=int(sd.width),
            height=int(sd.height),
            intrinsic=np.asarray(calib["camera_intrinsic"], dtype=np.float64),
            lidar2cam=lidar2cam,
            lidar2img=lidar2img,
            token=sd.token,
            timestamp=sd.timestamp,
        ))
    lidar2ego = transform_matrix(lidar_calib["rotation"], lidar_calib["translation"])
    ego2global = transform_matrix(lidar_pose["rotation"], lidar_pose["translation"])
    lidar = LidarInfo(
        filename=str(tables.dataroot / lidar_sd.filename),
        lidar2ego=lidar2ego,
        ego2global=ego2global,
        token=lidar_sd.token,
        timestamp=lidar_sd.timestamp,
        channel=tables.lidar_channel,
    )
    gt = _ground_truth(tables, token, lidar_calib, lidar_pose, lidar2ego, ego2global, classes, min_points)
    return SampleInfo(
        token=token,
        timestamp=sample.timestamp,
        scene_name=scene.name,
        cameras=tuple(cams),
        lidar=lidar,
        gt=gt,
        scene_token=scene.token,
    )


def _ground_truth(tables, token, lidar_calib, lidar_pose, lidar2ego, ego2global, classes, min_points) -> GTBoxes:
    from ..boxes import boxes_from_annotations

    anns = tables.annotation_records(token)
    path = tables.table_path("sample_annotation")
    category, attribute = [], []
    for ann in anns:
        _check_annotation(path, ann)
        category.append(tables.record("category", tables.record("instance", ann.instance_token).category_token).name)
        if len(ann.attribute_tokens) > 1:
            raise DatasetError(f"{path}: record {ann.token!r}: field 'attribute_tokens': "
                               f"{len(ann.attribute_tokens)} attributes, at most one is allowed")
        attribute.append(tables.record("attribute", ann.attribute_tokens[0]).name if ann.attribute_tokens else "")
    detection = [CATEGORY_TO_DETECTION.get(c, "") for c in category]
    points = np.array([a.num_lidar_pts + a.num_radar_pts for a in anns], dtype=np.int64)
    idx = np.flatnonzero(keep_boxes(detection, points, None, classes, min_points))
    anns = [anns[i] for i in idx]
    n = len(anns)
    translation = np.array([a.translation for a in anns], dtype=np.float64).reshape(n, 3)
    size = np.array([a.size for a in anns], dtype=np.float64).reshape(n, 3)
    rotation = np.array([a.rotation for a in anns], dtype=np.float64).reshape(n, 4)
    boxes = boxes_from_annotations(translation, size, rotation, lidar_calib, lidar_pose)
    velocity_global = tables.annotation_velocities(anns)
    velocity = velocity_to_lidar(velocity_global, lidar2ego, ego2global)
    return GTBoxes.build(
        boxes,
        category=[category[i] for i in idx],
        detection_name=[detection[i] for i in idx],
        attribute=[attribute[i] for i in idx],
        visibility=[a.visibility_token for a in anns],
        num_lidar_pts=[a.num_lidar_pts for a in anns],
        num_radar_pts=[a.num_radar_pts for a in anns],
        instance_token=[a.instance_token for a in anns],
        token=[a.token for a in anns],
        velocity=velocity,
        velocity_global=velocity_global,
    )


def _check_annotation(path: Path, ann) -> None:
    for field, count in (("translation", 3), ("size", 3), ("rotation", 4)):
        values = getattr(ann, field)
        if len(values) != count or not all(map(math.isfinite, values)):
            raise DatasetError(f"{path}: record {ann.token!r}: field {field!r}: expected {count} finite numbers, "
                               f"got {values!r}")
    if math.sqrt(sum(q * q for q in ann.rotation)) < 1e-6:
        raise DatasetError(f"{path}: record {ann.token!r}: field 'rotation': quaternion of zero norm")
