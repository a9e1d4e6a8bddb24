"""Ground truth for the evaluation from nuScenes tables.

It is what the devkit's ``load_gt`` + ``add_center_dist`` + the bike-rack part of
``filter_eval_boxes`` read: per sample (in the split), the annotations of the ten detection
classes in annotation order (category mapping, the single attribute, velocity by
``box_velocity``, ``num_pts = num_lidar_pts + num_radar_pts``), the translation of the
LIDAR_TOP keyframe's ego pose, and the sample's ``static_object.bicycle_rack`` boxes; plus,
for the ray analysis and the convention check, the LiDAR → global transform and the cameras'
optical centres. The annotations are read from the reader's columns
(:meth:`~depthlabels.data.NuScenesTables.annotation_columns`), never as records; the
table-free file that stores the result is :mod:`.gt_json`.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..data.categories import ATTRIBUTE_NAMES, CATEGORY_TO_DETECTION, DETECTION_CLASSES
from ..data.gt_rules import box_velocities
from ..data.nuscenes import record_error
from ..errors import DatasetError
from ._bulk import gc_paused
from .config import BIKE_RACK_CATEGORY
from .containers import EvalBoxes, GroundTruth
from .oddities import EvalInputWarning

__all__ = ["gt_from_tables", "load_gt"]

#: Category code of an annotation: its detection class index, or one of these.
_OTHER, _RACK = -1, -2


def _rigid(records: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    """(R (N, 3, 3), t (N, 3)) of pose / calibration records (rotation normalised, as pyquaternion)."""
    from ..geometry import quaternion_to_rotation

    if not records:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    q = np.array([r.rotation for r in records], dtype=np.float64).reshape(-1, 4)
    t = np.array([r.translation for r in records], dtype=np.float64).reshape(-1, 3)
    return quaternion_to_rotation(q), t


def gt_from_tables(tables, split: str | Path | Sequence[str] | None = None, *,
                   cameras: bool = True, strict: bool = False) -> GroundTruth:
    """Ground truth of a split from a :class:`depthlabels.data.NuScenesTables`.

    Parameters
    ----------
    tables : NuScenesTables
        The loaded tables (``sample_annotation`` among them).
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
        ``sample_annotation`` not loaded; an evaluated annotation with more than one attribute
        (the devkit refuses it too), a box field of the wrong length, a non-finite centre, a
        size <= 0 or a zero quaternion (file, token, field); a sample without a LiDAR keyframe.
    """
    with gc_paused():
        return _gt_from_tables(tables, split, cameras, strict)


def _warn_absent(line: str) -> None:
    warnings.warn(line, EvalInputWarning, stacklevel=4)


def _category_codes(tables) -> np.ndarray:
    """(I,) int64 category code of each ``instance`` record (row order): class index, _OTHER or _RACK."""
    label = {name: i for i, name in enumerate(DETECTION_CLASSES)}
    code = {c.token: (label[CATEGORY_TO_DETECTION[c.name]] if c.name in CATEGORY_TO_DETECTION
                      else _RACK if c.name == BIKE_RACK_CATEGORY else _OTHER)
            for c in tables.records("category")}
    instances = tables.records("instance")
    return np.fromiter((code[i.category_token] for i in instances), dtype=np.int64, count=len(instances))


def _attribute_codes(tables) -> np.ndarray:
    """(A + 1,) int64: index in ATTRIBUTE_NAMES of each ``attribute`` record (row order; -1: not an
    evaluation attribute), then -1 (for the row -1: no attribute)."""
    index = {name: i for i, name in enumerate(ATTRIBUTE_NAMES)}
    return np.array([index.get(a.name, -1) for a in tables.records("attribute")] + [-1], dtype=np.int64)


def _gt_from_tables(tables, split, cameras: bool, strict: bool) -> GroundTruth:
    tokens = tables.sample_tokens(split, strict=strict, warn=_warn_absent)
    n_samples = len(tokens)
    ann_path = tables.table_path("sample_annotation")

    # -- annotations: all of them (velocities link across samples), then those of the split --------
    columns = tables.annotation_columns()
    rows_of = tables.rows("sample")
    split_of_sample = np.full(len(rows_of), -1, dtype=np.int64)
    split_of_sample[np.fromiter(map(rows_of.__getitem__, tokens), dtype=np.int64, count=n_samples)] = \
        np.arange(n_samples)
    sample_records = tables.records("sample")
    sample_stamp = np.array([s.timestamp for s in sample_records]).reshape(-1)  # (int µs; float for Lyft)
    ann_sample = columns.sample.astype(np.int64)
    sample = split_of_sample[ann_sample]
    code = _category_codes(tables)[columns.instance]
    in_split = sample >= 0
    rows = np.flatnonzero(in_split & (code >= 0))
    rows = rows[np.argsort(sample[rows], kind="stable")]  # by sample, annotation order kept
    racks = np.flatnonzero(in_split & (code == _RACK))
    racks = racks[np.argsort(sample[racks], kind="stable")]
    prev, nxt = columns.prev.astype(np.int64), columns.next.astype(np.int64)
    _check_irregular(columns, ann_path, rows, racks, prev, nxt)
    translation = columns.translation
    _check_boxes(ann_path, columns, rows, translation, columns.size, columns.rotation)
    velocity = np.ascontiguousarray(box_velocities(prev, nxt, sample_stamp[ann_sample], translation)[rows, :2])
    n = rows.size
    attribute = _attribute_codes(tables)[columns.attribute[rows]]
    boxes = EvalBoxes(
        sample_tokens=tuple(tokens),
        sample=sample[rows],
        translation=translation[rows],
        size=columns.size[rows].reshape(n, 3),
        rotation=columns.rotation[rows].reshape(n, 4),
        velocity=velocity,
        label=code[rows].astype(np.int16),
        attribute=attribute.astype(np.int8),
        score=np.full(n, -1.0),
        num_pts=columns.num_lidar_pts[rows] + columns.num_radar_pts[rows],
    )
    rack_size = columns.size[racks].reshape(racks.size, 3)
    rack_rotation = columns.rotation[racks].reshape(racks.size, 4)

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


def _check_irregular(columns, path: Path, rows: np.ndarray, racks: np.ndarray, prev: np.ndarray,
                     nxt: np.ndarray) -> None:
    """What the columns could not hold, where the evaluation reads it: more than one attribute of
    an evaluated annotation (the devkit refuses it), a box field of another length in an evaluated
    annotation, a rack, or a neighbour whose centre gives an evaluated velocity (the devkit's box
    or velocity arithmetic fails on it)."""
    def first_read(irregular: np.ndarray, read: np.ndarray) -> int | None:
        if not irregular.size:
            return None
        hit = irregular[np.isin(irregular, read)]
        return int(hit[0]) if hit.size else None

    several = first_read(columns.irregular("attribute_tokens"), rows)
    if several is not None:
        record = columns.record(several)
        raise record_error(path, record.token, "attribute_tokens",
                           f"{len(record.attribute_tokens)} attributes, the evaluation allows at most one")
    linked = np.concatenate([prev[rows], nxt[rows]])
    read = {"translation": np.concatenate([rows, racks, linked[linked >= 0]]),
            "size": np.concatenate([rows, racks]), "rotation": np.concatenate([rows, racks])}
    width = {"translation": 3, "size": 3, "rotation": 4}
    for field, used in read.items():
        bad = first_read(columns.irregular(field), used)
        if bad is not None:
            record = columns.record(bad)
            raise record_error(path, record.token, field,
                               f"expected an array of length {width[field]}, got {getattr(record, field)!r}")


def _check_boxes(path: Path, columns, rows: np.ndarray, translation: np.ndarray, size: np.ndarray,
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
            token = columns.record(int(rows[idx[0]])).token
            raise DatasetError(f"{path}: record {token!r}: field {field!r}: {why} "
                               f"({idx.size} such evaluated annotation(s))")


def load_gt(dataroot: str | Path, version: str | None, split: str | Path | Sequence[str] | None, *,
            cameras: bool = True, strict: bool = False) -> GroundTruth:
    """Load the tables of ``DATAROOT/VERSION`` and return the ground truth of ``split``.

    The tables are loaded (and validated) by :class:`~depthlabels.data.NuScenesTables`, which
    holds ``sample_annotation`` as columns (no per-annotation Python object outlives its
    chunk of the file). ``version`` None: the one table folder under ``dataroot``; ``strict``:
    see :func:`gt_from_tables`.
    """
    from ..data.nuscenes import NuScenesTables

    with gc_paused():
        tables = NuScenesTables(dataroot, version)
        return gt_from_tables(tables, split, cameras=cameras, strict=strict)
