"""The depth colour map and its legend."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError

__all__ = ["colorize_depth", "depth_legend"]


def _depth_max(depth_max: float) -> float:
    value = float(depth_max)
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"depth_max: expected a positive number of metres, got {depth_max!r}")
    return value


def colorize_depth(depth: np.ndarray, depth_max: float) -> np.ndarray:
    """Colour-map a depth map (H, W) metres → (H, W, 3) uint8 BGR; 0 (background) is black.

    Near is red, far is blue (OpenCV's TURBO map, reversed), linear in depth up to ``depth_max``
    (deeper cells take the colour of ``depth_max``).
    """
    import cv2

    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ConfigError(f"depth: expected a (H, W) map in metres, got shape {depth.shape}")
    scaled = np.clip(255.0 * (1.0 - depth / _depth_max(depth_max)), 0, 255).astype(np.uint8)
    out = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    out[~(depth > 0)] = 0
    return out


def _tick_step(depth_max: float) -> float:
    """A round step (1, 2 or 5 x 10^k metres) giving 4 to 10 ticks up to ``depth_max``."""
    for power in range(-2, 5):
        for mantissa in (1.0, 2.0, 5.0):
            step = mantissa * 10.0**power
            if depth_max / step <= 10:
                return step
    return 10.0**5


def depth_legend(width: int, depth_max: float, height: int = 44) -> np.ndarray:
    """A colour bar (height, width, 3) uint8 BGR: the colour of each depth from 0 to ``depth_max``
    metres, left to right, with ticks labelled in metres.

    The bar's column x shows the colour :func:`colorize_depth` gives depth
    ``depth_max · (x + 0.5) / width``.
    """
    import cv2

    depth_max = _depth_max(depth_max)
    width, height = int(width), int(height)
    if width < 64 or height < 24:
        raise ConfigError(f"depth_legend: expected at least 64x24 pixels, got {width}x{height}")
    bar_h = height // 2
    out = np.zeros((height, width, 3), np.uint8)
    ramp = depth_max * (np.arange(width, dtype=np.float32) + 0.5) / width
    out[:bar_h] = colorize_depth(np.broadcast_to(ramp, (bar_h, width)), depth_max)
    step = _tick_step(depth_max)
    font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.4
    for k in range(int(depth_max / step + 1e-9) + 1):
        d = k * step
        x = min(int(round(d / depth_max * width)), width - 1)
        out[bar_h:bar_h + 4, x] = 255
        label = f"{d:g} m" if k else "0"
        (text_w, text_h), _ = cv2.getTextSize(label, font, size, 1)
        left = int(np.clip(x - text_w // 2, 0, width - text_w))
        cv2.putText(out, label, (left, bar_h + 6 + text_h), font, size, (255, 255, 255), 1, cv2.LINE_AA)
    return out
