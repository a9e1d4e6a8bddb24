"""Tiles in a grid, with the depth legend; a checked image writer."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import ConfigError
from .colour import depth_legend

__all__ = ["montage", "write_image"]


def montage(
    tiles: Sequence[np.ndarray],
    labels: Sequence[str] = (),
    cols: int = 3,
    scale: float = 0.5,
    depth_max: float | None = None,
) -> np.ndarray:
    """Tile equally sized (H, W, 3) uint8 images into a grid of ``cols`` columns, each scaled and labelled.

    With ``depth_max`` (metres), a colour legend (:func:`depth_legend`) runs along the bottom.

    Returns
    -------
    ndarray of shape (rows·h [+ legend], cols·w, 3), uint8 BGR
    """
    import cv2

    if not len(tiles):
        raise ConfigError("montage: no tiles to draw")
    shapes = {np.shape(t) for t in tiles}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3:
        raise ConfigError(f"montage: tiles must be (H, W, 3) images of one size, got shapes {sorted(shapes)}")
    if isinstance(cols, bool) or not isinstance(cols, int) or cols < 1:
        raise ConfigError(f"montage: cols must be a positive integer, got {cols!r}")
    if not (float(scale) > 0):
        raise ConfigError(f"montage: scale must be positive, got {scale!r}")
    small = [cv2.resize(np.ascontiguousarray(t), None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) for t in tiles]
    for tile, label in zip(small, labels):
        cv2.putText(tile, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
    h, w = small[0].shape[:2]
    rows = -(-len(small) // cols)
    grid = np.zeros((rows * h, cols * w, 3), np.uint8)
    for i, tile in enumerate(small):
        r, c = divmod(i, cols)
        grid[r * h:(r + 1) * h, c * w:(c + 1) * w] = tile
    if depth_max is None:
        return grid
    return np.concatenate([grid, depth_legend(grid.shape[1], depth_max)], axis=0)


def write_image(path, image: np.ndarray) -> None:
    """Write an image with OpenCV (format from the suffix); a failure is a ConfigError naming the path.

    ``cv2.imwrite`` reports failure by returning False (or raising cv2.error for an unknown
    suffix); this turns both into an error instead of a silently missing file.
    """
    import cv2

    path = str(path)
    if not cv2.haveImageWriter(path):
        raise ConfigError(f"{path}: cannot write an image with this suffix; use .png or .jpg")
    try:
        ok = cv2.imwrite(path, image)
    except cv2.error as exc:
        raise ConfigError(f"{path}: cannot write the image ({exc})") from None
    if not ok:
        raise ConfigError(f"{path}: cannot write the image (does the folder exist and is it writable?)")
