"""``sample_annotation`` held as columns: what :class:`~depthlabels.data.nuscenes.NuScenesTables` keeps.

The table is the largest the tools read (1.1 M records in trainval). As decoded records
(``msgspec.Struct`` with six token strings and three tuples of floats) it takes ~1.3 kB per
annotation; as columns ~170 B: tokens as one fixed-width bytes array (found through a sorted
array of their hashes, no dict), references as int32 rows into the tables they point to, the
box as float64 arrays.
The file is decoded a chunk at a time (:func:`~depthlabels.data._tables.decode_chunks`), so
neither the file nor the records exist at once. A record is rebuilt, as the schema's
:class:`~depthlabels.data._tables.SampleAnnotation`, when one is asked for.

References are checked while the columns are built (a dangling ``sample_token``,
``instance_token``, ``visibility_token`` or attribute token is a DatasetError naming the
record). What the columns cannot hold is kept beside them, so that a rebuilt record equals the
decoded one: box fields of the wrong length (reported when their sample is loaded), more than
one attribute, and ``prev`` / ``next`` links to annotations absent from the table.
"""

from __future__ import annotations

from itertools import chain
from operator import attrgetter
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from ..errors import ConfigError
from ._tables import SampleAnnotation, decode_chunks, record_error

__all__ = ["AnnotationColumns"]


_WIDTHS = {"translation": 3, "size": 3, "rotation": 4}


def _encoded(tokens: Sequence[str]) -> np.ndarray:
    """Tokens as a fixed-width bytes array (UTF-8; numpy strips trailing NULs, tokens have none)."""
    if not tokens:
        return np.zeros(0, dtype="S1")
    lengths = np.fromiter(map(len, tokens), dtype=np.int64, count=len(tokens))
    width = int(lengths.max())
    joined = "".join(tokens)
    if width and joined.isascii() and ((lengths == width) | (lengths == 0)).all():
        # one length (nuScenes: 32 hex digits) or empty (a link to none): one join, no bytes per token
        out = np.zeros(len(tokens), dtype=f"S{width}")
        out[lengths == width] = np.frombuffer(joined.encode("ascii"), dtype=f"S{width}")
        return out
    return np.array([t.encode() for t in tokens], dtype=bytes)


