"""The bytes of zarr v3 shards and chunks, written and read directly (no zarr call per sample).

A shard file (zarr's ``sharding_indexed`` codec, ``index_location: end``) is the inner chunks
one after another, then the index: ``n`` pairs ``(offset, nbytes)`` as little-endian uint64
(``2**64 - 1`` twice for an inner chunk that was never written), then the crc32c of the
index bytes (uint32, little-endian). An inner chunk is ``blosc(array bytes) + crc32c`` (the
inner codecs ``bytes`` / ``blosc`` / ``crc32c``). zarr-python reads these files as written
(tests/store/test_layout.py checks it), but reading them here costs one ``pread`` per inner
chunk instead of zarr's per-call machinery, and every failure names what it found.
"""

from __future__ import annotations

import functools
import math
import os
import uuid
from pathlib import Path

import numpy as np

__all__ = ["ChunkError", "ShardFile", "crc32c", "encode_chunk", "decode_chunk", "read_index", "write_file_atomic"]

_EMPTY = np.uint64(2**64 - 1)


class ChunkError(Exception):
    """A chunk or shard that is missing, truncated or damaged (the reader turns it into StoreError)."""


def crc32c(data) -> int:
    """CRC-32C (Castagnoli) of a bytes-like object."""
    import google_crc32c

    return int(google_crc32c.value(bytes(data) if isinstance(data, memoryview) else data))


@functools.lru_cache(maxsize=None)
def _blosc(cname: str, clevel: int, shuffle: str):
    from numcodecs import Blosc

    modes = {"noshuffle": Blosc.NOSHUFFLE, "shuffle": Blosc.SHUFFLE, "bitshuffle": Blosc.BITSHUFFLE}
    return Blosc(cname=cname, clevel=clevel, shuffle=modes[shuffle], blocksize=0)


def encode_chunk(values: np.ndarray, compressor: dict | None) -> bytes:
    """The stored bytes of one (inner) chunk: C-order little-endian bytes, blosc-compressed when
    ``compressor`` is given, then their crc32c appended (4 bytes, little-endian)."""
    raw = np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<"))
    body = bytes(_blosc(**compressor).encode(raw)) if compressor else raw.tobytes()
    return body + crc32c(body).to_bytes(4, "little")


def decode_chunk(data: bytes, dtype: np.dtype, shape: tuple[int, ...], compressor: dict | None) -> np.ndarray:
    """Inverse of :func:`encode_chunk`; ChunkError when the checksum or the decoded size is wrong."""
    if len(data) < 4:
        raise ChunkError(f"chunk of {len(data)} bytes is truncated")
    body, stored = data[:-4], int.from_bytes(data[-4:], "little")
    if crc32c(body) != stored:
        raise ChunkError("checksum mismatch (crc32c): the chunk is damaged")
    if compressor:
        from numcodecs import blosc

        try:
            body = blosc.decompress(body)
        except (RuntimeError, ValueError) as exc:
            raise ChunkError(f"cannot decompress ({exc})") from None
    want = math.prod(shape) * dtype.itemsize
    if len(body) != want:
        raise ChunkError(f"decoded {len(body)} bytes, expected {want}")
    return np.frombuffer(body, dtype=dtype.newbyteorder("<")).reshape(shape)


def read_index(fd: int, size: int, n_inner: int) -> np.ndarray:
    """The (n_inner, 2) uint64 ``(offset, nbytes)`` index at the end of a shard file of ``size`` bytes."""
    need = 16 * n_inner + 4
    if size < need:
        raise ChunkError(f"shard file of {size} bytes is truncated (its index alone is {need} bytes)")
    data = os.pread(fd, need, size - need)
    if len(data) != need:
        raise ChunkError("shard file is truncated (short read of its index)")
    body, stored = data[:-4], int.from_bytes(data[-4:], "little")
    if crc32c(body) != stored:
        raise ChunkError("shard index checksum mismatch: the shard file is truncated or damaged")
    index = np.frombuffer(body, dtype="<u8").reshape(n_inner, 2)
    used = index[:, 0] != _EMPTY
    if np.any(index[used, 0] + index[used, 1] > size - need):
        raise ChunkError("shard index points past the chunk data: the shard file is truncated or damaged")
    return index


def read_inner(fd: int, index, k: int) -> bytes:
    """The stored bytes of inner chunk ``k`` of a shard whose :func:`read_index` is ``index`` (an array or
    its ``tolist()``); ChunkError when it was never written."""
    offset, nbytes = index[k]
    if offset == _EMPTY:
        raise ChunkError(f"inner chunk {k} was never written")
    data = os.pread(fd, int(nbytes), int(offset))
    if len(data) != nbytes:
        raise ChunkError(f"inner chunk {k} is truncated")
    return data


def _temp_path(final: Path) -> Path:
    return final.with_name(f"{final.name}.{uuid.uuid4().hex[:12]}.partial")


class ShardFile:
    """A shard being written: inner chunks are appended to a temporary file as they come (memory stays
    flat), and :meth:`commit` writes the index, syncs and renames the file into place: readers
    see the old shard or the whole new one, never a part.
    """

    def __init__(self, final: Path, n_inner: int):
        self.final = Path(final)
        self.final.parent.mkdir(parents=True, exist_ok=True)
        self.temp = _temp_path(self.final)
        self._file = open(self.temp, "wb")
        self._index = np.full((n_inner, 2), _EMPTY, dtype="<u8")
        self._offset = 0
        self.nbytes = 0

    def add(self, k: int, stored: bytes) -> None:
        """Append inner chunk ``k`` (the output of :func:`encode_chunk`)."""
        self._file.write(stored)
        self._index[k] = (self._offset, len(stored))
        self._offset += len(stored)

    def commit(self) -> int:
        """Write the index and its crc32c, fsync, rename into place; returns the file's bytes."""
        body = self._index.tobytes()
        self._file.write(body + crc32c(body).to_bytes(4, "little"))
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.temp, self.final)
        self.nbytes = self._offset + len(body) + 4
        return self.nbytes

    def abort(self) -> None:
        """Drop the temporary file (an exception while filling the shard)."""
        if not self._file.closed:
            self._file.close()
        self.temp.unlink(missing_ok=True)


def write_file_atomic(final: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``final``, fsync, rename into place."""
    final.parent.mkdir(parents=True, exist_ok=True)
    temp = _temp_path(final)
    with open(temp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(temp, final)
