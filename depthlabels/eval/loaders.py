"""Loading and validating a nuScenes detection results file into arrays.

The format is the devkit's submission format::

    {"meta": {...}, "results": {sample_token: [box, ...], ...}}

with each box ``{"sample_token", "translation" (3), "size" (3, w l h > 0), "rotation" (4,
w x y z, unit), "velocity" (2; NaN or null allowed), "detection_name", "detection_score" in
[0, 1], "attribute_name"}`` (``num_pts``, if present, is honoured as the devkit does: a box with
0 points is filtered out). Every violation raises :class:`~depthlabels.errors.ResultsError`
naming the file, the sample token, the box index and the field.

Parsing takes a fast path (msgspec, typed, 64 samples per call, so that memory stays near the
file size and no per-box object outlives its chunk) and falls back, for the samples that fail
it, to a plain validator over the stdlib's parse; a file msgspec cannot parse at all (NaN
literals, which Python's ``json`` writes) takes the plain path throughout. The plain validator
writes every error message, so both paths accept and reject the same files.

The file is memory-mapped, not read into a copy (a 150 MB submission: ~0.1 s less); msgspec's
``Raw`` slices reference the map, which is released when the last of them goes, and an error
raised drops its traceback's frames first so that the caller holding it does not keep the file
mapped.
"""

from __future__ import annotations

import json
import math
import mmap
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from ..errors import ResultsError
from ..data.categories import ATTRIBUTE_NAMES, CLASS_ATTRIBUTES, DETECTION_CLASSES
from ._bulk import gc_paused, stack_rows
from .config import DetectionConfig
from .containers import EvalBoxes

__all__ = ["load_results", "parse_results", "QUATERNION_NORM_TOL"]

#: Largest accepted deviation of a rotation quaternion's norm from 1.
QUATERNION_NORM_TOL = 1e-2

_REQUIRED = (
    "sample_token", "translation", "size", "rotation", "velocity",
    "detection_name", "detection_score", "attribute_name",
)
_LABEL = {name: i for i, name in enumerate(DETECTION_CLASSES)}
_ATTR = {name: i for i, name in enumerate(ATTRIBUTE_NAMES)}
_ATTR[""] = -1
# allowed[label, attr + 1]: whether a class may carry an attribute ("" always may)
_ALLOWED = np.zeros((len(DETECTION_CLASSES), len(ATTRIBUTE_NAMES) + 1), dtype=bool)
_ALLOWED[:, 0] = True
for _name, _attrs in CLASS_ATTRIBUTES.items():
    for _a in _attrs:
        _ALLOWED[_LABEL[_name], _ATTR[_a] + 1] = True


class _Columns:
    """Per-sample arrays accumulated while loading."""

    def __init__(self) -> None:
        self.tokens: list[str] = []
        self.parts: dict[str, list[np.ndarray]] = {k: [] for k in (
            "translation", "size", "rotation", "velocity", "label", "attribute", "score", "num_pts")}
        self.counts: list[int] = []

    def add(self, token: str, cols: dict[str, np.ndarray]) -> None:
        self.tokens.append(token)
        n = cols["label"].shape[0]
        self.counts.append(n)
        for key, part in self.parts.items():
            part.append(cols[key])

    def build(self) -> EvalBoxes:
        if not self.tokens:
            return EvalBoxes.empty()
        sample = np.repeat(np.arange(len(self.tokens), dtype=np.int64), self.counts)
        dtypes = {"label": np.int16, "attribute": np.int8, "num_pts": np.int64}
        widths = {"translation": 3, "size": 3, "rotation": 4, "velocity": 2}
        arrays = {}
        for key, parts in self.parts.items():
            dtype = dtypes.get(key, np.float64)
            if parts:
                arrays[key] = np.concatenate(parts).astype(dtype, copy=False)
            else:
                arrays[key] = np.zeros((0, widths[key]) if key in widths else 0, dtype)
        return EvalBoxes(sample_tokens=tuple(self.tokens), sample=sample, **arrays)