class AnnotationColumns:
    """The ``sample_annotation`` table of a dataroot, as columns (row = position in the file).

    Parameters
    ----------
    path : Path
        ``DATAROOT/VERSION/sample_annotation.json``.
    samples, instances, visibilities, attributes : sequence of str
        Tokens of the ``sample``, ``instance``, ``visibility`` and ``attribute`` records, in
        their tables' order: the references are stored as rows into these.

    Attributes
    ----------
    sample, instance : ndarray of shape (N,), int32
        Row of each annotation's sample / instance.
    visibility, attribute : ndarray of shape (N,), int32
        Row of its visibility record and of its first attribute; -1 when none.
    prev, next : ndarray of shape (N,), int32
        Row of the previous / next annotation of the instance; -1 when none or absent from
        the table.
    translation, size, rotation : ndarray of shape (N, 3), (N, 3), (N, 4), float64
        Global centre (m), ``w, l, h`` (m), ``w, x, y, z`` quaternion, as in the file; NaN rows
        where the file's value has another length (the record keeps the file's value).
    num_lidar_pts, num_radar_pts : ndarray of shape (N,), int64

    Raises
    ------
    DatasetError
        Errors of the table's decoding, a duplicate token, or a dangling reference (names the
        file, the record token and the field).
    """

    def __init__(self, path: Path, samples: Sequence[str], instances: Sequence[str], visibilities: Sequence[str],
                 attributes: Sequence[str]) -> None:
        self.path = path
        self._targets = {"sample_token": list(samples), "instance_token": list(instances),
                         "visibility_token": list(visibilities), "attribute_tokens": list(attributes)}
        lookups = {field: {token: i for i, token in enumerate(tokens)} for field, tokens in self._targets.items()}
        lookups["visibility_token"][""] = -1  # no visibility (Lyft)
        # rows: fewer than one per 200 bytes of file (a nuScenes record is ~500 B); more is grown into
        try:
            size = path.stat().st_size
        except OSError:  # the decoder names the missing / unreadable file
            size = 0
        parts = _Growing(size // 200 + 1024)
        self._odd: dict[int, dict[str, Any]] = {}  # row -> fields the columns cannot hold
        self._attribute_tuples: dict[tuple, int] | None = None
        first = 0
        for records in decode_chunks(path, "sample_annotation", SampleAnnotation):
            self._add(records, first, parts, lookups)
            first += len(records)
        self._finish(parts, first)

    # -- building ------------------------------------------------------------------------------
    def _rows(self, records: list, field: str, lookup: dict[str, int], target: str) -> np.ndarray:
        try:
            return np.fromiter(map(lookup.__getitem__, map(attrgetter(field), records)), dtype=np.int32,
                               count=len(records))
        except KeyError:
            bad = next(r for r in records if getattr(r, field) not in lookup)
            raise record_error(self.path, bad.token, field, f"points to {target} {getattr(bad, field)!r}, which "
                               f"is not in {target}.json") from None

    def _attributes(self, records: list, first: int, attributes: dict[str, int]) -> np.ndarray:
        """(n,) int32 row of each record's first attribute (-1: none); several are kept beside."""
        values = list(map(attrgetter("attribute_tokens"), records))
        if self._attribute_tuples is None:  # () and the one-attribute tuples: one lookup per record
            self._attribute_tuples = {(token,): row for token, row in attributes.items()}
            self._attribute_tuples[()] = -1
        try:
            return np.fromiter(map(self._attribute_tuples.__getitem__, values), dtype=np.int32, count=len(values))
        except KeyError:  # several attributes, or a dangling one: record by record
            pass
        attribute = np.full(len(values), -1, dtype=np.int32)
        for i, tokens in enumerate(values):
            if not tokens:
                continue
            for token in tokens:
                if token not in attributes:
                    raise record_error(self.path, records[i].token, "attribute_tokens",
                                       f"points to attribute {token!r}, which is not in attribute.json")
            attribute[i] = attributes[tokens[0]]
            if len(tokens) > 1:
                self._odd.setdefault(first + i, {})["attribute_tokens"] = tokens
        return attribute

    def _add(self, records: list, first: int, parts: "_Growing", lookups: dict[str, dict]) -> None:
        n = len(records)
        tokens = list(map(attrgetter("token"), records))
        parts.append("token", _encoded(tokens))
        parts.append("hash", np.fromiter(map(hash, tokens), dtype=np.int64, count=n))
        parts.append("sample", self._rows(records, "sample_token", lookups["sample_token"], "sample"))
        parts.append("instance", self._rows(records, "instance_token", lookups["instance_token"], "instance"))
        parts.append("visibility", self._rows(records, "visibility_token", lookups["visibility_token"],
                                              "visibility"))
        parts.append("attribute", self._attributes(records, first, lookups["attribute_tokens"]))
        for column in ("prev", "next"):
            links = list(map(attrgetter(column), records))
            parts.append(f"{column}_token", _encoded(links))
            parts.append(f"{column}_hash", np.fromiter(map(hash, links), dtype=np.int64, count=n))
        for field, width in _WIDTHS.items():
            values = list(map(attrgetter(field), records))
            if (np.fromiter(map(len, values), dtype=np.int64, count=n) == width).all():
                parts.append(field, np.fromiter(chain.from_iterable(values), dtype=np.float64,
                                                count=n * width).reshape(n, width))
                continue
            column = np.full((n, width), np.nan)
            for i, v in enumerate(values):
                if len(v) == width:
                    column[i] = v
                else:
                    self._odd.setdefault(first + i, {})[field] = v
            parts.append(field, column)
        for field in ("num_lidar_pts", "num_radar_pts"):
            parts.append(field, np.fromiter(map(attrgetter(field), records), dtype=np.int64, count=n))

    def _finish(self, parts: "_Growing", n: int) -> None:
        joined = parts.take

        self.tokens = joined("token", np.zeros(0, dtype="S1"))
        hashes = joined("hash", np.zeros(0, dtype=np.int64))
        self._order = np.argsort(hashes, kind="stable").astype(np.int32)
        self._sorted_hash = hashes[self._order]
        del hashes
        same = np.flatnonzero(self._sorted_hash[1:] == self._sorted_hash[:-1])
        for i in same.tolist():  # equal hashes: the same token, or (rarely) a collision
            a, b = self.tokens[self._order[i]], self.tokens[self._order[i + 1]]
            if a == b:
                raise record_error(self.path, a.decode(), "token", "duplicate token")
        for name in ("sample", "instance", "visibility", "attribute"):
            setattr(self, name, joined(name, np.zeros(0, dtype=np.int32)))
        for column in ("prev", "next"):
            links = joined(f"{column}_token", np.zeros(0, dtype="S1"))
            rows = np.where(links == b"", -1, self._find(joined(f"{column}_hash", np.zeros(0, np.int64)), links))
            rows = rows.astype(np.int32)
            absent = np.flatnonzero((rows < 0) & (links != b""))
            for i in absent.tolist():
                self._odd.setdefault(i, {})[column] = links[i].decode()
            setattr(self, column, rows)
        self.absent_links = sum(1 for odd in self._odd.values() for key in ("prev", "next") if key in odd)
        for field, width in _WIDTHS.items():
            setattr(self, field, joined(field, np.zeros((0, width))))
        for field in ("num_lidar_pts", "num_radar_pts"):
            setattr(self, field, joined(field, np.zeros(0, dtype=np.int64)))
        order = np.argsort(self.sample, kind="stable")  # the rows of each sample, in table order
        self._by_sample = order.astype(np.int32)
        self._sample_start = np.searchsorted(self.sample[order], np.arange(len(self._targets["sample_token"]) + 1))

    # -- lookups ---------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.tokens)

    def find(self, tokens: Sequence[str]) -> np.ndarray:
        """(K,) int32 rows of ``tokens``; -1 where a token is not in the table."""
        tokens = [str(t) for t in tokens]
        return self._find(np.fromiter(map(hash, tokens), dtype=np.int64, count=len(tokens)), _encoded(tokens))

    def _find(self, hashes: np.ndarray, keys: np.ndarray) -> np.ndarray:
        """Rows of the tokens ``keys`` (bytes) whose ``hash()`` of the str is ``hashes``; -1 absent."""
        size = len(self._sorted_hash)
        if size == 0 or len(keys) == 0:
            return np.full(len(keys), -1, dtype=np.int32)
        at = np.searchsorted(self._sorted_hash, hashes)
        clipped = np.minimum(at, size - 1)
        rows = self._order[clipped]
        same_hash = (at < size) & (self._sorted_hash[clipped] == hashes)
        found = same_hash & (self.tokens[rows] == keys)
        out = np.where(found, rows, -1).astype(np.int32)
        # a hash shared by several tokens: the first one found may be another token, look along the run
        for i in np.flatnonzero(same_hash & ~found).tolist():
            j = int(at[i])
            while j < size and self._sorted_hash[j] == hashes[i]:
                if self.tokens[self._order[j]] == keys[i]:
                    out[i] = self._order[j]
                    break
                j += 1
        return out

    def irregular(self, field: str) -> np.ndarray:
        """(K,) int64 rows, ascending, whose ``field`` the columns cannot hold.

        ``field`` is ``"translation"``, ``"size"`` or ``"rotation"`` (a value of another length:
        the column's row is NaN) or ``"attribute_tokens"`` (more than one: the column holds the
        first). :meth:`record` gives the file's value.
        """
        if field not in (*_WIDTHS, "attribute_tokens"):
            raise ConfigError(f"irregular: field {field!r}: expected one of {[*_WIDTHS, 'attribute_tokens']}")
        return np.array(sorted(row for row, odd in self._odd.items() if field in odd), dtype=np.int64)

    def row(self, token: str) -> int:
        """Row of ``token``; -1 when absent."""
        return int(self.find([token])[0])

    def rows_of_sample(self, sample_row: int) -> np.ndarray:
        """(K,) int32 rows of the annotations of a sample (by its row in ``sample``), in table order."""
        return self._by_sample[self._sample_start[sample_row]:self._sample_start[sample_row + 1]]

    def record(self, row: int) -> SampleAnnotation:
        """Row ``row`` rebuilt as the schema's record (equal to what the decoder would make)."""
        odd = self._odd.get(row, {})
        attribute = int(self.attribute[row])
        visibility = int(self.visibility[row])
        targets = self._targets

        def link(column: str) -> str:
            target = int(getattr(self, column)[row])
            return self.tokens[target].decode() if target >= 0 else odd.get(column, "")

        return SampleAnnotation(
            token=self.tokens[row].decode(),
            sample_token=targets["sample_token"][self.sample[row]],
            instance_token=targets["instance_token"][self.instance[row]],
            translation=odd["translation"] if "translation" in odd else tuple(self.translation[row].tolist()),
            size=odd["size"] if "size" in odd else tuple(self.size[row].tolist()),
            rotation=odd["rotation"] if "rotation" in odd else tuple(self.rotation[row].tolist()),
            visibility_token=targets["visibility_token"][visibility] if visibility >= 0 else "",
            attribute_tokens=odd.get("attribute_tokens") or (
                (targets["attribute_tokens"][attribute],) if attribute >= 0 else ()),
            prev=link("prev"),
            next=link("next"),
            num_lidar_pts=int(self.num_lidar_pts[row]),
            num_radar_pts=int(self.num_radar_pts[row]),
        )

    def token_rows(self) -> Mapping[str, int]:
        """A read-only token -> row mapping over the columns (no dict is built)."""
        return _TokenRows(self)

    def records(self) -> "_Records":
        """Every record, rebuilt on access: a read-only sequence in row order."""
        return _Records(self)


class _Growing:
    """Columns filled a chunk at a time, in arrays allocated once and grown by doubling.

    Per-chunk arrays joined at the end would leave the process's heap full of freed chunks
    (~300 MB of resident memory at trainval size); one large allocation per column is mapped
    memory of which only the rows written become resident, and is returned to the system when freed.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.arrays: dict[str, np.ndarray] = {}
        self.lengths: dict[str, int] = {}

    def append(self, name: str, values: np.ndarray) -> None:
        array = self.arrays.get(name)
        start = self.lengths.get(name, 0)
        stop = start + len(values)
        if array is None or stop > len(array) or array.dtype != np.promote_types(array.dtype, values.dtype):
            size = max(stop, self.capacity if array is None else 2 * len(array) if stop > len(array) else len(array))
            dtype = values.dtype if array is None else np.promote_types(array.dtype, values.dtype)
            grown = np.empty((size, *values.shape[1:]), dtype=dtype)
            if array is not None:
                grown[:start] = array[:start]
            array = self.arrays[name] = grown
        array[start:stop] = values
        self.lengths[name] = stop

    def take(self, name: str, empty: np.ndarray) -> np.ndarray:
        """The rows written of column ``name`` (a view; the unwritten rest is never touched), or ``empty``."""
        array = self.arrays.pop(name, None)
        return empty if array is None else array[:self.lengths[name]]


class _TokenRows(Mapping):
    def __init__(self, columns: AnnotationColumns) -> None:
        self._columns = columns

    def __getitem__(self, token: str) -> int:
        row = self._columns.row(token) if isinstance(token, str) else -1
        if row < 0:
            raise KeyError(token)
        return row

    def __contains__(self, token: object) -> bool:
        return isinstance(token, str) and self._columns.row(token) >= 0

    def __iter__(self) -> Iterator[str]:
        return (t.decode() for t in self._columns.tokens)

    def __len__(self) -> int:
        return len(self._columns)


class _Records(Sequence):
    def __init__(self, columns: AnnotationColumns) -> None:
        self._columns = columns

    def __len__(self) -> int:
        return len(self._columns)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self._columns.record(i) for i in range(*index.indices(len(self)))]
        if not -len(self) <= index < len(self):
            raise IndexError(index)
        return self._columns.record(index % len(self))

    def __iter__(self) -> Iterator[SampleAnnotation]:
        return (self._columns.record(i) for i in range(len(self)))
