"""``sample_annotation`` decoded into columns, for the evaluation's ground truth.

The devkit reads every annotation into an object; the evaluation needs ten of their fields for
~1 M annotations, so :class:`AnnotationColumns` turns chunks of records into int64 / float64
columns (links between annotations as rows, categories as class codes), and
:func:`velocities` is the devkit's ``box_velocity`` over those columns at once.
"""

from __future__ import annotations

from itertools import chain, repeat
from operator import attrgetter
from pathlib import Path

import msgspec
import numpy as np

from ..data.nuscenes import record_error
from ..data.categories import ATTRIBUTE_NAMES, CATEGORY_TO_DETECTION, DETECTION_CLASSES
from ..data.gt_rules import box_velocities
from .config import BIKE_RACK_CATEGORY

__all__ = ["Annotation", "AnnotationColumns", "velocities", "OTHER", "RACK"]

_LABEL = {name: i for i, name in enumerate(DETECTION_CLASSES)}
_ATTR = {name: i for i, name in enumerate(ATTRIBUTE_NAMES)}


def velocities(prev: np.ndarray, nxt: np.ndarray, stamp: np.ndarray, translation: np.ndarray,
                max_time_diff: float = 1.5) -> np.ndarray:
    """The devkit's ``box_velocity`` (xy) of every annotation at once.

    Centred difference of the previous and next annotation (one side when only one exists; NaN
    when neither, or when the time difference exceeds ``max_time_diff``, doubled for a centred
    difference).

    Parameters
    ----------
    prev, nxt : ndarray of shape (N,), int64
        Row of the previous / next annotation of the instance (-1: none, or absent from the
        table, as the reader's ``box_velocity``).
    stamp : ndarray of shape (N,), int64
        Timestamp (microseconds) of each annotation's sample.
    translation : ndarray of shape (N, 3), float64
        Box centres (m, global frame).
    max_time_diff : float
        Largest time gap (s) of a one-sided difference.

    Returns
    -------
    ndarray of shape (N, 2), float64
        ``(vx, vy)`` in m/s, global frame; NaN where unknown.
    """
    return box_velocities(prev, nxt, stamp, translation, max_time_diff)[:, :2]  # the readers' one definition


class Annotation(msgspec.Struct, gc=False):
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
OTHER, RACK = -1, -2


class AnnotationColumns:
    """``sample_annotation`` as columns, built chunk by chunk (no per-record object survives).

    ``tokens`` is the list of record tokens (for messages), ``row`` maps a token to its row.
    The columns are lists of per-chunk arrays until :meth:`finish`: ``prev`` / ``next`` (row
    of the linked annotation; -1 none or absent from the table), ``sample`` (row in
    ``tables.records("sample")``), ``code`` (detection class index, ``OTHER`` or ``RACK``),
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
                                   else RACK if c.name == BIKE_RACK_CATEGORY else OTHER)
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
        """Append a chunk of records (``Annotation`` or the reader's ``SampleAnnotation`` Structs).

        ``fixed_width``: the decoder already checked the lengths of the box fields (``Annotation``).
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
