"""Validators of the inputs that recur across the package: (H, W) sizes, boxes, ``lidar2img``, points.

Each ``parse_*`` function checks one concept, converts it to the one form the package computes
with, and raises :class:`~depthlabels.errors.ConfigError` (a ``ValueError`` too) with one message
per concept: the argument's name, what was expected and what was received. Public functions call
these first, so the same wrong input gives the same error wherever it is passed.
"""

from __future__ import annotations

import numbers
import re

import numpy as np

from .errors import ConfigError

__all__ = ["parse_image_size", "parse_boxes", "parse_lidar2img", "parse_points"]

_HXW = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def _positive_int(value: object) -> int | None:
    """``value`` as an int when it is a positive integral number (900, 900.0, np.int64(900)), else None."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        return None
    if not float(value).is_integer() or value <= 0:
        return None
    return int(value)


def parse_image_size(value: object, name: str = "image_size", *, image_shape: bool = False) -> tuple[int, int]:
    """An image size as ``(H, W)`` positive integer pixels.

    Parameters
    ----------
    value : (H, W) sequence or array, or str ``"HxW"``
        Height and width in pixels; integral floats (``900.0``) are accepted, ``"512x1408"``
        (case-insensitive ``x``) too.
    name : str, default "image_size"
        The argument's name, used in the error message.
    image_shape : bool, default False
        Also accept mmdet3d's ``img_shape`` forms: ``(H, W, C)``, or a per-camera list of
        ``(H, W)`` / ``(H, W, C)`` that must all be the same size.

    Returns
    -------
    (int, int)

    Raises
    ------
    ConfigError
        Naming ``name``, the expected form and the value received.

    Examples
    --------
    >>> parse_image_size("900x1600"), parse_image_size([900, 1600.0])
    ((900, 1600), (900, 1600))
    >>> parse_image_size([(900, 1600, 3)] * 6, "img_shape", image_shape=True)
    (900, 1600)
    """
    if type(value) is tuple and len(value) == 2 and type(value[0]) is int and type(value[1]) is int \
            and value[0] > 0 and value[1] > 0:
        return value  # the common case, on every call's hot path
    expected = "(H, W) positive integer pixels or 'HxW'"
    if image_shape:
        expected = "(H, W), (H, W, C) or a per-camera list of those (all equal), positive integer pixels"
    if isinstance(value, str):
        match = _HXW.match(value)
        if match is None or int(match[1]) <= 0 or int(match[2]) <= 0:
            raise ConfigError(f"{name}: expected {expected}, got {value!r}")
        return int(match[1]), int(match[2])
    try:
        arr = np.asarray(value, dtype=object)
    except (TypeError, ValueError):  # ragged nesting
        raise ConfigError(f"{name}: expected {expected}, got {value!r}") from None
    if image_shape and arr.ndim == 2 and arr.shape[0] > 0 and arr.shape[1] in (2, 3):
        sizes = {(arr[i, 0], arr[i, 1]) for i in range(arr.shape[0])}
        if len(sizes) > 1:
            raise ConfigError(f"{name}: cameras of different sizes are not supported, got {arr.tolist()}")
        arr = arr[0]
    sizes_ok = arr.ndim == 1 and (arr.shape[0] == 2 or (image_shape and arr.shape[0] == 3))
    height = _positive_int(arr[0]) if sizes_ok else None
    width = _positive_int(arr[1]) if sizes_ok else None
    if height is None or width is None:
        raise ConfigError(f"{name}: expected {expected}, got {value!r}")
    return height, width


def _float_array(value: object, name: str, expected: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected {expected} numbers, got {type(value).__name__} {value!r:.80}") from None


def parse_boxes(value: object, name: str = "boxes", *, allow_nonfinite: bool = False) -> np.ndarray:
    """3D boxes as a C-contiguous ``(N, 7)`` float64 array ``[x, y, z, l, w, h, yaw]``.

    Parameters
    ----------
    value : array_like of shape (N, 7+)
        LiDAR-frame boxes, metres / radians; columns after the seventh (velocity) are dropped.
        An empty 1-D array is N = 0.
    name : str, default "boxes"
        The argument's name, used in the error message.
    allow_nonfinite : bool, default False
        Let NaN / inf through (for the functions that define what a non-finite box does: it is
        never valid, never painted, contains no point). Otherwise a non-finite value is an error.

    Returns
    -------
    ndarray of shape (N, 7), float64

    Raises
    ------
    ConfigError
        Wrong shape, not numbers, or (unless ``allow_nonfinite``) a NaN / inf, naming the row.
    """
    expected = "shape (N, 7) as [x, y, z, l, w, h, yaw]"
    arr = _float_array(value, name, expected)
    if arr.ndim == 1 and arr.size == 0:
        return np.zeros((0, 7))
    if arr.ndim != 2 or arr.shape[1] < 7:
        raise ConfigError(f"{name}: expected {expected}, got {np.shape(value)}")
    arr = np.ascontiguousarray(arr[:, :7])
    if not allow_nonfinite:
        bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        if bad.size:
            raise ConfigError(f"{name}: expected finite values, got NaN/inf in row {int(bad[0])}: "
                              f"{arr[bad[0]].tolist()} ({bad.size} such rows)")
    return arr


def parse_lidar2img(value: object, name: str = "lidar2img") -> np.ndarray:
    """Camera matrices as a C-contiguous ``(M, 4, 4)`` float64 array.

    Parameters
    ----------
    value : array_like of shape (M, 4, 4) or (M, 3, 4), or a single (4, 4) / (3, 4)
        LiDAR → image matrices, ``d·[u, v, 1]ᵀ = T[:3]·[x, y, z, 1]ᵀ``; a (3, 4) gets the row
        ``[0, 0, 0, 1]``; a single matrix is M = 1.
    name : str, default "lidar2img"
        The argument's name, used in the error message.

    Returns
    -------
    ndarray of shape (M, 4, 4), float64

    Raises
    ------
    ConfigError
        Wrong shape, not numbers, or a NaN / inf entry.
    """
    expected = "shape (M, 4, 4) or (M, 3, 4)"
    arr = _float_array(value, name, expected)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[2] != 4 or arr.shape[1] not in (3, 4):
        raise ConfigError(f"{name}: expected {expected}, got {np.shape(value)}")
    if arr.shape[1] == 4:
        out = np.ascontiguousarray(arr)  # no copy when it already is
    else:
        out = np.zeros((arr.shape[0], 4, 4))
        out[:, 3, 3] = 1.0
        out[:, :3] = arr
    if not np.isfinite(out).all():
        bad = int(np.flatnonzero(~np.all(np.isfinite(out), axis=(1, 2)))[0])
        raise ConfigError(f"{name}: expected finite values, got NaN/inf in camera {bad}")
    return out


def parse_points(value: object, name: str = "points") -> np.ndarray:
    """LiDAR points as a C-contiguous ``(P, 3)`` float64 array of x, y, z.

    Parameters
    ----------
    value : array_like of shape (P, 3+)
        LiDAR-frame points in metres; columns after z (intensity, ring, time) are dropped. A
        NaN point is kept: it lies in no cell and no box.
    name : str, default "points"
        The argument's name, used in the error message.

    Returns
    -------
    ndarray of shape (P, 3), float64

    Raises
    ------
    ConfigError
        Wrong shape or not numbers.
    """
    expected = "shape (P, 3+) LiDAR-frame x, y, z"
    arr = _float_array(value, name, expected)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ConfigError(f"{name}: expected {expected}, got {np.shape(value)}")
    return np.ascontiguousarray(arr[:, :3])
