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

from .._kernels.json_results import FIELDS, FULL, OK, PAUSED, powers_of_ten, scan_results_kernel
from ..data.categories import ATTRIBUTE_NAMES, DETECTION_CLASSES
from ._bulk import PageRelease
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


#: The number fields in the kernel's field-code order (FIELDS[:5]), as the outputs are named.
_NUMBERS = ("translation", "size", "rotation", "velocity", "score")

#: Bytes scanned between two releases of the pages read (a memory-mapped file never sits in memory whole).
_WINDOW = 16 << 20


def _scan(buf: np.ndarray, data, samples: int, fixups: int):
    """One scan with room for ``samples`` samples and ``fixups`` fix-ups: (status, outputs...)."""
    boxes = buf.size // _MIN_BOX_BYTES + 1
    # (pages of these are touched only where written)
    out = {"translation": np.empty((boxes, 3), np.uint64), "size": np.empty((boxes, 3), np.uint64),
           "rotation": np.empty((boxes, 4), np.uint64), "velocity": np.empty((boxes, 2), np.uint64),
           "score": np.empty(boxes, np.uint64), "codes": np.empty((boxes, 2), np.int64),
           "num_pts": np.empty(boxes, np.int64)}
    sample_span = np.empty((samples, 2), dtype=np.int64)
    sample_count = np.empty(samples, dtype=np.int64)
    fix = np.empty((fixups, 5), dtype=np.int64)
    state = np.zeros(8, dtype=np.int64)
    release = PageRelease(data)
    keys: list[bytes] = []  # copied while their pages are in memory
    status = PAUSED
    while status == PAUSED:
        status = scan_results_kernel(buf, int(state[1]) + _WINDOW, state, *_tables(), *out.values(), sample_span,
                                     sample_count, fix)
        keys.extend(bytes(buf[a:b]) for a, b in sample_span[len(keys):int(state[2])].tolist())
        release.upto(int(state[1]))
    n_samples, n_boxes, n_fix = (int(v) for v in state[2:5])
    return (status, {k: v[:n_boxes] for k, v in out.items()}, keys, sample_count[:n_samples], fix[:n_fix],
            int(state[5]), int(state[6]))


def scan_results(data, max_boxes: int) -> tuple[EvalBoxes, dict] | None:
    """Predictions and ``meta`` of a results file's bytes, or None when this path does not read it.

    The values are not checked (finite, sizes > 0, ...): the caller does, as for its own fast path.

    Parameters
    ----------
    data : bytes or mmap.mmap
        The file's content (a map's pages are released as they are read).
    max_boxes : int
        Boxes allowed per sample (more: None).
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size == 0:
        return None
    status, *out = _scan(buf, data, buf.size // 2000 + 64, 1 << 16)
    if status == FULL:  # more samples or fix-ups than guessed: once more with room for any
        status, *out = _scan(buf, data, buf.size // 6 + 1, (buf.size // _MIN_BOX_BYTES + 1) * 13)
    if status != OK:
        return None
    columns, keys, sample_count, fixups, meta_start, meta_end = out
    try:
        tokens = [key.decode() for key in keys]
        meta = msgspec.json.decode(buf[meta_start:meta_end])
    except (UnicodeDecodeError, msgspec.DecodeError, RecursionError):
        return None
    if not tokens or len(set(tokens)) != len(tokens) or not isinstance(meta, dict) or \
            int(sample_count.max()) > max_boxes:
        return None
    values = {name: columns[name].view(np.float64) for name in _NUMBERS}
    for box, field, k, start, end in fixups.tolist():
        column = values[_NUMBERS[field]]
        value = float(bytes(buf[start:end]))
        if column.ndim == 1:
            column[box] = value
        else:
            column[box, k] = value
    codes = columns["codes"]
    return EvalBoxes(
        sample_tokens=tuple(tokens), sample=np.repeat(np.arange(len(tokens), dtype=np.int64), sample_count),
        translation=values["translation"], size=values["size"], rotation=values["rotation"],
        velocity=values["velocity"], score=values["score"], label=codes[:, 0].astype(np.int16),
        attribute=(codes[:, 1] - 1).astype(np.int8),  # row 0 of the names is "": -1
        num_pts=columns["num_pts"]), meta
