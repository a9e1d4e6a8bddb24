"""Loading and validating a nuScenes detection results file into arrays.

The format is the devkit's submission format::

    {"meta": {...}, "results": {sample_token: [box, ...], ...}}

with each box ``{"sample_token", "translation" (3), "size" (3, w l h > 0), "rotation" (4,
w x y z), "velocity" (2; NaN allowed), "detection_name", "detection_score" (best in [0, 1]),
"attribute_name"}`` (``num_pts``, if present, is honoured as the devkit does: a box with 0
points is filtered out). What the devkit refuses raises :class:`~depthlabels.errors.ResultsError`
naming the file, the sample token, the box index and the field; what it evaluates but looks
wrong (a quaternion off unit norm, a score above 1, ...) is evaluated as it does and reported
once per kind (:mod:`.oddities`; an error with ``strict``). docs/eval.md has the table.

Parsing takes a fast path (msgspec, typed, 64 samples per call, so that memory stays near the
file size and no per-box object outlives its chunk) for the samples with nothing to say, and
falls back, for the others, to a plain validator over the stdlib's parse; a file msgspec cannot
parse at all (NaN literals, which Python's ``json`` writes) takes the plain path throughout. The
plain validator writes every message, so both paths accept and reject the same files.

The file is memory-mapped, not read into a copy (a 150 MB submission: ~0.1 s less); msgspec's
``Raw`` slices reference the map, which is released when the last of them goes, and an error
raised drops its traceback's frames first so that the caller holding it does not keep the file
mapped.
"""

from __future__ import annotations

import copy
import json
import math
import mmap
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np

from ..errors import ResultsError
from ..data.categories import ATTRIBUTE_NAMES, CLASS_ATTRIBUTES, DETECTION_CLASSES
from ._bulk import PageRelease, gc_paused, read_input, stack_rows
from .config import DetectionConfig
from .containers import EvalBoxes
from .oddities import Oddities

__all__ = ["load_results", "parse_results", "check_boxes", "QUATERNION_NORM_TOL", "MAX_RESULTS_BYTES"]

#: Deviation of a rotation quaternion's norm from 1 beyond which a warning says it is normalised.
QUATERNION_NORM_TOL = 1e-2
_INT64_MAX = 2**63 - 1
_TOO_DEEP = "not a results file: arrays or objects nested too deep to be one"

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
        self.own_tokens: list[tuple[int, str]] = []  # (row, token) of boxes listed under another sample
        self.rows = 0

    def add(self, token: str, cols: dict[str, Any]) -> None:
        first = self.rows
        self.tokens.append(token)
        n = cols["label"].shape[0]
        self.counts.append(n)
        self.rows += n
        for key, part in self.parts.items():
            part.append(cols[key])
        self.own_tokens.extend((first + i, t) for i, t in cols.get("own_tokens", {}).items())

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
        token_sample = None
        if self.own_tokens:
            index = {t: i for i, t in enumerate(self.tokens)}
            token_sample = sample.copy()
            for row, token in self.own_tokens:
                token_sample[row] = index.get(token, -1)
        return EvalBoxes(sample_tokens=tuple(self.tokens), sample=sample, token_sample=token_sample, **arrays)


