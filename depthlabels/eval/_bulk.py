"""Helpers of the bulk decoders (results JSON, ``sample_annotation``, GT JSON)."""

from __future__ import annotations

import contextlib
import gc
import itertools
import mmap
import os
import stat
from pathlib import Path

import numpy as np

__all__ = ["gc_paused", "stack_rows", "read_input", "PageRelease"]


@contextlib.contextmanager
def gc_paused():
    """Pause the cyclic garbage collector while a loader builds (and drops) many small containers.

    Bulk decoding creates hundreds of thousands of tuples that the collector would scan
    repeatedly, for nothing: none of them forms a cycle. The previous state is restored.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def stack_rows(rows: list, width: int) -> np.ndarray:
    """(N, width) float64 from N tuples of ``width`` numbers (faster than ``np.array`` on tuples)."""
    flat = np.fromiter(itertools.chain.from_iterable(rows), dtype=np.float64, count=len(rows) * width)
    return flat.reshape(len(rows), width)


def read_input(path: str | Path, *, limit: int, error: type[Exception], what: str,
               mapped: bool = False) -> bytes | mmap.mmap:
    """The bytes of an input file, refused unless it is a regular file of at most ``limit`` bytes.

    A device (``/dev/zero``), FIFO or directory would be read without bound, or block: it is an
    ``error`` before any byte is read. ``mapped``: a read-only memory map (no copy) instead of
    the bytes, for a non-empty file.

    Raises
    ------
    error
        Not readable, not a regular file, or larger than ``limit`` (the message names the file).
    """
    source = str(path)
    try:
        with open(path, "rb") as f:
            info = os.fstat(f.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise error(f"{source}: not a regular file (a device, FIFO or directory); give the {what}")
            if info.st_size > limit:
                raise error(f"{source}: {info.st_size} bytes, more than the {limit} bytes a {what} may have")
            if mapped and info.st_size:
                return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            return f.read(info.st_size)  # (a regular file within the limit: read(limit) would reserve the limit)
    except OSError as exc:
        raise error(f"{source}: cannot read the {what} ({exc.strerror or exc})") from None


class PageRelease:
    """Drop the pages of a memory-mapped input that are decoded already (a later read would fault
    them in again), so that the file never sits in memory whole (~150 MB of results at val size).
    A no-op for bytes or where ``madvise`` is missing.

    Parameters
    ----------
    data : bytes or mmap.mmap
        The input :func:`read_input` gave.
    """

    def __init__(self, data: bytes | mmap.mmap) -> None:
        self.data = data if isinstance(data, mmap.mmap) and hasattr(mmap, "MADV_DONTNEED") else None
        self.base = np.frombuffer(data, dtype=np.uint8).ctypes.data if self.data is not None else 0
        self.done = 0

    def upto(self, offset: int) -> None:
        """Release the whole pages before byte ``offset`` of the input."""
        if self.data is None:
            return
        end = offset - offset % mmap.PAGESIZE
        if end > self.done:
            try:
                self.data.madvise(mmap.MADV_DONTNEED, self.done, end - self.done)
            except OSError:
                self.data = None
                return
            self.done = end

    def upto_end_of(self, view) -> None:
        """Release the whole pages before the end of ``view``, a slice of the map (e.g. a ``msgspec.Raw``)."""
        if self.data is not None and len(view):
            self.upto(np.frombuffer(view, dtype=np.uint8).ctypes.data + len(view) - self.base)
