"""`DepthConfig`: every knob of object-wise depth-target generation, frozen and hashable.

A store records ``config.to_dict()`` and ``config.hash()`` so that a cache made with one
configuration is never silently read as another.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from typing import Any, Mapping

from ._parse import parse_image_size
from .errors import ConfigError

__all__ = ["DepthConfig", "MODES", "RULES", "PIXEL_RULES", "PRESETS"]

MODES = ("lid", "ud", "sid")
RULES = ("exact", "corners", "crossdtr", "devkit")
PIXEL_RULES = ("center", "overlap", "truncate")


@dataclasses.dataclass(frozen=True)
class DepthConfig:
    """How ground-truth boxes become depth maps and depth bins.

    Attributes
    ----------
    mode : {"lid", "ud", "sid"}
        Depth discretization (CaDDN's ``bin_depths``); ``lid`` = linear-increasing.
    depth_min, depth_max : float
        Depth range in metres. Bins span [depth_min, depth_max]; bin index ``num_bins``
        is the background / out-of-range class.
    num_bins : int
        Number of foreground depth bins (the classifier has ``num_bins + 1`` classes).
    stride : int
        Output cell size in input pixels; output shape is ceil(H/stride) x ceil(W/stride).
        Ignored when ``output_size`` is given.
    output_size : (int, int) or None
        Explicit output (H_out, W_out); cell size is then (H/H_out, W/W_out).
    output_rounding : {"ceil", "floor"}
        With ``stride``: ceil(H/stride) x ceil(W/stride) (a stride-s feature map, the default) or
        floor (CrossDTR's ``img_H // down_scale``: a partial last row/column is dropped).
    rule : {"exact", "corners", "crossdtr", "devkit"}
        How a 3D box becomes a 2D box (docs/conventions.md).
    pixel : {"center", "overlap", "truncate"}
        Which output cells a 2D box covers (docs/conventions.md).
    z_near : float
        Near-plane depth (m) for the ``exact`` clip and the ``corners`` rule.
    depth_filter : bool
        Drop boxes whose centre depth is outside [depth_min, depth_max]. The ``crossdtr``
        preset keeps them (its code paints them; discretization sends far ones to background).
    classes : tuple of str or None
        Detection names to keep (None = all that are given).
    visibilities : tuple of str or None
        nuScenes visibility tokens to keep ("1".."4"; None = all).
    min_points : int
        Minimum number of points per box (the reader passes num_lidar_pts + num_radar_pts,
        mmdet3d's ``valid_flag`` when 1); applied only when point counts are given.
    """

    mode: str = "lid"
    depth_min: float = 1e-3
    depth_max: float = 61.2
    num_bins: int = 64
    stride: int = 16
    output_size: tuple[int, int] | None = None
    output_rounding: str = "ceil"
    rule: str = "exact"
    pixel: str = "center"
    z_near: float = 0.1
    depth_filter: bool = True
    classes: tuple[str, ...] | None = None
    visibilities: tuple[str, ...] | None = None
    min_points: int = 1

    def __post_init__(self) -> None:
        def bad(field: str, expected: str, got: Any) -> ConfigError:
            return ConfigError(f"DepthConfig.{field}: expected {expected}, got {got!r}")

        if self.mode not in MODES:
            raise bad("mode", f"one of {MODES}", self.mode)
        if self.rule not in RULES:
            raise bad("rule", f"one of {RULES}", self.rule)
        if self.output_rounding not in ("ceil", "floor"):
            raise bad("output_rounding", "'ceil' or 'floor'", self.output_rounding)
        if self.pixel not in PIXEL_RULES:
            raise bad("pixel", f"one of {PIXEL_RULES}", self.pixel)
        for name in ("depth_min", "depth_max", "z_near"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise bad(name, "a finite number", value)
        if not 0 <= self.depth_min < self.depth_max:
            raise bad("depth_min/depth_max", "0 <= depth_min < depth_max", (self.depth_min, self.depth_max))
        if self.z_near <= 0:
            raise bad("z_near", "a positive depth in metres", self.z_near)
        if isinstance(self.num_bins, bool) or not isinstance(self.num_bins, int) or not 1 <= self.num_bins <= 32766:
            raise bad("num_bins", "an integer in [1, 32766]", self.num_bins)
        if isinstance(self.stride, bool) or not isinstance(self.stride, int) or self.stride < 1:
            raise bad("stride", "a positive integer", self.stride)
        if self.output_size is not None:
            object.__setattr__(self, "output_size", parse_image_size(self.output_size, "DepthConfig.output_size"))
        if isinstance(self.min_points, bool) or not isinstance(self.min_points, int) or self.min_points < 0:
            raise bad("min_points", "a non-negative integer", self.min_points)
        for name in ("classes", "visibilities"):
            value = getattr(self, name)
            if value is not None:
                if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                    raise bad(name, "None or a sequence of strings", value)
                object.__setattr__(self, name, tuple(value))
        object.__setattr__(self, "depth_min", float(self.depth_min))
        object.__setattr__(self, "depth_max", float(self.depth_max))
        object.__setattr__(self, "z_near", float(self.z_near))

    # -- presets -----------------------------------------------------------------------
    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "DepthConfig":
        """A named preset (``"default"``, ``"crossdtr"``, ``"monodetr"``), optionally overridden."""
        if name not in PRESETS:
            raise ConfigError(f"unknown DepthConfig preset {name!r}; known presets: {sorted(PRESETS)}")
        return dataclasses.replace(PRESETS[name], **overrides)

    def replace(self, **changes: Any) -> "DepthConfig":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # -- serialization -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field (tuples become lists)."""
        out = dataclasses.asdict(self)
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "DepthConfig":
        """Inverse of :meth:`to_dict`; unknown keys are an error naming them."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"DepthConfig: unknown field(s) {unknown}; known fields: {sorted(known)}")
        kwargs = dict(data)
        for key in ("output_size", "classes", "visibilities"):
            if kwargs.get(key) is not None:
                kwargs[key] = tuple(kwargs[key])
        return cls(**kwargs)

    def hash(self) -> str:
        """A short stable hash of the configuration (sha256 of its canonical JSON, 16 hex)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    # -- derived quantities ------------------------------------------------------------
    def output_shape(self, image_size: tuple[int, int]) -> tuple[int, int, float, float]:
        """Output (H_out, W_out, cell_h, cell_w) for an input image of (H, W) pixels.

        With ``output_size`` unset: (ceil(H/stride), ceil(W/stride), stride, stride) — a
        stride-s feature map whose last row/column may cover padding — or floor() of those with
        ``output_rounding="floor"``. With ``output_size``: (H_out, W_out, H/H_out, W/W_out).
        """
        height, width = parse_image_size(image_size)
        if self.output_size is not None:
            out_h, out_w = self.output_size
            return out_h, out_w, height / out_h, width / out_w
        s = self.stride
        if self.output_rounding == "floor":
            if height < s or width < s:
                raise ConfigError(f"image_size {height}x{width}: smaller than one stride-{s} cell with output_rounding='floor'")
            return height // s, width // s, float(s), float(s)
        return -(-height // s), -(-width // s), float(s), float(s)

    @property
    def bins_dtype(self) -> str:
        """``uint8`` when the num_bins + 1 classes fit in a byte, else ``int16``."""
        return "uint8" if self.num_bins <= 255 else "int16"


PRESETS: dict[str, DepthConfig] = {
    "default": DepthConfig(),
    "crossdtr": DepthConfig(
        mode="lid", depth_min=1e-3, depth_max=61.2, num_bins=64, stride=16, output_rounding="floor",
        rule="crossdtr", pixel="truncate", depth_filter=False,
    ),
    "monodetr": DepthConfig(
        mode="lid", depth_min=1e-3, depth_max=60.0, num_bins=80, stride=16, pixel="overlap",
    ),
}
