"""Ground truth for the evaluation: from nuScenes tables, or from a table-free GT JSON file.

From the tables it is what the devkit's ``load_gt`` + ``add_center_dist`` + the bike-rack
part of ``filter_eval_boxes`` read: per sample (in the split), the annotations of the ten
detection classes in annotation order (category mapping, the single attribute, velocity by
``box_velocity``, ``num_pts = num_lidar_pts + num_radar_pts``), the translation of the
LIDAR_TOP keyframe's ego pose, and the sample's ``static_object.bicycle_rack`` boxes; plus,
for the ray analysis and the convention check, the LiDAR → global transform and the cameras'
optical centres.

The GT JSON file (``depthlabels gt`` writes it; any dataset can produce it) is::

    {"format": "depthlabels-gt", "format_version": 1, "source": {...},
     "samples": [{"token": str, "ego_translation": [x, y, z],
                  "lidar2global": 4x4 (optional), "cameras": [[x, y, z], ...] (optional),
                  "boxes": [{"translation": [3], "size": [w, l, h], "rotation": [w, x, y, z],
                             "velocity": [vx, vy] (null = unknown), "num_pts": int,
                             "detection_name": str, "attribute_name": str}, ...],
                  "bike_racks": [{"translation": [3], "size": [3], "rotation": [4]}, ...]}, ...]}

in the global frame, metres, m/s.
"""

from __future__ import annotations

import json
import math
import re
from itertools import chain, repeat
from operator import attrgetter
from pathlib import Path
from typing import Any, Sequence, Union

import msgspec
import numpy as np

from ..data._tables import TABLE_NAMES, decode_chunks, record_error
from ..data.gt_rules import box_velocities
from ..errors import DatasetError
from .config import ATTRIBUTE_NAMES, BIKE_RACK_CATEGORY, CATEGORY_TO_DETECTION, DETECTION_NAMES
from .data import EvalBoxes, GroundTruth, gc_paused
from .loaders import stack_rows

__all__ = ["gt_from_tables", "load_gt", "read_gt_json", "write_gt_json", "GT_FORMAT"]

GT_FORMAT = "depthlabels-gt"
GT_FORMAT_VERSION = 1

_LABEL = {name: i for i, name in enumerate(DETECTION_NAMES)}
_ATTR = {name: i for i, name in enumerate(ATTRIBUTE_NAMES)}


