"""The fast path of :func:`~depthlabels.eval.loaders.load_results`: a plain results file → arrays.

A submission written by ``json.dump`` (any separators or indent) in the devkit's layout, is read by one numba pass over its bytes
(:func:`depthlabels._kernels.json_results.scan_results_kernel`): no Python object per box, the
numbers converted exactly as ``float`` does. Anything else (another layout, a string escape, a
NaN literal, an unknown class, a sample token other than its key, ...) returns None, as the loader
does when the values have something to report (a non-unit quaternion, a score above 1, ...): the
loader's general path then names the problem. Both paths give the same arrays for the files this
one reads (tests/eval/test_results_scan.py compares them).
"""

from __future__ import annotations

import functools

import msgspec
import numpy as np

from .._kernels.json_results import FIELDS, FULL, OK, powers_of_ten, scan_results_kernel
from ..data.categories import ATTRIBUTE_NAMES, DETECTION_CLASSES
from .containers import EvalBoxes

__all__ = ["scan_results"]

#: The shortest box the layout allows (8 keys, "car", one-digit numbers): an upper bound on the
#: number of boxes of a file is its length over this.
_MIN_BOX_BYTES = len(b'{"sample_token":"","translation":[0,0,0],"size":[0,0,0],"rotation":[0,0,0,0],'
                     b'"velocity":[0,0],"detection_name":"car","detection_score":0,"attribute_name":""}')


def _padded(names) -> tuple[np.ndarray, np.ndarray]:
    encoded = [name.encode() for name in names]
    table = np.zeros((len(encoded), max(map(len, encoded))), dtype=np.uint8)
    for row, name in enumerate(encoded):
        table[row, :len(name)] = np.frombuffer(name, dtype=np.uint8)
    return table, np.array([len(name) for name in encoded], dtype=np.int64)


@functools.lru_cache(maxsize=1)
def _tables() -> tuple:
    """The kernel's constant inputs: box keys, class names, attribute names ("" first), powers of ten."""
    return (*_padded(FIELDS), *_padded(DETECTION_CLASSES), *_padded(("", *ATTRIBUTE_NAMES)), *powers_of_ten())


def _scan(buf: np.ndarray, samples: int, fixups: int):
    boxes = buf.size // _MIN_BOX_BYTES + 1
    numbers = np.empty((boxes, 13), dtype=np.uint64)  # pages touched only where written
    codes = np.empty((boxes, 2), dtype=np.int64)
    num_pts = np.empty(boxes, dtype=np.int64)
    sample_span = np.empty((samples, 2), dtype=np.int64)
    sample_count = np.empty(samples, dtype=np.int64)
    fix = np.empty((fixups, 4), dtype=np.int64)
    status, n_samples, n_boxes, n_fix, meta_start, meta_end = scan_results_kernel(
        buf, *_tables(), numbers, codes, num_pts, sample_span, sample_count, fix)
    return (status, numbers[:n_boxes], codes[:n_boxes], num_pts[:n_boxes], sample_span[:n_samples],
            sample_count[:n_samples], fix[:n_fix], meta_start, meta_end)


def scan_results(data, max_boxes: int) -> tuple[EvalBoxes, dict] | None:
    """Predictions and ``meta`` of a results file's bytes, or None when this path does not read it.

    The values are not checked (finite, sizes > 0, ...): the caller does, as for its own fast path.

    Parameters
    ----------
    data : bytes or mmap.mmap
        The file's content.
    max_boxes : int
        Boxes allowed per sample (more: None).
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size == 0:
        return None
    status, *out = _scan(buf, buf.size // 2000 + 64, 1 << 16)
    if status == FULL:  # more samples or fix-ups than guessed: once more with room for any
        status, *out = _scan(buf, buf.size // 6 + 1, (buf.size // _MIN_BOX_BYTES + 1) * 13)
    if status != OK:
        return None
    bits, codes, num_pts, sample_span, sample_count, fixups, meta_start, meta_end = out
    try:
        tokens = [bytes(buf[a:b]).decode() for a, b in sample_span.tolist()]
        meta = msgspec.json.decode(buf[meta_start:meta_end])
    except (UnicodeDecodeError, msgspec.DecodeError, RecursionError):
        return None
    if not tokens or len(set(tokens)) != len(tokens) or not isinstance(meta, dict) or \
            int(sample_count.max()) > max_boxes:
        return None
    numbers = bits.view(np.float64)
    for box, column, start, end in fixups.tolist():
        numbers[box, column] = float(bytes(buf[start:end]))
    label = codes[:, 0].astype(np.int16)
    attribute = (codes[:, 1] - 1).astype(np.int8)  # row 0 is "": -1
    translation = np.ascontiguousarray(numbers[:, 0:3])
    size = np.ascontiguousarray(numbers[:, 3:6])
    rotation = np.ascontiguousarray(numbers[:, 6:10])
    velocity = np.ascontiguousarray(numbers[:, 10:12])
    score = np.ascontiguousarray(numbers[:, 12])
    del numbers, bits
    sample = np.repeat(np.arange(len(tokens), dtype=np.int64), sample_count)
    return EvalBoxes(sample_tokens=tuple(tokens), sample=sample, translation=translation, size=size,
                     rotation=rotation, velocity=velocity, label=label, attribute=attribute, score=score,
                     num_pts=np.ascontiguousarray(num_pts)), meta
