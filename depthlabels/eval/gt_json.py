"""The GT JSON file: the evaluation's ground truth without the tables.

``depthlabels gt`` writes it (:func:`write_gt_json`); any dataset can produce it::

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
from pathlib import Path
from typing import Annotated, Any, Union

import msgspec
import numpy as np

from ..data.categories import ATTRIBUTE_NAMES, DETECTION_CLASSES
from ..errors import DatasetError
from ._bulk import gc_paused, read_input, stack_rows
from .containers import EvalBoxes, GroundTruth

__all__ = ["read_gt_json", "write_gt_json", "GT_FORMAT", "GT_FORMAT_VERSION", "MAX_GT_BYTES"]

GT_FORMAT = "depthlabels-gt"
GT_FORMAT_VERSION = 1

#: Largest GT file read (bytes): the trainval val split writes ~0.1 GB.
MAX_GT_BYTES = 2 * 1024**3

_LABEL = {name: i for i, name in enumerate(DETECTION_CLASSES)}
_ATTR = {name: i for i, name in enumerate(ATTRIBUTE_NAMES)}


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
    num_pts: Annotated[int, msgspec.Meta(ge=-(2**63), le=2**63 - 1)]  # int64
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
    data = read_input(path, limit=MAX_GT_BYTES, error=DatasetError, what="GT file")
    try:
        doc = _GT_DECODER.decode(data)
    except msgspec.ValidationError as exc:  # (a subclass of DecodeError)
        raise DatasetError(_explain(source, data, str(exc))) from None
    except msgspec.DecodeError as exc:
        raise DatasetError(f"{source}: not valid JSON ({exc})") from None
    except RecursionError:
        raise DatasetError(f"{source}: not a GT file: arrays or objects nested too deep to be one") from None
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
    except (ValueError, KeyError, IndexError, TypeError, RecursionError):
        pass
    where = f"{source}: sample {token}"
    if kind == "boxes":
        where += f", box {b_index}"
    elif kind == "bike_racks":
        where += f", bike rack {b_index}"
    return f"{where}, field {field!r}: {detail}"
