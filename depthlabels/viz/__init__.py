"""Pictures of depth targets: colour-mapped depth over camera images, 2D boxes, montages with a legend.

OpenCV only (no matplotlib), imported when a picture is drawn. Images are (H, W, 3) uint8 BGR,
as cv2 reads and writes them.

* :func:`colorize_depth`, :func:`depth_legend` — the colour map (near red, far blue) and its key;
* :func:`overlay_targets` — one camera: each target cell painted over exactly its pixels;
* :func:`montage`, :func:`write_image` — tiles in a grid with the legend; a checked image writer;
* :func:`store_montage`, :func:`write_store_montage` — one stored sample (``depthlabels show``).
"""

from __future__ import annotations

from .colour import colorize_depth, depth_legend
from .montage import montage, write_image
from .overlay import cells_to_pixels, overlay_targets
from .show import store_montage, write_store_montage

__all__ = [
    "colorize_depth",
    "depth_legend",
    "cells_to_pixels",
    "overlay_targets",
    "montage",
    "write_image",
    "store_montage",
    "write_store_montage",
]