# -- the plain validator (writes every message) ------------------------------------------------
def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _vector(box: dict, field: str, n: int, where: str, *, allow_nan: bool = False,
            allow_null: bool = False) -> list[float]:
    value = box[field]
    if not isinstance(value, (list, tuple)):
        raise ResultsError(f"{where}, field {field!r}: expected a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ResultsError(f"{where}, field {field!r}: expected {n} numbers, got {len(value)} ({value!r})")
    out = []
    for v in value:
        if v is None and allow_null:
            out.append(math.nan)
            continue
        if not _is_number(v):
            raise ResultsError(f"{where}, field {field!r}: expected numbers, got {value!r}")
        v = float(v)
        if math.isinf(v) or (math.isnan(v) and not allow_nan):
            raise ResultsError(f"{where}, field {field!r}: expected finite numbers, got {value!r}")
        out.append(v)
    return out


def _check_box(box: Any, token: str, index: int, where: str) -> tuple:
    """Validate one box (a parsed JSON value); return its fields as a tuple."""
    if not isinstance(box, dict):
        raise ResultsError(f"{where}: expected a box object, got {type(box).__name__}")
    for key in _REQUIRED:
        if key not in box:
            raise ResultsError(f"{where}, field {key!r}: missing key")
    own = box["sample_token"]
    if own != token:
        raise ResultsError(f"{where}, field 'sample_token': the box says {own!r} but is listed under {token!r}")
    translation = _vector(box, "translation", 3, where)
    size = _vector(box, "size", 3, where)
    if not all(s > 0 for s in size):
        raise ResultsError(f"{where}, field 'size': expected positive (w, l, h), got {box['size']!r}")
    rotation = _vector(box, "rotation", 4, where)
    norm = math.sqrt(sum(r * r for r in rotation))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise ResultsError(
            f"{where}, field 'rotation': expected a unit quaternion (w, x, y, z), got norm {norm:.6g} "
            f"({box['rotation']!r})")
    velocity = _vector(box, "velocity", 2, where, allow_nan=True, allow_null=True)
    name = box["detection_name"]
    if name not in _LABEL:
        raise ResultsError(f"{where}, field 'detection_name': unknown class {name!r}, expected one of "
                           f"{list(DETECTION_CLASSES)}")
    score = box["detection_score"]
    if not _is_number(score) or not math.isfinite(score):
        raise ResultsError(f"{where}, field 'detection_score': expected a finite number, got {score!r}")
    if not 0.0 <= score <= 1.0:
        raise ResultsError(f"{where}, field 'detection_score': expected a score in [0, 1], got {score!r}")
    attr = box["attribute_name"]
    if not isinstance(attr, str) or attr not in _ATTR:
        raise ResultsError(f"{where}, field 'attribute_name': unknown attribute {attr!r}, expected '' or one "
                           f"of {list(ATTRIBUTE_NAMES)}")
    if attr and attr not in CLASS_ATTRIBUTES[name]:
        allowed = list(CLASS_ATTRIBUTES[name])
        raise ResultsError(f"{where}, field 'attribute_name': {attr!r} is not an attribute of {name!r} "
                           f"(expected '' or one of {allowed})")
    num_pts = box.get("num_pts", -1)
    if isinstance(num_pts, bool) or not isinstance(num_pts, int):
        raise ResultsError(f"{where}, field 'num_pts': expected an integer, got {num_pts!r}")
    return translation, size, rotation, velocity, _LABEL[name], _ATTR[attr], float(score), num_pts


def _plain_sample(boxes: Any, token: str, source: str, max_boxes: int) -> dict[str, np.ndarray]:
    where_sample = f"{source}: sample {token!r}"
    if not isinstance(boxes, list):
        raise ResultsError(f"{where_sample}: expected a list of boxes, got {type(boxes).__name__}")
    if len(boxes) > max_boxes:
        raise ResultsError(f"{where_sample}, box {max_boxes}: {len(boxes)} boxes, at most {max_boxes} "
                           f"allowed per sample (max_boxes_per_sample)")
    rows = [_check_box(box, token, i, f"{where_sample}, box {i}") for i, box in enumerate(boxes)]
    n = len(rows)
    cols = list(zip(*rows)) if rows else [()] * 8
    return {
        "translation": np.array(cols[0], dtype=np.float64).reshape(n, 3),
        "size": np.array(cols[1], dtype=np.float64).reshape(n, 3),
        "rotation": np.array(cols[2], dtype=np.float64).reshape(n, 4),
        "velocity": np.array(cols[3], dtype=np.float64).reshape(n, 2),
        "label": np.array(cols[4], dtype=np.int16).reshape(n),
        "attribute": np.array(cols[5], dtype=np.int8).reshape(n),
        "score": np.array(cols[6], dtype=np.float64).reshape(n),
        "num_pts": np.array(cols[7], dtype=np.int64).reshape(n),
    }


# -- the fast path ------------------------------------------------------------------------
class _Box(msgspec.Struct, gc=False):
    sample_token: str
    translation: tuple[float, float, float]
    size: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    velocity: tuple[float, float]
    detection_name: str
    detection_score: float
    attribute_name: str
    num_pts: int = -1


class _Top(msgspec.Struct):
    results: dict[str, msgspec.Raw]
    meta: dict[str, Any]


_SAMPLE_DECODER = msgspec.json.Decoder(list[_Box])
_TOP_DECODER = msgspec.json.Decoder(_Top)


_CHUNK_DECODER = msgspec.json.Decoder(list[list[_Box]])
_CHUNK = 64  # samples decoded per call: few numpy calls, small transient objects (cache-friendly)


def _fast_chunk(tokens: list[str], raws: list, max_boxes: int) -> list[dict[str, np.ndarray]] | None:
    """Decode and check several samples at once; None when anything is off (the caller then
    goes sample by sample, and the plain validator names the problem)."""
    try:
        lists = _CHUNK_DECODER.decode(b"[" + b",".join(raws) + b"]")
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    counts = [len(lst) for lst in lists]
    if counts and max(counts) > max_boxes:
        return None
    boxes = [b for lst in lists for b in lst]
    if not boxes:
        return [_empty_columns() for _ in tokens]
    if [b.sample_token for b in boxes] != [t for t, c in zip(tokens, counts) for _ in range(c)]:
        return None
    try:
        label = np.array([_LABEL[b.detection_name] for b in boxes], dtype=np.int16)
        attribute = np.array([_ATTR[b.attribute_name] for b in boxes], dtype=np.int8)
    except KeyError:
        return None
    n = len(boxes)
    translation = stack_rows([b.translation for b in boxes], 3)
    size = stack_rows([b.size for b in boxes], 3)
    rotation = stack_rows([b.rotation for b in boxes], 4)
    velocity = stack_rows([b.velocity for b in boxes], 2)
    score = np.fromiter([b.detection_score for b in boxes], dtype=np.float64, count=n)
    num_pts = np.fromiter([b.num_pts for b in boxes], dtype=np.int64, count=n)
    del boxes, lists
    norm = np.sqrt((rotation * rotation).sum(axis=1))
    ok = (
        np.isfinite(translation).all()
        and np.isfinite(size).all() and (size > 0).all()
        and np.isfinite(rotation).all() and (np.abs(norm - 1.0) <= QUATERNION_NORM_TOL).all()
        and not np.isinf(velocity).any()
        and np.isfinite(score).all() and ((score >= 0) & (score <= 1)).all()
        and _ALLOWED[label, attribute.astype(np.int64) + 1].all()
    )
    if not ok:
        return None
    bounds = np.concatenate([[0], np.cumsum(counts)])
    cols = {"translation": translation, "size": size, "rotation": rotation, "velocity": velocity,
            "label": label, "attribute": attribute, "score": score, "num_pts": num_pts}
    return [{k: v[a:b] for k, v in cols.items()} for a, b in zip(bounds[:-1], bounds[1:])]


def _empty_columns() -> dict[str, np.ndarray]:
    return _plain_sample([], "", "", 1)


# -- public --------------------------------------------------------------------------------
def parse_results(content: Any, *, source: str = "results",
                  config: DetectionConfig | None = None) -> tuple[EvalBoxes, dict]:
    """Validate an already parsed results document (a dict) into arrays.

    Parameters
    ----------
    content : dict
        ``{"meta": dict, "results": {sample_token: [box, ...]}}``.
    source : str
        Name used in error messages (the file path).
    config : DetectionConfig, optional
        Supplies ``max_boxes_per_sample`` (default 500).

    Returns
    -------
    boxes : EvalBoxes
        The predictions, samples in the file's order, boxes in each sample's order.
    meta : dict
        The file's ``meta``.
    """
    max_boxes = 500 if config is None else config.max_boxes_per_sample
    _check_top(content, source)
    columns = _Columns()
    for token, boxes in content["results"].items():
        columns.add(token, _plain_sample(boxes, token, source, max_boxes))
    return columns.build(), dict(content["meta"])


def _check_top(content: Any, source: str) -> None:
    if not isinstance(content, dict):
        raise ResultsError(f"{source}: expected a JSON object with 'meta' and 'results', got "
                           f"{type(content).__name__}")
    if "results" not in content:
        raise ResultsError(f"{source}: no 'results' field (the submission format is "
                           "{'meta': {...}, 'results': {sample_token: [boxes]}})")
    if not isinstance(content["results"], dict):
        raise ResultsError(f"{source}, field 'results': expected an object keyed by sample token, got "
                           f"{type(content['results']).__name__}")
    if "meta" not in content:
        raise ResultsError(f"{source}: no 'meta' field (e.g. {{'use_camera': true, 'use_lidar': false, ...}})")
    if not isinstance(content["meta"], dict):
        raise ResultsError(f"{source}, field 'meta': expected an object, got {type(content['meta']).__name__}")


def load_results(path: str | Path, config: DetectionConfig | None = None) -> tuple[EvalBoxes, dict]:
    """Load and validate a nuScenes detection results JSON file.

    Parameters
    ----------
    path : str or Path
        The results file.
    config : DetectionConfig, optional
        Supplies ``max_boxes_per_sample`` (default 500).

    Returns
    -------
    boxes : EvalBoxes
        The predictions, in the file's order (samples, then boxes).
    meta : dict
        The file's ``meta`` object.

    Raises
    ------
    ResultsError
        If the file is missing, not JSON, or any box is malformed (the message names the
        sample token, the box index and the field).
    """
    with gc_paused():
        return _load_results(path, config)


def _load_results(path: str | Path, config: DetectionConfig | None) -> tuple[EvalBoxes, dict]:
    source = str(path)
    data = _read(path, source)
    max_boxes = 500 if config is None else config.max_boxes_per_sample
    try:
        return _load_buffer(data, source, max_boxes)
    except ResultsError as exc:
        error = exc
    # The traceback's frames hold msgspec.Raw slices of the memory map: drop them, so that the
    # file is not left mapped while the caller holds the error (the message says it all).
    error.__traceback__ = None
    del data
    raise error


def _load_buffer(data: bytes | mmap.mmap, source: str, max_boxes: int) -> tuple[EvalBoxes, dict]:
    try:
        top = _TOP_DECODER.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError):
        top = None
    if top is None:
        return _load_plain(bytes(data), source, max_boxes)
    columns = _Columns()
    tokens = list(top.results)
    for start in range(0, len(tokens), _CHUNK):
        chunk = tokens[start:start + _CHUNK]
        raws = [top.results[t] for t in chunk]
        parts = _fast_chunk(chunk, raws, max_boxes)
        if parts is None:  # sample by sample: the plain validator names the problem (or accepts NaN)
            parts = [_fast_chunk([t], [r], max_boxes) for t, r in zip(chunk, raws)]
            parts = [p[0] if p is not None else _plain_sample(_loads(bytes(r), source), t, source, max_boxes)
                     for p, t, r in zip(parts, chunk, raws)]
        for token, cols in zip(chunk, parts):
            columns.add(token, cols)
    return columns.build(), dict(top.meta)


def _read(path: str | Path, source: str) -> bytes | mmap.mmap:
    """The file's bytes: a read-only memory map where the file allows one (no 150 MB copy; the
    map closes when the last ``msgspec.Raw`` slice of it is dropped), else its read contents
    (an empty file, a pipe)."""
    try:
        with open(path, "rb") as f:
            try:
                return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            except (ValueError, OSError):
                return f.read()
    except OSError as exc:
        raise ResultsError(f"{source}: cannot read the results file ({exc.strerror or exc})") from None


def _loads(data: bytes, source: str) -> Any:
    try:
        return json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{source}: not valid JSON ({exc})") from None


def _load_plain(data: bytes, source: str, max_boxes: int) -> tuple[EvalBoxes, dict]:
    content = _loads(data, source)
    _check_top(content, source)
    columns = _Columns()
    for token, boxes in content["results"].items():
        columns.add(token, _plain_sample(boxes, token, source, max_boxes))
    return columns.build(), dict(content["meta"])
