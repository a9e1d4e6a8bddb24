"""One camera: the target cells painted over the pixels they cover, 2D boxes on top."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .._parse import parse_image_size
from ..config import DepthConfig
from ..errors import ConfigError
from .colour import colorize_depth

__all__ = ["cells_to_pixels", "overlay_targets"]


def cells_to_pixels(cells: np.ndarray, image_size: Sequence[int], cell_size: Sequence[float]) -> np.ndarray:
    """Upsample a grid of cells (H_out, W_out) to the image's (H, W) pixels, exactly where each cell lies.

    Cell ``(r, c)`` covers pixels ``[c·sx, (c+1)·sx) x [r·sy, (r+1)·sy)`` (``(sy, sx) = cell_size``,
    possibly fractional; docs/raster.md): pixel ``(i, j)`` takes the cell that holds its centre
    ``(j + 0.5, i + 0.5)``, and 0 where no cell does (the uncovered rim of a ``floor`` grid).

    Parameters
    ----------
    cells : ndarray of shape (H_out, W_out)
    image_size : (H, W)
        Pixels.
    cell_size : (cell_h, cell_w)
        Pixels per cell (``DepthConfig.output_shape(image_size)[2:]``).

    Returns
    -------
    ndarray of shape (H, W), the dtype of ``cells``
    """
    cells = np.asarray(cells)
    if cells.ndim != 2:
        raise ConfigError(f"cells: expected a (H_out, W_out) map, got shape {cells.shape}")
    height, width = parse_image_size(image_size)
    cell_h, cell_w = (float(v) for v in cell_size)
    if not (cell_h > 0 and cell_w > 0):
        raise ConfigError(f"cell_size: expected positive (cell_h, cell_w) pixels, got {tuple(cell_size)}")
    out_h, out_w = cells.shape
    rows = np.floor((np.arange(height) + 0.5) / cell_h).astype(np.int64)
    cols = np.floor((np.arange(width) + 0.5) / cell_w).astype(np.int64)
    out = np.zeros((height, width), dtype=cells.dtype)
    keep_r, keep_c = rows < out_h, cols < out_w
    out[np.ix_(keep_r, keep_c)] = cells[np.ix_(rows[keep_r], cols[keep_c])]
    return out


def overlay_targets(
    image: np.ndarray | None,
    image_size: Sequence[int],
    depth: np.ndarray,
    config: DepthConfig,
    boxes2d: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    alpha: float = 0.6,
) -> np.ndarray:
    """One camera: the depth map blended over the image where it is > 0, boxes drawn.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), uint8 BGR, or None
        The camera image in the targets' frame; None gives a dark grey canvas.
    image_size : (H, W)
        Canvas size in pixels (the frame the targets and boxes are in).
    depth : ndarray of shape (H_out, W_out), float
        Depth map in metres, 0 = background, on ``config``'s grid for ``image_size``.
    config : DepthConfig
        The targets' configuration: its grid (``output_shape``) places each cell on exactly its
        pixels, its ``depth_max`` is the far end of the colour map.
    boxes2d : ndarray of shape (N, 4), optional
        ``[u1, v1, u2, v2]`` full-image pixels.
    valid : ndarray of shape (N,), bool, optional
        Which boxes to draw.
    alpha : float
        Weight of the colour over the image.

    Returns
    -------
    ndarray of shape (H, W, 3), uint8 BGR
    """
    import cv2

    height, width = parse_image_size(image_size)
    out_h, out_w, cell_h, cell_w = config.output_shape((height, width))
    depth = np.asarray(depth, np.float32)
    if depth.shape != (out_h, out_w):
        raise ConfigError(f"depth: expected the config's {out_h}x{out_w} grid for a {height}x{width} image, "
                          f"got shape {depth.shape}")
    if image is None:
        canvas = np.full((height, width, 3), 40, np.uint8)
    else:
        canvas = np.ascontiguousarray(image)
        if canvas.ndim != 3 or canvas.shape[2] != 3:
            raise ConfigError(f"image: expected (H, W, 3) uint8 BGR, got shape {canvas.shape}")
        if canvas.shape[:2] != (height, width):
            raise ConfigError(f"image: expected {height}x{width} pixels (the targets' frame), got "
                              f"{canvas.shape[0]}x{canvas.shape[1]}; bring it there with CameraFrame.warp")
    up = cells_to_pixels(depth, (height, width), (cell_h, cell_w))
    colour = colorize_depth(up, config.depth_max)
    fg = up > 0
    blended = canvas.copy()
    blended[fg] = (alpha * colour[fg] + (1 - alpha) * canvas[fg]).astype(np.uint8)
    if boxes2d is not None:
        for n, (u1, v1, u2, v2) in enumerate(np.asarray(boxes2d)):
            if valid is not None and not valid[n]:
                continue
            cv2.rectangle(blended, (int(u1), int(v1)), (int(u2) - 1, int(v2) - 1), (255, 255, 255), 2)
    return blended
