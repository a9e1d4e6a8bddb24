"""Opening the dataset files a user names: regular files only, of a bounded size.

A path that is not a regular file (``/dev/zero``, a FIFO, a directory) would be read without
bound or block forever; a file larger than its kind's limit would exhaust memory before any
check could speak. Both are refused with a :class:`~depthlabels.errors.DatasetError` naming the
file, before it is opened (a FIFO is never opened, so nothing blocks).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

from ..errors import DatasetError

__all__ = ["MAX_TABLE_BYTES", "MAX_INFO_BYTES", "MAX_SPLIT_BYTES", "open_regular", "read_regular"]

#: Largest table JSON read (nuScenes v1.0-trainval's largest, ``sample_data.json``, is ~2 GB).
MAX_TABLE_BYTES = 16 << 30
#: Largest info pkl read (mmdet3d's trainval infos are ~0.5 GB).
MAX_INFO_BYTES = 8 << 30
#: Largest split file / ``splits.json`` read.
MAX_SPLIT_BYTES = 256 << 20


def _check(path: Path, what: str, limit: int, st: os.stat_result) -> None:
    if not stat.S_ISREG(st.st_mode):
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise DatasetError(f"{path}: {what} is {kind}, not a regular file; refused")
    if st.st_size > limit:
        raise DatasetError(f"{path}: {what} of {st.st_size} bytes is beyond the limit of {limit} bytes; refused")


def open_regular(path: str | Path, what: str, limit: int) -> BinaryIO:
    """Open ``path`` for binary reading if it is a regular file of at most ``limit`` bytes.

    Raises
    ------
    FileNotFoundError
        The file does not exist (callers word their own message).
    DatasetError
        Not a regular file, too large, or unreadable (the message names the file and ``what``).
    """
    path = Path(path)
    try:
        _check(path, what, limit, os.stat(path))  # before opening: a FIFO would block in open()
        file = open(path, "rb")
    except (FileNotFoundError, DatasetError):
        raise
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    try:
        _check(path, what, limit, os.fstat(file.fileno()))  # the file opened is the file checked
    except BaseException:
        file.close()
        raise
    return file


def read_regular(path: str | Path, what: str, limit: int) -> bytes:
    """The bytes of ``path`` (see :func:`open_regular`); at most ``limit`` are ever read."""
    with open_regular(path, what, limit) as file:
        try:
            # read(n) allocates n bytes up front: ask for the file's size (+1, to see growth), not the limit
            data = file.read(os.fstat(file.fileno()).st_size + 1)
        except OSError as exc:
            raise DatasetError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > limit:  # grew after the check
        raise DatasetError(f"{path}: {what} is beyond the limit of {limit} bytes; refused")
    return data
