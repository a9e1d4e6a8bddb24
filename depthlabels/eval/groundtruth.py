"""Ground truth for the evaluation from nuScenes tables.

It is what the devkit's ``load_gt`` + ``add_center_dist`` + the bike-rack part of
``filter_eval_boxes`` read: per sample (in the split), the annotations of the ten detection
classes in annotation order (category mapping, the single attribute, velocity by
``box_velocity``, ``num_pts = num_lidar_pts + num_radar_pts``), the translation of the
LIDAR_TOP keyframe's ego pose, and the sample's ``static_object.bicycle_rack`` boxes; plus,
for the ray analysis and the convention check, the LiDAR → global transform and the cameras'
optical centres. The annotations are decoded column-wise (:mod:`.annotation_columns`); the
table-free file that stores the result is :mod:`.gt_json`.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..data.nuscenes import TABLE_NAMES
from ..errors import DatasetError
from ._bulk import gc_paused
from .oddities import EvalInputWarning
from .annotation_columns import RACK, Annotation, AnnotationColumns, velocities
from .containers import EvalBoxes, GroundTruth

__all__ = ["gt_from_tables", "load_gt", "EVAL_TABLES"]


def _rigid(records: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    """(R (N, 3, 3), t (N, 3)) of pose / calibration records (rotation normalised, as pyquaternion)."""
    from ..geometry import quaternion_to_rotation

    if not records:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    q = np.array([r.rotation for r in records], dtype=np.float64).reshape(-1, 4)
    t = np.array([r.translation for r in records], dtype=np.float64).reshape(-1, 3)
    return quaternion_to_rotation(q), t



#: What the evaluation loads through the reader: every table but ``sample_annotation``, which
#: it decodes itself, column-wise (:class:`~.annotation_columns.AnnotationColumns`).
EVAL_TABLES = tuple(name for name in TABLE_NAMES if name != "sample_annotation")


def gt_from_tables(tables, split: str | Path | Sequence[str] | None = None, *,
                   cameras: bool = True, strict: bool = False) -> GroundTruth:
    """Ground truth of a split from a :class:`depthlabels.data.NuScenesTables`.

    Parameters
    ----------
    tables : NuScenesTables
        The loaded tables. When loaded without ``sample_annotation`` (``tables=EVAL_TABLES``,
        as :func:`load_gt` does), that table is decoded here, column-wise, from
        ``tables.table_path("sample_annotation")``.
    split : str, Path, sequence of str or None
        What ``tables.sample_tokens`` accepts (a split name, a split file, tokens); None = all.
    cameras : bool
        Also record each camera's optical centre (for the ray analysis).
    strict : bool
        Split scenes absent from the tables are an error; without it, one
        :class:`~depthlabels.eval.oddities.EvalInputWarning` names them and the present scenes
        are evaluated (as the devkit does).

    Raises
    ------
    DatasetError
        An annotation with more than one attribute (the devkit refuses it too), or a sample
        without a LiDAR keyframe; when decoding ``sample_annotation`` here, a malformed
        record or a dangling sample / instance / attribute reference (file, token, field).
    """
    with gc_paused():
        return _gt_from_tables(tables, split, cameras, strict)


def _warn_absent(line: str) -> None:
    warnings.warn(line, EvalInputWarning, stacklevel=4)


def _gt_from_tables(tables, split, cameras: bool, strict: bool) -> GroundTruth:
    tokens = tables.sample_tokens(split, strict=strict, warn=_warn_absent)
    n_samples = len(tokens)
    ann_path = tables.table_path("sample_annotation")

    # -- annotations: all of them (velocities link across samples), then those of the split --------
    columns = AnnotationColumns(tables, ann_path)
    if "sample_annotation" in tables.loaded_tables():
        columns.add(list(tables.records("sample_annotation")), fixed_width=False)
    else:
        for chunk in tables.decode_chunks("sample_annotation", Annotation, chunk=4096):
            columns.add(chunk, fixed_width=True)
    ann_tokens = columns.tokens
    cols = columns.finish()
    del columns
    s_index = {t: i for i, t in enumerate(tokens)}
    sample_records = list(tables.records("sample"))
    split_of_sample = np.fromiter((s_index.get(s.token, -1) for s in sample_records), dtype=np.int64,
                                  count=len(sample_records))
    sample_stamp = np.array([s.timestamp for s in sample_records], dtype=np.int64).reshape(-1)
    del sample_records
    translation = cols["translation"]
    code = cols["code"]
    sample = split_of_sample[cols["sample"]]
    det_label = np.where(code >= 0, code, -1)
    in_split = sample >= 0
    rows = np.flatnonzero(in_split & (det_label >= 0))
    rows = rows[np.argsort(sample[rows], kind="stable")]  # by sample, annotation order kept
    many = np.flatnonzero(cols["n_attributes"][rows] > 1)
    if many.size:
        i = rows[many[0]]
        raise DatasetError(f"{ann_path}: record {ann_tokens[i]!r}: field 'attribute_tokens': "
                           f"{cols['n_attributes'][i]} attributes, the evaluation allows at most one")
    _check_boxes(ann_path, ann_tokens, rows, translation, cols["size"], cols["rotation"])
    velocity = (velocities(cols["prev"], cols["next"], sample_stamp[cols["sample"]], translation)[rows]
                if translation.size else np.zeros((0, 2)))
    n = rows.size
    boxes = EvalBoxes(
        sample_tokens=tuple(tokens),
        sample=sample[rows],
        translation=translation[rows],
        size=cols["size"][rows].reshape(n, 3),
        rotation=cols["rotation"][rows].reshape(n, 4),
        velocity=np.ascontiguousarray(velocity),
        label=det_label[rows].astype(np.int16),
        attribute=cols["attribute"][rows].astype(np.int8),
        score=np.full(n, -1.0),
        num_pts=cols["num_pts"][rows],
    )
    racks = np.flatnonzero(in_split & (code == RACK))
    racks = racks[np.argsort(sample[racks], kind="stable")]
    rack_size = cols["size"][racks].reshape(racks.size, 3)
    rack_rotation = cols["rotation"][racks].reshape(racks.size, 4)
    del ann_tokens

    # -- sensors: the keyframe of each channel per sample (the last one wins, as in the devkit) ---------
    calibs = {r.token: r for r in tables.records("calibrated_sensor")}
    poses = {r.token: r for r in tables.records("ego_pose")}
    keyframes = [tables.keyframe_records(t) for t in tokens]  # channel -> record, the last one wins
    lidar = tables.lidar_channel
    missing = [tokens[s] for s in range(n_samples) if lidar not in keyframes[s]]
    if missing:
        raise DatasetError(f"{tables.table_path('sample_data')}: sample {missing[0]!r} has no {lidar} keyframe")
    lidar_sd = [kf[lidar] for kf in keyframes]
    pose_rot, pose_t = _rigid([poses[sd.ego_pose_token] for sd in lidar_sd])
    cal_rot, cal_t = _rigid([calibs[sd.calibrated_sensor_token] for sd in lidar_sd])
    lidar2global = np.zeros((n_samples, 4, 4))
    lidar2global[:, :3, :3] = pose_rot @ cal_rot
    lidar2global[:, :3, 3] = np.einsum("nij,nj->ni", pose_rot, cal_t) + pose_t
    lidar2global[:, 3, 3] = 1.0
    cam_sample = cam_centre = None
    if cameras:
        channels = tables.channels()
        cams = [(s, kf[ch]) for s, kf in enumerate(keyframes) for ch in channels if ch in kf]
        rot, t = _rigid([poses[sd.ego_pose_token] for _, sd in cams])
        c_t = np.array([calibs[sd.calibrated_sensor_token].translation for _, sd in cams],
                       dtype=np.float64).reshape(-1, 3)
        cam_sample = np.array([s for s, _ in cams], dtype=np.int64)
        cam_centre = np.einsum("nij,nj->ni", rot, c_t) + t if cams else np.zeros((0, 3))
    return GroundTruth(
        boxes=boxes,
        ego_translation=pose_t,
        rack_sample=sample[racks],
        rack_translation=translation[racks],
        rack_size=rack_size,
        rack_rotation=rack_rotation,
        lidar2global=lidar2global,
        camera_sample=cam_sample,
        camera_centre=cam_centre,
        source={"dataroot": str(tables.dataroot), "version": tables.version,
                "split": None if split is None else str(split) if isinstance(split, (str, Path)) else "custom"},
    )


def _check_boxes(path: Path, tokens: list[str], rows: np.ndarray, translation: np.ndarray, size: np.ndarray,
                 rotation: np.ndarray) -> None:
    """The evaluated annotations' boxes are what the evaluation (and a GT JSON file) can hold:
    finite centres (the devkit asserts "not NaN"), positive sizes (it asserts them for matched
    boxes: refused always), finite non-zero quaternions."""
    checks = (
        ("translation", ~np.isfinite(translation[rows]).all(axis=1), "not finite (the devkit refuses NaN)"),
        ("size", ~(np.isfinite(size[rows]) & (size[rows] > 0)).all(axis=1), "not positive and finite"),
        ("rotation", ~(np.isfinite(rotation[rows]).all(axis=1) & (np.abs(rotation[rows]).sum(axis=1) > 0)),
         "not a finite non-zero quaternion"),
    )
    for field, bad, why in checks:
        idx = np.flatnonzero(bad)
        if idx.size:
            raise DatasetError(f"{path}: record {tokens[rows[idx[0]]]!r}: field {field!r}: {why} "
                               f"({idx.size} such evaluated annotation(s))")


def load_gt(dataroot: str | Path, version: str | None, split: str | Path | Sequence[str] | None, *,
            cameras: bool = True, strict: bool = False) -> GroundTruth:
    """Load the tables of ``DATAROOT/VERSION`` and return the ground truth of ``split``.

    The tables other than ``sample_annotation`` are loaded (and validated) by
    :class:`~depthlabels.data.NuScenesTables`; ``sample_annotation`` is decoded chunk by chunk
    straight into columns, so no per-annotation Python object outlives its chunk. ``version``
    None: the one table folder under ``dataroot``; ``strict``: see :func:`gt_from_tables`.
    """
    from ..data.nuscenes import NuScenesTables

    with gc_paused():
        tables = NuScenesTables(dataroot, version, tables=EVAL_TABLES)
        return gt_from_tables(tables, split, cameras=cameras, strict=strict)