# -- the plain validator (writes every message) ------------------------------------------------
def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _vector(box: dict, field: str, n: int, where: str, odd: Oddities, *, allow_nan: bool = False) -> list[float]:
    """A list of ``n`` JSON numbers (inf noted as an oddity; NaN refused unless ``allow_nan``)."""
    value = box[field]
    if not isinstance(value, (list, tuple)):
        raise ResultsError(f"{where}, field {field!r}: expected a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ResultsError(f"{where}, field {field!r}: expected {n} numbers, got {len(value)} ({value!r})")
    if not all(map(_is_number, value)):
        raise ResultsError(f"{where}, field {field!r}: expected numbers, got {value!r}")
    try:
        out = [float(v) for v in value]
    except OverflowError:
        raise ResultsError(f"{where}, field {field!r}: a number beyond the float64 range in {value!r}") from None
    if not allow_nan and any(map(math.isnan, out)):
        raise ResultsError(f"{where}, field {field!r}: expected numbers, not NaN, got {value!r} (the devkit "
                           "refuses NaN here too)")
    if any(map(math.isinf, out)):
        odd.note(f"{field}_inf", f"{where}, field {field!r}", repr(value))
    return out


def _score(box: dict, where: str, odd: Oddities) -> float:
    """``detection_score`` as the devkit reads it: ``float(value)``, then NaN and < 0 refused."""
    value = box["detection_score"]
    if not _is_number(value):
        try:
            score = float(value)
        except (TypeError, ValueError, OverflowError):
            raise ResultsError(f"{where}, field 'detection_score': expected a number, got {value!r}") from None
        if not math.isnan(score) and score >= 0:
            odd.note("score_type", f"{where}, field 'detection_score'", repr(value))
    else:
        try:
            score = float(value)
        except OverflowError:
            raise ResultsError(f"{where}, field 'detection_score': a number beyond the float64 range") from None
    if math.isnan(score) or score < 0:
        raise ResultsError(f"{where}, field 'detection_score': expected a score >= 0 (best in [0, 1]), got "
                           f"{value!r} (the devkit fails on it: NaN, or a negative confidence curve)")
    if score > 1:
        odd.note("score_range", f"{where}, field 'detection_score'", repr(value))
    return score


def _num_pts(box: dict, where: str, odd: Oddities) -> int:
    """``num_pts`` (optional) as the devkit reads it: ``int(value)``."""
    value = box.get("num_pts", -1)
    if not (isinstance(value, int) and not isinstance(value, bool)):
        try:
            count = int(value)
        except (TypeError, ValueError, OverflowError):
            raise ResultsError(f"{where}, field 'num_pts': expected an integer, got {value!r}") from None
        odd.note("num_pts_type", f"{where}, field 'num_pts'", repr(value))
        value = count
    return max(min(value, _INT64_MAX), -_INT64_MAX)  # only "== 0" matters: beyond int64 keeps its sign


def _check_box(box: Any, token: str, where: str, odd: Oddities) -> tuple:
    """Validate one box (a parsed JSON value) as the devkit's ``DetectionBox`` and its use do;
    return its fields as a tuple (the last: its own ``sample_token`` when it differs, else None)."""
    if not isinstance(box, dict):
        raise ResultsError(f"{where}: expected a box object, got {type(box).__name__}")
    for key in _REQUIRED:
        if key not in box:
            raise ResultsError(f"{where}, field {key!r}: missing key")
    own = box["sample_token"]
    if not isinstance(own, str):
        raise ResultsError(f"{where}, field 'sample_token': expected a string, got {own!r}")
    if own != token:
        odd.note("sample_token", f"{where}, field 'sample_token'", f"{own!r} listed under {token!r}")
    translation = _vector(box, "translation", 3, where, odd)
    size = _vector(box, "size", 3, where, odd)
    if not all(s > 0 for s in size):  # the devkit asserts it for matched boxes: refused always
        raise ResultsError(f"{where}, field 'size': expected positive (w, l, h), got {box['size']!r}")
    rotation = _vector(box, "rotation", 4, where, odd)
    if all(math.isfinite(r) for r in rotation):
        norm = math.sqrt(sum(r * r for r in rotation))
        if norm == 0:
            odd.note("rotation_zero", f"{where}, field 'rotation'", repr(box["rotation"]))
        elif abs(norm - 1.0) > QUATERNION_NORM_TOL:
            odd.note("rotation_norm", f"{where}, field 'rotation'", f"norm {norm:.6g}")
    velocity = _vector(box, "velocity", 2, where, odd, allow_nan=True)
    name = box["detection_name"]
    if not isinstance(name, str) or name not in _LABEL:
        raise ResultsError(f"{where}, field 'detection_name': unknown class {name!r}, expected one of "
                           f"{list(DETECTION_CLASSES)}")
    score = _score(box, where, odd)
    attr = box["attribute_name"]
    if not isinstance(attr, str) or attr not in _ATTR:
        raise ResultsError(f"{where}, field 'attribute_name': unknown attribute {attr!r}, expected '' or one "
                           f"of {list(ATTRIBUTE_NAMES)}")
    if attr and attr not in CLASS_ATTRIBUTES[name]:
        odd.note("attribute_class", f"{where}, field 'attribute_name'", f"{attr!r} on a {name!r}")
    num_pts = _num_pts(box, where, odd)
    return (translation, size, rotation, velocity, _LABEL[name], _ATTR[attr], score, num_pts,
            own if own != token else None)


def _plain_sample(boxes: Any, token: str, source: str, max_boxes: int, odd: Oddities) -> dict[str, Any]:
    where_sample = f"{source}: sample {token!r}"
    if isinstance(boxes, dict) and not boxes:
        odd.note("boxes_object", where_sample, "{}")
        boxes = []
    if not isinstance(boxes, list):
        raise ResultsError(f"{where_sample}: expected a list of boxes, got {type(boxes).__name__}")
    if len(boxes) > max_boxes:
        raise ResultsError(f"{where_sample}, box {max_boxes}: {len(boxes)} boxes, at most {max_boxes} "
                           f"allowed per sample (max_boxes_per_sample)")
    rows = [_check_box(box, token, f"{where_sample}, box {i}", odd) for i, box in enumerate(boxes)]
    n = len(rows)
    cols = list(zip(*rows)) if rows else [()] * 9
    own_tokens = {i: t for i, t in enumerate(cols[8]) if t is not None}
    return {
        "translation": np.array(cols[0], dtype=np.float64).reshape(n, 3),
        "size": np.array(cols[1], dtype=np.float64).reshape(n, 3),
        "rotation": np.array(cols[2], dtype=np.float64).reshape(n, 4),
        "velocity": np.array(cols[3], dtype=np.float64).reshape(n, 2),
        "label": np.array(cols[4], dtype=np.int16).reshape(n),
        "attribute": np.array(cols[5], dtype=np.int8).reshape(n),
        "score": np.array(cols[6], dtype=np.float64).reshape(n),
        "num_pts": np.array(cols[7], dtype=np.int64).reshape(n),
        "own_tokens": own_tokens,  # box index -> its own sample_token, where it differs from the key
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
    num_pts: Annotated[int, msgspec.Meta(ge=-_INT64_MAX, le=_INT64_MAX)] = -1  # else the plain path clamps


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
    except (msgspec.ValidationError, msgspec.DecodeError, RecursionError):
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
    if not _nothing_to_report(translation, size, rotation, velocity, score, label, attribute):
        return None
    bounds = np.concatenate([[0], np.cumsum(counts)])
    cols = {"translation": translation, "size": size, "rotation": rotation, "velocity": velocity,
            "label": label, "attribute": attribute, "score": score, "num_pts": num_pts}
    return [{k: v[a:b] for k, v in cols.items()} for a, b in zip(bounds[:-1], bounds[1:])]


def _nothing_to_report(translation, size, rotation, velocity, score, label, attribute) -> bool:
    """Whether boxes (arrays as :class:`EvalBoxes` holds them) have nothing that the plain validator
    would refuse or note: finite centres, positive finite sizes, finite unit quaternions, no infinite
    velocity, finite scores in [0, 1], each attribute one of its class's."""
    norm = np.sqrt((rotation * rotation).sum(axis=1))
    return bool(
        np.isfinite(translation).all()
        and np.isfinite(size).all() and (size > 0).all()
        and np.isfinite(rotation).all() and (np.abs(norm - 1.0) <= QUATERNION_NORM_TOL).all()
        and not np.isinf(velocity).any()
        and np.isfinite(score).all() and ((score >= 0) & (score <= 1)).all()
        and _ALLOWED[label, attribute.astype(np.int64) + 1].all()
    )


def _empty_columns() -> dict[str, np.ndarray]:
    return _plain_sample([], "", "", 1, Oddities(""))


# -- public --------------------------------------------------------------------------------
#: Largest results file read (bytes): the devkit's limit of 500 boxes per sample on the 6,008
#: test samples makes ~1.4 GB; anything larger is refused before it is read.
MAX_RESULTS_BYTES = 2 * 1024**3


def parse_results(content: Any, *, source: str = "results", config: DetectionConfig | None = None,
                  strict: bool = False) -> tuple[EvalBoxes, dict]:
    """Validate an already parsed results document (a dict) into arrays.

    Parameters
    ----------
    content : dict
        ``{"meta": dict, "results": {sample_token: [box, ...]}}`` (what ``json.load`` gives; a
        box's lists may be tuples).
    source : str
        Name used in error messages (the file path).
    config : DetectionConfig, optional
        Supplies ``max_boxes_per_sample`` (default 500).
    strict : bool
        Refuse (``ResultsError``) what the devkit accepts but that looks wrong, instead of one
        :class:`~depthlabels.eval.oddities.EvalInputWarning` per kind.

    Returns
    -------
    boxes : EvalBoxes
        The predictions, samples in the file's order, boxes in each sample's order.
    meta : dict
        The file's ``meta``.

    Raises
    ------
    ResultsError
        What the devkit refuses (and, with ``strict``, what it accepts with a warning here); the
        message names the sample token, the box index and the field.
    """
    max_boxes = 500 if config is None else config.max_boxes_per_sample
    odd = Oddities(source, strict)
    _check_top(content, source, odd)
    columns = _Columns()
    for token, boxes in content["results"].items():
        columns.add(token, _plain_sample(boxes, token, source, max_boxes, odd))
    odd.warn()
    return columns.build(), copy.copy(content["meta"])


def check_boxes(boxes: EvalBoxes, *, source: str = "predictions", strict: bool = False) -> None:
    """Check predictions given as arrays as :func:`load_results` checks a file.

    Parameters
    ----------
    boxes : EvalBoxes
        Predictions (global frame; see :class:`~depthlabels.eval.containers.EvalBoxes`).
    source : str
        Name used in messages.
    strict : bool
        Refuse the oddities the devkit accepts (non-unit or zero quaternions, infinities,
        scores above 1, attributes of another class) instead of one warning per kind.

    Raises
    ------
    ResultsError
        No samples while boxes exist, a sample index or class / attribute code out of range,
        NaN in a translation, size, rotation or score, a size <= 0, a negative score (the
        message names the sample token, the box index in its sample and the field).
    """
    odd = Oddities(source, strict)
    n_samples = len(boxes.sample_tokens)
    starts = np.searchsorted(boxes.sample, np.arange(n_samples))

    def where(i: int, field: str) -> str:
        s = int(boxes.sample[i])
        return f"{source}: sample {boxes.sample_tokens[s]!r}, box {i - int(starts[s])}, field {field!r}"

    if len(boxes) and (boxes.sample[0] < 0 or boxes.sample[-1] >= n_samples):
        raise ResultsError(f"{source}: field 'sample': indices must lie in [0, {n_samples}) (one per sample token)")

    def first(mask: np.ndarray) -> int | None:
        idx = np.flatnonzero(mask)
        return int(idx[0]) if idx.size else None

    label = boxes.label.astype(np.int64)
    attribute = boxes.attribute.astype(np.int64)
    refusals = (
        ("detection_name", (label < 0) | (label >= len(DETECTION_CLASSES)),
         f"class code outside [0, {len(DETECTION_CLASSES)})"),
        ("attribute_name", (attribute < -1) | (attribute >= len(ATTRIBUTE_NAMES)),
         f"attribute code outside [-1, {len(ATTRIBUTE_NAMES)})"),
        ("translation", np.isnan(boxes.translation).any(axis=1), "NaN (the devkit refuses it too)"),
        ("size", ~(boxes.size > 0).all(axis=1), "expected positive (w, l, h), not NaN"),
        ("rotation", np.isnan(boxes.rotation).any(axis=1), "NaN (the devkit refuses it too)"),
        ("detection_score", ~(boxes.score >= 0), "expected a score >= 0 (best in [0, 1]), not NaN"),
    )
    for field, bad, why in refusals:
        i = first(bad)
        if i is not None:
            raise ResultsError(f"{where(i, field)}: {why}")
    rotation_finite = np.isfinite(boxes.rotation).all(axis=1)
    norm = np.sqrt((boxes.rotation * boxes.rotation).sum(axis=1))
    allowed = _ALLOWED[label, attribute + 1]
    notes = (  # kind, field, mask, the value shown
        ("translation_inf", "translation", np.isinf(boxes.translation).any(axis=1), boxes.translation),
        ("size_inf", "size", np.isinf(boxes.size).any(axis=1), boxes.size),
        ("rotation_inf", "rotation", ~rotation_finite, boxes.rotation),
        ("rotation_zero", "rotation", rotation_finite & (norm == 0), boxes.rotation),
        ("rotation_norm", "rotation", rotation_finite & (norm > 0) & (np.abs(norm - 1) > QUATERNION_NORM_TOL),
         norm),
        ("velocity_inf", "velocity", np.isinf(boxes.velocity).any(axis=1), boxes.velocity),
        ("score_range", "detection_score", boxes.score > 1, boxes.score),
        ("attribute_class", "attribute_name", ~allowed, boxes.attribute),
    )
    for kind, field, mask, value in notes:
        i = first(mask)
        if i is not None:
            odd.note(kind, where(i, field), repr(value[i].tolist()), int(mask.sum()))
    odd.warn()


def _check_top(content: Any, source: str, odd: Oddities) -> None:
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
    if isinstance(content["meta"], list):
        odd.note("meta_list", f"{source}, field 'meta'", f"a list of {len(content['meta'])}")
    elif not isinstance(content["meta"], dict):
        raise ResultsError(f"{source}, field 'meta': expected an object, got {type(content['meta']).__name__}")


def load_results(path: str | Path, config: DetectionConfig | None = None, *,
                 strict: bool = False) -> tuple[EvalBoxes, dict]:
    """Load and validate a nuScenes detection results JSON file.

    What the devkit evaluates is accepted, with its semantics (a non-unit quaternion is
    normalised, a score above 1 ranks as given, ...), and each kind of oddity is reported once
    as an :class:`~depthlabels.eval.oddities.EvalInputWarning` (count, first sample and box);
    what the devkit refuses is an error (docs/eval.md has the table).

    Parameters
    ----------
    path : str or Path
        The results file: a regular file of at most :data:`MAX_RESULTS_BYTES`.
    config : DetectionConfig, optional
        Supplies ``max_boxes_per_sample`` (default 500).
    strict : bool
        Refuse the oddities too (the first one is the error).

    Returns
    -------
    boxes : EvalBoxes
        The predictions, in the file's order (samples, then boxes).
    meta : dict
        The file's ``meta`` object.

    Raises
    ------
    ResultsError
        If the file is missing, not a regular file, too large, not JSON, or any box is
        malformed (the message names the sample token, the box index and the field).
    """
    with gc_paused():
        return _load_results(path, config, strict)


def _load_results(path: str | Path, config: DetectionConfig | None, strict: bool) -> tuple[EvalBoxes, dict]:
    source = str(path)
    data = read_input(path, limit=MAX_RESULTS_BYTES, error=ResultsError, what="results file", mapped=True)
    max_boxes = 500 if config is None else config.max_boxes_per_sample
    odd = Oddities(source, strict)
    try:
        loaded = _load_buffer(data, source, max_boxes, odd)
    except ResultsError as exc:
        error = exc
    else:
        odd.warn()
        return loaded
    # The traceback's frames hold msgspec.Raw slices of the memory map: drop them, so that the
    # file is not left mapped while the caller holds the error (the message says it all).
    error.__traceback__ = None
    del data
    raise error


def _load_buffer(data: bytes | mmap.mmap, source: str, max_boxes: int, odd: Oddities) -> tuple[EvalBoxes, dict]:
    from ._results_scan import scan_results  # (numba: imported when a file is read)

    scanned = scan_results(data, max_boxes)  # a plain file: one compiled pass, no object per box
    if scanned is not None:
        b = scanned[0]
        if _nothing_to_report(b.translation, b.size, b.rotation, b.velocity, b.score, b.label, b.attribute):
            return scanned
    del scanned
    try:
        top = _TOP_DECODER.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError):
        top = None
    except RecursionError:
        raise ResultsError(f"{source}: {_TOO_DEEP}") from None
    if top is None:
        return _load_plain(bytes(data), source, max_boxes, odd)
    columns = _Columns()
    tokens = list(top.results)
    release = PageRelease(data)
    for start in range(0, len(tokens), _CHUNK):
        chunk = tokens[start:start + _CHUNK]
        raws = [top.results[t] for t in chunk]
        parts = _fast_chunk(chunk, raws, max_boxes)
        if parts is None:  # sample by sample: the plain validator names the problem (or accepts it)
            parts = [_fast_chunk([t], [r], max_boxes) for t, r in zip(chunk, raws)]
            parts = [p[0] if p is not None else _plain_sample(_loads(bytes(r), source), t, source, max_boxes, odd)
                     for p, t, r in zip(parts, chunk, raws)]
        for token, cols in zip(chunk, parts):
            columns.add(token, cols)
        release.upto_end_of(raws[-1])
    return columns.build(), dict(top.meta)


def _loads(data: bytes, source: str) -> Any:
    try:
        return json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{source}: not valid JSON ({exc})") from None
    except RecursionError:
        raise ResultsError(f"{source}: {_TOO_DEEP}") from None


def _load_plain(data: bytes, source: str, max_boxes: int, odd: Oddities) -> tuple[EvalBoxes, dict]:
    content = _loads(data, source)
    _check_top(content, source, odd)
    columns = _Columns()
    for token, boxes in content["results"].items():
        columns.add(token, _plain_sample(boxes, token, source, max_boxes, odd))
    return columns.build(), copy.copy(content["meta"])
