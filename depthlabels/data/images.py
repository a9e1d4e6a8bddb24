"""Camera images: read with OpenCV, without OpenCV's own log lines.

``cv2.imread`` of a missing or unreadable file returns None and prints
``[ WARN:0@...] global loadsave.cpp ... imread_(...): can't open/read file`` on stderr itself.
:func:`load_image` checks the file first, raises a :class:`~depthlabels.errors.DatasetError`
naming it, and silences OpenCV's log while it decodes.
"""

from __future__ import annotations

import contextlib
import os
import threading
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import DatasetError

__all__ = ["load_image"]

_LOG_LOCK = threading.Lock()
_silenced_depth = 0  # threads inside _opencv_log_silenced
_previous_level = 0  # OpenCV's log level before the first of them entered


def load_image(path: str | Path) -> np.ndarray:
    """Read a camera image file.

    Parameters
    ----------
    path : str or Path
        A JPEG / PNG (any format OpenCV decodes).

    Returns
    -------
    ndarray of shape (H, W, 3), uint8
        The image in BGR channel order (as ``cv2.imread`` returns it), rows top to bottom.

    Raises
    ------
    DatasetError
        The file is missing, not readable, or not an image OpenCV can decode (the message names it).
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: cannot read the camera image: no such file")
    if not os.access(path, os.R_OK):
        raise DatasetError(f"{path}: cannot read the camera image: permission denied")
    with _opencv_log_silenced():
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: cannot read the camera image: not an image OpenCV can decode")
    return image


@contextlib.contextmanager
def _opencv_log_silenced() -> Iterator[None]:
    """OpenCV's (process-wide) log level set to silent while any thread is in the block, then restored."""
    from cv2.utils import logging as cv_logging

    global _silenced_depth, _previous_level
    with _LOG_LOCK:
        if _silenced_depth == 0:
            _previous_level = cv_logging.getLogLevel()
            cv_logging.setLogLevel(cv_logging.LOG_LEVEL_SILENT)
        _silenced_depth += 1
    try:
        yield
    finally:
        with _LOG_LOCK:
            _silenced_depth -= 1
            if _silenced_depth == 0:
                cv_logging.setLogLevel(_previous_level)
