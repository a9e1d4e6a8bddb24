"""Whole shards of the small geometry arrays, decoded and verified once, kept in a bounded per-process cache.

Reading one sample's geometry chunk by chunk costs ~4 ``pread`` + checksum + decode calls
(~45 µs); training reads every sample of every shard each epoch. A :class:`ShardCache` holds,
per (array, shard), the decoded inner chunks of the whole shard in one array, so a later read
of any sample of that shard is a slice.

Verification happens when a shard is decoded: every inner chunk's crc32c and decoded size is
checked then (the shard index was checked when the file was opened). A chunk that fails is not
cached: it is listed in :attr:`DecodedShard.bad` and reads that touch it go to the uncached
path, which raises the sample's ``StoreError`` (or reads a repaired file). Damage done to a
file after its shard was decoded is not seen by this process (it keeps serving the bytes it
verified); a fresh ``open_targets`` or :meth:`TargetStore.verify` (which bypasses the cache)
reads the file again.

Memory is bounded by ``limit`` bytes of decoded arrays. Shards are admitted until the next one
would exceed the limit and never evicted: under random access an LRU over a store larger than
the limit would decode a whole shard for almost every read, whereas here a read of a shard that
did not fit costs what it costs without a cache.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from ._shards import ChunkError, decode_chunk
from ._spec import ArrayLayout

__all__ = ["DEFAULT_GEOMETRY_CACHE_BYTES", "DecodedShard", "ShardCache", "decode_shard", "decoded_nbytes"]

#: Default bound of a reader's geometry cache: 256 MiB. The decoded geometry of a trainval store
#: (34,000 samples, ~35 boxes each) is ~180 MB: ~1.5 kB cameras + 0.26 kB poses + 0.14 kB
#: sample info per sample + 104 B per 3D box (rows up to a shard's last written inner chunk).
DEFAULT_GEOMETRY_CACHE_BYTES = 256 << 20
_EMPTY = 2**64 - 1


@dataclasses.dataclass(frozen=True)
class DecodedShard:
    """One shard of an array, decoded.

    Attributes
    ----------
    values : ndarray (R, *item_shape), read-only
        Inner chunk ``k`` is ``values[k * rows : (k + 1) * rows]`` (``rows`` = the layout's rows per
        inner chunk, 1 for per-sample arrays); R stops at the last written inner chunk.
    bad : frozenset of int
        Inner chunks that were never written or failed verification (their rows are zeros).
    """

    values: np.ndarray
    bad: frozenset[int]

    def holds(self, first: int, last: int, rows: int) -> bool:
        """Whether inner chunks ``first..last`` were all decoded intact."""
        if (last + 1) * rows > len(self.values):
            return False
        return not self.bad or not any(k in self.bad for k in range(first, last + 1))


def decoded_nbytes(index: np.ndarray, layout: ArrayLayout) -> int:
    """Bytes :func:`decode_shard` allocates for a shard whose index is ``index``."""
    written = np.flatnonzero(index[:, 0] != np.uint64(_EMPTY))
    count = int(written[-1]) + 1 if len(written) else 0
    return count * int(np.prod(layout.inner_shape(), dtype=np.int64)) * layout.dtype.itemsize


def decode_shard(fd: int, index: np.ndarray, layout: ArrayLayout) -> DecodedShard:
    """Decode every inner chunk of an open shard file whose verified index is ``index`` (n_inner, 2).

    The data section is read with one ``pread``; each chunk goes through :func:`decode_chunk`
    (checksum, decompression, size), exactly as a single read does.
    """
    offsets, sizes = index[:, 0], index[:, 1]
    written = np.flatnonzero(offsets != np.uint64(_EMPTY))
    inner = layout.inner_shape()
    rows = inner[0]
    count = int(written[-1]) + 1 if len(written) else 0
    values = np.zeros((count * rows, *layout.item_shape), dtype=layout.dtype)
    bad = set(range(count)) - set(written.tolist())
    if len(written):
        start = int(offsets[written].min())
        data = os.pread(fd, int((offsets[written] + sizes[written]).max()) - start, start)
        if layout.compressor is None and _decode_packed(data, offsets, sizes, layout, values):
            values.setflags(write=False)
            return DecodedShard(values, frozenset())
        view = memoryview(data)
        for k, offset, nbytes in zip(written.tolist(), offsets[written].tolist(), sizes[written].tolist()):
            chunk = view[offset - start:offset - start + nbytes]
            if len(chunk) != nbytes:
                bad.add(k)  # short read: the file shrank under us
                continue
            try:
                values[k * rows:(k + 1) * rows] = decode_chunk(chunk, layout.dtype, inner, layout.compressor)
            except ChunkError:
                bad.add(k)
    values.setflags(write=False)
    return DecodedShard(values, frozenset(bad))


def _decode_packed(data: bytes, offsets: np.ndarray, sizes: np.ndarray, layout: ArrayLayout,
                   values: np.ndarray) -> bool:
    """The common case of an uncompressed array, fast: every inner chunk written, in order, back to back
    (as the writer lays them out). Each chunk's crc32c is checked as :func:`decode_chunk` does; False
    (nothing decided) when the layout is not that one or any chunk fails, so the chunk-by-chunk path runs."""
    import google_crc32c

    n = len(offsets)
    want = values.nbytes // n if n else 0
    if n == 0 or not np.little_endian or len(data) != n * (want + 4) or not np.all(sizes == want + 4):
        return False
    if not np.array_equal(offsets - offsets[0], np.arange(n, dtype=np.uint64) * np.uint64(want + 4)):
        return False
    rows = np.frombuffer(data, dtype=np.uint8).reshape(n, want + 4)
    stored = rows[:, want:].copy().view("<u4").ravel().tolist()
    view = memoryview(data)
    step = want + 4
    for k in range(n):
        if google_crc32c.value(view[k * step:k * step + want]) != stored[k]:
            return False
    values.reshape(-1).view(np.uint8)[:] = rows[:, :want].reshape(-1)
    return True


class ShardCache:
    """Decoded shards by (array name, shard), at most ``limit`` bytes of them (see the module docstring)."""

    def __init__(self, limit: int) -> None:
        self.limit = int(limit)
        self.nbytes = 0
        self._shards: dict[tuple[str, int], DecodedShard] = {}
        self._full: set[tuple[str, int]] = set()  # shards that did not fit: never decoded again

    def get(self, key: tuple[str, int]) -> DecodedShard | None:
        return self._shards.get(key)

    def fits(self, key: tuple[str, int], nbytes: int) -> bool:
        """Whether a shard of ``nbytes`` decoded bytes may be admitted (remembers a refusal)."""
        if key in self._full:
            return False
        if self.nbytes + nbytes > self.limit:
            self._full.add(key)
            return False
        return True

    def add(self, key: tuple[str, int], shard: DecodedShard) -> None:
        self._shards[key] = shard
        self.nbytes += shard.values.nbytes