def _rigid(records: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    """(R (N, 3, 3), t (N, 3)) of pose / calibration records (rotation normalised, as pyquaternion)."""
    from ..geometry import quaternion_to_rotation

    if not records:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    q = np.array([r.rotation for r in records], dtype=np.float64).reshape(-1, 4)
    t = np.array([r.translation for r in records], dtype=np.float64).reshape(-1, 3)
    return quaternion_to_rotation(q), t


class _Annotation(msgspec.Struct, gc=False):
    """The fields of a ``sample_annotation`` record the evaluation reads (the table's own names)."""

    token: str
    sample_token: str
    instance_token: str
    translation: tuple[float, float, float]
    size: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    attribute_tokens: tuple[str, ...] = ()
    prev: str = ""
    next: str = ""
    num_lidar_pts: int = 0
    num_radar_pts: int = 0


_POINTS = attrgetter("num_lidar_pts", "num_radar_pts")

#: Category code of an annotation: its detection class index, or one of these.
_OTHER, _RACK = -1, -2


class _AnnotationColumns:
    """``sample_annotation`` as columns, built chunk by chunk (no per-record object survives).

    ``tokens`` is the list of record tokens (for messages), ``row`` maps a token to its row.
    The columns are lists of per-chunk arrays until :meth:`finish`: ``prev`` / ``next`` (row
    of the linked annotation; -1 none or absent from the table), ``sample`` (row in
    ``tables.records("sample")``), ``code`` (detection class index, ``_OTHER`` or ``_RACK``),
    ``attribute`` (code of the first attribute, -1 none / not an evaluation attribute),
    ``n_attributes`` (0 when at most one), ``translation`` (N, 3) global m, ``size`` (N, 3)
    wlh m, ``rotation`` (N, 4) wxyz, ``num_pts`` = lidar + radar points; all int64 / float64.
    """

    _ARRAYS = ("prev", "next", "sample", "code", "attribute", "n_attributes", "translation", "size", "rotation",
               "num_pts")

    def __init__(self, tables, path: Path) -> None:
        self.path = path
        self.sample_row = {s.token: i for i, s in enumerate(tables.records("sample"))}
        category_code = {c.token: (_LABEL[CATEGORY_TO_DETECTION[c.name]] if c.name in CATEGORY_TO_DETECTION
                                   else _RACK if c.name == BIKE_RACK_CATEGORY else _OTHER)
                         for c in tables.records("category")}
        self.instance_code = {i.token: category_code[i.category_token] for i in tables.records("instance")}
        self.attribute_code = {a.token: _ATTR.get(a.name, -1) for a in tables.records("attribute")}
        self.attribute_tuple_code = {(token,): c for token, c in self.attribute_code.items()}
        self.attribute_tuple_code[()] = -1
        self.fixed_width = False
        self.tokens: list[str] = []
        self.row: dict[str, int] = {"": -1}  # token -> row; an empty link is none
        self.unique = True
        self.pending: list[tuple[str, int, str]] = []  # (column, row, token) of links ahead of their target
        self.parts: dict[str, list[np.ndarray]] = {name: [] for name in self._ARRAYS}

    def _lookup(self, records, field: str, index: dict, target: str) -> np.ndarray:
        try:
            return np.fromiter(map(index.__getitem__, map(attrgetter(field), records)), dtype=np.int64,
                               count=len(records))
        except KeyError:
            bad = next(r for r in records if getattr(r, field) not in index)
            raise record_error(self.path, bad.token, field, f"points to {target} {getattr(bad, field)!r}, which "
                               f"is not in {target}.json") from None

    def _floats(self, records, field: str, width: int) -> np.ndarray:
        values = list(map(attrgetter(field), records))
        n = len(values)
        if self.fixed_width or sum(map(len, values)) == n * width:
            flat = np.fromiter(chain.from_iterable(values), dtype=np.float64, count=n * width)
            if self.fixed_width or all(len(v) == width for v in values):
                return flat.reshape(n, width)
        bad = next(r for r in records if len(getattr(r, field)) != width)
        raise record_error(self.path, bad.token, field, f"expected {width} numbers, got {getattr(bad, field)!r}")

    def add(self, records: list, fixed_width: bool) -> None:
        """Append a chunk of records (``_Annotation`` or the reader's ``SampleAnnotation`` Structs).

        ``fixed_width``: the decoder already checked the lengths of the box fields (``_Annotation``).
        """
        self.fixed_width = fixed_width
        n = len(records)
        first = len(self.tokens)
        self.tokens.extend(map(attrgetter("token"), records))
        row = self.row
        row.update(zip(self.tokens[first:], range(first, first + n)))
        if len(row) != first + n + 1 or row[""] != -1:  # a duplicate (or an empty token): checked in finish
            self.unique = False
            row[""] = -1
        parts = self.parts
        for column in ("prev", "next"):  # -2: not (yet) a known token, resolved in finish
            links = np.fromiter(map(row.get, map(attrgetter(column), records), repeat(-2)), dtype=np.int64, count=n)
            for i in np.flatnonzero(links == -2).tolist():
                self.pending.append((column, first + i, getattr(records[i], column)))
            parts[column].append(links)
        parts["sample"].append(self._lookup(records, "sample_token", self.sample_row, "sample"))
        parts["code"].append(self._lookup(records, "instance_token", self.instance_code, "instance"))
        attrs = list(map(attrgetter("attribute_tokens"), records))
        codes = self.attribute_code
        try:
            try:  # keyed by the whole tuple: () and the one-attribute tuples
                code = np.fromiter(map(self.attribute_tuple_code.__getitem__, attrs), dtype=np.int64, count=n)
                count = np.zeros(n, dtype=np.int64)  # (at most one each)
            except KeyError:  # several attributes (refused later if evaluated), or an unknown token
                code = np.fromiter((codes[a[0]] if a else -1 for a in attrs), dtype=np.int64, count=n)
                count = np.fromiter(map(len, attrs), dtype=np.int64, count=n)
                for a in attrs:
                    for tok in a[1:]:
                        codes[tok]
            parts["attribute"].append(code)
            parts["n_attributes"].append(count)
        except KeyError:
            bad = next(r for r in records if any(t not in codes for t in r.attribute_tokens))
            tok = next(t for t in bad.attribute_tokens if t not in codes)
            raise record_error(self.path, bad.token, "attribute_tokens",
                               f"points to attribute {tok!r}, which is not in attribute.json") from None
        parts["translation"].append(self._floats(records, "translation", 3))
        parts["size"].append(self._floats(records, "size", 3))
        parts["rotation"].append(self._floats(records, "rotation", 4))
        points = np.fromiter(chain.from_iterable(map(_POINTS, records)), dtype=np.int64, count=2 * n)
        parts["num_pts"].append(points[0::2] + points[1::2])

    def finish(self) -> dict[str, np.ndarray]:
        """The columns as arrays, plus ``prev`` / ``next`` rows (-1: none or absent from the table)."""
        widths = {"translation": 3, "size": 3, "rotation": 4}
        cols = {name: (np.concatenate(chunks) if chunks else
                       np.zeros((0, widths[name]) if name in widths else 0, dtype=np.float64 if name in widths
                                else np.int64))
                for name, chunks in self.parts.items()}
        if not self.unique:
            seen: set[str] = set()
            for token in self.tokens:
                if token in seen:
                    raise record_error(self.path, token, "token", "duplicate token")
                seen.add(token)
            # an empty token (no duplicate): rows by first... as dict(zip(...)) builds them
            self.row = dict(zip(self.tokens, range(len(self.tokens))))
            self.row[""] = -1
        for column, i, token in self.pending:  # links to later rows, or absent from the table (-1)
            cols[column][i] = self.row.get(token, -1)
        self.pending = []
        return cols


#: What the evaluation loads through the reader: every table but ``sample_annotation``, which
#: it decodes itself, column-wise (:class:`_AnnotationColumns`).
EVAL_TABLES = tuple(name for name in TABLE_NAMES if name != "sample_annotation")


def gt_from_tables(tables, split: str | Path | Sequence[str] | None = None, *,
                   cameras: bool = True) -> GroundTruth:
    """Ground truth of a split from a :class:`depthlabels.data.NuScenesTables`.

    Parameters
    ----------
    tables : NuScenesTables
        The loaded tables. When loaded without ``sample_annotation`` (``tables=EVAL_TABLES``,
        as :func:`load_gt` does), that table is decoded here, column-wise, from
        ``tables.table_root``.
    split : str, Path, sequence of str or None
        What ``tables.sample_tokens`` accepts (a split name, a split file, tokens); None = all.
    cameras : bool
        Also record each camera's optical centre (for the ray analysis).

    Raises
    ------
    DatasetError
        An annotation with more than one attribute (the devkit refuses it too), or a sample
        without a LiDAR keyframe; when decoding ``sample_annotation`` here, a malformed
        record or a dangling sample / instance / attribute reference (file, token, field).
    """
    with gc_paused():
        return _gt_from_tables(tables, split, cameras)


def _gt_from_tables(tables, split, cameras: bool) -> GroundTruth:
    tokens = tables.sample_tokens(split)
    n_samples = len(tokens)
    table_root = Path(tables.table_root)
    ann_path = table_root / "sample_annotation.json"

    # -- annotations: all of them (velocities link across samples), then those of the split --------
    columns = _AnnotationColumns(tables, ann_path)
    if "sample_annotation" in tables.loaded_tables():
        columns.add(list(tables.records("sample_annotation")), fixed_width=False)
    else:
        for chunk in decode_chunks(ann_path, "sample_annotation", _Annotation, chunk=4096):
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
    velocity = (box_velocities(cols["prev"], cols["next"], sample_stamp[cols["sample"]], translation)[rows, :2]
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
    racks = np.flatnonzero(in_split & (code == _RACK))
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
        raise DatasetError(f"{table_root / 'sample_data.json'}: sample {missing[0]!r} has no {lidar} keyframe")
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


def load_gt(dataroot: str | Path, version: str, split: str | Path | Sequence[str] | None, *,
            cameras: bool = True) -> GroundTruth:
    """Load the tables of ``DATAROOT/VERSION`` and return the ground truth of ``split``.

    The tables other than ``sample_annotation`` are loaded (and validated) by
    :class:`~depthlabels.data.NuScenesTables`; ``sample_annotation`` is decoded chunk by chunk
    straight into columns, so no per-annotation Python object outlives its chunk.
    """
    from ..data.nuscenes import NuScenesTables

    with gc_paused():
        tables = NuScenesTables(dataroot, version, tables=EVAL_TABLES)
        return gt_from_tables(tables, split, cameras=cameras)


# -- GT JSON ---------------------------------------------------------------------------------
def _floats(x: np.ndarray) -> list:
    return [None if isinstance(v, float) and math.isnan(v) else v for v in x.tolist()]


def write_gt_json(gt: GroundTruth, path: str | Path) -> Path:
    """Write ground truth as a GT JSON file (see the module docstring); returns the path."""
    b = gt.boxes
    counts = b.counts()
    starts = np.concatenate([[0], np.cumsum(counts)])
    rack_order = np.argsort(gt.rack_sample, kind="stable")
    rack_counts = np.bincount(gt.rack_sample, minlength=len(gt.sample_tokens))
    rack_starts = np.concatenate([[0], np.cumsum(rack_counts)])
    cam_starts = None
    if gt.camera_sample is not None:
        cam_order = np.argsort(gt.camera_sample, kind="stable")
        cam_counts = np.bincount(gt.camera_sample, minlength=len(gt.sample_tokens))
        cam_starts = np.concatenate([[0], np.cumsum(cam_counts)])
    names = b.detection_names()
    attrs = b.attribute_names()
    samples = []
    for s, token in enumerate(gt.sample_tokens):
        rows = range(starts[s], starts[s + 1])
        record: dict[str, Any] = {"token": token, "ego_translation": gt.ego_translation[s].tolist()}
        if gt.lidar2global is not None:
            record["lidar2global"] = gt.lidar2global[s].tolist()
        if cam_starts is not None:
            record["cameras"] = gt.camera_centre[cam_order[cam_starts[s]:cam_starts[s + 1]]].tolist()
        record["boxes"] = [
            {"translation": b.translation[i].tolist(), "size": b.size[i].tolist(),
             "rotation": b.rotation[i].tolist(), "velocity": _floats(b.velocity[i]),
             "num_pts": int(b.num_pts[i]), "detection_name": names[i], "attribute_name": attrs[i]}
            for i in rows
        ]
        racks = rack_order[rack_starts[s]:rack_starts[s + 1]]
        record["bike_racks"] = [
            {"translation": gt.rack_translation[i].tolist(), "size": gt.rack_size[i].tolist(),
             "rotation": gt.rack_rotation[i].tolist()}
            for i in racks
        ]
        samples.append(record)
    doc = {"format": GT_FORMAT, "format_version": GT_FORMAT_VERSION, "source": gt.source, "samples": samples}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return path


_Vec3 = tuple[float, float, float]
_Quat = tuple[float, float, float, float]


class _GTBox(msgspec.Struct, gc=False, forbid_unknown_fields=True):
    translation: _Vec3
    size: _Vec3
    rotation: _Quat
    velocity: tuple[Union[float, None], Union[float, None]]
    num_pts: int
    detection_name: str
    attribute_name: str = ""


class _GTRack(msgspec.Struct, gc=False, forbid_unknown_fields=True):
    translation: _Vec3
    size: _Vec3
    rotation: _Quat


class _GTSample(msgspec.Struct, gc=False, forbid_unknown_fields=True):
    token: str
    ego_translation: _Vec3
    boxes: list[_GTBox] = []
    bike_racks: list[_GTRack] = []
    lidar2global: Union[list[list[float]], None] = None
    cameras: Union[list[_Vec3], None] = None


class _GTDoc(msgspec.Struct, forbid_unknown_fields=True):
    format: str
    format_version: int
    samples: list[_GTSample]
    source: dict = {}


_GT_DECODER = msgspec.json.Decoder(_GTDoc)


_AT = re.compile(r"\$\.samples\[(\d+)\](?:\.(boxes|bike_racks)\[(\d+)\])?(?:\.(\w+))?")


def read_gt_json(path: str | Path) -> GroundTruth:
    """Read a GT JSON file written by :func:`write_gt_json` (or by hand, for any dataset).

    Raises
    ------
    DatasetError
        Missing file, not JSON, a wrong format marker, or a malformed record (the message
        names the file, the sample token, the box index and the field).
    """
    with gc_paused():
        return _read_gt_json(path)


def _read_gt_json(path: str | Path) -> GroundTruth:
    source = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise DatasetError(f"{source}: cannot read the GT file ({exc.strerror or exc})") from None
    try:
        doc = _GT_DECODER.decode(data)
    except msgspec.ValidationError as exc:  # (a subclass of DecodeError)
        raise DatasetError(_explain(source, data, str(exc))) from None
    except msgspec.DecodeError as exc:
        raise DatasetError(f"{source}: not valid JSON ({exc})") from None
    if doc.format != GT_FORMAT or doc.format_version != GT_FORMAT_VERSION:
        raise DatasetError(f"{source}: field 'format': expected {GT_FORMAT!r} version {GT_FORMAT_VERSION}, "
                           f"got {doc.format!r} version {doc.format_version}")
    tokens = [s.token for s in doc.samples]
    if len(set(tokens)) != len(tokens):
        dup = next(t for i, t in enumerate(tokens) if t in tokens[:i])
        raise DatasetError(f"{source}: sample {dup!r}: field 'token': listed twice")
    n_samples = len(tokens)
    has_l2g = n_samples > 0 and all(s.lidar2global is not None for s in doc.samples)
    has_cams = n_samples > 0 and all(s.cameras is not None for s in doc.samples)
    counts = [len(s.boxes) for s in doc.samples]
    all_boxes = [b for s in doc.samples for b in s.boxes]
    n = len(all_boxes)
    box_sample = np.repeat(np.arange(n_samples, dtype=np.int64), counts)
    label = np.array([_LABEL.get(b.detection_name, -1) for b in all_boxes], dtype=np.int16)
    attribute = np.array([_ATTR.get(b.attribute_name, -2) if b.attribute_name else -1 for b in all_boxes],
                         dtype=np.int8)
    for codes, field, what in ((label, "detection_name", "unknown class"),
                               (attribute, "attribute_name", "unknown attribute")):
        bad = np.flatnonzero(codes == (-1 if field == "detection_name" else -2))
        if bad.size:
            i = int(bad[0])
            s_i = int(box_sample[i])
            value = getattr(all_boxes[i], field)
            raise DatasetError(f"{source}: sample {tokens[s_i]!r}, box {i - sum(counts[:s_i])}, field {field!r}: "
                               f"{what} {value!r}")
    boxes = EvalBoxes(
        sample_tokens=tuple(tokens),
        sample=box_sample,
        translation=stack_rows([b.translation for b in all_boxes], 3),
        size=stack_rows([b.size for b in all_boxes], 3),
        rotation=stack_rows([b.rotation for b in all_boxes], 4),
        velocity=np.array([b.velocity for b in all_boxes], dtype=np.float64).reshape(n, 2),  # None -> NaN
        label=label,
        attribute=attribute,
        score=np.full(n, -1.0),
        num_pts=np.array([b.num_pts for b in all_boxes], dtype=np.int64),
    )
    del all_boxes
    rack_counts = [len(s.bike_racks) for s in doc.samples]
    racks = [r for s in doc.samples for r in s.bike_racks]
    rack_sample = np.repeat(np.arange(n_samples, dtype=np.int64), rack_counts)
    rack_t = [r.translation for r in racks]
    rack_s = [r.size for r in racks]
    rack_r = [r.rotation for r in racks]
    lidar2global = None
    if has_l2g:
        try:
            lidar2global = np.array([s.lidar2global for s in doc.samples], dtype=np.float64)
        except ValueError:
            lidar2global = None
        if lidar2global is None or lidar2global.shape != (n_samples, 4, 4) or not np.isfinite(lidar2global).all():
            bad = next(s for s in doc.samples if np.asarray(s.lidar2global, dtype=object).shape != (4, 4)
                       or not np.isfinite(np.asarray(s.lidar2global, dtype=np.float64)).all())
            raise DatasetError(f"{source}: sample {bad.token!r}, field 'lidar2global': expected a finite 4x4 matrix")
    cam_sample = cam_centre = None
    if has_cams:
        cam_sample = np.repeat(np.arange(n_samples, dtype=np.int64), [len(s.cameras) for s in doc.samples])
        cam_centre = np.array([c for s in doc.samples for c in s.cameras], dtype=np.float64).reshape(-1, 3)
    _check_values(source, boxes, "boxes")
    r = len(racks)
    rack_rotation = np.asarray(rack_r, dtype=np.float64).reshape(r, 4)
    gt = GroundTruth(
        boxes=boxes,
        ego_translation=np.asarray([s.ego_translation for s in doc.samples], dtype=np.float64).reshape(-1, 3),
        rack_sample=rack_sample,
        rack_translation=np.asarray(rack_t, dtype=np.float64).reshape(r, 3),
        rack_size=np.asarray(rack_s, dtype=np.float64).reshape(r, 3),
        rack_rotation=rack_rotation,
        lidar2global=lidar2global,
        camera_sample=cam_sample,
        camera_centre=cam_centre,
        source=dict(doc.source, gt_file=source),
    )
    bad = np.flatnonzero(~np.isfinite(gt.ego_translation).all(axis=1))
    if bad.size:
        raise DatasetError(f"{source}: sample {tokens[bad[0]]!r}, field 'ego_translation': not finite")
    bad = np.flatnonzero(~(np.isfinite(rack_rotation).all(axis=1) & (np.linalg.norm(rack_rotation, axis=1) > 0)))
    if bad.size:
        raise DatasetError(f"{source}: sample {tokens[gt.rack_sample[bad[0]]]!r}, bike rack, field 'rotation': "
                           "not a finite non-zero quaternion")
    return gt


def _check_values(source: str, boxes: EvalBoxes, what: str) -> None:
    checks = (
        ("translation", ~np.isfinite(boxes.translation).all(axis=1), "not finite"),
        ("size", ~(np.isfinite(boxes.size) & (boxes.size > 0)).all(axis=1), "not positive and finite"),
        ("rotation", ~(np.isfinite(boxes.rotation).all(axis=1) & (np.linalg.norm(boxes.rotation, axis=1) > 0)),
         "not a finite non-zero quaternion"),
    )
    for field, bad, why in checks:
        idx = np.flatnonzero(bad)
        if idx.size:
            i = idx[0]
            s = boxes.sample[i]
            box_index = i - np.searchsorted(boxes.sample, s)
            raise DatasetError(f"{source}: sample {boxes.sample_tokens[s]!r}, box {box_index}, field {field!r}: {why}")


def _explain(source: str, data: bytes, message: str) -> str:
    """msgspec's ``... - at `$.samples[3].boxes[2].size``` → sample token, box index, field."""
    detail = message.split(" - at ", 1)[0]
    match = _AT.search(message)
    if match is None:
        return f"{source}: {detail}"
    s_index, kind, b_index, field = match.groups()
    if field is None:
        missing = re.search(r"missing required field `(\w+)`", message)
        field = missing.group(1) if missing else "?"
    token = f"#{s_index}"
    try:
        token = repr(json.loads(data)["samples"][int(s_index)]["token"])
    except (ValueError, KeyError, IndexError, TypeError):
        pass
    where = f"{source}: sample {token}"
    if kind == "boxes":
        where += f", box {b_index}"
    elif kind == "bike_racks":
        where += f", bike rack {b_index}"
    return f"{where}, field {field!r}: {detail}"
